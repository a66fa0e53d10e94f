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
from .packing import (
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
            nh += 1
        if done:
            break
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



@njit(cache=True)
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
