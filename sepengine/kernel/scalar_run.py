"""The scalar kernel's loop: one case from its initial state to the end of its coast, with the
contact model's spring releases and re-engagements located as events (Jeyakumar & Nageswara Rao
2006, Sec. 2.4; the step is a fraction of the spring quarter period t_q), and the batch entry
points ``separation.py`` calls.

The integration stops exactly at spring release (t_q for the paper model; the located instant
when the last spring reaches its free length for a compression-driven model, every model code
above ``layout.SPRING_MODEL_PAPER``), then coasts for the case's coast duration with the springs
off (contact springs re-engage on recontact).  An event is a sign change of a spring's compression
(``scalar._compressions_w``) within a step, located by Illinois regula falsi on the step length.

Units inside: SI, radians.  Pure: arrays in, arrays out.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .. import layout as L
from ..geometry import envelope_distance_ws
from .packing import (
    _AT_CB,
    _AT_CP,
    _CX_ARMS,
    _CX_SC,
    _EVENT_TOL_M,
    _MAX_QUARTER_PERIODS,
    _N_ATT,
    _N_W,
    _SC_MODEL,
    _SC_PHASE,
    _SC_TQ,
    _TOGGLE_TOL_M,
    _W_ATN,
    _W_ATY,
    _W_K,
    _W_Y,
    _W_YN,
    _case_constants,
    _n_cx_curves,
)
from .scalar import _att, _compressions_w, _pair_distance_w, _rhs_w, _rk4_w


@njit(cache=True, error_model='numpy', fastmath=False)
def _ok_w(w: np.ndarray) -> int:
    for i in range(24):
        if not math.isfinite(w[_W_Y + i]):
            return L.STATUS_NONFINITE
    if abs(w[_W_ATY + _AT_CP]) < 1e-9 or abs(w[_W_ATY + _N_ATT + _AT_CP]) < 1e-9:
        return L.STATUS_GIMBAL
    return L.STATUS_OK


@njit(cache=True, error_model='numpy', fastmath=False)
def _accept(w: np.ndarray) -> None:
    """y <- ynew with its attitude record."""
    for i in range(24):
        w[_W_Y + i] = w[_W_YN + i]
    for i in range(2 * _N_ATT):
        w[_W_ATY + i] = w[_W_ATN + i]



# ----------------------------------------------------------------------------- envelope clearance
#
# The distance between the two bodies' envelopes (issue 15) at a state: each body's shapes are
# rows about its reference point (``sepengine.envelopes``), placed at CG + T^T arm with the
# case's CG (arm = (-cg_x, -cg_y, cg_z), body axes) and the attitude record's T_CBI->body.
#
# Evaluations are skipped where they cannot find a new minimum: |d'(t)| is at most
# L = |v_a - v_b| + |w_a| R_a + |w_b| R_b (CG velocities in CBI, body rates, R the largest
# distance of an envelope point from its CG), so after an evaluation with d above the running
# minimum m the distance stays above m for (d - m) / L.  The budget d - m is spent step by step
# at CLEARANCE_RATE_MARGIN times the larger of L at the step's two ends.
#
# The minimum is refined between steps: when a sample is the running minimum and the next is not,
# Brent's search (golden section with parabolic steps) over [t_(k-1), t_(k+1)], started from the
# sample, evaluates the distance at states reached by one RK4 sub-step from the stored state at
# t_(k-1) or t_k (the same integrator, a shorter step: its local error is below that of the run's
# own steps), to CLEARANCE_TIME_TOL steps.  A sample at an end of its bracket (t = 0, the last
# step) is searched only if a probe just inside it is lower.  Near a smooth minimum d(t) ~ d_min + d'' dt^2 / 2, so
# a time within 1e-4 steps (a few 1e-7 s here) puts d within ~1e-13 m of the minimum of the
# integrated motion.  A bracket that
# straddles a change of the equations (spring release, a contact event) is searched only on its
# part after the change, or not at all (the sampled minimum stands).

#: Factor on the distance-rate bound L within one step (L changes by the bodies' accelerations
#: over a step: a fraction of a percent for the steps used; 1.25 is ample).
CLEARANCE_RATE_MARGIN = 1.25
#: Width, in steps, down to which the search narrows the time of the minimum.
CLEARANCE_TIME_TOL = 1e-4
_GOLD = 0.3819660112501051  # 2 - golden ratio


@njit(cache=True, error_model='numpy', fastmath=False)
def _poses_w(w, yo, ao, arms, ra, pa, rb, pb) -> None:
    """Both bodies' body -> CBI rotations and reference-point positions at the state w[yo:]."""
    for b in range(2):
        o = yo + 12 * b
        t0 = ao + _N_ATT * b + _AT_CB
        r = ra if b == 0 else rb
        pp = pa if b == 0 else pb
        for i in range(3):
            for j in range(3):
                r[i, j] = w[t0 + 3 * j + i]
        for i in range(3):
            pp[i] = w[o + L.X + i] + r[i, 0] * arms[b, 0] + r[i, 1] * arms[b, 1] + r[i, 2] * arms[b, 2]


@njit(cache=True, error_model='numpy', fastmath=False)
def _rate_bound_w(w, yo, ao, rad) -> float:
    """L of the module comment at the state w[yo:]: a bound on |d clearance / dt|, m/s."""
    dv0 = 0.0
    dv1 = 0.0
    dv2 = 0.0
    for b in range(2):
        o = yo + 12 * b
        t0 = ao + _N_ATT * b + _AT_CB
        sg = 1.0 if b == 0 else -1.0
        vx, vy, vz = w[o + L.VX], w[o + L.VY], w[o + L.VZ]
        dv0 += sg * (w[t0 + 0] * vx + w[t0 + 3] * vy + w[t0 + 6] * vz)
        dv1 += sg * (w[t0 + 1] * vx + w[t0 + 4] * vy + w[t0 + 7] * vz)
        dv2 += sg * (w[t0 + 2] * vx + w[t0 + 5] * vy + w[t0 + 8] * vz)
    out = math.sqrt(dv0 * dv0 + dv1 * dv1 + dv2 * dv2)
    for b in range(2):
        o = yo + 12 * b
        out += math.sqrt(w[o + L.R] ** 2 + w[o + L.Q] ** 2 + w[o + L.P] ** 2) * rad[b]
    return out


@njit(cache=True, error_model='numpy', fastmath=False)
def _clearance_at(w, yo, ao, arms, env_a, va, env_b, vb, ra, pa, rb, pb, wit, ws) -> tuple[float, int, int]:
    _poses_w(w, yo, ao, arms, ra, pa, rb, pb)
    return envelope_distance_ws(env_a, va, ra, pa, env_b, vb, rb, pb, wit, ws)



@njit(cache=True, error_model='numpy', fastmath=False)
def _clearance_keep(clr, d, t, ia, ib, wit, w, yo) -> None:
    """Record a new minimum (layout.C_*)."""
    clr[L.C_MIN] = d
    clr[L.C_TIME] = t
    clr[L.C_SHAPE_ONGOING] = ia
    clr[L.C_SHAPE_SPENT] = ib
    for i in range(3):
        clr[L.C_WITNESS_ONGOING + i] = wit[0, i]
        clr[L.C_WITNESS_SPENT + i] = wit[1, i]
    for i in range(24):
        clr[L.C_STATE + i] = w[yo + i]


@njit(cache=True, error_model='numpy', fastmath=False)
def _clearance_probe(tau, t_a, y_a, t_b, y_b, w, cx, arms, env_a, va, env_b, vb, ra, pa, rb, pb, wit, ws,
                     clr) -> float:
    """The clearance at time tau by one RK4 sub-step from (t_a, y_a) (tau <= t_b) or from
    (t_b, y_b); a new minimum is recorded.  Uses w's state slots (the caller restores them)."""
    t0 = t_a
    if tau > t_b:
        t0 = t_b
        for i in range(24):
            w[_W_Y + i] = y_b[i]
    else:
        for i in range(24):
            w[_W_Y + i] = y_a[i]
    _att(w, _W_Y, _W_ATY, cx)
    s = tau - t0
    yo, ao = _W_Y, _W_ATY
    if s > 0.0:
        _rk4_w(t0, s, w, cx, False)
        _att(w, _W_YN, _W_ATN, cx)
        yo, ao = _W_YN, _W_ATN
    clr[L.C_EVALS] += 1.0
    d, ia, ib = _clearance_at(w, yo, ao, arms, env_a, va, env_b, vb, ra, pa, rb, pb, wit, ws)
    if d < clr[L.C_MIN]:
        _clearance_keep(clr, d, tau, ia, ib, wit, w, yo)
    return d


@njit(cache=True, error_model='numpy', fastmath=False)
def _clearance_refine(lo, t_a, y_a, t_b, y_b, hi, x0, f0, h, w, cx, arms, env_a, va, env_b, vb, ra, pa, rb, pb, wit,
                      ws, clr, save) -> None:
    """Brent's minimisation (golden section with parabolic steps; Brent 1973, Numerical Recipes
    10.3) of the clearance over [lo, hi] from the sample x0 (value f0, the bracket's lowest) to
    CLEARANCE_TIME_TOL steps (module comment); w's state and attitude slots are saved in ``save``
    and restored."""
    n_at = 2 * _N_ATT
    for i in range(24):
        save[i] = w[_W_Y + i]
    for i in range(n_at):
        save[24 + i] = w[_W_ATY + i]
    a, b = lo, hi
    x = x0
    fx = f0
    wv, fw, v, fv = x, fx, x, fx
    d = 0.0
    e = 0.0
    tol1 = CLEARANCE_TIME_TOL * h
    if x == a or x == b:
        # the sample is an end of the bracket (t = 0, the last step, or the first step after a
        # change of the equations): the distance leaves it rising unless a probe just inside is
        # lower, and rising from both samples of one step it has no minimum between them
        u = x + tol1 if x == a else x - tol1
        fu = _clearance_probe(u, t_a, y_a, t_b, y_b, w, cx, arms, env_a, va, env_b, vb, ra, pa, rb, pb, wit, ws, clr)
        if fu >= fx:
            b = a  # done: skip the search
    for _ in range(60 if b > a else 0):
        xm = 0.5 * (a + b)
        tol2 = 2.0 * tol1
        if abs(x - xm) <= tol2 - 0.5 * (b - a):
            break
        golden = True
        if abs(e) > tol1:  # a parabola through x, w, v
            r = (x - wv) * (fx - fv)
            q = (x - v) * (fx - fw)
            p_ = (x - v) * q - (x - wv) * r
            q = 2.0 * (q - r)
            if q > 0.0:
                p_ = -p_
            q = abs(q)
            e_old = e
            if not (abs(p_) >= abs(0.5 * q * e_old) or p_ <= q * (a - x) or p_ >= q * (b - x)):
                e = d
                d = p_ / q
                u = x + d
                if u - a < tol2 or b - u < tol2:
                    d = tol1 if xm >= x else -tol1
                golden = False
        if golden:
            e = (a - x) if x >= xm else (b - x)
            d = _GOLD * e
        u = x + d if abs(d) >= tol1 else x + (tol1 if d >= 0.0 else -tol1)
        fu = _clearance_probe(u, t_a, y_a, t_b, y_b, w, cx, arms, env_a, va, env_b, vb, ra, pa, rb, pb, wit, ws, clr)
        if fu <= fx:
            if u >= x:
                a = x
            else:
                b = x
            v, fv = wv, fw
            wv, fw = x, fx
            x, fx = u, fu
        else:
            if u < x:
                a = u
            else:
                b = u
            if fu <= fw or wv == x:
                v, fv = wv, fw
                wv, fw = u, fu
            elif fu <= fv or v == x or v == wv:
                v, fv = u, fu
    for i in range(24):
        w[_W_Y + i] = save[i]
    for i in range(n_at):
        w[_W_ATY + i] = save[24 + i]


# The clearance bookkeeping of one case between steps, in ``cs`` (so that the lane kernel's
# clearance pass, ``lanes_clearance``, runs this same code on its recorded steps):
_CS_CAND, _CS_SLACK, _CS_RATE, _CS_TKM1, _CS_TK, _CS_REGIME = 0, 1, 2, 3, 4, 5
#: Floats of ``cs``; then the states at t_(k-1) and t_k around the running minimum's sample k.
N_CLEARANCE_STATE = 6


@njit(cache=True, error_model='numpy', fastmath=False)
def _clearance_start(p, w, env_a, va, env_b, vb, arms, rad, ra, pa, rb, pb, wit, ws, clr, cs, y_km1, y_k) -> None:
    """The arms and envelope radii of both bodies, and the clearance at the initial state w[_W_Y:]
    (its attitude record in w[_W_ATY:]): the section above ``_run_case``."""
    for b in range(2):
        o = L.BODY0 + b * L.N_BODY_PARAMS
        arms[b, 0] = -p[o + L.B_CGX]
        arms[b, 1] = -p[o + L.B_CGY]
        arms[b, 2] = p[o + L.B_CGZ]
        rows = env_a if b == 0 else env_b
        for k in range(rows.shape[0]):
            ox = rows[k, 1] + arms[b, 0]
            oy = rows[k, 2] + arms[b, 1]
            oz = rows[k, 3] + arms[b, 2]
            rad[b] = max(rad[b], math.sqrt(ox * ox + oy * oy + oz * oz) + rows[k, 17])
    d, ia, ib = _clearance_at(w, _W_Y, _W_ATY, arms, env_a, va, env_b, vb, ra, pa, rb, pb, wit, ws)
    clr[L.C_EVALS] = 1.0
    clr[L.C_INITIAL] = d
    _clearance_keep(clr, d, 0.0, ia, ib, wit, w, _W_Y)
    for i in range(24):
        y_km1[i] = w[_W_Y + i]
        y_k[i] = w[_W_Y + i]
    cs[_CS_CAND] = 1.0
    cs[_CS_RATE] = _rate_bound_w(w, _W_Y, _W_ATY, rad)


@njit(cache=True, error_model='numpy', fastmath=False)
def _clearance_step(t_start, y_start, t, h_done, h, every, w, cx, env_a, va, env_b, vb, arms, rad, ra, pa, rb, pb,
                    wit, ws, clr, save, cs, y_km1, y_k) -> float:
    """After the step (t_start, y_start) -> (t, w[_W_Y:]) (its attitude record in w[_W_ATY:]): the
    rate bound, and the clearance unless it cannot be a new minimum (``every``: always), with the
    search of the bracket around a sample that stopped being the running minimum.  Returns the
    clearance evaluated, NaN if skipped."""
    clr_now = np.nan
    rate = _rate_bound_w(w, _W_Y, _W_ATY, rad)
    cs[_CS_SLACK] -= CLEARANCE_RATE_MARGIN * max(rate, cs[_CS_RATE]) * h_done
    cs[_CS_RATE] = rate
    if cs[_CS_SLACK] <= 0.0 or cs[_CS_CAND] > 0.5 or every:
        clr[L.C_EVALS] += 1.0
        d, ia, ib = _clearance_at(w, _W_Y, _W_ATY, arms, env_a, va, env_b, vb, ra, pa, rb, pb, wit, ws)
        clr_now = d
        if d < clr[L.C_MIN]:
            _clearance_keep(clr, d, t, ia, ib, wit, w, _W_Y)
            for i in range(24):
                y_km1[i] = y_start[i]
                y_k[i] = w[_W_Y + i]
            cs[_CS_TKM1] = t_start
            cs[_CS_TK] = t
            cs[_CS_CAND] = 1.0
        elif cs[_CS_CAND] > 0.5:
            # sample k is a minimum of the samples: search [t_(k-1), t_(k+1)]
            cs[_CS_CAND] = 0.0
            fk = clr[L.C_MIN]
            t_km1 = cs[_CS_TKM1]
            t_k = cs[_CS_TK]
            if cs[_CS_REGIME] <= t_km1:
                _clearance_refine(t_km1, t_km1, y_km1, t_k, y_k, t, t_k, fk, h, w, cx, arms, env_a, va, env_b,
                                  vb, ra, pa, rb, pb, wit, ws, clr, save)
            elif cs[_CS_REGIME] <= t_k:
                _clearance_refine(t_k, t_k, y_k, t_k, y_k, t, t_k, fk, h, w, cx, arms, env_a, va, env_b, vb,
                                  ra, pa, rb, pb, wit, ws, clr, save)
        cs[_CS_SLACK] = d - clr[L.C_MIN]
    return clr_now


@njit(cache=True, error_model='numpy', fastmath=False)
def _clearance_finish(h, w, cx, env_a, va, env_b, vb, arms, ra, pa, rb, pb, wit, ws, clr, save, cs, y_km1,
                      y_k) -> None:
    """At the end of a run that ended normally: the search of the last step when the running
    minimum is its last sample."""
    t_km1 = cs[_CS_TKM1]
    t_k = cs[_CS_TK]
    if cs[_CS_CAND] > 0.5 and t_k > 0.0 and cs[_CS_REGIME] <= t_km1:
        _clearance_refine(t_km1, t_km1, y_km1, t_k, y_k, t_k, t_k, clr[L.C_MIN], h, w, cx, arms, env_a, va, env_b,
                          vb, ra, pa, rb, pb, wit, ws, clr, save)


@njit(cache=True, error_model='numpy', fastmath=False)
def _run_case(p, spr, pts, env_a, va, env_b, vb, ws_n, step, output_every, y0_out, y_rel, y_fin, t_out, status_out,
              pair_out, gap_out, flags_out, hist, hist_n, clr, hist_clr) -> None:
    ns = spr.shape[0]
    npts = pts.shape[0]
    pt_arms = np.empty((max(npts, 1), 2, 3))
    g_old = np.empty(ns)
    g_new = np.empty(ns)
    w = np.empty(_N_W)
    y = w[_W_Y:_W_Y + 24]  # views for the bookkeeping outside the step
    ynew = w[_W_YN:_W_YN + 24]
    cx = np.empty(_n_cx_curves(ns, spr.shape[1]))
    _case_constants(p, spr, pts, y, pt_arms, cx)
    eng = _CX_ARMS + 8 * ns  # engaged flags live in cx
    contact = cx[_CX_SC + _SC_MODEL] > 0.5
    tq = cx[_CX_SC + _SC_TQ]
    h = step * tq
    coast = p[L.COAST_S]
    for i in range(24):
        y0_out[i] = y[i]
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
    # envelope clearance (the section above _run_case)
    has_env = env_a.shape[0] > 0 and env_b.shape[0] > 0
    arms = np.empty((2, 3))
    rad = np.zeros(2)
    ra = np.empty((3, 3))
    rb = np.empty((3, 3))
    pa = np.empty(3)
    pb = np.empty(3)
    wit = np.empty((2, 3))
    ws = np.empty(ws_n)  # geometry.workspace_size of the two envelopes
    y_start = np.empty(24)  # the state at the start of the step being taken
    y_km1 = np.empty(24)  # the states at t_(k-1) and t_k around the running minimum's sample k
    y_k = np.empty(24)
    save = np.empty(24 + 2 * _N_ATT)
    # cand (the last evaluated sample is the running minimum: a bracket may follow), slack, the
    # rate bound at the last step, t_(k-1), t_k, and when the equations last changed (release, a
    # contact event): _CS_*
    cs = np.zeros(N_CLEARANCE_STATE)
    for i in range(clr.shape[0]):
        clr[i] = np.nan
    if has_env:
        _clearance_start(p, w, env_a, va, env_b, vb, arms, rad, ra, pa, rb, pb, wit, ws, clr, cs, y_km1, y_k)
    if hist_clr.shape[0] > 0:
        hist_clr[0] = clr[L.C_MIN]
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
        for i in range(24):
            hist[0, 1 + i] = y[i]
        nh = 1
    _compressions_w(w, _W_Y, _W_ATY, cx, g_old)
    while True:
        if not released:
            h_try = min(h, (tq if not contact else t_max) - t)
        else:
            h_try = min(h, t_final - t)
        if h_try <= 0.0:
            h_try = h
        if has_env:
            for i in range(24):
                y_start[i] = y[i]
        t_start = t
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
                    for i in range(24):
                        ynew[i] = y[i]
                    for i in range(2 * _N_ATT):
                        w[_W_ATN + i] = w[_W_ATY + i]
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
        if event:
            cs[_CS_REGIME] = t
        # the Euler kinematics (eq 6) are singular at psi = +-90 deg: a step across it (cos psi
        # changing sign) integrated through the singularity, and its result is not to be trusted
        crossed = (w[_W_ATY + _AT_CP] * w[_W_ATN + _AT_CP] <= 0.0
                   or w[_W_ATY + _N_ATT + _AT_CP] * w[_W_ATN + _N_ATT + _AT_CP] <= 0.0)
        _accept(w)
        if need_g:
            for j in range(ns):
                g_old[j] = g_new[j]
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
        clr_now = np.nan
        if has_env:
            clr_now = _clearance_step(t_start, y_start, t, h_done, h, cap > 0, w, cx, env_a, va, env_b, vb, arms, rad,
                                      ra, pa, rb, pb, wit, ws, clr, save, cs, y_km1, y_k)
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
                cs[_CS_REGIME] = t
                t_final = t + coast
                cx[_CX_SC + _SC_PHASE] = 1.0
                for i in range(24):
                    y_rel[i] = y[i]
                for kk in range(npts):
                    d = _pair_distance_w(w, _W_Y, _W_ATY, pt_arms, kk)
                    pair_out[kk, 1] = d
                    pair_out[kk, 4] = d
                    pair_out[kk, 5] = t
                if not need_g:
                    _compressions_w(w, _W_Y, _W_ATY, cx, g_new)
                    for j in range(ns):
                        g_old[j] = g_new[j]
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
            for i in range(24):
                hist[nh, 1 + i] = y[i]
            if hist_clr.shape[0] > 0:
                hist_clr[nh] = clr_now
            nh += 1
        if done:
            break
    if has_env and status == L.STATUS_OK:
        _clearance_finish(h, w, cx, env_a, va, env_b, vb, arms, ra, pa, rb, pb, wit, ws, clr, save, cs, y_km1, y_k)
    for i in range(24):
        y_fin[i] = y[i]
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


@njit(parallel=True, cache=True, fastmath=False, error_model='numpy')
def _run_batch(params, springs, points, env_a, va, env_b, vb, ws_n, step, output_every, y0, y_rel, y_fin, times, status,
               pairs, gaps, flags, hist, hist_n, clr, hist_clr) -> None:
    n = params.shape[0]
    for i in prange(n):
        _run_case(params[i], springs[i], points[i], env_a, va, env_b, vb, ws_n, step, output_every, y0[i], y_rel[i],
                  y_fin[i], times[i], status[i], pairs[i], gaps[i], flags[i], hist[i], hist_n[i], clr[i], hist_clr[i])


@njit(cache=True, fastmath=False, error_model='numpy')
def _run_batch_serial(params, springs, points, env_a, va, env_b, vb, ws_n, step, output_every, y0, y_rel, y_fin, times,
                      status, pairs, gaps, flags, hist, hist_n, clr, hist_clr) -> None:
    """_run_batch on the calling thread: for a handful of cases, waking the worker threads costs
    more than it saves (on a busy machine, milliseconds per call)."""
    for i in range(params.shape[0]):
        _run_case(params[i], springs[i], points[i], env_a, va, env_b, vb, ws_n, step, output_every, y0[i], y_rel[i],
                  y_fin[i], times[i], status[i], pairs[i], gaps[i], flags[i], hist[i], hist_n[i], clr[i], hist_clr[i])



@njit(cache=True, fastmath=False, error_model='numpy')
def _rhs_batch(t, y, params, springs, out) -> None:
    """separation.rhs: the right-hand side of a batch of states at one time (contact springs all
    engaged)."""
    ns = springs.shape[1]
    for i in range(y.shape[0]):
        y0 = np.empty(24)
        cx = np.empty(_n_cx_curves(ns, springs.shape[2]))
        _case_constants(params[i], springs[i], np.empty((0, 6)), y0, np.empty((1, 2, 3)), cx)
        w = np.empty(_N_W)
        for k in range(24):
            w[_W_Y + k] = y[i, k]
        _att(w, _W_Y, _W_ATY, cx)
        _rhs_w(t, w, _W_Y, _W_ATY, _W_K, cx)
        for k in range(24):
            out[i, k] = w[_W_K + k]
