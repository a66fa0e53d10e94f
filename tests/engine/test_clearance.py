"""The envelope clearance over a whole separation (issue 15): the kernel's minimum distance between
the bodies' envelopes, its refinement between steps, the point-pair check it replaces, the outputs
and the Monte Carlo probability of a clearance below the margin."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

from sepengine import batch, labels, montecarlo
from sepengine import layout as L
from sepengine.case import SeparationCase, validation_problems
from sepengine.examples import jeyakumar2006_envelopes
from sepengine.nominal import run_nominal
from sepengine.separation import simulate
from sepengine.stepping import step_for

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "validation"))
from mesh_cases import straight_apart

pytestmark = pytest.mark.timeout(900)


def _case(d: dict) -> SeparationCase:
    return SeparationCase.model_validate(d)


def _no_rotation_case(gap_m: float) -> SeparationCase:
    """The paper's bodies pushed straight apart (``mesh_cases.straight_apart``) between a bus
    cylinder and a cone-and-stage, gap_m apart at the start."""
    d = straight_apart()
    d["bodies"]["ongoing"]["envelope"] = [
        {"kind": "cylinder", "name": "bus", "station_from_m": 5.0, "station_to_m": 7.0, "radius_m": 0.6}]
    d["bodies"]["spent"]["envelope"] = [
        {"kind": "frustum", "name": "cone", "station_from_m": 7.0 + gap_m, "station_to_m": 8.0,
         "radius_from_m": 0.5, "radius_to_m": 1.0},
        {"kind": "cylinder", "name": "stage", "station_from_m": 8.0, "station_to_m": 12.0, "radius_m": 1.0}]
    return _case(d)


def test_straight_separation_minimum_is_the_initial_gap() -> None:
    """No rotation: the bodies only move apart, so the minimum is at t = 0 and equals the gap between
    the bus's aft face and the cone's forward face (to the geometry's tolerance)."""
    gap = 0.05
    r = run_nominal(_no_rotation_case(gap))
    e = r["metrics"]["envelope"]
    assert r["status"] == "ok"
    assert e["min_clearance_m"] == pytest.approx(gap, abs=1e-9)
    assert e["initial_clearance_m"] == pytest.approx(gap, abs=1e-9)
    assert e["min_clearance_time_s"] < 1e-6
    assert e["shapes"] == {"ongoing": "bus", "spent": "cone"}
    assert not e["recontact"]
    col = np.array(r["timeseries"]["envelope_clearance_m"])
    assert np.all(np.diff(col) >= -1e-12), "the clearance only grows when the bodies do not rotate"
    assert col[-1] > gap + 0.3
    # the witness points: on the bus's aft face and the cone's forward face, in the spent frame
    w = e["witness_spent_frame_m"]
    assert w["ongoing"]["station_m"] == pytest.approx(7.0, abs=1e-9)
    assert w["spent"]["station_m"] == pytest.approx(7.0 + gap, abs=1e-9)


def _tipoff(rate_deg_s: float) -> SeparationCase:
    c = jeyakumar2006_envelopes().model_copy(deep=True)
    c.mission.disturbance_rate_deg_s.nominal = rate_deg_s
    return c


def test_tipoff_edge_contact_the_point_pairs_miss() -> None:
    """The reason for issue 15: a 5 deg/s tip-off swings the antenna's lower edge into the adapter cone
    early in the stroke.  The interface-rim point pairs never come closer than their initial
    100 mm, the envelopes touch (signed distance <= 0): a recontact, flagged."""
    r = run_nominal(_tipoff(5.0))
    assert r["status"] == "ok"
    pairs = r["metrics"]["critical_points"]
    assert min(p["min_m"] for p in pairs.values()) > 0.099
    e = r["metrics"]["envelope"]
    assert e["initial_clearance_m"] == pytest.approx(0.01297, abs=1e-4)
    assert e["min_clearance_m"] <= 0.0
    assert 0.0 < e["min_clearance_time_s"] < r["metrics"]["end_time_s"]
    assert e["shapes"] == {"ongoing": "antenna", "spent": "adapter_cone"}
    assert e["recontact"] and r["metrics"]["recontact"]
    # the other sense of the same tip-off swings the antenna away: the minimum is the initial gap
    away = run_nominal(_tipoff(-5.0))["metrics"]["envelope"]
    assert away["min_clearance_m"] == pytest.approx(away["initial_clearance_m"], abs=1e-12)


def test_refined_minimum_agrees_with_a_finer_step() -> None:
    """The minimum refined between steps (golden section on RK4 sub-steps) at the default step
    equals the one at an 8x finer step; the sampled minimum (the history's column, no
    refinement) is further off."""
    case = _tipoff(3.0)
    coarse = run_nominal(case)
    fine_case = case.model_copy(deep=True)
    fine_case.integration.step = step_for(case) / 8  # the step the accuracy target chooses, / 8
    fine = run_nominal(fine_case, history=False)
    c, f = coarse["metrics"]["envelope"], fine["metrics"]["envelope"]
    assert 0.0 < c["min_clearance_m"] < c["initial_clearance_m"] - 0.005  # an interior minimum
    assert c["min_clearance_m"] == pytest.approx(f["min_clearance_m"], abs=1e-9)
    assert c["min_clearance_time_s"] == pytest.approx(f["min_clearance_time_s"], abs=1e-4)
    sampled = min(coarse["timeseries"]["envelope_clearance_m"])
    assert sampled - f["min_clearance_m"] > 10 * abs(c["min_clearance_m"] - f["min_clearance_m"])


def test_skipping_evaluations_finds_the_same_minimum() -> None:
    """Without a history the kernel skips evaluations the distance-rate bound rules out; the
    minimum is that of evaluating every step (a history run).  Both on the scalar kernel (a
    history run always is): without a history a paper-model case runs on the lane kernel, whose
    states differ at rounding level (tests/engine/test_lanes_clearance.py)."""
    case = _tipoff(3.0)
    a = batch.pack(case)
    step = step_for(case)
    every = simulate(a.params, a.springs, a.points, step, history_rows=4000, envelopes=a.envelopes)
    skip = simulate(a.params, a.springs, a.points, step, envelopes=a.envelopes, kernel="scalar")
    assert skip.clearance is not None and every.clearance is not None
    assert skip.clearance[0, L.C_MIN] == every.clearance[0, L.C_MIN]
    assert skip.clearance[0, L.C_EVALS] < 0.5 * every.clearance[0, L.C_EVALS]


def test_cases_without_envelopes_are_unchanged(paper_case: SeparationCase) -> None:
    a = batch.pack(paper_case)
    assert a.envelopes is None
    r = simulate(a.params, a.springs, a.points, 0.05)
    assert r.clearance is None and r.history_clearance is None
    assert "envelope" not in run_nominal(paper_case, history=False)["metrics"]


def test_schema_refuses_bad_envelopes() -> None:
    d = jeyakumar2006_envelopes().model_dump(mode="json")
    d["bodies"]["spent"]["envelope"].append({"kind": "sphere", "name": "stage", "station_m": 9.0, "radius_m": 0.1})
    with pytest.raises(ValidationError) as e:
        _case(d)
    assert validation_problems(e.value)[0]["field"] == "bodies.spent.envelope"
    d = jeyakumar2006_envelopes().model_dump(mode="json")
    d["bodies"]["ongoing"]["envelope"][0] = {"kind": "cylinder", "name": "bus", "station_from_m": 7.0,
                                             "station_to_m": 5.0, "radius_m": 0.6}
    with pytest.raises(ValidationError) as e:
        _case(d)
    assert validation_problems(e.value)[0]["field"].endswith("station_to_m")
    # a mesh with a degenerate face
    verts = [[0, 0, 7.5], [0.1, 0, 7.5], [0, 0.1, 7.5], [0, 0, 7.6]]
    d = jeyakumar2006_envelopes().model_dump(mode="json")
    d["bodies"]["spent"]["envelope"].append({"kind": "mesh", "name": "m", "vertices_m": verts,
                                             "faces": [[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 2]]})
    with pytest.raises(ValidationError) as e:
        _case(d)
    p = validation_problems(e.value)[0]
    assert p["field"] == "bodies.spent.envelope.2.mesh.faces" and "face 3" in p["reason"], p
    assert "degenerate" in p["reason"]


def test_an_inline_mesh_is_measured_by_its_hull() -> None:
    """A tetrahedron mesh on the stage below the antenna: its hull is measured, and its apex is the
    closest point when it sits nearest the antenna."""
    d = _no_rotation_case(0.05).model_dump(mode="json")
    verts = [[0.0, 0.0, 7.02], [0.1, 0.0, 7.2], [-0.05, 0.08, 7.2], [-0.05, -0.08, 7.2]]
    d["bodies"]["spent"]["envelope"].append({"kind": "mesh", "name": "probe", "vertices_m": verts,
                                             "faces": [[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2]]})
    r = run_nominal(_case(d), history=False)
    e = r["metrics"]["envelope"]
    assert e["min_clearance_m"] == pytest.approx(0.02, abs=1e-9)
    assert e["shapes"] == {"ongoing": "bus", "spent": "probe"}


def test_every_envelope_key_has_a_label() -> None:
    r = run_nominal(_no_rotation_case(0.05))

    def leaves(obj, prefix=""):
        if isinstance(obj, dict):
            return [k for key, v in obj.items() for k in leaves(v, f"{prefix}{key}.")]
        return [prefix[:-1]]

    keys = [k for k in leaves(r["metrics"]) if k.startswith("envelope.")] + ["envelope_clearance_m",
                                                                          "min_clearance_m", "min_clearance_time_s",
                                                                          "initial_clearance_m"]
    assert [k for k in keys if labels.lookup(k) is None] == []


def test_montecarlo_probability_below_margin_is_exact_under_sharding() -> None:
    """P(min clearance <= margin) counts integers per block: two shards merged give the counts of
    one pass, the counts match the samples' own values, and the bound brackets the estimate."""
    case = jeyakumar2006_envelopes()
    plan = montecarlo.plan_montecarlo(case, samples=300, seed=11, block_size=100)
    assert "min_clearance_m" in plan.names
    whole = montecarlo.run_blocks(plan, 0, plan.blocks)
    parts = [montecarlo.run_blocks(plan, 2, 3), montecarlo.run_blocks(plan, 0, 2)]
    parts = [montecarlo.partial_from_json(montecarlo.partial_to_json(p)) for p in parts]
    merged = montecarlo.merge(plan, parts)
    assert merged.below_margin.tolist() == whole.below_margin.tolist()
    out = montecarlo.finalize(plan, merged)
    cp = out["clearance_probability"]
    assert cp["n"] == out["statistics"]["min_clearance_m"]["n"] > 0
    assert cp["margin_m"] == 0.010
    assert cp["lower"] <= cp["probability"] <= cp["upper"] and cp["upper"] > 0.0
    k = int(whole.below_margin[1])
    assert cp["below"] == k
    if k == 0:
        assert cp["upper"] == pytest.approx(1.0 - 0.05 ** (1.0 / cp["n"]))
    assert math.isfinite(out["statistics"]["min_clearance_m"]["lower"])


def test_requirements_name_the_minimum_clearance() -> None:
    """A requirement on min_clearance_m is judged like any output: a nominal run by its value, a
    Monte Carlo run by the Clopper-Pearson bounds of its violations."""
    from sepengine.analysis import run_analysis
    from sepengine.case import AnalysisSpec, Requirement

    case = jeyakumar2006_envelopes()
    req = [Requirement(output="min_clearance_m", min=0.010, probability=0.9)]
    nom = run_analysis(case, AnalysisSpec(method="nominal", history=False, requirements=req))
    assert nom["requirements"][0]["verdict"] == "met"
    strict = [Requirement(output="min_clearance_m", min=0.013)]
    assert run_analysis(case, AnalysisSpec(method="nominal", history=False,
                                           requirements=strict))["requirements"][0]["verdict"] == "not met"
    mc = run_analysis(case, AnalysisSpec(method="montecarlo", samples=200, seed=5, requirements=req))
    v = mc["requirements"][0]
    assert v["montecarlo"]["violations"] == mc["clearance_probability"]["below"]


def test_cli_run_writes_the_envelope_plots(tmp_path, capsys) -> None:
    """``sepengine run --plots DIR`` writes the envelope plots beside the others (PNG), and
    ``sepengine example --list`` names the example."""
    import json

    from sepengine.cli import main

    case = _tipoff(3.0).model_dump(mode="json")
    path = tmp_path / "case.json"
    path.write_text(json.dumps(case))
    assert main(["run", str(path), "--plots", str(tmp_path / "plots"), "--json"]) == 0
    for name in ("envelope_clearance", "envelope_side", "envelope_end", "distance"):
        png = (tmp_path / "plots" / f"{name}.png").read_bytes()
        assert png.startswith(b"\x89PNG") and len(png) > 10_000, name
    capsys.readouterr()
    assert main(["example", "--list"]) == 0
    assert "jeyakumar2006_envelopes" in capsys.readouterr().out


def test_clearance_histogram_draws_the_margin_and_the_count() -> None:
    from sepengine import plots
    from sepengine.analysis import run_analysis
    from sepengine.case import AnalysisSpec

    mc = run_analysis(jeyakumar2006_envelopes(), AnalysisSpec(method="montecarlo", samples=100, seed=2))
    fig = plots.clearance_histogram(mc, "t")
    texts = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert any("margin 10 mm" in t for t in texts)
    assert any(f"n = {mc['clearance_probability']['n']} samples" in t for t in texts)
    assert plots.render(fig, "svg").startswith(b"<?xml")
