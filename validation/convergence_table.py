"""Print the step-convergence study of the paper's case (docs/validation.md, "Convergence").

Run:  .venv/bin/python validation/convergence_table.py

Uses sepengine.convergence.convergence_study on jeyakumar2006() for both spring models, and on
a set of 3-sigma-corner dispersions of the paper model, and prints markdown tables.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sepengine.convergence import convergence_study
from sepengine.examples import jeyakumar2006

LADDER = (0.2, 0.1, 0.05, 0.04, 0.03, 0.025, 0.02, 0.015, 0.01, 0.005, 0.002, 0.001)
REF = 0.001 / 16


def main() -> None:
    studies = {}
    for model in ("paper", "contact"):
        c = jeyakumar2006()
        c.springs.model = model
        studies[model] = convergence_study(c, LADDER, reference_step=REF)
    print(f"Reference step {REF:g} t_q; error = max over the Table 3 columns + v_R, d_R, |omega| of "
          "|x - x_ref| / max(|x_ref|, floor), floors 0.01 m/s, 0.01 m, 0.1 deg/s, 0.01 deg.\n")
    print("| step (t_q) | paper model: steps | max error | worst quantity | order | contact model: steps | max error | worst quantity | order |")
    print("|---|---|---|---|---|---|---|---|---|")
    for i, h in enumerate(LADDER):
        cells = []
        for model in ("paper", "contact"):
            r = studies[model]["steps"][i]
            o = studies[model]["observed_order"][i - 1]["order"] if i else None
            cells += [str(r["n_steps"]), f"{r['max_error']:.2e}", r["worst"], "" if o is None else f"{o:.2f}"]
        print(f"| {h} | " + " | ".join(cells) + " |")
    for model in ("paper", "contact"):
        print(f"\n{model} model: largest step meeting 1e-8 = {studies[model]['largest_step_meeting_target']}")
    # robustness: random 3-sigma-bounded dispersions
    rng = np.random.default_rng(2026)
    print("\nDispersed cases (masses, CG offsets, products of inertia uniform within their tolerance; "
          "disturbance uniform in +-2 deg/s): max error at steps 0.04 / 0.02 / 0.01 / 0.005\n")
    print("| model | draws | worst at 0.04 | worst at 0.02 | worst at 0.01 | worst at 0.005 |")
    print("|---|---|---|---|---|---|")
    for model in ("paper", "contact"):
        worst = np.zeros(4)
        n = 16
        for _ in range(n):
            c = jeyakumar2006()
            c.springs.model = model
            for body in (c.bodies.ongoing, c.bodies.spent):
                for f in ("mass_kg", "cg_x_m", "cg_y_m", "ixy_kg_m2", "ixz_kg_m2", "iyz_kg_m2"):
                    qv = getattr(body, f)
                    qv.nominal += rng.uniform(-1, 1) * qv.tolerance_abs
            c.mission.disturbance_rate_deg_s.nominal = rng.uniform(-2, 2)
            s = convergence_study(c, (0.04, 0.02, 0.01, 0.005), reference_step=0.005 / 16)
            worst = np.maximum(worst, [r["max_error"] for r in s["steps"]])
        print(f"| {model} | {n} | " + " | ".join(f"{w:.1e}" for w in worst) + " |")


if __name__ == "__main__":
    main()
