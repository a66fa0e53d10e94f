"""Envelope clearance (issue 15; docs/validation.md §10) for paper-model cases run on the lane kernel.

The dynamics of a group of LANES cases run on the lane kernel's paper-model loop
(``lanes._run_group``, Jeyakumar & Nageswara Rao 2006, eqs 4-20), which records each lane's
state and attitude (T_CBI->body) at the end of every accepted step (its ``rec`` buffer: in the
paper model no event is located, so the steps are the scalar kernel's own: h = step t_q, the
last stroke step ending at t_q, the coast cut at t_q + coast).  Then, lane by lane, ``_case_clearance`` walks the recorded
steps with the scalar kernel's clearance code (``scalar_run._clearance_start`` / ``_step`` /
``_finish``: the rate bound that skips evaluations while the bodies are far apart, the
distance ``geometry.envelope_distance_ws``, the Brent search between steps by RK4 sub-steps with
the scalar kernel's right-hand side from a recorded step start).  So the clearance logic exists
once, and an envelope case's clearance differs from the scalar kernel's only by the rounding-level
differences of the recorded states and attitudes (the lane kernel's sin/cos;
tests/engine/test_lanes_clearance.py requires 1e-12 of scale and equal shapes and evaluation
counts).

Each case's pass depends on its own lane only, so results do not depend on the batch, the group
or the thread.  The record of a group (steps x 44 x LANES floats, ~2 MB for a 1 s coast) is
allocated per group and read while it is still in the thread's cache.

Units inside: SI, radians.  Pure: arrays in, arrays out.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .. import layout as L
from .lanes import LANES, _run_group
from .packing import _AT_CB, _CX_SC, _N_ATT, _N_W, _SC_PHASE, _SC_TQ, _W_ATY, _W_Y, _case_constants, _n_cx_curves
from .scalar import _att
from .scalar_run import _CS_REGIME, N_CLEARANCE_STATE, _clearance_finish, _clearance_start, _clearance_step

#: Floats per recorded step: end time, step length, the 24 states, both bodies' T_CBI->body
#: (``lanes._run_group``).
REC_COLS = 44


@njit(cache=True, error_model='numpy', fastmath=False)
def _case_clearance(p, spr, pts, step, rec, l, nrec, ok, env_a, va, env_b, vb, ws_n, clr) -> None:
    """The clearance outputs (layout.C_*) of lane l's case from its nrec recorded steps, by the
    scalar kernel's loop (``scalar_run._run_case``) with the stepping replaced by the record: the
    same bookkeeping in the same order (the release at t_q is where the spring force stops and
    the search may not cross; ``ok``: the run ended normally, so the last step may be searched)."""
    ns = spr.shape[0]
    npts = pts.shape[0]
    w = np.empty(_N_W)
    cx = np.empty(_n_cx_curves(ns, spr.shape[1]))
    _case_constants(p, spr, pts, w[_W_Y:_W_Y + 24], np.empty((max(npts, 1), 2, 3)), cx)
    _att(w, _W_Y, _W_ATY, cx)
    tq = cx[_CX_SC + _SC_TQ]
    h = step * tq
    arms = np.empty((2, 3))
    rad = np.zeros(2)
    ra = np.empty((3, 3))
    rb = np.empty((3, 3))
    pa = np.empty(3)
    pb = np.empty(3)
    wit = np.empty((2, 3))
    ws = np.empty(ws_n)
    y_start = np.empty(24)
    y_km1 = np.empty(24)
    y_k = np.empty(24)
    save = np.empty(24 + 2 * _N_ATT)
    cs = np.zeros(N_CLEARANCE_STATE)
    for i in range(clr.shape[0]):
        clr[i] = np.nan
    _clearance_start(p, w, env_a, va, env_b, vb, arms, rad, ra, pa, rb, pb, wit, ws, clr, cs, y_km1, y_k)
    t = 0.0
    released = False
    for k in range(nrec):
        for i in range(24):
            y_start[i] = w[_W_Y + i]
        t_start = t
        t = rec[k, 0, l]
        for i in range(24):
            w[_W_Y + i] = rec[k, 2 + i, l]
        # the attitude the step bookkeeping reads (``_rate_bound_w``, ``_poses_w``): T_CBI->body,
        # the lane kernel's own (from its sin/cos); a search's sub-steps make their records by _att
        for b in range(2):
            for i in range(9):
                w[_W_ATY + _N_ATT * b + _AT_CB + i] = rec[k, 26 + 9 * b + i, l]
        _clearance_step(t_start, y_start, t, rec[k, 1, l], h, False, w, cx, env_a, va, env_b, vb, arms, rad, ra, pa,
                        rb, pb, wit, ws, clr, save, cs, y_km1, y_k)
        # t accumulates steps: within round-off of t_q is t_q (scalar_run._run_case, lanes._run_group)
        if not released and t >= tq - 1e-6 * h:
            t = tq
            released = True
            cs[_CS_REGIME] = t
            cx[_CX_SC + _SC_PHASE] = 1.0
    if ok:
        _clearance_finish(h, w, cx, env_a, va, env_b, vb, arms, ra, pa, rb, pb, wit, ws, clr, save, cs, y_km1, y_k)


@njit(cache=True, error_model='numpy', fastmath=False)
def _record_rows(params, springs, points, step, a, b) -> int:
    """Rows of the step record cases [a, b) need: the stroke's ceil(1 / step) steps (the last one
    cut at t_q) and the coast's ceil(coast / h) (the last one cut at its end), with a margin
    (``_group_env`` checks it)."""
    ns = springs.shape[1]
    y = np.empty(24)
    pt_arms = np.empty((max(points.shape[1], 1), 2, 3))
    cx = np.empty(_n_cx_curves(ns, springs.shape[2]))
    rows = 0
    for c in range(a, b):
        _case_constants(params[c], springs[c], points[c], y, pt_arms, cx)
        coast_steps = params[c, L.COAST_S] / (step * cx[_CX_SC + _SC_TQ])
        if math.isfinite(coast_steps) and coast_steps >= 0.0:  # else the case fails at its first step
            rows = max(rows, math.ceil(1.0 / step) + math.ceil(coast_steps) + 4)
    return rows


@njit(cache=True, error_model='numpy', fastmath=False)
def _group_env(params, springs, points, step, env_a, va, env_b, vb, ws_n, y0, y_rel, y_fin, times, status, pairs,
               gaps, flags, clr, a, b) -> None:
    """Cases [a, b) (paper model) as one lane group with their step record, then each case's
    clearance pass."""
    rec = np.empty((_record_rows(params, springs, points, step, a, b), REC_COLS, LANES))
    _run_group(params[a:b], springs[a:b], points[a:b], step, y0[a:b], y_rel[a:b], y_fin[a:b], times[a:b],
               status[a:b], pairs[a:b], gaps[a:b], flags[a:b], rec)
    for c in range(a, b):
        ok = status[c, 0] == L.STATUS_OK
        # the step that failed is counted in the steps but not recorded (nor measured: scalar_run)
        nrec = flags[c, 2] if ok else flags[c, 2] - 1
        if nrec > rec.shape[0]:
            raise ValueError("lanes_clearance: the step record is too short")
        _case_clearance(params[c], springs[c], points[c], step, rec, c - a, nrec, ok, env_a, va, env_b, vb, ws_n,
                        clr[c])


@njit(cache=True, error_model='numpy', fastmath=False)
def _paper_only(params) -> bool:
    for i in range(params.shape[0]):
        if math.floor(params[i, L.SPRING_MODEL] + 0.5) != L.SPRING_MODEL_PAPER:
            return False
    return True


@njit(parallel=True, cache=True, error_model='numpy', fastmath=False)
def run_lanes_env(params, springs, points, step, env_a, va, env_b, vb, ws_n, y0, y_rel, y_fin, times, status, pairs,
                  gaps, flags, clr) -> None:
    """``lanes.run_lanes`` plus the envelope clearance (``scalar_run._run_batch``'s ``clr``) for a
    batch of paper-model cases; the groups are handed out by prange."""
    if not _paper_only(params):
        raise ValueError("run_lanes_env: paper-model cases only")
    n = params.shape[0]
    for g in prange((n + LANES - 1) // LANES):
        a = g * LANES
        _group_env(params, springs, points, step, env_a, va, env_b, vb, ws_n, y0, y_rel, y_fin, times, status,
                   pairs, gaps, flags, clr, a, min(n, a + LANES))


@njit(cache=True, error_model='numpy', fastmath=False)
def run_lanes_env_serial(params, springs, points, step, env_a, va, env_b, vb, ws_n, y0, y_rel, y_fin, times, status,
                         pairs, gaps, flags, clr) -> None:
    """run_lanes_env on the calling thread (one group: ``lanes.run_lanes_serial``); the same
    ``_group_env`` calls, so the same results."""
    if not _paper_only(params):
        raise ValueError("run_lanes_env: paper-model cases only")
    n = params.shape[0]
    for g in range((n + LANES - 1) // LANES):
        a = g * LANES
        _group_env(params, springs, points, step, env_a, va, env_b, vb, ws_n, y0, y_rel, y_fin, times, status,
                   pairs, gaps, flags, clr, a, min(n, a + LANES))
