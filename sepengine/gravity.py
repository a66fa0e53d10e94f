"""Gravity with zonal harmonics J2, J3, J4 (Jeyakumar & Nageswara Rao 2006, eqs 7-8, 11-13).

The potential (eq 8) is

    U = -(mu/r) [1 - J2 eta^2 P2(zeta) - J3 eta^3 P3(zeta) - J4 eta^4 P4(zeta)],
    eta = R_E / r,  zeta = Z_I / r,

with the Legendre polynomials P2 = (3 zeta^2 - 1)/2, P3 = (5 zeta^3 - 3 zeta)/2,
P4 = (35 zeta^4 - 30 zeta^2 + 3)/8, which is the paper's bracket term by term.  The acceleration
g = -grad U (eq 7) is taken analytically:

    g = -(mu/r^2) { r_hat [1 - sum_n J_n eta^n ((n+1) P_n + zeta P_n')] + z_hat sum_n J_n eta^n P_n' }.

Units: m, s; accelerations in m/s^2, in ECI components.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, fastmath=False, error_model='numpy')
def _potential(x: float, y: float, z: float, mu: float, re: float, j2: float, j3: float, j4: float) -> float:
    r = math.sqrt(x * x + y * y + z * z)
    eta = re / r
    s = z / r
    p2 = 0.5 * (3.0 * s * s - 1.0)
    p3 = 0.5 * (5.0 * s ** 3 - 3.0 * s)
    p4 = 0.125 * (35.0 * s ** 4 - 30.0 * s * s + 3.0)
    return -mu / r * (1.0 - j2 * eta ** 2 * p2 - j3 * eta ** 3 * p3 - j4 * eta ** 4 * p4)


# inline: the separation kernel calls this in its innermost loop
@njit(cache=True, inline="always")
def _acceleration(x: float, y: float, z: float, mu: float, re: float, j2: float, j3: float,
                  j4: float) -> tuple[float, float, float]:
    r2 = x * x + y * y + z * z
    r = math.sqrt(r2)
    inv_r = 1.0 / r
    s = z * inv_r
    s2 = s * s
    e = re * inv_r
    e2 = e * e
    c2 = j2 * e2
    c3 = j3 * e2 * e
    c4 = j4 * e2 * e2
    p2 = 0.5 * (3.0 * s2 - 1.0)
    p3 = 0.5 * s * (5.0 * s2 - 3.0)
    p4 = 0.125 * (35.0 * s2 * s2 - 30.0 * s2 + 3.0)
    d2 = 3.0 * s
    d3 = 0.5 * (15.0 * s2 - 3.0)
    d4 = 0.5 * s * (35.0 * s2 - 15.0)
    radial = 1.0 - (c2 * (3.0 * p2 + s * d2) + c3 * (4.0 * p3 + s * d3) + c4 * (5.0 * p4 + s * d4))
    axial = c2 * d2 + c3 * d3 + c4 * d4
    k = -mu / r2
    return k * radial * x * inv_r, k * radial * y * inv_r, k * (radial * s + axial)


@njit(cache=True, fastmath=False, error_model='numpy')
def potential(r_eci_m: np.ndarray, mu_m3_s2: np.ndarray, re_m: np.ndarray, j2: np.ndarray,
              j3: np.ndarray, j4: np.ndarray) -> np.ndarray:
    """Eq (8): gravitational potential U (m^2/s^2) at ECI positions (B, 3), batch (B,)."""
    n = r_eci_m.shape[0]
    out = np.empty(n)
    for i in range(n):
        out[i] = _potential(r_eci_m[i, 0], r_eci_m[i, 1], r_eci_m[i, 2], mu_m3_s2[i], re_m[i], j2[i], j3[i], j4[i])
    return out


@njit(cache=True, fastmath=False, error_model='numpy')
def acceleration_eci(r_eci_m: np.ndarray, mu_m3_s2: np.ndarray, re_m: np.ndarray, j2: np.ndarray,
                     j3: np.ndarray, j4: np.ndarray) -> np.ndarray:
    """Eq (7): g = -grad U in ECI components (m/s^2) at ECI positions (B, 3), batch (B, 3)."""
    n = r_eci_m.shape[0]
    out = np.empty((n, 3))
    for i in range(n):
        gx, gy, gz = _acceleration(r_eci_m[i, 0], r_eci_m[i, 1], r_eci_m[i, 2], mu_m3_s2[i], re_m[i], j2[i], j3[i], j4[i])
        out[i, 0] = gx
        out[i, 1] = gy
        out[i, 2] = gz
    return out


@njit(cache=True, fastmath=False, error_model='numpy')
def _gradient_torque(ux: float, uy: float, uz: float, r: float, mu: float, inertia: np.ndarray) -> tuple[float, float, float]:
    # M = 3 mu / r^3 (u x I u), u the unit vector from the Earth's centre to the CG in body axes.
    ix = inertia[0, 0] * ux + inertia[0, 1] * uy + inertia[0, 2] * uz
    iy = inertia[1, 0] * ux + inertia[1, 1] * uy + inertia[1, 2] * uz
    iz = inertia[2, 0] * ux + inertia[2, 1] * uy + inertia[2, 2] * uz
    k = 3.0 * mu / (r * r * r)
    return k * (uy * iz - uz * iy), k * (uz * ix - ux * iz), k * (ux * iy - uy * ix)


def gradient_torque_body(r_body_m: np.ndarray, mu_m3_s2: np.ndarray, inertia_kg_m2: np.ndarray) -> np.ndarray:
    """Eq (13) as the gravity-gradient moment about the CG, N m, batch (B, 3).

    Eq (13), M_g = r_CG x F_g, is the moment of the gravity force applied at the centre of gravity
    about the centre of mass; in the Earth's field their offset is what produces the gravity-gradient
    moment, whose leading term is 3 mu / r^3 (u x I u) with u = r_body / |r_body|, the CG's position
    from the Earth's centre in body axes (docs/validation.md explains why we do not read r_CG as the
    CG station).
    """
    r_body_m = np.asarray(r_body_m, dtype=float)
    rn = np.linalg.norm(r_body_m, axis=-1)
    u = r_body_m / rn[:, None]
    iu = np.einsum("bij,bj->bi", np.asarray(inertia_kg_m2, dtype=float), u)
    return 3.0 * np.asarray(mu_m3_s2)[:, None] / rn[:, None] ** 3 * np.cross(u, iu)
