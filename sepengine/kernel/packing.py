"""The packed layouts of the kernels and the per-case set-up (Jeyakumar & Nageswara Rao 2006,
Sec. 2: eqs 1-3 for the combined body, eq 3 for each body's inertia tensor, eq 9-10 for the frames,
eq 15 for the paper model's spring moments).

Both kernels (``scalar.py``, ``lanes.py``) import their layouts and their set-up from here and
from nowhere else in this package: a case's constants are computed by the same compiled code
whichever kernel runs it, and an offset is defined once.

* ``_SC_*``: the scalar context (w, t_q, the orbit, Earth, the options, the phase);
* ``_CX_*``: the packed constants ``cx`` of one case: fixed part, then the per-spring arrays
  (``ns = cx[_CX_NS]``);
* ``_AT_*``: one body's attitude record in the scalar kernel's work vector;
* ``_W_*``: the scalar kernel's work vector ``w`` (state, RK stages, attitude records).

Units inside: SI, radians.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .. import layout as L
from ..frames import _geocentric_latitude, _matmul3_into, _matmul3t_into, _t_eci_to_lpi_into, _t_lpi_to_body_into

#: Contact-model events are located until the compression is below this, m.
_EVENT_TOL_M = 1e-13
#: A spring whose compression is within this of zero at an event toggles with it, m.
_TOGGLE_TOL_M = 1e-11
#: The contact model gives up if the springs have not released after this many quarter periods.
_MAX_QUARTER_PERIODS = 50.0


# ----------------------------------------------------------------------------- layouts
#
# Why two arrays.  Numba reference-counts every array passed to a compiled function (an atomic
# increment/decrement pair per array per call, not all of which LLVM removes), so the scalar
# kernel's hot path passes two arrays: ``cx``, the case's constants (and the springs' engaged flags), and ``w``, the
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

# scalar context slots
_SC_W, _SC_TQ, _SC_R, _SC_V, _SC_MU, _SC_RE, _SC_J2, _SC_J3, _SC_J4, _SC_GRAV, _SC_GMOM, _SC_MODEL, _SC_PHASE = (
    0, 1, 2, 5, 8, 9, 10, 11, 12, 13, 14, 15, 16)
_N_SC = 17

# constants cx: fixed part, then per-spring arrays (ns = cx[_CX_NS])
_CX_MASS, _CX_I, _CX_IINV, _CX_TEL, _CX_TLB0, _CX_TCE, _CX_FCOEF, _CX_MCOEF, _CX_SC, _CX_NS = (
    0, 2, 20, 38, 47, 56, 65, 67, 73, 90)
_CX_ARMS = 91  # arms[b, j, i] at _CX_ARMS + 3 ns b + 3 j + i; then kap, lfree, engaged (ns each)

# work vector w
_W_Y, _W_YN, _W_YT, _W_K, _W_ATY, _W_ATN, _W_ATS = 0, 24, 48, 72, 168, 168 + 2 * _N_ATT, 168 + 4 * _N_ATT
_N_W = 168 + 6 * _N_ATT


# ----------------------------------------------------------------------------- case set-up


@njit(cache=True, fastmath=False, error_model='numpy')
def _attitude(y: np.ndarray, t_lb0: np.ndarray, tlb: np.ndarray, tcb: np.ndarray) -> None:
    """T_LPI->body and T_CBI->body = T_LB T_LB0^T for both bodies at state y."""
    for b in range(2):
        o = 12 * b
        _t_lpi_to_body_into(y[o + L.PSI], y[o + L.THETA], y[o + L.PHI], tlb[b])
        _matmul3t_into(tlb[b], t_lb0, tcb[b])


@njit(cache=True, fastmath=False, error_model='numpy')
def _seat(y: np.ndarray, tcb: np.ndarray, b: int, arm: np.ndarray) -> tuple[float, float, float]:
    """CBI position of a body-fixed point with body-axis arm ``arm`` from body b's CG."""
    o = 12 * b
    t = tcb[b]
    return (
        y[o + L.X] + t[0, 0] * arm[0] + t[1, 0] * arm[1] + t[2, 0] * arm[2],
        y[o + L.Y] + t[0, 1] * arm[0] + t[1, 1] * arm[1] + t[2, 1] * arm[2],
        y[o + L.Z] + t[0, 2] * arm[0] + t[1, 2] * arm[1] + t[2, 2] * arm[2],
    )


@njit(cache=True, fastmath=False, error_model='numpy')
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


@njit(cache=True, fastmath=False, error_model='numpy')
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


@njit(cache=True, fastmath=False, error_model='numpy')  # called by the lane kernel: see _case_constants
def _n_cx(ns: int) -> int:
    return _CX_ARMS + 9 * ns


# The curve block (the scalar kernel's cx only; the lane kernel runs no compression-driven model and
# allocates _n_cx): at cb = _n_cx(ns), cx[cb] = tw, the floats per spring, then spring j's
# spr[j, S_CURVE_N:] at cb + 1 + tw j: its interval count (0: linear), its curve factor and its
# intervals (layout.S_CURVE0).
@njit(cache=True, fastmath=False, error_model='numpy')
def _n_cx_curves(ns: int, ncol: int) -> int:
    return _CX_ARMS + 9 * ns + 1 + ns * (ncol - L.S_CURVE_N)


@njit(cache=True, fastmath=False, error_model='numpy')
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
# callee sets its own, and keeps (and caches on disk) that one overload for every caller.  The
# lane kernel, which contracts (lanes._FM), calls this; without its own flags, whichever kernel
# compiled it first in a process, or in the process that wrote the cache, decided whether the
# set-up used fused multiply-adds (seen: the contact model's results moved by 1e-12 with the order
# of the first calls; initial states differing in the last bit between processes).  The error
# model is inherited the same way and changes the bits too (a first call from Python compiles
# with error_model='python', the kernels' calls with 'numpy'; the lane kernel's outputs then
# differed in their last bits: docs/performance.md, "Fused multiply-adds, reproducibly").
# Every njit function of the kernels' modules sets both (tests/engine/test_lane_reproducibility.py).
@njit(cache=True, fastmath=False, error_model='numpy')
def _case_constants(p: np.ndarray, spr: np.ndarray, pts: np.ndarray, y0: np.ndarray, pt_arms: np.ndarray,
                    cx: np.ndarray) -> None:
    """A case's initial state y0, critical-pair arms pt_arms (m, 2, 3) and packed constants cx
    (length _n_cx(n_springs), or _n_cx_curves(n_springs, spr.shape[1]) with the curve block):
    _setup then _pack_cx, with their scratch."""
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
    cb = _CX_ARMS + 9 * ns
    if cx.shape[0] > cb:  # the curve block, when the caller allocated it (_n_cx_curves)
        tw = spr.shape[1] - L.S_CURVE_N
        cx[cb] = tw
        for j in range(ns):
            for i in range(tw):
                cx[cb + 1 + tw * j + i] = spr[j, L.S_CURVE_N + i]

