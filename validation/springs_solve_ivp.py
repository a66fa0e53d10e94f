"""An independent second engine for the compression-driven spring models (issue 13 item 5).

    .venv/bin/python validation/springs_solve_ivp.py [--markdown validation/out/springs_solve_ivp.md]

Written from the equations of docs/validation.md Sec. 4.1 (eqs P1-P4) and Sec. 2.1 of the paper,
not from the kernel nor from ``sepengine.springs``: it reads a ``SeparationCase`` (nominal values)
and integrates it with scipy's ``solve_ivp`` (DOP853, rtol 1e-12) with every spring's detachment
(and re-engagement) an event of the integrator, on a formulation that shares nothing with the
engine's but the physics:

* each body's state is its CG position X and velocity V in CBI axes (Newton in the inertial frame,
  not eq (4)'s body-axis velocity), its attitude as the rotation matrix R (body -> CBI, dR/dt =
  R [omega]x, not eq (6)'s Euler angles) and its body rates omega (Euler's equation, eq 5);
* the Euler angles are extracted from T_LB = R^T T_LB0 only for the output, with T_LB built as
  R_z(phi) R_x(psi) R_y(theta) from elementary rotations (not eq (10)'s entries);
* the force curve is scipy's ``PchipInterpolator`` object itself (the engine evaluates its own
  copy of the coefficients by Horner's rule).

Gravity is off (the engine's gravity is validated separately: free fall against DOP853, tidal
bounds, Sec. 1).  ``compare(case)`` runs both and returns, per reported output at spring release
and at the end of the coast, the two values and the relative difference |a - b| / max(|b|, floor)
with the convergence study's floors (0.01 m/s, 0.01 m, 0.1 deg/s, 0.01 deg) for quantities that are
~0.  ``tests/engine/test_second_engine.py`` requires 1e-6; the printed table is in
docs/validation.md (Sec. 4.2).
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp
from scipy.interpolate import PchipInterpolator

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sepengine.case import SeparationCase

#: eq (P4)'s smoothing speed, m/s (docs/validation.md Sec. 4.1)
V_EPS = 0.01
RTOL = 1e-12
_DEG = 180.0 / math.pi
FLOORS = {"_m_s": 1e-2, "_deg_s": 1e-1, "_deg": 1e-2, "_m": 1e-2, "_s": 0.0}


def _rx(a: float) -> np.ndarray:  # passive elementary rotations
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])


def _ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


def t_lpi_to_body(psi: float, theta: float, phi: float) -> np.ndarray:
    """Pitch theta about Y, then yaw psi about the new X, then roll phi about Z (the paper's Sec. 2.2)."""
    return _rz(phi) @ _rx(psi) @ _ry(theta)


def _skew(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


@dataclass
class Model:
    """A case's nominal constants, from the schema."""

    model: str
    mass: np.ndarray  # (2,)
    inertia: np.ndarray  # (2, 3, 3)
    x0: np.ndarray  # (2, 3) CG positions from the combined CG
    v0: np.ndarray  # (2, 3) CBI velocities
    w0: np.ndarray  # (2, 3) body rates
    t_lb0: np.ndarray
    arms: np.ndarray  # (2, n, 3) spring seats from each CG, body axes
    enabled: np.ndarray  # (n,) bool
    housing_spent: np.ndarray  # (n,) bool
    laws: list[Callable[[float], float]]
    mu: np.ndarray  # (n,)
    free_length: np.ndarray  # (n,)
    coast_s: float


def build(case: SeparationCase) -> Model:
    if case.integration.gravity:
        raise ValueError("the second engine integrates without gravity (integration.gravity = false)")
    sp = case.springs
    if sp.model not in ("contact", "plunger"):
        raise ValueError("the second engine has the compression-driven models only")
    bodies = (case.bodies.ongoing, case.bodies.spent)
    mass = np.array([b.mass_kg.nominal for b in bodies])
    inertia = np.array([b.inertia_tensor_kg_m2() for b in bodies])
    cg = np.array([[b.cg_x_m.nominal, b.cg_y_m.nominal, b.cg_z_m.nominal] for b in bodies])
    c = (mass[:, None] * cg).sum(axis=0) / mass.sum()
    # body z is forward: a station s lies at z = Z_CG - s (case.py)
    x0 = np.array([[g[0] - c[0], g[1] - c[1], c[2] - g[2]] for g in cg])
    m = case.mission
    rates = np.radians([m.r_deg_s.nominal, m.q_deg_s.nominal, m.p_deg_s.nominal])
    axis = np.asarray(m.disturbance_axis, float)
    w0 = np.array([rates + math.radians(m.disturbance_rate_deg_s.nominal) * axis] * 2)
    v0 = np.array([np.cross(rates, x) for x in x0])  # the combined body's rotation carries each CG
    n = sp.count
    arms = np.zeros((2, n, 3))
    for j in range(n):
        rad = sp.spring_value(j, "radius_m")
        az = math.radians(sp.azimuth_deg(j))
        for b, station in enumerate((sp.station_ongoing_m, sp.station_spent_m)):
            arms[b, j] = (rad * math.cos(az) - cg[b, 0], -rad * math.sin(az) - cg[b, 1], cg[b, 2] - station)
    laws: list[Callable[[float], float]] = []
    for j in range(n):
        table = sp.spring_curve(j)
        if table is None:
            k = sp.spring_value(j, "stiffness_n_per_m")
            laws.append(lambda x, k=k: k * x)
        else:
            pc = PchipInterpolator(*np.array(table, float).T, extrapolate=True)
            f = sp.spring_value(j, "force_curve_scale")
            laws.append(lambda x, pc=pc, f=f: f * float(pc(x)))
    housing_spent = np.array([sp.spring_housing(j) == "spent" for j in range(n)])
    seats = x0[:, None, :] + arms  # t = 0: body axes = CBI axes
    xi = np.array([sp.spring_value(j, "stroke_m") for j in range(n)])
    if sp.model == "contact":
        length0 = np.linalg.norm(seats[0] - seats[1], axis=-1)
    else:  # eq (P1) at t = 0, both roll axes along z: s = the axial seat distance, whichever the housing
        length0 = seats[0, :, 2] - seats[1, :, 2]
    return Model(sp.model, mass, inertia, x0, v0, w0, t_lpi_to_body(*np.radians(
        [m.psi_deg.nominal, m.theta_deg.nominal, m.phi_deg.nominal])), arms,
        np.array([sp.spring_enabled(j) for j in range(n)]), housing_spent, laws,
        np.array([sp.spring_value(j, "pad_friction_coefficient") for j in range(n)]), length0 + xi,
        case.integration.coast_duration_s)


def _unpack(y: np.ndarray, b: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    o = 18 * b
    return y[o:o + 3], y[o + 3:o + 6], y[o + 6:o + 15].reshape(3, 3), y[o + 15:o + 18]


def _geometry(md: Model, y: np.ndarray, j: int) -> tuple[float, np.ndarray, np.ndarray, int]:
    """Spring j's compression, the point where its force acts on each body (contact: the seats;
    plunger: the contact point C of eq P1 on both) and its line (unit, pointing at the ongoing body
    for contact, the housing axis u for plunger); and the housing body (plunger)."""
    x = [_unpack(y, b)[0] for b in range(2)]
    r = [_unpack(y, b)[2] for b in range(2)]
    seat = [x[b] + r[b] @ md.arms[b, j] for b in range(2)]
    if md.model == "contact":
        d = seat[0] - seat[1]
        length = float(np.linalg.norm(d))
        return md.free_length[j] - length, np.array(seat), d / length, -1
    h = 1 if md.housing_spent[j] else 0
    pad = 1 - h
    u = r[h][:, 2] if h == 1 else -r[h][:, 2]
    nrm = r[pad][:, 2]
    s = float(nrm @ (seat[pad] - seat[h]) / (nrm @ u))  # eq (P1)
    point = seat[h] + s * u
    return md.free_length[j] - s, np.array([point, point]), u, h


def rhs(t: float, y: np.ndarray, md: Model, engaged: np.ndarray) -> np.ndarray:
    force = np.zeros((2, 3))
    moment = np.zeros((2, 3))  # about each CG, CBI axes
    x = [_unpack(y, b)[0] for b in range(2)]
    for j in np.flatnonzero(engaged):
        c, points, line, h = _geometry(md, y, j)
        push = md.laws[j](c)
        if md.model == "contact":
            on = [push * line, -push * line]  # the ongoing seat is pushed away from the spent one
        else:
            pad = 1 - h
            f_pad = push * line  # eq (P2)
            if md.mu[j] != 0.0:  # eqs (P3)-(P4)
                vel = []
                for b in range(2):
                    _, v, rot, w = _unpack(y, b)
                    vel.append(v + np.cross(rot @ w, points[b] - x[b]))
                slip = vel[pad] - vel[h]
                slip = slip - (line @ slip) * line
                f_pad = f_pad - md.mu[j] * push * slip / math.sqrt(slip @ slip + V_EPS * V_EPS)
            on = [None, None]
            on[pad] = f_pad
            on[h] = -f_pad
        for b in range(2):
            force[b] += on[b]
            moment[b] += np.cross(points[b] - x[b], on[b])
    out = np.empty_like(y)
    for b in range(2):
        o = 18 * b
        _, v, rot, w = _unpack(y, b)
        out[o:o + 3] = v
        out[o + 3:o + 6] = force[b] / md.mass[b]
        out[o + 6:o + 15] = (rot @ _skew(w)).ravel()
        iw = md.inertia[b] @ w
        out[o + 15:o + 18] = np.linalg.solve(md.inertia[b], rot.T @ moment[b] - np.cross(w, iw))
    return out


def _events(md: Model, engaged: np.ndarray) -> list[Callable[..., float]]:
    evs = []
    for j in range(len(engaged)):
        if not md.enabled[j]:
            continue

        def g(t: float, y: np.ndarray, *_: object, j: int = j) -> float:  # solve_ivp passes args too
            return _geometry(md, y, j)[0]

        g.terminal = True  # type: ignore[attr-defined]
        g.direction = -1.0 if engaged[j] else 1.0  # type: ignore[attr-defined]
        g.spring = j  # type: ignore[attr-defined]
        evs.append(g)
    return evs


def integrate(md: Model, rtol: float = RTOL) -> dict[str, Any]:
    """The run: from t = 0 to the last detachment (the release), then the coast; every detachment
    and re-engagement an event."""
    y = np.concatenate([np.concatenate([md.x0[b], md.v0[b], np.eye(3).ravel(), md.w0[b]]) for b in range(2)])
    engaged = md.enabled.copy()
    t = 0.0
    t_release = None
    y_release = None
    n_events = 0
    t_end = math.inf
    nfev = 0
    while True:
        if t_release is None and not engaged.any():
            t_release, y_release = t, y.copy()
            t_end = t + md.coast_s
            if md.coast_s == 0.0:
                break
        horizon = t + 10.0 if t_release is None else t_end
        evs = _events(md, engaged)
        sol = solve_ivp(rhs, (t, horizon), y, method="DOP853", rtol=rtol, atol=rtol * 1e-3, args=(md, engaged),
                        events=evs)
        nfev += sol.nfev
        if sol.status == -1:
            raise RuntimeError(sol.message)
        if sol.status == 1:  # an event
            hit = [k for k, te in enumerate(sol.t_events) if len(te)]
            k = hit[0]
            t, y = float(sol.t_events[k][0]), sol.y_events[k][0].copy()
            engaged[evs[k].spring] = not engaged[evs[k].spring]  # type: ignore[attr-defined]
            n_events += 1
            continue
        t, y = float(sol.t[-1]), sol.y[:, -1].copy()
        break
    assert y_release is not None and t_release is not None
    return {"release": outputs(md, y_release), "final": outputs(md, y), "release_time_s": t_release,
            "events": n_events, "nfev": nfev}


def outputs(md: Model, y: np.ndarray) -> dict[str, float]:
    """The engine's output vocabulary (sepengine.results.dof, eqs 18-20) from a state."""
    out: dict[str, float] = {}
    dofs = ("v_x_m_s", "v_y_m_s", "v_z_m_s", "x_m", "y_m", "z_m", "r_deg_s", "q_deg_s", "p_deg_s",
            "psi_deg", "theta_deg", "phi_deg")
    xs, vs, ws = [], [], []
    for b, body in enumerate(("ongoing", "spent")):
        x, v, rot, w = _unpack(y, b)
        t_lb = rot.T @ md.t_lb0
        psi = math.asin(-t_lb[2, 1])
        theta = math.atan2(t_lb[2, 0], t_lb[2, 2])
        phi = math.atan2(t_lb[0, 1], t_lb[1, 1])
        vals = [*v, *x, *(w * _DEG), psi * _DEG, theta * _DEG, phi * _DEG]
        out.update({f"{body}.{d}": float(val) for d, val in zip(dofs, vals)})
        out[f"body_rate_deg_s.{body}"] = float(np.linalg.norm(w) * _DEG)
        xs.append(x)
        vs.append(v)
        ws.append(w)
    out["relative_velocity_m_s"] = float(np.linalg.norm(vs[0] - vs[1]))
    out["relative_distance_m"] = float(np.linalg.norm(xs[0] - xs[1]))
    return out


def _floor(name: str) -> float:
    for suffix in ("_m_s", "_deg_s", "_deg", "_m", "_s"):
        if name.endswith(suffix):
            return FLOORS[suffix]
    return 0.0


def compare(case: SeparationCase, step: float = 0.0025) -> list[dict[str, Any]]:
    """Rows (quantity, second engine, engine, relative difference) at release and at the end."""
    from sepengine.batch import pack
    from sepengine.results import outputs as engine_outputs
    from sepengine.results import release_outputs
    from sepengine.separation import simulate

    ref = integrate(build(case))
    a = pack(case)
    res = simulate(a.params, a.springs, a.points, step)
    if res.status[0] != 0:
        raise RuntimeError(f"engine status {res.status[0]}")
    eng = {"release": release_outputs(a.params, res), "final": engine_outputs(a.params, res)}
    rows = []
    for when in ("release", "final"):
        for q, v in ref[when].items():
            e = float(eng[when][q][0])
            rows.append({"quantity": f"{when}: {q}", "second_engine": v, "engine": e,
                         "rel_diff": abs(e - v) / max(abs(v), _floor(q))})
    t = float(res.release_time_s[0])
    rows.append({"quantity": "release_time_s", "second_engine": ref["release_time_s"], "engine": t,
                 "rel_diff": abs(t - ref["release_time_s"]) / ref["release_time_s"]})
    rows.append({"quantity": "detachments located", "second_engine": float(ref["events"]),
                 "engine": float(res.events[0]), "rel_diff": float(ref["events"] != res.events[0])})
    return rows


def validation_cases() -> dict[str, SeparationCase]:
    """3-D cases, gravity off: off-axis CGs, products of inertia, initial rates, a 0.3 s coast;
    plungers with housings in both bodies (friction 0 and 0.3), contact springs with a measured-style
    curve (one spring with its own), asymmetric strokes so that the springs leave one by one."""
    curve = [(0.0, 40.0), (0.02, 230.0), (0.04, 410.0), (0.06, 600.0), (0.08, 860.0), (0.1, 1210.0), (0.12, 1700.0)]
    base = {
        "name": "second_engine",
        "mission": {"position_eci_m": [-5.04096e6, 4.2639e6, -3.63485e5], "psi_deg": 1.06252, "theta_deg": 142.173,
                    "phi_deg": -0.0716475, "r_deg_s": 0.5, "q_deg_s": -0.3, "p_deg_s": 1.0,
                    "disturbance_rate_deg_s": 2.0},
        "launch_site": {"longitude_deg": 80.23621, "geodetic_latitude_deg": 13.73204, "azimuth_deg": 102.0},
        "bodies": {
            "ongoing": {"mass_kg": 1582.6, "cg_x_m": 0.01, "cg_y_m": 0.0182, "cg_z_m": 5.8042, "ixx_kg_m2": 663.0,
                        "iyy_kg_m2": 769.0, "izz_kg_m2": 809.0, "ixy_kg_m2": -24.0, "ixz_kg_m2": -7.0,
                        "iyz_kg_m2": 11.0},
            "spent": {"mass_kg": 3200.0, "cg_x_m": -0.0727, "cg_y_m": 0.0446, "cg_z_m": 12.258, "ixx_kg_m2": 32741.0,
                      "iyy_kg_m2": 32416.0, "izz_kg_m2": 3734.0, "ixy_kg_m2": -17.0, "ixz_kg_m2": 179.0,
                      "iyz_kg_m2": -414.0},
        },
        "springs": {"count": 8, "stiffness_n_per_m": 14000.0, "stroke_m": 0.0938, "radius_m": 0.5,
                    "station_ongoing_m": 7.0, "station_spent_m": 7.1},
        "integration": {"step": 0.0025, "gravity": False, "coast_duration_s": 0.3},
    }
    strokes = [{"index": j, "stroke_m": 0.0938 * (1.0 + 0.03 * ((3 * j) % 8 - 3.5) / 3.5)} for j in range(8)]

    def make(model: str, **springs: Any) -> SeparationCase:
        d = {k: (dict(v) if isinstance(v, dict) else v) for k, v in base.items()}
        d["springs"] = {**base["springs"], "model": model, **springs}
        return SeparationCase.model_validate(d)

    housings = [{**o, "housing": "ongoing"} if o["index"] in (1, 4) else o for o in strokes]
    return {
        "plunger": make("plunger", overrides=housings),
        "plunger, pad friction 0.3": make("plunger", overrides=housings, pad_friction_coefficient=0.3),
        "contact, force curve": make("contact", stiffness_n_per_m=None, force_curve=curve,
                                     overrides=strokes[:3] + [{"index": 3, "force_curve": [(0.0, 0.0), (0.05, 500.0),
                                                                                          (0.12, 1300.0)]}]
                                     + strokes[4:]),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--markdown", help="also write the tables here")
    args = ap.parse_args()
    lines = []
    for name, case in validation_cases().items():
        rows = compare(case)
        worst = max(rows, key=lambda r: r["rel_diff"])
        lines.append(f"\n**{name}** (largest difference {worst['rel_diff']:.1e}, {worst['quantity']})\n")
        lines.append("| quantity | second engine (solve_ivp DOP853, rtol 1e-12) | engine (RK4, step 0.0025 t_q) | "
                     "rel. difference |")
        lines.append("|---|---|---|---|")
        for r in rows:
            lines.append(f"| {r['quantity']} | {r['second_engine']:.13g} | {r['engine']:.13g} | {r['rel_diff']:.1e} |")
    text = "\n".join(lines)
    print(text)
    if args.markdown:
        Path(args.markdown).write_text(text.lstrip() + "\n")


if __name__ == "__main__":
    main()
