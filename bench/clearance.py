"""Monte Carlo throughput with envelopes (issue 15 item 6): the paper's case with 4 convex primitives
per body (``examples.jeyakumar2006_envelopes`` plus a boom capsule and a tank sphere on the
satellite, a nozzle frustum and a box on the stage) and a 1 s coast, against the same dispersed
cases without envelopes, measured in the same run: without envelopes on the default dispatch (the
lane kernel), with envelopes on the default dispatch (the lane kernel's recorded steps measured by
the scalar kernel's clearance code, ``kernel/lanes_clearance.py``) and with envelopes forced onto the
scalar kernel (their only path before), plus the scalar kernel without envelopes for reference.

    .venv/bin/python bench/clearance.py [--samples N] [--repeat R]

Prints cases/s (best of R), the ratios to the run without envelopes, and the load average before
and after (the machine may be shared: say so beside the figures).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from sepengine import batch, dispersion, stepping
from sepengine import layout as L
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


def dispersed_batch(samples: int):
    """The bench case and its valid dispersed draws (seed 1), packed: the batch both clearance
    benches time."""
    case = bench_case()
    params = dispersion.table(case)
    rng = np.random.default_rng(np.random.SeedSequence(1))
    values = dispersion.values_from_scores(params, dispersion.standard_scores(rng, samples, len(params)))
    ok, _ = dispersion.validity(case, params, values)
    return case, dispersion.apply(batch.pack(case), params, values[ok])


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
    case, a = dispersed_batch(args.samples)
    step = stepping.step_for(case)
    n = a.size
    env = a.envelopes
    without = "without envelopes, default dispatch (lane kernel)"
    lanes_env = "with envelopes, default dispatch (lane kernel + clearance pass)"
    scalar_env = "with envelopes, scalar kernel"
    runs = {
        without: lambda: simulate(a.params, a.springs, a.points, step),
        lanes_env: lambda: simulate(a.params, a.springs, a.points, step, envelopes=env),
        scalar_env: lambda: simulate(a.params, a.springs, a.points, step, envelopes=env, kernel="scalar"),
        "without envelopes, scalar kernel": lambda: simulate(a.params, a.springs, a.points, step, kernel="scalar"),
    }
    for fn in runs.values():  # compile / load the kernels first
        fn()
    res = simulate(a.params, a.springs, a.points, step, envelopes=env)
    assert res.clearance is not None
    evals = res.clearance[:, L.C_EVALS]
    steps = res.steps
    load_before = os.getloadavg()
    # interleaved repeats: a change of the machine's load falls on every variant alike
    best = dict.fromkeys(runs, np.inf)
    for _ in range(args.repeat):
        for k, fn in runs.items():
            best[k] = min(best[k], _best(fn, 1))
    load_after = os.getloadavg()
    rates = {k: n / t for k, t in best.items()}
    print(f"{n} valid cases, {len(case.bodies.ongoing.envelope)} + {len(case.bodies.spent.envelope)} shapes, "
          f"coast {case.integration.coast_duration_s} s, step {step} t_q, {steps.mean():.0f} steps per case, "
          f"{os.cpu_count()} CPUs")
    print(f"envelope evaluations per case: mean {evals.mean():.1f} (the rate bound skips the rest)")
    for k, r in rates.items():
        print(f"  {k:66s} {r:10.0f} cases/s")
    w = rates[without]
    print(f"ratio with envelopes / without, default dispatch (lane kernel): {rates[lanes_env] / w:.2f}")
    print(f"ratio with envelopes on the scalar kernel / without (lane):      {rates[scalar_env] / w:.2f}")
    print(f"speed-up of the lane path over the scalar kernel with envelopes: {rates[lanes_env] / rates[scalar_env]:.2f}")
    print("load average (1, 5, 15 min) before: {:.2f} {:.2f} {:.2f}, after: {:.2f} {:.2f} {:.2f}".format(
        *load_before, *load_after))

if __name__ == "__main__":
    main()
