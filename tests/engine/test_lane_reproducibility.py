"""The lane kernel computes the same bits in every process: whether the process compiled it or
loaded it from numba's on-disk cache, and whichever kernel it compiled first.

The lane kernel contracts multiplications and additions into fused multiply-adds
(``lanes._FM``); the scalar kernel does not.  Numba keys neither its in-memory overloads nor
its on-disk cache index on the float flags, and compiles a callee that sets no flags of its own
with its caller's: a function shared by the kernels would then carry whichever kernel's flags
compiled it first in a process, or wrote it to the cache (docs/performance.md, "Fused
multiply-adds, reproducibly").  The error model is inherited the same way.  So every compiled
function of the kernels' modules sets both itself (or is inlined into its caller, whose flags it
then takes), and a fresh compile and a cache load are compared bit for bit in child processes.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]

_CHILD = r"""
import sys
import numpy as np
from sepengine.batch import pack, parameters
from sepengine import dispersion
from sepengine.examples import jeyakumar2006
from sepengine.kernel import lanes, packing

case = jeyakumar2006()
params = parameters(case)
rng = np.random.default_rng(5)
values = dispersion.values_from_scores(params, dispersion.standard_scores(rng, 24, len(params)))
ok, _ = dispersion.validity(case, params, values)
a = dispersion.apply(pack(case), params, values[ok])
L, n = lanes.LANES, a.params.shape[0]
ns, npt = a.springs.shape[1], a.points.shape[1]
ncx = packing._n_cx(ns)
C, Y = np.empty(ncx * L), np.empty(24 * L)
y, cx, arms = np.empty(24), np.empty(ncx), np.empty((max(npt, 1), 2, 3))
for l in range(L):
    packing._case_constants(a.params[l], a.springs[l], a.points[l], y, arms, cx)
    C[l::L], Y[l::L] = cx, y
tt = np.linspace(0.0, 0.9, L) * C[(lanes._CX_SC + lanes._SC_TQ) * L:][:L]
ph = (np.arange(L) % 3 == 0).astype(float)
K = np.empty(24 * L)
lanes._rhs(tt, Y, C, ph, K)  # the paper model's right-hand side, fused multiply-adds and all
sys.stdout.write(K.tobytes().hex())
"""


def _rhs_bits(cache: Path) -> bytes:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, "-c", _CHILD], env=env, capture_output=True, text=True, check=False,
                       timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    return bytes.fromhex(r.stdout.strip())


def test_a_freshly_compiled_and_a_cache_loaded_lane_rhs_compute_the_same_bits(tmp_path):
    from sepengine.kernel import lanes

    assert lanes._FM, "the test is meant for the kernel with fused multiply-adds"
    cache = tmp_path / "cache"
    fresh = _rhs_bits(cache)  # empty cache: compiles, and writes the cache
    assert any(cache.rglob("lanes._rhs-*.nbi")), "the child wrote no cache"
    loaded = _rhs_bits(cache)  # loads what the first child wrote
    k = np.frombuffer(fresh, dtype=np.float64)
    assert k.size == 24 * lanes.LANES and np.isfinite(k).all() and np.any(k != 0.0)
    assert loaded == fresh, f"max |diff| {np.abs(np.frombuffer(loaded) - k).max():.3g}"


def test_every_compiled_function_of_the_kernels_sets_its_own_float_flags():
    """A function compiled with no fastmath or error model of its own takes its first caller's
    (a call from Python: error_model 'python'), and keeps it for every later caller and in the
    cache: the order in which a process first ran the kernels would decide the bits (measured
    with bench/fma_reproducibility.py: the set-up compiled from Python first, or from the
    contracting lane kernel first, gave the lane kernel's outputs other last bits).  Inlined
    functions take their caller's flags by design."""
    import importlib

    from numba.core.registry import CPUDispatcher

    from sepengine._jitcache import kernel_sources

    root = Path(__file__).resolve().parents[2]
    # every module a kernel compiles from (derived as the numba cache guard derives it), so a new
    # kernel module or a model module a kernel starts to call is covered without editing this test
    names = [".".join(p.resolve().relative_to(root).with_suffix("").parts) for p in kernel_sources()]
    mods = [importlib.import_module(n.removesuffix(".__init__")) for n in names]
    assert {"sepengine.kernel.lanes", "sepengine.geometry", "sepengine.kernel.lanes_clearance"} <= {m.__name__ for m in mods}

    missing = []
    count = 0
    for mod in mods:
        for name, obj in vars(mod).items():
            if isinstance(obj, CPUDispatcher) and obj.py_func.__module__ == mod.__name__:
                count += 1
                opts = obj.targetoptions
                if opts.get("inline") != "always" and not {"fastmath", "error_model"} <= set(opts):
                    missing.append(f"{mod.__name__}.{name}")
    assert count > 40
    assert not missing, f"no fastmath or error_model of their own: {missing}"


def test_the_lane_kernel_contracts_and_the_scalar_kernel_does_not():
    """The flags themselves: the paper model's step and right-hand side with contraction only
    (no other fast-math licence), the scalar kernel and the shared set-up without."""
    from sepengine.kernel import lanes, packing, scalar_run

    assert set(lanes._FM) == {"contract"}
    for f in (lanes._rhs, lanes._rk4, lanes._run_group):
        assert f.targetoptions["fastmath"] == lanes._FM
    for f in (packing._case_constants, packing._setup, scalar_run._run_case):
        assert f.targetoptions["fastmath"] is False
    for f in (lanes._rhs, lanes._run_group, packing._case_constants, packing._setup, scalar_run._run_case):
        assert f.targetoptions["error_model"] == "numpy"
