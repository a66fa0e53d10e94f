"""One entry point for every kind of analysis: what the CLI's ``run``/``analyze`` and the service's
workers call.  ``AnalysisSpec`` (defined in ``case``) is the schema of the ``analysis`` object of a
run request; ``report`` types what ``run_analysis`` returns."""

from __future__ import annotations

from typing import Any

from . import statistics
from .case import MAX_SAMPLES, AnalysisSpec, SeparationCase
from .fosm import output_names
from .montecarlo import Cancelled, Progress, ShouldCancel
from .nominal import run_nominal
from .report import AnalysisReport, parse_report
from .requirements import check_outputs, verdicts

__all__ = ["MAX_SAMPLES", "AnalysisSpec", "Cancelled", "Progress", "ShouldCancel", "run_analysis", "run_report"]


def run_analysis(case: SeparationCase, spec: AnalysisSpec, *, progress: Progress | None = None,
                 should_cancel: ShouldCancel | None = None) -> dict[str, Any]:
    """Run ``spec`` on ``case``; returns the JSON-ready result (the CLI's ``--json`` shape, stored
    by the service), whose schema is ``report.AnalysisReport``."""
    bad = check_outputs(output_names(case), spec.requirements)
    if bad:
        raise ValueError(f"analysis.requirements.{bad[0][0]}.output: {bad[0][1]}")
    if spec.method == "design":
        from .design import run_design  # the optimizer (scipy.optimize) is loaded only by a design

        return run_design(case, spec, progress=progress, should_cancel=should_cancel)
    if spec.method == "nominal":
        out = run_nominal(case, history=spec.history)
        if spec.requirements:
            out["requirements"] = verdicts(out, spec.requirements)
        if progress:
            progress(1.0)
        return out
    return statistics.analyze(case, spec, progress=progress, should_cancel=should_cancel)


def run_report(case: SeparationCase, spec: AnalysisSpec, *, progress: Progress | None = None,
               should_cancel: ShouldCancel | None = None) -> AnalysisReport:
    """``run_analysis`` as the typed report (``report.parse_report``)."""
    return parse_report(run_analysis(case, spec, progress=progress, should_cancel=should_cancel))
