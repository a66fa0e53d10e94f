"""sepengine: separation dynamics of spring-driven launch-vehicle / spacecraft separation.

The physics follows Jeyakumar & Nageswara Rao, "Dynamics of satellite separation system" (2006).
"""

__version__ = "0.1.0"
