"""Envelope clearance on the lane kernel (sepengine/kernel/lanes_clearance.py) against the scalar
kernel's, and its independence of the batch.

A paper-model case with envelopes runs its dynamics on the lane kernel, which records its steps;
the scalar kernel's own clearance code then walks them.  The recorded states differ from the scalar
kernel's at rounding level (the lane kernel's sin/cos, tests/engine/test_lanes.py), so the minimum
and initial clearance must agree to 1e-12 of their scale, the time and state of the minimum and
the witness points to the looser tolerances of FLOAT_COLS (ill-conditioned), and the shapes, the
evaluation count, the NaN pattern and every discrete output of the dynamics exactly.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sepengine import batch, dispersion
from sepengine import layout as L
from sepengine.case import SeparationCase
from sepengine.examples import jeyakumar2006_envelopes
from sepengine.kernel.lanes import LANES
from sepengine.separation import simulate
from sepengine.stepping import step_for

pytestmark = pytest.mark.timeout(900)

RTOL = 1e-12
#: The clearance's float columns (layout.C_*) with their tolerance (of the column's scale), and its
#: discrete ones.  The distances agree to rounding (measured: 8e-14); where along a flat minimum
#: it falls (its time, the state there) is ill-conditioned, dt ~ sqrt(dd / d''), and so are the
#: witness points on near-parallel features (measured on the bench case: 6e-11, 1e-10, 4e-9; at a
#: 3 deg/s tip-off the time by 1.2e-6 s, a few of the search's 1e-4-step tolerances).
FLOAT_COLS = ([(L.C_MIN, RTOL), (L.C_INITIAL, RTOL), (L.C_TIME, 1e-5)]
              + [(c, 1e-5) for c in range(L.C_WITNESS_ONGOING, L.C_WITNESS_ONGOING + 3)]
              + [(c, 1e-5) for c in range(L.C_WITNESS_SPENT, L.C_WITNESS_SPENT + 3)]
              + [(c, 1e-5) for c in range(L.C_STATE, L.C_STATE + L.N_STATE)])
DISCRETE_COLS = [L.C_SHAPE_ONGOING, L.C_SHAPE_SPENT, L.C_EVALS]
#: A penetration depth's agreement, m (measured at a 5 deg/s tip-off: 2e-7 of the column's scale).
PENETRATION_TOL_M = 1e-8


def _case(rate_deg_s: float | None = None, coast_s: float = 0.3) -> SeparationCase:
    """The envelopes example (a cone adapter and stage cylinder, a bus with an antenna box) with a
    boom capsule and a nozzle frustum added, a coast, and optionally a nominal tip-off rate that
    makes interior minima (and, at 5 deg/s, a contact)."""
    d = jeyakumar2006_envelopes().model_dump(mode="json")
    d["bodies"]["ongoing"]["envelope"].append(
        {"kind": "capsule", "name": "boom", "x_m": 0.7, "y_m": 0.2, "station_from_m": 5.0, "station_to_m": 6.5,
         "radius_m": 0.04})
    d["bodies"]["spent"]["envelope"].append(
        {"kind": "frustum", "name": "nozzle", "station_from_m": 16.0, "station_to_m": 17.0, "radius_from_m": 0.3,
         "radius_to_m": 0.8})
    d["integration"]["coast_duration_s"] = coast_s
    if rate_deg_s is not None:
        d["mission"]["disturbance_rate_deg_s"]["nominal"] = rate_deg_s
    return SeparationCase.model_validate(d)


def _dispersed(n: int, rate_deg_s: float | None = None, seed: int = 11):
    case = _case(rate_deg_s)
    params = dispersion.table(case)
    rng = np.random.default_rng(seed)
    values = dispersion.values_from_scores(params, dispersion.standard_scores(rng, n, len(params)))
    ok, _ = dispersion.validity(case, params, values)
    a = dispersion.apply(batch.pack(case), params, values[ok])
    a.params[1::3, L.COAST_S] = 0.1 * (1 + np.arange(a.params[1::3].shape[0]) % 3)
    return a, step_for(case)


def _agree_clearance(got: np.ndarray, want: np.ndarray, label: str) -> None:
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want), err_msg=f"{label}: NaN pattern")
    np.testing.assert_array_equal(got[:, DISCRETE_COLS], want[:, DISCRETE_COLS], err_msg=f"{label}: discrete")
    # a penetration depth (EPA, to its own tolerance) is conditioned less well than a distance
    pen = want[:, L.C_MIN] <= 0.0
    assert np.all(np.abs(got[pen, L.C_MIN] - want[pen, L.C_MIN]) <= PENETRATION_TOL_M), label
    got, want = got.copy(), want.copy()
    got[pen, L.C_MIN] = want[pen, L.C_MIN]
    for c, tol in FLOAT_COLS:
        y = want[:, c]
        scale = np.nanmax(np.abs(y)) if np.any(np.isfinite(y)) else 1.0
        scale = scale if scale > 0.0 else 1.0
        err = np.nanmax(np.where(np.isnan(y), 0.0, np.abs(got[:, c] - y))) / scale
        assert err <= tol, f"{label}: column {c} differs by {err:.3g} of its scale"


def _agree_dynamics(got, want, label: str) -> None:
    for f in ("status", "recontact", "events", "steps"):
        np.testing.assert_array_equal(getattr(got, f), getattr(want, f), err_msg=f"{label} {f}")
    for f in ("y_release", "y_final", "pairs", "seat_opening_m", "final_time_s"):
        x, y = np.asarray(getattr(got, f)), np.asarray(getattr(want, f))
        np.testing.assert_array_equal(np.isnan(x), np.isnan(y), err_msg=f"{label} {f}")
        scale = max(float(np.nanmax(np.abs(y))), 1.0) if y.size else 1.0
        assert np.nanmax(np.abs(x - y)) / scale <= RTOL if y.size else True, f"{label} {f}"


@pytest.mark.parametrize("rate_deg_s", [None, 3.0, 5.0])
def test_lane_clearance_equals_the_scalar_kernels(rate_deg_s):
    """Dispersed cases (none, an interior minimum, a contact): the lane path's clearance (min, its
    time, shapes, witnesses, state at the minimum, evaluations) is the scalar kernel's."""
    a, step = _dispersed(2 * LANES + 5, rate_deg_s)
    lanes = simulate(a.params, a.springs, a.points, step, envelopes=a.envelopes)
    scalar = simulate(a.params, a.springs, a.points, step, envelopes=a.envelopes, kernel="scalar")
    assert lanes.clearance is not None and scalar.clearance is not None
    _agree_clearance(lanes.clearance, scalar.clearance, f"rate {rate_deg_s}")
    _agree_dynamics(lanes, scalar, f"rate {rate_deg_s}")
    # not vacuous: the path differs from the scalar kernel's somewhere (rounding), and refines
    assert not np.array_equal(lanes.y_final, scalar.y_final)
    if rate_deg_s is not None:
        assert np.any(scalar.clearance[:, L.C_TIME] > 0.0)
    if rate_deg_s == 5.0:
        assert np.any(scalar.clearance[:, L.C_MIN] <= 0.0)


def test_lane_clearance_does_not_depend_on_the_batch():
    """Bit for bit: a case's clearance is the same alone (the calling thread), in a batch of several
    groups (numba's threads), in another order, and in chunks of another size."""
    a, step = _dispersed(2 * LANES + 3, 3.0)
    env = a.envelopes
    whole = simulate(a.params, a.springs, a.points, step, envelopes=env)
    assert whole.clearance is not None
    for k in (0, LANES - 1, LANES + 2):
        one = simulate(a.params[k:k + 1], a.springs[k:k + 1], a.points[k:k + 1], step, envelopes=env)
        assert one.clearance is not None
        np.testing.assert_array_equal(one.clearance[0], whole.clearance[k])
        np.testing.assert_array_equal(one.y_final[0], whole.y_final[k])
    order = np.random.default_rng(2).permutation(a.size)
    shuffled = simulate(a.params[order], a.springs[order], a.points[order], step, envelopes=env)
    assert shuffled.clearance is not None
    np.testing.assert_array_equal(shuffled.clearance, whole.clearance[order])
    chunked = simulate(a.params, a.springs, a.points, step, envelopes=env, chunk_cases=7)
    assert chunked.clearance is not None
    np.testing.assert_array_equal(chunked.clearance, whole.clearance)


def test_contact_cases_with_envelopes_stay_on_the_scalar_kernel():
    """A batch mixing paper-model and contact-model cases with envelopes: the contact cases are
    the scalar kernel's bit for bit (their clearance is measured in its loop), the paper ones
    agree with it to rounding; the lane path refuses a contact case."""
    a, step = _dispersed(LANES + 4, 3.0)
    p = a.params.copy()
    p[::3, L.SPRING_MODEL] = L.SPRING_MODEL_CONTACT
    auto = simulate(p, a.springs, a.points, step, envelopes=a.envelopes)
    scalar = simulate(p, a.springs, a.points, step, envelopes=a.envelopes, kernel="scalar")
    assert auto.clearance is not None and scalar.clearance is not None
    np.testing.assert_array_equal(auto.clearance[::3], scalar.clearance[::3])
    np.testing.assert_array_equal(auto.y_final[::3], scalar.y_final[::3])
    assert np.all(auto.events[::3] > 0)
    paper = np.delete(np.arange(p.shape[0]), np.s_[::3])
    _agree_clearance(auto.clearance[paper], scalar.clearance[paper], "paper cases of a mixed batch")
    from sepengine.kernel import lanes_clearance
    from sepengine.separation import _envelope_args

    n = 2
    outs = (np.empty((n, 24)), np.empty((n, 24)), np.empty((n, 24)), np.empty((n, 3)), np.zeros((n, 1), np.int64),
            np.empty((n, a.points.shape[1], 6)), np.empty((n, a.springs.shape[1])), np.zeros((n, 3), np.int64))
    with pytest.raises(ValueError, match="paper-model"):
        lanes_clearance.run_lanes_env_serial(np.ascontiguousarray(p[:2]), np.ascontiguousarray(a.springs[:2]),
                                             np.ascontiguousarray(a.points[:2]), float(step),
                                             *_envelope_args(a.envelopes), *outs, np.empty((n, L.N_CLEARANCE)))


def test_histories_with_envelopes_stay_on_the_scalar_kernel():
    """A call with histories is the scalar kernel's bit for bit (the history's clearance column
    is evaluated at every step, in its loop)."""
    a, step = _dispersed(3, 3.0)
    h = simulate(a.params, a.springs, a.points, step, history_rows=2000, envelopes=a.envelopes)
    s = simulate(a.params, a.springs, a.points, step, history_rows=2000, envelopes=a.envelopes, kernel="scalar")
    assert h.clearance is not None and s.clearance is not None
    np.testing.assert_array_equal(h.clearance, s.clearance)
    np.testing.assert_array_equal(h.history_clearance, s.history_clearance)


def test_failed_cases_keep_the_clearance_up_to_their_failure():
    """Cases that fail (non-finite from the first step; a step across psi = 90 deg, a gimbal
    failure) keep the clearance measured up to the step before their failure, on either path,
    with no search of their last step; the other cases of their group run to the end."""
    a, step = _dispersed(LANES, 3.0)
    p = a.params.copy()
    p[5, L.BODY0 + L.B_MASS] = np.nan
    p[2, L.PSI0] = math.radians(85.0)
    p[2, L.R0] = math.radians(400.0)  # psi passes 90 deg about 12 ms after the start
    scalar = simulate(p, a.springs, a.points, step, envelopes=a.envelopes, kernel="scalar")
    lanes = simulate(p, a.springs, a.points, step, envelopes=a.envelopes)
    assert lanes.clearance is not None and scalar.clearance is not None
    assert lanes.status[5] == L.STATUS_NONFINITE and lanes.status[2] == L.STATUS_GIMBAL
    assert np.count_nonzero(lanes.status) == 2 and 1 < lanes.steps[2] < 50
    assert lanes.clearance[5, L.C_EVALS] == 1.0  # the initial state only
    _agree_clearance(lanes.clearance, scalar.clearance, "with failures")
    _agree_dynamics(lanes, scalar, "with failures")
