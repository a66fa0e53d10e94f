"""sepengine: separation dynamics of spring-driven launch-vehicle / spacecraft separation.

The physics follows Jeyakumar & Nageswara Rao, "Dynamics of satellite separation system" (2006).
"""

__version__ = "0.1.0"

from . import _jitcache

_jitcache.refresh()  # before any kernel is loaded from numba's cache (see _jitcache.py)
