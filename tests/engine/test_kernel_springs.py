"""The spring-model seam of the kernels (sepengine/kernel/): each model is one function per
kernel, selected by the model code in one place, and the contract those functions share (the
twelve body-axis forces and moments, -0.0 for a component a model does not touch) is kept."""

from __future__ import annotations

import numpy as np

from sepengine import layout as L
from sepengine.batch import pack
from sepengine.examples import jeyakumar2006
from sepengine.kernel import lanes, packing, scalar


def test_the_lane_kernel_takes_the_models_it_has_and_rounds_codes_as_the_kernels_read_them():
    codes = np.array([L.SPRING_MODEL_PAPER, L.SPRING_MODEL_CONTACT, 0.3, 0.5, 2.0, 2.6, 3.0])
    np.testing.assert_array_equal(lanes.runs_on_lanes(codes), [True, True, True, True, True, False, False])
    assert set(lanes.LANE_SPRING_MODELS) == {L.SPRING_MODEL_PAPER, L.SPRING_MODEL_CONTACT, L.SPRING_MODEL_PLUNGER}


def _packed(model: float):
    a = pack(jeyakumar2006())
    p, s, q = a.params[0].copy(), a.springs[0], a.points[0]
    p[L.SPRING_MODEL] = model
    y0 = np.empty(24)
    cx = np.empty(packing._n_cx_curves(s.shape[0], s.shape[1]))
    packing._case_constants(p, s, q, y0, np.empty((max(q.shape[0], 1), 2, 3)), cx)
    w = np.zeros(packing._N_W)
    w[packing._W_Y:packing._W_Y + 24] = y0
    w[packing._W_Y + L.PSI] += 0.01  # away from the initial attitude: every seat arm counts
    w[packing._W_Y + 12 + L.Z] += 1e-3  # the contact springs compressed a little more
    scalar._att(w, packing._W_Y, packing._W_ATY, cx)
    return w, cx


def test_the_model_code_selects_the_models_function():
    t = 0.01
    for model, fn in ((L.SPRING_MODEL_PAPER, scalar._springs_paper_w), (L.SPRING_MODEL_CONTACT, scalar._springs_contact_w),
                      (L.SPRING_MODEL_PLUNGER, scalar._springs_plunger_w)):
        w, cx = _packed(model)
        got = scalar._springs_w(t, w, packing._W_Y, packing._W_ATY, cx)
        want = fn(t, w, packing._W_Y, packing._W_ATY, cx)
        assert np.array(got).tobytes() == np.array(want).tobytes(), model
        assert np.all(np.isfinite(got)) and np.any(np.array(got) != 0.0)


def test_untouched_components_are_negative_zero_so_adding_them_changes_no_bit():
    w, cx = _packed(L.SPRING_MODEL_PAPER)
    f = np.array(scalar._springs_paper_w(0.01, w, packing._W_Y, packing._W_ATY, cx))
    untouched = f[[0, 1, 6, 7]]  # lateral forces: the paper model pushes along the roll axes only
    assert np.all(untouched == 0.0) and np.all(np.signbit(untouched))
    for x in (0.0, -0.0, 1.5, -2.5e-300):
        assert np.float64(x + untouched[0]).tobytes() == np.float64(x).tobytes()
    # after the quarter period every component is off, and still -0.0
    off = np.array(scalar._springs_paper_w(10.0, w, packing._W_Y, packing._W_ATY, cx))
    assert np.all(off == 0.0) and np.all(np.signbit(off))
