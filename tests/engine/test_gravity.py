"""J2-J4 gravity (eqs 7-8): closed forms at the equator and the poles, and the analytic
gradient against a numerical gradient of the eq (8) potential."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from sepengine import gravity

MU, RE = 3.9860253e14, 6378165.6
J2, J3, J4 = 1.0827e-3, -2.3e-6, -1.8e-6


def g(r: np.ndarray, j2=J2, j3=J3, j4=J4) -> np.ndarray:
    r = np.atleast_2d(np.asarray(r, float))
    n = r.shape[0]
    return gravity.acceleration_eci(r, np.full(n, MU), np.full(n, RE), np.full(n, j2), np.full(n, j3), np.full(n, j4))


def u(r: np.ndarray) -> np.ndarray:
    r = np.atleast_2d(np.asarray(r, float))
    n = r.shape[0]
    return gravity.potential(r, np.full(n, MU), np.full(n, RE), np.full(n, J2), np.full(n, J3), np.full(n, J4))


# rtol 1e-14: the closed forms below are the same few floating-point operations in another order
R = 6.6124e6


def test_equator_closed_form():
    """zeta = 0: g_r = -mu/r^2 (1 + 3/2 J2 eta^2 - 15/8 J4 eta^4) (P2(0) = -1/2, P4(0) = 3/8);
    the odd zonal J3 gives a northward g_z = +3/2 J3 eta^3 mu/r^2 (P3'(0) = -3/2)."""
    eta = RE / R
    got = g([R, 0.0, 0.0])[0]
    gr = -MU / R**2 * (1 + 1.5 * J2 * eta**2 - 15.0 / 8.0 * J4 * eta**4)
    gz = 1.5 * J3 * eta**3 * MU / R**2
    np.testing.assert_allclose(got[0], gr, rtol=1e-14)
    np.testing.assert_allclose(got[2], gz, rtol=1e-12)
    assert got[1] == 0.0
    # same at another longitude: the zonal field is axisymmetric
    got45 = g([R / np.sqrt(2), R / np.sqrt(2), 0.0])[0]
    np.testing.assert_allclose(np.hypot(got45[0], got45[1]), -gr, rtol=1e-14)


def test_poles_closed_form():
    """zeta = +-1, P_n(+-1) = (+-1)^n: g_z = -+mu/r^2 (1 - 3 J2 eta^2 -+ 4 J3 eta^3 - 5 J4 eta^4)."""
    eta = RE / R
    north = g([0.0, 0.0, R])[0]
    south = g([0.0, 0.0, -R])[0]
    np.testing.assert_allclose(north[2], -MU / R**2 * (1 - 3 * J2 * eta**2 - 4 * J3 * eta**3 - 5 * J4 * eta**4), rtol=1e-14)
    np.testing.assert_allclose(south[2], MU / R**2 * (1 - 3 * J2 * eta**2 + 4 * J3 * eta**3 - 5 * J4 * eta**4), rtol=1e-14)
    assert north[0] == north[1] == south[0] == south[1] == 0.0


def test_point_mass_limit():
    r = np.array([-5.04096e6, 4.2639e6, -3.63485e5])
    got = g(r, 0.0, 0.0, 0.0)[0]
    np.testing.assert_allclose(got, -MU * r / np.linalg.norm(r) ** 3, rtol=1e-15)


@settings(max_examples=100, deadline=None)
@given(d=st.lists(st.floats(-1, 1), min_size=3, max_size=3).filter(lambda v: np.linalg.norm(v) > 0.1),
       rad=st.floats(6.4e6, 4.2e7))
def test_gradient_matches_numerical_gradient_of_eq8(d, rad):
    """g = -grad U (eq 7).  Central differences with h = 10 m: U ~ 6e7 m^2/s^2 so roundoff is
    ~1e-16 * 6e7 / 10 ~ 1e-9 m/s^2, truncation ~h^2 mu/r^4 ~ 1e-11; tolerance 1e-8 m/s^2
    (1e-9 of |g|): a wrong coefficient of J4 (its term is ~1e-5 m/s^2) would fail by 1e3."""
    r = np.array(d) / np.linalg.norm(d) * rad
    h = 10.0
    num = np.empty(3)
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        num[i] = -(u(r + e)[0] - u(r - e)[0]) / (2 * h)
    np.testing.assert_allclose(g(r)[0], num, atol=1e-8)


def test_gradient_torque_closed_form():
    """Leading gravity-gradient moment 3 mu/r^3 u x I u: zero along a principal axis, and
    3 mu/r^3 (Izz - Iyy) sin a cos a about X for u tilted by a from Z in the YZ plane."""
    inertia = np.diag([663.0, 769.0, 809.0])[None]
    for axis in np.eye(3):
        m = gravity.gradient_torque_body((R * axis)[None], np.array([MU]), inertia)
        assert np.max(np.abs(m)) == 0.0
    a = 0.3
    rb = R * np.array([0.0, np.sin(a), np.cos(a)])
    m = gravity.gradient_torque_body(rb[None], np.array([MU]), inertia)[0]
    np.testing.assert_allclose(m[0], 3 * MU / R**3 * (809.0 - 769.0) * np.sin(a) * np.cos(a), rtol=1e-14)
    assert abs(m[1]) < 1e-20 and abs(m[2]) < 1e-20
