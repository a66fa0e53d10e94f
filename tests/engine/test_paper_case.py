"""The paper's case (docs/validation.md Sec. 3) in executable form: the engine's own numbers for
jeyakumar2006() (regression, step 0.001 t_q where the RK4 error is < 4e-13) and the evidence for
each interpretation of the paper (validation/paper_case.py), so the documented findings cannot
silently drift."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "validation"))

import paper_case as pc
from paper_data import TABLE3, TABLE4_MEAN


@pytest.fixture(scope="module")
def ours():
    return pc.Run([pc.disturbance(0.0)])


@pytest.fixture(scope="module")
def emulation():
    spec = pc.INTERPRETATIONS[pc.EMULATION + " + reported v = v + omega x r"]
    return spec, pc.Run([pc.disturbance(2.0), *spec["inputs"]]), pc.Run([pc.disturbance(0.0), *spec["inputs"]])


def test_engine_numbers_for_the_paper_case(ours):
    """Regression of the engine's physics on the paper's case (values in docs/validation.md 3.2).
    rtol 1e-5 (the values are quoted to 6 digits): far above the integration error, far below any
    physics change."""
    d0, d1, m = ours.dof(0), ours.dof(1), ours.metrics()
    expect = {"r": (d0["r_deg_s"], -1.63818), "q": (d0["q_deg_s"], 0.213233), "v_R": (m["relative_velocity_m_s"], 0.966011),
              "spent q": (d1["q_deg_s"], 0.217931), "d0": (m["initial_cg_distance_m"], 6.454275)}
    for name, (got, want) in expect.items():
        assert got == pytest.approx(want, rel=1e-5), name
    # the gap is the stroke (closed form of the paper force law), not the paper's 92 mm
    assert m["gap_m"] == pytest.approx(0.0938, abs=5e-5)
    assert m["initial_axial_distance_m"] == pytest.approx(12.258 - 5.8042, rel=1e-12)  # the paper's 6.4538


def test_emulation_reproduces_the_paper_where_documented(emulation):
    """Interpretations 4-10 together reproduce r, q, v_y, x of Table 3 and the Table 4 v_y, v_z,
    spent q; tolerances a little above the agreement reported in docs/validation.md."""
    spec, r3, r4 = emulation
    t3 = r3.dof(0, **spec["out"])
    p3 = TABLE3[0.001]
    assert t3["v_y_m_s"] == pytest.approx(p3["v_y_m_s"], abs=1e-3)  # -0.4358 vs -0.4360
    assert t3["q_deg_s"] == pytest.approx(p3["q_deg_s"], abs=5e-4)  # 0.0599 vs 0.0600
    assert t3["r_deg_s"] == pytest.approx(p3["r_deg_s"], rel=0.02)  # 3.584 vs 3.633
    assert t3["x_m"] == pytest.approx(p3["x_m"], rel=0.005)
    t4 = {b: r4.dof(i, **spec["out"]) for i, b in enumerate(pc.BODIES)}
    assert t4["ongoing"]["v_y_m_s"] == pytest.approx(TABLE4_MEAN["ongoing"]["v_y_m_s"], abs=1e-3)
    assert t4["spent"]["q_deg_s"] == pytest.approx(TABLE4_MEAN["spent"]["q_deg_s"], abs=1e-3)
    for b in pc.BODIES:
        assert t4[b]["v_z_m_s"] == pytest.approx(TABLE4_MEAN[b]["v_z_m_s"], abs=3e-3)


def _cbi_gravity(transforms):
    r = pc.Run([pc.disturbance(0.0), *transforms])
    d = [r.dof(b, rest_start=True) for b in range(2)]
    return np.array([(1582.6 * d[0][k] + 3200 * d[1][k]) / 4782.6 for k in pc.DOF[:3]]) / r.t


def test_paper_gravity_is_that_of_the_mirrored_position():
    """Lead (c): the paper's gravity in CBI, (spent v_x, spent v_y, common v_z)/t_q, is 6.5 deg
    from ours with Table 1 as printed and 0.14 deg from ours with Z_I's sign reversed."""
    c = (1582.6 * TABLE4_MEAN["ongoing"]["v_z_m_s"] + 3200 * TABLE4_MEAN["spent"]["v_z_m_s"]) / 4782.6
    tq = 0.15251756737159805
    g_paper = np.array([TABLE4_MEAN["spent"]["v_x_m_s"], TABLE4_MEAN["spent"]["v_y_m_s"], c]) / tq

    def angle(g):
        return math.degrees(math.acos(g @ g_paper / np.linalg.norm(g) / np.linalg.norm(g_paper)))

    assert 6.0 < angle(_cbi_gravity([])) < 7.0
    assert angle(_cbi_gravity([pc.flip_position_z])) < 0.3


def test_frequency_in_hz_reading_is_rejected():
    """Interpretation 3: f_S in Hz in cos(f_S t) stretches the quarter period to 0.96 s and gives
    v_R ~ 6 m/s; the paper's v_R is 0.975 and its v_x = g t_q needs t_q = 0.1525 s."""
    m = pc.Run([pc.disturbance(0.0), pc.frequency_in_hz]).metrics()
    assert m["quarter_period_s"] > 0.9 and m["relative_velocity_m_s"] > 5.0
