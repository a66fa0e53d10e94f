"""Separation physics against closed forms (Sec. 2.3-2.4, eqs 14-20), gravity off.

The symmetric case (CG on the spring axis, diagonal inertia, no initial rates) is the 1-D
two-body oscillator: relative speed at release sqrt(2E/m*), E = sum 1/2 kappa xi^2, relative
displacement = stroke, release at t_q = pi/2 sqrt(m*/sum kappa).  Tolerances: RK4 with a step of
0.001 t_q has a global error ~(w h)^4 ~ (1.6e-3)^4 ~ 1e-11 relative; the contact model's release is
located to 1e-13 m; so 1e-9 relative is tight yet safe.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from enginecases import (
    KAPPA,
    M_ONGOING,
    M_SPENT,
    N_SPRINGS,
    XI,
    ideal_release_speed,
    make_case,
    momenta_cbi,
    reduced_mass,
    run,
)

from sepengine import layout as L
from sepengine.results import outputs

RTOL = 1e-9


@pytest.mark.parametrize("model", ["paper", "contact"])
def test_symmetric_release_speed_and_stroke(model):
    a, res = run(make_case(model))
    out = outputs(a.params, res)
    v_ideal = ideal_release_speed()
    assert out["relative_velocity_m_s"][0] == pytest.approx(v_ideal, rel=RTOL)
    assert out["gap_m"][0] == pytest.approx(XI, rel=RTOL)
    t_q = 0.5 * math.pi * math.sqrt(reduced_mass() / (N_SPRINGS * KAPPA))
    assert res.release_time_s[0] == pytest.approx(t_q, rel=RTOL)
    # momentum split: each body's speed in inverse proportion to its mass (CBI z axis)
    vz_m = res.y_release[0, L.VZ]
    vz_s = res.y_release[0, 12 + L.VZ]
    assert vz_m == pytest.approx(v_ideal * M_SPENT / (M_ONGOING + M_SPENT), rel=RTOL)
    assert vz_s == pytest.approx(-v_ideal * M_ONGOING / (M_ONGOING + M_SPENT), rel=RTOL)


def test_models_agree_in_the_symmetric_case():
    """Both spring models are the same 1-D oscillator here: states at release agree to 1e-9."""
    _, rp = run(make_case("paper"))
    _, rc = run(make_case("contact"))
    scale = np.maximum(np.abs(rp.y_release[0]), 1e-3)  # 1e-3 floor: lateral states are exactly 0
    assert np.max(np.abs(rp.y_release[0] - rc.y_release[0]) / scale) < RTOL


@pytest.mark.parametrize("model", ["paper", "contact"])
def test_no_tip_off_with_cg_on_axis(model):
    """CG on the spring axis and symmetric springs: no moment, rates stay exactly zero."""
    case = make_case(model, bodies={"ongoing": {"ixy_kg_m2": -24.0, "ixz_kg_m2": -7.0, "iyz_kg_m2": 11.0}})
    _, res = run(case)
    rates = res.y_release[0, [L.R, L.Q, L.P, 12 + L.R, 12 + L.Q, 12 + L.P]]
    # not identically zero in floating point: moments cancel to ~1e-12 N m over 12 springs
    assert np.max(np.abs(rates)) < 1e-14


def _tip_off(case):
    a, res = run(case)
    m_star = reduced_mass()
    v_r = ideal_release_speed()
    return a, res, m_star * v_r


def test_paper_model_tip_off_from_y_offset_closed_form():
    """Paper model (eqs 14-15), ongoing CG at +Y0 off the axis, diagonal inertia.

    The springs push the ongoing body along +Z through the axis; the arm from the CG is -Y0 j, so
    M_x = (-Y0 j) x (F k) = -Y0 F(t).  The impulse of the springs is int F dt = m* xi w = m* v_R
    (eq 14 over the quarter period), hence Delta r = -Y0 m* v_R / I_xx, and for the spent body
    (force -F k, arm -Y_S j) Delta r_S = +Y_S m* v_R / I_xx,S.  With a single principal axis of
    rotation and body-fixed arms the closed form is exact (omega x I omega = 0): tolerance 1e-9."""
    y0, ys = 0.0182, 0.0446
    case = make_case("paper", bodies={"ongoing": {"cg_y_m": y0}, "spent": {"cg_y_m": ys}})
    _, res, impulse = _tip_off(case)
    assert res.y_release[0, L.R] == pytest.approx(-y0 * impulse / 663.0, rel=RTOL)
    assert res.y_release[0, 12 + L.R] == pytest.approx(+ys * impulse / 32741.0, rel=RTOL)
    assert abs(res.y_release[0, L.Q]) < 1e-15 and abs(res.y_release[0, L.P]) < 1e-15


def test_paper_model_tip_off_from_x_and_y_offsets():
    """Offsets on both axes: Delta q = +X0 m* v_R / I_yy as well.  The rotation is no longer about
    one axis; omega x I omega drives p at O(r q t) and couples back at second order,
    (|omega| t_q)^2 ~ (0.03 * 0.15)^2 ~ 2e-5 relative -> rtol 1e-4."""
    x0, y0 = 0.010, 0.0182
    case = make_case("paper", bodies={"ongoing": {"cg_x_m": x0, "cg_y_m": y0}})
    _, res, impulse = _tip_off(case)
    assert res.y_release[0, L.R] == pytest.approx(-y0 * impulse / 663.0, rel=1e-4)
    assert res.y_release[0, L.Q] == pytest.approx(+x0 * impulse / 769.0, rel=1e-4)


def test_paper_model_tip_off_with_products_of_inertia():
    """Full tensor: the angular impulse H = (-Y0, X0, 0) m* v_R (body-fixed) gives
    Delta omega = I^-1 H to first order in the rotation.  The neglected gyroscopic term of eq (5),
    I^-1 (omega x I omega), is ~ |omega|^2 |I_offdiag| / I over ~t_q/2 (omega ramps up):
    0.028^2 * 24 / 663 * 0.076 ~ 2e-6 rad/s -> atol 3e-6 rad/s (1 % of p, 0.01 % of r)."""
    x0, y0 = 0.001, 0.0182
    case = make_case("paper", bodies={"ongoing": {"cg_x_m": x0, "cg_y_m": y0, "ixy_kg_m2": -24.0,
                                                  "ixz_kg_m2": -7.0, "iyz_kg_m2": 11.0}})
    a, res, impulse = _tip_off(case)
    from enginecases import inertia

    dw = np.linalg.solve(inertia(a.params, 0), np.array([-y0, x0, 0.0]) * impulse)
    np.testing.assert_allclose(res.y_release[0, L.R:L.P + 1], dw, rtol=1e-6, atol=3e-6)
    # the products of inertia matter: without them q and p would differ by far more than atol
    assert abs(dw[2]) > 50 * 3e-6


def test_contact_model_tip_off_small_ring():
    """Contact model, seats at the CG stations (no axial arm), ongoing CG at +Y0.

    Unlike the paper model, contact springs resist a relative rotation: tilting the ongoing body by
    alpha about X changes spring j's length by ~alpha y_j, a rotational stiffness
    k_rot = kappa n r_s^2 / 2 (14 kN m/rad for r_s = 0.5 m, enough to cut the tip-off by ~10 %
    over a quarter period; see docs/validation.md).  With r_s = 0.02 m, k_rot = 22 N m/rad and the
    correction ~k_rot t_q^2 / (6 I_xx) ~ 1.3e-4, plus a line-of-action tilt ~(seat lateral motion)
    / L0 ~ 1e-4 -> rtol 1e-3 against -Y0 m* v_R / I_xx.  The r_s = 0.5 m run must NOT meet it."""
    y0 = 0.0182
    patch = {"bodies": {"ongoing": {"cg_y_m": y0, "cg_z_m": 7.0}, "spent": {"cg_z_m": 7.1}}}
    closed = -y0 * reduced_mass() * ideal_release_speed() / 663.0
    _, res = run(make_case("contact", springs={"radius_m": 0.02}, **patch))
    assert res.y_release[0, L.R] == pytest.approx(closed, rel=1e-3)
    _, res = run(make_case("contact", springs={"radius_m": 0.5}, **patch))
    assert abs(res.y_release[0, L.R]) < 0.95 * abs(closed)


def _asymmetric(model):
    return make_case(model, mission={"r_deg_s": 0.5, "q_deg_s": -0.3, "p_deg_s": 1.0},
                     bodies={"ongoing": {"cg_x_m": 0.01, "cg_y_m": 0.0182, "ixy_kg_m2": -24.0,
                                         "ixz_kg_m2": -7.0, "iyz_kg_m2": 11.0},
                             "spent": {"cg_x_m": -0.0727, "cg_y_m": 0.0446, "ixy_kg_m2": -17.0,
                                       "ixz_kg_m2": 179.0, "iyz_kg_m2": -414.0}},
                     integration={"coast_duration_s": 0.5})


def test_contact_model_conserves_momenta():
    """Contact springs act equal and opposite along the line joining their seats: the two-body
    system's linear and angular momentum (about the CBI origin, CBI axes) are conserved.  RK4 does
    not conserve them exactly; at step 0.001 t_q the drift is ~1e-12 of the momentum exchanged."""
    case = _asymmetric("contact")
    a, res = run(case)
    p0, l0 = momenta_cbi(res.y0[0], a.params)
    p1, l1 = momenta_cbi(res.y_final[0], a.params)
    impulse = reduced_mass() * ideal_release_speed()  # ~1.0e3 kg m/s exchanged
    assert np.max(np.abs(p1 - p0)) < 1e-10 * impulse
    assert np.max(np.abs(l1 - l0)) < 1e-10 * impulse * 6.5  # arm ~ CG distance
    # and something did happen: each body's momentum changed by ~ the impulse
    assert abs(res.y_final[0, L.VZ] - res.y0[0, L.VZ]) * M_ONGOING > 0.5 * impulse


def test_paper_model_linear_momentum():
    """Paper model: each body is pushed along its own roll axis (eq 14), so the forces are equal
    and opposite only while the two bodies' attitudes agree.  Symmetric case: exactly conserved.
    Asymmetric case: the defect is bounded by impulse x attitude difference (~1e-3 rad here)."""
    a, res = run(make_case("paper"))
    p0, _ = momenta_cbi(res.y0[0], a.params)
    p1, _ = momenta_cbi(res.y_release[0], a.params)
    impulse = reduced_mass() * ideal_release_speed()
    assert np.max(np.abs(p1 - p0)) < 1e-11 * impulse
    a, res = run(_asymmetric("paper"))
    p0, _ = momenta_cbi(res.y0[0], a.params)
    p1, _ = momenta_cbi(res.y_release[0], a.params)
    dth = np.max(np.abs(res.y_release[0, L.PSI:L.PHI + 1] - res.y_release[0, 12 + L.PSI:12 + L.PHI + 1]))
    defect = np.max(np.abs(p1 - p0))
    assert defect < 2 * impulse * dth
    assert defect > 1e-9 * impulse  # the paper model really does not conserve it exactly


def test_contact_springs_are_laterally_destabilising():
    """A pin-ended compressed spring between seats pushes along the line joining them: if the
    spent body sits delta to the side, each spring leans by delta/L and pushes the ongoing body
    *away* from the spent body's offset with kappa (L_free - L) delta / L, a negative lateral
    stiffness n kappa (L_free - L)/L ~ 12 * 9360 * 0.0938/0.1 ~ 1.05e5 N/m.  Checked on the
    kernel's right-hand side (separation.rhs) at t = 0, exact formula, rtol 1e-9."""
    from sepengine.separation import rhs

    case = make_case("contact")
    a, res = run(case)
    y = res.y0.copy()
    delta = 1e-3
    y[0, 12 + L.X] += delta  # spent CG displaced along CBI x (= body x at t = 0)
    d = rhs(0.0, y, a.params, a.springs)[0]
    l0 = 0.1
    length = math.hypot(l0, delta)
    f_lat = N_SPRINGS * KAPPA * (l0 + XI - length) / length * delta
    assert d[L.VX] == pytest.approx(-f_lat / M_ONGOING, rel=1e-9)
    assert d[12 + L.VX] == pytest.approx(+f_lat / M_SPENT, rel=1e-9)
    # the paper model has no such force: its springs push along each body's own roll axis
    ap = make_case("paper")
    a2, res2 = run(ap)
    y2 = res2.y0.copy()
    y2[0, 12 + L.X] += delta
    assert rhs(0.0, y2, a2.params, a2.springs)[0, L.VX] == 0.0
