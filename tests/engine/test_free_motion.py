"""Torque-free rotation (eqs 2-3, 5-6) and free fall (eqs 7-8, 11-12) against independent solutions.

With the CG on the spring axis the paper-model springs exert no moment, so the rotation of each
body is torque-free throughout; the coast phase (`integration.coast_duration_s`) lengthens it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from enginecases import M_ONGOING, M_SPENT, inertia, make_case, run, t_cbi_to_body_state
from scipy.integrate import solve_ivp

from sepengine import gravity
from sepengine import layout as L
from sepengine.frames import geocentric_latitude, t_cbi_to_eci, t_eci_to_lpi, t_lpi_to_body

DEG = math.pi / 180.0


def test_axisymmetric_torque_free_precession():
    """I_xx = I_yy = I_t, I_zz = I_a: omega_z = Omega constant, the transverse rate turns at
    lambda = (I_a - I_t) Omega / I_t in body axes: r = w_t cos(lambda t), q = w_t sin(lambda t).
    10 s at h = 0.01 t_q = 1.5 ms: RK4 error ~ (|omega| h)^4 |omega| t ~ 1e-13 rad/s; tol 1e-11."""
    it, ia = 700.0, 809.0
    wt, om = 3.0 * DEG, 30.0 * DEG
    case = make_case("paper", mission={"r_deg_s": 3.0, "p_deg_s": 30.0},
                     bodies={"ongoing": {"ixx_kg_m2": it, "iyy_kg_m2": it, "izz_kg_m2": ia}},
                     integration={"step": 0.01, "coast_duration_s": 10.0})
    _, res = run(case)
    t = res.final_time_s[0]
    lam = (ia - it) * om / it
    y = res.y_final[0]
    assert y[L.P] == pytest.approx(om, rel=1e-14)
    np.testing.assert_allclose([y[L.R], y[L.Q]], [wt * math.cos(lam * t), wt * math.sin(lam * t)], atol=1e-11)
    assert lam * t > 0.5  # the transverse rate really turned (0.83 rad)


@pytest.mark.parametrize("model", ["paper", "contact"])
def test_full_tensor_conserves_inertial_angular_momentum_and_energy(model):
    """Each body alone, torque-free (CG on axis, gravity off, coast after release): its angular
    momentum in inertial (CBI) axes, T_CBI->body^T I omega, and its rotational energy
    1/2 omega.I omega are constant.  Checked from release to the end of a 10 s coast (the contact
    springs exert moments while engaged).  RK4 at 1.5 ms: drift ~1e-13 relative; tol 1e-10."""
    case = make_case(model, mission={"r_deg_s": 2.0, "q_deg_s": -3.0, "p_deg_s": 25.0},
                     bodies={"ongoing": {"ixy_kg_m2": -24.0, "ixz_kg_m2": -7.0, "iyz_kg_m2": 11.0},
                             "spent": {"ixy_kg_m2": -17.0, "ixz_kg_m2": 179.0, "iyz_kg_m2": -414.0}},
                     integration={"step": 0.01, "coast_duration_s": 10.0})
    a, res = run(case)
    for b in range(2):
        o = 12 * b
        ib = inertia(a.params, b)

        def lh(y):
            w = y[o + L.R:o + L.P + 1]
            t = t_cbi_to_body_state(y[None, :], a.params, b)[0]
            return t.T @ (ib @ w), 0.5 * w @ ib @ w

        l0, e0 = lh(res.y_release[0])
        l1, e1 = lh(res.y_final[0])
        assert np.max(np.abs(l1 - l0)) < 1e-10 * np.linalg.norm(l0)
        assert e1 == pytest.approx(e0, rel=1e-10)
        # the body-axis rates did change (the products of inertia make it tumble)
        w0, w1 = res.y_release[0, o + L.R:o + L.P + 1], res.y_final[0, o + L.R:o + L.P + 1]
        assert np.max(np.abs(w1 - w0)) > 1e-4


def _gravity_case(**integration):
    return make_case("paper",
                     mission={"velocity_eci_m_s": [-3500.0, -4200.0, 1200.0]},
                     integration={"gravity": True, "gravity_moment": False, **integration})


def test_combined_cg_falls_like_a_point_mass_in_eci():
    """The springs are internal: the combined CG (CBI) follows r'' = g(r) in ECI (eqs 7-8) from the
    separation point with the ECI velocity of the case.  Independent reference: scipy DOP853 in
    ECI, rtol 1e-13.  The two bodies feel gravity at points ~6.5 m apart; the mass-weighted mean
    differs from g at the CG by ~mu d^2 / r^4 ~ 1e-11 m/s^2, i.e. < 1e-7 m in 100 s.  Over 100 s
    the CG falls ~45 km in CBI; tolerance 1e-5 m (2e-10 relative)."""
    case = _gravity_case(step=0.05, coast_duration_s=100.0)
    a, res = run(case)
    p = a.params[0]
    y = res.y_final[0]
    t_end = res.final_time_s[0]
    c_cbi = (M_ONGOING * y[L.X:L.Z + 1] + M_SPENT * y[12 + L.X:12 + L.Z + 1]) / (M_ONGOING + M_SPENT)
    r0 = p[[L.RX, L.RY, L.RZ]]
    v0 = p[[L.VX_ECI, L.VY_ECI, L.VZ_ECI]]
    one = np.ones(1)

    def f(_t, s):
        acc = gravity.acceleration_eci(s[None, :3], one * p[L.MU], one * p[L.RE], one * p[L.J2], one * p[L.J3],
                                       one * p[L.J4])[0]
        return np.concatenate([s[3:], acc])

    sol = solve_ivp(f, (0.0, t_end), np.concatenate([r0, v0]), method="DOP853", rtol=1e-13, atol=1e-6)
    lat = geocentric_latitude(np.array([p[L.LAT_GD]]), np.array([p[L.RE]]), np.array([p[L.RP]]))
    t_el = t_eci_to_lpi(np.array([p[L.LON]]), lat, np.array([p[L.AZ]]))
    t_lb0 = t_lpi_to_body(np.array([p[L.PSI0]]), np.array([p[L.THETA0]]), np.array([p[L.PHI0]]))
    tce = t_cbi_to_eci(t_el, t_lb0)[0]
    expect_cbi = tce.T @ (sol.y[:3, -1] - r0 - v0 * t_end)
    assert np.linalg.norm(expect_cbi) > 4e4  # it really fell
    np.testing.assert_allclose(c_cbi, expect_cbi, atol=1e-5)


def test_gravity_does_not_change_relative_motion():
    """Both bodies get (almost) the same gravity acceleration, so the relative motion at release
    is that of the no-gravity run.  The difference is the tidal acceleration, bounded by
    3 mu / r^3 d ~ 2.7e-5 m/s^2 (d = 6.5 m): relative velocity within 2.7e-5 t_q ~ 4e-6 m/s and
    relative position within 1/2 2.7e-5 t_q^2 ~ 3e-7 m.  The absolute motion differs by
    g t_q ~ 1.4 m/s, so the test separates the two by five orders of magnitude."""
    a_on, on = run(_gravity_case(step=0.001))
    a_off, off = run(make_case("paper", integration={"step": 0.001}))

    def rel(a, res):
        y = res.y_release
        v = [t_cbi_to_body_state(y, a.params, b)[0].T @ y[0, 12 * b:12 * b + 3] for b in range(2)]
        return v[0] - v[1], y[0, L.X:L.Z + 1] - y[0, 12 + L.X:12 + L.Z + 1], v[0]

    dv_on, dr_on, v_on = rel(a_on, on)
    dv_off, dr_off, v_off = rel(a_off, off)
    np.testing.assert_allclose(dv_on, dv_off, atol=4e-6)
    np.testing.assert_allclose(dr_on, dr_off, atol=3e-7)
    assert np.linalg.norm(v_on - v_off) > 1.0
