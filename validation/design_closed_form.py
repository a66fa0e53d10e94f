"""The closed-form differential stiffness (sepengine.design.closed_form_stiffness) against the
engine, and the optimizer against the closed form: the numbers of docs/validation.md section 8.

    PYTHONPATH=. python validation/design_closed_form.py
"""

from __future__ import annotations

import numpy as np

from sepengine.analysis import run_analysis
from sepengine.case import AnalysisSpec, SeparationCase
from sepengine.design import closed_form_stiffness, seat_positions_m
from sepengine.examples import jeyakumar2006
from sepengine.nominal import run_nominal


def offset_case(pure: bool, on_axis: bool = False) -> SeparationCase:
    d = jeyakumar2006().model_dump(mode="json")
    d["bodies"]["ongoing"]["cg_y_m"]["nominal"] += 0.020
    if on_axis:
        d["bodies"]["ongoing"]["cg_x_m"]["nominal"] = d["bodies"]["ongoing"]["cg_y_m"]["nominal"] = 0.0
    if pure:
        for k in ("r_deg_s", "q_deg_s", "p_deg_s"):
            d["mission"][k]["nominal"] = 0.0
        d["integration"]["gravity_moment"] = False
    return SeparationCase.model_validate(d)


def with_k(case: SeparationCase, k: np.ndarray) -> SeparationCase:
    d = case.model_dump(mode="json")
    d["springs"]["overrides"] = [{"index": j, "stiffness_n_per_m": float(v)} for j, v in enumerate(k)]
    return SeparationCase.model_validate(d)


def nominal(case: SeparationCase) -> dict:
    r = run_nominal(case, history=False)
    f = r["final_state"]["ongoing"]
    return {"w_M": r["metrics"]["body_rate_deg_s"]["ongoing"], "w_S": r["metrics"]["body_rate_deg_s"]["spent"],
            "v_R": r["metrics"]["relative_velocity_m_s"], "r": f["r_deg_s"], "q": f["q_deg_s"], "p": f["p_deg_s"]}


def design(case: SeparationCase, **d: object) -> dict:
    d.setdefault("verify", {"method": "none"})
    return run_analysis(case, AnalysisSpec.model_validate({"method": "design", "design": d}))


def main() -> None:
    pure = offset_case(True)
    k_cf = closed_form_stiffness(pure)
    sp = pure.springs
    x, y = seat_positions_m(pure)
    X, Y = pure.bodies.ongoing.cg_x_m.nominal, pure.bodies.ongoing.cg_y_m.nominal
    formula = sp.stiffness_n_per_m.nominal * (1 + 2 * (X * x + Y * y) / sp.radius_m.nominal ** 2)
    opt = design(pure, start="current")
    k_opt = np.array([s["stiffness_n_per_m"] for s in opt["arrangement"]["springs"]])
    full = offset_case(False)
    des = design(full)
    k_full = np.array([s["stiffness_n_per_m"] for s in des["arrangement"]["springs"]])
    print(f"ongoing CG X = {X} m, Y = {Y} m, R = {sp.radius_m.nominal} m, kappa = {sp.stiffness_n_per_m.nominal} N/m")
    print(f"closed form vs kappa (1 + 2 (X x + Y y)/R^2): max rel diff {np.max(np.abs(k_cf / formula - 1)):.1e}")
    print(f"force centroid of the closed form: ({np.sum(k_cf * x) / k_cf.sum():.6g}, {np.sum(k_cf * y) / k_cf.sum():.6g}) m")
    print("| spring | azimuth, deg | closed form, N/m | SLSQP from equal springs, N/m | full case design, N/m |")
    print("|---|---|---|---|---|")
    for j in range(sp.count):
        print(f"| {j} | {sp.azimuth_deg(j):g} | {k_cf[j]:.2f} | {k_opt[j]:.2f} | {k_full[j]:.2f} |")
    print(f"SLSQP from equal springs: max |k/k_cf - 1| = {np.max(np.abs(k_opt / k_cf - 1)):.4f}, "
          f"{opt['optimizer']['iterations']} iterations, {opt['optimizer']['evaluations']} cases")
    rows = [("pure offset, equal springs", nominal(pure)),
            ("pure offset, closed form", nominal(with_k(pure, k_cf))),
            ("pure offset, SLSQP from equal springs", nominal(with_k(pure, k_opt))),
            ("pure case with the CG on the axis (the floor)", nominal(offset_case(True, on_axis=True))),
            ("paper's case + 20 mm, equal springs", nominal(full)),
            ("paper's case + 20 mm, closed form", nominal(with_k(full, closed_form_stiffness(full)))),
            ("paper's case + 20 mm, design (SLSQP)", nominal(with_k(full, k_full)))]
    print("| case | ongoing \\|omega\\|, deg/s | r, q, p, deg/s | spent \\|omega\\|, deg/s | v_R, m/s |")
    print("|---|---|---|---|---|")
    for name, v in rows:
        print(f"| {name} | {v['w_M']:.4g} | {v['r']:.3g}, {v['q']:.3g}, {v['p']:.3g} | {v['w_S']:.4g} | {v['v_R']:.7f} |")


if __name__ == "__main__":
    main()
