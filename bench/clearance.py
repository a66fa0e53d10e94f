"""Monte Carlo throughput with envelopes (issue 15): the paper's case with 4 convex primitives per
body (``examples.jeyakumar2006_envelopes`` plus a boom capsule and a tank sphere on the satellite,
a nozzle frustum and a box on the stage) and a 1 s coast, against the same dispersed cases without
envelopes, measured in the same run: on the default dispatch (the lane kernel) and forced onto the
scalar kernel (which the envelope cases use).

    .venv/bin/python bench/clearance.py [--samples N] [--repeat R]

Prints cases/s (best of R) and the ratios.  The machine may be shared: say so beside the figures.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from sepengine import batch, dispersion, stepping
from sepengine.case import SeparationCase
from sepengine.examples import jeyakumar2006_envelopes
from sepengine.separation import simulate


def bench_case() -> SeparationCase:
    d = jeyakumar2006_envelopes().model_dump(mode="json")
    d["bodies"]["ongoing"]["envelope"] += [
        {"kind": "capsule", "name": "boom", "x_m": 0.7, "y_m": 0.2, "station_from_m": 5.0, "station_to_m": 6.5,
         "radius_m": 0.04},
        {"kind": "sphere", "name": "tank", "x_m": -0.3, "y_m": 0.3, "station_m": 6.6, "radius_m": 0.3},
    ]
    d["bodies"]["spent"]["envelope"] += [
        {"kind": "frustum", "name": "nozzle", "station_from_m": 16.0, "station_to_m": 17.0, "radius_from_m": 0.3,
         "radius_to_m": 0.8},
        {"kind": "box", "name": "harness", "x_m": 0.9, "station_m": 9.0, "size_m": [0.15, 0.2, 1.0]},
    ]
    d["integration"]["coast_duration_s"] = 1.0
    return SeparationCase.model_validate(d)


def _best(fn, repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--samples", type=int, default=2000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    case = bench_case()
    params = dispersion.table(case)
    rng = np.random.default_rng(np.random.SeedSequence(1))
    values = dispersion.values_from_scores(params, dispersion.standard_scores(rng, args.samples, len(params)))
    ok, _ = dispersion.validity(case, params, values)
    a = dispersion.apply(batch.pack(case), params, values[ok])
    step = stepping.step_for(case)
    n = a.size
    runs = {
        "with envelopes (scalar kernel)": lambda: simulate(a.params, a.springs, a.points, step, envelopes=a.envelopes),
        "without envelopes, default dispatch (lane kernel)": lambda: simulate(a.params, a.springs, a.points, step),
        "without envelopes, scalar kernel": lambda: simulate(a.params, a.springs, a.points, step, kernel="scalar"),
    }
    for fn in runs.values():  # compile / load the kernels first
        fn()
    res = simulate(a.params, a.springs, a.points, step, envelopes=a.envelopes)
    assert res.clearance is not None
    evals = res.clearance[:, 11]
    steps = res.steps
    rates = {k: n / _best(fn, args.repeat) for k, fn in runs.items()}
    print(f"{n} valid cases, {len(case.bodies.ongoing.envelope)} + {len(case.bodies.spent.envelope)} shapes, "
          f"coast {case.integration.coast_duration_s} s, step {step} t_q, {steps.mean():.0f} steps per case")
    print(f"envelope evaluations per case: mean {evals.mean():.1f} (the rate bound skips the rest)")
    for k, r in rates.items():
        print(f"  {k:52s} {r:10.0f} cases/s")
    w = rates["with envelopes (scalar kernel)"]
    print(f"ratio with / without (lane kernel):   {w / rates['without envelopes, default dispatch (lane kernel)']:.2f}")
    print(f"ratio with / without (scalar kernel): {w / rates['without envelopes, scalar kernel']:.2f}")


if __name__ == "__main__":
    main()
