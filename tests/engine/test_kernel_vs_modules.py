"""The compiled kernel's right-hand side is the physics of the model modules.

For speed the kernels (sepengine/kernel/) evaluate eqs (4)-(17) fused over flat arrays; the model
modules (frames, gravity, springs, rigidbody) hold the same equations one model per module, as the
documented reference, and are checked against closed forms elsewhere.  Here the modules' batch
functions are composed in plain numpy into the 24-state derivative and compared with the kernel's
own `separation.rhs`, for both spring models, at states away from the initial one: a difference
beyond round-off means the two expressions of the physics have drifted apart.
"""

from __future__ import annotations

import numpy as np
import pytest

from sepengine import frames, gravity, rigidbody, springs
from sepengine import layout as L
from sepengine.batch import pack, tile
from sepengine.case import SeparationCase, inertia_tensor
from sepengine.examples import jeyakumar2006
from sepengine.separation import rhs, simulate


def _curve_law(s: np.ndarray):
    """F(c) (B, n) of the packed springs (B, n, cols): springs.curve_force_n on each spring's
    table, kappa c for a linear one; None when no spring has a table."""
    if not np.any(s[:, :, L.S_CURVE_N] > 0):
        return None

    def law(c: np.ndarray) -> np.ndarray:
        out = s[:, :, L.S_K] * c
        for b, j in zip(*np.nonzero(s[:, :, L.S_CURVE_N] > 0)):
            n = int(s[b, j, L.S_CURVE_N])
            rows = s[b, j, L.S_CURVE0:L.S_CURVE0 + L.N_CURVE_COLS * n].reshape(n, L.N_CURVE_COLS)
            out[b, j] = springs.curve_force_n(c[b, j], rows[:, 0], rows[:, 1:], s[b, j, L.S_FSCALE])
        return out

    return law


def _reference_rhs(t: float, y: np.ndarray, p: np.ndarray, s: np.ndarray, y0: np.ndarray) -> np.ndarray:
    """dy/dt from the model modules (batch numpy), all contact springs engaged."""
    nb = y.shape[0]
    lat_gc = frames.geocentric_latitude(p[:, L.LAT_GD], p[:, L.RE], p[:, L.RP])
    t_el = frames.t_eci_to_lpi(p[:, L.LON], lat_gc, p[:, L.AZ])
    t_lb0 = frames.t_lpi_to_body(p[:, L.PSI0], p[:, L.THETA0], p[:, L.PHI0])
    t_cbi_eci = frames.t_cbi_to_eci(t_el, t_lb0)
    masses = [p[:, L.BODY0 + b * L.N_BODY_PARAMS + L.B_MASS] for b in range(2)]
    m_red = springs.reduced_mass_kg(masses[0], masses[1])
    omega = springs.angular_frequency_rad_s(s[:, :, L.S_K], s[:, :, L.S_ENABLED], m_red)
    contact = p[:, L.SPRING_MODEL] == L.SPRING_MODEL_CONTACT
    bodies = []
    for b in range(2):
        o, po = 12 * b, L.BODY0 + b * L.N_BODY_PARAMS
        c = p[:, po:po + L.N_BODY_PARAMS]
        inertia = np.stack([inertia_tensor(*row[[L.B_IXX, L.B_IYY, L.B_IZZ, L.B_IXY, L.B_IXZ, L.B_IYZ]]) for row in c])
        t_lb = frames.t_lpi_to_body(y[:, o + L.PSI], y[:, o + L.THETA], y[:, o + L.PHI])
        t_cb = t_lb @ np.swapaxes(t_lb0, 1, 2)
        station = s[:, :, L.S_STATION_M if b == 0 else L.S_STATION_S]
        arms = springs.seat_arms_body_m(s[:, :, L.S_RADIUS], s[:, :, L.S_AZ], station,
                                        c[:, L.B_CGX], c[:, L.B_CGY], c[:, L.B_CGZ])
        bodies.append(dict(o=o, c=c, inertia=inertia, t_lb=t_lb, t_cb=t_cb, arms=arms))
    out = np.empty_like(y)
    seat_cbi = []
    for bd in bodies:
        pos = y[:, bd["o"] + L.X:bd["o"] + L.Z + 1]
        seat_cbi.append(pos[:, None, :] + np.einsum("bji,bkj->bki", bd["t_cb"], bd["arms"]))
    # free length = seat distance at t = 0 (both bodies at the initial attitude: T_CBI->body = I)
    # plus the stroke
    seat0 = [y0[:, bd["o"] + L.X:bd["o"] + L.Z + 1][:, None, :] + bd["arms"] for bd in bodies]
    free_length = np.linalg.norm(seat0[0] - seat0[1], axis=-1) + s[:, :, L.S_XI]
    curve_force = _curve_law(s)
    f_contact = springs.contact_force_cbi(seat_cbi[0], seat_cbi[1], s[:, :, L.S_K], free_length, s[:, :, L.S_ENABLED],
                                          curve_force)
    plunger = p[:, L.SPRING_MODEL] == L.SPRING_MODEL_PLUNGER
    # plungers: housing (seat, roll axis towards the other body) in the spent body or the ongoing one
    in_spent = (s[:, :, L.S_HOUSING] > 0.5)[..., None]
    roll = [bd["t_cb"][:, None, 2, :] for bd in bodies]  # each body's roll axis, CBI, (B, 1, 3)
    axis = np.where(in_spent, roll[1], -roll[0])
    f_pad, contact_point, _ = springs.plunger_force_cbi(
        np.where(in_spent, seat_cbi[1], seat_cbi[0]), axis,
        np.where(in_spent, seat_cbi[0], seat_cbi[1]), np.where(in_spent, roll[0], roll[1]),
        s[:, :, L.S_K], free_length, s[:, :, L.S_ENABLED], curve_force)
    # pad friction (eqs P3-P4) at the contact point, the spring's push as the normal load
    v_at_c = [springs.point_velocity_cbi(y[:, bd["o"] + L.VX:bd["o"] + L.VZ + 1], y[:, bd["o"] + L.R:bd["o"] + L.P + 1],
                                         bd["t_cb"], y[:, bd["o"] + L.X:bd["o"] + L.Z + 1], contact_point)
              for bd in bodies]
    slip = springs.pad_slip_cbi(np.where(in_spent, v_at_c[0], v_at_c[1]), np.where(in_spent, v_at_c[1], v_at_c[0]),
                                axis)
    f_pad = f_pad + springs.pad_friction_force_cbi(slip, np.sum(f_pad * axis, axis=-1), s[:, :, L.S_FRICTION])
    f_plunger = np.where(in_spent, f_pad, -f_pad)  # on the ongoing body
    for b, bd in enumerate(bodies):
        o, c = bd["o"], bd["c"]
        pos = y[:, o + L.X:o + L.Z + 1]
        r_eci = p[:, [L.RX, L.RY, L.RZ]] + p[:, [L.VX_ECI, L.VY_ECI, L.VZ_ECI]] * t + np.einsum("bij,bj->bi", t_cbi_eci, pos)
        g_eci = gravity.acceleration_eci(r_eci, p[:, L.MU], p[:, L.RE], p[:, L.J2], p[:, L.J3], p[:, L.J4])
        t_g = bd["t_lb"] @ t_el  # eq (11)
        force = c[:, L.B_MASS, None] * np.einsum("bij,bj->bi", t_g, g_eci)  # eq (12)
        moment = gravity.gradient_torque_body(np.einsum("bij,bj->bi", t_g, r_eci), p[:, L.MU], bd["inertia"])  # eq (13)
        sign = 1.0 if b == 0 else -1.0
        fp, mp = springs.paper_force_moment(np.full(nb, t), omega, s[:, :, L.S_K], s[:, :, L.S_XI],
                                            s[:, :, L.S_ENABLED], bd["arms"], sign)  # eqs (14)-(15)
        fc_body = sign * np.einsum("bij,bkj->bki", bd["t_cb"], f_contact)
        fc, mc = fc_body.sum(axis=1), np.cross(bd["arms"], fc_body).sum(axis=1)
        fq = sign * f_plunger.sum(axis=1)
        mq = np.cross(contact_point - pos[:, None, :], sign * f_plunger).sum(axis=1)
        fq, mq = np.einsum("bij,bj->bi", bd["t_cb"], fq), np.einsum("bij,bj->bi", bd["t_cb"], mq)
        force += np.where(plunger[:, None], fq, np.where(contact[:, None], fc, fp))
        moment += np.where(plunger[:, None], mq, np.where(contact[:, None], mc, mp))
        out[:, o:o + 12] = rigidbody.body_derivative(  # eqs (4)-(6)
            np.ascontiguousarray(y[:, o:o + 3]), np.ascontiguousarray(y[:, o + L.R:o + L.P + 1]),
            np.ascontiguousarray(y[:, o + L.PSI:o + L.PHI + 1]), np.ascontiguousarray(bd["t_cb"]),
            np.ascontiguousarray(force), np.ascontiguousarray(moment), np.ascontiguousarray(c[:, L.B_MASS]),
            np.ascontiguousarray(bd["inertia"]))
    return out


#: A measured-style curve (preload, stiffening) through the paper's 9360 N/m near the stroke.
_CURVE = [(0.0, 40.0), (0.03, 320.0), (0.06, 600.0), (0.09, 880.0), (0.12, 1250.0)]


def _model_case(model: str) -> SeparationCase:
    d = jeyakumar2006().model_dump()
    name, _, law = model.partition("_")
    d["springs"]["model"] = name
    if law.endswith("friction"):  # a common coefficient and one spring's own
        law = law.removesuffix("friction").rstrip("_")
        d["springs"]["pad_friction_coefficient"] = 0.3
        d["springs"]["overrides"] = [{"index": 4, "pad_friction_coefficient": 0.05}]
    if law == "curve":
        d["springs"].update(stiffness_n_per_m=None, force_curve=_CURVE)
        d["springs"]["overrides"] = d["springs"].get("overrides", []) + [
            {"index": 5, "force_curve": [(0.0, 0.0), (0.05, 500.0), (0.1, 990.0)]}]
    if name == "plunger":  # housings in both bodies
        d["springs"]["overrides"] = d["springs"].get("overrides", []) + [{"index": 2, "housing": "ongoing"},
                                                                         {"index": 7, "housing": "ongoing"}]
    return SeparationCase.model_validate(d)


@pytest.mark.parametrize("model", ["paper", "contact", "contact_curve", "plunger", "plunger_curve",
                                   "plunger_friction", "plunger_curve_friction"])
def test_kernel_rhs_is_the_modules_physics(model: str) -> None:
    case = _model_case(model)
    arrays = tile(pack(case), 8)
    rng = np.random.default_rng(3)
    # disperse the cases a little so every term is exercised off its nominal
    arrays.params[1:, L.BODY0 + L.B_CGX] += rng.normal(0, 0.01, 7)
    arrays.params[1:, L.BODY0 + L.N_BODY_PARAMS + L.B_IXY] += rng.normal(0, 200, 7)
    arrays.springs[1:, :, L.S_K] *= rng.uniform(0.95, 1.05, (7, case.springs.count))
    arrays.springs[1:, :, L.S_FSCALE] *= np.random.default_rng(4).uniform(0.95, 1.05, (7, case.springs.count))
    y0 = simulate(arrays.params, arrays.springs, arrays.points, 0.1).y0
    y = y0.copy()
    # a state mid-stroke: moved, turned and spinning, the springs still compressed
    y[:, [L.Z, 12 + L.Z]] += np.array([0.03, -0.015])
    y[:, [L.X, L.Y, 12 + L.X, 12 + L.Y]] += rng.normal(0, 2e-3, (8, 4))
    y[:, [L.VZ, 12 + L.VZ]] += np.array([0.4, -0.2])
    y[:, [L.VX, L.VY, 12 + L.VX, 12 + L.VY]] += np.random.default_rng(5).normal(0, 0.01, (8, 4))  # pads slip
    y[:, [L.R, L.Q, L.P, 12 + L.R, 12 + L.Q, 12 + L.P]] += rng.normal(0, 0.03, (8, 6))
    y[:, [L.PSI, L.THETA, L.PHI, 12 + L.PSI, 12 + L.THETA, 12 + L.PHI]] += rng.normal(0, 0.01, (8, 6))
    t = 0.05
    kernel = rhs(t, y, arrays.params, arrays.springs)
    reference = _reference_rhs(t, y, arrays.params, arrays.springs, y0)
    scale = np.max(np.abs(reference), axis=0)
    scale = np.where(scale > 0.0, scale, 1.0)
    assert np.max(np.abs(kernel - reference) / scale) < 1e-12
