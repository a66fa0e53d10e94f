"""The step chosen from the accuracy target (sepengine.stepping, issue 14 item 2)."""

from __future__ import annotations

import numpy as np
import pytest

from sepengine import montecarlo, stepping
from sepengine.analysis import AnalysisSpec, run_analysis
from sepengine.case import DEFAULT_STEP
from sepengine.examples import jeyakumar2006
from sepengine.fosm import engine_outputs, output_names
from sepengine.report import parse_report


def _errors(case, values, params, h):
    """Per row, the largest error over the target's quantities at step h against step h/8."""
    names = stepping.quantity_names(case)
    floors = np.array([stepping.floor_of(n) for n in names])
    at = stepping._with_step(case, h)
    ref = stepping._with_step(case, h / 8)
    y, st = engine_outputs(at, params, values, names)
    r, st_ref = engine_outputs(ref, params, values, names)
    assert np.all(st == 0) and np.all(st_ref == 0)
    return np.max(np.abs(y - r) / np.maximum(np.abs(r), floors), axis=1)


def test_the_dispersed_draws_of_the_paper_case_meet_the_target_at_the_chosen_step():
    """200 Monte Carlo draws of the paper's case (its own dispersion, normal, tolerances as 3
    sigma), integrated at the step chosen from the nominal alone, are within the target of a
    step/8 reference on every quantity the target covers; without the safety factor they would
    not be (the worst draw's error is ~3.5x the nominal's)."""
    case = jeyakumar2006()
    choice = stepping.choose_step(case)
    assert choice.source == "accuracy_target" and choice.note is None
    plan = montecarlo.plan_montecarlo(case, 4096, 7)
    values, ok, _ = montecarlo.block_sample(plan, 0)
    draws = values[ok][:200]
    err = _errors(case, draws, plan.params, choice.step)
    assert err.max() <= case.integration.accuracy_target, err.max()
    assert err.max() > 2.0 * choice.estimated_error  # the draws do need the margin
    # the estimate is the nominal's own error: the nominal row against its reference
    x0 = np.array([[p.nominal for p in plan.params]])
    nominal = _errors(case, x0, plan.params, choice.step)[0]
    assert nominal == pytest.approx(choice.estimated_error, rel=0.2)


def test_the_step_is_the_largest_whole_fraction_of_the_quarter_period_meeting_the_target():
    case = jeyakumar2006()
    c = stepping.choose_step(case)
    n = round(1.0 / c.step)
    assert c.step == 1.0 / n
    assert c.safety * c.estimated_error <= c.target
    assert 3.8 < c.observed_order < 4.2
    # one step larger (n - 1 steps per quarter period) would miss the target by the same estimate
    larger = stepping.choose_step(stepping._with_step(case, 1.0 / (n - 1)))
    assert larger.safety * larger.estimated_error > 0.9 * c.target


def test_an_explicit_step_overrides_and_gets_its_error_estimated():
    case = jeyakumar2006()
    case.integration.step = 0.02
    c = stepping.choose_step(case)
    assert (c.step, c.source, c.case) == (0.02, "explicit", case)
    assert 5e-10 < c.estimated_error < 5e-9  # 1.5e-9 in the convergence study (docs/validation.md)


def test_the_choice_is_a_function_of_the_case_alone():
    """Same case, same step and estimate, whatever ran before; every shard's plan (restore_plan)
    integrates at the planning process's step."""
    case = jeyakumar2006()
    a = stepping.choose_step(case)
    stepping.choose_step(stepping._with_step(case, 0.1))
    b = stepping.choose_step(jeyakumar2006())
    assert (a.step, a.estimated_error, a.error_quantity) == (b.step, b.estimated_error, b.error_quantity)
    plan = montecarlo.plan_montecarlo(case, 10_000, 3)
    shard = montecarlo.restore_plan(jeyakumar2006(), 10_000, 3, "random", plan.edges)
    assert plan.case.integration.step == shard.case.integration.step == a.step
    assert case.integration.step is None  # the caller's case is not changed


def test_a_looser_target_takes_larger_steps_within_the_work_bound():
    steps = []
    for target in (1e-6, 1e-8, 1e-10):
        case = jeyakumar2006()
        case.integration.accuracy_target = target
        c = stepping.choose_step(case)
        assert c.safety * c.estimated_error <= target
        assert c.step >= stepping.smallest_auto_step(case)
        steps.append(c.step)
    assert steps[0] > steps[1] > steps[2]


def test_a_target_below_round_off_says_so():
    case = jeyakumar2006()
    case.integration.accuracy_target = 1e-13
    c = stepping.choose_step(case)
    assert c.step == stepping.smallest_auto_step(case)
    assert c.note is not None and "not met" in c.note


def test_a_failed_estimate_falls_back_to_the_default_step_and_says_so(monkeypatch):
    def fail(*_args):
        raise stepping._EstimateFailed("the nominal case at step 0.05: diverged")

    monkeypatch.setattr(stepping, "_quantities", fail)
    c = stepping.choose_step(jeyakumar2006())
    assert (c.step, c.source) == (DEFAULT_STEP["paper"], "default_fallback")
    assert "diverged" in c.note and c.estimated_error is None


def test_the_quantities_are_the_statistics_outputs_but_the_clearance_minima():
    case = jeyakumar2006()
    assert stepping.quantity_names(case) == [n for n in output_names(case) if not n.startswith("clearance.")]


@pytest.mark.parametrize("method", ["nominal", "fosm", "montecarlo"])
def test_every_report_says_the_step_used_and_its_estimated_error(method):
    case = jeyakumar2006()
    out = run_analysis(case, AnalysisSpec(method=method, samples=64, seed=1, history=False))
    eng = out["engine"]
    choice = stepping.choose_step(case)
    assert eng["step"] == choice.step and eng["step_source"] == "accuracy_target"
    assert eng["estimated_error"] == choice.estimated_error and eng["accuracy_target"] == 1e-8
    assert parse_report(out).model_dump(mode="json") == out
