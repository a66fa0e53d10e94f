"""Exact mesh envelopes on nominal and FOSM runs (issue 15: "meshes of a few thousand triangles
on nominal and FOSM runs in well under a second"): the straight-separation case of
validation/mesh_cases.py (a payload ring of 3,328 triangles on the stage round the bus, the case
tests/engine/test_clearance_mesh.py checks), timed in one run three ways: the mesh's hull (the
fast, conservative path), the exact mesh by the brute-force scan of its triangles (packed without
its bounding-volume hierarchy: ``envelopes.MESH_BVH = False``, the method before the hierarchy),
and the exact mesh through its hierarchy (the default).

    PYTHONPATH=$PWD .venv/bin/python bench/clearance_mesh.py [--repeat R] [--segments N]

Prints wall times (best of R, after one warm-up run that loads the compiled kernels; a run
includes packing the case, hence building the hierarchy), the minimum clearances (the two exact
ones must agree) and the ratios, with the load average before and after: the machine may be
shared, say so beside the figures.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

from sepengine import envelopes
from sepengine.fosm import engine_fosm
from sepengine.nominal import run_nominal

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "validation"))
from mesh_cases import ring_case  # the shared case, not a test module


def _best(fn, repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--segments", type=int, default=64, help="ring segments round (64: 3,328 triangles)")
    args = ap.parse_args()
    print(f"load average (1, 5, 15 min) before: {_load()}")
    times = {}
    variants = (("hull", False, True), ("brute force", True, False), ("BVH", True, True))
    for label, exact, bvh in variants:
        case, nt = ring_case(exact=exact, n=args.segments)
        envelopes.MESH_BVH = bvh
        try:
            nominal = lambda c=case: run_nominal(c, history=False)  # noqa: E731
            fosm = lambda c=case: engine_fosm(c)  # noqa: E731
            r = nominal()  # warm-up: compiled kernels loaded, validation done
            f = fosm()
            times[("nominal", label)] = _best(nominal, args.repeat)
            times[("fosm", label)] = _best(fosm, args.repeat)
        finally:
            envelopes.MESH_BVH = True
        e = r["metrics"]["envelope"]
        k = f.names.index("min_clearance_m")
        print(f"{label:11s}: {nt} triangles, nominal min clearance {e['min_clearance_m']:+.12f} m "
              f"({e['evaluations']} distance evaluations); FOSM {len(f.status)} runs, mean "
              f"{f.result.mean[k]:+.12f} m, std {f.result.std[k]:.6e} m")
    print()
    print("| run | hull (ms) | exact, brute force (ms) | exact, BVH (ms) | brute / BVH | BVH / hull |")
    print("| --- | --- | --- | --- | --- | --- |")
    for kind in ("nominal", "fosm"):
        h, b, x = (times[(kind, v[0])] for v in variants)
        print(f"| {kind} | {h * 1e3:.1f} | {b * 1e3:.1f} | {x * 1e3:.1f} | {b / x:.1f} | {x / h:.2f} |")
    print()
    print(f"load average (1, 5, 15 min) after: {_load()}")


if __name__ == "__main__":
    main()
