"""The compare page's reading of a comparison (``RunService.compare``, the same as ``GET
/v1/compare``): which rows a person looks at first.

A comparison of two FOSM runs has about a thousand numeric leaves (every statistic, sensitivity
share and engine fact), most of them equal.  The page leads with the *outputs* (leaves the label
table names: metrics, states, statistics) whose largest relative difference to the baseline is at
least a threshold, largest first; then the case parameters that differ; everything else (outputs
below the threshold, other results such as sensitivity shares and engine facts, values only some
runs have, identical values) is folded.  Histogram bins are left out: the histogram plots compare
them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from sepengine import labels

from .schemas import Comparison, MetricComparison, RunOut

#: Default threshold of the compare page: a relative difference of 0.1 % to the baseline.
DEFAULT_THRESHOLD_PERCENT = 0.1
#: Two values this close (relative) are the same value: round-off of one computation done twice.
ROUND_OFF = 1e-12


@dataclass
class CompareRow:
    path: str  # the comparison's dotted path (``statistics.gap_m.upper``)
    label: labels.Label | None  # the output's label; None for a leaf that is not an output
    qualifier: str  # which number of the output (``statistics: upper``), "" for a nominal metric
    metric: MetricComparison
    #: largest |relative difference| to the baseline over the runs; inf where the baseline is 0
    #: and another value is not
    score: float

    @property
    def name(self) -> str:
        if self.label is None:
            return self.path
        return f"{self.label.text}, {self.qualifier}" if self.qualifier else self.label.text


@dataclass
class CompareView:
    comparison: Comparison
    runs: list[RunOut]
    threshold_percent: float
    outputs: list[CompareRow] = field(default_factory=list)  # outputs differing >= threshold, largest first
    smaller: list[CompareRow] = field(default_factory=list)  # outputs differing below the threshold
    others: list[CompareRow] = field(default_factory=list)  # differing leaves that are not outputs
    partial: list[CompareRow] = field(default_factory=list)  # a value some runs do not have
    same: list[CompareRow] = field(default_factory=list)  # equal in every run
    #: (requirement name, output, [that run's verdict or None per run]), by name over the runs
    requirements: list[tuple[str, str, list[dict[str, Any] | None]]] = field(default_factory=list)

    @property
    def total(self) -> int:
        return len(self.outputs) + len(self.smaller) + len(self.others) + len(self.partial) + len(self.same)


def _score(m: MetricComparison) -> float | None:
    """Largest |relative difference| to the baseline; None when a value is missing; 0 when all are
    equal to round-off."""
    if any(v is None for v in m.values):
        return None
    base = m.values[0]
    assert base is not None
    worst = 0.0
    for v in m.values[1:]:
        assert v is not None
        d = abs(v - base)
        if d <= ROUND_OFF * max(abs(base), abs(v), 1e-300):
            continue
        worst = max(worst, math.inf if base == 0.0 else d / abs(base))
    return worst


def compare_view(comparison: Comparison, runs: list[RunOut], threshold_percent: float) -> CompareView:
    view = CompareView(comparison=comparison, runs=runs, threshold_percent=threshold_percent)
    threshold = threshold_percent / 100.0
    for m in comparison.metrics:
        if m.path.startswith("histograms."):
            continue
        label, qualifier = labels.describe_path(m.path)
        score = _score(m)
        row = CompareRow(path=m.path, label=label, qualifier=qualifier, metric=m,
                         score=math.inf if score is None else score)
        if score is None:
            if any(v is not None for v in m.values):
                view.partial.append(row)
        elif score == 0.0:
            view.same.append(row)
        elif label is None:
            view.others.append(row)
        elif score >= threshold:
            view.outputs.append(row)
        else:
            view.smaller.append(row)
    for rows in (view.outputs, view.smaller, view.others):
        rows.sort(key=lambda r: -r.score)  # stable: equal scores keep the result's order
    view.requirements = requirement_verdicts(runs)
    return view


def requirement_verdicts(runs: list[RunOut]) -> list[tuple[str, str, list[dict[str, Any] | None]]]:
    """Each requirement any run was judged against (``result.requirements``), by name in first-seen
    order, with each run's verdict (None: that run had no such requirement)."""
    by_run = [{v["name"]: v for v in ((r.result or {}).get("requirements") or []) if isinstance(v, dict)}
              for r in runs]
    names: dict[str, str] = {}
    for verdicts in by_run:
        for name, v in verdicts.items():
            names.setdefault(name, str(v.get("output")))
    return [(name, output, [verdicts.get(name) for verdicts in by_run]) for name, output in names.items()]
