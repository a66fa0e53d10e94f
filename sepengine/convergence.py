"""Step-size convergence study of the fixed-step RK4 integration (Jeyakumar & Nageswara Rao 2006,
Sec. 4 and Table 3).

The paper integrates with fixed steps of 0.1, 0.01 and 0.001 (time normalised by the spring
quarter period t_q) and tabulates the 12 dof of the ongoing body at spring release (Table 3).
:func:`convergence_study` does the same for any case and any ladder of steps, and measures each
step's error against a much finer reference run:

    err_q(h) = |x_q(h) - x_q(ref)| / max(|x_q(ref)|, floor_q)

with an absolute floor per unit (``DEFAULT_FLOORS``) so that quantities that are ~0 (a lateral
position, a small body rate) are judged on an absolute scale instead of a meaningless relative
one.  The observed order between successive steps is log(e_i / e_{i+1}) / log(h_i / h_{i+1}) on
the largest error.  The result is pure data (JSON-ready: floats, ints, strings, lists, dicts,
``None`` for non-finite numbers).

Quantities (output units, CBI frame, at the end of the run - the release instant when the case has
no coast): ``ongoing.<dof>`` and ``spent.<dof>`` (the 12 dof of each body, layout.DOF_NAMES),
``relative_velocity_m_s`` (eq 19), ``relative_distance_m`` (eq 20), ``body_rate_deg_s.<body>``
(eq 18).  The error summary (``max_error``) runs over the Table 3 columns (the ongoing body's 12 dof)
plus v_R, d_R and both |omega|: the quantities the paper reports.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from . import layout as L
from .batch import pack, tile
from .case import SeparationCase
from .results import outputs
from .separation import simulate

#: Absolute floor of the error scale, by unit suffix.  A quantity smaller than its floor counts as
#: ~0 and its error is measured against the floor, i.e. absolutely.  The floors are a few per cent
#: of the magnitudes the separation produces, so that an accidental near-zero (a rate the
#: disturbance happens to cancel, a lateral position) is not judged by a meaningless relative
#: error: 0.01 m/s (1 % of v_R ~ 1 m/s), 0.01 m (10 % of the stroke), 0.1 deg/s (5-10 % of the
#: 1-2 deg/s tip-off and disturbance rates), 0.01 deg (the attitude change over a separation is
#: 0.01-0.5 deg).
DEFAULT_FLOORS = {"_m_s": 1e-2, "_deg_s": 1e-1, "_deg": 1e-2, "_m": 1e-2}

#: The reference run uses this fraction of the smallest step studied unless told otherwise.
REFERENCE_DIVISOR = 16


def _floor(name: str, floors: dict[str, float]) -> float:
    for suffix in ("_m_s", "_deg_s", "_deg", "_m"):  # longest suffixes first
        if name.endswith(suffix) and suffix in floors:
            return floors[suffix]
    return 0.0


def _json(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def reported_quantities() -> list[str]:
    """Names of the quantities the error summary runs over (Table 3 columns + eqs 18-20)."""
    return ([f"ongoing.{d}" for d in L.DOF_NAMES]
            + ["relative_velocity_m_s", "relative_distance_m", "body_rate_deg_s.ongoing", "body_rate_deg_s.spent"])


def _quantity_names() -> list[str]:
    return ([f"{b}.{d}" for b in L.BODY_NAMES for d in L.DOF_NAMES]
            + ["relative_velocity_m_s", "relative_distance_m", "body_rate_deg_s.ongoing", "body_rate_deg_s.spent"])


def convergence_study(case: SeparationCase, steps: Sequence[float] = (0.1, 0.01, 0.001), *,
                      reference_step: float | None = None, target: float = 1e-8,
                      floors: dict[str, float] | None = None) -> dict[str, Any]:
    """Integrate ``case`` at each step of ``steps`` (units of the quarter period, like
    ``Integration.step``) and at a fine reference step; return per step the quantities and their
    errors against the reference.

    Returns a dict with keys ``case``, ``spring_model``, ``quarter_period_s``, ``reference_step``,
    ``target``, ``floors``, ``reference`` (quantities of the reference run), ``steps`` (a list, one
    entry per step: ``step``, ``n_steps``, ``status``, ``quantities``, ``errors``, ``max_error``,
    ``worst``), ``observed_order`` (between successive steps) and ``largest_step_meeting_target``
    (the largest studied step whose ``max_error`` <= ``target`` and that of every smaller studied
    step, or ``None``).
    """
    steps = [float(h) for h in steps]
    if not steps or any(not (0.0 < h <= 0.5) for h in steps):
        raise ValueError("steps must be in (0, 0.5] quarter periods")
    fl = dict(DEFAULT_FLOORS if floors is None else floors)
    h_ref = float(reference_step) if reference_step is not None else min(steps) / REFERENCE_DIVISOR
    if not (0.0 < h_ref <= min(steps)):
        raise ValueError("reference_step must be positive and no larger than the smallest step")
    base = pack(case)
    names = _quantity_names()
    reported = reported_quantities()

    def run(h: float) -> tuple[dict[str, float], int, int]:
        a = tile(base, 1)
        res = simulate(a.params, a.springs, a.points, h)
        out = outputs(a.params, res)
        return {n: float(out[n][0]) for n in names}, int(res.steps[0]), int(res.status[0])

    ref, ref_n, ref_status = run(h_ref)
    if ref_status != L.STATUS_OK:
        raise ValueError(f"the reference run failed: {L.STATUS_MESSAGES[ref_status]}")
    rows: list[dict[str, Any]] = []
    for h in steps:
        vals, n, status = run(h)
        errs = {}
        for q in names:
            scale = max(abs(ref[q]), _floor(q, fl))
            errs[q] = abs(vals[q] - ref[q]) / scale if scale > 0.0 else abs(vals[q] - ref[q])
        rep = {q: errs[q] for q in reported}
        worst = max(rep, key=lambda q: rep[q] if math.isfinite(rep[q]) else math.inf)
        rows.append({
            "step": h, "n_steps": n, "status": L.STATUS_NAMES[status],
            "quantities": {q: _json(v) for q, v in vals.items()},
            "errors": {q: _json(e) for q, e in errs.items()},
            "max_error": _json(rep[worst]), "worst": worst,
        })
    orders = []
    for r0, r1 in zip(rows[:-1], rows[1:]):
        e0, e1 = r0["max_error"], r1["max_error"]
        ok = e0 is not None and e1 is not None and e0 > 0.0 and e1 > 0.0 and r0["step"] != r1["step"]
        orders.append({"from_step": r0["step"], "to_step": r1["step"],
                       "order": _json(math.log(e0 / e1) / math.log(r0["step"] / r1["step"])) if ok else None})
    meeting = None
    for r in sorted(rows, key=lambda r: r["step"]):  # smallest first: the target must hold below too
        if r["max_error"] is not None and r["max_error"] <= target:
            meeting = r["step"]
        else:
            break
    return {
        "case": case.name,
        "spring_model": case.springs.model,
        "quarter_period_s": _json(simulate(base.params, base.springs, base.points, 0.5).quarter_period_s[0]),
        "reference_step": h_ref,
        "reference_n_steps": ref_n,
        "target": target,
        "floors": fl,
        "reported_quantities": reported,
        "reference": {q: _json(v) for q, v in ref.items()},
        "steps": rows,
        "observed_order": orders,
        "largest_step_meeting_target": meeting,
    }


def table3_rows(study: dict[str, Any]) -> list[list[float | None]]:
    """The study as the paper's Table 3: per step, the ongoing body's 12 dof in the paper's column
    order (v_x, v_y, v_z, x, y, z, r, q, p, psi, theta, phi), output units."""
    return [[r["step"]] + [r["quantities"][f"ongoing.{d}"] for d in L.DOF_NAMES] for r in study["steps"]]


def error_ladder(study: dict[str, Any]) -> np.ndarray:
    """(n_steps, 2) array of (step, max_error) - a convenience for plots and docs."""
    return np.array([[r["step"], np.nan if r["max_error"] is None else r["max_error"]] for r in study["steps"]])
