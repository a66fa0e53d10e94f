"""The nominal run of one case: the JSON-ready report shared by ``sepengine run --json`` and the
service's ``results`` (same keys, same numbers)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from . import __version__
from . import layout as L
from .batch import pack
from .case import SeparationCase
from .frames import position_geodesy
from .results import history_table, outputs, release_outputs, to_body_point
from .separation import history_capacity, simulate
from .springs import quarter_period_s, reduced_mass_kg
from .stepping import StepChoice, choose_step

#: Largest time history one nominal run keeps (rows of 25 floats).
MAX_HISTORY_ROWS = 200_000

_DEG = 180.0 / math.pi


def _f(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def _state(o: dict[str, np.ndarray], body: str) -> dict[str, float | None]:
    return {name: _f(o[f"{body}.{name}"][0]) for name in L.DOF_NAMES}


def run_nominal(case: SeparationCase, *, history: bool = True, step_choice: StepChoice | None = None) -> dict[str, Any]:
    """Integrate the nominal case; return status, metrics, final/release states and (optionally)
    the decimated time history as columns.  The step is ``step_choice``'s (``stepping.choose_step``,
    made here when not given): the report's ``engine`` says which step and its estimated error."""
    choice = choose_step(case) if step_choice is None else step_choice
    case = choice.case
    arrays = pack(case)
    integ = case.integration
    assert integ.step is not None  # choice.case carries the chosen step
    names = [p.name for p in case.critical_pairs]
    rows = 0
    if history:
        tq = float(quarter_period_s(arrays.springs[:, :, L.S_K], arrays.springs[:, :, L.S_ENABLED],
                                    reduced_mass_kg(arrays.params[:, L.B_MASS],
                                                    arrays.params[:, L.N_BODY_PARAMS + L.B_MASS]))[0])
        rows = history_capacity(integ.step, integ.coast_duration_s / tq, integ.output_every, case.springs.count)
        if rows > MAX_HISTORY_ROWS:
            raise ValueError(
                f"integration.output_every: the time history would hold {rows} rows (limit {MAX_HISTORY_ROWS}); "
                "raise output_every or shorten the coast"
            )
    res = simulate(arrays.params, arrays.springs, arrays.points, integ.step, integ.output_every, rows,
                   envelopes=arrays.envelopes)
    code = int(res.status[0])
    out = outputs(arrays.params, res, names)
    rel = release_outputs(arrays.params, res)
    m = case.mission
    geo = position_geodesy(np.array([m.position_eci_m]), np.array([m.time_since_launch_s]),
                           np.array([case.earth.equatorial_radius_m]), np.array([case.earth.polar_radius_m]),
                           np.array([case.earth.rotation_rate_rad_s]))
    metrics: dict[str, Any] = {
        "relative_velocity_m_s": _f(out["relative_velocity_m_s"][0]),
        "relative_distance_m": _f(out["relative_distance_m"][0]),
        "initial_distance_m": _f(out["initial_distance_m"][0]),
        "gap_m": _f(out["gap_m"][0]),
        "interface_opening_m": _f(out["interface_opening_m"][0]) if "interface_opening_m" in out else None,
        "quarter_period_s": _f(out["quarter_period_s"][0]),
        "release_time_s": _f(out["release_time_s"][0]),
        "end_time_s": _f(out["end_time_s"][0]),
        "body_rate_deg_s": {b: _f(out[f"body_rate_deg_s.{b}"][0]) for b in L.BODY_NAMES},
        "at_release": {
            "relative_velocity_m_s": _f(rel["relative_velocity_m_s"][0]),
            "relative_distance_m": _f(rel["relative_distance_m"][0]),
            "body_rate_deg_s": {b: _f(rel[f"body_rate_deg_s.{b}"][0]) for b in L.BODY_NAMES},
        },
        "recontact": bool(res.recontact[0]),
        "critical_points": {
            n: {
                "initial_m": _f(out[f"clearance.{n}.initial_m"][0]),
                "release_m": _f(out[f"clearance.{n}.release_m"][0]),
                "min_m": _f(out[f"clearance.{n}.min_m"][0]),
                "min_time_s": _f(out[f"clearance.{n}.min_time_s"][0]),
                "min_after_release_m": _f(out[f"clearance.{n}.min_after_release_m"][0]),
                "min_after_release_time_s": _f(out[f"clearance.{n}.min_after_release_time_s"][0]),
            }
            for n in names
        },
        "separation_point": {
            "altitude_m": _f(geo["altitude_m"][0]),
            "geodetic_latitude_deg": _f(geo["geodetic_latitude_rad"][0] * _DEG),
            "earth_longitude_deg": _f(geo["earth_longitude_rad"][0] * _DEG),
        },
    }
    if res.clearance is not None:
        metrics["envelope"] = envelope_metrics(case, arrays.params, res.clearance, code == L.STATUS_OK)
        metrics["recontact"] = bool(metrics["recontact"] or metrics["envelope"]["recontact"])
        min_state = envelope_state(arrays.params, res.clearance) if code == L.STATUS_OK else None
    report: dict[str, Any] = {
        "case": case.name,
        "method": "nominal",
        "status": L.STATUS_NAMES[code],
        "reason": None if code == L.STATUS_OK else L.STATUS_MESSAGES[code],
        "engine": {
            "version": __version__,
            "spring_model": case.springs.model,
            "step": integ.step,
            "steps": int(res.steps[0]),
            "events": int(res.events[0]),
            **choice.engine_fields(),
        },
        "metrics": metrics,
        "final_state": {b: _state(out, b) for b in L.BODY_NAMES},
        "release_state": {b: _state(rel, b) for b in L.BODY_NAMES},
    }
    if res.clearance is not None and min_state is not None:
        report["min_clearance_state"] = min_state
    if history and code == L.STATUS_OK:
        table = history_table(arrays.params, res, 0, arrays.points, names)
        report["timeseries"] = {k: [float(x) for x in v] for k, v in table.items()}
    return report


def _point(v: np.ndarray) -> dict[str, float | None]:
    return {"x_m": _f(v[0]), "y_m": _f(v[1]), "station_m": _f(v[2])}


def envelope_metrics(case: SeparationCase, params: np.ndarray, clr: np.ndarray, ok: bool) -> dict[str, Any]:
    """The envelope clearance of a nominal run (issue 15): the minimum over the stroke and coast,
    its time, the shapes that come closest, the witness points (CBI, and in the spent body's frame
    in the case's conventions: x, y from the geometric axis, station), the margin and whether the
    minimum is at or below it (a recontact)."""
    c = clr[0]
    margin = case.clearance_margin_m
    d = float(c[L.C_MIN]) if ok else math.nan
    out: dict[str, Any] = {
        "min_clearance_m": _f(d), "min_clearance_time_s": _f(c[L.C_TIME]) if ok else None,
        "initial_clearance_m": _f(c[L.C_INITIAL]) if ok else None, "margin_m": margin,
        "recontact": bool(ok and d <= margin), "evaluations": int(c[L.C_EVALS]) if math.isfinite(c[L.C_EVALS]) else 0,
        "shapes": None, "witness_cbi_m": None, "witness_spent_frame_m": None,
    }
    if not (ok and math.isfinite(d)):
        return out
    names = (case.bodies.ongoing.envelope, case.bodies.spent.envelope)
    out["shapes"] = {"ongoing": names[0][int(c[L.C_SHAPE_ONGOING])].name, "spent": names[1][int(c[L.C_SHAPE_SPENT])].name}
    wa = c[L.C_WITNESS_ONGOING:L.C_WITNESS_ONGOING + 3]
    wb = c[L.C_WITNESS_SPENT:L.C_WITNESS_SPENT + 3]
    out["witness_cbi_m"] = {"ongoing": dict(zip(("x_m", "y_m", "z_m"), (_f(x) for x in wa))),
                            "spent": dict(zip(("x_m", "y_m", "z_m"), (_f(x) for x in wb)))}
    y = c[None, L.C_STATE:L.C_STATE + L.N_STATE]
    out["witness_spent_frame_m"] = {
        "ongoing": _point(to_body_point(wa[None, :], y, params, L.SPENT)[0]),
        "spent": _point(to_body_point(wb[None, :], y, params, L.SPENT)[0]),
    }
    return out


def envelope_state(params: np.ndarray, clr: np.ndarray) -> dict[str, Any]:
    """Both bodies' 12 dof (output units, like ``final_state``) at the minimum envelope clearance."""
    from .results import dof

    o = dof(clr[:, L.C_STATE:L.C_STATE + L.N_STATE], params)
    return {b: _state(o, b) for b in L.BODY_NAMES}
