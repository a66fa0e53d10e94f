"""Exact mesh envelopes on nominal and FOSM runs (issue 15: "meshes of a few thousand triangles
on nominal and FOSM runs in well under a second"): the straight-separation case of
tests/engine/test_clearance_mesh.py (a payload ring of 3,328 triangles on the stage round the
bus), its mesh measured exactly (``exact: true``) against the same case with the mesh's hull,
in the same run.

    PYTHONPATH=$PWD .venv/bin/python bench/clearance_mesh.py [--repeat R] [--segments N]

Prints wall times (best of R, after one warm-up run that loads the compiled kernels) and the
ratios exact / hull.  The machine may be shared: say so beside the figures.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from sepengine.fosm import engine_fosm
from sepengine.nominal import run_nominal
from tests.engine.test_clearance_mesh import _ring_case  # the test's case (PYTHONPATH = the repo)


def _best(fn, repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--segments", type=int, default=64, help="ring segments round (64: 3,328 triangles)")
    args = ap.parse_args()
    times = {}
    for exact in (False, True):
        case, nt = _ring_case(exact=exact, n=args.segments)
        label = "exact mesh" if exact else "hull"
        nominal = lambda c=case: run_nominal(c, history=False)  # noqa: E731
        fosm = lambda c=case: engine_fosm(c)  # noqa: E731
        r = nominal()  # warm-up: compiled kernels loaded, validation done
        f = fosm()
        times[("nominal", exact)] = _best(nominal, args.repeat)
        times[("fosm", exact)] = _best(fosm, args.repeat)
        e = r["metrics"]["envelope"]
        print(f"{label:10s}: {nt} triangles, min clearance {e['min_clearance_m']:+.6f} m "
              f"({e['evaluations']} distance evaluations), FOSM {len(f.status)} runs")
    for kind in ("nominal", "fosm"):
        h, x = times[(kind, False)], times[(kind, True)]
        print(f"{kind:8s} hull {h * 1e3:8.1f} ms   exact {x * 1e3:8.1f} ms   exact/hull {x / h:6.2f}")


if __name__ == "__main__":
    main()
