"""The kernel-cache guard (sepengine/_jitcache.py): an edit of any kernel source clears the cached
kernels of all of them, so no module keeps a compiled copy of another's old code."""

from __future__ import annotations

import shutil
from pathlib import Path

import sepengine
from sepengine import _jitcache


def test_an_edit_of_one_kernel_source_clears_every_kernel_cache(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    pkg = Path(sepengine.__file__).parent
    for name in _jitcache.KERNEL_MODULES:
        shutil.copy(pkg / f"{name}.py", src / f"{name}.py")
    cache = tmp_path / "cache"
    assert _jitcache.refresh(cache, src) is False  # no cache yet: nothing to delete, stamp written
    kept = cache / "results.outputs-10.py311.nbi"  # not a kernel module: never touched
    cached = [cache / "lanes._run_group-300.py311.nbi", cache / "lanes._run_group-300.py311.1.nbc",
              cache / "separation._run_case-600.py311.nbi"]
    for f in cached + [kept]:
        f.write_bytes(b"x")
    assert _jitcache.refresh(cache, src) is False  # sources unchanged: the cache is kept
    assert all(f.exists() for f in cached)
    (src / "gravity.py").write_text((src / "gravity.py").read_text() + "\n# edited\n")
    assert _jitcache.refresh(cache, src) is True  # gravity.py changed: lanes and separation go too
    assert not any(f.exists() for f in cached) and kept.exists()
    assert _jitcache.refresh(cache, src) is False


def test_the_package_cache_is_stamped_with_the_current_sources():
    from numba.core.caching import FunctionCache

    import sepengine.separation  # noqa: F401 - importing the kernels refreshes the cache

    stamp = Path(FunctionCache(_jitcache._probe)._cache_path) / _jitcache._STAMP
    assert stamp.is_file()
    assert _jitcache.refresh() is False  # importing the kernels already refreshed it
