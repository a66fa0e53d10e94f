"""The optimised separation kernel reproduces the reference outputs of the original kernel.

reference.npz was written by bench/make_reference.py on the kernel of commit 9961f22 (before any
performance work).  Every float output must agree to 1e-12 of its column's magnitude (the largest
|value| of that output component over the scenario), NaNs must sit in the same places, and every
integer output (status, events, steps, recontact, history length) must be identical.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sepengine.layout import COAST_S, S_STATION_M, S_STATION_S, S_XI, SPRING_MODEL, SPRING_MODEL_PAPER
from sepengine.separation import rhs, simulate

REF = Path(__file__).with_name("reference.npz")
RTOL = 1e-12
_data = np.load(REF)
SCENARIOS = sorted({k.split("/")[0] for k in _data.files})
FLOAT_FIELDS = ("y0", "y_release", "y_final", "quarter_period_s", "release_time_s", "final_time_s", "pairs",
                "seat_opening_m")
INT_FIELDS = ("status", "recontact", "events", "steps")


def _inputs(name):
    step, every, rows = _data[f"{name}/config"]
    return (_data[f"{name}/params"], _data[f"{name}/springs"], _data[f"{name}/points"], float(step), int(every),
            int(rows))


def _close(new: np.ndarray, old: np.ndarray, what: str) -> None:
    assert new.shape == old.shape, what
    np.testing.assert_array_equal(np.isnan(new), np.isnan(old), err_msg=f"{what}: NaN pattern")
    if old.size == 0:
        return
    axes = (0,) if old.ndim <= 2 else tuple(range(old.ndim - 1))
    scale = np.nanmax(np.abs(old), axis=axes, keepdims=True)
    scale = np.where(scale > 0.0, scale, 1.0)
    err = np.where(np.isnan(old), 0.0, np.abs(new - old)) / scale
    worst = float(np.max(err))
    assert worst <= RTOL, f"{what}: max error {worst:.3g} of the column scale (limit {RTOL:g})"


@pytest.fixture(scope="module")
def results():
    out = {}
    for name in SCENARIOS:
        p, s, pts, step, every, rows = _inputs(name)
        out[name] = simulate(p, s, pts, step, every, rows)
    return out


def _expected(name: str, field: str) -> np.ndarray:
    """The reference value, carried over the kernel's deliberate changes since it was written:

    * ``seat_opening_m`` was stored as L0 - g (a bug, docs/validation.md section 5); it is now the
      documented increase of the seat distance, xi - g = old + xi - L0, with L0 = the seat stations'
      difference (the seats are aligned at t = 0);
    * ``pairs`` gained two columns (the minimum from release on, and its time): the first four are
      the reference's."""
    old = _data[f"{name}/{field}"]
    if field == "seat_opening_m":
        spr = _data[f"{name}/springs"]
        return old + spr[:, :, S_XI] - (spr[:, :, S_STATION_S] - spr[:, :, S_STATION_M])
    return old


@pytest.mark.parametrize("name", SCENARIOS)
def test_float_outputs(results, name):
    r = results[name]
    for f in FLOAT_FIELDS:
        new = np.asarray(getattr(r, f), float)
        if f == "pairs":
            new = new[..., :4]
        _close(new, _expected(name, f), f"{name}/{f}")


def _sliver(name: str) -> np.ndarray:
    """1 where the reference kernel, having reached t_q only to round-off (t = t_q (1 - 1e-13) after
    1/step accumulated steps), took one more sliver step of ~1e-13 t_q to land on it; the kernel now
    takes t_q within 1e-6 of a step as reached.  Paper spring model without a coast only."""
    p = _data[f"{name}/params"]
    step = float(_data[f"{name}/config"][0])
    ideal = np.ceil(1.0 / step - 1e-9)
    paper = (p[:, SPRING_MODEL] == SPRING_MODEL_PAPER) & (p[:, COAST_S] == 0.0)
    return np.where(paper, _data[f"{name}/steps"] - ideal, 0).astype(np.int64)


@pytest.mark.parametrize("name", SCENARIOS)
def test_discrete_outputs(results, name):
    r = results[name]
    for f in INT_FIELDS:
        old = _data[f"{name}/{f}"]
        if f == "steps":
            assert set(np.unique(_sliver(name))) <= {0, 1}
            old = old - _sliver(name)
        np.testing.assert_array_equal(getattr(r, f), old, err_msg=f"{name}/{f}")


@pytest.mark.parametrize("name", [n for n in SCENARIOS if f"{n}/history" in _data.files])
def test_history(results, name):
    r = results[name]
    n_old = _data[f"{name}/history_len"]
    old = _data[f"{name}/history"].copy()
    for i in np.flatnonzero(_sliver(name)):
        # the reference kept both the row just short of t_q and the sliver step's row at t_q; the
        # kernel keeps one row at t_q (its state is the former's, to 1e-13)
        n = int(n_old[i])
        old[i, n - 2] = old[i, n - 1]
        old[i, n - 1] = 0.0
    n_old = n_old - _sliver(name)
    np.testing.assert_array_equal(r.history_len, n_old)
    mask = np.arange(old.shape[1])[None, :] < n_old[:, None]
    _close(np.where(mask[..., None], r.history, 0.0), np.where(mask[..., None], old, 0.0), f"{name}/history")


@pytest.mark.parametrize("name", SCENARIOS)
def test_rhs(name):
    """The public rhs() (the kernel's own right-hand side) at the initial and the release states."""
    p, s, *_ = _inputs(name)
    _close(rhs(0.0, _data[f"{name}/y0"], p, s), _data[f"{name}/rhs_t0"], f"{name}/rhs_t0")
    _close(rhs(0.05, _data[f"{name}/y_release"], p, s), _data[f"{name}/rhs_mid"], f"{name}/rhs_mid")


def test_batch_order_and_chunking_do_not_matter():
    """A case's result does not depend on its batch neighbours or on where the batch is split."""
    p, s, pts, step, every, rows = _inputs("batch64")
    full = simulate(p, s, pts, step, every, rows)
    idx = np.arange(p.shape[0])[::-1]
    rev = simulate(p[idx], s[idx], pts[idx], step, every, rows)
    np.testing.assert_array_equal(rev.y_final[idx], full.y_final)
    np.testing.assert_array_equal(rev.pairs[idx], full.pairs)
    one = simulate(p[5:6], s[5:6], pts[5:6], step, every, rows)
    np.testing.assert_array_equal(one.y_final[0], full.y_final[5])
    np.testing.assert_array_equal(one.history[0, :one.history_len[0]], full.history[5, :full.history_len[5]])


@pytest.mark.parametrize("chunk", [1, 7, 64, 1000])
def test_chunk_size_does_not_matter(results, chunk):
    from sepengine.separation import iter_simulate

    p, s, pts, step, every, rows = _inputs("batch64")
    ref = results["batch64"]
    r = simulate(p, s, pts, step, every, rows, chunk_cases=chunk)
    for f in FLOAT_FIELDS + INT_FIELDS + ("history_len",):
        np.testing.assert_array_equal(getattr(r, f), getattr(ref, f), err_msg=f)
    parts = list(iter_simulate(p, s, pts, step, every, rows, chunk_cases=chunk))
    assert parts[0][0] == 0 and parts[-1][1] == p.shape[0]
    np.testing.assert_array_equal(np.concatenate([c.y_final for _, _, c in parts]), ref.y_final)
    np.testing.assert_array_equal(np.concatenate([c.steps for _, _, c in parts]), ref.steps)


def test_non_contiguous_and_empty_inputs():
    p, s, pts, step, every, rows = _inputs("batch64")
    pf, sf, ptf = np.asfortranarray(p), np.asfortranarray(s), np.asfortranarray(pts)
    a = simulate(pf[::2], sf[::2], ptf[::2], step)
    b = simulate(p[::2].copy(), s[::2].copy(), pts[::2].copy(), step)
    np.testing.assert_array_equal(a.y_final, b.y_final)
    e = simulate(p[:0], s[:0], pts[:0], step)
    assert e.y_final.shape == (0, 24)


def test_stage_trig_by_addition_formulas():
    """_cos_sin_near (RK-stage attitude from the step's start) is within a few ulp of libm, on
    both sides of its series/libm switch."""
    import math

    from sepengine.kernel import scalar as S

    rng = np.random.default_rng(2)
    worst = 0.0
    for _ in range(2000):
        x0 = rng.uniform(-7.0, 7.0)
        d = rng.choice([1e-9, 1e-5, 1e-3, 9e-3, 2e-2]) * rng.uniform(-1.0, 1.0)
        c, s = S._cos_sin_near(x0 + d, x0, math.cos(x0), math.sin(x0))
        worst = max(worst, abs(c - math.cos(x0 + d)), abs(s - math.sin(x0 + d)))
    assert worst <= 4.5e-16


def test_parallel_block_setting_is_restored():
    import numba

    p, s, pts, step, *_ = _inputs("batch64")
    before = numba.get_parallel_chunksize()
    simulate(p, s, pts, step)
    assert numba.get_parallel_chunksize() == before


@pytest.mark.parametrize("name", [n for n in SCENARIOS
                                  if np.any(_data[f"{n}/params"][:, SPRING_MODEL] == SPRING_MODEL_PAPER)])
def test_lane_kernel_against_the_reference(name):
    """The lane kernel (paper-model cases, no histories) against the same reference outputs."""
    p, s, pts, step, *_ = _inputs(name)
    paper = p[:, SPRING_MODEL] == SPRING_MODEL_PAPER
    r = simulate(p[paper], s[paper], pts[paper], step, kernel="lanes")
    for f in FLOAT_FIELDS:
        new = np.asarray(getattr(r, f), float)
        if f == "pairs":
            new = new[..., :4]
        _close(new, _expected(name, f)[paper], f"{name}/{f} (lanes)")
    for f in INT_FIELDS:
        old = _data[f"{name}/{f}"][paper]
        if f == "steps":
            old = old - _sliver(name)[paper]
        np.testing.assert_array_equal(getattr(r, f), old, err_msg=f"{name}/{f} (lanes)")
