"""Separation dynamics of two rigid bodies pushed apart by springs (Jeyakumar & Nageswara Rao 2006,
Sec. 2.4, eqs 16-20), integrated for a batch of cases in one compiled call.

One case is 24 states (layout.py): the 12 dof of the ongoing body then of the spent body.  Forces
and moments per body (eqs 16-17): gravity (eqs 7-8, 11-12) plus its gradient moment (eq 13), and
the springs (eqs 14-15, `springs.py`).  Each body obeys eqs (4)-(6) (`rigidbody.py`).  Time is
advanced with the fixed-step RK4 tableau of `integrator.py`, the step a fraction of the spring
quarter period t_q.  The integration stops exactly at spring release (t_q for the paper model; the
located instant when the last spring reaches its free length for the contact model), then coasts
for the case's coast duration with the springs off (contact springs re-engage on recontact).

Units inside: SI, radians.  The kernel is pure: arrays in, arrays out.

The hot path is organised for speed (see the comment above ``_att`` and docs/performance.md); its
agreement with the straightforward original kernel is tested in tests/perf_equivalence.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from numba import njit, prange

from . import _jitcache
from . import layout as L
from .frames import _geocentric_latitude, _matmul3_into, _matmul3t_into, _t_eci_to_lpi_into, _t_lpi_to_body_into
from .gravity import _acceleration
from .integrator import RK4

# Before any kernel is loaded from numba's cache: the kernels that call across files (this module,
# lanes.py) import this one first.  Here rather than in the package's __init__, so that importing
# the schema or the HTTP client costs neither numba nor the hash.
_jitcache.refresh()

_A = RK4.a
_B = RK4.b
_C = RK4.c

#: Contact-model events are located until the compression is below this, m.
_EVENT_TOL_M = 1e-13
#: A spring whose compression is within this of zero at an event toggles with it, m.
_TOGGLE_TOL_M = 1e-11
#: The contact model gives up if the springs have not released after this many quarter periods.
_MAX_QUARTER_PERIODS = 50.0


# ----------------------------------------------------------------------------- right-hand side


@njit(cache=True)
def _attitude(y: np.ndarray, t_lb0: np.ndarray, tlb: np.ndarray, tcb: np.ndarray) -> None:
    """T_LPI->body and T_CBI->body = T_LB T_LB0^T for both bodies at state y."""
    for b in range(2):
        o = 12 * b
        _t_lpi_to_body_into(y[o + L.PSI], y[o + L.THETA], y[o + L.PHI], tlb[b])
        _matmul3t_into(tlb[b], t_lb0, tcb[b])


@njit(cache=True)
def _seat(y: np.ndarray, tcb: np.ndarray, b: int, arm: np.ndarray) -> tuple[float, float, float]:
    """CBI position of a body-fixed point with body-axis arm ``arm`` from body b's CG."""
    o = 12 * b
    t = tcb[b]
    return (
        y[o + L.X] + t[0, 0] * arm[0] + t[1, 0] * arm[1] + t[2, 0] * arm[2],
        y[o + L.Y] + t[0, 1] * arm[0] + t[1, 1] * arm[1] + t[2, 1] * arm[2],
        y[o + L.Z] + t[0, 2] * arm[0] + t[1, 2] * arm[1] + t[2, 2] * arm[2],
    )


# scalar context slots
_SC_W, _SC_TQ, _SC_R, _SC_V, _SC_MU, _SC_RE, _SC_J2, _SC_J3, _SC_J4, _SC_GRAV, _SC_GMOM, _SC_MODEL, _SC_PHASE = (
    0, 1, 2, 5, 8, 9, 10, 11, 12, 13, 14, 15, 16)
_N_SC = 17


# ----------------------------------------------------------------------------- case set-up


@njit(cache=True)
def _inv3_into(a: np.ndarray, out: np.ndarray) -> None:
    """Inverse of a 3x3 matrix by its adjugate (LAPACK's LU through np.linalg.inv costs ~1 us a
    call, a third of a case's set-up).  The case schema has already refused inertia tensors that
    are not positive definite, so the determinant is well away from zero."""
    c00 = a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1]
    c01 = a[1, 2] * a[2, 0] - a[1, 0] * a[2, 2]
    c02 = a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0]
    inv_det = 1.0 / (a[0, 0] * c00 + a[0, 1] * c01 + a[0, 2] * c02)
    out[0, 0] = c00 * inv_det
    out[1, 0] = c01 * inv_det
    out[2, 0] = c02 * inv_det
    out[0, 1] = (a[0, 2] * a[2, 1] - a[0, 1] * a[2, 2]) * inv_det
    out[1, 1] = (a[0, 0] * a[2, 2] - a[0, 2] * a[2, 0]) * inv_det
    out[2, 1] = (a[0, 1] * a[2, 0] - a[0, 0] * a[2, 1]) * inv_det
    out[0, 2] = (a[0, 1] * a[1, 2] - a[0, 2] * a[1, 1]) * inv_det
    out[1, 2] = (a[0, 2] * a[1, 0] - a[0, 0] * a[1, 2]) * inv_det
    out[2, 2] = (a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]) * inv_det


@njit(cache=True)
def _setup(p: np.ndarray, spr: np.ndarray, pts: np.ndarray, y0: np.ndarray, mass: np.ndarray,
           inertia: np.ndarray, inv_inertia: np.ndarray, t_el: np.ndarray, t_lb0: np.ndarray,
           t_cbi_eci: np.ndarray, arms: np.ndarray, kap: np.ndarray, lfree: np.ndarray,
           engaged: np.ndarray, fcoef: np.ndarray, mcoef: np.ndarray, sc: np.ndarray,
           pt_arms: np.ndarray) -> None:
    ns = spr.shape[0]
    mt = 0.0
    cx = 0.0
    cy = 0.0
    cz = 0.0
    for b in range(2):
        o = L.BODY0 + b * L.N_BODY_PARAMS
        m = p[o + L.B_MASS]
        mass[b] = m
        mt += m
        cx += m * p[o + L.B_CGX]
        cy += m * p[o + L.B_CGY]
        cz += m * p[o + L.B_CGZ]
        ixx, iyy, izz = p[o + L.B_IXX], p[o + L.B_IYY], p[o + L.B_IZZ]
        ixy, ixz, iyz = p[o + L.B_IXY], p[o + L.B_IXZ], p[o + L.B_IYZ]
        # eq (3)
        inertia[b, 0, 0] = ixx
        inertia[b, 1, 1] = iyy
        inertia[b, 2, 2] = izz
        inertia[b, 0, 1] = -ixy
        inertia[b, 1, 0] = -ixy
        inertia[b, 0, 2] = -ixz
        inertia[b, 2, 0] = -ixz
        inertia[b, 1, 2] = -iyz
        inertia[b, 2, 1] = -iyz
        _inv3_into(inertia[b], inv_inertia[b])
    cx /= mt
    cy /= mt
    cz /= mt
    mred = mass[0] * mass[1] / mt
    ktot = 0.0
    for j in range(ns):
        if spr[j, L.S_ENABLED] > 0.5:
            ktot += spr[j, L.S_K]
    w = math.sqrt(ktot / mred)
    sc[_SC_W] = w
    sc[_SC_TQ] = 0.5 * math.pi / w
    sc[_SC_R] = p[L.RX]
    sc[_SC_R + 1] = p[L.RY]
    sc[_SC_R + 2] = p[L.RZ]
    sc[_SC_V] = p[L.VX_ECI]
    sc[_SC_V + 1] = p[L.VY_ECI]
    sc[_SC_V + 2] = p[L.VZ_ECI]
    sc[_SC_MU] = p[L.MU]
    sc[_SC_RE] = p[L.RE]
    sc[_SC_J2] = p[L.J2]
    sc[_SC_J3] = p[L.J3]
    sc[_SC_J4] = p[L.J4]
    sc[_SC_GRAV] = p[L.GRAVITY_ON]
    sc[_SC_GMOM] = p[L.GRAVITY_MOMENT_ON]
    sc[_SC_MODEL] = p[L.SPRING_MODEL]
    sc[_SC_PHASE] = 0.0
    lat_gc = _geocentric_latitude(p[L.LAT_GD], p[L.RE], p[L.RP])
    _t_eci_to_lpi_into(p[L.LON], lat_gc, p[L.AZ], t_el)
    _t_lpi_to_body_into(p[L.PSI0], p[L.THETA0], p[L.PHI0], t_lb0)
    # CBI -> ECI = (T_LB0 T_EL)^T
    tmp = np.empty((3, 3))
    _matmul3_into(t_lb0, t_el, tmp)
    for i in range(3):
        for j in range(3):
            t_cbi_eci[i, j] = tmp[j, i]
    # initial state: CG positions from the combined CG; the combined body's rotation gives each CG
    # the velocity w0 x rho; each body also gets the separation-system disturbance rate
    w0 = (p[L.R0], p[L.Q0], p[L.P0])
    for b in range(2):
        o = L.BODY0 + b * L.N_BODY_PARAMS
        s = 12 * b
        rx = p[o + L.B_CGX] - cx
        ry = p[o + L.B_CGY] - cy
        rz = cz - p[o + L.B_CGZ]
        y0[s + L.X] = rx
        y0[s + L.Y] = ry
        y0[s + L.Z] = rz
        y0[s + L.VX] = w0[1] * rz - w0[2] * ry
        y0[s + L.VY] = w0[2] * rx - w0[0] * rz
        y0[s + L.VZ] = w0[0] * ry - w0[1] * rx
        y0[s + L.R] = w0[0] + p[L.DIST_RATE] * p[L.DIST_AX]
        y0[s + L.Q] = w0[1] + p[L.DIST_RATE] * p[L.DIST_AY]
        y0[s + L.P] = w0[2] + p[L.DIST_RATE] * p[L.DIST_AZ]
        y0[s + L.PSI] = p[L.PSI0]
        y0[s + L.THETA] = p[L.THETA0]
        y0[s + L.PHI] = p[L.PHI0]
        fcoef[b] = 0.0
        for i in range(3):
            mcoef[b, i] = 0.0
        sign = 1.0 if b == 0 else -1.0
        station_col = L.S_STATION_M if b == 0 else L.S_STATION_S
        for j in range(ns):
            rad = spr[j, L.S_RADIUS]
            az = spr[j, L.S_AZ]
            a0 = rad * math.cos(az) - p[o + L.B_CGX]
            a1 = -rad * math.sin(az) - p[o + L.B_CGY]
            a2 = p[o + L.B_CGZ] - spr[j, station_col]
            arms[b, j, 0] = a0
            arms[b, j, 1] = a1
            arms[b, j, 2] = a2
            if spr[j, L.S_ENABLED] > 0.5:
                # eq (15) with F_Sj = sign kappa xi cos(wt) k: r x k = (r_y, -r_x, 0)
                f = sign * spr[j, L.S_K] * spr[j, L.S_XI]
                fcoef[b] += f
                mcoef[b, 0] += a1 * f
                mcoef[b, 1] += -a0 * f
        for k in range(pts.shape[0]):
            pt_arms[k, b, 0] = pts[k, 3 * b] - p[o + L.B_CGX]
            pt_arms[k, b, 1] = pts[k, 3 * b + 1] - p[o + L.B_CGY]
            pt_arms[k, b, 2] = p[o + L.B_CGZ] - pts[k, 3 * b + 2]
    # contact springs: free length = initial seat distance + stroke
    tlb = np.empty((2, 3, 3))
    tcb = np.empty((2, 3, 3))
    _attitude(y0, t_lb0, tlb, tcb)
    for j in range(ns):
        ax, ay, az_ = _seat(y0, tcb, 0, arms[0, j])
        bx, by, bz = _seat(y0, tcb, 1, arms[1, j])
        l0 = math.sqrt((ax - bx) ** 2 + (ay - by) ** 2 + (az_ - bz) ** 2)
        lfree[j] = l0 + spr[j, L.S_XI]
        kap[j] = spr[j, L.S_K]
        engaged[j] = 1.0 if spr[j, L.S_ENABLED] > 0.5 else 0.0


# ----------------------------------------------------------------------------- hot path
#
# Layout.  Numba reference-counts every array passed to a compiled function (an atomic
# increment/decrement pair per array per call, not all of which LLVM removes), so the hot path
# passes two arrays: ``cx``, the case's constants (and the springs' engaged flags), and ``w``, the
# work vector holding the state, the RK stages and the attitude records.  Offsets below.
#
# Attitude record (_N_ATT floats per body): T_LPI->body (row-major, 9), T_CBI->body = T_LB T_LB0^T
# (9), T_LB T_EL (9), cos/sin of psi, phi, theta.  It is computed once per state and shared by the
# right-hand side, the Euler kinematics (tan psi = sin/cos), the spring seats, the critical pairs
# and the gimbal check.  The record of the state a step ends on (libm cos/sin, which LLVM pairs
# into sincos) is the one the next step's first stage needs; the three other RK stages take
# cos/sin of their angles from the step's start by the addition formulas (increments < 0.01 rad;
# series for the increment), so one step makes 6 libm sincos calls (the original kernel: ~106
# separate sin/cos/tan calls).
# Every other expression keeps the operand order of the reference functions (frames.py, gravity.py,
# rigidbody.py); the trig departures are an ulp or two, which the equivalence tests bound
# (tests/perf_equivalence, docs/performance.md).

_AT_LB, _AT_CB, _AT_TG, _AT_CP, _AT_SP, _AT_CF, _AT_SF, _AT_CT, _AT_ST = 0, 9, 18, 27, 28, 29, 30, 31, 32
_N_ATT = 33

# constants cx: fixed part, then per-spring arrays (ns = cx[_CX_NS])
_CX_MASS, _CX_I, _CX_IINV, _CX_TEL, _CX_TLB0, _CX_TCE, _CX_FCOEF, _CX_MCOEF, _CX_SC, _CX_NS = (
    0, 2, 20, 38, 47, 56, 65, 67, 73, 90)
_CX_ARMS = 91  # arms[b, j, i] at _CX_ARMS + 3 ns b + 3 j + i; then kap, lfree, engaged (ns each)

# work vector w
_W_Y, _W_YN, _W_YT, _W_K, _W_ATY, _W_ATN, _W_ATS = 0, 24, 48, 72, 168, 168 + 2 * _N_ATT, 168 + 4 * _N_ATT
_N_W = 168 + 6 * _N_ATT


@njit(cache=True, fastmath=False)  # called by the lane kernel: see _case_constants
def _n_cx(ns: int) -> int:
    return _CX_ARMS + 9 * ns


@njit(cache=True)
def _pack_cx(mass, inertia, inv_inertia, t_el, t_lb0, t_cbi_eci, arms, kap, lfree, engaged, fcoef, mcoef, sc,
             cx) -> None:
    ns = kap.shape[0]
    for b in range(2):
        cx[_CX_MASS + b] = mass[b]
        cx[_CX_FCOEF + b] = fcoef[b]
        for i in range(3):
            cx[_CX_MCOEF + 3 * b + i] = mcoef[b, i]
            for j in range(3):
                cx[_CX_I + 9 * b + 3 * i + j] = inertia[b, i, j]
                cx[_CX_IINV + 9 * b + 3 * i + j] = inv_inertia[b, i, j]
    for i in range(3):
        for j in range(3):
            cx[_CX_TEL + 3 * i + j] = t_el[i, j]
            cx[_CX_TLB0 + 3 * i + j] = t_lb0[i, j]
            cx[_CX_TCE + 3 * i + j] = t_cbi_eci[i, j]
    for i in range(_N_SC):
        cx[_CX_SC + i] = sc[i]
    cx[_CX_NS] = ns
    for b in range(2):
        for j in range(ns):
            for i in range(3):
                cx[_CX_ARMS + 3 * ns * b + 3 * j + i] = arms[b, j, i]
    for j in range(ns):
        cx[_CX_ARMS + 6 * ns + j] = kap[j]
        cx[_CX_ARMS + 7 * ns + j] = lfree[j]
        cx[_CX_ARMS + 8 * ns + j] = engaged[j]


# fastmath=False explicitly: numba compiles a callee with its caller's fastmath flags unless the
# callee sets its own, and caches that one overload for every caller.  The lane kernel calls
# this; while it allowed contraction, whichever kernel compiled this first decided whether the
# scalar kernel's set-up used fused multiply-adds (seen: the contact model's results moved by
# 1e-12 with the order in which a process first ran the two kernels).
@njit(cache=True, fastmath=False)
def _case_constants(p: np.ndarray, spr: np.ndarray, pts: np.ndarray, y0: np.ndarray, pt_arms: np.ndarray,
                    cx: np.ndarray) -> None:
    """A case's initial state y0, critical-pair arms pt_arms (m, 2, 3) and packed constants cx
    (length _n_cx(n_springs)): _setup then _pack_cx, with their scratch."""
    ns = spr.shape[0]
    mass = np.empty(2)
    inertia = np.zeros((2, 3, 3))
    inv_inertia = np.empty((2, 3, 3))
    t_el = np.empty((3, 3))
    t_lb0 = np.empty((3, 3))
    t_cbi_eci = np.empty((3, 3))
    arms = np.empty((2, ns, 3))
    kap = np.empty(ns)
    lfree = np.empty(ns)
    engaged = np.empty(ns)
    fcoef = np.empty(2)
    mcoef = np.empty((2, 3))
    sc = np.empty(_N_SC)
    _setup(p, spr, pts, y0, mass, inertia, inv_inertia, t_el, t_lb0, t_cbi_eci, arms, kap, lfree, engaged,
           fcoef, mcoef, sc, pt_arms)
    _pack_cx(mass, inertia, inv_inertia, t_el, t_lb0, t_cbi_eci, arms, kap, lfree, engaged, fcoef, mcoef, sc, cx)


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


@njit(cache=True, error_model='numpy')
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


@njit(cache=True, error_model='numpy')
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


@njit(cache=True, error_model='numpy')
def _compressions_w(w: np.ndarray, yo: int, ao: int, cx: np.ndarray, out: np.ndarray) -> None:
    """L_free_j - L_j for every spring (positive while the spring is compressed), m."""
    ns = out.shape[0]
    for j in range(ns):
        ra = _CX_ARMS + 3 * j
        rb = _CX_ARMS + 3 * ns + 3 * j
        ax, ay, az = _seat_w(w, yo, ao, 0, cx[ra], cx[ra + 1], cx[ra + 2])
        bx, by, bz = _seat_w(w, yo, ao, 1, cx[rb], cx[rb + 1], cx[rb + 2])
        out[j] = cx[_CX_ARMS + 7 * ns + j] - math.sqrt((ax - bx) ** 2 + (ay - by) ** 2 + (az - bz) ** 2)


@njit(cache=True, error_model='numpy')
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


@njit(cache=True, error_model='numpy')
def _rhs_w(t: float, w: np.ndarray, yo: int, ao: int, ko: int, cx: np.ndarray) -> None:
    """dy/dt of the 24-state at w[yo:] into w[ko:], given its attitude record at w[ao:] (the kernel's
    right-hand side: forces and moments of eqs 16-17, bodies by eqs 4-6)."""
    s = _CX_SC
    f0x = f0y = f0z = m0x = m0y = m0z = 0.0
    f1x = f1y = f1z = m1x = m1y = m1z = 0.0
    if cx[s + _SC_GRAV] > 0.5:
        f0x, f0y, f0z, m0x, m0y, m0z = _gravity_w(t, w, yo, ao, 0, cx)
        f1x, f1y, f1z, m1x, m1y, m1z = _gravity_w(t, w, yo, ao, 1, cx)
    if cx[s + _SC_MODEL] < 0.5:
        # eqs (14)-(15): the prescribed force, on until the quarter period
        if t <= cx[s + _SC_TQ] and cx[s + _SC_PHASE] < 0.5:
            c = math.cos(cx[s + _SC_W] * t)
            f0z += cx[_CX_FCOEF] * c
            m0x += cx[_CX_MCOEF + 0] * c
            m0y += cx[_CX_MCOEF + 1] * c
            m0z += cx[_CX_MCOEF + 2] * c
            f1z += cx[_CX_FCOEF + 1] * c
            m1x += cx[_CX_MCOEF + 3] * c
            m1y += cx[_CX_MCOEF + 4] * c
            m1z += cx[_CX_MCOEF + 5] * c
    else:
        # Sum the springs' forces and moments (about each CG) in CBI axes and turn the sums into
        # body axes once: T (r x f) = (T r) x (T f), so this is the per-spring body-axis sum of
        # eqs (16)-(17) up to rounding, with 2 instead of 24 matrix-vector products per body.
        ns = int(cx[_CX_NS])
        x0, y0, z0 = w[yo + L.X], w[yo + L.Y], w[yo + L.Z]
        x1, y1, z1 = w[yo + 12 + L.X], w[yo + 12 + L.Y], w[yo + 12 + L.Z]
        fcx = fcy = fcz = 0.0  # on the ongoing body; the spent body gets the opposite
        n0x = n0y = n0z = 0.0
        n1x = n1y = n1z = 0.0
        for j in range(ns):
            if cx[_CX_ARMS + 8 * ns + j] < 0.5:
                continue
            ra = _CX_ARMS + 3 * j
            rb = _CX_ARMS + 3 * ns + 3 * j
            ax, ay, az = _seat_w(w, yo, ao, 0, cx[ra], cx[ra + 1], cx[ra + 2])
            bx, by, bz = _seat_w(w, yo, ao, 1, cx[rb], cx[rb + 1], cx[rb + 2])
            dx, dy, dz = ax - bx, ay - by, az - bz
            ln = math.sqrt(dx * dx + dy * dy + dz * dz)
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
        c0 = ao + _AT_CB
        c1 = ao + _N_ATT + _AT_CB
        f0x += w[c0 + 0] * fcx + w[c0 + 1] * fcy + w[c0 + 2] * fcz
        f0y += w[c0 + 3] * fcx + w[c0 + 4] * fcy + w[c0 + 5] * fcz
        f0z += w[c0 + 6] * fcx + w[c0 + 7] * fcy + w[c0 + 8] * fcz
        m0x += w[c0 + 0] * n0x + w[c0 + 1] * n0y + w[c0 + 2] * n0z
        m0y += w[c0 + 3] * n0x + w[c0 + 4] * n0y + w[c0 + 5] * n0z
        m0z += w[c0 + 6] * n0x + w[c0 + 7] * n0y + w[c0 + 8] * n0z
        f1x -= w[c1 + 0] * fcx + w[c1 + 1] * fcy + w[c1 + 2] * fcz
        f1y -= w[c1 + 3] * fcx + w[c1 + 4] * fcy + w[c1 + 5] * fcz
        f1z -= w[c1 + 6] * fcx + w[c1 + 7] * fcy + w[c1 + 8] * fcz
        m1x += w[c1 + 0] * n1x + w[c1 + 1] * n1y + w[c1 + 2] * n1z
        m1y += w[c1 + 3] * n1x + w[c1 + 4] * n1y + w[c1 + 5] * n1z
        m1z += w[c1 + 6] * n1x + w[c1 + 7] * n1y + w[c1 + 8] * n1z
    _body_w(w, yo, ao, ko, 0, f0x, f0y, f0z, m0x, m0y, m0z, cx)
    _body_w(w, yo, ao, ko, 1, f1x, f1y, f1z, m1x, m1y, m1z, cx)


_B0, _B1, _B2, _B3 = float(_B[0]), float(_B[1]), float(_B[2]), float(_B[3])
assert np.array_equal(_A, np.array([[0, 0, 0, 0], [0.5, 0, 0, 0], [0, 0.5, 0, 0], [0, 0, 1.0, 0]])) and np.array_equal(
    _C, np.array([0, 0.5, 0.5, 1.0])), "the unrolled step below is the classical RK4 tableau"


@njit(cache=True, error_model='numpy')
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


# ----------------------------------------------------------------------------- the batch kernel


@njit(cache=True, error_model='numpy')
def _ok_w(w: np.ndarray) -> int:
    for i in range(24):
        if not math.isfinite(w[_W_Y + i]):
            return L.STATUS_NONFINITE
    if abs(w[_W_ATY + _AT_CP]) < 1e-9 or abs(w[_W_ATY + _N_ATT + _AT_CP]) < 1e-9:
        return L.STATUS_GIMBAL
    return L.STATUS_OK


@njit(cache=True, error_model='numpy')
def _accept(w: np.ndarray) -> None:
    """y <- ynew with its attitude record."""
    for i in range(24):
        w[_W_Y + i] = w[_W_YN + i]
    for i in range(2 * _N_ATT):
        w[_W_ATY + i] = w[_W_ATN + i]


@njit(cache=True, error_model='numpy')
def _run_case(p, spr, pts, step, output_every, y0_out, y_rel, y_fin, t_out, status_out, pair_out,
              gap_out, flags_out, hist, hist_n) -> None:
    ns = spr.shape[0]
    npts = pts.shape[0]
    pt_arms = np.empty((max(npts, 1), 2, 3))
    g_old = np.empty(ns)
    g_new = np.empty(ns)
    w = np.empty(_N_W)
    y = w[_W_Y:_W_Y + 24]  # views for the bookkeeping outside the step
    ynew = w[_W_YN:_W_YN + 24]
    cx = np.empty(_n_cx(ns))
    _case_constants(p, spr, pts, y, pt_arms, cx)
    eng = _CX_ARMS + 8 * ns  # engaged flags live in cx
    contact = cx[_CX_SC + _SC_MODEL] > 0.5
    tq = cx[_CX_SC + _SC_TQ]
    h = step * tq
    coast = p[L.COAST_S]
    y0_out[:] = y
    t = 0.0
    released = False
    t_release = np.nan
    t_final = tq + coast if not contact else np.inf
    t_max = _MAX_QUARTER_PERIODS * tq
    status = L.STATUS_OK
    recontact = 0
    n_events = 0
    max_events = 8 * ns + 64
    nsteps = 0
    _att(w, _W_Y, _W_ATY, cx)
    for kk in range(npts):
        d = _pair_distance_w(w, _W_Y, _W_ATY, pt_arms, kk)
        pair_out[kk, 0] = d
        pair_out[kk, 1] = np.nan  # until release (stays NaN for a case that fails before it)
        pair_out[kk, 2] = d
        pair_out[kk, 3] = 0.0
        pair_out[kk, 4] = np.nan
        pair_out[kk, 5] = np.nan
    nh = 0
    cap = hist.shape[0]
    if cap > 0:
        hist[0, 0] = 0.0
        hist[0, 1:] = y
        nh = 1
    _compressions_w(w, _W_Y, _W_ATY, cx, g_old)
    while True:
        if not released:
            h_try = min(h, (tq if not contact else t_max) - t)
        else:
            h_try = min(h, t_final - t)
        if h_try <= 0.0:
            h_try = h
        _rk4_w(t, h_try, w, cx, False)
        h_done = h_try
        _att(w, _W_YN, _W_ATN, cx)
        # The spring compressions are needed for the contact model's events and, after release, for
        # the recontact check; the paper model before release needs them only at release.
        need_g = contact or released
        if need_g:
            _compressions_w(w, _W_YN, _W_ATN, cx, g_new)
        event = False
        if contact:
            # phi(h) = min over crossing springs of s_j g_j(h): >= 0 at 0, < 0 at h_try
            phi_b = np.inf
            for j in range(ns):
                if spr[j, L.S_ENABLED] < 0.5:
                    continue
                if cx[eng + j] > 0.5 and g_new[j] < 0.0:
                    phi_b = min(phi_b, g_new[j])
                elif cx[eng + j] < 0.5 and g_old[j] <= 0.0 and g_new[j] > 0.0:
                    phi_b = min(phi_b, -g_new[j])
            if phi_b < 0.0:
                event = True
                n_events += 1
                # Illinois regula falsi on the step length
                a_h, fa = 0.0, np.inf
                for j in range(ns):
                    if spr[j, L.S_ENABLED] < 0.5:
                        continue
                    if cx[eng + j] > 0.5 and g_new[j] < 0.0:
                        fa = min(fa, g_old[j])
                    elif cx[eng + j] < 0.5 and g_old[j] <= 0.0 and g_new[j] > 0.0:
                        fa = min(fa, -g_old[j])
                b_h, fb = h_try, phi_b
                side = 0
                hm = h_try
                found = fa <= _EVENT_TOL_M
                if found:
                    hm = 0.0
                it = 0
                while not found and it < 100:
                    it += 1
                    hm = (a_h * fb - b_h * fa) / (fb - fa)
                    if not (a_h < hm < b_h):
                        hm = 0.5 * (a_h + b_h)
                    _rk4_w(t, hm, w, cx, True)  # k1 = f(t, y) is the same for every trial
                    _att(w, _W_YN, _W_ATN, cx)
                    _compressions_w(w, _W_YN, _W_ATN, cx, g_new)
                    fm = np.inf
                    for j in range(ns):
                        if spr[j, L.S_ENABLED] < 0.5:
                            continue
                        if cx[eng + j] > 0.5 and g_old[j] >= 0.0:
                            fm = min(fm, g_new[j])
                        elif cx[eng + j] < 0.5 and g_old[j] <= 0.0:
                            fm = min(fm, -g_new[j])
                    if abs(fm) <= _EVENT_TOL_M or (b_h - a_h) <= 1e-15 * tq:
                        found = True
                        break
                    if fm > 0.0:
                        a_h, fa = hm, fm
                        if side == 1:
                            fb *= 0.5
                        side = 1
                    else:
                        b_h, fb = hm, fm
                        if side == -1:
                            fa *= 0.5
                        side = -1
                if not found:
                    status = L.STATUS_EVENT
                    break
                if hm == 0.0:
                    ynew[:] = y
                    w[_W_ATN:_W_ATN + 2 * _N_ATT] = w[_W_ATY:_W_ATY + 2 * _N_ATT]
                    _compressions_w(w, _W_YN, _W_ATN, cx, g_new)
                h_done = hm
                for j in range(ns):
                    if spr[j, L.S_ENABLED] < 0.5:
                        continue
                    if cx[eng + j] > 0.5 and g_new[j] <= _TOGGLE_TOL_M:
                        cx[eng + j] = 0.0
                    elif cx[eng + j] < 0.5 and g_new[j] >= -_TOGGLE_TOL_M and g_old[j] <= 0.0:
                        cx[eng + j] = 1.0
                        if released:
                            recontact = 1
                if n_events > max_events:
                    status = L.STATUS_EVENT
                    break
        t = t + h_done
        # the Euler kinematics (eq 6) are singular at psi = +-90 deg: a step across it (cos psi
        # changing sign) integrated through the singularity, and its result is not to be trusted
        crossed = (w[_W_ATY + _AT_CP] * w[_W_ATN + _AT_CP] <= 0.0
                   or w[_W_ATY + _N_ATT + _AT_CP] * w[_W_ATN + _N_ATT + _AT_CP] <= 0.0)
        _accept(w)
        if need_g:
            g_old[:] = g_new
        nsteps += 1
        status = _ok_w(w)
        if status == L.STATUS_OK and crossed:
            status = L.STATUS_GIMBAL
        if status != L.STATUS_OK:
            break
        if released and not contact:
            for j in range(ns):
                if spr[j, L.S_ENABLED] > 0.5 and g_new[j] > _TOGGLE_TOL_M:
                    recontact = 1
        for kk in range(npts):
            d = _pair_distance_w(w, _W_Y, _W_ATY, pt_arms, kk)
            if d < pair_out[kk, 2]:
                pair_out[kk, 2] = d
                pair_out[kk, 3] = t
            if released and d < pair_out[kk, 4]:
                # after release (the coast): a shrinking clearance there is a recontact hazard
                pair_out[kk, 4] = d
                pair_out[kk, 5] = t
        just_released = False
        if not released:
            if not contact:
                # t accumulates steps: within round-off of t_q is t_q (no sliver step after it)
                if t >= tq - 1e-6 * h:
                    t = tq
                    just_released = True
            else:
                anyon = False
                for j in range(ns):
                    if cx[eng + j] > 0.5:
                        anyon = True
                if not anyon:
                    just_released = True
            if just_released:
                released = True
                t_release = t
                t_final = t + coast
                cx[_CX_SC + _SC_PHASE] = 1.0
                y_rel[:] = y
                for kk in range(npts):
                    d = _pair_distance_w(w, _W_Y, _W_ATY, pt_arms, kk)
                    pair_out[kk, 1] = d
                    pair_out[kk, 4] = d
                    pair_out[kk, 5] = t
                if not need_g:
                    _compressions_w(w, _W_Y, _W_ATY, cx, g_new)
                    g_old[:] = g_new
                for j in range(ns):
                    # L - L0 = (L_free - g) - (L_free - xi)
                    gap_out[j] = spr[j, L.S_XI] - g_new[j]
            elif t >= t_max:
                status = L.STATUS_NO_RELEASE
                break
        done = released and t >= t_final - 1e-6 * h
        if done:
            t = t_final
        if cap > 0 and nh < cap and (nsteps % output_every == 0 or just_released or done or event):
            hist[nh, 0] = t
            hist[nh, 1:] = y
            nh += 1
        if done:
            break
    y_fin[:] = y
    t_out[0] = tq
    t_out[1] = t_release
    t_out[2] = t
    status_out[0] = status
    flags_out[0] = recontact
    flags_out[1] = n_events
    flags_out[2] = nsteps
    hist_n[0] = nh
    if status != L.STATUS_OK:
        if not released:
            y_rel[:] = np.nan
            for j in range(ns):
                gap_out[j] = np.nan


@njit(parallel=True, cache=True)
def _run_batch(params, springs, points, step, output_every, y0, y_rel, y_fin, times, status, pairs, gaps,
               flags, hist, hist_n) -> None:
    n = params.shape[0]
    for i in prange(n):
        _run_case(params[i], springs[i], points[i], step, output_every, y0[i], y_rel[i], y_fin[i], times[i],
                  status[i], pairs[i], gaps[i], flags[i], hist[i], hist_n[i])


@njit(cache=True)
def _run_batch_serial(params, springs, points, step, output_every, y0, y_rel, y_fin, times, status, pairs, gaps,
                      flags, hist, hist_n) -> None:
    """_run_batch on the calling thread: for a handful of cases, waking the worker threads costs
    more than it saves (on a busy machine, milliseconds per call)."""
    for i in range(params.shape[0]):
        _run_case(params[i], springs[i], points[i], step, output_every, y0[i], y_rel[i], y_fin[i], times[i],
                  status[i], pairs[i], gaps[i], flags[i], hist[i], hist_n[i])


# ----------------------------------------------------------------------------- Python driver


@dataclass
class BatchResult:
    """Raw kernel output for a batch of B cases (SI units, radians).

    ``pairs[:, k]`` = (initial, at release, minimum, time of minimum, minimum from release on, its
    time) distance of critical pair k;
    ``seat_opening_m`` = increase of each spring's seat distance at release; ``flags`` =
    (recontact, events located, steps taken)."""

    y0: np.ndarray
    y_release: np.ndarray
    y_final: np.ndarray
    quarter_period_s: np.ndarray
    release_time_s: np.ndarray
    final_time_s: np.ndarray
    status: np.ndarray
    pairs: np.ndarray
    seat_opening_m: np.ndarray
    recontact: np.ndarray
    events: np.ndarray
    steps: np.ndarray
    history: np.ndarray | None
    history_len: np.ndarray | None


def history_capacity(step: float, coast_over_tq: float, output_every: int, n_springs: int) -> int:
    """Rows needed for a case's decimated history (release is within 3 quarter periods for any
    case this engine accepts; a longer one is truncated and says so)."""
    steps = math.ceil(3.0 / step) + math.ceil(coast_over_tq / step) + 2
    return steps // output_every + 8 + 4 * n_springs


#: Batches smaller than this run on the calling thread (no thread launch).
SERIAL_BELOW = 8

#: prange hands out cases in blocks of this many (dynamic scheduling): a thread that is slowed
#: (a busy core, a run of slow contact-model cases) takes fewer blocks instead of holding up the
#: whole batch with a fixed half of it.
PARALLEL_BLOCK = 16

#: Cases per kernel call.  Inputs are converted to contiguous float64 one chunk at a time and the
#: kernel writes straight into the caller's output arrays, so the memory of a run is its outputs
#: plus one chunk of inputs (~20 MB); use :func:`iter_simulate` to bound the outputs too.
CHUNK_CASES = 16384


def _checked(params: np.ndarray, springs: np.ndarray, points: np.ndarray, step: float):
    params, springs, points = np.asarray(params), np.asarray(springs), np.asarray(points)
    if params.ndim != 2 or params.shape[1] != L.N_PARAMS:
        raise ValueError(f"params must have shape (B, {L.N_PARAMS})")
    nb = params.shape[0]
    if springs.ndim != 3 or springs.shape[0] != nb or springs.shape[2] != L.N_SPRING:
        raise ValueError(f"springs must have shape (B, n, {L.N_SPRING})")
    if points.ndim != 3 or points.shape[0] != nb or points.shape[2] != 6:
        raise ValueError("points must have shape (B, m, 6)")
    if not (0.0 < step <= 0.5):
        raise ValueError("step must be in (0, 0.5] quarter periods")
    return params, springs, points


#: Which kernel runs a case: "auto" sends every paper-model case of a call without time histories
#: to the lane kernel (`lanes.py`), whatever the batch size, so that a case's result never depends
#: on how many cases share its call (a lone case pays for a group of padding lanes: ~0.3 ms); the
#: contact model and calls with histories run on the scalar kernel above.  "scalar" and "lanes"
#: force one (tests, benchmarks).
KERNELS = ("auto", "scalar", "lanes")


def _on_lanes(lanes, p, s, q, step, outs) -> None:
    """lanes.run_lanes with the groups handed to the threads one at a time (a group of LANES cases
    is a handful of RK4 steps' work or more), then the scalar kernel's block size again; a batch
    of one group runs on the calling thread (``lanes.run_lanes_serial``)."""
    if p.shape[0] <= lanes.LANES:
        lanes.run_lanes_serial(p, s, q, float(step), *outs)
        return
    numba.set_parallel_chunksize(1)
    try:
        lanes.run_lanes(p, s, q, float(step), *outs)
    finally:
        numba.set_parallel_chunksize(PARALLEL_BLOCK)


def _run_chunked(params, springs, points, step, output_every, history_rows, chunk_cases,
                 kernel="auto") -> BatchResult:
    from . import lanes  # lanes.py imports this module's set-up code

    if kernel not in KERNELS:
        raise ValueError(f"kernel must be one of {KERNELS}")
    if kernel == "lanes" and history_rows > 0:
        raise ValueError("the lane kernel keeps no time histories (history_rows must be 0)")
    nb, ns, npt = params.shape[0], springs.shape[1], points.shape[1]
    y0 = np.empty((nb, 24))
    y_rel = np.empty((nb, 24))
    y_fin = np.empty((nb, 24))
    times = np.empty((nb, 3))
    status = np.zeros((nb, 1), dtype=np.int64)
    pairs = np.empty((nb, npt, 6))
    gaps = np.empty((nb, ns))
    flags = np.zeros((nb, 3), dtype=np.int64)
    hist = np.empty((nb, history_rows, 25))
    hist_n = np.zeros((nb, 1), dtype=np.int64)
    outs = (y0, y_rel, y_fin, times, status, pairs, gaps, flags)
    chunk = max(1, int(chunk_cases))
    previous = numba.set_parallel_chunksize(PARALLEL_BLOCK)
    try:
        for a in range(0, nb, chunk):
            sl = slice(a, min(nb, a + chunk))
            p = np.ascontiguousarray(params[sl], dtype=np.float64)
            s = np.ascontiguousarray(springs[sl], dtype=np.float64)
            q = np.ascontiguousarray(points[sl], dtype=np.float64)
            on_lanes = np.zeros(p.shape[0], dtype=bool)
            if kernel != "scalar" and history_rows == 0:
                on_lanes = p[:, L.SPRING_MODEL] < 0.5
            if on_lanes.all():
                _on_lanes(lanes, p, s, q, step, tuple(o[sl] for o in outs))
                continue
            if on_lanes.any():
                idx = np.flatnonzero(on_lanes) + a
                sub = tuple(np.empty((idx.size,) + o.shape[1:], dtype=o.dtype) for o in outs)
                _on_lanes(lanes, p[on_lanes], s[on_lanes], q[on_lanes], step, sub)
                for o, r in zip(outs, sub):
                    o[idx] = r
                idx = np.flatnonzero(~on_lanes) + a
                sub = tuple(np.empty((idx.size,) + o.shape[1:], dtype=o.dtype) for o in outs + (hist, hist_n))
                run = _run_batch_serial if idx.size < SERIAL_BELOW else _run_batch
                run(p[~on_lanes], s[~on_lanes], q[~on_lanes], float(step), int(output_every), *sub)
                for o, r in zip(outs + (hist, hist_n), sub):
                    o[idx] = r
                continue
            run = _run_batch_serial if sl.stop - sl.start < SERIAL_BELOW else _run_batch
            run(p, s, q, float(step), int(output_every), y0[sl], y_rel[sl], y_fin[sl], times[sl], status[sl],
                pairs[sl], gaps[sl], flags[sl], hist[sl], hist_n[sl])
    finally:
        numba.set_parallel_chunksize(previous)
    return BatchResult(
        y0=y0, y_release=y_rel, y_final=y_fin, quarter_period_s=times[:, 0], release_time_s=times[:, 1],
        final_time_s=times[:, 2], status=status[:, 0], pairs=pairs, seat_opening_m=gaps,
        recontact=flags[:, 0].astype(bool), events=flags[:, 1], steps=flags[:, 2],
        history=hist if history_rows > 0 else None, history_len=hist_n[:, 0] if history_rows > 0 else None,
    )


def simulate(params: np.ndarray, springs: np.ndarray, points: np.ndarray, step: float,
             output_every: int = 1, history_rows: int = 0, chunk_cases: int = CHUNK_CASES,
             kernel: str = "auto") -> BatchResult:
    """Integrate a batch of cases.  params (B, N_PARAMS), springs (B, n, N_SPRING), points (B, m, 6).

    ``history_rows`` > 0 keeps up to that many decimated rows (t, 24 states) per case.  The batch is
    run ``chunk_cases`` cases per kernel call (the results do not depend on it).  ``kernel``: see
    KERNELS (the two kernels agree to a few ulps, tests/engine/test_lanes.py)."""
    params, springs, points = _checked(params, springs, points, step)
    return _run_chunked(params, springs, points, step, output_every, history_rows, chunk_cases, kernel)


def iter_simulate(params: np.ndarray, springs: np.ndarray, points: np.ndarray, step: float,
                  output_every: int = 1, history_rows: int = 0, chunk_cases: int = CHUNK_CASES,
                  kernel: str = "auto"):
    """``simulate`` one chunk at a time: yields ``(start, stop, BatchResult)`` for cases
    [start, stop), so a caller that reduces each chunk (statistics of a large Monte Carlo) holds
    one chunk of outputs at a time whatever the batch size."""
    params, springs, points = _checked(params, springs, points, step)
    nb = params.shape[0]
    chunk = max(1, int(chunk_cases))
    for a in range(0, nb, chunk):
        b = min(nb, a + chunk)
        yield a, b, _run_chunked(params[a:b], springs[a:b], points[a:b], step, output_every, history_rows, chunk,
                                  kernel)


def rhs(t_s: float, y: np.ndarray, params: np.ndarray, springs: np.ndarray) -> np.ndarray:
    """The 24-state right-hand side for a batch at one time (the kernel's own function), (B, 24);
    for tests and for the reference driver in `integrator.py`.  Contact springs are all engaged."""
    y = np.ascontiguousarray(y, dtype=np.float64)
    out = np.empty_like(y)
    _rhs_batch(float(t_s), y, np.ascontiguousarray(params, np.float64), np.ascontiguousarray(springs, np.float64), out)
    return out


@njit(cache=True)
def _rhs_batch(t, y, params, springs, out) -> None:
    ns = springs.shape[1]
    for i in range(y.shape[0]):
        y0 = np.empty(24)
        cx = np.empty(_n_cx(ns))
        _case_constants(params[i], springs[i], np.empty((0, 6)), y0, np.empty((1, 2, 3)), cx)
        w = np.empty(_N_W)
        w[_W_Y:_W_Y + 24] = y[i]
        _att(w, _W_Y, _W_ATY, cx)
        _rhs_w(t, w, _W_Y, _W_ATY, _W_K, cx)
        out[i] = w[_W_K:_W_K + 24]
