"""The lane kernel: sixteen cases in lock-step ("lanes") in SIMD code, for the paper spring model
and the compression-driven contact and plunger models (``LANE_SPRING_MODELS``).

Same physics, same step sequence and same outputs as ``scalar_run._run_case``: gravity with J2-J4
(eqs 7-8, 11-12) and its gradient moment (eq 13), the springs (eqs 14-17), each body by eqs
(4)-(6), classical RK4 (``integrator.RK4``) on a step that is a fraction of the spring quarter
period t_q, then the coast.  Units inside: SI, radians.

Why a second kernel.  The state of a group of cases is a (24, LANES) array and every
right-hand-side expression is a loop over the lanes, which LLVM turns into packed AVX2 / AVX-512
arithmetic.  The one obstacle is sin/cos (libm is scalar and numba has no vector maths library
here), so this module has its own branch-free sin/cos (``_sincos``: the fdlibm / FreeBSD kernels
with Cody-Waite reduction, within an ulp or two of libm), and every per-case decision is per lane.

* The paper model (``_run_group``): the two bodies do not touch each other's equations (the spring
  force is prescribed in time), no event is located, and every case takes the same number of
  steps in t / t_q: the lanes step together, stopping exactly at t_q, with per-lane masks for
  release, the end of the coast and divergence.
* The contact and plunger models (``_run_group_c``, ``_rhs_c``): the springs couple the bodies
  and each spring's release (and any re-engagement in the coast) is an event located by Illinois
  regula falsi on the step length, as on the scalar kernel.  Each lane runs the scalar kernel's
  loop as a state machine, one RK4 evaluation per lane per round: a lane whose step crossed an
  event spends its next rounds on that step's trial steps while the others step on.  Linear
  springs or tabulated PCHIP curves (the curve block of ``packing``).

Each lane evaluates the scalar kernel's expressions in the same order, except that the
gravity-gradient unit vector takes one reciprocal instead of three divisions and that products
are fused into the sums that take them (``_FM``); with the trig these are rounding-level
differences, and the two kernels agree to ~1e-14 of each output's scale (tests/engine/test_lanes.py
requires 1e-12 and equal discrete outputs; docs/performance.md).
Every operation and decision is per lane, so a case's result does not depend on the cases that
share its group, nor on the batch or the thread (tested bit for bit).

What stays on the scalar kernel (``separation`` dispatches, by ``runs_on_lanes``): calls that
ask for time histories, and cases this kernel does not model (pad friction).  One spring model
per group: ``separation`` splits a batch by model.  The per-case set-up is
``packing._case_constants``, the scalar kernel's own.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .. import layout as L
from ..gravity import _acceleration
from ..integrator import RK4
from .packing import (
    _AT_CB,
    _CX_ARMS,
    _CX_FCOEF,
    _CX_I,
    _CX_IINV,
    _CX_MASS,
    _CX_MCOEF,
    _CX_SC,
    _CX_TCE,
    _CX_TEL,
    _CX_TLB0,
    _EVENT_TOL_M,
    _MAX_QUARTER_PERIODS,
    _SC_GMOM,
    _SC_GRAV,
    _SC_J2,
    _SC_J3,
    _SC_J4,
    _SC_MU,
    _SC_R,
    _SC_RE,
    _SC_TQ,
    _SC_V,
    _SC_W,
    _TOGGLE_TOL_M,
    _case_constants,
    _n_cx,
)

#: Cases per group.  16, not 8: LLVM vectorises a loop of constant trip count that needs run-time
#: alias checks only from 16 iterations on (with 8 the lane loops stayed scalar; numba runs no SLP
#: vectoriser either).  On this CPU LLVM uses 4-double (256-bit) vectors.
LANES = 16

#: Contraction of a multiplication and an addition into one fused multiply-add, and no other
#: fast-math licence (no reassociation, no approximate reciprocals, NaN and inf kept): 1.2-1.3x on
#: this kernel.  Every process computes the same bits with it because every compiled function the
#: kernels reach sets its float flags and error model itself: numba compiles a callee that sets
#: none with its first caller's and keys neither its overloads nor its on-disk cache by them, so a
#: shared callee would carry whichever kernel (or Python call) compiled it first
#: (docs/performance.md, "Fused multiply-adds, reproducibly").  The inlined helpers below take the flags of the function they are inlined
#: into.  tests/engine/test_lane_reproducibility.py holds both (a fresh compile against a cache load).
_FM = {"contract"}

#: A spring's curve record (its row from layout.S_CURVE_N on, copied into packing's curve block):
#: offsets of its curve factor, its housing and its first interval, from the layout.
_CR_FSCALE = L.S_FSCALE - L.S_CURVE_N
_CR_HOUSING = L.S_HOUSING - L.S_CURVE_N
_CR_INTERVALS = L.S_CURVE0 - L.S_CURVE_N
_NCC = L.N_CURVE_COLS

#: The spring models this kernel runs (layout.SPRING_MODEL_*); the others run on the scalar kernel.
LANE_SPRING_MODELS = (L.SPRING_MODEL_PAPER, L.SPRING_MODEL_CONTACT, L.SPRING_MODEL_PLUNGER)


def runs_on_lanes(model_codes: np.ndarray, spring_rows: np.ndarray | None = None) -> np.ndarray:
    """Which cases, by their spring-model code (params[:, layout.SPRING_MODEL]) and their spring
    rows (B, n, cols), this kernel can run: the one test of it (``separation`` dispatches with it,
    ``_springs`` trusts it).  A case with pad friction on an enabled spring (layout.S_FRICTION) is
    not modelled here and stays on the scalar kernel."""
    # a code rounds to the nearest model as the kernels read it (scalar._springs_w: paper below 0.5)
    ok = np.isin(np.floor(np.asarray(model_codes, dtype=np.float64) + 0.5), LANE_SPRING_MODELS)
    if spring_rows is not None:
        s = np.asarray(spring_rows, dtype=np.float64)
        ok &= ~np.any((s[:, :, L.S_FRICTION] != 0.0) & ~(s[:, :, L.S_ENABLED] < 0.5), axis=1)
    return ok


_B0, _B1, _B2, _B3 = (float(b) for b in RK4.b)
assert np.array_equal(RK4.c, np.array([0, 0.5, 0.5, 1.0])), "the unrolled step below is the classical RK4 tableau"
assert _AT_CB == 9

# ----------------------------------------------------------------------------- sin and cos
# Cody-Waite reduction by pi/2 in three parts (fdlibm e_rem_pio2.c: pio2_1 has 33 significant
# bits, so n * pio2_1 is exact for |n| < 2^20, i.e. |x| < ~1.6e6 rad, far beyond any angle here),
# then the minimax kernels of fdlibm k_sin.c / FreeBSD k_cos.c on [-pi/4, pi/4] (< 1 ulp there).
_2_OVER_PI = 6.36619772367581382433e-01
_PIO2_1 = 1.57079632673412561417e+00
_PIO2_2 = 6.07710050630396597660e-11
_PIO2_2T = 2.02226624879595063154e-21
_S1, _S2, _S3, _S4, _S5, _S6 = (-1.66666666666666324348e-01, 8.33333333332248946124e-03,
                                -1.98412698298579493134e-04, 2.75573137070700676789e-06,
                                -2.50507602534068634195e-08, 1.58969099521155010221e-10)
_C1, _C2, _C3, _C4, _C5, _C6 = (4.16666666666666019037e-02, -1.38888888888741095749e-03,
                                2.48015872894767294178e-05, -2.75573143513906633035e-07,
                                2.08757232129817482790e-09, -1.13596475577881948265e-11)


@njit(cache=True, inline='always', error_model='numpy', fastmath=_FM)
def _sincos(x: float) -> tuple[float, float]:
    """(sin x, cos x) without a branch or a library call, so that a loop of it vectorises."""
    n = math.floor(x * _2_OVER_PI + 0.5)
    r = ((x - n * _PIO2_1) - n * _PIO2_2) - n * _PIO2_2T
    z = r * r
    v = z * r
    s = r + v * (_S1 + z * (_S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * _S6)))))
    w = z * z
    pc = z * (_C1 + z * (_C2 + z * _C3)) + w * w * (_C4 + z * (_C5 + z * _C6))
    hz = 0.5 * z
    w1 = 1.0 - hz
    c = w1 + (((1.0 - w1) - hz) + z * pc)
    q = n - 4.0 * math.floor(n * 0.25)  # quadrant 0..3
    odd = (q == 1.0) | (q == 3.0)
    sn = c if odd else s
    cs = s if odd else c
    sn = -sn if q >= 2.0 else sn
    cs = -cs if (q == 1.0) | (q == 2.0) else cs
    return sn, cs


@njit(cache=True, fastmath=_FM, error_model='numpy')
def sincos(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The kernel's sin and cos of an array of angles (rad), for tests."""
    s = np.empty_like(x)
    c = np.empty_like(x)
    for i in range(x.shape[0]):
        s[i], c[i] = _sincos(x[i])
    return s, c


# ----------------------------------------------------------------------------- right-hand side


@njit(cache=True, inline='always', error_model='numpy', fastmath=_FM)
def _rot(r0: float, r1: float, r2: float, C: np.ndarray, i0: int, i1: int, i2: int, l: int) -> float:
    return r0 * C[i0 * LANES + l] + r1 * C[i1 * LANES + l] + r2 * C[i2 * LANES + l]


@njit(cache=True, inline='always', error_model='numpy', fastmath=_FM)
def _t_lpi_to_body(sp: float, cp: float, st: float, ct: float, sf: float,
                   cf: float) -> tuple[float, float, float, float, float, float, float, float, float]:
    """T_LPI->body (eq 10, row-major) from the sines and cosines of psi, theta, phi, as
    frames._t_lpi_to_body_into."""
    return (cf * ct + sf * sp * st, sf * cp, -cf * st + sf * sp * ct,
            -sf * ct + cf * sp * st, cf * cp, sf * st + cf * sp * ct,
            cp * st, -sp, cp * ct)


@njit(cache=True, inline='always', error_model='numpy', fastmath=_FM)
def _t_cbi_to_body(a0: float, a1: float, a2: float, a3: float, a4: float, a5: float, a6: float, a7: float,
                   a8: float, C: np.ndarray,
                   l: int) -> tuple[float, float, float, float, float, float, float, float, float]:
    """T_CBI->body = T_LB T_LB0^T (row-major) of lane l, from T_LB's entries."""
    lb = _CX_TLB0
    return (_rot(a0, a1, a2, C, lb + 0, lb + 1, lb + 2, l), _rot(a0, a1, a2, C, lb + 3, lb + 4, lb + 5, l),
            _rot(a0, a1, a2, C, lb + 6, lb + 7, lb + 8, l),
            _rot(a3, a4, a5, C, lb + 0, lb + 1, lb + 2, l), _rot(a3, a4, a5, C, lb + 3, lb + 4, lb + 5, l),
            _rot(a3, a4, a5, C, lb + 6, lb + 7, lb + 8, l),
            _rot(a6, a7, a8, C, lb + 0, lb + 1, lb + 2, l), _rot(a6, a7, a8, C, lb + 3, lb + 4, lb + 5, l),
            _rot(a6, a7, a8, C, lb + 6, lb + 7, lb + 8, l))


@njit(cache=True, inline='always', error_model='numpy', fastmath=_FM)
def _frame(Y: np.ndarray, C: np.ndarray, l: int, b: int) -> tuple[
        float, float, float, float, float, float, float, float, float, float, float, float, float, float,
        float, float, float, float, float, float, float, float]:
    """Body b's attitude of lane l (eq 10): sin and cos of psi and phi, T_CBI->body (e<ij>) and
    T_LB T_EL (g<ij>), the 22 numbers its equations and its springs' seats need."""
    o = 12 * b
    sp, cp = _sincos(Y[(o + L.PSI) * LANES + l])
    st, ct = _sincos(Y[(o + L.THETA) * LANES + l])
    sf, cf = _sincos(Y[(o + L.PHI) * LANES + l])
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = _t_lpi_to_body(sp, cp, st, ct, sf, cf)
    # T_CBI->body (entries e<ij>) and T_LB T_EL (entries g<ij>)
    e00, e01, e02, e10, e11, e12, e20, e21, e22 = _t_cbi_to_body(a0, a1, a2, a3, a4, a5, a6, a7, a8, C, l)
    el = _CX_TEL
    g00 = _rot(a0, a1, a2, C, el + 0, el + 3, el + 6, l)
    g01 = _rot(a0, a1, a2, C, el + 1, el + 4, el + 7, l)
    g02 = _rot(a0, a1, a2, C, el + 2, el + 5, el + 8, l)
    g10 = _rot(a3, a4, a5, C, el + 0, el + 3, el + 6, l)
    g11 = _rot(a3, a4, a5, C, el + 1, el + 4, el + 7, l)
    g12 = _rot(a3, a4, a5, C, el + 2, el + 5, el + 8, l)
    g20 = _rot(a6, a7, a8, C, el + 0, el + 3, el + 6, l)
    g21 = _rot(a6, a7, a8, C, el + 1, el + 4, el + 7, l)
    g22 = _rot(a6, a7, a8, C, el + 2, el + 5, el + 8, l)
    return (sp, cp, sf, cf, e00, e01, e02, e10, e11, e12, e20, e21, e22,
            g00, g01, g02, g10, g11, g12, g20, g21, g22)


@njit(cache=True, inline='always', error_model='numpy', fastmath=_FM)
def _body_eqs(t: float, Y: np.ndarray, C: np.ndarray, K: np.ndarray, l: int, b: int, fr: tuple, sfx: float,
              sfy: float, sfz: float, smx: float, smy: float, smz: float) -> None:
    """d/dt of body b's 12 states of lane l into K given its attitude (``_frame``): gravity and its
    moment (eqs 7-8, 11-13), plus the spring force (sfx, sfy, sfz) and moment (smx, smy, smz) on it
    in its own axes, then eqs (4)-(6).  (The frame comes as one tuple: a call with more than 30
    arguments compiles to CALL_FUNCTION_EX, which numba's inliner refuses.)"""
    (sp, cp, sf, cf, e00, e01, e02, e10, e11, e12, e20, e21, e22,
     g00, g01, g02, g10, g11, g12, g20, g21, g22) = fr
    o = 12 * b
    # gravity (scalar._gravity_w); switched by a 0/1 factor so that the loop has no branch
    s = _CX_SC
    x, yy, z = Y[(o + L.X) * LANES + l], Y[(o + L.Y) * LANES + l], Y[(o + L.Z) * LANES + l]
    px = C[(s + _SC_R) * LANES + l] + C[(s + _SC_V) * LANES + l] * t
    py = C[(s + _SC_R + 1) * LANES + l] + C[(s + _SC_V + 1) * LANES + l] * t
    pz = C[(s + _SC_R + 2) * LANES + l] + C[(s + _SC_V + 2) * LANES + l] * t
    px += _rot(x, yy, z, C, _CX_TCE + 0, _CX_TCE + 1, _CX_TCE + 2, l)
    py += _rot(x, yy, z, C, _CX_TCE + 3, _CX_TCE + 4, _CX_TCE + 5, l)
    pz += _rot(x, yy, z, C, _CX_TCE + 6, _CX_TCE + 7, _CX_TCE + 8, l)
    mu = C[(s + _SC_MU) * LANES + l]
    gx, gy, gz = _acceleration(px, py, pz, mu, C[(s + _SC_RE) * LANES + l], C[(s + _SC_J2) * LANES + l], C[(s + _SC_J3) * LANES + l],
                               C[(s + _SC_J4) * LANES + l])
    m = C[(_CX_MASS + b) * LANES + l]
    grav = C[(s + _SC_GRAV) * LANES + l]
    fx = m * (g00 * gx + g01 * gy + g02 * gz) * grav
    fy = m * (g10 * gx + g11 * gy + g12 * gz) * grav
    fz = m * (g20 * gx + g21 * gy + g22 * gz) * grav
    rn = math.sqrt(px * px + py * py + pz * pz)
    inv_rn = 1.0 / rn  # one division for three (a vector division costs ~10 multiplications)
    ux = (g00 * px + g01 * py + g02 * pz) * inv_rn
    uy = (g10 * px + g11 * py + g12 * pz) * inv_rn
    uz = (g20 * px + g21 * py + g22 * pz) * inv_rn
    ii = _CX_I + 9 * b
    ix = _rot(ux, uy, uz, C, ii + 0, ii + 1, ii + 2, l)
    iy = _rot(ux, uy, uz, C, ii + 3, ii + 4, ii + 5, l)
    iz = _rot(ux, uy, uz, C, ii + 6, ii + 7, ii + 8, l)
    kk = 3.0 * mu / (rn * rn * rn) * (grav * C[(s + _SC_GMOM) * LANES + l])
    mx, my, mz = kk * (uy * iz - uz * iy), kk * (uz * ix - ux * iz), kk * (ux * iy - uy * ix)

    # the springs (eqs 14-17)
    fx += sfx
    fy += sfy
    fz += sfz
    mx += smx
    my += smy
    mz += smz

    # rigidbody._body_derivative (scalar._body_w)
    vx, vy, vz = Y[(o + L.VX) * LANES + l], Y[(o + L.VY) * LANES + l], Y[(o + L.VZ) * LANES + l]
    r, q, p = Y[(o + L.R) * LANES + l], Y[(o + L.Q) * LANES + l], Y[(o + L.P) * LANES + l]
    inv_m = 1.0 / m
    # eq (4)
    K[(o + 0) * LANES + l] = p * vy - q * vz + fx * inv_m
    K[(o + 1) * LANES + l] = r * vz - p * vx + fy * inv_m
    K[(o + 2) * LANES + l] = q * vx - r * vy + fz * inv_m
    # dr_CBI/dt = T^T v
    K[(o + 3) * LANES + l] = e00 * vx + e10 * vy + e20 * vz
    K[(o + 4) * LANES + l] = e01 * vx + e11 * vy + e21 * vz
    K[(o + 5) * LANES + l] = e02 * vx + e12 * vy + e22 * vz
    # eq (5)
    lx = _rot(r, q, p, C, ii + 0, ii + 1, ii + 2, l)
    ly = _rot(r, q, p, C, ii + 3, ii + 4, ii + 5, l)
    lz = _rot(r, q, p, C, ii + 6, ii + 7, ii + 8, l)
    bx = p * ly - q * lz + mx
    by = r * lz - p * lx + my
    bz = q * lx - r * ly + mz
    v = _CX_IINV + 9 * b
    K[(o + 6) * LANES + l] = _rot(bx, by, bz, C, v + 0, v + 1, v + 2, l)
    K[(o + 7) * LANES + l] = _rot(bx, by, bz, C, v + 3, v + 4, v + 5, l)
    K[(o + 8) * LANES + l] = _rot(bx, by, bz, C, v + 6, v + 7, v + 8, l)
    # eq (6), frames._euler_rates
    sec = 1.0 / cp
    ww = sf * r + cf * q
    K[(o + 9) * LANES + l] = cf * r - sf * q
    K[(o + 10) * LANES + l] = ww * sec
    K[(o + 11) * LANES + l] = ww * (sp * sec) + p


@njit(cache=True, inline='always', error_model='numpy', fastmath=_FM)
def _body(t: float, Y: np.ndarray, C: np.ndarray, K: np.ndarray, l: int, b: int, sfx: float, sfy: float,
          sfz: float, smx: float, smy: float, smz: float) -> None:
    """d/dt of body b's 12 states of lane l into K (scalar._rhs_w for one body): attitude (eq 10),
    gravity and its moment (eqs 7-8, 11-13), plus the spring force (sfx, sfy, sfz) and moment
    (smx, smy, smz) on it in its own axes (``_springs``), then eqs (4)-(6).  The same expressions
    as ``_frame`` then ``_body_eqs`` (which the compression-driven models use), written out here
    as before those existed (composed through the frame tuple, the same bits, the paper model
    measured 2-3 % slower in three interleaved one-thread pairs at load 3; within the noise of
    later pairs, but the paper model's code is left as it was)."""
    o = 12 * b
    sp, cp = _sincos(Y[(o + L.PSI) * LANES + l])
    st, ct = _sincos(Y[(o + L.THETA) * LANES + l])
    sf, cf = _sincos(Y[(o + L.PHI) * LANES + l])
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = _t_lpi_to_body(sp, cp, st, ct, sf, cf)
    # T_CBI->body (entries e<ij>) and T_LB T_EL (entries g<ij>)
    e00, e01, e02, e10, e11, e12, e20, e21, e22 = _t_cbi_to_body(a0, a1, a2, a3, a4, a5, a6, a7, a8, C, l)
    el = _CX_TEL
    g00 = _rot(a0, a1, a2, C, el + 0, el + 3, el + 6, l)
    g01 = _rot(a0, a1, a2, C, el + 1, el + 4, el + 7, l)
    g02 = _rot(a0, a1, a2, C, el + 2, el + 5, el + 8, l)
    g10 = _rot(a3, a4, a5, C, el + 0, el + 3, el + 6, l)
    g11 = _rot(a3, a4, a5, C, el + 1, el + 4, el + 7, l)
    g12 = _rot(a3, a4, a5, C, el + 2, el + 5, el + 8, l)
    g20 = _rot(a6, a7, a8, C, el + 0, el + 3, el + 6, l)
    g21 = _rot(a6, a7, a8, C, el + 1, el + 4, el + 7, l)
    g22 = _rot(a6, a7, a8, C, el + 2, el + 5, el + 8, l)

    # gravity (scalar._gravity_w); switched by a 0/1 factor so that the loop has no branch
    s = _CX_SC
    x, yy, z = Y[(o + L.X) * LANES + l], Y[(o + L.Y) * LANES + l], Y[(o + L.Z) * LANES + l]
    px = C[(s + _SC_R) * LANES + l] + C[(s + _SC_V) * LANES + l] * t
    py = C[(s + _SC_R + 1) * LANES + l] + C[(s + _SC_V + 1) * LANES + l] * t
    pz = C[(s + _SC_R + 2) * LANES + l] + C[(s + _SC_V + 2) * LANES + l] * t
    px += _rot(x, yy, z, C, _CX_TCE + 0, _CX_TCE + 1, _CX_TCE + 2, l)
    py += _rot(x, yy, z, C, _CX_TCE + 3, _CX_TCE + 4, _CX_TCE + 5, l)
    pz += _rot(x, yy, z, C, _CX_TCE + 6, _CX_TCE + 7, _CX_TCE + 8, l)
    mu = C[(s + _SC_MU) * LANES + l]
    gx, gy, gz = _acceleration(px, py, pz, mu, C[(s + _SC_RE) * LANES + l], C[(s + _SC_J2) * LANES + l], C[(s + _SC_J3) * LANES + l],
                               C[(s + _SC_J4) * LANES + l])
    m = C[(_CX_MASS + b) * LANES + l]
    grav = C[(s + _SC_GRAV) * LANES + l]
    fx = m * (g00 * gx + g01 * gy + g02 * gz) * grav
    fy = m * (g10 * gx + g11 * gy + g12 * gz) * grav
    fz = m * (g20 * gx + g21 * gy + g22 * gz) * grav
    rn = math.sqrt(px * px + py * py + pz * pz)
    inv_rn = 1.0 / rn  # one division for three (a vector division costs ~10 multiplications)
    ux = (g00 * px + g01 * py + g02 * pz) * inv_rn
    uy = (g10 * px + g11 * py + g12 * pz) * inv_rn
    uz = (g20 * px + g21 * py + g22 * pz) * inv_rn
    ii = _CX_I + 9 * b
    ix = _rot(ux, uy, uz, C, ii + 0, ii + 1, ii + 2, l)
    iy = _rot(ux, uy, uz, C, ii + 3, ii + 4, ii + 5, l)
    iz = _rot(ux, uy, uz, C, ii + 6, ii + 7, ii + 8, l)
    kk = 3.0 * mu / (rn * rn * rn) * (grav * C[(s + _SC_GMOM) * LANES + l])
    mx, my, mz = kk * (uy * iz - uz * iy), kk * (uz * ix - ux * iz), kk * (ux * iy - uy * ix)

    # the springs (eqs 14-17)
    fx += sfx
    fy += sfy
    fz += sfz
    mx += smx
    my += smy
    mz += smz

    # rigidbody._body_derivative (scalar._body_w)
    vx, vy, vz = Y[(o + L.VX) * LANES + l], Y[(o + L.VY) * LANES + l], Y[(o + L.VZ) * LANES + l]
    r, q, p = Y[(o + L.R) * LANES + l], Y[(o + L.Q) * LANES + l], Y[(o + L.P) * LANES + l]
    inv_m = 1.0 / m
    # eq (4)
    K[(o + 0) * LANES + l] = p * vy - q * vz + fx * inv_m
    K[(o + 1) * LANES + l] = r * vz - p * vx + fy * inv_m
    K[(o + 2) * LANES + l] = q * vx - r * vy + fz * inv_m
    # dr_CBI/dt = T^T v
    K[(o + 3) * LANES + l] = e00 * vx + e10 * vy + e20 * vz
    K[(o + 4) * LANES + l] = e01 * vx + e11 * vy + e21 * vz
    K[(o + 5) * LANES + l] = e02 * vx + e12 * vy + e22 * vz
    # eq (5)
    lx = _rot(r, q, p, C, ii + 0, ii + 1, ii + 2, l)
    ly = _rot(r, q, p, C, ii + 3, ii + 4, ii + 5, l)
    lz = _rot(r, q, p, C, ii + 6, ii + 7, ii + 8, l)
    bx = p * ly - q * lz + mx
    by = r * lz - p * lx + my
    bz = q * lx - r * ly + mz
    v = _CX_IINV + 9 * b
    K[(o + 6) * LANES + l] = _rot(bx, by, bz, C, v + 0, v + 1, v + 2, l)
    K[(o + 7) * LANES + l] = _rot(bx, by, bz, C, v + 3, v + 4, v + 5, l)
    K[(o + 8) * LANES + l] = _rot(bx, by, bz, C, v + 6, v + 7, v + 8, l)
    # eq (6), frames._euler_rates
    sec = 1.0 / cp
    ww = sf * r + cf * q
    K[(o + 9) * LANES + l] = cf * r - sf * q
    K[(o + 10) * LANES + l] = ww * sec
    K[(o + 11) * LANES + l] = ww * (sp * sec) + p


# ----------------------------------------------------------------------------- spring models
#
# One function per spring model, with one signature: (t, Y, C, ph, l) -> the forces and moments
# (about each CG) the springs put on the ongoing body then on the spent body of lane l, in each
# body's own axes (f0x, f0y, f0z, m0x, m0y, m0z, f1x, ..., m1z), N and N m, as scalar._springs_*_w.
# A component a model does not touch is -0.0 (x + (-0.0) is x for every x: bit-neutral, and LLVM
# drops the addition of a constant -0.0).  The lane loop of _rhs calls ``_springs`` once per lane,
# before the bodies.


@njit(cache=True, inline='always', error_model='numpy', fastmath=_FM)
def _springs_paper(t: float, Y: np.ndarray, C: np.ndarray, ph: np.ndarray, l: int) -> tuple[
        float, float, float, float, float, float, float, float, float, float, float, float]:
    """The paper model, eqs (14)-(15) (scalar._springs_paper_w): the prescribed force along each
    body's roll axis, on until the quarter period and never again after release; no branch (the
    switch is a select, so that the lane loop vectorises)."""
    on = (t <= C[(_CX_SC + _SC_TQ) * LANES + l]) & (ph[l] < 0.5)
    c = _sincos(C[(_CX_SC + _SC_W) * LANES + l] * t)[1]
    c = c if on else 0.0
    return (-0.0, -0.0, C[_CX_FCOEF * LANES + l] * c, C[_CX_MCOEF * LANES + l] * c,
            C[(_CX_MCOEF + 1) * LANES + l] * c, C[(_CX_MCOEF + 2) * LANES + l] * c,
            -0.0, -0.0, C[(_CX_FCOEF + 1) * LANES + l] * c, C[(_CX_MCOEF + 3) * LANES + l] * c,
            C[(_CX_MCOEF + 4) * LANES + l] * c, C[(_CX_MCOEF + 5) * LANES + l] * c)


# The compression-driven models (contact, plunger) couple the bodies: a spring's seats are on
# both, so both bodies' attitudes are needed before either body's equations.  Their right-hand
# side (``_rhs_c``) is therefore a sequence of lane loops over scratch rows (each loop vectorises;
# a loop with an inner loop would not): both frames (``_frame``) into F, then per spring its
# geometry, its force law and its sums, then the bodies.  Per spring and lane the operations are
# those of scalar._springs_contact_w / _springs_plunger_w in the same order (same bits for the
# same frames); a spring that is not engaged adds an exact 0.0 where the scalar kernel skips it
# (the sums start at +0.0 and can never be -0.0, so x + 0.0 is x).

#: Rows of the scratch F (per body, 22 rows from _frame) and of S (the springs' CBI sums, the
#: per-spring geometry, the curve's gathered interval).
_F_ROWS = 44
_S_FC, _S_N0, _S_N1, _S_G, _S_CV = 0, 3, 6, 9, 18
_S_ROWS = 24


@njit(cache=True, inline='always', error_model='numpy', fastmath=_FM)
def _at(A: np.ndarray, i: int) -> float:
    """A[i] for an index known to be >= 0, read through an unsigned index: numba wraps a signed
    index that it cannot prove non-negative (i < 0 -> i + len), and in a lane loop whose row
    depends on the spring count (C[(_CX_ARMS + 3 ns + 3 j) * LANES + l]) that select made LLVM
    load each row by a vgatherqpd (inspect_asm: 128 gathers in _rhs_c) instead of one contiguous
    vector load.  The same element, so the same bits."""
    return A[np.uint64(i)]


@njit(cache=True, inline='always', error_model='numpy', fastmath=_FM)
def _seat_f(Y: np.ndarray, F: np.ndarray, l: int, b: int, a0: float, a1: float,
            a2: float) -> tuple[float, float, float]:
    """CBI position of the point with body-axis arm (a0, a1, a2) from body b's CG, from the frame
    rows F (scalar._seat_w)."""
    o = 12 * b
    e = 22 * b + 4
    return (Y[(o + L.X) * LANES + l] + F[(e + 0) * LANES + l] * a0 + F[(e + 3) * LANES + l] * a1 + F[(e + 6) * LANES + l] * a2,
            Y[(o + L.Y) * LANES + l] + F[(e + 1) * LANES + l] * a0 + F[(e + 4) * LANES + l] * a1 + F[(e + 7) * LANES + l] * a2,
            Y[(o + L.Z) * LANES + l] + F[(e + 2) * LANES + l] * a0 + F[(e + 5) * LANES + l] * a1 + F[(e + 8) * LANES + l] * a2)


@njit(cache=True, inline='always', error_model='numpy', fastmath=_FM)
def _curve_rows(C: np.ndarray, S: np.ndarray, o: int, nint: int) -> None:
    """Spring's tabulated force at the compressions in S row _S_G (scalar._curve_force_w) into S
    row _S_CV, every lane: the interval is gathered by selects, one lane loop per interval (the
    starts increase strictly, case.SpringSystem, so the last start at or below x is the interval
    the scalar kernel's search stops on), then its cubic by Horner's rule in the same order."""
    for l in range(LANES):
        c = (o + _CR_INTERVALS) * LANES + l
        S[(_S_CV + 1) * LANES + l] = _at(C, c)
        S[(_S_CV + 2) * LANES + l] = _at(C, c + LANES)
        S[(_S_CV + 3) * LANES + l] = _at(C, c + 2 * LANES)
        S[(_S_CV + 4) * LANES + l] = _at(C, c + 3 * LANES)
        S[(_S_CV + 5) * LANES + l] = _at(C, c + 4 * LANES)
    for i in range(1, nint):
        fi = float(i)
        r = o + _CR_INTERVALS + _NCC * i
        for l in range(LANES):
            take = (fi < _at(C, o * LANES + l)) & (S[_S_G * LANES + l] >= _at(C, r * LANES + l))
            S[(_S_CV + 1) * LANES + l] = _at(C, r * LANES + l) if take else S[(_S_CV + 1) * LANES + l]
            S[(_S_CV + 2) * LANES + l] = _at(C, (r + 1) * LANES + l) if take else S[(_S_CV + 2) * LANES + l]
            S[(_S_CV + 3) * LANES + l] = _at(C, (r + 2) * LANES + l) if take else S[(_S_CV + 3) * LANES + l]
            S[(_S_CV + 4) * LANES + l] = _at(C, (r + 3) * LANES + l) if take else S[(_S_CV + 4) * LANES + l]
            S[(_S_CV + 5) * LANES + l] = _at(C, (r + 4) * LANES + l) if take else S[(_S_CV + 5) * LANES + l]
    for l in range(LANES):
        dx = S[_S_G * LANES + l] - S[(_S_CV + 1) * LANES + l]
        S[_S_CV * LANES + l] = _at(C, (o + _CR_FSCALE) * LANES + l) * (
            ((S[(_S_CV + 2) * LANES + l] * dx + S[(_S_CV + 3) * LANES + l]) * dx + S[(_S_CV + 4) * LANES + l]) * dx
            + S[(_S_CV + 5) * LANES + l])


@njit(cache=True, inline='always', error_model='numpy', fastmath=_FM)
def _add_spring(Y: np.ndarray, S: np.ndarray, l: int, on: bool, fx: float, fy: float, fz: float, ex: float,
                ey: float, ez: float, gx: float, gy: float, gz: float) -> None:
    """Add one spring's CBI force (on the ongoing body) and its moments about both CGs to lane
    l's sums, as scalar._springs_contact_w: the force acts at (ex, ey, ez) on the ongoing body
    and at (gx, gy, gz) on the spent body (the same point for a plunger)."""
    px, py, pz = ex - Y[L.X * LANES + l], ey - Y[L.Y * LANES + l], ez - Y[L.Z * LANES + l]
    qx, qy, qz = gx - Y[(12 + L.X) * LANES + l], gy - Y[(12 + L.Y) * LANES + l], gz - Y[(12 + L.Z) * LANES + l]
    S[(_S_FC + 0) * LANES + l] += fx if on else 0.0
    S[(_S_FC + 1) * LANES + l] += fy if on else 0.0
    S[(_S_FC + 2) * LANES + l] += fz if on else 0.0
    S[(_S_N0 + 0) * LANES + l] += (py * fz - pz * fy) if on else 0.0
    S[(_S_N0 + 1) * LANES + l] += (pz * fx - px * fz) if on else 0.0
    S[(_S_N0 + 2) * LANES + l] += (px * fy - py * fx) if on else 0.0
    S[(_S_N1 + 0) * LANES + l] -= (qy * fz - qz * fy) if on else 0.0
    S[(_S_N1 + 1) * LANES + l] -= (qz * fx - qx * fz) if on else 0.0
    S[(_S_N1 + 2) * LANES + l] -= (qx * fy - qy * fx) if on else 0.0


@njit(cache=True, inline='always', error_model='numpy', fastmath=_FM)
def _springs_contact(Y: np.ndarray, C: np.ndarray, F: np.ndarray, S: np.ndarray, ns: int, cb: int,
                     tw: int) -> None:
    """The contact model (scalar._springs_contact_w): each engaged spring pushes its two seats
    apart along the line joining them with kappa (L_free - L), or its curve F(L_free - L); the
    CBI sums of every lane into S.  A spring engaged in no lane is skipped (it would add 0.0 to
    every sum); without curves in the group each spring is one lane loop."""
    nint = (tw - _CR_INTERVALS) // _NCC
    for j in range(ns):
        if not _engaged_anywhere(C, ns, j):
            continue
        ra = _CX_ARMS + 3 * j
        rb = _CX_ARMS + 3 * ns + 3 * j
        rl = _CX_ARMS + 7 * ns + j
        rk = _CX_ARMS + 6 * ns + j
        re = _CX_ARMS + 8 * ns + j
        if nint == 0:
            for l in range(LANES):
                ax, ay, az = _seat_f(Y, F, l, 0, _at(C, ra * LANES + l), _at(C, (ra + 1) * LANES + l), _at(C, (ra + 2) * LANES + l))
                bx, by, bz = _seat_f(Y, F, l, 1, _at(C, rb * LANES + l), _at(C, (rb + 1) * LANES + l), _at(C, (rb + 2) * LANES + l))
                dx, dy, dz = ax - bx, ay - by, az - bz
                ln = math.sqrt(dx * dx + dy * dy + dz * dz)
                f = _at(C, rk * LANES + l) * (_at(C, rl * LANES + l) - ln) / ln
                _add_spring(Y, S, l, _at(C, re * LANES + l) > 0.5, f * dx, f * dy, f * dz, ax, ay, az, bx, by, bz)
            continue
        for l in range(LANES):
            ax, ay, az = _seat_f(Y, F, l, 0, _at(C, ra * LANES + l), _at(C, (ra + 1) * LANES + l), _at(C, (ra + 2) * LANES + l))
            bx, by, bz = _seat_f(Y, F, l, 1, _at(C, rb * LANES + l), _at(C, (rb + 1) * LANES + l), _at(C, (rb + 2) * LANES + l))
            dx, dy, dz = ax - bx, ay - by, az - bz
            ln = math.sqrt(dx * dx + dy * dy + dz * dz)
            S[_S_G * LANES + l] = _at(C, rl * LANES + l) - ln
            g = _S_G + 1
            S[g * LANES + l], S[(g + 1) * LANES + l], S[(g + 2) * LANES + l] = ax, ay, az
            S[(g + 3) * LANES + l], S[(g + 4) * LANES + l], S[(g + 5) * LANES + l] = bx, by, bz
            S[(g + 6) * LANES + l] = ln
        o = cb + 1 + tw * j
        _curve_rows(C, S, o, nint)
        for l in range(LANES):
            g = _S_G + 1
            ax, ay, az = S[g * LANES + l], S[(g + 1) * LANES + l], S[(g + 2) * LANES + l]
            bx, by, bz = S[(g + 3) * LANES + l], S[(g + 4) * LANES + l], S[(g + 5) * LANES + l]
            ln = S[(g + 6) * LANES + l]
            dx, dy, dz = ax - bx, ay - by, az - bz
            f = _at(C, rk * LANES + l) * (_at(C, rl * LANES + l) - ln) / ln
            fc = S[_S_CV * LANES + l] / ln
            f = fc if _at(C, o * LANES + l) > 0.5 else f
            _add_spring(Y, S, l, _at(C, re * LANES + l) > 0.5, f * dx, f * dy, f * dz, ax, ay, az, bx, by, bz)


@njit(cache=True, inline='always', error_model='numpy', fastmath=_FM)
def _engaged_anywhere(C: np.ndarray, ns: int, j: int) -> bool:
    """Whether spring j is engaged in any lane of the group (a spring engaged nowhere is skipped:
    bit-neutral, it would add exactly 0.0)."""
    e = (_CX_ARMS + 8 * ns + j) * LANES
    anyon = False
    for l in range(LANES):
        anyon = anyon | (_at(C, e + l) > 0.5)
    return anyon


@njit(cache=True, inline='always', error_model='numpy', fastmath=_FM)
def _plunger_reach(Y: np.ndarray, T: np.ndarray, tb: int, ts: int, C: np.ndarray, l: int, ns: int, cb: int,
                   tw: int, j: int) -> tuple[float, float, float, float, float, float, float, bool]:
    """Plunger j of lane l (scalar._plunger_reach_w): its reach s along the housing axis u to the
    other body's pad plane, the housing seat B, u (CBI) and whether the housing is in the spent
    body; T holds T_CBI->body of body b at rows tb + ts b (the frame rows F, or TCB)."""
    o = cb + 1 + tw * j
    hs = _at(C, (o + _CR_HOUSING) * LANES + l) > 0.5  # layout.HOUSING_SPENT
    r0 = _CX_ARMS + 3 * j
    r1 = _CX_ARMS + 3 * ns + 3 * j
    e0 = tb
    e1 = tb + ts
    # both seats, then the housing's and the pad's by a select (the scalar kernel computes the two
    # it needs; the same expressions)
    s0x = (Y[L.X * LANES + l] + T[(e0 + 0) * LANES + l] * _at(C, r0 * LANES + l) + T[(e0 + 3) * LANES + l] * _at(C, (r0 + 1) * LANES + l)
           + T[(e0 + 6) * LANES + l] * _at(C, (r0 + 2) * LANES + l))
    s0y = (Y[L.Y * LANES + l] + T[(e0 + 1) * LANES + l] * _at(C, r0 * LANES + l) + T[(e0 + 4) * LANES + l] * _at(C, (r0 + 1) * LANES + l)
           + T[(e0 + 7) * LANES + l] * _at(C, (r0 + 2) * LANES + l))
    s0z = (Y[L.Z * LANES + l] + T[(e0 + 2) * LANES + l] * _at(C, r0 * LANES + l) + T[(e0 + 5) * LANES + l] * _at(C, (r0 + 1) * LANES + l)
           + T[(e0 + 8) * LANES + l] * _at(C, (r0 + 2) * LANES + l))
    s1x = (Y[(12 + L.X) * LANES + l] + T[(e1 + 0) * LANES + l] * _at(C, r1 * LANES + l)
           + T[(e1 + 3) * LANES + l] * _at(C, (r1 + 1) * LANES + l) + T[(e1 + 6) * LANES + l] * _at(C, (r1 + 2) * LANES + l))
    s1y = (Y[(12 + L.Y) * LANES + l] + T[(e1 + 1) * LANES + l] * _at(C, r1 * LANES + l)
           + T[(e1 + 4) * LANES + l] * _at(C, (r1 + 1) * LANES + l) + T[(e1 + 7) * LANES + l] * _at(C, (r1 + 2) * LANES + l))
    s1z = (Y[(12 + L.Z) * LANES + l] + T[(e1 + 2) * LANES + l] * _at(C, r1 * LANES + l)
           + T[(e1 + 5) * LANES + l] * _at(C, (r1 + 1) * LANES + l) + T[(e1 + 8) * LANES + l] * _at(C, (r1 + 2) * LANES + l))
    bx, by, bz = (s1x, s1y, s1z) if hs else (s0x, s0y, s0z)
    qx, qy, qz = (s0x, s0y, s0z) if hs else (s1x, s1y, s1z)
    # u: the housing body's roll axis (row 2 of its T_CBI->body), towards the other body
    k0x, k0y, k0z = T[(e0 + 6) * LANES + l], T[(e0 + 7) * LANES + l], T[(e0 + 8) * LANES + l]
    k1x, k1y, k1z = T[(e1 + 6) * LANES + l], T[(e1 + 7) * LANES + l], T[(e1 + 8) * LANES + l]
    sg = 1.0 if hs else -1.0
    ux, uy, uz = (sg * k1x, sg * k1y, sg * k1z) if hs else (sg * k0x, sg * k0y, sg * k0z)
    nx, ny, nz = (k0x, k0y, k0z) if hs else (k1x, k1y, k1z)
    s = (nx * (qx - bx) + ny * (qy - by) + nz * (qz - bz)) / (nx * ux + ny * uy + nz * uz)
    return s, bx, by, bz, ux, uy, uz, hs


@njit(cache=True, inline='always', error_model='numpy', fastmath=_FM)
def _springs_plunger(Y: np.ndarray, C: np.ndarray, F: np.ndarray, S: np.ndarray, ns: int, cb: int,
                     tw: int) -> None:
    """The guided-plunger model (scalar._springs_plunger_w): each engaged plunger pushes the other
    body's pad along its housing axis u with kappa c or its curve F(c), c = L_free - s, at the point
    C = B + s u; the housing body takes the opposite force on the same line; CBI sums into S.
    Skipping and fusing as ``_springs_contact``."""
    nint = (tw - _CR_INTERVALS) // _NCC
    for j in range(ns):
        if not _engaged_anywhere(C, ns, j):
            continue
        rl = _CX_ARMS + 7 * ns + j
        rk = _CX_ARMS + 6 * ns + j
        re = _CX_ARMS + 8 * ns + j
        if nint == 0:
            for l in range(LANES):
                s, bx, by, bz, ux, uy, uz, hs = _plunger_reach(Y, F, 4, 22, C, l, ns, cb, tw, j)
                f = _at(C, rk * LANES + l) * (_at(C, rl * LANES + l) - s)
                f = f if hs else -f  # a housing in the ongoing body is pushed back along u
                ex, ey, ez = bx + s * ux, by + s * uy, bz + s * uz  # the contact point on the pad
                _add_spring(Y, S, l, _at(C, re * LANES + l) > 0.5, f * ux, f * uy, f * uz, ex, ey, ez, ex, ey, ez)
            continue
        for l in range(LANES):
            s, bx, by, bz, ux, uy, uz, hs = _plunger_reach(Y, F, 4, 22, C, l, ns, cb, tw, j)
            S[_S_G * LANES + l] = _at(C, rl * LANES + l) - s
            g = _S_G + 1
            S[g * LANES + l], S[(g + 1) * LANES + l], S[(g + 2) * LANES + l] = bx, by, bz
            S[(g + 3) * LANES + l], S[(g + 4) * LANES + l], S[(g + 5) * LANES + l] = ux, uy, uz
            S[(g + 6) * LANES + l] = s
            S[(g + 7) * LANES + l] = 1.0 if hs else 0.0
        o = cb + 1 + tw * j
        _curve_rows(C, S, o, nint)
        for l in range(LANES):
            g = _S_G + 1
            bx, by, bz = S[g * LANES + l], S[(g + 1) * LANES + l], S[(g + 2) * LANES + l]
            ux, uy, uz = S[(g + 3) * LANES + l], S[(g + 4) * LANES + l], S[(g + 5) * LANES + l]
            s = S[(g + 6) * LANES + l]
            c = S[_S_G * LANES + l]
            f = _at(C, rk * LANES + l) * c
            f = S[_S_CV * LANES + l] if _at(C, o * LANES + l) > 0.5 else f
            f = f if S[(g + 7) * LANES + l] > 0.5 else -f
            ex, ey, ez = bx + s * ux, by + s * uy, bz + s * uz
            _add_spring(Y, S, l, _at(C, re * LANES + l) > 0.5, f * ux, f * uy, f * uz, ex, ey, ez, ex, ey, ez)


@njit(cache=True, inline='always', error_model='numpy', fastmath=_FM)
def _body_c(t: float, Y: np.ndarray, C: np.ndarray, K: np.ndarray, F: np.ndarray, S: np.ndarray, l: int,
            b: int) -> None:
    """Body b's equations (``_body_eqs``) with its frame from F and the springs' CBI sums from S
    turned into its axes (scalar._springs_contact_w's return block)."""
    fcx, fcy, fcz = S[_S_FC * LANES + l], S[(_S_FC + 1) * LANES + l], S[(_S_FC + 2) * LANES + l]
    f = 22 * b
    e = f + 4
    e00, e01, e02 = F[e * LANES + l], F[(e + 1) * LANES + l], F[(e + 2) * LANES + l]
    e10, e11, e12 = F[(e + 3) * LANES + l], F[(e + 4) * LANES + l], F[(e + 5) * LANES + l]
    e20, e21, e22 = F[(e + 6) * LANES + l], F[(e + 7) * LANES + l], F[(e + 8) * LANES + l]
    n = _S_N0 + 3 * b
    nx, ny, nz = S[n * LANES + l], S[(n + 1) * LANES + l], S[(n + 2) * LANES + l]
    sfx = e00 * fcx + e01 * fcy + e02 * fcz
    sfy = e10 * fcx + e11 * fcy + e12 * fcz
    sfz = e20 * fcx + e21 * fcy + e22 * fcz
    if b == 1:  # the spent body's force is the negation (exact) of the ongoing body's
        sfx, sfy, sfz = -sfx, -sfy, -sfz
    fr = (F[f * LANES + l], F[(f + 1) * LANES + l], F[(f + 2) * LANES + l], F[(f + 3) * LANES + l],
          e00, e01, e02, e10, e11, e12, e20, e21, e22,
          F[(f + 13) * LANES + l], F[(f + 14) * LANES + l], F[(f + 15) * LANES + l],
          F[(f + 16) * LANES + l], F[(f + 17) * LANES + l], F[(f + 18) * LANES + l],
          F[(f + 19) * LANES + l], F[(f + 20) * LANES + l], F[(f + 21) * LANES + l])
    _body_eqs(t, Y, C, K, l, b, fr, sfx, sfy, sfz, e00 * nx + e01 * ny + e02 * nz, e10 * nx + e11 * ny + e12 * nz,
              e20 * nx + e21 * ny + e22 * nz)


@njit(cache=True, error_model='numpy', fastmath=_FM)
def _rhs_c(model: int, tt: np.ndarray, Y: np.ndarray, C: np.ndarray, K: np.ndarray, F: np.ndarray,
           S: np.ndarray, ns: int, cb: int, tw: int) -> None:
    """dy/dt of every lane for a compression-driven spring model (``model``: 1 contact, 2
    plunger, the same for every lane of the group): both bodies' frames, the springs' CBI sums
    turned into each body's axes (T (r x f) = (T r) x (T f), as the scalar kernel), the bodies."""
    for b in range(2):
        for l in range(LANES):
            f = 22 * b
            (F[f * LANES + l], F[(f + 1) * LANES + l], F[(f + 2) * LANES + l], F[(f + 3) * LANES + l],
             F[(f + 4) * LANES + l], F[(f + 5) * LANES + l], F[(f + 6) * LANES + l], F[(f + 7) * LANES + l],
             F[(f + 8) * LANES + l], F[(f + 9) * LANES + l], F[(f + 10) * LANES + l], F[(f + 11) * LANES + l],
             F[(f + 12) * LANES + l], F[(f + 13) * LANES + l], F[(f + 14) * LANES + l], F[(f + 15) * LANES + l],
             F[(f + 16) * LANES + l], F[(f + 17) * LANES + l], F[(f + 18) * LANES + l], F[(f + 19) * LANES + l],
             F[(f + 20) * LANES + l], F[(f + 21) * LANES + l]) = _frame(Y, C, l, b)
    for i in range(9 * LANES):
        S[i] = 0.0
    if model == 2:
        _springs_plunger(Y, C, F, S, ns, cb, tw)
    else:
        _springs_contact(Y, C, F, S, ns, cb, tw)
    for l in range(LANES):
        _body_c(tt[l], Y, C, K, F, S, l, 0)
        _body_c(tt[l], Y, C, K, F, S, l, 1)


@njit(cache=True, inline='always', error_model='numpy', fastmath=_FM)
def _springs(t: float, Y: np.ndarray, C: np.ndarray, ph: np.ndarray, l: int) -> tuple[
        float, float, float, float, float, float, float, float, float, float, float, float]:
    """The spring forces and moments of lane l's model: the one place this kernel selects it.
    Only the models of LANE_SPRING_MODELS reach this kernel (``runs_on_lanes``)."""
    return _springs_paper(t, Y, C, ph, l)


@njit(cache=True, error_model='numpy', fastmath=_FM)
def _rhs(tt: np.ndarray, Y: np.ndarray, C: np.ndarray, ph: np.ndarray, K: np.ndarray) -> None:
    """dy/dt of every lane: Y, K (24, LANES); tt the lanes' times, ph 1 after release."""
    for l in range(LANES):
        t = tt[l]
        s0x, s0y, s0z, n0x, n0y, n0z, s1x, s1y, s1z, n1x, n1y, n1z = _springs(t, Y, C, ph, l)
        _body(t, Y, C, K, l, 0, s0x, s0y, s0z, n0x, n0y, n0z)
        _body(t, Y, C, K, l, 1, s1x, s1y, s1z, n1x, n1y, n1z)


@njit(cache=True, error_model='numpy', fastmath=_FM)
def _rk4(t: np.ndarray, h: np.ndarray, Y: np.ndarray, C: np.ndarray, ph: np.ndarray, K0: np.ndarray,
         K1: np.ndarray, K2: np.ndarray, K3: np.ndarray, YT: np.ndarray, YN: np.ndarray, tt: np.ndarray,
         H: np.ndarray) -> None:
    """One classical RK4 step of every lane, lane l by h[l] from t[l] (scalar._rk4_w, same
    operations in the same order).  H is scratch of the state's size: h of each element's lane,
    so that the stage updates are flat loops over the whole (24, LANES) block."""
    for i in range(24):
        for l in range(LANES):
            H[i * LANES + l] = h[l]
    for l in range(LANES):
        tt[l] = t[l]
    _rhs(tt, Y, C, ph, K0)
    for m in range(24 * LANES):
        YT[m] = Y[m] + (H[m] * 0.5) * K0[m]
    for l in range(LANES):
        tt[l] = t[l] + 0.5 * h[l]
    _rhs(tt, YT, C, ph, K1)
    for m in range(24 * LANES):
        YT[m] = Y[m] + (H[m] * 0.5) * K1[m]
    _rhs(tt, YT, C, ph, K2)
    for m in range(24 * LANES):
        YT[m] = Y[m] + H[m] * K2[m]
    for l in range(LANES):
        tt[l] = t[l] + h[l]
    _rhs(tt, YT, C, ph, K3)
    for m in range(24 * LANES):
        YN[m] = Y[m] + H[m] * (_B0 * K0[m] + _B1 * K1[m] + _B2 * K2[m] + _B3 * K3[m])


@njit(cache=True, error_model='numpy', fastmath=_FM)
def _rk4_c(model: int, t: np.ndarray, h: np.ndarray, Y: np.ndarray, C: np.ndarray, K0: np.ndarray,
           K1: np.ndarray, K2: np.ndarray, K3: np.ndarray, YT: np.ndarray, YN: np.ndarray, tt: np.ndarray,
           H: np.ndarray, F: np.ndarray, S: np.ndarray, ns: int, cb: int, tw: int) -> None:
    """_rk4 for a compression-driven model (``_rhs_c``).  The scalar kernel reuses k1 = f(t, y)
    across an event's trial steps; here it is recomputed from the same (t, y), the same bits."""
    for i in range(24):
        for l in range(LANES):
            H[i * LANES + l] = h[l]
    for l in range(LANES):
        tt[l] = t[l]
    _rhs_c(model, tt, Y, C, K0, F, S, ns, cb, tw)
    for m in range(24 * LANES):
        YT[m] = Y[m] + (H[m] * 0.5) * K0[m]
    for l in range(LANES):
        tt[l] = t[l] + 0.5 * h[l]
    _rhs_c(model, tt, YT, C, K1, F, S, ns, cb, tw)
    for m in range(24 * LANES):
        YT[m] = Y[m] + (H[m] * 0.5) * K1[m]
    _rhs_c(model, tt, YT, C, K2, F, S, ns, cb, tw)
    for m in range(24 * LANES):
        YT[m] = Y[m] + H[m] * K2[m]
    for l in range(LANES):
        tt[l] = t[l] + h[l]
    _rhs_c(model, tt, YT, C, K3, F, S, ns, cb, tw)
    for m in range(24 * LANES):
        YN[m] = Y[m] + H[m] * (_B0 * K0[m] + _B1 * K1[m] + _B2 * K2[m] + _B3 * K3[m])


# ----------------------------------------------------------------------------- after each step


@njit(cache=True, error_model='numpy', fastmath=_FM)
def _attitudes(Y: np.ndarray, C: np.ndarray, TCB: np.ndarray, CP: np.ndarray) -> None:
    """T_CBI->body of both bodies (TCB rows 9 b + 3 i + j) and cos psi (CP) of every lane."""
    for b in range(2):  # the lane loop innermost: it is the one that vectorises
        for l in range(LANES):
            o = 12 * b
            sp, cp = _sincos(Y[(o + L.PSI) * LANES + l])
            st, ct = _sincos(Y[(o + L.THETA) * LANES + l])
            sf, cf = _sincos(Y[(o + L.PHI) * LANES + l])
            a0, a1, a2, a3, a4, a5, a6, a7, a8 = _t_lpi_to_body(sp, cp, st, ct, sf, cf)
            e = 9 * b
            (TCB[(e + 0) * LANES + l], TCB[(e + 1) * LANES + l], TCB[(e + 2) * LANES + l],
             TCB[(e + 3) * LANES + l], TCB[(e + 4) * LANES + l], TCB[(e + 5) * LANES + l],
             TCB[(e + 6) * LANES + l], TCB[(e + 7) * LANES + l],
             TCB[(e + 8) * LANES + l]) = _t_cbi_to_body(a0, a1, a2, a3, a4, a5, a6, a7, a8, C, l)
            CP[b * LANES + l] = cp


@njit(cache=True, inline='always', error_model='numpy', fastmath=_FM)
def _seat(Y: np.ndarray, TCB: np.ndarray, l: int, b: int, a0: float, a1: float,
          a2: float) -> tuple[float, float, float]:
    """CBI position of the point with body-axis arm (a0, a1, a2) from body b's CG (scalar._seat_w)."""
    o = 12 * b
    e = 9 * b
    return (Y[(o + L.X) * LANES + l] + TCB[(e + 0) * LANES + l] * a0 + TCB[(e + 3) * LANES + l] * a1 + TCB[(e + 6) * LANES + l] * a2,
            Y[(o + L.Y) * LANES + l] + TCB[(e + 1) * LANES + l] * a0 + TCB[(e + 4) * LANES + l] * a1 + TCB[(e + 7) * LANES + l] * a2,
            Y[(o + L.Z) * LANES + l] + TCB[(e + 2) * LANES + l] * a0 + TCB[(e + 5) * LANES + l] * a1 + TCB[(e + 8) * LANES + l] * a2)


@njit(cache=True, error_model='numpy', fastmath=_FM)
def _pair_distances(Y: np.ndarray, TCB: np.ndarray, P: np.ndarray, npts: int, D: np.ndarray) -> None:
    """Distance of every critical pair k of every lane (P rows 6 k + 3 b + i: the arms)."""
    for k in range(npts):
        for l in range(LANES):
            r = 6 * k
            ax, ay, az = _seat(Y, TCB, l, 0, P[r * LANES + l], P[(r + 1) * LANES + l], P[(r + 2) * LANES + l])
            bx, by, bz = _seat(Y, TCB, l, 1, P[(r + 3) * LANES + l], P[(r + 4) * LANES + l], P[(r + 5) * LANES + l])
            D[k * LANES + l] = math.sqrt((ax - bx) ** 2 + (ay - by) ** 2 + (az - bz) ** 2)


@njit(cache=True, error_model='numpy', fastmath=_FM)
def _compressions(Y: np.ndarray, TCB: np.ndarray, C: np.ndarray, ns: int, G: np.ndarray) -> None:
    """L_free_j - L_j of every spring j of every lane (scalar._compressions_w), m."""
    for j in range(ns):
        ra = _CX_ARMS + 3 * j
        rb = _CX_ARMS + 3 * ns + 3 * j
        rl = _CX_ARMS + 7 * ns + j
        for l in range(LANES):
            ax, ay, az = _seat(Y, TCB, l, 0, _at(C, ra * LANES + l), _at(C, (ra + 1) * LANES + l), _at(C, (ra + 2) * LANES + l))
            bx, by, bz = _seat(Y, TCB, l, 1, _at(C, rb * LANES + l), _at(C, (rb + 1) * LANES + l), _at(C, (rb + 2) * LANES + l))
            G[j * LANES + l] = _at(C, rl * LANES + l) - math.sqrt((ax - bx) ** 2 + (ay - by) ** 2 + (az - bz) ** 2)


# ----------------------------------------------------------------------------- one group of cases


@njit(cache=True, error_model='numpy', fastmath=_FM)
def _compressions_c(model: int, Y: np.ndarray, TCB: np.ndarray, C: np.ndarray, ns: int, cb: int, tw: int,
                    G: np.ndarray) -> None:
    """L_free_j - L_j of every spring of every lane for the group's model (scalar._compressions_w:
    a plunger's L_j is its reach along the housing axis), m."""
    if model != 2:
        _compressions(Y, TCB, C, ns, G)
        return
    for j in range(ns):
        rl = _CX_ARMS + 7 * ns + j
        for l in range(LANES):
            G[j * LANES + l] = _at(C, rl * LANES + l) - _plunger_reach(Y, TCB, 0, 9, C, l, ns, cb, tw, j)[0]





@njit(cache=True, error_model='numpy', fastmath=_FM)
def _run_group(p, spr, pts, step, y0_out, y_rel, y_fin, t_out, status_out, pair_out, gap_out, flags_out,
               rec) -> None:
    """Integrate cases p[:n] (n <= LANES; the spare lanes repeat the last case and are discarded)
    as scalar_run._run_case does for the paper model, writing the same outputs.

    ``rec`` (steps, 44, LANES), or no rows: the record of every accepted step k (0-based) of lane l,
    rec[k, :, l] = (its end time before any snap to t_q or to the end, its length, the 24 states at
    its end, both bodies' T_CBI->body there as in TCB), for the envelope clearance pass
    (``lanes_clearance``); steps beyond its rows are not recorded."""
    n = p.shape[0]
    ns = spr.shape[1]
    npts = pts.shape[1]
    ncx = _n_cx(ns)
    # per-case set-up: the scalar kernel's own, one lane at a time
    pt_arms = np.empty((max(npts, 1), 2, 3))
    y = np.empty(24)
    cx = np.empty(ncx)

    C = np.empty(ncx * LANES)
    P = np.empty((6 * max(npts, 1)) * LANES)
    Y = np.empty(24 * LANES)
    YT = np.empty(24 * LANES)
    YN = np.empty(24 * LANES)
    H = np.empty(24 * LANES)
    K0 = np.empty(24 * LANES)
    K1 = np.empty(24 * LANES)
    K2 = np.empty(24 * LANES)
    K3 = np.empty(24 * LANES)
    TCB = np.empty(18 * LANES)
    CP = np.empty(2 * LANES)  # cos psi of both bodies, this state and the previous one
    CPP = np.empty(2 * LANES)
    D = np.empty((max(npts, 1)) * LANES)
    G = np.empty((max(ns, 1)) * LANES)
    t = np.zeros(LANES)
    h = np.empty(LANES)
    ht = np.empty(LANES)
    tt = np.empty(LANES)
    ph = np.zeros(LANES)
    tq = np.empty(LANES)
    tfin = np.empty(LANES)
    coast = np.empty(LANES)
    t_rel = np.full(LANES, np.nan)
    act = np.ones(LANES)
    released = np.zeros(LANES, dtype=np.bool_)
    was_released = np.zeros(LANES, dtype=np.bool_)
    just_released = np.zeros(LANES, dtype=np.bool_)
    status = np.zeros(LANES, dtype=np.int64)
    recontact = np.zeros(LANES, dtype=np.int64)
    nsteps = np.zeros(LANES, dtype=np.int64)
    pout = np.empty((LANES, max(npts, 1), 6))
    yrel = np.full((LANES, 24), np.nan)
    gaps = np.full((LANES, max(ns, 1)), np.nan)

    for l in range(LANES):
        src = min(l, n - 1)
        _case_constants(p[src], spr[src], pts[src], y, pt_arms, cx)
        for i in range(ncx):
            C[i * LANES + l] = cx[i]
        for i in range(24):
            Y[i * LANES + l] = y[i]
        for k in range(npts):
            for b in range(2):
                for i in range(3):
                    P[(6 * k + 3 * b + i) * LANES + l] = pt_arms[k, b, i]
        tq[l] = cx[_CX_SC + _SC_TQ]
        h[l] = step * tq[l]
        coast[l] = p[src, L.COAST_S]
        tfin[l] = tq[l] + coast[l]
        if l < n:
            for i in range(24):
                y0_out[l, i] = y[i]

    _attitudes(Y, C, TCB, CP)
    _pair_distances(Y, TCB, P, npts, D)
    for l in range(LANES):
        for k in range(npts):
            d = D[k * LANES + l]
            pout[l, k, 0] = d
            pout[l, k, 1] = np.nan
            pout[l, k, 2] = d
            pout[l, k, 3] = 0.0
            pout[l, k, 4] = np.nan
            pout[l, k, 5] = np.nan

    n_active = LANES
    while n_active > 0:
        for l in range(LANES):
            if act[l] > 0.5:
                hx = min(h[l], (tq[l] if not released[l] else tfin[l]) - t[l])
                ht[l] = hx if hx > 0.0 else h[l]
            else:
                ht[l] = 0.0
        _rk4(t, ht, Y, C, ph, K0, K1, K2, K3, YT, YN, tt, H)
        for i in range(24):
            for l in range(LANES):
                Y[i * LANES + l] = YN[i * LANES + l] if act[l] > 0.5 else Y[i * LANES + l]
        for i in range(2 * LANES):
            CPP[i] = CP[i]
        _attitudes(Y, C, TCB, CP)
        _pair_distances(Y, TCB, P, npts, D)
        need_g = False
        for l in range(LANES):
            was_released[l] = False
            just_released[l] = False
            if act[l] < 0.5:
                continue
            t[l] = t[l] + ht[l]
            nsteps[l] += 1
            st = L.STATUS_OK
            for i in range(24):
                if not math.isfinite(Y[i * LANES + l]):
                    st = L.STATUS_NONFINITE
            if st == L.STATUS_OK and (abs(CP[0 * LANES + l]) < 1e-9 or abs(CP[1 * LANES + l]) < 1e-9
                                      or CPP[l] * CP[l] <= 0.0 or CPP[LANES + l] * CP[LANES + l] <= 0.0):
                st = L.STATUS_GIMBAL  # at or across psi = +-90 deg (scalar_run._run_case)
            if st != L.STATUS_OK:
                status[l] = st
                act[l] = 0.0
                n_active -= 1
                continue
            if nsteps[l] <= rec.shape[0]:
                k = nsteps[l] - 1
                rec[k, 0, l] = t[l]
                rec[k, 1, l] = ht[l]
                for i in range(24):
                    rec[k, 2 + i, l] = Y[i * LANES + l]
                for i in range(18):
                    rec[k, 26 + i, l] = TCB[i * LANES + l]
            was_released[l] = released[l]
            need_g = need_g or released[l]
            for k in range(npts):
                d = D[k * LANES + l]
                if d < pout[l, k, 2]:
                    pout[l, k, 2] = d
                    pout[l, k, 3] = t[l]
                if released[l] and d < pout[l, k, 4]:
                    pout[l, k, 4] = d
                    pout[l, k, 5] = t[l]
            # t accumulates steps: within round-off of t_q is t_q (no sliver step after it)
            if not released[l] and t[l] >= tq[l] - 1e-6 * h[l]:
                t[l] = tq[l]
                released[l] = True
                just_released[l] = True
                need_g = True
                t_rel[l] = t[l]
                tfin[l] = t[l] + coast[l]
                ph[l] = 1.0
                for i in range(24):
                    yrel[l, i] = Y[i * LANES + l]
                for k in range(npts):
                    pout[l, k, 1] = D[k * LANES + l]
                    pout[l, k, 4] = D[k * LANES + l]
                    pout[l, k, 5] = t[l]
        if need_g:
            _compressions(Y, TCB, C, ns, G)
        for l in range(LANES):
            if act[l] < 0.5:
                continue
            if was_released[l]:
                for j in range(ns):
                    if spr[min(l, n - 1), j, L.S_ENABLED] > 0.5 and G[j * LANES + l] > _TOGGLE_TOL_M:
                        recontact[l] = 1
            if just_released[l]:
                for j in range(ns):
                    # L - L0 = (L_free - g) - (L_free - xi)
                    gaps[l, j] = spr[min(l, n - 1), j, L.S_XI] - G[j * LANES + l]
            if released[l] and t[l] >= tfin[l] - 1e-6 * h[l]:
                t[l] = tfin[l]
                act[l] = 0.0
                n_active -= 1

    for l in range(n):
        for i in range(24):
            y_fin[l, i] = Y[i * LANES + l]
            y_rel[l, i] = yrel[l, i]
        for j in range(ns):
            gap_out[l, j] = gaps[l, j]
        for k in range(npts):
            for i in range(6):
                pair_out[l, k, i] = pout[l, k, i]
        t_out[l, 0] = tq[l]
        t_out[l, 1] = t_rel[l]
        t_out[l, 2] = t[l]
        status_out[l, 0] = status[l]
        flags_out[l, 0] = recontact[l]
        flags_out[l, 1] = 0
        flags_out[l, 2] = nsteps[l]


@njit(cache=True, error_model='numpy', fastmath=_FM)
def _lane_copy(dst: np.ndarray, src: np.ndarray, rows: int, l: int) -> None:
    for i in range(rows):
        dst[i * LANES + l] = src[i * LANES + l]


@njit(cache=True, error_model='numpy', fastmath=_FM)
def _run_group_c(model, p, spr, pts, step, y0_out, y_rel, y_fin, t_out, status_out, pair_out, gap_out,
                 flags_out) -> None:
    """Integrate cases p[:n] (n <= LANES) of one compression-driven spring model (``model``: 1
    contact, 2 plunger) as scalar_run._run_case does, every spring's release and re-engagement
    located as an event: each lane runs its own copy of the scalar kernel's loop as a state
    machine, one RK4 evaluation per lane per round.  A lane without an event in its step accepts
    it; a lane whose step crosses an event spends its next rounds on the Illinois trial steps of
    that step (from the same start, as the scalar kernel) while the other lanes go on stepping,
    then accepts the located partial step.  Every decision and every operation is per lane, so a
    lane's result does not depend on the cases beside it."""
    n = p.shape[0]
    ns = spr.shape[1]
    npts = pts.shape[1]
    ncx = _n_cx(ns) + 1 + ns * (spr.shape[2] - L.S_CURVE_N)  # packing._n_cx_curves: with the curve block
    cb = _n_cx(ns)
    tw = spr.shape[2] - L.S_CURVE_N
    eng = _CX_ARMS + 8 * ns
    pt_arms = np.empty((max(npts, 1), 2, 3))
    y = np.empty(24)
    cx = np.empty(ncx)

    C = np.empty(ncx * LANES)
    P = np.empty((6 * max(npts, 1)) * LANES)
    Y = np.empty(24 * LANES)
    YT = np.empty(24 * LANES)
    YN = np.zeros(24 * LANES)
    H = np.empty(24 * LANES)
    K0 = np.empty(24 * LANES)
    K1 = np.empty(24 * LANES)
    K2 = np.empty(24 * LANES)
    K3 = np.empty(24 * LANES)
    F = np.empty(_F_ROWS * LANES)
    S = np.empty(_S_ROWS * LANES)
    TCB = np.empty(18 * LANES)  # of the accepted state Y
    CP = np.empty(2 * LANES)
    TCBN = np.empty(18 * LANES)  # of the step's result YN
    CPN = np.empty(2 * LANES)
    D = np.empty((max(npts, 1)) * LANES)
    GO = np.empty((max(ns, 1)) * LANES)  # compressions at Y
    GN = np.empty((max(ns, 1)) * LANES)  # at YN
    t = np.zeros(LANES)
    h = np.empty(LANES)
    ht = np.zeros(LANES)
    tt = np.empty(LANES)
    tq = np.empty(LANES)
    tmax = np.empty(LANES)
    tfin = np.full(LANES, np.inf)
    coast = np.empty(LANES)
    t_rel = np.full(LANES, np.nan)
    act = np.ones(LANES, dtype=np.bool_)
    accepted = np.zeros(LANES, dtype=np.bool_)
    released = np.zeros(LANES, dtype=np.bool_)
    status = np.zeros(LANES, dtype=np.int64)
    recontact = np.zeros(LANES, dtype=np.int64)
    nsteps = np.zeros(LANES, dtype=np.int64)
    nevents = np.zeros(LANES, dtype=np.int64)
    # the event search of each lane (scalar_run._run_case's locals)
    searching = np.zeros(LANES, dtype=np.bool_)
    it = np.zeros(LANES, dtype=np.int64)
    side = np.zeros(LANES, dtype=np.int64)
    a_h = np.zeros(LANES)
    b_h = np.zeros(LANES)
    fa = np.zeros(LANES)
    fb = np.zeros(LANES)
    hm = np.zeros(LANES)
    h_try = np.zeros(LANES)
    hdone = np.zeros(LANES)
    pout = np.empty((LANES, max(npts, 1), 6))
    yrel = np.full((LANES, 24), np.nan)
    gaps = np.full((LANES, max(ns, 1)), np.nan)
    enabled = np.empty((LANES, max(ns, 1)), dtype=np.bool_)
    max_events = 8 * ns + 64

    for l in range(LANES):
        src = min(l, n - 1)
        _case_constants(p[src], spr[src], pts[src], y, pt_arms, cx)
        for i in range(ncx):
            C[i * LANES + l] = cx[i]
        for i in range(24):
            Y[i * LANES + l] = y[i]
        for k in range(npts):
            for b in range(2):
                for i in range(3):
                    P[(6 * k + 3 * b + i) * LANES + l] = pt_arms[k, b, i]
        for j in range(ns):
            enabled[l, j] = not (spr[src, j, L.S_ENABLED] < 0.5)
        tq[l] = cx[_CX_SC + _SC_TQ]
        h[l] = step * tq[l]
        tmax[l] = _MAX_QUARTER_PERIODS * tq[l]
        coast[l] = p[src, L.COAST_S]
        if l < n:
            for i in range(24):
                y0_out[l, i] = y[i]

    _attitudes(Y, C, TCB, CP)
    _pair_distances(Y, TCB, P, npts, D)
    _compressions_c(model, Y, TCB, C, ns, cb, tw, GO)
    for l in range(LANES):
        for k in range(npts):
            d = D[k * LANES + l]
            pout[l, k, 0] = d
            pout[l, k, 1] = np.nan
            pout[l, k, 2] = d
            pout[l, k, 3] = 0.0
            pout[l, k, 4] = np.nan
            pout[l, k, 5] = np.nan

    n_active = LANES
    while n_active > 0:
        for l in range(LANES):
            if not act[l]:
                ht[l] = 0.0
            elif searching[l]:
                ht[l] = hm[l]
            else:
                hx = min(h[l], (tmax[l] if not released[l] else tfin[l]) - t[l])
                h_try[l] = hx if hx > 0.0 else h[l]
                ht[l] = h_try[l]
        _rk4_c(model, t, ht, Y, C, K0, K1, K2, K3, YT, YN, tt, H, F, S, ns, cb, tw)
        _attitudes(YN, C, TCBN, CPN)
        _compressions_c(model, YN, TCBN, C, ns, cb, tw, GN)
        for l in range(LANES):
            accepted[l] = False
            if not act[l]:
                continue
            located = False
            if not searching[l]:
                # phi(h) = min over crossing springs of s_j g_j(h): >= 0 at 0, < 0 at h_try
                phi_b = np.inf
                for j in range(ns):
                    if not enabled[l, j]:
                        continue
                    go, gn = GO[j * LANES + l], GN[j * LANES + l]
                    if C[(eng + j) * LANES + l] > 0.5 and gn < 0.0:
                        phi_b = min(phi_b, gn)
                    elif C[(eng + j) * LANES + l] < 0.5 and go <= 0.0 and gn > 0.0:
                        phi_b = min(phi_b, -gn)
                if not (phi_b < 0.0):
                    hdone[l] = h_try[l]
                    accepted[l] = True
                else:
                    nevents[l] += 1
                    f_a = np.inf
                    for j in range(ns):
                        if not enabled[l, j]:
                            continue
                        go, gn = GO[j * LANES + l], GN[j * LANES + l]
                        if C[(eng + j) * LANES + l] > 0.5 and gn < 0.0:
                            f_a = min(f_a, go)
                        elif C[(eng + j) * LANES + l] < 0.5 and go <= 0.0 and gn > 0.0:
                            f_a = min(f_a, -go)
                    a_h[l], fa[l] = 0.0, f_a
                    b_h[l], fb[l] = h_try[l], phi_b
                    side[l] = 0
                    if f_a <= _EVENT_TOL_M:
                        # at the step's start: the state is the start's (scalar: hm = 0)
                        hm[l] = 0.0
                        _lane_copy(YN, Y, 24, l)
                        _lane_copy(TCBN, TCB, 18, l)
                        _lane_copy(CPN, CP, 2, l)
                        _lane_copy(GN, GO, ns, l)
                        located = True
                    else:
                        searching[l] = True
                        it[l] = 0
            else:
                fm = np.inf
                for j in range(ns):
                    if not enabled[l, j]:
                        continue
                    go, gn = GO[j * LANES + l], GN[j * LANES + l]
                    if C[(eng + j) * LANES + l] > 0.5 and go >= 0.0:
                        fm = min(fm, gn)
                    elif C[(eng + j) * LANES + l] < 0.5 and go <= 0.0:
                        fm = min(fm, -gn)
                if abs(fm) <= _EVENT_TOL_M or (b_h[l] - a_h[l]) <= 1e-15 * tq[l]:
                    located = True
                    searching[l] = False
                elif fm > 0.0:
                    a_h[l], fa[l] = hm[l], fm
                    if side[l] == 1:
                        fb[l] *= 0.5
                    side[l] = 1
                else:
                    b_h[l], fb[l] = hm[l], fm
                    if side[l] == -1:
                        fa[l] *= 0.5
                    side[l] = -1
            if searching[l]:
                if it[l] >= 100:
                    status[l] = L.STATUS_EVENT
                    act[l] = False
                    n_active -= 1
                    continue
                # the next trial step of the Illinois regula falsi on the step length
                it[l] += 1
                x = (a_h[l] * fb[l] - b_h[l] * fa[l]) / (fb[l] - fa[l])
                hm[l] = x if (a_h[l] < x) & (x < b_h[l]) else 0.5 * (a_h[l] + b_h[l])
                continue
            if located:
                hdone[l] = hm[l]
                for j in range(ns):
                    if not enabled[l, j]:
                        continue
                    e = (eng + j) * LANES + l
                    if C[e] > 0.5 and GN[j * LANES + l] <= _TOGGLE_TOL_M:
                        C[e] = 0.0
                    elif C[e] < 0.5 and GN[j * LANES + l] >= -_TOGGLE_TOL_M and GO[j * LANES + l] <= 0.0:
                        C[e] = 1.0
                        if released[l]:
                            recontact[l] = 1
                if nevents[l] > max_events:
                    status[l] = L.STATUS_EVENT
                    act[l] = False
                    n_active -= 1
                    continue
                accepted[l] = True
            if accepted[l]:
                t[l] = t[l] + hdone[l]
                # a step across psi = +-90 deg (cos psi changing sign) integrated through eq (6)'s
                # singularity (scalar_run._run_case)
                crossed = CP[l] * CPN[l] <= 0.0 or CP[LANES + l] * CPN[LANES + l] <= 0.0
                _lane_copy(Y, YN, 24, l)
                _lane_copy(TCB, TCBN, 18, l)
                _lane_copy(CP, CPN, 2, l)
                _lane_copy(GO, GN, ns, l)
                nsteps[l] += 1
                st = L.STATUS_OK
                for i in range(24):
                    if not math.isfinite(Y[i * LANES + l]):
                        st = L.STATUS_NONFINITE
                if st == L.STATUS_OK and (abs(CP[l]) < 1e-9 or abs(CP[LANES + l]) < 1e-9 or crossed):
                    st = L.STATUS_GIMBAL
                if st != L.STATUS_OK:
                    status[l] = st
                    act[l] = False
                    accepted[l] = False
                    n_active -= 1
        _pair_distances(Y, TCB, P, npts, D)
        for l in range(LANES):
            if not accepted[l]:
                continue
            for k in range(npts):
                d = D[k * LANES + l]
                if d < pout[l, k, 2]:
                    pout[l, k, 2] = d
                    pout[l, k, 3] = t[l]
                if released[l] and d < pout[l, k, 4]:
                    pout[l, k, 4] = d
                    pout[l, k, 5] = t[l]
            if not released[l]:
                anyon = False
                for j in range(ns):
                    if C[(eng + j) * LANES + l] > 0.5:
                        anyon = True
                if not anyon:
                    released[l] = True
                    t_rel[l] = t[l]
                    tfin[l] = t[l] + coast[l]
                    for i in range(24):
                        yrel[l, i] = Y[i * LANES + l]
                    for k in range(npts):
                        pout[l, k, 1] = D[k * LANES + l]
                        pout[l, k, 4] = D[k * LANES + l]
                        pout[l, k, 5] = t[l]
                    for j in range(ns):
                        # L - L0 = (L_free - g) - (L_free - xi)
                        gaps[l, j] = spr[min(l, n - 1), j, L.S_XI] - GO[j * LANES + l]
                elif t[l] >= tmax[l]:
                    status[l] = L.STATUS_NO_RELEASE
                    act[l] = False
                    n_active -= 1
                    continue
            if released[l] and t[l] >= tfin[l] - 1e-6 * h[l]:
                t[l] = tfin[l]
                act[l] = False
                n_active -= 1

    for l in range(n):
        for i in range(24):
            y_fin[l, i] = Y[i * LANES + l]
            y_rel[l, i] = yrel[l, i]
        for j in range(ns):
            gap_out[l, j] = gaps[l, j]
        for k in range(npts):
            for i in range(6):
                pair_out[l, k, i] = pout[l, k, i]
        t_out[l, 0] = tq[l]
        t_out[l, 1] = t_rel[l]
        t_out[l, 2] = t[l]
        status_out[l, 0] = status[l]
        flags_out[l, 0] = recontact[l]
        flags_out[l, 1] = nevents[l]
        flags_out[l, 2] = nsteps[l]


@njit(cache=True, fastmath=False, error_model='numpy')
def _group(params, springs, points, step, y0, y_rel, y_fin, times, status, pairs, gaps, flags, a, b) -> None:
    """Cases [a, b) as one group, on the group loop of their spring model (one model per call:
    ``run_lanes`` checks)."""
    model = int(math.floor(params[a, L.SPRING_MODEL] + 0.5))
    if model == 0:
        _run_group(params[a:b], springs[a:b], points[a:b], step, y0[a:b], y_rel[a:b], y_fin[a:b], times[a:b],
                   status[a:b], pairs[a:b], gaps[a:b], flags[a:b], np.empty((0, 44, LANES)))
    else:
        _run_group_c(model, params[a:b], springs[a:b], points[a:b], step, y0[a:b], y_rel[a:b], y_fin[a:b],
                     times[a:b], status[a:b], pairs[a:b], gaps[a:b], flags[a:b])


@njit(cache=True, fastmath=False, error_model='numpy')
def _one_model(params) -> bool:
    m = math.floor(params[0, L.SPRING_MODEL] + 0.5) if params.shape[0] else 0.0
    for i in range(params.shape[0]):
        if math.floor(params[i, L.SPRING_MODEL] + 0.5) != m:
            return False
    return True


@njit(parallel=True, cache=True, fastmath=False, error_model='numpy')
def run_lanes(params, springs, points, step, y0, y_rel, y_fin, times, status, pairs, gaps, flags) -> None:
    """Integrate a batch of cases of one spring model of LANE_SPRING_MODELS (scalar_run._run_batch's
    arrays, no history); ``separation`` splits a mixed batch by model."""
    if not _one_model(params):
        raise ValueError("run_lanes: one spring model per call")
    n = params.shape[0]
    for g in prange((n + LANES - 1) // LANES):
        a = g * LANES
        _group(params, springs, points, step, y0, y_rel, y_fin, times, status, pairs, gaps, flags, a,
               min(n, a + LANES))


@njit(cache=True, fastmath=False, error_model='numpy')
def run_lanes_serial(params, springs, points, step, y0, y_rel, y_fin, times, status, pairs, gaps, flags) -> None:
    """run_lanes on the calling thread, for a batch of one group (a lone nominal case).  One group
    cannot be shared out, and a parallel region costs more than its launch: the OpenMP threads
    numba starts spin for milliseconds after it ends (measured: 4.6 ms of a second core's CPU
    per lone case, which a worker serving nominal runs then took from the API's processes).
    Each group is the same ``_group`` call on either path, so results are identical."""
    if not _one_model(params):
        raise ValueError("run_lanes: one spring model per call")
    n = params.shape[0]
    for g in range((n + LANES - 1) // LANES):
        a = g * LANES
        _group(params, springs, points, step, y0, y_rel, y_fin, times, status, pairs, gaps, flags, a,
               min(n, a + LANES))
