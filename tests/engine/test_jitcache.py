"""The kernel-cache guard (sepengine/_jitcache.py): an edit of any kernel source clears the cached
kernels of all of them, so no module keeps a compiled copy of another's old code; the sources are
derived from the kernel package and its imports, so a new kernel module is covered unlisted."""

from __future__ import annotations

import shutil
from pathlib import Path

import sepengine
from sepengine import _jitcache

PKG = Path(sepengine.__file__).resolve().parent


def _names(sources: list[Path], root: Path) -> set[str]:
    return {s.relative_to(root).as_posix() for s in sources}


def test_the_kernel_sources_are_the_kernel_package_and_what_it_inlines():
    names = _names(_jitcache.kernel_sources(), PKG)
    assert {f"kernel/{p.name}" for p in (PKG / "kernel").glob("*.py")} <= names
    # inlined by the kernels (frames: set-up; gravity: both right-hand sides), or read by them as
    # compile-time constants (layout: offsets; integrator: the RK4 tableau)
    assert {"frames.py", "gravity.py", "layout.py", "integrator.py"} <= names
    # the driver and the statistics compile nothing the kernels call; the guard compiles nothing
    assert not names & {"separation.py", "statistics.py", "_jitcache.py", "batch.py"}


def _tree(tmp_path: Path) -> tuple[Path, Path]:
    """A copy of the package's kernel sources under tmp/src/sepengine, caches under tmp/cache."""
    src = tmp_path / "src" / "sepengine"
    for s in _jitcache.kernel_sources():
        dst = src / s.relative_to(PKG)
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(s, dst)
    return src, tmp_path / "cache"


def _cache_of(src: Path, cache: Path):
    return lambda source: cache / source.parent.relative_to(src)  # one cache directory per source directory


def test_an_edit_of_one_kernel_source_clears_every_kernel_cache(tmp_path):
    src, cache = _tree(tmp_path)
    where = _cache_of(src, cache)
    assert _jitcache.refresh(where, src) is False  # no cache yet: nothing to delete, stamp written
    (cache / "kernel").mkdir(parents=True)
    kept = cache / "results.outputs-10.py311.nbi"  # not a kernel source: never touched
    cached = [cache / "kernel" / "lanes._run_group-300.py311.nbi",
              cache / "kernel" / "lanes._run_group-300.py311.1.nbc",
              cache / "kernel" / "scalar_run._run_case-600.py311.nbi",
              cache / "frames._t_lpi_to_body_into-55.py311.nbi"]
    for f in cached + [kept]:
        f.write_bytes(b"x")
    assert _jitcache.refresh(where, src) is False  # sources unchanged: the cache is kept
    assert all(f.exists() for f in cached)
    (src / "gravity.py").write_text((src / "gravity.py").read_text() + "\n# edited\n")
    assert _jitcache.refresh(where, src) is True  # gravity.py changed: both kernels and frames go too
    assert not any(f.exists() for f in cached) and kept.exists()
    assert _jitcache.refresh(where, src) is False


def test_a_new_kernel_module_and_a_newly_imported_model_module_are_covered(tmp_path):
    src, cache = _tree(tmp_path)
    where = _cache_of(src, cache)
    shutil.copy(PKG / "rigidbody.py", src / "rigidbody.py")  # a model module no kernel imports yet
    _jitcache.refresh(where, src)
    assert "rigidbody.py" not in _names(_jitcache.kernel_sources(src), src)
    # a new spring model in a new kernel module, which imports that model module
    (src / "kernel" / "plunger.py").write_text("from ..rigidbody import body_derivative\n")
    assert {"kernel/plunger.py", "rigidbody.py"} <= _names(_jitcache.kernel_sources(src), src)
    (cache / "kernel").mkdir(parents=True)
    stale = cache / "kernel" / "scalar._rhs_w-200.py311.nbi"
    stale.write_bytes(b"x")
    assert _jitcache.refresh(where, src) is True and not stale.exists()
    # from now on an edit of the newly imported model module is a kernel edit
    stale.write_bytes(b"x")
    assert _jitcache.refresh(where, src) is False and stale.exists()
    (src / "rigidbody.py").write_text((src / "rigidbody.py").read_text() + "\n# edited\n")
    assert _jitcache.refresh(where, src) is True and not stale.exists()


def test_the_package_cache_is_stamped_with_the_current_sources():
    import sepengine.kernel  # noqa: F401 - importing the kernels refreshes the cache

    stamp = _jitcache.numba_cache_dir(PKG / "_jitcache.py") / _jitcache._STAMP
    assert stamp.is_file()
    assert _jitcache.refresh() is False  # importing the kernels already refreshed it
    # numba caches the kernel package's functions in its own directory: the guard looks there
    kernel_dir = _jitcache.numba_cache_dir(PKG / "kernel" / "lanes.py")
    assert kernel_dir != stamp.parent
