"""Cost of a spring-arrangement design (``sepengine.design``) on the paper's case with a 20 mm
lateral CG offset, as ratios against baselines measured in the same run: one nominal run and one
FOSM (eqs 21-22, 2n+1 = 47 cases in one batch) of the same case.

    PYTHONPATH=. .venv/bin/python bench/design.py [--repeat 5]

Prints the best of ``--repeat`` wall times after a warm-up, for: nominal, FOSM, the continuous
search with nominal constraints (no verification), the search with FOSM constraints, the
catalogue greedy search (3 springs in the catalogue, 12 free), and the whole design with both
10,000-sample Monte Carlo verifications; each also as a multiple of the FOSM.  Nothing asserted.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable

from sepengine import statistics as S
from sepengine.analysis import run_analysis
from sepengine.case import AnalysisSpec, SeparationCase
from sepengine.examples import jeyakumar2006
from sepengine.nominal import run_nominal

REQ = [{"output": "body_rate_deg_s.ongoing", "max": 2.5}]
CATALOGUE = {"mode": "catalogue", "catalogue": [{"name": "soft", "stiffness_n_per_m": 8000.0},
                                                {"name": "mid", "stiffness_n_per_m": 9360.0},
                                                {"name": "stiff", "stiffness_n_per_m": 10800.0}]}


def best(fn: Callable[[], object], repeat: int) -> float:
    fn()
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    d = jeyakumar2006().model_dump(mode="json")
    d["bodies"]["ongoing"]["cg_y_m"]["nominal"] += 0.020
    case = SeparationCase.model_validate(d)

    def design(design: dict, **analysis: object) -> Callable[[], object]:
        spec = AnalysisSpec.model_validate({"method": "design", "design": design, "requirements": REQ, **analysis})
        return lambda: run_analysis(case, spec)

    rows = [
        ("nominal run (baseline)", lambda: run_nominal(case, history=False), args.repeat),
        ("FOSM, 47 cases (baseline)", lambda: S.analyze(case, AnalysisSpec(method="fosm")), args.repeat),
        ("design: SLSQP, nominal constraints", design({"verify": {"method": "none"}}), args.repeat),
        ("design: SLSQP, FOSM constraints", design({"constraints": "fosm", "verify": {"method": "none"}}), args.repeat),
        ("design: catalogue greedy (3 x 12)", design({"stiffness": CATALOGUE, "verify": {"method": "none"}}), args.repeat),
        ("design + 2 Monte Carlo 10,000", design({}, samples=10_000, seed=2006), max(1, args.repeat // 2)),
    ]
    print(f"load average before: {os.getloadavg()[0]:.1f} (2 cores shared with other sessions)")
    fosm_s = None
    for name, fn, n in rows:
        t = best(fn, n)
        fosm_s = t if name.startswith("FOSM") else fosm_s
        ratio = f"{t / fosm_s:8.1f} x FOSM" if fosm_s else ""
        print(f"{name:40s} {t:9.4f} s  {ratio}")
    print(f"load average after: {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
