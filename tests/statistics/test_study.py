"""Design studies (sepengine.study): the designs against their defining properties, a point's case,
field-naming errors, the rows of a FOSM study of the paper's case, and the physics of the response."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from sepengine import study as S
from sepengine.case import SeparationCase
from sepengine.nominal import run_nominal


def _spec(**kw) -> S.StudySpec:
    base = {"name": "t", "design": "sobol", "points": 16, "seed": 7,
            "variables": [{"path": "bodies.ongoing.cg_y_m", "lower": -0.02, "upper": 0.03},
                          {"path": "springs.stiffness_n_per_m[3]", "lower": 8000.0, "upper": 11000.0}]}
    base.update(kw)
    return S.StudySpec.model_validate(base)


# ----------------------------------------------------------------------------- designs


@pytest.mark.parametrize("design", ["sobol", "lhs"])
def test_points_repeat_from_the_seed_and_lie_within_bounds(design) -> None:
    a = S.design_points(_spec(design=design, points=32, seed=11))
    b = S.design_points(_spec(design=design, points=32, seed=11))
    c = S.design_points(_spec(design=design, points=32, seed=12))
    assert a.shape == (32, 2)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    assert np.all(a[:, 0] >= -0.02) and np.all(a[:, 0] <= 0.03)
    assert np.all(a[:, 1] >= 8000.0) and np.all(a[:, 1] <= 11000.0)


def test_an_omitted_seed_is_chosen_and_stored() -> None:
    s = _spec(seed=None)
    assert isinstance(s.seed, int)
    again = S.StudySpec.model_validate(s.model_dump(mode="json"))
    assert again.seed == s.seed
    np.testing.assert_array_equal(S.design_points(again), S.design_points(s))


@pytest.mark.parametrize("design", ["sobol", "lhs"])
def test_every_stratum_of_every_variable_holds_one_point(design) -> None:
    # Sobol at 2^m points and a Latin hypercube both put exactly one point in each of the n
    # equal strata of every variable (one-dimensional balance)
    n = 64
    spec = _spec(design=design, points=n, seed=3,
                 variables=[{"path": "bodies.ongoing.cg_y_m", "lower": 0.0, "upper": 1.0},
                            {"path": "bodies.ongoing.cg_x_m", "lower": 0.0, "upper": 1.0},
                            {"path": "bodies.spent.mass_kg", "lower": 0.0, "upper": 1.0}])
    u = S.design_points(spec)
    for j in range(3):
        np.testing.assert_array_equal(np.sort(np.floor(u[:, j] * n).astype(int)), np.arange(n))


def test_sobol_balances_the_elementary_boxes() -> None:
    # a (0, m, 2) net in base 2: every box of 4 x 4 strata of a 16-point 2-d Sobol design holds one
    u = S.design_points(_spec(points=16, variables=[{"path": "bodies.ongoing.cg_y_m", "lower": 0, "upper": 1},
                                                     {"path": "bodies.ongoing.cg_x_m", "lower": 0, "upper": 1}]))
    cells = {(int(a * 4), int(b * 4)) for a, b in u}
    assert len(cells) == 16


def test_sobol_needs_a_power_of_two() -> None:
    with pytest.raises(ValidationError, match="power of two.*use 16 or 32"):
        _spec(points=20)


def test_grid_counts_and_orders_its_levels() -> None:
    spec = _spec(design="grid", points=None, levels=[3, 4])
    pts = S.design_points(spec)
    assert spec.size == 12 and pts.shape == (12, 2)
    assert sorted(set(pts[:, 0])) == pytest.approx([-0.02, 0.005, 0.03])
    assert len(set(pts[:, 1])) == 4
    assert list(pts[:4, 0]) == [-0.02] * 4  # the first variable varies slowest
    explicit = _spec(design="grid", points=None, levels=None,
                     variables=[{"path": "bodies.ongoing.cg_y_m", "levels": [0.0, 0.01]},
                                {"path": "springs.azimuth_deg[2]", "lower": 50.0, "upper": 70.0}])
    assert explicit.size == 2 * S.DEFAULT_GRID_LEVELS


def test_limits_and_consistency_name_the_field() -> None:
    with pytest.raises(ValidationError) as e:
        _spec(design="grid", points=None, levels=[40, 40])
    assert "levels" in str(e.value) and str(S.MAX_STUDY_POINTS) in str(e.value)
    with pytest.raises(ValidationError, match="each path once"):
        _spec(variables=[{"path": "bodies.ongoing.cg_y_m", "lower": 0, "upper": 1}] * 2)
    with pytest.raises(ValidationError) as e:
        _spec(variables=[{"path": "bodies.ongoing.cg_y_m", "lower": 1.0, "upper": 0.0}])
    assert e.value.errors()[0]["loc"][:2] == ("variables", 0)
    with pytest.raises(ValidationError, match="points"):
        _spec(design="lhs", points=None)
    with pytest.raises(ValidationError, match="samples exceed"):
        _spec(points=1024, analysis={"method": "montecarlo", "samples": 100_000})


# ----------------------------------------------------------------------------- point cases


def test_point_case_sets_the_nominal_and_keeps_the_tolerance(paper_case: SeparationCase) -> None:
    spec = _spec(variables=[{"path": "bodies.ongoing.cg_y_m", "lower": 0, "upper": 0.05},
                            {"path": "bodies.spent.izz_kg_m2", "lower": 3000, "upper": 4000},
                            {"path": "springs.stiffness_n_per_m[3]", "lower": 8000, "upper": 11000},
                            {"path": "springs.azimuth_deg[2]", "lower": 50, "upper": 70},
                            {"path": "mission.disturbance_rate_deg_s", "lower": 0, "upper": 1}])
    pc = S.point_case(paper_case, spec, [0.025, 3500.0, 10000.0, 65.0, 0.5])
    on, sp = pc.bodies.ongoing, pc.bodies.spent
    assert on.cg_y_m.nominal == 0.025 and on.cg_y_m.tolerance == paper_case.bodies.ongoing.cg_y_m.tolerance
    assert sp.izz_kg_m2.nominal == 3500.0 and sp.izz_kg_m2.tolerance_kind == "percent"
    assert sp.izz_kg_m2.tolerance_abs == pytest.approx(350.0)  # 10 % of the new nominal
    assert pc.springs.spring_value(3, "stiffness_n_per_m") == 10000.0
    assert pc.springs.spring_value(4, "stiffness_n_per_m") == 9360.0
    assert pc.springs.azimuth_deg(2) == 65.0 and pc.springs.azimuth_deg(3) == pytest.approx(90.0)
    assert pc.mission.disturbance_rate_deg_s.nominal == 0.5
    assert pc.mission.disturbance_rate_deg_s.tolerance == 2.0
    # the original case is untouched
    assert paper_case.bodies.ongoing.cg_y_m.nominal == 0.0182 and not paper_case.springs.overrides


def test_an_impossible_point_is_that_points_error(paper_case: SeparationCase) -> None:
    spec = _spec(variables=[{"path": "bodies.ongoing.izz_kg_m2", "lower": 100, "upper": 2000}])
    with pytest.raises(S.PointError) as e:
        S.point_case(paper_case, spec, [2000.0], index=5)  # 663 + 769 < 2000: triangle inequality
    assert e.value.index == 5
    assert e.value.problems[0]["field"].startswith("bodies.ongoing")
    assert "triangle" in str(e.value)


def test_check_study_names_the_bad_field(paper_case: SeparationCase) -> None:
    S.check_study(paper_case, _spec())
    bad = _spec(variables=[{"path": "bodies.ongoing.cg_y_m", "lower": 0, "upper": 1},
                           {"path": "bodies.ongoing.colour", "lower": 0, "upper": 1}])
    with pytest.raises(S.StudyError) as e:
        S.check_study(paper_case, bad)
    assert e.value.field == "variables.1.path" and str(e.value).startswith("variables.1.path: ")
    with pytest.raises(S.StudyError, match="12 springs"):
        S.check_study(paper_case, _spec(variables=[{"path": "springs.azimuth_deg[12]", "lower": 0, "upper": 1}]))
    with pytest.raises(S.StudyError) as e:
        S.check_study(paper_case, _spec(analysis={"requirements": [{"output": "body_rate_deg_s.ongoing", "max": 2},
                                                                   {"output": "tip_off", "max": 2}]}))
    assert e.value.field == "analysis.requirements.1.output"
    with pytest.raises(S.StudyError) as e:
        S.check_study(paper_case, _spec(outputs=["gap_m", "gap_mm"]))
    assert e.value.field == "outputs.1"


def test_curve_springs_offer_their_curve_factor_not_a_stiffness() -> None:
    from sepengine.examples import smallsat_ring

    paths = S.settable_paths(smallsat_ring())
    assert "springs.force_curve_scale[2]" in paths and "springs.azimuth_deg[5]" in paths
    assert not any(p.startswith("springs.stiffness_n_per_m") for p in paths)
    assert paths["springs.azimuth_deg[1]"].nominal == pytest.approx(90.0)
    assert paths["springs.azimuth_deg[1]"].unit == "deg"


# ----------------------------------------------------------------------------- rows of the paper's case


@pytest.fixture(scope="module")
def fosm_study(paper_case: SeparationCase) -> S.StudyResult:
    # tip-off <= 3.5 deg/s at 99.865 %: met near the axis, not met at the largest CG offsets
    spec = S.StudySpec.model_validate({
        "name": "cg and stiffness", "design": "sobol", "points": 8, "seed": 2006,
        "variables": [{"path": "bodies.ongoing.cg_y_m", "lower": -0.02, "upper": 0.03},
                      {"path": "springs.stiffness_n_per_m[3]", "lower": 8000.0, "upper": 11000.0}],
        "analysis": {"method": "fosm", "requirements": [{"output": "body_rate_deg_s.ongoing", "max": 3.5}]}})
    return S.run_study(paper_case, spec, keep_reports=True)


def test_a_fosm_study_gives_a_verdict_per_point(fosm_study: S.StudyResult) -> None:
    rows = fosm_study.rows
    assert [r["point"] for r in rows] == list(range(8))
    assert all(r["status"] == "ok" for r in rows)
    verdicts = [r["requirements.0.verdict"] for r in rows]
    assert set(verdicts) == {"met", "not met"}
    for r, rep in zip(rows, fosm_study.reports):
        assert rep is not None
        stat = rep["statistics"]["body_rate_deg_s.ongoing"]
        assert r["body_rate_deg_s.ongoing.mean"] == stat["mean"]
        assert r["body_rate_deg_s.ongoing.std"] == stat["std"]
        assert r["requirements.0.verdict"] == rep["requirements"][0]["verdict"]
        # the margin is the bound minus the 99.865 % point (the norm's band edge) and its sign is the verdict
        assert r["requirements.0.margin"] == pytest.approx(3.5 - stat["upper"])
        assert (r["requirements.0.margin"] >= 0) == (r["requirements.0.verdict"] == "met")
        assert r["verdict"] == r["requirements.0.verdict"]
    best = fosm_study.summary["best"]
    assert best["objective"] == "requirements.0.margin"
    assert best["value"] == max(r["requirements.0.margin"] for r in rows)


def test_the_table_has_units_and_every_point(fosm_study: S.StudyResult, paper_case: SeparationCase) -> None:
    cols = {c.key: c for c in S.study_table(fosm_study.spec, fosm_study.rows, paper_case)}
    assert cols["bodies.ongoing.cg_y_m"].header == "bodies.ongoing.cg_y_m (m)"
    assert cols["springs.stiffness_n_per_m[3]"].unit == "N/m"
    assert cols["body_rate_deg_s.ongoing.std"].header == "ongoing body rate |omega|, FOSM std (deg/s)"
    assert "clearance.interface_rim_0deg.min_m.mean" in cols
    assert cols["requirements.0.margin"].unit == "deg/s"
    text = S.table_csv(fosm_study.spec, fosm_study.rows, paper_case)
    lines = text.splitlines()
    assert len(lines) == 9
    assert lines[0].startswith("point [point],status [status],reason [reason],bodies.ongoing.cg_y_m (m) [")


def test_a_failed_point_is_a_row_not_a_crash(paper_case: SeparationCase) -> None:
    spec = S.StudySpec.model_validate({
        "name": "inertia", "design": "grid", "seed": 1,
        "variables": [{"path": "bodies.ongoing.izz_kg_m2", "levels": [800.0, 2000.0]}],
        "analysis": {"requirements": [{"output": "body_rate_deg_s.ongoing", "max": 3.5}]}})
    res = S.run_study(paper_case, spec)
    assert [r["status"] for r in res.rows] == ["ok", "invalid"]
    bad = res.rows[1]
    assert "triangle" in bad["reason"] and bad["body_rate_deg_s.ongoing.nominal"] is None
    assert bad["requirements.0.verdict"] is None and bad["verdict"] is None
    assert res.summary["status"] == {"ok": 1, "invalid": 1} and res.summary["best"]["point"] == 0


def test_tip_off_grows_with_the_cg_offset(paper_case: SeparationCase) -> None:
    # eq (15): the springs push along the roll axis through the seat ring's centre, so a lateral CG
    # offset e gives a moment F e: the tip-off rate grows with |e| (nearly linearly, the other
    # sources - the initial rates and cg_x - adding as vectors)
    spec = S.StudySpec.model_validate({"name": "cg", "design": "grid", "levels": 6,
                                       "variables": [{"path": "bodies.ongoing.cg_y_m", "lower": 0.005,
                                                      "upper": 0.03}]})
    seen: list[float] = []
    rows = S.run_study(paper_case, spec, progress=seen.append).rows
    assert seen == sorted(seen) and seen[-1] == 1.0 and len(seen) >= 6  # within points and after each
    rate = np.array([r["body_rate_deg_s.ongoing.nominal"] for r in rows])
    assert np.all(np.diff(rate) > 0)
    slope = np.diff(rate) / 0.005
    assert slope.max() / slope.min() < 1.1  # nearly linear in e
    # and the row's value is the nominal run's own
    pc = S.point_case(paper_case, spec, [0.03])
    assert rate[-1] == pytest.approx(run_nominal(pc, history=False)["metrics"]["body_rate_deg_s"]["ongoing"], rel=1e-12)


def test_cancelling_leaves_the_rest_cancelled(paper_case: SeparationCase) -> None:
    spec = S.StudySpec.model_validate({"name": "c", "design": "lhs", "points": 5, "seed": 1,
                                       "variables": [{"path": "bodies.ongoing.cg_y_m", "lower": 0, "upper": 0.01}]})
    asked = []

    def cancel() -> bool:
        asked.append(1)
        return len(asked) > 2

    res = S.run_study(paper_case, spec, should_cancel=cancel)
    assert res.cancelled
    assert [r["status"] for r in res.rows] == ["ok", "ok", "cancelled", "cancelled", "cancelled"]
    assert math.isfinite(res.rows[1]["body_rate_deg_s.ongoing.nominal"])


def test_monte_carlo_points_read_the_quantile_their_requirement_asks_for(paper_case: SeparationCase) -> None:
    from sepengine import statistics

    spec = S.StudySpec.model_validate({
        "name": "mc", "design": "grid", "levels": 2, "seed": 5,
        "variables": [{"path": "bodies.ongoing.cg_y_m", "lower": 0.0, "upper": 0.02}],
        "analysis": {"method": "montecarlo", "samples": 1000,
                     "requirements": [{"output": "body_rate_deg_s.ongoing", "max": 3.0, "probability": 0.99},
                                      {"output": "relative_velocity_m_s", "min": 0.5}]}})
    assert spec.analysis.seed is not None  # derived from the study's seed: the study repeats
    res = S.run_study(paper_case, spec, keep_reports=True)
    a, b = res.rows
    # common random numbers: every point draws the same samples, so the spent body (which the
    # ongoing body's CG does not move before release) has the same statistics at both points
    assert a["body_rate_deg_s.spent.mean"] == pytest.approx(b["body_rate_deg_s.spent.mean"], rel=1e-9)
    for row, rep, x in zip(res.rows, res.reports, res.points):
        assert rep is not None
        assert row["body_rate_deg_s.ongoing.upper"] == rep["statistics"]["body_rate_deg_s.ongoing"]["upper"]
        # P = 0.99 is not the tails' 99.865 %: read off the histogram, within a bin of the samples' own quantile
        pc = S.point_case(paper_case, spec, x)
        plan = statistics.plan_montecarlo(pc, int(rep["samples"]), int(rep["seed"]), rep["sampling"])
        values = []
        for k in range(plan.blocks):
            lo, hi = plan.block_range(k)
            values += list(statistics.sample_table(plan, lo, hi - lo)["body_rate_deg_s.ongoing"])
        edges = rep["histograms"]["body_rate_deg_s.ongoing"]["edges"]
        q99 = float(np.quantile([v for v in values if v is not None], 0.99))
        assert row["requirements.0.value"] == pytest.approx(q99, abs=edges[1] - edges[0])
        assert row["requirements.0.margin"] == pytest.approx(3.0 - row["requirements.0.value"])
        # the default probability is the exact lower tail of the one-sided minimum
        assert row["requirements.1.value"] == rep["statistics"]["relative_velocity_m_s"]["lower"]
        assert row["requirements.0.violation_upper"] == rep["requirements"][0]["montecarlo"]["interval"][1]
    assert a["requirements.0.verdict"] == "met" and b["requirements.0.verdict"] == "not met"
    assert b["verdict"] == "not met"


def test_one_stiffer_spring_cancels_the_cg_offset_where_the_closed_form_says(paper_case: SeparationCase) -> None:
    # the paper's conclusion: differential stiffness can cancel the CG offset's moment.  Spring 9
    # (azimuth 270 deg) sits at y = +r; with the other 11 at k, the springs' force centroid is at
    # y_c = r (k9 - k) / (11 k + k9), on the CG (cg_y) for k9 = k (r + 11 cg_y) / (r - cg_y)
    k, r = 9360.0, paper_case.springs.radius_m.nominal
    cg_y = paper_case.bodies.ongoing.cg_y_m.nominal
    assert paper_case.springs.azimuth_deg(9) == pytest.approx(270.0)
    k9 = k * (r + 11 * cg_y) / (r - cg_y)
    levels = [k, 0.5 * (k + k9), k9 - 600.0, k9, k9 + 600.0, 1.4 * k9]
    spec = S.StudySpec.model_validate({"name": "k9", "design": "grid",
                                       "variables": [{"path": "springs.stiffness_n_per_m[9]", "levels": levels}]})
    rows = S.run_study(paper_case, spec).rows
    rate = [r_["body_rate_deg_s.ongoing.nominal"] for r_ in rows]
    assert int(np.argmin(rate)) == levels.index(k9)
    assert rate[levels.index(k9)] < 0.15 * rate[0]  # what is left: the initial rates and cg_x
    # a spring moved off 270 deg puts the centroid off the CG again
    az = S.StudySpec.model_validate({"name": "az", "design": "grid",
                                     "variables": [{"path": "springs.azimuth_deg[9]", "levels": [250.0, 270.0, 290.0]}]})
    rate_az = [r_["body_rate_deg_s.ongoing.nominal"] for r_ in S.run_study(paper_case, az).rows]
    assert rate_az[1] < rate_az[0] and rate_az[1] < rate_az[2]


def test_per_spring_values_reach_the_engine_arrays() -> None:
    # a study's per-spring value is the case's override of that spring: what batch.pack gives the kernel
    import math as m

    from sepengine import batch
    from sepengine import layout as L
    from sepengine.examples import smallsat_ring

    case = smallsat_ring()
    spec = S.StudySpec.model_validate({"name": "ring", "design": "grid", "variables": [
        {"path": "springs.force_curve_scale[0]", "levels": [1.2]}, {"path": "springs.azimuth_deg[1]", "levels": [100.0]},
        {"path": "springs.stroke_m[2]", "levels": [0.035]}]})
    S.check_study(case, spec)
    pc = S.point_case(case, spec, S.design_points(spec)[0])
    sp = batch.pack(pc).springs[0]
    assert sp[0, L.S_FSCALE] == 1.2 and sp[1, L.S_FSCALE] == 1.0
    assert sp[1, L.S_AZ] == pytest.approx(m.radians(100.0)) and sp[2, L.S_AZ] == pytest.approx(m.radians(150.0))
    assert sp[2, L.S_XI] == 0.035 and sp[3, L.S_XI] == 0.038
    # independent spring tolerances: the per-spring path is also a dispersed parameter, its spread
    # following its new nominal (5 % of 1.2)
    p = {q.path: q for q in batch.parameters(pc)}["springs.force_curve_scale[0]"]
    assert p.nominal == 1.2 and p.tolerance == pytest.approx(0.06)


def test_a_two_sided_requirement_takes_its_governing_side() -> None:
    from scipy.stats import norm

    from sepengine.case import Requirement

    r = Requirement(output="relative_velocity_m_s", min=0.5, max=1.2, probability=0.99)
    z = norm.isf(0.01)
    rep = {"method": "fosm", "status": "ok", "nominal": {"relative_velocity_m_s": 1.0},
           "statistics": {"relative_velocity_m_s": {"mean": 1.0, "std": 0.1, "lower": 0.7, "upper": 1.3}}}
    lo, hi, margin = S.requirement_value(rep, r)
    assert lo == pytest.approx(1.0 - z * 0.1) and hi == pytest.approx(1.0 + z * 0.1)
    assert margin == pytest.approx(1.2 - (1.0 + z * 0.1))  # the upper side governs
    spec = _spec(analysis={"method": "fosm", "requirements": [r.model_dump()]})
    row = S.point_row(spec, 0, [0.0, 9000.0], rep, "ok")
    assert row["requirements.0.value"] == pytest.approx(hi) and row["requirements.0.margin"] == pytest.approx(margin)
    assert row["requirements.0.verdict"] is None and row["verdict"] == "undecided"  # the report judged nothing
    nominal = {"method": "nominal", "status": "ok", "metrics": {"relative_velocity_m_s": 0.45}}
    assert S.requirement_value(nominal, r) == (0.45, 0.45, pytest.approx(-0.05))


def test_a_failed_first_point_does_not_reorder_the_table() -> None:
    spec = _spec(analysis={"method": "fosm", "requirements": [{"output": "gap_m", "min": 0.01}]})
    rep = {"method": "fosm", "status": "ok", "nominal": {"gap_m": 0.09, "clearance.rim.min_m": 0.1},
           "statistics": {"gap_m": {"mean": 0.09, "std": 0.001}, "clearance.rim.min_m": {"mean": 0.1, "std": 0.0}},
           "requirements": [{"verdict": "met", "fosm": {"beta": 80.0}}]}
    rows = [S.point_row(spec, 0, [0.0, 9000.0], None, "invalid", "no"), S.point_row(spec, 1, [0.01, 9000.0], rep, "ok")]
    keys = [c.key for c in S.study_table(spec, rows)]
    assert keys[:5] == ["point", "status", "reason", "bodies.ongoing.cg_y_m", "springs.stiffness_n_per_m[3]"]
    assert keys.index("clearance.rim.min_m.mean") < keys.index("requirements.0.verdict") < keys.index("verdict")
    assert keys[-1] == "verdict"
    cols = {c.key: c.values for c in S.study_table(spec, rows)}
    assert cols["clearance.rim.min_m.mean"] == [None, 0.1] and cols["verdict"] == [None, "met"]
