"""Tabulated force-compression curves on the contact model (issue 13 item 2): the schema refuses
tables no spring can have, naming the field; the kernel evaluates the PCHIP interpolant that
scipy builds; a straight table is the linear spring; for a nonlinear curve the release speed is
the one its stored energy gives, and momentum is conserved; the curve factor is a dispersible
parameter.  Gravity off and the CG on the spring axis throughout (enginecases), so the motion is
1-D and the closed forms hold."""

from __future__ import annotations

import math

import numpy as np
import pytest
from enginecases import KAPPA, M_ONGOING, M_SPENT, N_SPRINGS, XI, base_dict, make_case, merge, momenta_cbi, run
from pydantic import ValidationError
from scipy.interpolate import PchipInterpolator

from sepengine import batch
from sepengine import layout as L
from sepengine.case import SeparationCase, validation_problems
from sepengine.kernel import packing, scalar

#: A measured-style curve: 40 N preload, stiffening past 60 mm, table to 120 mm (stroke 93.8 mm).
CURVE = [(0.0, 40.0), (0.02, 230.0), (0.04, 410.0), (0.06, 600.0), (0.08, 860.0), (0.1, 1210.0), (0.12, 1700.0)]


def _curved(**springs: object) -> SeparationCase:
    return make_case("contact", springs={"stiffness_n_per_m": None, "force_curve": CURVE, **springs})


def _reduced_mass() -> float:
    return M_ONGOING * M_SPENT / (M_ONGOING + M_SPENT)


def _relative_speed(res, i: int = 0) -> float:
    return float(res.y_release[i, L.VZ] - res.y_release[i, 12 + L.VZ])


@pytest.mark.parametrize("model", ["contact", "plunger"])
def test_a_straight_table_is_the_linear_spring(model):
    _, lin = run(make_case(model))
    _, tab = run(make_case(model, springs={"stiffness_n_per_m": None, "force_curve": [(0.0, 0.0), (0.15, KAPPA * 0.15)]}))
    for a, b in ((lin.y_release, tab.y_release), (lin.y_final, tab.y_final)):
        scale = np.maximum(np.abs(a), 1e-300)
        assert np.max(np.abs(a - b) / np.where(np.abs(a) > 1e-6, scale, 1.0)) < 1e-12
    assert tab.release_time_s[0] == pytest.approx(lin.release_time_s[0], rel=1e-12)


def test_the_release_speed_is_the_stored_energy_of_the_curve_and_momentum_is_conserved():
    arrays, res = run(_curved(), history_rows=4096)
    energy = N_SPRINGS * PchipInterpolator(*np.array(CURVE).T).integrate(0.0, XI)
    v_energy = math.sqrt(2.0 * energy / _reduced_mass())
    assert abs(_relative_speed(res) / v_energy - 1.0) < 1e-8
    p0, l0 = momenta_cbi(res.y0[0], arrays.params)
    scale_p = M_ONGOING * abs(res.y_release[0, L.VZ])
    for y in (res.y_release[0], res.y_final[0]):
        p, lm = momenta_cbi(y, arrays.params)
        assert np.max(np.abs(p - p0)) < 1e-10 * scale_p
        assert np.max(np.abs(lm - l0)) < 1e-10 * scale_p * 10.0  # lever arms of ~10 m from the CBI origin
    # the preload leaves at contact loss as a force step: the release is located as an event
    assert res.events[0] >= 1


def test_the_kernel_evaluates_scipys_pchip():
    rng = np.random.default_rng(13)
    arrays = batch.pack(_curved(overrides=[{"index": 3, "force_curve": [(0.0, 0.0), (0.05, 900.0), (0.1, 950.0)]}]))
    p, s, q = arrays.params[0], arrays.springs[0], arrays.points[0]
    ns = s.shape[0]
    cx = np.empty(packing._n_cx_curves(ns, s.shape[1]))
    packing._case_constants(p, s, q, np.empty(24), np.empty((max(q.shape[0], 1), 2, 3)), cx)
    tw = s.shape[1] - L.S_CURVE_N
    for j, table in ((0, CURVE), (3, [(0.0, 0.0), (0.05, 900.0), (0.1, 950.0)])):
        ref = PchipInterpolator(*np.array(table).T, extrapolate=True)
        x = np.concatenate([rng.uniform(-0.01, table[-1][0] + 0.01, 200), np.array(table)[:, 0]])
        o = packing._n_cx(ns) + 1 + tw * j
        got = np.array([scalar._curve_force_w(cx, o, float(v)) for v in x])
        fmax = max(f for _, f in table)
        assert np.max(np.abs(got - ref(x))) < 1e-12 * fmax


def test_the_curve_factor_is_a_dispersible_parameter():
    case = _curved(force_curve_scale={"nominal": 1.0, "tolerance": 6.0, "tolerance_kind": "percent"})
    params = {prm.path: prm for prm in batch.parameters(case)}
    assert "springs.force_curve_scale" in params and "springs.stiffness_n_per_m" not in params
    assert params["springs.force_curve_scale"].sigma == pytest.approx(0.02)
    base = batch.pack(case)
    arrays = batch.tile(base, 2)
    batch.set_parameter(arrays, "springs.force_curve_scale", np.array([1.0, 1.05]), 1.0)
    _, res = run(case, arrays=arrays)
    # every force 5 % stronger: 5 % more stored energy over the same stroke
    assert res.status[1] == L.STATUS_OK
    assert _relative_speed(res, 1) == pytest.approx(_relative_speed(res, 0) * math.sqrt(1.05), rel=1e-8)
    independent = _curved(force_curve_scale={"nominal": 1.0, "tolerance": 6.0, "tolerance_kind": "percent"})
    independent.spring_tolerances = "independent"
    paths = [prm.path for prm in batch.parameters(independent)]
    assert f"springs.force_curve_scale[{N_SPRINGS - 1}]" in paths


@pytest.mark.parametrize(("patch", "field"), [
    ({"force_curve": [(0.0, 0.0)]}, "springs.force_curve"),
    ({"force_curve": [(0.0, 0.0), (0.05, 500.0), (0.05, 600.0), (0.12, 900.0)]}, "springs.force_curve"),
    ({"force_curve": [(0.0, 0.0), (0.06, 500.0), (0.04, 600.0), (0.12, 900.0)]}, "springs.force_curve"),
    ({"force_curve": [(0.0, 0.0), (0.05, -1.0), (0.12, 900.0)]}, "springs.force_curve"),
    ({"force_curve": [(0.01, 0.0), (0.12, 900.0)]}, "springs.force_curve"),
    ({"force_curve": [(0.0, 0.0), (0.05, 900.0)]}, "springs.force_curve"),  # stroke 93.8 mm beyond it
    ({"force_curve": [(0.0, 0.0), (0.1, 0.0), (0.12, 5.0)]}, "springs.force_curve"),  # no force at the stroke
    ({"stiffness_n_per_m": KAPPA}, "springs.force_curve"),  # both laws
    ({"force_curve": None}, "springs.stiffness_n_per_m"),  # neither
    ({"overrides": [{"index": 2, "force_curve": [(0.0, 0.0), (0.05, 9.0)]}]}, "springs.overrides"),
    ({"overrides": [{"index": 2, "force_curve": [(0.0, 5.0), (0.1, 1.0), (0.1, 9.0)]}]},
     "springs.overrides.0.force_curve"),
    ({"overrides": [{"index": 2, "stiffness_n_per_m": 5000.0}]}, "springs.overrides"),
])
def test_bad_tables_are_refused_naming_the_field(patch, field):
    d = merge(base_dict("contact"), {"springs": {"stiffness_n_per_m": None, "force_curve": CURVE, **patch}})
    with pytest.raises(ValidationError) as err:
        SeparationCase.model_validate(d)
    assert field in [pr["field"] for pr in validation_problems(err.value)]


def test_the_paper_model_refuses_a_curve_and_linear_springs_refuse_a_curve_factor():
    d = merge(base_dict("paper"), {"springs": {"stiffness_n_per_m": None, "force_curve": CURVE}})
    with pytest.raises(ValidationError) as err:
        SeparationCase.model_validate(d)
    assert "springs.force_curve" in [pr["field"] for pr in validation_problems(err.value)]
    d = merge(base_dict("contact"), {"springs": {"force_curve_scale": {"nominal": 1.0, "tolerance": 5.0}}})
    with pytest.raises(ValidationError) as err:
        SeparationCase.model_validate(d)
    assert "springs.force_curve_scale" in [pr["field"] for pr in validation_problems(err.value)]


def test_fosm_disperses_the_curve_factor():
    """Only the curve factor dispersed (6 %, 3 sigma: sigma 0.02): v_R grows as sqrt(factor), so
    FOSM's std of v_R is v_R sigma / 2 (central differences of sqrt at +-sigma: 1e-4 relative)."""
    from sepengine.fosm import engine_fosm

    case = _curved(force_curve_scale={"nominal": 1.0, "tolerance": 6.0, "tolerance_kind": "percent"})
    fo = engine_fosm(case)
    assert fo.ok and [p.path for p in fo.params] == ["springs.force_curve_scale"]
    k = fo.names.index("relative_velocity_m_s")
    v = fo.result.mean[k]
    assert fo.result.std[k] == pytest.approx(v * 0.02 / 2.0, rel=1e-3)
