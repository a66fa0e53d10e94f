"""Monte Carlo throughput of the compression-driven spring models (``contact``, ``plunger``) on the
lane kernel, beside the scalar kernel and a per-case solve_ivp loop measured in the same run
(issue 13: >= 3 million case-steps/s on the 2 cores).

    NUMBA_NUM_THREADS=1 .venv/bin/python bench/contact_lanes.py [--cases 1024] [--reps 3]

Dispersed draws of the paper's case (its own tolerances) with each model, at the model's default
step.  Prints, per model and kernel, cases per CPU-second and million case-steps per CPU-second
(the per-core cost, which a shared machine distorts least), the best wall-clock case-steps/s on the
threads numba was given, and the load average before and after.  The solve_ivp baseline
(RK45, rtol 1e-9, one thread) is in cases/s and in case-steps/s of the lane kernel's step count
(the rate it would need to match).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bench.engine import baseline_solve_ivp, default_steps, dispersed
from sepengine import layout as L
from sepengine.separation import simulate

MODELS = {"contact": L.SPRING_MODEL_CONTACT, "plunger": L.SPRING_MODEL_PLUNGER}


def _time(a, step: float, kernel: str, reps: int) -> tuple[float, float]:
    """(best cases per CPU-second, best wall-clock cases/s) of simulate on batch a."""
    cpu, wall = [], []
    for _ in range(reps):
        c0, t0 = time.process_time(), time.perf_counter()
        simulate(a.params, a.springs, a.points, step, kernel=kernel)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return a.size / min(cpu), a.size / min(wall)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", type=int, default=1024)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--ivp-cases", type=int, default=3)
    args = ap.parse_args(argv)
    steps = default_steps()
    out: dict = {"load_before": os.getloadavg(), "threads": os.environ.get("NUMBA_NUM_THREADS", "default")}
    print(f"load average {out['load_before'][0]:.2f} {out['load_before'][1]:.2f} {out['load_before'][2]:.2f}; "
          f"NUMBA_NUM_THREADS={out['threads']}; {args.cases} dispersed draws of the paper's case")
    print(f"{'model':>8} {'kernel':>9} {'step':>7} {'steps':>6} {'cases/CPU-s':>12} {'M case-steps/CPU-s':>19} "
          f"{'M case-steps/s (wall)':>22} {'x scalar (CPU)':>15}")
    for name, model in MODELS.items():
        a = dispersed("jeyakumar2006", model, args.cases)
        st = steps[name] if name in steps else steps["contact"]
        simulate(a.params[:16], a.springs[:16], a.points[:16], st, kernel="lanes")  # compile / load
        simulate(a.params[:1], a.springs[:1], a.points[:1], st, kernel="scalar")
        n_steps = float(np.mean(simulate(a.params[:64], a.springs[:64], a.points[:64], st).steps))
        row = {"step": st, "mean_steps": n_steps}
        for kernel in ("lanes", "scalar"):
            cpu, wall = _time(a, st, kernel, args.reps if kernel == "lanes" else max(1, args.reps - 1))
            row[kernel] = {"cases_per_cpu_s": cpu, "case_steps_per_cpu_s": cpu * n_steps,
                           "wall_case_steps_s": wall * n_steps}
        ivp, _ = baseline_solve_ivp(args.ivp_cases, model)
        row["solve_ivp_cases_s"] = ivp
        for kernel in ("lanes", "scalar"):
            v = row[kernel]
            ratio = v["cases_per_cpu_s"] / row["scalar"]["cases_per_cpu_s"]
            print(f"{name:>8} {kernel:>9} {st:>7g} {n_steps:>6.0f} {v['cases_per_cpu_s']:>12,.0f} "
                  f"{v['case_steps_per_cpu_s'] / 1e6:>19.3f} {v['wall_case_steps_s'] / 1e6:>22.3f} {ratio:>14.2f}x")
        print(f"{name:>8} {'solve_ivp':>9} {'RK45':>7} {'':>6} {ivp:>12,.1f} {ivp * n_steps / 1e6:>19.4f} "
              f"{'':>22} {ivp / row['scalar']['cases_per_cpu_s']:>14.3f}x   (wall, one thread)")
        out[name] = row
    out["load_after"] = os.getloadavg()
    print(f"load average after {out['load_after'][0]:.2f} {out['load_after'][1]:.2f} {out['load_after'][2]:.2f}")
    return out


if __name__ == "__main__":
    main()
