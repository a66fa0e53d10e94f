"""The convergence study (sepengine.convergence, Sec. 4 / Table 3) and the default step it chose."""

from __future__ import annotations

import json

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
