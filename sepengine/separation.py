"""Separation dynamics of two rigid bodies pushed apart by springs (Jeyakumar & Nageswara Rao 2006,
Sec. 2.4, eqs 16-20), integrated for a batch of cases in one compiled call: the public driver of
the kernels of ``sepengine.kernel``.

One case is 24 states (layout.py): the 12 dof of the ongoing body then of the spent body.  Forces
and moments per body (eqs 16-17): gravity (eqs 7-8, 11-12) plus its gradient moment (eq 13), and
the springs (eqs 14-15, `springs.py`).  Each body obeys eqs (4)-(6) (`rigidbody.py`).  Time is
advanced with the fixed-step RK4 tableau of `integrator.py`, the step a fraction of the spring
quarter period t_q.  The integration stops exactly at spring release (t_q for the paper model; the
located instant when the last spring reaches its free length for the contact model), then coasts
for the case's coast duration with the springs off (contact springs re-engage on recontact).

This module checks the inputs, cuts a batch into chunks and sends each case to one of the two
kernels (``KERNELS``): the scalar kernel (``kernel/scalar.py``, ``kernel/scalar_run.py``) or the
lane kernel (``kernel/lanes.py``).  Units inside: SI, radians.  The kernels are pure: arrays in,
arrays out.  The hot path is organised for speed (``kernel/packing.py`` above the layouts,
docs/performance.md); its agreement with the straightforward original kernel is tested in
tests/perf_equivalence.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from . import layout as L
from .kernel import lanes, lanes_clearance
from .kernel.scalar_run import _rhs_batch, _run_batch, _run_batch_serial


@dataclass
class BatchResult:
    """Raw kernel output for a batch of B cases (SI units, radians).

    ``pairs[:, k]`` = (initial, at release, minimum, time of minimum, minimum from release on, its
    time) distance of critical pair k;
    ``seat_opening_m`` = increase of each spring's seat distance at release; ``flags`` =
    (recontact, events located, steps taken); ``clearance`` (B, layout.N_CLEARANCE) = the minimum
    distance between the bodies' envelopes, its time, shapes, witness points and state (None
    without envelopes), ``history_clearance`` that distance on each history row."""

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
    clearance: np.ndarray | None = None
    history_clearance: np.ndarray | None = None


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


#: The spring rows' width before the curve and housing columns (layout.S_CURVE_N on).
_LEGACY_SPRING_COLUMNS = 7


def _spring_columns(springs: np.ndarray) -> np.ndarray:
    """``springs`` with the columns of today's layout: rows of the 7-column layout written before the
    force curves and plungers (stored arrays, tests/perf_equivalence/reference.npz) get linear
    springs (no curve, factor 1) with housings in the spent body, which is what they meant."""
    springs = np.asarray(springs)
    if springs.ndim != 3 or springs.shape[2] != _LEGACY_SPRING_COLUMNS:
        return springs
    out = np.zeros(springs.shape[:2] + (L.N_SPRING,))
    out[:, :, :_LEGACY_SPRING_COLUMNS] = springs
    out[:, :, L.S_FSCALE] = 1.0
    out[:, :, L.S_HOUSING] = L.HOUSING_SPENT
    return out


def _checked(params: np.ndarray, springs: np.ndarray, points: np.ndarray, step: float):
    params, springs, points = np.asarray(params), _spring_columns(springs), np.asarray(points)
    if params.ndim != 2 or params.shape[1] != L.N_PARAMS:
        raise ValueError(f"params must have shape (B, {L.N_PARAMS})")
    nb = params.shape[0]
    if (springs.ndim != 3 or springs.shape[0] != nb or springs.shape[2] < L.N_SPRING
            or (springs.shape[2] - L.N_SPRING) % L.N_CURVE_COLS):
        raise ValueError(f"springs must have shape (B, n, {L.N_SPRING} + {L.N_CURVE_COLS} k)")
    if points.ndim != 3 or points.shape[0] != nb or points.shape[2] != 6:
        raise ValueError("points must have shape (B, m, 6)")
    if not (0.0 < step <= 0.5):
        raise ValueError("step must be in (0, 0.5] quarter periods")
    return params, springs, points


_NO_ROWS = np.zeros((0, 20))
_NO_VERTS = np.zeros((0, 3))


def _envelope_args(envelopes) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """The kernel's envelope arrays and distance workspace size (``envelopes.EnvelopeArrays`` or
    None: no envelopes)."""
    if envelopes is None:
        return _NO_ROWS, _NO_VERTS, _NO_ROWS, _NO_VERTS, 0
    from .geometry import workspace_size

    c = np.ascontiguousarray
    return (c(envelopes.rows_ongoing, np.float64), c(envelopes.verts_ongoing, np.float64),
            c(envelopes.rows_spent, np.float64), c(envelopes.verts_spent, np.float64),
            int(workspace_size(envelopes.rows_ongoing.shape[0], envelopes.rows_spent.shape[0])))


#: Which kernel runs a case: "auto" sends every case of a call without time histories that the lane
#: kernel models (``kernel.lanes.runs_on_lanes``: the paper, contact and plunger models, not pad
#: friction) to the lane kernel, whatever the batch size, so that a case's result never depends on
#: how many cases share its call (a lone case pays for a group of padding lanes); the others and
#: calls with histories run on the scalar kernel.  With envelopes, only the paper model's cases go
#: to the lanes (``kernel.lanes_clearance``: the lane kernel records its steps and the scalar
#: kernel's clearance code measures them); contact and plunger cases with envelopes stay on the
#: scalar kernel, whose loop measures the clearance as it steps (their events cut the steps).
#: "scalar" forces the scalar kernel; "lanes" is "auto" (tests, benchmarks).
KERNELS = ("auto", "scalar", "lanes")


def _on_lanes(p, s, q, step, outs) -> None:
    """The lane kernel on cases it runs, one spring model per call (a group's lanes share their
    model's loop; each case's result is the same whichever cases share its group)."""
    codes = np.floor(p[:, L.SPRING_MODEL] + 0.5)
    models = np.unique(codes)
    if models.size == 1:
        _on_lanes_one_model(p, s, q, step, outs)
        return
    for m in models:
        idx = np.flatnonzero(codes == m)
        sub = tuple(np.empty((idx.size,) + o.shape[1:], dtype=o.dtype) for o in outs)
        _on_lanes_one_model(p[idx], s[idx], q[idx], step, sub)
        for o, r in zip(outs, sub):
            o[idx] = r


def _on_lanes_one_model(p, s, q, step, outs) -> None:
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


def _on_lanes_env(p, s, q, step, env, outs, clr) -> None:
    """lanes_clearance.run_lanes_env on paper-model cases with envelopes, the groups handed out as
    in ``_on_lanes_one_model``."""
    args: tuple = (p, s, q, float(step), *env, *outs, clr)
    if p.shape[0] <= lanes.LANES:
        lanes_clearance.run_lanes_env_serial(*args)
        return
    numba.set_parallel_chunksize(1)
    try:
        lanes_clearance.run_lanes_env(*args)
    finally:
        numba.set_parallel_chunksize(PARALLEL_BLOCK)


def _lanes_mask(p, s, has_env) -> np.ndarray:
    """The cases of a chunk that run on the lane kernel (``KERNELS``)."""
    ok = lanes.runs_on_lanes(p[:, L.SPRING_MODEL], s)
    if has_env:
        ok &= np.floor(p[:, L.SPRING_MODEL] + 0.5) == L.SPRING_MODEL_PAPER
    return ok


def _run_chunked(params, springs, points, step, output_every, history_rows, chunk_cases,
                 kernel="auto", envelopes=None) -> BatchResult:
    if kernel not in KERNELS:
        raise ValueError(f"kernel must be one of {KERNELS}")
    if kernel == "lanes" and history_rows > 0:
        raise ValueError("the lane kernel keeps no time histories (history_rows must be 0)")
    env = _envelope_args(envelopes)
    has_env = envelopes is not None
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
    clr = np.full((nb, L.N_CLEARANCE), np.nan)
    hist_clr = np.full((nb, history_rows if has_env else 0), np.nan)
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
                on_lanes = _lanes_mask(p, s, has_env)
            if on_lanes.all():
                if has_env:
                    _on_lanes_env(p, s, q, step, env, tuple(o[sl] for o in outs), clr[sl])
                else:
                    _on_lanes(p, s, q, step, tuple(o[sl] for o in outs))
                continue
            if on_lanes.any():
                idx = np.flatnonzero(on_lanes) + a
                lane_outs = outs + ((clr,) if has_env else ())
                sub = tuple(np.empty((idx.size,) + o.shape[1:], dtype=o.dtype) for o in lane_outs)
                if has_env:
                    _on_lanes_env(p[on_lanes], s[on_lanes], q[on_lanes], step, env, sub[:-1], sub[-1])
                else:
                    _on_lanes(p[on_lanes], s[on_lanes], q[on_lanes], step, sub)
                for o, r in zip(lane_outs, sub):
                    o[idx] = r
                idx = np.flatnonzero(~on_lanes) + a
                rest = outs + (hist, hist_n, clr, hist_clr)
                sub = tuple(np.empty((idx.size,) + o.shape[1:], dtype=o.dtype) for o in rest)
                run = _run_batch_serial if idx.size < SERIAL_BELOW else _run_batch
                run(p[~on_lanes], s[~on_lanes], q[~on_lanes], *env, float(step), int(output_every), *sub)
                for o, r in zip(rest, sub):
                    o[idx] = r
                continue
            run = _run_batch_serial if sl.stop - sl.start < SERIAL_BELOW else _run_batch
            run(p, s, q, *env, float(step), int(output_every), y0[sl], y_rel[sl], y_fin[sl], times[sl], status[sl],
                pairs[sl], gaps[sl], flags[sl], hist[sl], hist_n[sl], clr[sl], hist_clr[sl])
    finally:
        numba.set_parallel_chunksize(previous)
    return BatchResult(
        y0=y0, y_release=y_rel, y_final=y_fin, quarter_period_s=times[:, 0], release_time_s=times[:, 1],
        final_time_s=times[:, 2], status=status[:, 0], pairs=pairs, seat_opening_m=gaps,
        recontact=flags[:, 0].astype(bool), events=flags[:, 1], steps=flags[:, 2],
        history=hist if history_rows > 0 else None, history_len=hist_n[:, 0] if history_rows > 0 else None,
        clearance=clr if has_env else None, history_clearance=hist_clr if has_env and history_rows > 0 else None,
    )


def simulate(params: np.ndarray, springs: np.ndarray, points: np.ndarray, step: float,
             output_every: int = 1, history_rows: int = 0, chunk_cases: int = CHUNK_CASES,
             kernel: str = "auto", envelopes=None) -> BatchResult:
    """Integrate a batch of cases.  params (B, N_PARAMS), springs (B, n, N_SPRING), points (B, m, 6).

    ``history_rows`` > 0 keeps up to that many decimated rows (t, 24 states) per case.  The batch is
    run ``chunk_cases`` cases per kernel call (the results do not depend on it).  ``kernel``: see
    KERNELS (the two kernels agree to a few ulps, tests/engine/test_lanes.py).  ``envelopes``
    (``envelopes.EnvelopeArrays``, shared by the batch) adds the envelope clearance
    (``BatchResult.clearance``): measured on the lane kernel's recorded steps for the paper model,
    in the scalar kernel's loop for the others (KERNELS)."""
    params, springs, points = _checked(params, springs, points, step)
    return _run_chunked(params, springs, points, step, output_every, history_rows, chunk_cases, kernel, envelopes)


def iter_simulate(params: np.ndarray, springs: np.ndarray, points: np.ndarray, step: float,
                  output_every: int = 1, history_rows: int = 0, chunk_cases: int = CHUNK_CASES,
                  kernel: str = "auto", envelopes=None):
    """``simulate`` one chunk at a time: yields ``(start, stop, BatchResult)`` for cases
    [start, stop), so a caller that reduces each chunk (statistics of a large Monte Carlo) holds
    one chunk of outputs at a time whatever the batch size."""
    params, springs, points = _checked(params, springs, points, step)
    nb = params.shape[0]
    chunk = max(1, int(chunk_cases))
    for a in range(0, nb, chunk):
        b = min(nb, a + chunk)
        yield a, b, _run_chunked(params[a:b], springs[a:b], points[a:b], step, output_every, history_rows, chunk,
                                  kernel, envelopes)


def rhs(t_s: float, y: np.ndarray, params: np.ndarray, springs: np.ndarray) -> np.ndarray:
    """The 24-state right-hand side for a batch at one time (the kernel's own function), (B, 24);
    for tests and for the reference driver in `integrator.py`.  Contact springs are all engaged."""
    y = np.ascontiguousarray(y, dtype=np.float64)
    out = np.empty_like(y)
    _rhs_batch(float(t_s), y, np.ascontiguousarray(params, np.float64),
               np.ascontiguousarray(_spring_columns(springs), np.float64), out)
    return out
