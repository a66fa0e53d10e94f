"""Helical compression springs between the two bodies (Jeyakumar & Nageswara Rao 2006, Sec. 2.3,
eqs 14-17).

Three models:

* ``paper`` - eqs (14)-(15): spring j pushes each body along that body's own roll axis with the
  prescribed force kappa_j xi_j cos(w t), w = sqrt(sum_j kappa_j / m*), m* = m_M m_S / (m_M + m_S),
  until the quarter period t_q = pi / (2 w); its moment is r_Sj x F_Sj about each CG.  The paper
  writes f_S = (1/2 pi) sqrt(n kappa / m*) and cos(f_S t); we read the argument as the angular
  frequency, the only reading under which the force vanishes at the "1/4th of the period" where
  the paper stops (docs/validation.md).  This is exactly the force history of the ideal 1-D
  two-body spring oscillator.
* ``contact`` - each spring is a push-only linear spring between its seat on the ongoing body and
  its seat on the spent body: force kappa_j (L_free_j - L_j) along the line joining the seats while
  the spring is compressed, none once it reaches its free length.  Equal and opposite on the two
  bodies and along the line joining the points of application, it conserves linear and angular
  momentum exactly.
* ``plunger`` - a guided plunger per spring (``plunger_force_cbi``): the housing is fixed in one
  body (``housing``, default the spent body) along that body's roll axis; the plunger tip pushes
  the other body's flat pad along the housing axis, at the point where that axis meets the pad,
  with the force of its compression along the axis, push-only, none beyond full extension.  Unlike
  ``contact`` the line of action does not lean as the bodies turn, so the tip-off does not depend
  on the spring length; unlike ``paper`` the force follows the compression and each spring leaves
  at its own instant.  Optional Coulomb friction at each pad (``pad_friction_force_cbi``,
  coefficient ``pad_friction_coefficient``): the force mu N opposing the pad's slip across the
  plunger tip, smoothed near zero slip, applied equal and opposite on the two bodies at the contact
  point (docs/validation.md, Sec. 4.1, eqs P1-P4).

Force laws of the compression-driven models: linear, kappa_j c, or a tabulated force-compression
curve (measured data, ``SpringSystem.force_curve``) times its factor (``force_curve_scale``),
interpolated by the monotone C1 piecewise cubic of Fritsch & Carlson (PCHIP, scipy's
``PchipInterpolator``): ``pchip_table`` gives its coefficients (computed once, at pack time) and
``curve_force_n`` evaluates them as the kernel does; beyond the table's ends the end intervals'
cubics continue (scipy's ``extrapolate=True``).

Spring seat geometry (Sec. 2.3): lateral position (r_s cos delta, -r_s sin delta) from the geometric
axis, at the seat station; relative to a CG at (X, Y, station Z) the body-axis arm is
(r_s cos delta - X, -r_s sin delta - Y, Z - station).  Units: N/m, m, kg, s, rad.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from . import layout as L

#: v_eps of the pad friction (eq P4), m/s: the slip speed below which Coulomb friction is smoothed
#: into a viscous one.  Below it the friction acts as a damper of rate mu N / v_eps on the slip, with
#: a time constant tau = m_eff v_eps / (mu N) (m_eff the effective mass of the slip, ~ 250 kg on the
#: paper's case): at 0.01 m/s and mu = 0.3 tau ~ 0.8 ms, two default RK4 steps (0.0025 t_q =
#: 0.38 ms), inside RK4's stability limit (h < 2.8 tau); a smaller v_eps makes the right-hand side
#: stiffer than the fixed step can follow.  Above it the force is within 1 % of Coulomb's once the
#: slip exceeds 0.07 m/s; where the pads stick (the lateral load below mu N) the slip stays well
#: below v_eps and the model is a stiff viscous coupling (docs/validation.md, plunger friction).
PAD_SLIP_SMOOTHING_M_S = 1e-2


def reduced_mass_kg(mass_ongoing_kg: np.ndarray, mass_spent_kg: np.ndarray) -> np.ndarray:
    """m* = m_M m_S / (m_M + m_S) (Sec. 2.3), kg, batch."""
    a = np.asarray(mass_ongoing_kg, float)
    b = np.asarray(mass_spent_kg, float)
    return a * b / (a + b)


def angular_frequency_rad_s(stiffness_n_per_m: np.ndarray, enabled: np.ndarray, reduced_mass: np.ndarray) -> np.ndarray:
    """w = sqrt(sum_j kappa_j / m*) over the enabled springs, rad/s; stiffness (B, n), m* (B,)."""
    k = np.sum(np.asarray(stiffness_n_per_m, float) * (np.asarray(enabled) > 0.5), axis=-1)
    return np.sqrt(k / np.asarray(reduced_mass, float))


def quarter_period_s(stiffness_n_per_m: np.ndarray, enabled: np.ndarray, reduced_mass: np.ndarray) -> np.ndarray:
    """t_q = pi / (2 w), the spring relaxation time of Sec. 4, s, batch (B,)."""
    return 0.5 * math.pi / angular_frequency_rad_s(stiffness_n_per_m, enabled, reduced_mass)


def seat_arms_body_m(radius_m: np.ndarray, azimuth_rad: np.ndarray, seat_station_m: np.ndarray,
                     cg_x_m: np.ndarray, cg_y_m: np.ndarray, cg_z_m: np.ndarray) -> np.ndarray:
    """Body-axis position of each spring seat relative to the body CG (the r_Sj of eq 15), m.

    radius, azimuth, station: (B, n); CG: (B,).  Returns (B, n, 3)."""
    r = np.asarray(radius_m, float)
    a = np.asarray(azimuth_rad, float)
    return np.stack(
        [
            r * np.cos(a) - np.asarray(cg_x_m, float)[:, None],
            -r * np.sin(a) - np.asarray(cg_y_m, float)[:, None],
            np.asarray(cg_z_m, float)[:, None] - np.asarray(seat_station_m, float),
        ],
        axis=-1,
    )


def paper_force_moment(t_s: np.ndarray, omega_rad_s: np.ndarray, stiffness_n_per_m: np.ndarray,
                       stroke_m: np.ndarray, enabled: np.ndarray, arms_m: np.ndarray,
                       sign: float) -> tuple[np.ndarray, np.ndarray]:
    """Eqs (14)-(15) for one body: F_S = sum_j F_Sj, M_S = sum_j r_Sj x F_Sj, body axes (B, 3).

    F_Sj = sign kappa_j xi_j cos(w t) k for t below the quarter period, zero after; ``sign`` is +1
    for the ongoing body (pushed forward) and -1 for the spent body."""
    t = np.asarray(t_s, float)
    w = np.asarray(omega_rad_s, float)
    c = np.where(w * t < 0.5 * math.pi, np.cos(w * t), 0.0)
    fz = sign * np.asarray(stiffness_n_per_m) * np.asarray(stroke_m) * (np.asarray(enabled) > 0.5) * c[:, None]
    f = np.zeros(fz.shape + (3,))
    f[..., 2] = fz
    return f.sum(axis=1), np.cross(np.asarray(arms_m, float), f).sum(axis=1)


def contact_force_cbi(seat_ongoing_cbi_m: np.ndarray, seat_spent_cbi_m: np.ndarray,
                      stiffness_n_per_m: np.ndarray, free_length_m: np.ndarray,
                      engaged: np.ndarray, curve_force: Callable[[np.ndarray], np.ndarray] | None = None,
                      ) -> np.ndarray:
    """Contact model: force on the ongoing body's seat from each spring, CBI axes, (B, n, 3).

    kappa (L_free - L) along the unit vector from the spent seat to the ongoing seat, for engaged
    springs, or ``curve_force(L_free - L)`` (B, n) for tabulated springs (``curve_force_n``); the
    spent body's seat gets the opposite force."""
    d = np.asarray(seat_ongoing_cbi_m, float) - np.asarray(seat_spent_cbi_m, float)
    length = np.linalg.norm(d, axis=-1)
    c = np.asarray(free_length_m) - length
    law = np.asarray(stiffness_n_per_m) * c if curve_force is None else curve_force(c)
    f = law * (np.asarray(engaged) > 0.5)
    return (f / length)[..., None] * d


def pchip_table(points: list[tuple[float, float]] | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The PCHIP interpolant of a force-compression table [(compression_m, force_n), ...]: the
    interval starts (n-1,), m, and the cubic coefficients (n-1, 4) in powers of (c - start), highest
    first (N/m^3, N/m^2, N/m, N).  Two points give the straight line through them."""
    from scipy.interpolate import PchipInterpolator

    a = np.asarray(points, float)
    pp = PchipInterpolator(a[:, 0], a[:, 1], extrapolate=True)
    return np.asarray(pp.x[:-1], float), np.ascontiguousarray(np.asarray(pp.c, float).T)


def curve_force_n(compression_m: np.ndarray, starts_m: np.ndarray, coefficients: np.ndarray,
                  factor: float = 1.0) -> np.ndarray:
    """factor * F(c) for the table of ``pchip_table``, N: the cubic of the interval holding c
    (Horner's rule, the kernel's evaluation order), the end intervals' cubics beyond the table."""
    c = np.asarray(compression_m, float)
    i = np.clip(np.searchsorted(starts_m, c, side="right") - 1, 0, len(starts_m) - 1)
    k = np.asarray(coefficients, float)[i]
    dx = c - np.asarray(starts_m, float)[i]
    return factor * (((k[..., 0] * dx + k[..., 1]) * dx + k[..., 2]) * dx + k[..., 3])


def plunger_force_cbi(housing_seat_cbi_m: np.ndarray, housing_axis_cbi: np.ndarray, pad_seat_cbi_m: np.ndarray,
                      pad_normal_cbi: np.ndarray, stiffness_n_per_m: np.ndarray, free_length_m: np.ndarray,
                      engaged: np.ndarray, curve_force: Callable[[np.ndarray], np.ndarray] | None = None,
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Plunger model: each spring's housing, fixed in one body with its seat B and its axis u (that
    body's roll axis, pointing at the other body), guides a plunger whose tip meets the other body's
    flat pad (the plane through that body's seat Q normal to its roll axis n) at C = B + s u,
    s = n.(Q - B) / n.u.  The spring pushes with kappa c or ``curve_force(c)``, c = L_free - s,
    along u on the pad at C; the housing takes the opposite force on the same line (momenta
    conserved exactly).  Pad friction: ``pad_friction_force_cbi``.  All (B, n, 3) CBI, u and n unit.

    Returns the force on the pad body at C (B, n, 3), C (B, n, 3) and the compression c (B, n)."""
    b = np.asarray(housing_seat_cbi_m, float)
    u = np.asarray(housing_axis_cbi, float)
    nrm = np.asarray(pad_normal_cbi, float)
    s = np.sum(nrm * (np.asarray(pad_seat_cbi_m, float) - b), axis=-1) / np.sum(nrm * u, axis=-1)
    c = np.asarray(free_length_m) - s
    law = np.asarray(stiffness_n_per_m) * c if curve_force is None else curve_force(c)
    f = law * (np.asarray(engaged) > 0.5)
    return f[..., None] * u, b + s[..., None] * u, c


def point_velocity_cbi(velocity_body_m_s: np.ndarray, rates_body_rad_s: np.ndarray, t_cbi_to_body: np.ndarray,
                       cg_cbi_m: np.ndarray, point_cbi_m: np.ndarray) -> np.ndarray:
    """Eq (P3)'s body velocities: the CBI velocity of the body-fixed point now at ``point_cbi_m``,
    T^T v + (T^T omega) x (P - X), from the body-axis velocity v (the state's, eq 4), its rates
    omega = (r, q, p) (eq 5), T = T_CBI->body and the CG's CBI position X.  v, omega, X: (B, 3);
    T: (B, 3, 3); P: (B, n, 3).  Returns (B, n, 3), m/s."""
    t = np.asarray(t_cbi_to_body, float)
    v = np.einsum("bji,bj->bi", t, np.asarray(velocity_body_m_s, float))
    w = np.einsum("bji,bj->bi", t, np.asarray(rates_body_rad_s, float))
    arm = np.asarray(point_cbi_m, float) - np.asarray(cg_cbi_m, float)[:, None, :]
    return v[:, None, :] + np.cross(np.broadcast_to(w[:, None, :], arm.shape), arm)


def pad_slip_cbi(pad_point_velocity_cbi: np.ndarray, housing_point_velocity_cbi: np.ndarray,
                 housing_axis_cbi: np.ndarray) -> np.ndarray:
    """Eq (P3): the pad's slip across the plunger tip, w_perp = w - (u.w) u, w = v_pad(C) - v_housing(C)
    (the velocities of the two bodies' points at the contact point C, ``point_velocity_cbi``): the
    part of the pad's motion relative to the housing that is across the plunger axis u; along u the
    plunger slides in its housing.  (B, n, 3), m/s."""
    d = np.asarray(pad_point_velocity_cbi, float) - np.asarray(housing_point_velocity_cbi, float)
    u = np.asarray(housing_axis_cbi, float)
    return d - np.sum(u * d, axis=-1)[..., None] * u


def pad_friction_force_cbi(slip_cbi_m_s: np.ndarray, normal_load_n: np.ndarray, coefficient: np.ndarray,
                           smoothing_m_s: float = PAD_SLIP_SMOOTHING_M_S) -> np.ndarray:
    """Eq (P4): the pad friction on the pad body at the contact point C, CBI (B, n, 3), N:

        F_t = -mu N w_perp / sqrt(|w_perp|^2 + v_eps^2)

    with N the spring's push (kappa c or F(c), ``plunger_force_cbi``), mu the spring's
    ``pad_friction_coefficient`` and w_perp the slip of eq (P3); the housing body gets -F_t at C.
    Coulomb's mu N opposing the slip where |w_perp| >> v_eps (``PAD_SLIP_SMOOTHING_M_S``), a viscous
    mu N / v_eps below.  F_t is across the plunger axis (w_perp is), so the spring alone balances the
    plunger along its axis as without friction, and the pair's power F_t . w = F_t . w_perp =
    -mu N |w_perp|^2 / sqrt(|w_perp|^2 + v_eps^2) <= 0: it only dissipates."""
    w = np.asarray(slip_cbi_m_s, float)
    scale = -np.asarray(coefficient, float) * np.asarray(normal_load_n, float) / np.sqrt(
        np.sum(w * w, axis=-1) + smoothing_m_s * smoothing_m_s)
    return scale[..., None] * w


def has_pad_friction(spring_rows: np.ndarray) -> np.ndarray:
    """Which cases of a batch of spring rows (B, n, cols) have an enabled spring with pad friction
    (layout.S_FRICTION != 0), (B,) bool: the kernels that do not model it must not take them."""
    s = np.asarray(spring_rows, float)
    return np.any((s[:, :, L.S_FRICTION] != 0.0) & (s[:, :, L.S_ENABLED] > 0.5), axis=1)
