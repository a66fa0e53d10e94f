"""The scalar kernel's hot path: one case's right-hand side (Jeyakumar & Nageswara Rao 2006,
eqs 16-17 for the forces and moments, eqs 4-6 for each body) and its classical RK4 step, on the
packed constants ``cx`` and the work vector ``w`` of ``packing.py``.  The event-located loop that
drives it is ``scalar_run.py``.

Gravity (eqs 7-8, 11-12) and its gradient moment (eq 13) inline ``gravity._acceleration``; the
attitude records follow ``frames.py`` (eq 10); each body follows ``rigidbody._body_derivative``.
Every expression keeps the operand order of those reference functions (tests/engine/
test_kernel_vs_modules.py pins the kernel to them to 1e-12); the trig shortcuts are described in
``packing.py`` above the layouts.

Spring models: one function each, below ``# spring models``.  ``_springs_w`` selects the model
by its code (``layout.SPRING_MODEL_*``), the only place in this kernel that does.  To add one, see
the package docstring (``sepengine/kernel/__init__.py``).

Units inside: SI, radians.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .. import layout as L
from ..gravity import _acceleration
from ..integrator import RK4
from ..springs import PAD_SLIP_SMOOTHING_M_S
from .packing import (
    _AT_CB,
    _AT_CF,
    _AT_CP,
    _AT_CT,
    _AT_SF,
    _AT_SP,
    _AT_ST,
    _AT_TG,
    _CX_ARMS,
    _CX_FCOEF,
    _CX_I,
    _CX_IINV,
    _CX_MASS,
    _CX_MCOEF,
    _CX_NS,
    _CX_SC,
    _CX_TCE,
    _CX_TEL,
    _CX_TLB0,
    _N_ATT,
    _SC_GMOM,
    _SC_GRAV,
    _SC_J2,
    _SC_J3,
    _SC_J4,
    _SC_MODEL,
    _SC_MU,
    _SC_PHASE,
    _SC_R,
    _SC_RE,
    _SC_TQ,
    _SC_V,
    _SC_W,
    _W_ATS,
    _W_ATY,
    _W_K,
    _W_Y,
    _W_YN,
    _W_YT,
)

_A = RK4.a
_B = RK4.b
_C = RK4.c

# A spring's curve record in cx (packing's curve block) is its row from layout.S_CURVE_N on: the
# interval count, the curve factor, the housing, the pad friction coefficient, then the intervals.
_CR_FSCALE = L.S_FSCALE - L.S_CURVE_N
_CR_HOUSING = L.S_HOUSING - L.S_CURVE_N
_CR_FRICTION = L.S_FRICTION - L.S_CURVE_N
_CR_INTERVALS = L.S_CURVE0 - L.S_CURVE_N
_V_EPS2 = PAD_SLIP_SMOOTHING_M_S * PAD_SLIP_SMOOTHING_M_S


# ----------------------------------------------------------------------------- attitude records


@njit(cache=True, inline='always', error_model='numpy')
def _att_fill(w: np.ndarray, a: int, cp: float, sp: float, ct: float, st: float, cf: float, sf: float,
              cx: np.ndarray) -> None:
    """One body's attitude record at w[a:] from the cosines and sines of psi, theta, phi."""
    # eq (10), as frames._t_lpi_to_body_into
    w[a + 0] = cf * ct + sf * sp * st
    w[a + 1] = sf * cp
    w[a + 2] = -cf * st + sf * sp * ct
    w[a + 3] = -sf * ct + cf * sp * st
    w[a + 4] = cf * cp
    w[a + 5] = sf * st + cf * sp * ct
    w[a + 6] = cp * st
    w[a + 7] = -sp
    w[a + 8] = cp * ct
    # T_CBI->body = T_LB T_LB0^T (frames._matmul3t_into), T_LB T_EL (frames._matmul3_into)
    for i in range(3):
        r0, r1, r2 = w[a + 3 * i], w[a + 3 * i + 1], w[a + 3 * i + 2]
        for j in range(3):
            w[a + _AT_CB + 3 * i + j] = (r0 * cx[_CX_TLB0 + 3 * j] + r1 * cx[_CX_TLB0 + 3 * j + 1]
                                         + r2 * cx[_CX_TLB0 + 3 * j + 2])
            w[a + _AT_TG + 3 * i + j] = r0 * cx[_CX_TEL + j] + r1 * cx[_CX_TEL + 3 + j] + r2 * cx[_CX_TEL + 6 + j]
    w[a + _AT_CP] = cp
    w[a + _AT_SP] = sp
    w[a + _AT_CF] = cf
    w[a + _AT_SF] = sf
    w[a + _AT_CT] = ct
    w[a + _AT_ST] = st


@njit(cache=True, error_model='numpy', fastmath=False)
def _att(w: np.ndarray, yo: int, ao: int, cx: np.ndarray) -> None:
    """Attitude records of both bodies of the state at w[yo:yo+24] into w[ao:ao+2*_N_ATT]."""
    for b in range(2):
        o = yo + 12 * b
        psi, theta, phi = w[o + L.PSI], w[o + L.THETA], w[o + L.PHI]
        _att_fill(w, ao + _N_ATT * b, math.cos(psi), math.sin(psi), math.cos(theta), math.sin(theta), math.cos(phi),
                  math.sin(phi), cx)


#: RK-stage angle increments below this use the addition formulas, rad.
_NEAR_RAD = 0.01
_I6, _I20, _I42, _I72, _I12, _I30, _I56, _I90 = (1.0 / 6.0, 1.0 / 20.0, 1.0 / 42.0, 1.0 / 72.0, 1.0 / 12.0, 1.0 / 30.0,
                                                  1.0 / 56.0, 1.0 / 90.0)


@njit(cache=True, inline='always', error_model='numpy')
def _cos_sin_near(x: float, x0: float, c0: float, s0: float) -> tuple[float, float]:
    """(cos x, sin x) from c0 = cos x0, s0 = sin x0 by the addition formulas when d = x - x0 is
    small: sin d and cos d - 1 by their Taylor series (truncation < 1e-24 for |d| < 0.01), so the
    result is within an ulp or two of libm's; libm otherwise."""
    d = x - x0
    if abs(d) >= _NEAR_RAD:
        return math.cos(x), math.sin(x)
    d2 = d * d
    sd = d * (1.0 - d2 * _I6 * (1.0 - d2 * _I20 * (1.0 - d2 * _I42 * (1.0 - d2 * _I72))))
    cm1 = -0.5 * d2 * (1.0 - d2 * _I12 * (1.0 - d2 * _I30 * (1.0 - d2 * _I56 * (1.0 - d2 * _I90))))
    return c0 + (c0 * cm1 - s0 * sd), s0 + (s0 * cm1 + c0 * sd)


@njit(cache=True, error_model='numpy', fastmath=False)
def _att_near(w: np.ndarray, yo: int, ao: int, byo: int, bao: int, cx: np.ndarray) -> None:
    """As _att for a state close to the base state w[byo:] whose record is w[bao:] (an RK stage
    from the step's start state): no libm call for small angle increments."""
    for b in range(2):
        o = yo + 12 * b
        bo = byo + 12 * b
        ba = bao + _N_ATT * b
        cp, sp = _cos_sin_near(w[o + L.PSI], w[bo + L.PSI], w[ba + _AT_CP], w[ba + _AT_SP])
        ct, st = _cos_sin_near(w[o + L.THETA], w[bo + L.THETA], w[ba + _AT_CT], w[ba + _AT_ST])
        cf, sf = _cos_sin_near(w[o + L.PHI], w[bo + L.PHI], w[ba + _AT_CF], w[ba + _AT_SF])
        _att_fill(w, ao + _N_ATT * b, cp, sp, ct, st, cf, sf, cx)


@njit(cache=True, inline='always', error_model='numpy')
def _seat_w(w: np.ndarray, yo: int, ao: int, b: int, a0: float, a1: float, a2: float) -> tuple[float, float, float]:
    """CBI position of a body-fixed point with body-axis arm (a0, a1, a2) from body b's CG (as _seat)."""
    o = yo + 12 * b
    c = ao + _N_ATT * b + _AT_CB
    return (
        w[o + L.X] + w[c + 0] * a0 + w[c + 3] * a1 + w[c + 6] * a2,
        w[o + L.Y] + w[c + 1] * a0 + w[c + 4] * a1 + w[c + 7] * a2,
        w[o + L.Z] + w[c + 2] * a0 + w[c + 5] * a1 + w[c + 8] * a2,
    )


@njit(cache=True, inline='always', error_model='numpy')
def _plunger_reach_w(w: np.ndarray, yo: int, ao: int, cx: np.ndarray, ns: int, j: int) -> tuple[
        float, float, float, float, float, float, float, int]:
    """Plunger j (springs.plunger_force_cbi): its reach s from the housing seat B along the housing
    axis u to the other body's pad plane, B and u (CBI), and the housing body (0 ongoing, 1 spent).
    u is the housing body's roll axis, pointing at the other body: +z from the spent body."""
    o = _CX_ARMS + 9 * ns + 1 + int(cx[_CX_ARMS + 9 * ns]) * j
    hb = 1 if cx[o + _CR_HOUSING] > 0.5 else 0  # layout.HOUSING_SPENT
    pb = 1 - hb
    rh = _CX_ARMS + 3 * ns * hb + 3 * j
    rp = _CX_ARMS + 3 * ns * pb + 3 * j
    bx, by, bz = _seat_w(w, yo, ao, hb, cx[rh], cx[rh + 1], cx[rh + 2])
    qx, qy, qz = _seat_w(w, yo, ao, pb, cx[rp], cx[rp + 1], cx[rp + 2])
    ch = ao + _N_ATT * hb + _AT_CB
    cp = ao + _N_ATT * pb + _AT_CB
    sg = 1.0 if hb == 1 else -1.0
    ux, uy, uz = sg * w[ch + 6], sg * w[ch + 7], sg * w[ch + 8]
    nx, ny, nz = w[cp + 6], w[cp + 7], w[cp + 8]
    s = (nx * (qx - bx) + ny * (qy - by) + nz * (qz - bz)) / (nx * ux + ny * uy + nz * uz)
    return s, bx, by, bz, ux, uy, uz, hb


@njit(cache=True, error_model='numpy', fastmath=False)
def _compressions_w(w: np.ndarray, yo: int, ao: int, cx: np.ndarray, out: np.ndarray) -> None:
    """L_free_j - L_j for every spring (positive while the spring is compressed), m; for the
    plunger model L_j is the plunger's reach along its housing axis (_plunger_reach_w)."""
    ns = out.shape[0]
    if cx[_CX_SC + _SC_MODEL] > 1.5:  # layout.SPRING_MODEL_PLUNGER
        for j in range(ns):
            out[j] = cx[_CX_ARMS + 7 * ns + j] - _plunger_reach_w(w, yo, ao, cx, ns, j)[0]
        return
    for j in range(ns):
        ra = _CX_ARMS + 3 * j
        rb = _CX_ARMS + 3 * ns + 3 * j
        ax, ay, az = _seat_w(w, yo, ao, 0, cx[ra], cx[ra + 1], cx[ra + 2])
        bx, by, bz = _seat_w(w, yo, ao, 1, cx[rb], cx[rb + 1], cx[rb + 2])
        out[j] = cx[_CX_ARMS + 7 * ns + j] - math.sqrt((ax - bx) ** 2 + (ay - by) ** 2 + (az - bz) ** 2)


@njit(cache=True, error_model='numpy', fastmath=False)
def _pair_distance_w(w: np.ndarray, yo: int, ao: int, pt_arms: np.ndarray, k: int) -> float:
    ax, ay, az = _seat_w(w, yo, ao, 0, pt_arms[k, 0, 0], pt_arms[k, 0, 1], pt_arms[k, 0, 2])
    bx, by, bz = _seat_w(w, yo, ao, 1, pt_arms[k, 1, 0], pt_arms[k, 1, 1], pt_arms[k, 1, 2])
    return math.sqrt((ax - bx) ** 2 + (ay - by) ** 2 + (az - bz) ** 2)


@njit(cache=True, inline='always', error_model='numpy')
def _gravity_w(t: float, w: np.ndarray, yo: int, ao: int, b: int,
               cx: np.ndarray) -> tuple[float, float, float, float, float, float]:
    """Gravity force and gradient moment on body b, body axes (eqs 7-8, 11-13)."""
    o = yo + 12 * b
    s = _CX_SC
    x, yy, z = w[o + L.X], w[o + L.Y], w[o + L.Z]
    px = cx[s + _SC_R] + cx[s + _SC_V] * t
    py = cx[s + _SC_R + 1] + cx[s + _SC_V + 1] * t
    pz = cx[s + _SC_R + 2] + cx[s + _SC_V + 2] * t
    e = _CX_TCE
    px += cx[e + 0] * x + cx[e + 1] * yy + cx[e + 2] * z
    py += cx[e + 3] * x + cx[e + 4] * yy + cx[e + 5] * z
    pz += cx[e + 6] * x + cx[e + 7] * yy + cx[e + 8] * z
    mu = cx[s + _SC_MU]
    gx, gy, gz = _acceleration(px, py, pz, mu, cx[s + _SC_RE], cx[s + _SC_J2], cx[s + _SC_J3], cx[s + _SC_J4])
    g = ao + _N_ATT * b + _AT_TG
    m = cx[_CX_MASS + b]
    fx = m * (w[g + 0] * gx + w[g + 1] * gy + w[g + 2] * gz)
    fy = m * (w[g + 3] * gx + w[g + 4] * gy + w[g + 5] * gz)
    fz = m * (w[g + 6] * gx + w[g + 7] * gy + w[g + 8] * gz)
    mx = 0.0
    my = 0.0
    mz = 0.0
    if cx[s + _SC_GMOM] > 0.5:
        rn = math.sqrt(px * px + py * py + pz * pz)
        ux = (w[g + 0] * px + w[g + 1] * py + w[g + 2] * pz) / rn
        uy = (w[g + 3] * px + w[g + 4] * py + w[g + 5] * pz) / rn
        uz = (w[g + 6] * px + w[g + 7] * py + w[g + 8] * pz) / rn
        # gravity._gradient_torque: M = 3 mu / r^3 (u x I u)
        i = _CX_I + 9 * b
        ix = cx[i + 0] * ux + cx[i + 1] * uy + cx[i + 2] * uz
        iy = cx[i + 3] * ux + cx[i + 4] * uy + cx[i + 5] * uz
        iz = cx[i + 6] * ux + cx[i + 7] * uy + cx[i + 8] * uz
        kk = 3.0 * mu / (rn * rn * rn)
        mx, my, mz = kk * (uy * iz - uz * iy), kk * (uz * ix - ux * iz), kk * (ux * iy - uy * ix)
    return fx, fy, fz, mx, my, mz


@njit(cache=True, inline='always', error_model='numpy')
def _body_w(w: np.ndarray, yo: int, ao: int, ko: int, b: int, fx: float, fy: float, fz: float, mx: float,
            my: float, mz: float, cx: np.ndarray) -> None:
    """rigidbody._body_derivative for body b: (dv, dpos, domega, deuler) into w[ko + 12 b:]."""
    o = yo + 12 * b
    out = ko + 12 * b
    a = ao + _N_ATT * b
    vx, vy, vz = w[o + L.VX], w[o + L.VY], w[o + L.VZ]
    r, q, p = w[o + L.R], w[o + L.Q], w[o + L.P]
    inv_m = 1.0 / cx[_CX_MASS + b]
    # eq (4)
    w[out + 0] = p * vy - q * vz + fx * inv_m
    w[out + 1] = r * vz - p * vx + fy * inv_m
    w[out + 2] = q * vx - r * vy + fz * inv_m
    # dr_CBI/dt = T^T v
    c = a + _AT_CB
    w[out + 3] = w[c + 0] * vx + w[c + 3] * vy + w[c + 6] * vz
    w[out + 4] = w[c + 1] * vx + w[c + 4] * vy + w[c + 7] * vz
    w[out + 5] = w[c + 2] * vx + w[c + 5] * vy + w[c + 8] * vz
    # eq (5)
    i = _CX_I + 9 * b
    lx = cx[i + 0] * r + cx[i + 1] * q + cx[i + 2] * p
    ly = cx[i + 3] * r + cx[i + 4] * q + cx[i + 5] * p
    lz = cx[i + 6] * r + cx[i + 7] * q + cx[i + 8] * p
    bx = p * ly - q * lz + mx
    by = r * lz - p * lx + my
    bz = q * lx - r * ly + mz
    v = _CX_IINV + 9 * b
    w[out + 6] = cx[v + 0] * bx + cx[v + 1] * by + cx[v + 2] * bz
    w[out + 7] = cx[v + 3] * bx + cx[v + 4] * by + cx[v + 5] * bz
    w[out + 8] = cx[v + 6] * bx + cx[v + 7] * by + cx[v + 8] * bz
    # eq (6), frames._euler_rates
    cp, sp, cf, sf = w[a + _AT_CP], w[a + _AT_SP], w[a + _AT_CF], w[a + _AT_SF]
    sec = 1.0 / cp
    ww = sf * r + cf * q
    w[out + 9] = cf * r - sf * q
    w[out + 10] = ww * sec
    w[out + 11] = ww * (sp / cp) + p



# ----------------------------------------------------------------------------- spring models
#
# One function per spring model, all with one signature: (t, w, yo, ao, cx) -> the forces and
# moments (about each CG) that the springs put on the ongoing body then on the spent body, in
# each body's own axes: (f0x, f0y, f0z, m0x, m0y, m0z, f1x, f1y, f1z, m1x, m1y, m1z), N and N m.
# The state is w[yo:yo+24] and its attitude records are w[ao:] (_att_fill).  A component a model
# does not touch is -0.0, not 0.0: x + (-0.0) is x for every x including -0.0, so the caller's
# sums are bit for bit what they would be without the term (and LLVM drops the addition where
# the -0.0 is a constant).


@njit(cache=True, inline='always', error_model='numpy')
def _cbi_to_bodies_w(w: np.ndarray, ao: int, fcx: float, fcy: float, fcz: float, n0x: float, n0y: float,
                     n0z: float, n1x: float, n1y: float, n1z: float) -> tuple[
        float, float, float, float, float, float, float, float, float, float, float, float]:
    """The return of a model that sums in CBI axes (contact, plunger): the force (fcx, fcy, fcz) on
    the ongoing body, its opposite on the spent body, and each body's moment about its CG (n0, n1),
    turned into each body's axes (T_CBI->body of the attitude records at w[ao:]), in the spring
    models' tuple order."""
    c0 = ao + _AT_CB
    c1 = ao + _N_ATT + _AT_CB
    # the spent body's force is the negation (exact) of the ongoing body's: a - b == a + (-b)
    return (w[c0 + 0] * fcx + w[c0 + 1] * fcy + w[c0 + 2] * fcz,
            w[c0 + 3] * fcx + w[c0 + 4] * fcy + w[c0 + 5] * fcz,
            w[c0 + 6] * fcx + w[c0 + 7] * fcy + w[c0 + 8] * fcz,
            w[c0 + 0] * n0x + w[c0 + 1] * n0y + w[c0 + 2] * n0z,
            w[c0 + 3] * n0x + w[c0 + 4] * n0y + w[c0 + 5] * n0z,
            w[c0 + 6] * n0x + w[c0 + 7] * n0y + w[c0 + 8] * n0z,
            -(w[c1 + 0] * fcx + w[c1 + 1] * fcy + w[c1 + 2] * fcz),
            -(w[c1 + 3] * fcx + w[c1 + 4] * fcy + w[c1 + 5] * fcz),
            -(w[c1 + 6] * fcx + w[c1 + 7] * fcy + w[c1 + 8] * fcz),
            w[c1 + 0] * n1x + w[c1 + 1] * n1y + w[c1 + 2] * n1z,
            w[c1 + 3] * n1x + w[c1 + 4] * n1y + w[c1 + 5] * n1z,
            w[c1 + 6] * n1x + w[c1 + 7] * n1y + w[c1 + 8] * n1z)


@njit(cache=True, inline='always', error_model='numpy')
def _springs_paper_w(t: float, w: np.ndarray, yo: int, ao: int, cx: np.ndarray) -> tuple[
        float, float, float, float, float, float, float, float, float, float, float, float]:
    """The paper model, eqs (14)-(15): the prescribed force kappa xi cos(w t) along each body's
    roll axis and its moment, on until the quarter period (coefficients from packing._setup)."""
    s = _CX_SC
    f0z = m0x = m0y = m0z = f1z = m1x = m1y = m1z = -0.0
    if t <= cx[s + _SC_TQ] and cx[s + _SC_PHASE] < 0.5:
        c = math.cos(cx[s + _SC_W] * t)
        f0z = cx[_CX_FCOEF] * c
        m0x = cx[_CX_MCOEF + 0] * c
        m0y = cx[_CX_MCOEF + 1] * c
        m0z = cx[_CX_MCOEF + 2] * c
        f1z = cx[_CX_FCOEF + 1] * c
        m1x = cx[_CX_MCOEF + 3] * c
        m1y = cx[_CX_MCOEF + 4] * c
        m1z = cx[_CX_MCOEF + 5] * c
    return -0.0, -0.0, f0z, m0x, m0y, m0z, -0.0, -0.0, f1z, m1x, m1y, m1z


# Not inlined (nor _springs_plunger_w): compiled once, not into each _rhs_w specialisation (they
# doubled the scalar kernel's cold compile); a call costs ~ns, paid only by curve springs and plungers.
@njit(cache=True, error_model='numpy', fastmath=False)
def _curve_force_w(cx: np.ndarray, o: int, x: float) -> float:
    """A spring's tabulated force at compression x, N: its PCHIP cubic (springs.pchip_table) on the
    interval holding x, the first or last interval's cubic extended beyond the table; the curve
    record (interval count, factor, housing, friction, intervals) starts at cx[o] (packing's curve
    block; offsets _CR_*)."""
    n = int(cx[o])
    i = 0
    while i + 1 < n and x >= cx[o + _CR_INTERVALS + 5 * (i + 1)]:
        i += 1
    c = o + _CR_INTERVALS + 5 * i
    dx = x - cx[c]
    return cx[o + _CR_FSCALE] * (((cx[c + 1] * dx + cx[c + 2]) * dx + cx[c + 3]) * dx + cx[c + 4])


@njit(cache=True, inline='always', error_model='numpy')
def _springs_contact_w(t: float, w: np.ndarray, yo: int, ao: int, cx: np.ndarray) -> tuple[
        float, float, float, float, float, float, float, float, float, float, float, float]:
    """The contact model (springs.py): each engaged spring pushes its two seats apart along the
    line joining them with kappa (L_free - L), or with its tabulated curve F(L_free - L) (a spring
    whose curve record has intervals), eqs (16)-(17) for the moments.

    The springs' forces and moments (about each CG) are summed in CBI axes and the sums turned into
    body axes once: T (r x f) = (T r) x (T f), so this is the per-spring body-axis sum of eqs
    (16)-(17) up to rounding, with 2 instead of 24 matrix-vector products per body."""
    ns = int(cx[_CX_NS])
    x0, y0, z0 = w[yo + L.X], w[yo + L.Y], w[yo + L.Z]
    x1, y1, z1 = w[yo + 12 + L.X], w[yo + 12 + L.Y], w[yo + 12 + L.Z]
    fcx = fcy = fcz = 0.0  # on the ongoing body; the spent body gets the opposite
    n0x = n0y = n0z = 0.0
    n1x = n1y = n1z = 0.0
    cb = _CX_ARMS + 9 * ns
    tw = int(cx[cb])
    for j in range(ns):
        if cx[_CX_ARMS + 8 * ns + j] < 0.5:
            continue
        ra = _CX_ARMS + 3 * j
        rb = _CX_ARMS + 3 * ns + 3 * j
        ax, ay, az = _seat_w(w, yo, ao, 0, cx[ra], cx[ra + 1], cx[ra + 2])
        bx, by, bz = _seat_w(w, yo, ao, 1, cx[rb], cx[rb + 1], cx[rb + 2])
        dx, dy, dz = ax - bx, ay - by, az - bz
        ln = math.sqrt(dx * dx + dy * dy + dz * dz)
        o = cb + 1 + tw * j
        if cx[o] > 0.5:
            f = _curve_force_w(cx, o, cx[_CX_ARMS + 7 * ns + j] - ln) / ln
        else:
            f = cx[_CX_ARMS + 6 * ns + j] * (cx[_CX_ARMS + 7 * ns + j] - ln) / ln
        fx, fy, fz = f * dx, f * dy, f * dz  # CBI force on the ongoing seat
        fcx += fx
        fcy += fy
        fcz += fz
        px, py, pz = ax - x0, ay - y0, az - z0  # CBI arms
        qx, qy, qz = bx - x1, by - y1, bz - z1
        n0x += py * fz - pz * fy
        n0y += pz * fx - px * fz
        n0z += px * fy - py * fx
        n1x -= qy * fz - qz * fy
        n1y -= qz * fx - qx * fz
        n1z -= qx * fy - qy * fx
    return _cbi_to_bodies_w(w, ao, fcx, fcy, fcz, n0x, n0y, n0z, n1x, n1y, n1z)


@njit(cache=True, inline='always', error_model='numpy')
def _point_velocity_w(w: np.ndarray, yo: int, ao: int, b: int, ex: float, ey: float, ez: float) -> tuple[
        float, float, float]:
    """CBI velocity of body b's point now at (ex, ey, ez): T^T v + (T^T omega) x (E - X)
    (springs.point_velocity_cbi)."""
    o = yo + 12 * b
    c = ao + _N_ATT * b + _AT_CB
    vx, vy, vz = w[o + L.VX], w[o + L.VY], w[o + L.VZ]
    r, q, p = w[o + L.R], w[o + L.Q], w[o + L.P]
    ax, ay, az = ex - w[o + L.X], ey - w[o + L.Y], ez - w[o + L.Z]
    gx = w[c + 0] * r + w[c + 3] * q + w[c + 6] * p
    gy = w[c + 1] * r + w[c + 4] * q + w[c + 7] * p
    gz = w[c + 2] * r + w[c + 5] * q + w[c + 8] * p
    return (w[c + 0] * vx + w[c + 3] * vy + w[c + 6] * vz + (gy * az - gz * ay),
            w[c + 1] * vx + w[c + 4] * vy + w[c + 7] * vz + (gz * ax - gx * az),
            w[c + 2] * vx + w[c + 5] * vy + w[c + 8] * vz + (gx * ay - gy * ax))


# Not inlined: compiled once, called only for springs with pad friction.
@njit(cache=True, error_model='numpy', fastmath=False)
def _pad_friction_w(w: np.ndarray, yo: int, ao: int, hb: int, ex: float, ey: float, ez: float, ux: float,
                    uy: float, uz: float, mu: float, load: float) -> tuple[float, float, float]:
    """The pad friction of one plunger on the ongoing body, CBI, N (springs.pad_slip_cbi and
    pad_friction_force_cbi, eqs P3-P4): -mu N w_perp / sqrt(|w_perp|^2 + v_eps^2) on the pad body at
    the contact point E, the opposite on the housing body hb; ``load`` is the spring's push N."""
    px, py, pz = _point_velocity_w(w, yo, ao, 1 - hb, ex, ey, ez)
    hx, hy, hz = _point_velocity_w(w, yo, ao, hb, ex, ey, ez)
    dx, dy, dz = px - hx, py - hy, pz - hz
    du = ux * dx + uy * dy + uz * dz
    sx, sy, sz = dx - du * ux, dy - du * uy, dz - du * uz
    k = -mu * load / math.sqrt(sx * sx + sy * sy + sz * sz + _V_EPS2)
    if hb == 0:  # the pad is on the spent body: the ongoing (housing) body gets the opposite
        k = -k
    return k * sx, k * sy, k * sz


@njit(cache=True, error_model='numpy', fastmath=False)
def _springs_plunger_w(t: float, w: np.ndarray, yo: int, ao: int, cx: np.ndarray) -> tuple[
        float, float, float, float, float, float, float, float, float, float, float, float]:
    """The guided-plunger model (springs.plunger_force_cbi): each engaged plunger pushes the other
    body's pad along its housing axis u with kappa c or its curve F(c), c = L_free - s, at the point
    C = B + s u where the axis meets the pad, and the housing body with the opposite force on the
    same line; with pad friction (mu != 0) also the friction at C (_pad_friction_w, eqs P3-P4),
    equal and opposite; moments about each CG as eqs (16)-(17), summed in CBI axes as the contact
    model."""
    ns = int(cx[_CX_NS])
    x0, y0, z0 = w[yo + L.X], w[yo + L.Y], w[yo + L.Z]
    x1, y1, z1 = w[yo + 12 + L.X], w[yo + 12 + L.Y], w[yo + 12 + L.Z]
    fcx = fcy = fcz = 0.0  # on the ongoing body; the spent body gets the opposite
    n0x = n0y = n0z = 0.0
    n1x = n1y = n1z = 0.0
    cb = _CX_ARMS + 9 * ns
    tw = int(cx[cb])
    for j in range(ns):
        if cx[_CX_ARMS + 8 * ns + j] < 0.5:
            continue
        s, bx, by, bz, ux, uy, uz, hb = _plunger_reach_w(w, yo, ao, cx, ns, j)
        c = cx[_CX_ARMS + 7 * ns + j] - s
        o = cb + 1 + tw * j
        if cx[o] > 0.5:
            f = _curve_force_w(cx, o, c)
        else:
            f = cx[_CX_ARMS + 6 * ns + j] * c
        load = f
        if hb == 0:  # the housing is in the ongoing body: it is pushed back along u
            f = -f
        fx, fy, fz = f * ux, f * uy, f * uz  # CBI force on the ongoing body
        ex, ey, ez = bx + s * ux, by + s * uy, bz + s * uz  # the contact point C on the pad
        mu = cx[o + _CR_FRICTION]
        if mu != 0.0:  # without friction nothing is added: the frictionless bits are kept
            tx, ty, tz = _pad_friction_w(w, yo, ao, hb, ex, ey, ez, ux, uy, uz, mu, load)
            fx += tx
            fy += ty
            fz += tz
        fcx += fx
        fcy += fy
        fcz += fz
        px, py, pz = ex - x0, ey - y0, ez - z0  # CBI arms
        qx, qy, qz = ex - x1, ey - y1, ez - z1
        n0x += py * fz - pz * fy
        n0y += pz * fx - px * fz
        n0z += px * fy - py * fx
        n1x -= qy * fz - qz * fy
        n1y -= qz * fx - qx * fz
        n1z -= qx * fy - qy * fx
    return _cbi_to_bodies_w(w, ao, fcx, fcy, fcz, n0x, n0y, n0z, n1x, n1y, n1z)


@njit(cache=True, inline='always', error_model='numpy')
def _springs_w(t: float, w: np.ndarray, yo: int, ao: int, cx: np.ndarray) -> tuple[
        float, float, float, float, float, float, float, float, float, float, float, float]:
    """The spring forces and moments of the case's model (the one place this kernel selects it)."""
    if cx[_CX_SC + _SC_MODEL] < 0.5:  # layout.SPRING_MODEL_PAPER
        return _springs_paper_w(t, w, yo, ao, cx)
    if cx[_CX_SC + _SC_MODEL] > 1.5:  # layout.SPRING_MODEL_PLUNGER
        return _springs_plunger_w(t, w, yo, ao, cx)
    return _springs_contact_w(t, w, yo, ao, cx)  # layout.SPRING_MODEL_CONTACT


# ----------------------------------------------------------------------------- right-hand side and step


@njit(cache=True, error_model='numpy', fastmath=False)
def _rhs_w(t: float, w: np.ndarray, yo: int, ao: int, ko: int, cx: np.ndarray) -> None:
    """dy/dt of the 24-state at w[yo:] into w[ko:], given its attitude record at w[ao:] (the kernel's
    right-hand side: forces and moments of eqs 16-17, bodies by eqs 4-6)."""
    f0x = f0y = f0z = m0x = m0y = m0z = 0.0
    f1x = f1y = f1z = m1x = m1y = m1z = 0.0
    if cx[_CX_SC + _SC_GRAV] > 0.5:
        f0x, f0y, f0z, m0x, m0y, m0z = _gravity_w(t, w, yo, ao, 0, cx)
        f1x, f1y, f1z, m1x, m1y, m1z = _gravity_w(t, w, yo, ao, 1, cx)
    s0x, s0y, s0z, n0x, n0y, n0z, s1x, s1y, s1z, n1x, n1y, n1z = _springs_w(t, w, yo, ao, cx)
    _body_w(w, yo, ao, ko, 0, f0x + s0x, f0y + s0y, f0z + s0z, m0x + n0x, m0y + n0y, m0z + n0z, cx)
    _body_w(w, yo, ao, ko, 1, f1x + s1x, f1y + s1y, f1z + s1z, m1x + n1x, m1y + n1y, m1z + n1z, cx)


_B0, _B1, _B2, _B3 = float(_B[0]), float(_B[1]), float(_B[2]), float(_B[3])
assert np.array_equal(_A, np.array([[0, 0, 0, 0], [0.5, 0, 0, 0], [0, 0.5, 0, 0], [0, 0, 1.0, 0]])) and np.array_equal(
    _C, np.array([0, 0.5, 0.5, 1.0])), "the unrolled step below is the classical RK4 tableau"


@njit(cache=True, error_model='numpy', fastmath=False)
def _rk4_w(t: float, h: float, w: np.ndarray, cx: np.ndarray, reuse_k0: bool) -> None:
    """One classical RK4 step (integrator.RK4, unrolled; same summation order as the generic tableau
    loop) from (t, w[_W_Y]) with its attitude record w[_W_ATY] to w[_W_YN].  ``reuse_k0`` keeps
    k1 = f(t, y) from a previous call from the same (t, y) (the event-location trial steps)."""
    k0, k1, k2, k3 = _W_K, _W_K + 24, _W_K + 48, _W_K + 72
    if not reuse_k0:
        _rhs_w(t, w, _W_Y, _W_ATY, k0, cx)
    hh = h * 0.5
    for i in range(24):
        w[_W_YT + i] = w[_W_Y + i] + hh * w[k0 + i]
    _att_near(w, _W_YT, _W_ATS, _W_Y, _W_ATY, cx)
    _rhs_w(t + 0.5 * h, w, _W_YT, _W_ATS, k1, cx)
    for i in range(24):
        w[_W_YT + i] = w[_W_Y + i] + hh * w[k1 + i]
    _att_near(w, _W_YT, _W_ATS, _W_Y, _W_ATY, cx)
    _rhs_w(t + 0.5 * h, w, _W_YT, _W_ATS, k2, cx)
    for i in range(24):
        w[_W_YT + i] = w[_W_Y + i] + h * w[k2 + i]
    _att_near(w, _W_YT, _W_ATS, _W_Y, _W_ATY, cx)
    _rhs_w(t + h, w, _W_YT, _W_ATS, k3, cx)
    for i in range(24):
        w[_W_YN + i] = w[_W_Y + i] + h * (_B0 * w[k0 + i] + _B1 * w[k1 + i] + _B2 * w[k2 + i] + _B3 * w[k3 + i])

