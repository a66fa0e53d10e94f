"""The convergence study (sepengine.convergence, Sec. 4 / Table 3) and the default step it chose."""

from __future__ import annotations

import json

import numpy as np
import pytest
from enginecases import make_case, run

from sepengine.case import DEFAULT_STEP
from sepengine.convergence import convergence_study, table3_rows
from sepengine.examples import jeyakumar2006


def test_study_is_json_ready_and_shaped_like_table3():
    s = convergence_study(jeyakumar2006(), (0.1, 0.01, 0.001))
    json.dumps(s, allow_nan=False)  # pure data, no NaN
    rows = table3_rows(s)
    assert [r[0] for r in rows] == [0.1, 0.01, 0.001]
    assert all(len(r) == 13 for r in rows)
    assert s["reference_step"] == pytest.approx(0.001 / 16)
    assert {o["from_step"] for o in s["observed_order"]} == {0.1, 0.01}


def test_study_observes_fourth_order_on_the_paper_case():
    """0.1 -> 0.05 -> 0.025: the max error falls 16x per halving (order 4 +- 0.25)."""
    s = convergence_study(jeyakumar2006(), (0.1, 0.05, 0.025), reference_step=0.025 / 32)
    for o in s["observed_order"]:
        assert abs(o["order"] - 4.0) < 0.25, s["observed_order"]


def test_default_step_meets_1e8_for_the_paper_model():
    """The evidence behind Integration.step (docs/validation.md, convergence): on the paper's case
    with the paper spring model the default step gives <= 1e-8 on every reported quantity (measured
    1.5e-9; <= 5.4e-9 over 16 draws dispersing the masses, CG offsets, products of inertia and
    disturbance within their tolerances, validation/convergence_table.py).  If someone raises the
    default, this fails."""
    h = DEFAULT_STEP["paper"]
    assert jeyakumar2006().integration.step is None  # chosen by sepengine.stepping; DEFAULT_STEP is its fallback
    s = convergence_study(jeyakumar2006(), (2 * h, h), reference_step=h / 32)
    assert s["steps"][1]["max_error"] <= 1e-8
    assert s["largest_step_meeting_target"] == h
    assert s["steps"][0]["max_error"] > s["steps"][1]["max_error"] * 8  # still in the asymptotic range


def test_contact_model_needs_a_smaller_step():
    """The contact model's force depends on the state (a stiff oscillator plus 12 release events):
    at the default step its error is ~1.6e-7; 0.005 gives 5.4e-10 on the nominal case (0.0025 is
    needed for 1e-8 on the worst of 16 dispersed draws, validation/convergence_table.py)."""
    case = jeyakumar2006()
    case.springs.model = "contact"
    s = convergence_study(case, (0.02, 0.005), reference_step=0.005 / 16)
    assert s["steps"][0]["max_error"] > 1e-8
    assert s["steps"][1]["max_error"] < 1e-8


def test_floor_makes_zero_quantities_absolute():
    """The symmetric case has x = y = 0 for both CGs; their 'relative' error would be 0/0.  With
    the 1 cm floor their errors are absolute and finite: roundoff of the attitude transforms
    leaves x ~ 1e-21 m, i.e. an error ~1e-19 of the floor."""
    s = convergence_study(make_case("paper"), (0.1,), reference_step=0.01)
    assert s["steps"][0]["errors"]["ongoing.x_m"] < 1e-15
    assert s["steps"][0]["errors"]["ongoing.v_z_m_s"] > 1e-12  # the axial motion has a real error


@pytest.mark.parametrize("model", ["paper", "contact"])
def test_seat_opening_at_release_equals_stroke_in_the_symmetric_case(model):
    """Symmetric case: every seat distance grows by exactly the stroke (0.0938 m) by release."""
    _, res = run(make_case(model))
    assert res.seat_opening_m[0] == pytest.approx(0.0938, rel=1e-9)


def test_the_contact_model_gets_its_own_converged_default_step():
    """A case that omits the step gets the step its accuracy target chooses (sepengine.stepping);
    DEFAULT_STEP, the fallback, still meets 1e-8 for the contact model on the paper's case (the
    margin covers the worst dispersed draw of validation/convergence_table.py, which needed 0.0025)."""
    doc = jeyakumar2006().model_dump(mode="json")
    doc["springs"]["model"] = "contact"
    doc["integration"]["step"] = None
    from sepengine.case import SeparationCase

    case = SeparationCase.model_validate(doc)
    assert case.integration.step is None
    h = DEFAULT_STEP["contact"]
    s = convergence_study(case, (h,), reference_step=h / 8)
    assert s["steps"][0]["max_error"] <= 1e-8


def _plunger(friction: float = 0.0, disturbance_deg_s: float = 0.0):
    from sepengine.case import SeparationCase

    d = jeyakumar2006().model_dump()
    d["springs"]["model"] = "plunger"
    d["springs"]["pad_friction_coefficient"] = friction
    d["mission"]["disturbance_rate_deg_s"]["nominal"] = disturbance_deg_s
    d["integration"]["step"] = None
    return SeparationCase.model_validate(d)


def test_plunger_chosen_step_meets_1e8_on_dispersed_draws():
    """The step the plunger case's accuracy target chooses (``stepping``; an omitted step) on 24
    draws of the paper case's own dispersion (every Table 2 tolerance, as Monte Carlo draws them):
    worst error <= 1e-8.  validation/dispersed_steps.py on 198 draws measured 5.3e-11 at 0.0025
    (the fixed default before steps were chosen by accuracy) and 2.2e-9 at 0.01; a choice (or a
    safety factor) coarser than the draws support fails here."""
    from sepengine import dispersion
    from sepengine.batch import pack
    from sepengine.convergence import DEFAULT_FLOORS, _floor, reported_quantities
    from sepengine.results import outputs
    from sepengine.separation import simulate
    from sepengine.stepping import step_for

    case = _plunger()
    assert case.integration.step is None
    h = step_for(case)
    assert DEFAULT_STEP["plunger"] <= h <= 0.01  # coarser than the old fixed default, not past the measured 0.01
    params = dispersion.table(case)
    values = dispersion.values_from_scores(params, dispersion.standard_scores(np.random.default_rng(5), 24,
                                                                                len(params)))
    ok, _ = dispersion.validity(case, params, values)
    a = dispersion.apply(pack(case), params, values[ok])
    runs = [simulate(a.params, a.springs, a.points, s) for s in (h, h / 16)]
    assert all((r.status == 0).all() for r in runs)
    got, ref = (outputs(a.params, r) for r in runs)
    worst = max(float(np.max(np.abs(got[q] - ref[q]) / np.maximum(np.abs(ref[q]), _floor(q, DEFAULT_FLOORS))))
                for q in reported_quantities())
    assert 1e-13 < worst <= 1e-8


def test_pad_friction_needs_a_finer_step_where_the_pads_slide_then_stick():
    """Pad friction 0.3: with the bodies moving together at t = 0 the pads stick (slip << v_eps)
    and the default step gives 1.7e-11; a 2 deg/s disturbance rate makes them slide at ~0.2 m/s and
    then stick, a transition over tau = m_eff v_eps / (mu N) ~ 0.8 ms, two default steps: 5.1e-8
    at 0.0025, 3.0e-9 at 0.00125 (order 4.06; docs/validation.md Sec. 4.3)."""
    still = convergence_study(_plunger(0.3), (0.0025,), reference_step=0.0025 / 16)
    assert still["steps"][0]["max_error"] < 1e-9
    s = convergence_study(_plunger(0.3, 2.0), (0.0025, 0.00125), reference_step=0.00125 / 16)
    assert s["steps"][0]["max_error"] > 1e-8 > s["steps"][1]["max_error"]
    assert 3.8 < s["observed_order"][0]["order"] < 4.3
