"""Keep numba's on-disk cache of the kernels consistent with their sources.

Numba keys a cached function by its own file's timestamp and size only.  The kernels span several
files (`lanes.py` calls the set-up code of `separation.py`, which inlines `gravity.py` and
`frames.py`), so after an edit of one file a cached kernel of another would silently keep the old
code: a stale physics result, not an error.  This module stores a hash of all kernel sources
beside the cache and, when the sources have changed, deletes the cached kernels of every one of
those modules before any is loaded, so they are all recompiled together.  It is called once, when
``separation.py`` is imported (every kernel that calls across files imports it first); it never
raises (a cache it cannot manage is left to numba).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

#: The modules whose njit functions call one another.
KERNEL_MODULES = ("layout", "frames", "gravity", "springs", "rigidbody", "integrator", "separation", "lanes")
_STAMP = "sepengine-kernels.sha256"


def _probe() -> None:  # its cache directory is the package's (numba derives it from the source file)
    pass


def refresh(cache_dir: Path | None = None, source_dir: Path | None = None) -> bool:
    """Delete stale cached kernels; True when something was deleted.  The directories default to
    the package's sources and numba's cache directory for them."""
    try:
        here = source_dir or Path(__file__).resolve().parent
        digest = hashlib.sha256()
        for name in KERNEL_MODULES:
            digest.update((here / f"{name}.py").read_bytes())
        want = digest.hexdigest()
        if cache_dir is None:
            from numba.core.caching import FunctionCache

            cache_dir = Path(FunctionCache(_probe)._cache_path)  # noqa: SLF001 - numba has no public accessor
        stamp = cache_dir / _STAMP
        if stamp.is_file() and stamp.read_text().strip() == want:
            return False
        removed = False
        if cache_dir.is_dir():
            for name in KERNEL_MODULES:
                for f in list(cache_dir.glob(f"{name}.*.nbi")) + list(cache_dir.glob(f"{name}.*.nbc")):
                    f.unlink(missing_ok=True)
                    removed = True
        cache_dir.mkdir(parents=True, exist_ok=True)
        stamp.write_text(want + "\n")
        return removed
    except Exception:  # noqa: BLE001 - a read-only or unusual cache location is numba's business
        return False
