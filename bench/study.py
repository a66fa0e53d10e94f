"""Benchmark of a design study (``sepengine.study``) on the paper's case: what the study adds to
the analyses it runs.

Runs a 2-variable scrambled Sobol study (ongoing CG offset cg_y, spring 3's stiffness) with a FOSM
analysis (eqs 21-22) and a tip-off requirement at each point, and, in the same run, the same
number of plain FOSM analyses of the case (the baseline): prints both wall times (best of
``--repeat``, after a warm-up of each) and their ratio.  The study's own work - the point cases,
their validation and the rows - is what the ratio exposes above 1.

    .venv/bin/python bench/study.py [--points 32] [--repeat 3]

Timings depend on the machine (and on its other jobs); nothing here is asserted.
"""

from __future__ import annotations

import argparse
import time

from sepengine import study as S
from sepengine.analysis import AnalysisSpec, run_analysis
from sepengine.examples import jeyakumar2006


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=32, help="Sobol points (a power of two)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    case = jeyakumar2006()
    spec = S.StudySpec.model_validate({
        "name": "bench", "design": "sobol", "points": args.points, "seed": 2006,
        "variables": [{"path": "bodies.ongoing.cg_y_m", "lower": -0.02, "upper": 0.03},
                      {"path": "springs.stiffness_n_per_m[3]", "lower": 8000.0, "upper": 11000.0}],
        "analysis": {"method": "fosm", "requirements": [{"output": "body_rate_deg_s.ongoing", "max": 3.5}]}})
    plain = AnalysisSpec(method="fosm", history=False, requirements=spec.analysis.requirements)
    S.run_study(case, spec)  # warm-up: kernels loaded or compiled
    run_analysis(case, plain)
    study_s, base_s = [], []
    for _ in range(args.repeat):
        t = time.perf_counter()
        res = S.run_study(case, spec)
        study_s.append(time.perf_counter() - t)
        t = time.perf_counter()
        for _ in range(args.points):
            run_analysis(case, plain)
        base_s.append(time.perf_counter() - t)
    s, b = min(study_s), min(base_s)
    print(f"study of {args.points} FOSM points: {s:.2f} s ({1e3 * s / args.points:.0f} ms per point); "
          f"{args.points} plain FOSM analyses: {b:.2f} s; ratio study / plain {s / b:.2f} (best of {args.repeat})")
    print(f"verdicts: {res.summary['verdicts']}; best point {res.summary['best']['point']}")


if __name__ == "__main__":
    main()
