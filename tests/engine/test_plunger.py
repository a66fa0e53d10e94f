"""The guided-plunger spring model (issue 13 item 1) against closed forms, gravity off.

Each plunger's housing is fixed in one body along its roll axis; the tip pushes the other body's
flat pad along that axis, with the force of its compression along the axis (springs.py,
docs/validation.md "Plunger springs").  The symmetric case is the 1-D two-body oscillator (as for
the other models); a lateral CG offset gives the paper's tip-off closed form up to the plungers'
rotational stiffness; the line of action does not lean, so unlike the contact model the tip-off
does not depend on the spring length; each spring's release is located as its own event, so a
case whose springs leave at different instants keeps RK4's order 4.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from enginecases import (
    KAPPA,
    M_ONGOING,
    N_SPRINGS,
    XI,
    ideal_release_speed,
    make_case,
    momenta_cbi,
    reduced_mass,
    run,
)
from scipy.interpolate import PchipInterpolator

from sepengine import layout as L
from sepengine.batch import pack
from sepengine.convergence import convergence_study
from sepengine.examples import jeyakumar2006
from sepengine.separation import simulate

CURVE = [(0.0, 40.0), (0.02, 230.0), (0.04, 410.0), (0.06, 600.0), (0.08, 860.0), (0.1, 1210.0), (0.12, 1700.0)]


def _relative_speed(res) -> float:
    return float(res.y_release[0, L.VZ] - res.y_release[0, 12 + L.VZ])


@pytest.mark.parametrize("housing", ["spent", "ongoing"])
def test_symmetric_release_speed_stroke_and_time(housing):
    _, res = run(make_case("plunger", springs={"housing": housing}))
    assert _relative_speed(res) == pytest.approx(ideal_release_speed(), rel=1e-9)
    assert res.seat_opening_m[0] == pytest.approx(np.full(N_SPRINGS, XI), rel=1e-9)
    t_q = 0.5 * math.pi * math.sqrt(reduced_mass() / (N_SPRINGS * KAPPA))
    assert res.release_time_s[0] == pytest.approx(t_q, rel=1e-9)


def test_release_speed_is_the_curves_stored_energy_and_momenta_are_conserved():
    """A measured-style curve (preload, stiffening), CG on the axis: v_R = sqrt(2 n int_0^xi F / m*)."""
    a, res = run(make_case("plunger", springs={"stiffness_n_per_m": None, "force_curve": CURVE}))
    energy = N_SPRINGS * PchipInterpolator(*np.array(CURVE).T).integrate(0.0, XI)
    assert abs(_relative_speed(res) / math.sqrt(2.0 * energy / reduced_mass()) - 1.0) < 1e-8
    # off-axis CGs, products of inertia, initial rates, housings in both bodies: momenta still kept
    case = make_case("plunger", mission={"r_deg_s": 0.5, "q_deg_s": -0.3, "p_deg_s": 1.0},
                     bodies={"ongoing": {"cg_x_m": 0.01, "cg_y_m": 0.0182, "ixy_kg_m2": -24.0,
                                         "ixz_kg_m2": -7.0, "iyz_kg_m2": 11.0},
                             "spent": {"cg_x_m": -0.0727, "cg_y_m": 0.0446, "ixy_kg_m2": -17.0,
                                       "ixz_kg_m2": 179.0, "iyz_kg_m2": -414.0}},
                     springs={"stiffness_n_per_m": None, "force_curve": CURVE,
                              "overrides": [{"index": 1, "housing": "ongoing"}, {"index": 6, "housing": "ongoing"}]},
                     integration={"coast_duration_s": 0.5})
    a, res = run(case)
    p0, l0 = momenta_cbi(res.y0[0], a.params)
    p1, l1 = momenta_cbi(res.y_final[0], a.params)
    impulse = M_ONGOING * abs(res.y_final[0, L.VZ] - res.y0[0, L.VZ])
    assert impulse > 500.0  # something happened
    assert np.max(np.abs(p1 - p0)) < 1e-10 * impulse
    assert np.max(np.abs(l1 - l0)) < 1e-10 * impulse * 6.5  # arm ~ CG distance


def test_tip_off_from_a_lateral_cg_offset_closed_form():
    """Ongoing CG at +Y0: the plungers push along the spent roll axis through the ring, the arm from
    the CG is -Y0 j, so Delta r = -Y0 (impulse) / I_xx, impulse = m_M Delta v_M.  The pad's tilt
    changes each plunger's compression by ~alpha y_j: a rotational stiffness kappa n r_s^2 / 2 that
    cuts the rate by ~k_rot t_q^2 / (6 I_xx) = 1.3e-4 on a 20 mm ring (11 % on the 0.5 m one) ->
    rtol 3e-4 on the small ring, and the large one must NOT meet it."""
    y0 = 0.0182
    patch = {"bodies": {"ongoing": {"cg_y_m": y0, "cg_z_m": 7.0}, "spent": {"cg_z_m": 7.1}}}
    for radius, close in ((0.02, True), (0.5, False)):
        _, res = run(make_case("plunger", springs={"radius_m": radius}, **patch))
        impulse = M_ONGOING * (res.y_release[0, L.VZ] - res.y0[0, L.VZ])
        closed = -y0 * impulse / 663.0
        assert bool(res.y_release[0, L.R] == pytest.approx(closed, rel=3e-4)) is close


def test_tip_off_does_not_depend_on_the_spring_length_unlike_contact():
    """The paper's case (off-axis CGs, products of inertia, initial rates): plungers 0.1 m and 1 m
    long give the same body rates at release (to 1e-9); contact springs, whose line of action
    leans as the seats move laterally, give |omega| 2.07 deg/s at 0.1 m and 1.59 deg/s at 1 m."""
    rates = {}
    for model in ("plunger", "contact"):
        for length in (0.1, 1.0):
            case = jeyakumar2006()
            case.springs.model = model
            case.springs.station_spent_m = case.springs.station_ongoing_m + length
            a = pack(case)
            res = simulate(a.params, a.springs, a.points, 0.0025)
            assert res.status[0] == L.STATUS_OK
            rates[model, length] = res.y_release[0, [L.R, L.Q, L.P, 12 + L.R, 12 + L.Q, 12 + L.P]]
    w = rates["plunger", 0.1]
    np.testing.assert_allclose(rates["plunger", 1.0], w, rtol=0.0, atol=1e-9 * np.max(np.abs(w)))
    norm = {k: np.linalg.norm(v[:3]) for k, v in rates.items()}
    assert norm["contact", 0.1] > 1.2 * norm["contact", 1.0]


def _asymmetric_strokes():
    case = jeyakumar2006()
    case.springs.model = "plunger"
    d = case.model_dump()
    d["springs"]["overrides"] = [{"index": j, "stroke_m": XI * (1.0 + 0.04 * ((5 * j) % 12 - 5.5) / 5.5)}
                                 for j in range(12)]
    return type(case).model_validate(d)


def test_every_detachment_is_located_and_the_order_stays_four():
    """Twelve strokes from 96 % to 104 % of the paper's: twelve releases at twelve instants, each
    located as an event; the observed order between steps 0.1 and 0.005 t_q is RK4's (3.95-4.0
    measured; below 0.005 the errors reach the ~1e-11 floor of the event tolerance)."""
    case = _asymmetric_strokes()
    a = pack(case)
    res = simulate(a.params, a.springs, a.points, 0.01)
    assert res.status[0] == L.STATUS_OK and res.events[0] == 12
    study = convergence_study(case, (0.1, 0.05, 0.02, 0.01, 0.005))
    orders = [o["order"] for o in study["observed_order"]]
    assert all(3.8 <= o <= 4.2 for o in orders), orders
    assert study["largest_step_meeting_target"] == 0.01
