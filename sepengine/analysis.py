"""One entry point for every kind of analysis: what the CLI's ``run``/``analyze`` and the service's
workers call.  ``AnalysisSpec`` is the schema of the ``analysis`` object of a run request."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from .case import SeparationCase
from .nominal import run_nominal

#: Most Monte Carlo samples one analysis may ask for (the service may set a lower limit).
MAX_SAMPLES = 10_000_000


class AnalysisSpec(BaseModel):
    """What to compute for a case."""

    model_config = ConfigDict(extra="forbid")

    method: Literal["nominal", "fosm", "montecarlo"] = "nominal"
    samples: int = Field(10_000, ge=2, le=MAX_SAMPLES, description="Monte Carlo sample count")
    seed: int | None = Field(None, ge=0, le=2**63 - 1, description="Monte Carlo seed; chosen and stored when omitted")
    sampling: Literal["random", "lhs"] = Field("random", description="Monte Carlo sampling: plain random or Latin hypercube")
    history: bool = Field(True, description="keep the nominal time history (nominal runs)")


Progress = Callable[[float], None]
ShouldCancel = Callable[[], bool]


class Cancelled(Exception):
    """Raised inside an analysis when ``should_cancel`` answered True at a checkpoint."""


def run_analysis(case: SeparationCase, spec: AnalysisSpec, *, progress: Progress | None = None,
                 should_cancel: ShouldCancel | None = None) -> dict[str, Any]:
    """Run ``spec`` on ``case``; returns the JSON-ready result (the CLI's ``--json`` shape)."""
    if spec.method == "nominal":
        out = run_nominal(case, history=spec.history)
        if progress:
            progress(1.0)
        return out
    from . import statistics

    return statistics.analyze(case, spec, progress=progress, should_cancel=should_cancel)
