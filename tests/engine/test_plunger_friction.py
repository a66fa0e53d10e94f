"""Coulomb friction at the plunger pads (issue 13 item 1; springs.pad_friction_force_cbi, eqs P3-P4
of docs/validation.md Sec. 4.1).

The friction force -mu N w_perp / sqrt(|w_perp|^2 + v_eps^2) acts on the pad body at the contact
point and its opposite on the housing body, so it exchanges no momentum; its power on the pair is
-mu N |w_perp|^2 / sqrt(...) <= 0, so it only dissipates.  The energy balance is checked on the
kernel's own per-step history with the model functions of springs.py: the change of kinetic plus
spring energy equals the integral of the friction power plus that of the frictionless model's own
small non-conservative term (its push is along the housing axis, not the pad normal).
"""

from __future__ import annotations

import numpy as np
import pytest
from enginecases import M_ONGOING, base_dict, make_case, merge, momenta_cbi, run
from pydantic import ValidationError

from sepengine import batch, frames, springs
from sepengine import layout as L
from sepengine.case import SeparationCase, inertia_tensor, validation_problems
from sepengine.separation import simulate

#: A 3-D case: off-axis CGs, products of inertia, initial rates; gravity off (enginecases).
_BODIES = {"ongoing": {"cg_x_m": 0.01, "cg_y_m": 0.0182, "ixy_kg_m2": -24.0, "ixz_kg_m2": -7.0, "iyz_kg_m2": 11.0},
           "spent": {"cg_x_m": -0.0727, "cg_y_m": 0.0446, "ixy_kg_m2": -17.0, "ixz_kg_m2": 179.0, "iyz_kg_m2": -414.0}}
_MISSION = {"r_deg_s": 0.5, "q_deg_s": -0.3, "p_deg_s": 1.0}


def _case(mu: float, **springs_patch: object) -> SeparationCase:
    return make_case("plunger", mission=_MISSION, bodies=_BODIES,
                     springs={"pad_friction_coefficient": mu,
                              "overrides": [{"index": 1, "housing": "ongoing"}, {"index": 6, "housing": "ongoing"}],
                              **springs_patch},
                     integration={"coast_duration_s": 0.05})


def _powers(a: batch.CaseArrays, res, rows: np.ndarray):
    """Kinetic + spring energy, friction power and the frictionless model's non-conservative power
    at each history row (n, 25), from the model functions (springs.py, frames.py, rigidbody.py)."""
    p, s = a.params[0], a.springs[0]
    y = rows[:, 1:]
    n = y.shape[0]
    pp = np.repeat(p[None], n, axis=0)
    ss = np.repeat(s[None], n, axis=0)
    bodies = []
    for b in range(2):
        o, c = 12 * b, p[L.BODY0 + b * L.N_BODY_PARAMS:]
        t_cb = frames.t_cbi_to_body(y[:, o + L.PSI], y[:, o + L.THETA], y[:, o + L.PHI],
                                    pp[:, L.PSI0], pp[:, L.THETA0], pp[:, L.PHI0])
        station = ss[:, :, L.S_STATION_M if b == 0 else L.S_STATION_S]
        arms = springs.seat_arms_body_m(ss[:, :, L.S_RADIUS], ss[:, :, L.S_AZ], station, np.full(n, c[L.B_CGX]),
                                        np.full(n, c[L.B_CGY]), np.full(n, c[L.B_CGZ]))
        pos = y[:, o + L.X:o + L.Z + 1]
        inertia = inertia_tensor(*c[[L.B_IXX, L.B_IYY, L.B_IZZ, L.B_IXY, L.B_IXZ, L.B_IYZ]])
        bodies.append(dict(o=o, m=c[L.B_MASS], inertia=inertia, t_cb=t_cb, pos=pos,
                           seat=pos[:, None, :] + np.einsum("bji,bkj->bki", t_cb, arms)))
    y0 = res.y0[0]
    # the free length is the kernel's: the seat distance at t = 0 (history row 0, T_CBI->body = 1)
    # plus the stroke
    t0 = frames.t_cbi_to_body(y0[None, L.PSI], y0[None, L.THETA], y0[None, L.PHI], p[None, L.PSI0], p[None, L.THETA0],
                              p[None, L.PHI0])
    assert np.allclose(t0, np.eye(3), atol=1e-15)
    first = [bd["seat"][0] for bd in bodies]
    free = np.linalg.norm(first[0] - first[1], axis=-1) + s[:, L.S_XI]
    in_spent = (ss[:, :, L.S_HOUSING] > 0.5)[..., None]
    roll = [bd["t_cb"][:, None, 2, :] for bd in bodies]
    u = np.where(in_spent, roll[1], -roll[0])
    nrm = np.where(in_spent, roll[0], roll[1])
    f_pad, point, comp = springs.plunger_force_cbi(np.where(in_spent, bodies[1]["seat"], bodies[0]["seat"]), u,
                                                   np.where(in_spent, bodies[0]["seat"], bodies[1]["seat"]), nrm,
                                                   ss[:, :, L.S_K], free[None, :], ss[:, :, L.S_ENABLED])
    on = comp > 0.0  # engaged (a released spring stays off: no recontact, asserted by the caller)
    load = np.where(on, np.sum(f_pad * u, axis=-1), 0.0)
    vel = [springs.point_velocity_cbi(y[:, bd["o"] + L.VX:bd["o"] + L.VZ + 1], y[:, bd["o"] + L.R:bd["o"] + L.P + 1],
                                      bd["t_cb"], bd["pos"], point) for bd in bodies]
    w = np.where(in_spent, vel[0], vel[1]) - np.where(in_spent, vel[1], vel[0])  # pad minus housing at C
    f_t = springs.pad_friction_force_cbi(springs.pad_slip_cbi(np.where(in_spent, vel[0], vel[1]),
                                                              np.where(in_spent, vel[1], vel[0]), u),
                                         load, ss[:, :, L.S_FRICTION])
    p_friction = np.sum(f_t * w, axis=(1, 2))
    # the push load u at C does F u.w; the spring's energy falls at F ds/dt = F n.w / n.u
    p_model = np.sum(load * (np.sum(u * w, -1) - np.sum(nrm * w, -1) / np.sum(nrm * u, -1)), axis=1)
    kinetic = sum(0.5 * bd["m"] * np.sum(y[:, bd["o"] + L.VX:bd["o"] + L.VZ + 1] ** 2, axis=1)
                  + 0.5 * np.einsum("ni,ij,nj->n", y[:, bd["o"] + L.R:bd["o"] + L.P + 1], bd["inertia"],
                                    y[:, bd["o"] + L.R:bd["o"] + L.P + 1]) for bd in bodies)
    spring = np.sum(np.where(on, 0.5 * ss[:, :, L.S_K] * comp ** 2, 0.0), axis=1)
    return kinetic + spring, p_friction, p_model


def _trapezoid(t: np.ndarray, f: np.ndarray) -> float:
    return float(np.sum(0.5 * (f[1:] + f[:-1]) * np.diff(t)))


def _balance(mu: float) -> tuple[float, float, float, float]:
    a, res = run(_case(mu), step=0.001, history_rows=8192)
    assert res.recontact[0] == 0 and res.events[0] == 12
    rows = res.history[0, :res.history_len[0]]
    assert rows.shape[0] == res.steps[0] + 1  # every step is a row
    energy, p_f, p_m = _powers(a, res, rows)
    return energy[-1] - energy[0], _trapezoid(rows[:, 0], p_f), _trapezoid(rows[:, 0], p_m), energy[0]


def test_friction_dissipates_the_integral_of_its_power():
    """Gravity off: Delta(kinetic + spring energy) = int P_friction dt + int P_model dt.  Trapezoid
    on the per-step history (h = 0.001 t_q): error ~ T h^2 max|P''| / 12.  Measured (mu = 0.3): the
    friction work -0.0179 J of the 499 J stored (the pads nearly stick: slip << v_eps, so little is
    dissipated), the model term -2.5e-4 J, the residual 2.3e-8 J (1.3e-6 of the friction work);
    without friction the model term is +0.0110 J and the residual 1.2e-8 J.  Tolerance 1e-4 of the
    friction work: a friction power dropped, doubled or of the other sign fails by 1e4."""
    d_e, w_f, w_m, e0 = _balance(0.3)
    assert w_f < -1e-5 * e0  # friction took out work, and not a rounding's worth
    assert d_e - w_m < 0.0  # the inequality: less energy than the frictionless balance allows
    assert abs(d_e - w_m - w_f) < 1e-4 * abs(w_f)
    # without friction the same balance holds with no friction term (the model term alone)
    d0, w0, m0, _ = _balance(0.0)
    assert w0 == 0.0
    assert abs(d0 - m0) < 1e-4 * abs(w_f)


def test_friction_conserves_momenta():
    """Equal and opposite at the same point: linear and angular momentum kept to 1e-10 of the impulse."""
    a, res = run(_case(0.3), step=0.0025)
    p0, l0 = momenta_cbi(res.y0[0], a.params)
    p1, l1 = momenta_cbi(res.y_final[0], a.params)
    impulse = M_ONGOING * abs(res.y_final[0, L.VZ] - res.y0[0, L.VZ])
    assert impulse > 500.0
    assert np.max(np.abs(p1 - p0)) < 1e-10 * impulse
    assert np.max(np.abs(l1 - l0)) < 1e-10 * impulse * 6.5


def test_friction_changes_the_tip_off_and_zero_friction_is_the_frictionless_model():
    """mu = 0, given explicitly (system and one spring) is the default bit for bit; mu = 0.3 moves
    the body rates at release by far more than the integration error (~1e-11)."""
    _, default = run(make_case("plunger", mission=_MISSION, bodies=_BODIES), step=0.0025)
    _, zero = run(make_case("plunger", mission=_MISSION, bodies=_BODIES,
                            springs={"pad_friction_coefficient": 0.0,
                                     "overrides": [{"index": 3, "pad_friction_coefficient": 0.0}]}), step=0.0025)
    assert default.y_release.tobytes() == zero.y_release.tobytes()
    assert default.release_time_s.tobytes() == zero.release_time_s.tobytes()
    _, rough = run(make_case("plunger", mission=_MISSION, bodies=_BODIES, springs={"pad_friction_coefficient": 0.3}),
                   step=0.0025)
    rates = [L.R, L.Q, L.P, 12 + L.R, 12 + L.Q, 12 + L.P]
    assert np.max(np.abs(rough.y_release[0, rates] - default.y_release[0, rates])) > 1e-4  # rad/s


def test_a_friction_case_is_not_run_by_a_kernel_without_friction():
    """A batch mixing the paper model (lane kernel) and plungers with and without pad friction:
    the automatic dispatch gives each friction case exactly the scalar kernel's bits.  If the lane
    kernel takes plungers, its eligibility must exclude springs.has_pad_friction (this fails if not)."""
    cases = [make_case("paper"), _case(0.3), _case(0.0), make_case("paper")]
    arrays = [batch.pack(c) for c in cases]
    width = max(x.springs.shape[2] for x in arrays)
    p = np.concatenate([x.params for x in arrays] * 5)
    s = np.concatenate([np.pad(x.springs, ((0, 0), (0, 0), (0, width - x.springs.shape[2]))) for x in arrays] * 5)
    q = np.concatenate([x.points for x in arrays] * 5)
    fric = springs.has_pad_friction(s)
    assert fric.tolist() == [False, True, False, False] * 5
    auto = simulate(p, s, q, 0.0025)
    scalar = simulate(p[fric], s[fric], q[fric], 0.0025, kernel="scalar")
    for name in ("y_release", "y_final", "release_time_s", "events", "steps", "status"):
        assert getattr(auto, name)[fric].tobytes() == getattr(scalar, name).tobytes(), name


@pytest.mark.parametrize(("patch", "field"), [
    ({"model": "contact", "pad_friction_coefficient": 0.2}, "springs.pad_friction_coefficient"),
    ({"model": "paper", "pad_friction_coefficient": {"nominal": 0.0, "tolerance": 0.1}},
     "springs.pad_friction_coefficient"),
    ({"model": "contact", "overrides": [{"index": 1, "pad_friction_coefficient": 0.2}]}, "springs.overrides"),
    ({"pad_friction_coefficient": -0.1}, "springs.pad_friction_coefficient"),
    ({"pad_friction_coefficient": {"nominal": 0.1, "tolerance": 0.2}}, "springs.pad_friction_coefficient"),
    ({"overrides": [{"index": 1, "pad_friction_coefficient": -0.2}]}, "springs.overrides.0.pad_friction_coefficient"),
])
def test_impossible_friction_is_refused_naming_the_field(patch, field):
    d = merge(base_dict("plunger"), {"springs": patch})
    with pytest.raises(ValidationError) as err:
        SeparationCase.model_validate(d)
    assert field in [pr["field"] for pr in validation_problems(err.value)]


def test_the_friction_coefficient_is_a_dispersible_parameter():
    case = _case(0.0, pad_friction_coefficient={"nominal": 0.2, "tolerance": 0.15})
    params = {prm.path: prm for prm in batch.parameters(case)}
    assert params["springs.pad_friction_coefficient"].sigma == pytest.approx(0.05)
    arrays = batch.tile(batch.pack(case), 2)
    batch.set_parameter(arrays, "springs.pad_friction_coefficient", np.array([0.2, 0.1]), 0.2)
    assert arrays.springs[1, :, L.S_FRICTION] == pytest.approx(np.full(12, 0.1))
    independent = case.model_copy(update={"spring_tolerances": "independent"})
    assert "springs.pad_friction_coefficient[11]" in [prm.path for prm in batch.parameters(independent)]
    assert "springs.pad_friction_coefficient" not in [prm.path for prm in batch.parameters(make_case("contact"),
                                                                                           dispersed_only=False)]
