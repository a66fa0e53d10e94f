"""The lane kernel (sepengine/kernel/lanes.py) against the scalar kernel, and its sin/cos against libm.

The two kernels evaluate the same expressions in the same order; the lane kernel differs by its
own sin/cos (a polynomial within an ulp or two of libm's) and by one reciprocal in place of three
divisions, each a rounding-level change.  So every float output must
agree to 1e-12 of its column's scale and every discrete output (status, recontact, steps) exactly.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sepengine import dispersion
from sepengine import layout as L
from sepengine.batch import pack, parameters
from sepengine.examples import jeyakumar2006
from sepengine.kernel.lanes import LANES, sincos
from sepengine.separation import simulate

RTOL = 1e-12
#: The compression-driven models on the lane kernel (fused multiply-adds since 2026-12-18) against
#: the scalar kernel (none): their springs couple the bodies and each release is located by regula
#: falsi, so the two roundings drift apart over the 100-760 steps more than the paper model's do -
#: 1.11e-12 of the column scale measured (contact, 19 draws, y_release) against <= 1e-12 without
#: contraction; the discrete outputs (events, steps, status) stay equal.
RTOL_COMPRESSION = 1e-11
#: Least column scale, SI units (m, s, rad, m/s, rad/s): see _agree.
SCALE_FLOOR = 1e-3
FLOATS = ("y0", "y_release", "y_final", "quarter_period_s", "release_time_s", "final_time_s", "pairs",
          "seat_opening_m")
DISCRETE = ("status", "recontact", "events", "steps")


def _ulps(got: np.ndarray, want: np.ndarray) -> np.ndarray:
    return np.abs(got - want) / np.spacing(np.maximum(np.abs(want), np.finfo(float).tiny))


def test_sincos_within_two_ulps_of_libm():
    rng = np.random.default_rng(7)
    x = np.concatenate([
        np.linspace(-20.0, 20.0, 400_001),
        rng.uniform(-1e5, 1e5, 100_000),
        rng.uniform(-1e-6, 1e-6, 10_000),
        np.arange(-64, 65) * (math.pi / 4),  # the reduction's boundaries
        np.array([0.0, -0.0, 5e-324, 1e-300]),
    ])
    s, c = sincos(x)
    # near a zero of sin or cos an ulp of the result is tiny; judge those by the absolute error
    big_s, big_c = np.abs(np.sin(x)) > 1e-3, np.abs(np.cos(x)) > 1e-3
    assert _ulps(s, np.sin(x))[big_s].max() <= 2.0
    assert _ulps(c, np.cos(x))[big_c].max() <= 2.0
    assert np.abs(s - np.sin(x)).max() <= 4 * np.spacing(1.0)
    assert np.abs(c - np.cos(x)).max() <= 4 * np.spacing(1.0)
    assert np.all(s[x == 0.0] == 0.0) and np.all(c[x == 0.0] == 1.0)


def _dispersed(n: int, seed: int = 3):
    """n cases of the paper case with every tolerance dispersed (3 sigma), some with a coast, one
    without gravity, one without the gravity-gradient moment, and one spring disabled."""
    case = jeyakumar2006()
    params = parameters(case)
    rng = np.random.default_rng(seed)
    values = dispersion.values_from_scores(params, dispersion.standard_scores(rng, n, len(params)))
    ok, _ = dispersion.validity(case, params, values)
    arrays = dispersion.apply(pack(case), params, values[ok])
    p = arrays.params
    p[1::3, L.COAST_S] = 0.05 * (1 + np.arange(p[1::3].shape[0]) % 4)
    p[2, L.GRAVITY_ON] = 0.0
    p[3 % p.shape[0], L.GRAVITY_MOMENT_ON] = 0.0
    arrays.springs[4 % p.shape[0], 5, L.S_ENABLED] = 0.0
    return arrays


def _agree(a, b, label: str, rtol: float = RTOL) -> None:
    for f in FLOATS:
        x, y = np.asarray(getattr(a, f)), np.asarray(getattr(b, f))
        assert x.shape == y.shape, (label, f)
        np.testing.assert_array_equal(np.isnan(x), np.isnan(y), err_msg=f"{label} {f}: NaN pattern")
        if y.size == 0:
            continue
        axes = tuple(range(y.ndim - 1)) if y.ndim > 1 else (0,)
        scale = np.nanmax(np.abs(y), axis=axes, keepdims=True)
        # a column that is zero up to round-off (a point pair that coincides at the start: 2e-16 m,
        # the noise of positions of ~1 m) has no scale of its own; SCALE_FLOOR (SI units) keeps its
        # tolerance at 1e-15 absolute instead of 1e-12 of its own noise (with fused multiply-adds
        # in the lane kernel such a column differed by 3e-16 from the scalar kernel's)
        scale = np.maximum(scale, SCALE_FLOOR)
        err = np.nanmax(np.where(np.isnan(y), 0.0, np.abs(x - y)) / scale)
        assert err <= rtol, f"{label} {f}: {err:.3g} of the column scale"
    for f in DISCRETE:
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f"{label} {f}")


@pytest.mark.parametrize("n", [1, LANES - 1, LANES, LANES + 1, 3 * LANES + 5])
@pytest.mark.parametrize("step", [0.02, 0.03])
def test_lanes_equal_scalar_kernel(n, step):
    a = _dispersed(n + 4)
    p, s, q = a.params[:n], a.springs[:n], a.points[:n]
    lanes = simulate(p, s, q, step, kernel="lanes")
    scalar = simulate(p, s, q, step, kernel="scalar")
    _agree(lanes, scalar, f"n={n} step={step}")
    assert np.all(lanes.status == L.STATUS_OK)
    # step 0.03 does not divide the quarter period: the last step before release is shorter
    assert np.all(lanes.steps[p[:, L.COAST_S] == 0] == math.ceil(1 / step - 1e-9))


def test_failures_are_per_lane():
    """Diverging cases stop with their own status after their own number of steps; the other
    cases of their group run to the end, as on the scalar kernel."""
    a = _dispersed(2 * LANES)
    p = a.params.copy()
    p[5, L.BODY0 + L.B_MASS] = np.nan  # non-finite from the first step
    p[6, L.BODY0 + L.B_IXX] = np.inf  # non-finite from the first step
    lanes = simulate(p, a.springs, a.points, 0.02, kernel="lanes")
    scalar = simulate(p, a.springs, a.points, 0.02, kernel="scalar")
    assert lanes.status[5] == L.STATUS_NONFINITE and lanes.status[6] == L.STATUS_NONFINITE
    assert lanes.steps[5] == 1 and np.isnan(lanes.y_release[5]).all()
    assert np.count_nonzero(lanes.status) == 2
    no_coast = p[:, L.COAST_S] == 0.0
    no_coast[[5, 6]] = False
    assert np.all(lanes.steps[no_coast] == 50)
    _agree(lanes, scalar, "failures")


@pytest.mark.parametrize("kernel", ["scalar", "lanes"])
def test_a_step_across_the_euler_singularity_is_a_gimbal_failure(kernel):
    """psi = +-90 deg is the singularity of eq (6); a yaw rate that carries psi across it within a
    step must stop the case with the gimbal status (before, only |cos psi| < 1e-9 at the end of a
    step did, which a finite step practically never lands on), on both kernels at the same step."""
    a = _dispersed(LANES)
    p = a.params.copy()
    p[2, L.PSI0] = math.radians(85.0)
    p[2, L.R0] = math.radians(400.0)  # psi passes 90 deg about 12 ms after the start
    r = simulate(p, a.springs, a.points, 0.02, kernel=kernel)
    assert r.status[2] == L.STATUS_GIMBAL
    assert 0 < r.steps[2] < 50 and math.degrees(r.y_final[2, L.PSI]) > 90.0
    assert np.count_nonzero(r.status) == 1
    other = simulate(p, a.springs, a.points, 0.02, kernel="lanes" if kernel == "scalar" else "scalar")
    assert other.steps[2] == r.steps[2] and other.status[2] == r.status[2]


def test_auto_dispatch_mixes_models_and_keeps_histories_on_the_scalar_kernel():
    a = _dispersed(3 * LANES)
    p = a.params.copy()
    p[::4, L.SPRING_MODEL] = L.SPRING_MODEL_CONTACT
    auto = simulate(p, a.springs, a.points, 0.02)
    scalar = simulate(p, a.springs, a.points, 0.02, kernel="scalar")
    _agree(auto, scalar, "mixed models")
    assert np.all(auto.events[::4] > 0) and np.all(np.delete(auto.events, np.s_[::4]) == 0)
    # histories come from the scalar kernel, bit for bit
    with_hist = simulate(p, a.springs, a.points, 0.02, history_rows=64)
    scalar_hist = simulate(p, a.springs, a.points, 0.02, history_rows=64, kernel="scalar")
    np.testing.assert_array_equal(with_hist.y_final, scalar_hist.y_final)
    with pytest.raises(ValueError, match="histories"):
        simulate(p, a.springs, a.points, 0.02, history_rows=8, kernel="lanes")
    with pytest.raises(ValueError, match="kernel"):
        simulate(p, a.springs, a.points, 0.02, kernel="simd")


def test_lanes_are_independent_of_grouping():
    """A case's result does not depend on which cases share its group (or on padding), nor on the
    thread that runs it: a lone case runs on the calling thread (``run_lanes_serial``), a batch
    of several groups on numba's threads (``run_lanes``)."""
    a = _dispersed(2 * LANES + 3)
    whole = simulate(a.params, a.springs, a.points, 0.02, kernel="lanes")
    for k in (0, LANES - 1, LANES + 2):
        one = simulate(a.params[k:k + 1], a.springs[k:k + 1], a.points[k:k + 1], 0.02, kernel="lanes")
        np.testing.assert_array_equal(one.y_final[0], whole.y_final[k])
        np.testing.assert_array_equal(one.pairs[0], whole.pairs[k])


def test_scalar_functions_the_lane_kernel_calls_keep_their_own_float_semantics():
    """Numba compiles a callee with its caller's fastmath flags unless the callee sets its own, and
    keeps one overload per signature for every caller: a scalar-kernel function first compiled
    from a lane-kernel function with other float flags would carry them into the scalar kernel,
    depending on which kernel a process ran first (seen while the lane kernel allowed
    contraction).  Every compiled function the lane kernel takes from the shared set-up
    (kernel/packing.py) therefore sets fastmath itself."""
    from numba.core.registry import CPUDispatcher

    from sepengine.kernel import lanes, packing

    shared = [name for name, obj in vars(lanes).items()
              if isinstance(obj, CPUDispatcher) and getattr(packing, name, None) is obj]
    assert "_case_constants" in shared
    for name in shared:
        opts = getattr(packing, name).targetoptions
        assert opts.get("inline") == "always" or "fastmath" in opts, name


def test_one_group_on_the_calling_thread_equals_it_on_the_threads():
    from sepengine.kernel import lanes

    a = _dispersed(LANES)
    outs = []
    for run in (lanes.run_lanes, lanes.run_lanes_serial):
        n, ns, npt = a.params.shape[0], a.springs.shape[1], a.points.shape[1]
        out = (np.empty((n, 24)), np.empty((n, 24)), np.empty((n, 24)), np.empty((n, 3)),
               np.zeros((n, 1), dtype=np.int64), np.empty((n, npt, 6)), np.empty((n, ns)),
               np.zeros((n, 3), dtype=np.int64))
        run(np.ascontiguousarray(a.params), np.ascontiguousarray(a.springs), np.ascontiguousarray(a.points),
            0.02, *out)
        outs.append(out)
    for got, want in zip(outs[1], outs[0], strict=True):
        np.testing.assert_array_equal(got, want)


# ----------------------------------------------------------------------------- compression-driven models
#
# The contact and plunger models on the lane kernel (issue 13 item 4): each lane locates its own
# spring releases and re-engagements (``lanes._run_group_c``), so a lane's events, steps and
# results equal the scalar kernel's, and do not depend on the cases that share its group.

COMPRESSION_STEP = 0.01


def _compression_draws(model: str, n: int, seed: int = 5):
    """n dispersed draws of a compression-driven case: the paper's case with the contact or plunger
    model, or the smallsat ring (plunger, measured-style force curve, curve factor and strokes
    dispersed per spring), or that ring on the contact model; plus coasts (the springs may
    re-engage), one without gravity and one spring disabled, as ``_dispersed``."""
    from sepengine.examples import smallsat_ring

    case = smallsat_ring() if model.startswith("ring") else jeyakumar2006()
    params = parameters(case)
    rng = np.random.default_rng(seed)
    values = dispersion.values_from_scores(params, dispersion.standard_scores(rng, n + 8, len(params)))
    ok, _ = dispersion.validity(case, params, values)
    a = dispersion.apply(pack(case), params, values[ok][:n])
    code = {"contact": L.SPRING_MODEL_CONTACT, "plunger": L.SPRING_MODEL_PLUNGER,
            "ring": L.SPRING_MODEL_PLUNGER, "ring_contact": L.SPRING_MODEL_CONTACT}[model]
    p = a.params
    p[:, L.SPRING_MODEL] = code
    p[1::3, L.COAST_S] = 0.02 * (1 + np.arange(p[1::3].shape[0]) % 4)
    if n > 2:
        p[2, L.GRAVITY_ON] = 0.0
    if n > 4:
        a.springs[4, 3, L.S_ENABLED] = 0.0
    if n > 6 and model == "plunger":
        a.springs[6, ::2, L.S_HOUSING] = L.HOUSING_ONGOING  # housings in both bodies
    return a


@pytest.mark.parametrize("model", ["contact", "plunger", "ring", "ring_contact"])
@pytest.mark.parametrize("n", [1, LANES + 3])
def test_compression_models_on_lanes_equal_scalar_kernel(model, n):
    a = _compression_draws(model, n)
    lanes = simulate(a.params, a.springs, a.points, COMPRESSION_STEP, kernel="lanes")
    scalar = simulate(a.params, a.springs, a.points, COMPRESSION_STEP, kernel="scalar")
    _agree(lanes, scalar, f"{model} n={n}", RTOL_COMPRESSION)
    assert np.all(lanes.status == L.STATUS_OK)
    # every release is an event of its own: the asymmetric draws release their springs one by one
    assert np.all(lanes.events >= 1) and lanes.events.max() > 1
    assert np.all(np.isfinite(lanes.release_time_s))


def test_compression_models_at_their_default_step_equal_scalar_kernel():
    from sepengine.case import DEFAULT_STEP

    for model in ("contact", "plunger"):
        a = _compression_draws(model, 9, seed=11)
        lanes = simulate(a.params, a.springs, a.points, DEFAULT_STEP[model], kernel="lanes")
        scalar = simulate(a.params, a.springs, a.points, DEFAULT_STEP[model], kernel="scalar")
        _agree(lanes, scalar, model)


def test_recontact_is_located_per_lane():
    """Disturbance rates of 20 to 95 deg/s about the lateral axis on the plunger model with a
    0.6 s coast: in one lane the plungers touch their pads again in the coast (each re-engagement
    and release located as an event, a recontact), the others coast clear; every lane as on the
    scalar kernel.  (Faster still, beyond ~100 deg/s, the spent body nears yaw 90 deg and a
    plunger axis nearly parallel to its pad, where its reach s = n.(Q - B) / n.u is ill-conditioned
    and neither kernel's event sequence means anything; those cases end in a failure status.)"""
    a = _compression_draws("plunger", LANES, seed=2)
    p = a.params
    p[:, L.COAST_S] = 0.6
    p[:, L.DIST_RATE] = np.radians(np.linspace(20.0, 95.0, LANES))
    p[:, L.DIST_AX], p[:, L.DIST_AY], p[:, L.DIST_AZ] = 1.0, 0.0, 0.0
    lanes = simulate(p, a.springs, a.points, COMPRESSION_STEP, kernel="lanes")
    scalar = simulate(p, a.springs, a.points, COMPRESSION_STEP, kernel="scalar")
    _agree(lanes, scalar, "recontact")
    assert np.all(lanes.status == L.STATUS_OK)
    assert lanes.recontact.any() and not lanes.recontact.all()
    assert lanes.events[lanes.recontact].min() > lanes.events[~lanes.recontact].max()


def test_compression_lane_results_do_not_depend_on_their_batch():
    """The same cases in batches of 1, 7, 16 and 33 with different neighbours (other draws, a
    diverging case, cases with more events or a longer coast), at different positions in their
    groups and on either entry point (one group on the calling thread, several on the threads):
    every output identical to the bit."""
    for model in ("contact", "ring"):
        a = _compression_draws(model, 40, seed=9)
        others = _compression_draws(model, 40, seed=21)
        others.params[0, L.BODY0 + L.B_MASS] = np.nan  # a neighbour that diverges at once
        others.params[1::2, L.COAST_S] = 0.15
        targets = [0, 5, 12]
        ref = simulate(a.params[targets], a.springs[targets], a.points[targets], COMPRESSION_STEP, kernel="lanes")
        for size, at in ((1, 0), (7, 3), (16, 15), (33, 17)):
            for k, tgt in enumerate(targets):
                p, s, q = (x[:size].copy() for x in (others.params, others.springs, others.points))
                pos = (at + 5 * k) % size
                p[pos], s[pos], q[pos] = a.params[tgt], a.springs[tgt], a.points[tgt]
                r = simulate(p, s, q, COMPRESSION_STEP, kernel="lanes")
                for f in FLOATS + DISCRETE:
                    np.testing.assert_array_equal(np.asarray(getattr(r, f))[pos], np.asarray(getattr(ref, f))[k],
                                                  err_msg=f"{model} batch {size} at {pos}: {f}")


def test_auto_dispatch_sends_every_model_to_the_lanes_one_model_per_group():
    """A batch mixing the three models without histories runs each on the lane kernel (split by
    model, so each case meets its own model's loop): bit for bit the same as each model's cases
    alone, and within 1e-12 of the scalar kernel."""
    a = _dispersed(2 * LANES + 5)
    p = a.params.copy()
    p[1::3, L.SPRING_MODEL] = L.SPRING_MODEL_CONTACT
    p[2::3, L.SPRING_MODEL] = L.SPRING_MODEL_PLUNGER
    auto = simulate(p, a.springs, a.points, COMPRESSION_STEP)
    _agree(auto, simulate(p, a.springs, a.points, COMPRESSION_STEP, kernel="scalar"), "three models")
    for m in (L.SPRING_MODEL_PAPER, L.SPRING_MODEL_CONTACT, L.SPRING_MODEL_PLUNGER):
        idx = np.flatnonzero(p[:, L.SPRING_MODEL] == m)
        alone = simulate(p[idx], a.springs[idx], a.points[idx], COMPRESSION_STEP, kernel="lanes")
        for f in FLOATS + DISCRETE:
            np.testing.assert_array_equal(np.asarray(getattr(auto, f))[idx], np.asarray(getattr(alone, f)), err_msg=f)
    from sepengine.kernel import lanes

    assert lanes.runs_on_lanes(p[:, L.SPRING_MODEL]).all()
    with pytest.raises(ValueError, match="one spring model"):
        ns, npt = a.springs.shape[1], a.points.shape[1]
        lanes.run_lanes_serial(np.ascontiguousarray(p[:4]), np.ascontiguousarray(a.springs[:4]),
                               np.ascontiguousarray(a.points[:4]), 0.02, np.empty((4, 24)), np.empty((4, 24)),
                               np.empty((4, 24)), np.empty((4, 3)), np.zeros((4, 1), dtype=np.int64),
                               np.empty((4, npt, 6)), np.empty((4, ns)), np.zeros((4, 3), dtype=np.int64))


def test_compression_failures_are_per_lane():
    a = _compression_draws("plunger", LANES + 2)
    p = a.params.copy()
    p[5, L.BODY0 + L.B_MASS] = np.nan
    p[9, L.PSI0] = math.radians(85.0)
    p[9, L.R0] = math.radians(400.0)  # across psi = 90 deg within a few steps: gimbal
    lanes = simulate(p, a.springs, a.points, COMPRESSION_STEP, kernel="lanes")
    scalar = simulate(p, a.springs, a.points, COMPRESSION_STEP, kernel="scalar")
    assert lanes.status[5] == L.STATUS_NONFINITE and lanes.status[9] == L.STATUS_GIMBAL
    assert np.count_nonzero(lanes.status) == 2
    _agree(lanes, scalar, "failures")
