"""Spring-arrangement design (``sepengine.design``): the closed-form differential stiffness
against the engine, the optimizer against the closed form, the catalogue searches, and the
issue's done-when on the paper's case with a 20 mm lateral CG offset."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from pydantic import ValidationError

from sepengine import design as D
from sepengine.analysis import run_analysis
from sepengine.case import AnalysisSpec, SeparationCase
from sepengine.examples import jeyakumar2006
from sepengine.montecarlo import Cancelled
from sepengine.nominal import run_nominal
from sepengine.report import DesignReport, parse_report

OFFSET_M = 0.020


def _offset_case(pure: bool, **cg: float) -> SeparationCase:
    """The paper's case with 20 mm more lateral CG offset on the satellite; ``pure``: no initial
    rates and no gravity-gradient moment, so the springs' moment is the only one (the closed form's
    premise)."""
    d = jeyakumar2006().model_dump(mode="json")
    d["bodies"]["ongoing"]["cg_y_m"]["nominal"] += OFFSET_M
    for k, v in cg.items():
        d["bodies"]["ongoing"][k]["nominal"] = v
    if pure:
        for k in ("r_deg_s", "q_deg_s", "p_deg_s"):
            d["mission"][k]["nominal"] = 0.0
        d["integration"]["gravity_moment"] = False
    return SeparationCase.model_validate(d)


def _with_stiffness(case: SeparationCase, k: np.ndarray) -> SeparationCase:
    d = case.model_dump(mode="json")
    d["springs"]["overrides"] = [{"index": j, "stiffness_n_per_m": float(v)} for j, v in enumerate(k)]
    return SeparationCase.model_validate(d)


def _tip_off(case: SeparationCase) -> float:
    return float(run_nominal(case, history=False)["metrics"]["body_rate_deg_s"]["ongoing"])


def _design(case: SeparationCase, **design: object) -> dict:
    design.setdefault("verify", {"method": "none"})
    return run_analysis(case, AnalysisSpec.model_validate({"method": "design", "design": design}))


def _floor() -> float:
    """The engine's numerical floor for this case: the tip-off with the CG on the axis and equal
    springs (no moment at all), which is round-off only."""
    return _tip_off(_offset_case(True, cg_x_m=0.0, cg_y_m=0.0))


def test_closed_form_is_the_evenly_spaced_formula_and_balances_the_moment() -> None:
    case = _offset_case(True)
    k = D.closed_form_stiffness(case)
    sp = case.springs
    x, y = D.seat_positions_m(case)
    X, Y = case.bodies.ongoing.cg_x_m.nominal, case.bodies.ongoing.cg_y_m.nominal
    k0, r = sp.stiffness_n_per_m.nominal, sp.radius_m.nominal
    np.testing.assert_allclose(k, k0 * (1.0 + 2.0 * (X * x + Y * y) / r**2), rtol=1e-12)
    assert k.sum() == pytest.approx(sp.count * k0, rel=1e-14)
    # the force centroid (common stroke) is the CG
    assert np.sum(k * x) / k.sum() == pytest.approx(X, abs=1e-15)
    assert np.sum(k * y) / k.sum() == pytest.approx(Y, abs=1e-15)


def test_closed_form_zeroes_the_engine_tip_off() -> None:
    case = _offset_case(True)
    before = _tip_off(case)
    after = _tip_off(_with_stiffness(case, D.closed_form_stiffness(case)))
    floor = _floor()
    assert before > 3.0  # 38.2 mm offset: about 3.39 deg/s
    assert floor < 1e-13
    assert after < max(10.0 * floor, 1e-13), (after, floor)


def test_closed_form_with_uneven_azimuths_and_some_springs_fixed() -> None:
    d = _offset_case(True).model_dump(mode="json")
    d["springs"]["azimuths_deg"] = [3.0, 25.0, 70.0, 95.0, 118.0, 160.0, 183.0, 200.0, 250.0, 268.0, 300.0, 341.0]
    d["springs"]["stroke_m"]["nominal"] = 0.09
    case = SeparationCase.model_validate(d)
    free = [0, 2, 4, 6, 8, 10]
    k = D.closed_form_stiffness(case, free)
    k0 = case.springs.stiffness_n_per_m.nominal
    assert all(k[j] == k0 for j in range(12) if j not in free)
    assert k.sum() == pytest.approx(12 * k0, rel=1e-13)
    assert _tip_off(case) > 1.0
    assert _tip_off(_with_stiffness(case, k)) < max(10.0 * _floor(), 1e-13)


def test_optimizer_from_equal_springs_lands_near_the_closed_form() -> None:
    case = _offset_case(True)
    r = _design(case, start="current")
    k = np.array([s["stiffness_n_per_m"] for s in r["arrangement"]["springs"]])
    closed = D.closed_form_stiffness(case)
    x, y = D.seat_positions_m(case)
    assert r["objective"]["after"] < 1e-6
    assert r["optimizer"]["converged"] and r["optimizer"]["method"] == "SLSQP"
    assert k.sum() == pytest.approx(closed.sum(), rel=1e-9)  # total kept
    # on the zero-moment set (the conditions of the closed form) ...
    assert np.sum(k * y) / k.sum() == pytest.approx(case.bodies.ongoing.cg_y_m.nominal, abs=1e-6)
    assert np.sum(k * x) / k.sum() == pytest.approx(case.bodies.ongoing.cg_x_m.nominal, abs=1e-6)
    # ... and near its minimum-norm point (the set is 9-dimensional; SLSQP's path ends 6 % away)
    assert np.max(np.abs(k / closed - 1.0)) < 0.10
    # from the closed form the optimizer has nothing to do
    r2 = _design(case)
    assert r2["objective"]["after"] < max(10.0 * _floor(), 1e-13)
    assert r2["objective"]["closed_form"] == pytest.approx(r2["objective"]["after"], abs=1e-13)


def test_free_azimuths_and_free_count() -> None:
    case = _offset_case(True)
    r = _design(case, start="current", azimuths={"mode": "free", "max_shift_deg": 10.0})
    assert r["objective"]["after"] < 1e-6
    moved = [abs(s["azimuth_deg"] - s["azimuth_deg_before"]) for s in r["arrangement"]["springs"]]
    assert max(moved) > 0.01 and max(moved) <= 10.0 + 1e-9
    designed = SeparationCase.model_validate(r["designed_case"])
    assert _tip_off(designed) == pytest.approx(r["objective"]["after"], abs=1e-12)
    r = _design(case, counts=[6, 12])
    assert r["optimizer"]["counts_tried"] == [6, 12]
    assert r["arrangement"]["count"] in (6, 12) and r["objective"]["after"] < 1e-9


def test_catalogue_enumeration_is_the_catalogue_optimum() -> None:
    case = _offset_case(True)
    cat = {"mode": "catalogue", "catalogue": [{"name": "soft", "stiffness_n_per_m": 8000.0},
                                              {"name": "mid", "stiffness_n_per_m": 9360.0},
                                              {"name": "stiff", "stiffness_n_per_m": 10800.0}]}
    free = [1, 3, 8, 10]
    r = _design(case, stiffness=cat, free_springs=free)
    assert r["optimizer"]["method"].startswith("enumerate (3^4 = 81")
    assert r["optimizer"]["evaluations"] == 81
    # an independent path: every assignment as a validated case through run_nominal
    values = {"soft": 8000.0, "mid": 9360.0, "stiff": 10800.0}
    best = math.inf
    for combo in itertools.product(values.values(), repeat=len(free)):
        k = np.full(12, 9360.0)
        k[free] = combo
        best = min(best, _tip_off(_with_stiffness(case, k)))
    assert r["objective"]["after"] == pytest.approx(best, rel=1e-12)
    assert [s["catalogue"] for s in r["arrangement"]["springs"] if s["free"]] != [None] * 4


def test_catalogue_greedy_improves_on_the_rounded_closed_form() -> None:
    case = _offset_case(True)
    cat = {"mode": "catalogue", "catalogue": [{"name": "soft", "stiffness_n_per_m": 8000.0},
                                              {"name": "mid", "stiffness_n_per_m": 9360.0},
                                              {"name": "stiff", "stiffness_n_per_m": 10800.0}]}
    r = _design(case, stiffness=cat)
    opt = r["optimizer"]
    assert opt["method"].startswith("greedy")  # 3^12 > ENUMERATE_LIMIT
    assert opt["history"][-1] <= opt["history"][0]
    assert r["objective"]["after"] < 0.2 < r["objective"]["before"]
    assert opt["evaluations"] > 264  # at least one batch of pair swaps
    assert all(s["catalogue"] in ("soft", "mid", "stiff") for s in r["arrangement"]["springs"])
    assert "no single or pair swap improves" in opt["message"]
    # a local optimum: no single swap and no pair swap does better
    k = np.array([s["stiffness_n_per_m"] for s in r["arrangement"]["springs"]])
    values = (8000.0, 9360.0, 10800.0)
    for j in range(12):
        for v in values:
            if v != k[j]:
                kk = k.copy()
                kk[j] = v
                assert _tip_off(_with_stiffness(case, kk)) >= r["objective"]["after"] * (1 - 1e-9)
    rng = np.random.default_rng(1)
    for _ in range(40):  # a sample of the 264 pair swaps, through validated cases
        j, i = rng.choice(12, 2, replace=False)
        kk = k.copy()
        kk[j] = rng.choice([v for v in values if v != k[j]])
        kk[i] = rng.choice([v for v in values if v != k[i]])
        assert _tip_off(_with_stiffness(case, kk)) >= r["objective"]["after"] * (1 - 1e-9)


def test_done_when_paper_case_with_a_20_mm_offset() -> None:
    """Issue 16: a design for a 20 mm lateral CG offset returns a case version whose nominal
    tip-off is below 0.05 deg/s and whose Monte Carlo meets the requirement with its confidence.
    The requirement (|omega| of the satellite <= 2.5 deg/s at 0.99865, 95 %): the 0 +- 2 deg/s
    (3 sigma) separation disturbance alone puts the 99.865 % point of a zero-offset design near
    2.2 deg/s, so 2 deg/s cannot be met by any spring arrangement; the original case (nominal
    3.4 deg/s) fails 2.5 by far."""
    case = _offset_case(False)
    spec = AnalysisSpec.model_validate({
        "method": "design", "samples": 10_000, "seed": 2006,
        "requirements": [{"output": "body_rate_deg_s.ongoing", "max": 2.5},
                         {"output": "relative_velocity_m_s", "min": 0.9, "max": 1.1}]})
    r = run_analysis(case, spec)
    assert r["status"] == "ok" and r["method"] == "design"
    assert r["objective"]["before"] > 3.0
    assert r["objective"]["after"] < 0.05
    designed = SeparationCase.model_validate(r["designed_case"])
    assert _tip_off(designed) == pytest.approx(r["objective"]["after"], rel=1e-12)
    after = r["verification"]["after"]
    before = r["verification"]["before"]
    assert after["method"] == "montecarlo" and after["seed"] == 2006 and after["samples"] == 10_000
    tip = [v for v in after["requirements"] if v["output"] == "body_rate_deg_s.ongoing"][0]
    assert tip["verdict"] == "met" and tip["basis"] == "montecarlo"
    assert tip["montecarlo"]["interval"][1] <= 1.0 - tip["probability"]  # the stated confidence's bound
    assert [v for v in before["requirements"] if v["output"] == "body_rate_deg_s.ongoing"][0]["verdict"] == "not met"
    assert r["met"] is True and r["requirements"] == after["requirements"]
    # the separation velocity is kept (total stiffness kept)
    assert r["nominal_after"]["relative_velocity_m_s"] == pytest.approx(r["nominal_before"]["relative_velocity_m_s"],
                                                                        rel=1e-5)
    rep = parse_report(r)
    assert isinstance(rep, DesignReport)
    assert rep.model_dump(mode="json") == r


def test_design_refusals_name_the_field() -> None:
    case = _offset_case(True)
    with pytest.raises(ValidationError, match="design"):
        AnalysisSpec.model_validate({"method": "fosm", "design": {}})
    with pytest.raises(ValidationError, match="lower_n_per_m"):
        AnalysisSpec.model_validate({"method": "design", "design": {"stiffness": {"lower_n_per_m": 9e3,
                                                                                  "upper_n_per_m": 8e3}}})
    bad = [({"free_springs": [12]}, "free_springs.0"), ({"objective": "nope"}, "objective"),
           ({"stiffness": {"mode": "catalogue", "catalogue": [{"name": "c", "force_curve": [[0, 1], [0.1, 10]]}]}},
            "stiffness.catalogue")]
    for design, field in bad:
        spec = AnalysisSpec.model_validate({"method": "design", "design": design})
        assert D.check_design(case, spec)[0][0] == field
        with pytest.raises(ValueError, match=f"analysis.design.{field}"):
            run_analysis(case, spec)


def test_cancel_stops_the_design() -> None:
    with pytest.raises(Cancelled):
        run_analysis(_offset_case(True), AnalysisSpec(method="design"), should_cancel=lambda: True)


def test_fosm_margins_are_the_engines_fosm_band() -> None:
    """The FOSM constraint of a candidate is the FOSM analysis of that candidate: at the default
    probability (before the safety factor) a norm's quantile is its band's upper end and an
    ordinary output's mean - 3 std its band's lower end."""
    from sepengine import statistics as S

    case = _offset_case(False)
    reqs = [AnalysisSpec.model_validate({"requirements": [{"output": "body_rate_deg_s.ongoing", "max": 5.0},
                                                          {"output": "gap_m", "min": 0.01}]}).requirements][0]
    fr = D._frame(case, D._free(case, AnalysisSpec(method="design").design))  # type: ignore[arg-type]
    old = D.FOSM_SAFETY
    try:
        D.FOSM_SAFETY = 1.0
        g = D._fosm_margins(fr, fr.base, reqs)[0]
    finally:
        D.FOSM_SAFETY = old
    stats = S.analyze(case, AnalysisSpec(method="fosm"))["statistics"]
    # a norm's quantile comes from norm_band's Newton iteration (XTOL = 1e-7 of the spread), here
    # started from the band's mean -+ 3 std and there from the bracket's middle: equal to its tolerance
    assert 5.0 - 6.0 * g[0] == pytest.approx(stats["body_rate_deg_s.ongoing"]["upper"], rel=1e-7)
    assert 0.01 + 1.01 * g[1] == pytest.approx(stats["gap_m"]["lower"], rel=1e-9)


def test_fosm_constraints_hold_the_requirement_under_the_tolerances() -> None:
    """A requirement that binds (the satellite's yaw rate r >= 0.05 deg/s, while the objective
    wants every rate zero), without the 2 deg/s disturbance: held nominally the design sits on
    the bound (FOSM: not met, half the cases below); held by FOSM it keeps 3 sigma of margin."""
    d = _offset_case(False).model_dump(mode="json")
    d["mission"]["disturbance_rate_deg_s"]["tolerance"] = 0.0
    case = SeparationCase.model_validate(d)
    req = [{"output": "ongoing.r_deg_s", "min": 0.05}]
    runs = {}
    for how in ("nominal", "fosm"):
        runs[how] = run_analysis(case, AnalysisSpec.model_validate({
            "method": "design", "requirements": req,
            "design": {"constraints": how, "verify": {"method": "fosm", "original": False}}}))
    nom, fos = runs["nominal"], runs["fosm"]
    r_nom, r_fos = nom["final_state"]["ongoing"]["r_deg_s"], fos["final_state"]["ongoing"]["r_deg_s"]
    assert r_nom == pytest.approx(0.05, abs=1e-5)
    assert nom["requirements"][0]["verdict"] == "not met"
    assert fos["requirements"][0]["verdict"] == "met"
    f = fos["requirements"][0]["fosm"]
    assert 3.0 <= f["beta"] < 3.2  # on the (safety-tightened) FOSM bound, not far beyond it
    assert r_fos > r_nom + 2.5 * f["std"]
    assert fos["objective"]["after"] > nom["objective"]["after"]
    assert fos["freedom"]["constraints"] == "the requirements at their probability by FOSM"


def test_force_curve_catalogue_on_the_plunger_example() -> None:
    """A catalogue of force curves (the plunger model of ``smallsat_ring``): each candidate packed
    as a case; the enumeration's optimum equals an independent search over validated cases."""
    from sepengine.examples import SMALLSAT_RING_CURVE, smallsat_ring

    case = smallsat_ring()
    scales = {"soft": 0.85, "std": 1.0, "hard": 1.15}
    cat = {"mode": "catalogue", "catalogue": [{"name": n, "force_curve": [[x, f * s] for x, f in SMALLSAT_RING_CURVE]}
                                              for n, s in scales.items()]}
    free = [0, 2, 4]
    r = _design(case, stiffness=cat, free_springs=free)
    assert r["optimizer"]["evaluations"] == 27 and r["optimizer"]["start"] == "none (every assignment)"
    best = math.inf
    for combo in itertools.product(scales.values(), repeat=3):
        d = case.model_dump(mode="json")
        d["springs"]["overrides"] = [{"index": j, "force_curve": [[x, f * s] for x, f in SMALLSAT_RING_CURVE]}
                                     for j, s in zip(free, combo)]
        best = min(best, _tip_off(SeparationCase.model_validate(d)))
    assert r["objective"]["after"] == pytest.approx(best, rel=1e-12)
    assert r["objective"]["after"] < r["objective"]["before"]
    chosen = [s["catalogue"] for s in r["arrangement"]["springs"]]
    assert all(chosen[j] in scales for j in free) and all(chosen[j] is None for j in (1, 3, 5))
    assert _tip_off(SeparationCase.model_validate(r["designed_case"])) == pytest.approx(best, rel=1e-12)


def test_the_designed_case_changes_only_the_free_springs() -> None:
    case = _offset_case(True)
    free = [0, 3, 6, 9]
    r = _design(case, free_springs=free)
    designed = SeparationCase.model_validate(r["designed_case"])
    assert sorted(o.index for o in designed.springs.overrides) == free
    for j in range(12):
        if j not in free:
            assert designed.springs.spring_value(j, "stiffness_n_per_m") == case.springs.spring_value(j, "stiffness_n_per_m")
    # 4 free springs meet the 3 conditions of the closed form (total, two moment components)
    assert r["objective"]["after"] < 1e-9
    assert designed.name == "jeyakumar2006 (design)" and "designed by sepengine" in designed.description
