"""Runs side by side: every numeric result leaf and the differing case parameters (``/v1/compare``)."""

from __future__ import annotations

import math
from typing import Any

from .ids import canonical_json
from .schemas import CompareRun, Comparison, MetricComparison, ParameterDifference


def flatten(obj: Any, prefix: str = "") -> dict[str, Any]:
    """Leaves of nested dicts/lists keyed by dotted path.  List items are keyed by index, except
    lists of records naming themselves (a ``parameter`` or ``path`` string, as in the engine's
    sensitivity rankings and parameter tables), keyed by that name so runs line up by meaning
    rather than by rank."""
    out: dict[str, Any] = {}
    if isinstance(obj, dict):
        for k, v in obj.items():
            out.update(flatten(v, f"{prefix}{k}."))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            key: Any = i
            if isinstance(v, dict):
                field = next((f for f in ("parameter", "path") if isinstance(v.get(f), str)), None)
                if field is None and "verdict" in v and isinstance(v.get("name"), str):
                    field = "name"  # a requirement's verdict (result.requirements): runs line up by requirement
                if field is not None:
                    key = v[field]
                    v = {k: x for k, x in v.items() if k != field}
            out.update(flatten(v, f"{prefix}{key}."))
    else:
        out[prefix[:-1]] = obj
    return out


def finite_number(v: Any) -> float | None:
    """A JSON value as a finite float, or None (booleans, text, missing values, NaN and inf)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    return float(v) if math.isfinite(v) else None


def compare_runs(runs: list[CompareRun], results: list[dict[str, Any] | None],
                 cases: list[dict[str, Any]]) -> Comparison:
    """Every numeric result leaf side by side (differences to the first run) and the differing
    case parameters.  Paths are the union over runs, so a statistic only one run has still shows."""
    flat = [flatten(r) if r else {} for r in results]
    paths: dict[str, None] = {}
    for f in flat:
        for p, v in f.items():
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                paths.setdefault(p)
    metrics = []
    for p in paths:
        values = [finite_number(f.get(p)) for f in flat]
        base = values[0]
        absd = [None if base is None or v is None else v - base for v in values]
        reld = [None if a is None or base is None or base == 0.0 else a / abs(base) for a in absd]
        metrics.append(MetricComparison(path=p, values=values, abs_diff=absd, rel_diff=reld))
    flat_cases = [flatten(c) for c in cases]
    keys: dict[str, None] = {}
    for f in flat_cases:
        for p in f:
            keys.setdefault(p)
    diffs = [ParameterDifference(path=p, values=[f.get(p) for f in flat_cases])
             for p in keys if len({canonical_json(f.get(p)) for f in flat_cases}) > 1]
    return Comparison(runs=runs, metrics=metrics, case_differences=diffs)
