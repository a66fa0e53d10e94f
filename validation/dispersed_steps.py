"""The RK4 step a compression-driven spring model needs on dispersed draws (issue 13 items 3, 6;
docs/validation.md Sec. 4.3).

    .venv/bin/python validation/dispersed_steps.py [--draws 200] [--seed 13] [--models plunger contact]
        [--length 0.1] [--friction 0.0] [--independent] [--steps 0.01 0.005 0.0025 0.00125]

Draws ``--draws`` cases from the paper's case's own dispersion (every Table 2 tolerance, as a Monte
Carlo run draws them: ``dispersion.standard_scores`` / ``values_from_scores``, invalid draws
dropped), with ``springs.model`` set to each model (``--length``: the compressed spring length
station_spent_m - station_ongoing_m; ``--friction``: the plungers' pad friction;
``--independent``: each spring's stiffness and stroke drawn on its own, so that the springs leave
at instants spread by the draws), integrates the
batch at each step and at a reference step (the smallest / 16) and prints, per model and step, the
worst, the 99th percentile and the median over the draws of the convergence study's error
(``sepengine.convergence``: max over the Table 3 columns + v_R, d_R, |omega| of |x - x_ref| /
max(|x_ref|, floor)), the worst draw's quantity, and the largest step whose worst error meets 1e-8.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sepengine import dispersion
from sepengine.batch import pack
from sepengine.case import SeparationCase
from sepengine.convergence import DEFAULT_FLOORS, _floor, reported_quantities
from sepengine.examples import jeyakumar2006
from sepengine.results import outputs
from sepengine.separation import simulate


def model_case(model: str, length: float = 0.1, friction: float = 0.0, independent: bool = False) -> SeparationCase:
    d = jeyakumar2006().model_dump()
    if independent:
        d["spring_tolerances"] = "independent"
    d["springs"]["model"] = model
    d["springs"]["station_spent_m"] = d["springs"]["station_ongoing_m"] + length
    if model == "plunger":
        d["springs"]["pad_friction_coefficient"] = friction
    d["integration"]["step"] = None
    return SeparationCase.model_validate(d)


def study(case: SeparationCase, draws: int, seed: int, steps: list[float]) -> list[dict]:
    params = dispersion.table(case)
    rng = np.random.default_rng(seed)
    values = dispersion.values_from_scores(params, dispersion.standard_scores(rng, draws, len(params)))
    ok, _ = dispersion.validity(case, params, values)
    arrays = dispersion.apply(pack(case), params, values[ok])
    names = reported_quantities()

    def run(h: float) -> tuple[dict[str, np.ndarray], np.ndarray]:
        res = simulate(arrays.params, arrays.springs, arrays.points, h)
        return outputs(arrays.params, res), res.status

    ref, status = run(min(steps) / 16)
    good = status == 0
    rows = []
    for h in steps:
        out, st = run(h)
        err = np.zeros((arrays.size, len(names)))
        for k, q in enumerate(names):
            scale = np.maximum(np.abs(ref[q]), _floor(q, DEFAULT_FLOORS))
            err[:, k] = np.abs(out[q] - ref[q]) / scale
        worst_q = np.argmax(err, axis=1)
        e = np.where(good & (st == 0), err.max(axis=1), np.inf)
        i = int(np.argmax(e))
        rows.append({"step": h, "draws": int(good.sum()), "worst": float(e[i]), "p99": float(np.quantile(e, 0.99)),
                     "median": float(np.median(e)), "quantity": names[worst_q[i]], "draw": i})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--draws", type=int, default=200)
    ap.add_argument("--seed", type=int, default=13)
    ap.add_argument("--models", nargs="+", default=["plunger", "contact"])
    ap.add_argument("--length", type=float, default=0.1)
    ap.add_argument("--friction", type=float, default=0.0)
    ap.add_argument("--independent", action="store_true")
    ap.add_argument("--steps", type=float, nargs="+", default=[0.01, 0.005, 0.0025, 0.00125])
    args = ap.parse_args()
    print(f"draws {args.draws}, seed {args.seed}, spring length {args.length} m, pad friction {args.friction}; "
          f"independent spring tolerances {args.independent}; reference step {min(args.steps) / 16:g} t_q\n")
    print("| model | step (t_q) | draws | worst error | 99th percentile | median | worst draw's quantity |")
    print("|---|---|---|---|---|---|---|")
    for model in args.models:
        rows = study(model_case(model, args.length, args.friction, args.independent), args.draws, args.seed,
                     args.steps)
        for r in rows:
            print(f"| {model} | {r['step']:g} | {r['draws']} | {r['worst']:.2e} | {r['p99']:.2e} | {r['median']:.2e} "
                  f"| {r['quantity']} |")
        meeting = [r["step"] for r in rows if r["worst"] <= 1e-8]
        print(f"| {model} | largest step meeting 1e-8 on every draw: {max(meeting) if meeting else None} | | | | | |")


if __name__ == "__main__":
    main()
