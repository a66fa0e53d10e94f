"""Frames and transforms (Jeyakumar & Nageswara Rao 2006, eqs 6, 9, 10; Sec. 2.2 geodesy).

Every closed-form check here is at machine precision (a few ulp of 1): the transforms are
products of sines and cosines of O(1) angles, so errors above ~1e-14 mean a wrong formula.
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from sepengine import frames

ANG = st.floats(-math.pi, math.pi, allow_nan=False)
# yaw psi must stay off +-90 deg, the singularity of eq (6)
PSI = st.floats(-1.5, 1.5, allow_nan=False)
LAT = st.floats(-math.pi / 2, math.pi / 2, allow_nan=False)

ORTHO_TOL = 1e-14  # |T T^T - 1| of a product of exact rotations: a few ulp


def rx(a: float) -> np.ndarray:
    """Passive rotation by a about X (components in the turned frame)."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, s], [0, -s, c]])


def ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]])


def rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])


def skew(w: np.ndarray) -> np.ndarray:
    return np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])


def assert_rotation(t: np.ndarray) -> None:
    assert np.max(np.abs(t @ t.T - np.eye(3))) < ORTHO_TOL
    assert abs(np.linalg.det(t) - 1.0) < ORTHO_TOL


def _a(x: float) -> np.ndarray:
    return np.array([x], dtype=float)


@settings(max_examples=200, deadline=None)
@given(lon=ANG, lat=LAT, az=ANG)
def test_t_eci_to_lpi_is_a_rotation(lon, lat, az):
    assert_rotation(frames.t_eci_to_lpi(_a(lon), _a(lat), _a(az))[0])


@settings(max_examples=200, deadline=None)
@given(lon=ANG, lat=LAT, az=ANG)
def test_t_eci_to_lpi_axes_are_downrange_left_up(lon, lat, az):
    """Eq (9) rows: X_T = cos A_z N + sin A_z E (horizontal, along the azimuth from north),
    Y_T = Z_T x X_T (left of downrange), Z_T = geocentric up of (Theta, Phi_GC)."""
    t = frames.t_eci_to_lpi(_a(lon), _a(lat), _a(az))[0]
    up = np.array([math.cos(lat) * math.cos(lon), math.cos(lat) * math.sin(lon), math.sin(lat)])
    north = np.array([-math.sin(lat) * math.cos(lon), -math.sin(lat) * math.sin(lon), math.cos(lat)])
    east = np.array([-math.sin(lon), math.cos(lon), 0.0])
    x_t = math.cos(az) * north + math.sin(az) * east
    np.testing.assert_allclose(t[0], x_t, atol=1e-15)
    np.testing.assert_allclose(t[2], up, atol=1e-15)
    np.testing.assert_allclose(t[1], np.cross(up, x_t), atol=1e-15)


@settings(max_examples=200, deadline=None)
@given(psi=PSI, theta=ANG, phi=ANG)
def test_t_lpi_to_body_is_rz_phi_rx_psi_ry_theta(psi, theta, phi):
    """Eq (10) is the passive sequence pitch (Y, theta), then yaw (X, psi), then roll (Z, phi)."""
    t = frames.t_lpi_to_body(_a(psi), _a(theta), _a(phi))[0]
    assert_rotation(t)
    np.testing.assert_allclose(t, rz(phi) @ rx(psi) @ ry(theta), atol=1e-15)


@settings(max_examples=200, deadline=None)
@given(psi=PSI, theta=ANG, phi=ANG, w=st.lists(st.floats(-1, 1), min_size=3, max_size=3))
def test_eq6_kinematics_match_eq10(psi, theta, phi, w):
    """d/dt T_LB = -skew(omega) T_LB for a passive LPI->body matrix, with the Euler rates of eq (6).

    Central difference of T_LB along the eq (6) rates with h = 1e-6: truncation ~h^2 = 1e-12,
    roundoff ~1e-16/h = 1e-10, and sec(psi) <= 1/cos(1.5) ~ 14 amplifies both -> tol 5e-9."""
    w = np.array(w)
    e = np.array([psi, theta, phi])
    rates = frames.euler_rates(w[None, :], e[None, :])[0]
    h = 1e-6
    tp = frames.t_lpi_to_body(*[_a(x) for x in e + h * rates])[0]
    tm = frames.t_lpi_to_body(*[_a(x) for x in e - h * rates])[0]
    t0 = frames.t_lpi_to_body(*[_a(x) for x in e])[0]
    np.testing.assert_allclose((tp - tm) / (2 * h), -skew(w) @ t0, atol=5e-9)


@settings(max_examples=200, deadline=None)
@given(psi=PSI, theta=ANG, phi=ANG, psi0=PSI, theta0=ANG, phi0=ANG, lon=ANG, lat=LAT, az=ANG)
def test_cbi_transforms_are_rotations(psi, theta, phi, psi0, theta0, phi0, lon, lat, az):
    tcb = frames.t_cbi_to_body(_a(psi), _a(theta), _a(phi), _a(psi0), _a(theta0), _a(phi0))[0]
    assert_rotation(tcb)
    t_el = frames.t_eci_to_lpi(_a(lon), _a(lat), _a(az))
    t_lb0 = frames.t_lpi_to_body(_a(psi0), _a(theta0), _a(phi0))
    tce = frames.t_cbi_to_eci(t_el, t_lb0)[0]
    assert_rotation(tce)
    # at separation the body axes are the CBI axes (Sec. 2, "X_L, Y_L, Z_L coincide with body axes")
    t_same = frames.t_cbi_to_body(_a(psi0), _a(theta0), _a(phi0), _a(psi0), _a(theta0), _a(phi0))[0]
    np.testing.assert_allclose(t_same, np.eye(3), atol=1e-15)
    # CBI -> ECI then ECI -> LPI -> body(initial) is the identity
    np.testing.assert_allclose(t_lb0[0] @ t_el[0] @ tce, np.eye(3), atol=1e-14)


@settings(max_examples=200, deadline=None)
@given(psi=PSI, theta=ANG, phi=ANG)
def test_euler_inverse_round_trip(psi, theta, phi):
    t = frames.t_lpi_to_body(_a(psi), _a(theta), _a(phi))
    e = frames.euler_from_t_lpi_to_body(t)[0]
    np.testing.assert_allclose(frames.t_lpi_to_body(*[_a(x) for x in e])[0], t[0], atol=1e-14)
    assert abs(e[0] - psi) < 1e-12


RE, RP = 6378165.6, 6356783.8


@settings(max_examples=200, deadline=None)
@given(gd=st.floats(-math.pi / 2, math.pi / 2))
def test_geodetic_geocentric_round_trip(gd):
    gc = frames.geocentric_latitude(_a(gd), _a(RE), _a(RP))
    back = frames.geodetic_latitude(gc, _a(RE), _a(RP))
    assert abs(back[0] - gd) < 1e-15 * max(1.0, abs(gd)) * 4
    # the geocentric latitude is closer to the equator (R_P < R_E), same sign
    assert abs(gc[0]) <= abs(gd) + 1e-16


def test_geocentric_latitude_closed_form_at_launch_site():
    """Phi_GC = atan((R_P/R_E)^2 tan Phi_GD) (Sec. 2.2) at the paper's 13.73204 deg."""
    gd = math.radians(13.73204)
    expect = math.atan((RP / RE) ** 2 * math.tan(gd))
    assert abs(frames.geocentric_latitude(_a(gd), _a(RE), _a(RP))[0] - expect) < 1e-16


def test_surface_radius_and_altitude():
    """R_S = R_E at the equator, R_P at the poles (Sec. 2.2); h = r_I - R_S."""
    rs = frames.surface_radius_m(np.array([0.0, math.pi / 2, -math.pi / 2]), np.full(3, RE), np.full(3, RP))
    np.testing.assert_allclose(rs, [RE, RP, RP], rtol=1e-15)
    r = np.array([[RE + 1000.0, 0.0, 0.0], [0.0, 0.0, RP + 2000.0]])
    g = frames.position_geodesy(r, np.zeros(2), np.full(2, RE), np.full(2, RP), np.full(2, 7.29211e-5))
    np.testing.assert_allclose(g["altitude_m"], [1000.0, 2000.0], atol=1e-8)
    # Earth-relative longitude Theta_R = Theta_I - Omega_E t
    g = frames.position_geodesy(r[:1], np.array([1000.0]), _a(RE), _a(RP), _a(7.29211e-5))
    assert abs(g["earth_longitude_rad"][0] - (-7.29211e-2)) < 1e-15
