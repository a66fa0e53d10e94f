"""Reference frames and transforms (Jeyakumar & Nageswara Rao 2006, Sec. 2.2, eqs 9-10, Figs 1-3).

Frames:

* ECI - Earth-centred inertial: X_I, Y_I in the equatorial plane, Z_I to the north pole.  X_I is
  taken through the launch meridian's longitude origin at launch (t = 0), so the launch station's
  inertial longitude at launch equals its longitude Theta.
* LPI - launch-point inertial: fixed in inertial space at launch; X_T horizontal along the launch
  azimuth, Y_T horizontal to its left, Z_T along the geocentric up (rows of T_EL, eq 9).
* body - origin at each body's CG; X yaw, Y pitch, Z roll (forward).
* CBI - common-body inertial: the combined body's axes just before separation, origin at the
  combined CG at the separation instant, moving with the combined body's velocity at that
  instant, never rotating.

All transforms are passive (they map the components of a vector from one frame to another) and
named ``t_<from>_to_<to>``.  Each scalar kernel ``_x_into`` writes into ``out`` so that the
integration kernel allocates nothing; each public function takes arrays with a leading batch axis.
Angles in radians, lengths in metres.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# ----------------------------------------------------------------------------- scalar kernels


@njit(cache=True, fastmath=False, error_model='numpy')
def _geocentric_latitude(geodetic_rad: float, re_m: float, rp_m: float) -> float:
    # Inverse of Phi_GD = atan((R_E/R_P)^2 tan Phi_GC) (Sec. 2.2); atan2 keeps the poles finite.
    return math.atan2((rp_m / re_m) ** 2 * math.sin(geodetic_rad), math.cos(geodetic_rad))


@njit(cache=True, fastmath=False, error_model='numpy')
def _t_eci_to_lpi_into(lon: float, lat_gc: float, az: float, out: np.ndarray) -> None:
    """Eq (9), T_EL: ECI -> LPI, from launch longitude Theta, geocentric latitude Phi_GC and
    azimuth A_z (rad)."""
    ca, sa = math.cos(az), math.sin(az)
    cl, sl = math.cos(lat_gc), math.sin(lat_gc)
    ct, st = math.cos(lon), math.sin(lon)
    out[0, 0] = -ca * sl * ct - sa * st
    out[0, 1] = -ca * sl * st + sa * ct
    out[0, 2] = ca * cl
    out[1, 0] = -sa * sl * ct + ca * st
    out[1, 1] = -sa * sl * st - ca * ct
    out[1, 2] = sa * cl
    out[2, 0] = cl * ct
    out[2, 1] = cl * st
    out[2, 2] = sl


@njit(cache=True, fastmath=False, error_model='numpy')
def _t_lpi_to_body_into(psi: float, theta: float, phi: float, out: np.ndarray) -> None:
    """Eq (10), T_LB: LPI -> body for yaw psi, pitch theta, roll phi (rad).

    The entries of eq (10) are those of R_z(phi) R_x(psi) R_y(theta): pitch first about Y, then
    yaw about the new X, then roll about Z - the sequence whose kinematics are eq (6).
    """
    cp, sp = math.cos(psi), math.sin(psi)
    ct, st = math.cos(theta), math.sin(theta)
    cf, sf = math.cos(phi), math.sin(phi)
    out[0, 0] = cf * ct + sf * sp * st
    out[0, 1] = sf * cp
    out[0, 2] = -cf * st + sf * sp * ct
    out[1, 0] = -sf * ct + cf * sp * st
    out[1, 1] = cf * cp
    out[1, 2] = sf * st + cf * sp * ct
    out[2, 0] = cp * st
    out[2, 1] = -sp
    out[2, 2] = cp * ct


@njit(cache=True, fastmath=False, error_model='numpy')
def _matmul3_into(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    for i in range(3):
        for j in range(3):
            out[i, j] = a[i, 0] * b[0, j] + a[i, 1] * b[1, j] + a[i, 2] * b[2, j]


@njit(cache=True, fastmath=False, error_model='numpy')
def _matmul3t_into(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """out = a @ b.T"""
    for i in range(3):
        for j in range(3):
            out[i, j] = a[i, 0] * b[j, 0] + a[i, 1] * b[j, 1] + a[i, 2] * b[j, 2]


@njit(cache=True, fastmath=False, error_model='numpy')
def _euler_rates(r: float, q: float, p: float, psi: float, phi: float) -> tuple[float, float, float]:
    """Eq (6): (psi_dot, theta_dot, phi_dot) from body rates (r, q, p), rad/s."""
    cf, sf = math.cos(phi), math.sin(phi)
    sec = 1.0 / math.cos(psi)
    w = sf * r + cf * q
    return cf * r - sf * q, w * sec, w * math.tan(psi) + p


# ----------------------------------------------------------------------------- batch API


@njit(cache=True, fastmath=False, error_model='numpy')
def geocentric_latitude(geodetic_latitude_rad: np.ndarray, re_m: np.ndarray, rp_m: np.ndarray) -> np.ndarray:
    """Geocentric latitude Phi_GC from geodetic Phi_GD (Sec. 2.2), rad, batch (B,)."""
    n = geodetic_latitude_rad.shape[0]
    out = np.empty(n)
    for i in range(n):
        out[i] = _geocentric_latitude(geodetic_latitude_rad[i], re_m[i], rp_m[i])
    return out


def geodetic_latitude(geocentric_latitude_rad: np.ndarray, re_m: np.ndarray, rp_m: np.ndarray) -> np.ndarray:
    """Phi_GD = atan((R_E/R_P)^2 tan Phi_GC) (Sec. 2.2), rad, batch (B,)."""
    g = np.asarray(geocentric_latitude_rad, dtype=float)
    return np.arctan2((np.asarray(re_m) / np.asarray(rp_m)) ** 2 * np.sin(g), np.cos(g))


def surface_radius_m(geocentric_latitude_rad: np.ndarray, re_m: np.ndarray, rp_m: np.ndarray) -> np.ndarray:
    """R_S, the Earth's radius under geocentric latitude Phi_GC (Sec. 2.2, Fig. 3), m, batch (B,)."""
    s = np.sin(np.asarray(geocentric_latitude_rad, dtype=float))
    re = np.asarray(re_m, dtype=float)
    return re / np.sqrt(1.0 + ((re / np.asarray(rp_m)) ** 2 - 1.0) * s * s)


def position_geodesy(r_eci_m: np.ndarray, t_s: np.ndarray, re_m: np.ndarray, rp_m: np.ndarray,
                     omega_e_rad_s: np.ndarray) -> dict[str, np.ndarray]:
    """Geocentric and geodetic latitude, inertial and Earth-relative longitude
    (Theta_R = Theta_I - Omega_E t) and altitude h = r_I - R_S of ECI positions (B, 3) (Sec. 2.2).
    Angles in rad, lengths in m."""
    r = np.asarray(r_eci_m, dtype=float)
    rn = np.linalg.norm(r, axis=-1)
    gc = np.arcsin(r[..., 2] / rn)
    lon_i = np.arctan2(r[..., 1], r[..., 0])
    lon_r = np.angle(np.exp(1j * (lon_i - np.asarray(omega_e_rad_s) * np.asarray(t_s))))
    return {
        "geocentric_latitude_rad": gc,
        "geodetic_latitude_rad": geodetic_latitude(gc, re_m, rp_m),
        "inertial_longitude_rad": lon_i,
        "earth_longitude_rad": lon_r,
        "altitude_m": rn - surface_radius_m(gc, re_m, rp_m),
    }


@njit(cache=True, fastmath=False, error_model='numpy')
def t_eci_to_lpi(longitude_rad: np.ndarray, geocentric_latitude_rad: np.ndarray, azimuth_rad: np.ndarray) -> np.ndarray:
    """Eq (9), T_EL: ECI -> LPI, batch (B, 3, 3)."""
    n = longitude_rad.shape[0]
    out = np.empty((n, 3, 3))
    for i in range(n):
        _t_eci_to_lpi_into(longitude_rad[i], geocentric_latitude_rad[i], azimuth_rad[i], out[i])
    return out


@njit(cache=True, fastmath=False, error_model='numpy')
def t_lpi_to_body(psi_rad: np.ndarray, theta_rad: np.ndarray, phi_rad: np.ndarray) -> np.ndarray:
    """Eq (10), T_LB: LPI -> body, batch (B, 3, 3)."""
    n = psi_rad.shape[0]
    out = np.empty((n, 3, 3))
    for i in range(n):
        _t_lpi_to_body_into(psi_rad[i], theta_rad[i], phi_rad[i], out[i])
    return out


def t_cbi_to_body(psi_rad: np.ndarray, theta_rad: np.ndarray, phi_rad: np.ndarray,
                  psi0_rad: np.ndarray, theta0_rad: np.ndarray, phi0_rad: np.ndarray) -> np.ndarray:
    """CBI -> body: T_LB(psi, theta, phi) T_LB(psi0, theta0, phi0)^T, batch (B, 3, 3).

    The CBI axes are the combined body's axes at separation, i.e. the LPI axes turned by the
    initial attitude; the paper's remark under eq (10) is this product (docs/validation.md).
    One compiled loop (the product of two eq-10 matrices per case): the Monte Carlo's outputs
    call it eight times per block, and numpy's stacked 3x3 matmul and temporaries cost 5x more."""
    f = [np.ascontiguousarray(np.broadcast_to(np.asarray(a, float), np.shape(psi_rad))).ravel()
         for a in (psi_rad, theta_rad, phi_rad, psi0_rad, theta0_rad, phi0_rad)]
    return _t_cbi_to_body(*f).reshape(np.shape(psi_rad) + (3, 3))


@njit(cache=True, fastmath=False, error_model='numpy')
def _t_cbi_to_body(psi: np.ndarray, theta: np.ndarray, phi: np.ndarray, psi0: np.ndarray, theta0: np.ndarray,
                   phi0: np.ndarray) -> np.ndarray:
    n = psi.shape[0]
    out = np.empty((n, 3, 3))
    a = np.empty((3, 3))
    b = np.empty((3, 3))
    for i in range(n):
        _t_lpi_to_body_into(psi[i], theta[i], phi[i], a)
        _t_lpi_to_body_into(psi0[i], theta0[i], phi0[i], b)
        for r in range(3):
            for c in range(3):
                out[i, r, c] = a[r, 0] * b[c, 0] + a[r, 1] * b[c, 1] + a[r, 2] * b[c, 2]
    return out


def t_cbi_to_eci(t_eci_to_lpi_: np.ndarray, t_lpi_to_body0: np.ndarray) -> np.ndarray:
    """CBI -> ECI: (T_LB0 T_EL)^T, batch (B, 3, 3)."""
    return np.swapaxes(t_lpi_to_body0 @ t_eci_to_lpi_, -1, -2)


@njit(cache=True, fastmath=False, error_model='numpy')
def euler_rates(body_rates_rad_s: np.ndarray, euler_rad: np.ndarray) -> np.ndarray:
    """Eq (6): Euler-angle rates (psi_dot, theta_dot, phi_dot) from body rates (r, q, p), rad/s,
    batch (B, 3); ``euler_rad`` is (psi, theta, phi)."""
    n = body_rates_rad_s.shape[0]
    out = np.empty((n, 3))
    for i in range(n):
        a, b, c = _euler_rates(body_rates_rad_s[i, 0], body_rates_rad_s[i, 1], body_rates_rad_s[i, 2],
                               euler_rad[i, 0], euler_rad[i, 2])
        out[i, 0] = a
        out[i, 1] = b
        out[i, 2] = c
    return out


def euler_from_t_lpi_to_body(t: np.ndarray) -> np.ndarray:
    """Inverse of eq (10): (psi, theta, phi) in rad from T_LB, batch (B, 3, 3) -> (B, 3)."""
    t = np.asarray(t, dtype=float)
    psi = np.arcsin(np.clip(-t[..., 2, 1], -1.0, 1.0))
    theta = np.arctan2(t[..., 2, 0], t[..., 2, 2])
    phi = np.arctan2(t[..., 0, 1], t[..., 1, 1])
    return np.stack([psi, theta, phi], axis=-1)
