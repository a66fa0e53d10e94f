"""Keep numba's on-disk cache of the kernels consistent with their sources.

Numba keys a cached function by its own file's timestamp and size only.  The kernels span several
files (the two kernels of ``sepengine/kernel/`` call the set-up code of ``kernel/packing.py``,
which inlines ``frames.py``; both inline ``gravity.py``; all read ``layout.py`` and
``integrator.py`` as compile-time constants), so after an edit of one file a cached kernel of
another would silently keep the old code: a stale physics result, not an error.  This module
stores a hash of all kernel sources beside the cache and, when the sources have changed, deletes
the cached functions of every one of those files before any is loaded, so they are all recompiled
together.  It is called once, when ``sepengine.kernel`` is imported (every kernel module is in
that package, so it runs before any kernel is loaded); it never raises (a cache it cannot manage
is left to numba).

The sources are derived, not listed (``kernel_sources``): every ``.py`` of the kernel package,
plus every ``sepengine`` module they import, transitively.  A new kernel module, or a model
module a kernel starts to import, is covered without editing this file.
"""

from __future__ import annotations

import ast
import hashlib
from collections.abc import Callable
from pathlib import Path

#: The package (under the ``sepengine`` directory) whose modules are the kernels.
KERNEL_PACKAGE = "kernel"
_STAMP = "sepengine-kernels.sha256"
_SELF = "_jitcache"


def _imported_modules(source: Path, root: Path) -> list[Path]:
    """The ``sepengine`` modules (files under root) that ``source`` imports, relative or absolute."""
    package = source.parent.relative_to(root).parts  # () for sepengine/, ("kernel",) for sepengine/kernel/
    found: list[Path] = []
    for node in ast.walk(ast.parse(source.read_bytes(), str(source))):
        bases: list[tuple[str, ...]] = []
        if isinstance(node, ast.ImportFrom):
            if node.level:
                up = package[:len(package) - (node.level - 1)] if node.level > 1 else package
                if node.level - 1 > len(package):
                    continue
                base = up + (tuple(node.module.split(".")) if node.module else ())
            elif node.module and node.module.split(".")[0] == root.name:
                base = tuple(node.module.split(".")[1:])
            else:
                continue
            bases.append(base)
            bases.extend(base + (alias.name,) for alias in node.names)  # `from .. import layout`
        elif isinstance(node, ast.Import):
            bases.extend(tuple(a.name.split(".")[1:]) for a in node.names if a.name.split(".")[0] == root.name)
        for parts in bases:
            if not parts:
                continue
            for candidate in (root.joinpath(*parts).with_suffix(".py"), root.joinpath(*parts, "__init__.py")):
                if candidate.is_file():
                    found.append(candidate)
    return found


def kernel_sources(root: Path | None = None) -> list[Path]:
    """Every .py of the kernel package and every sepengine module they import, transitively
    (this module excepted: it compiles nothing), sorted; root is the ``sepengine`` directory."""
    root = (root or Path(__file__).resolve().parent).resolve()
    todo = sorted((root / KERNEL_PACKAGE).glob("*.py"))
    seen: set[Path] = set()
    while todo:
        src = todo.pop().resolve()
        if src in seen or src.stem == _SELF and src.parent == root:
            continue
        seen.add(src)
        todo.extend(_imported_modules(src, root))
    return sorted(seen)


def numba_cache_dir(source: Path) -> Path:
    """The directory numba caches the compiled functions of ``source`` in (it depends on
    NUMBA_CACHE_DIR and on whether the source tree is writable)."""
    from numba.core.caching import FunctionCache

    namespace: dict[str, object] = {}
    exec(compile("def probe():\n    pass\n", str(source), "exec"), namespace)  # a function "in" source
    return Path(FunctionCache(namespace["probe"])._cache_path)  # noqa: SLF001 - numba has no public accessor


def refresh(cache_dir_of: Callable[[Path], Path] | None = None, root: Path | None = None) -> bool:
    """Delete stale cached kernels; True when something was deleted.  ``root`` (the sepengine
    directory) and ``cache_dir_of`` (source file -> its numba cache directory) default to the
    package's sources and numba's own cache directories for them."""
    try:
        root = (root or Path(__file__).resolve().parent).resolve()
        cache_dir_of = cache_dir_of or numba_cache_dir
        sources = kernel_sources(root)
        digest = hashlib.sha256()
        for src in sources:
            digest.update(src.relative_to(root).as_posix().encode() + b"\0" + src.read_bytes() + b"\0")
        want = digest.hexdigest()
        stamp = cache_dir_of(root / f"{_SELF}.py") / _STAMP
        if stamp.is_file() and stamp.read_text().strip() == want:
            return False
        removed = False
        for src in sources:
            cache_dir = cache_dir_of(src)
            if cache_dir.is_dir():
                for f in list(cache_dir.glob(f"{src.stem}.*.nbi")) + list(cache_dir.glob(f"{src.stem}.*.nbc")):
                    f.unlink(missing_ok=True)
                    removed = True
        stamp.parent.mkdir(parents=True, exist_ok=True)
        stamp.write_text(want + "\n")
        return removed
    except Exception:  # noqa: BLE001 - a read-only or unusual cache location is numba's business
        return False
