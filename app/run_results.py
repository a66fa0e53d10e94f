"""What a run row keeps of a finished engine result: the result itself, its outcome (the
numerical-failure rule, ``app.queue.rules.result_outcome``) and the few values copied into
indexed columns of ``runs`` for list filters and sorts.  Used by an unsharded run's publish and
by the reduction of a sharded one, so both store a result the same way."""

from __future__ import annotations

from typing import Any

from .compare import finite_number
from .ids import canonical_json, new_id, sha256, utcnow
from .queue.rules import result_outcome


def denormalised(result: dict[str, Any]) -> dict[str, float | None]:
    """The result columns kept on ``runs`` for filtering: a nominal run's metrics, or for FOSM and
    Monte Carlo the nominal case's values the engine reports under ``nominal``."""
    cols: dict[str, float | None] = dict.fromkeys(
        ("max_body_rate_deg_s", "relative_velocity_m_s", "relative_distance_m", "gap_m"))
    if result.get("status") != "ok":
        return cols
    m = result.get("metrics")
    if isinstance(m, dict):
        rates = [finite_number(v) for v in (m.get("body_rate_deg_s") or {}).values()]
        values = {k: finite_number(m.get(k)) for k in ("relative_velocity_m_s", "relative_distance_m", "gap_m")}
    elif isinstance(result.get("nominal"), dict):
        n = result["nominal"]
        rates = [finite_number(n.get("body_rate_deg_s.ongoing")), finite_number(n.get("body_rate_deg_s.spent"))]
        values = {k: finite_number(n.get(k)) for k in ("relative_velocity_m_s", "relative_distance_m", "gap_m")}
    else:
        return cols
    rates_ok = [r for r in rates if r is not None]
    cols.update(values, max_body_rate_deg_s=max(rates_ok) if rates_ok else None)
    return cols


def finished_run(result: dict[str, Any]) -> tuple[str, dict[str, Any]]:
    """The terminal status and the column values of a run that ends with ``result`` (no time
    history in it): a numerical failure is ``failed`` with the engine's reason and keeps the
    result, whose partial states explain the failure."""
    outcome = result_outcome(result)
    values: dict[str, Any] = {"result": result, "progress": 1.0, **denormalised(result)}
    if outcome.error is not None:
        values["error"] = outcome.error
    return outcome.status, values


def designed_case(result: dict[str, Any]) -> dict[str, Any] | None:
    """The case row (without parent, owner and labels, which ``RunRepository.add_designed_case``
    takes from the run) of a succeeded design run's designed case, None for any other result.
    Its id is written into the result as ``designed_case_id`` (the run's answer names the new
    version), so call this before the result is stored."""
    body = result.get("designed_case")
    if result.get("method") != "design" or result.get("status") != "ok" or not isinstance(body, dict):
        return None
    case_id = new_id()
    result["designed_case_id"] = case_id
    return {"id": case_id, "name": str(body.get("name") or "design")[:200], "body": body,
            "content_hash": sha256(canonical_json(body)), "created_at": utcnow()}
