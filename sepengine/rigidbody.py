"""Rigid-body equations of motion in body axes (Jeyakumar & Nageswara Rao 2006, eqs 1-6).

For one body with mass m, inertia tensor I about its CG (eq 3), body rates omega = (r, q, p)
along the yaw, pitch and roll axes, body-axis velocity v (relative to the non-rotating CBI frame),
external force F and moment M in body axes:

    dv/dt     = -omega x v + F/m                              (eq 4, = eq 1)
    domega/dt = I^-1 (M - omega x I omega)                    (eq 5, = eq 2 with L = I omega)
    d(psi, theta, phi)/dt from eq (6)
    d(position_CBI)/dt = T_CBI->body^T v                      ("applying the inverse transformation
                                                               ... and integrating", Sec. 2.4)

Units: m, s, kg, rad; forces N, moments N m.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .frames import _euler_rates


@njit(cache=True)
def _body_derivative(v: np.ndarray, w: np.ndarray, euler: np.ndarray, t_cbi_body: np.ndarray,
                     force_n: np.ndarray, moment_nm: np.ndarray, mass_kg: float, inertia: np.ndarray,
                     inv_inertia: np.ndarray, out: np.ndarray) -> None:
    """Writes (dv, dpos, domega, deuler) for one body into out[0:12]."""
    r, q, p = w[0], w[1], w[2]
    vx, vy, vz = v[0], v[1], v[2]
    inv_m = 1.0 / mass_kg
    # eq (4)
    out[0] = p * vy - q * vz + force_n[0] * inv_m
    out[1] = r * vz - p * vx + force_n[1] * inv_m
    out[2] = q * vx - r * vy + force_n[2] * inv_m
    # dr_CBI/dt = T^T v
    for i in range(3):
        out[3 + i] = t_cbi_body[0, i] * vx + t_cbi_body[1, i] * vy + t_cbi_body[2, i] * vz
    # eq (5): L = I omega (eq 3), dw = I^-1 (M - omega x L)
    lx = inertia[0, 0] * r + inertia[0, 1] * q + inertia[0, 2] * p
    ly = inertia[1, 0] * r + inertia[1, 1] * q + inertia[1, 2] * p
    lz = inertia[2, 0] * r + inertia[2, 1] * q + inertia[2, 2] * p
    bx = p * ly - q * lz + moment_nm[0]
    by = r * lz - p * lx + moment_nm[1]
    bz = q * lx - r * ly + moment_nm[2]
    for i in range(3):
        out[6 + i] = inv_inertia[i, 0] * bx + inv_inertia[i, 1] * by + inv_inertia[i, 2] * bz
    # eq (6)
    a, b, c = _euler_rates(r, q, p, euler[0], euler[2])
    out[9] = a
    out[10] = b
    out[11] = c


@njit(cache=True)
def body_derivative(v_m_s: np.ndarray, body_rates_rad_s: np.ndarray, euler_rad: np.ndarray,
                    t_cbi_to_body: np.ndarray, force_n: np.ndarray, moment_nm: np.ndarray,
                    mass_kg: np.ndarray, inertia_kg_m2: np.ndarray) -> np.ndarray:
    """Eqs (4)-(6) for a batch of bodies: returns (B, 12) = (dv, dpos_CBI, domega, deuler)/dt.

    Shapes: v, rates, euler, force, moment (B, 3); t_cbi_to_body, inertia (B, 3, 3); mass (B,)."""
    n = v_m_s.shape[0]
    out = np.empty((n, 12))
    for i in range(n):
        inv = np.linalg.inv(inertia_kg_m2[i])
        _body_derivative(v_m_s[i], body_rates_rad_s[i], euler_rad[i], t_cbi_to_body[i], force_n[i],
                         moment_nm[i], mass_kg[i], inertia_kg_m2[i], inv, out[i])
    return out


def kinetic_energy_j(v_m_s: np.ndarray, body_rates_rad_s: np.ndarray, mass_kg: np.ndarray,
                     inertia_kg_m2: np.ndarray) -> np.ndarray:
    """Translational plus rotational kinetic energy, J, batch (B,)."""
    v = np.asarray(v_m_s, float)
    w = np.asarray(body_rates_rad_s, float)
    iw = np.einsum("bij,bj->bi", np.asarray(inertia_kg_m2, float), w)
    return 0.5 * np.asarray(mass_kg) * np.einsum("bi,bi->b", v, v) + 0.5 * np.einsum("bi,bi->b", w, iw)
