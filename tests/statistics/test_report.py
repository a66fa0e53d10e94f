"""The typed result (``sepengine.report``): every method's JSON parses into its model and dumps
back to exactly the same document (the stored JSON and the model cannot drift)."""

from __future__ import annotations

import json

import pytest
from pydantic import BaseModel, ValidationError

from sepengine.analysis import AnalysisSpec, run_analysis, run_report
from sepengine.report import FosmReport, MonteCarloReport, NominalReport, ReportDocument, parse_report


@pytest.mark.parametrize("spec,model", [
    (AnalysisSpec(method="nominal", history=False), NominalReport),
    (AnalysisSpec(method="fosm"), FosmReport),
    (AnalysisSpec(method="montecarlo", samples=500, seed=4), MonteCarloReport),
])
def test_round_trip_is_exact(paper_case, spec, model) -> None:
    doc = json.loads(json.dumps(run_analysis(paper_case, spec)))
    rep = parse_report(doc)
    assert isinstance(rep, model)
    assert rep.model_dump(mode="json") == doc


def test_typed_access(paper_case) -> None:
    rep = run_report(paper_case, AnalysisSpec(method="montecarlo", samples=500, seed=4))
    assert isinstance(rep, MonteCarloReport)
    assert rep.statistics is not None and rep.fosm is not None and rep.fosm.statistics is not None
    assert rep.statistics["relative_velocity_m_s"].n == rep.valid_samples
    assert rep.fosm.statistics["body_rate_deg_s.spent"].band_method == "norm_of_gaussian_components"
    assert rep.rejected is not None and rep.rejected.draws == 500


def test_old_documents_and_unknown_keys_still_validate() -> None:
    old = {"case": "x", "method": "fosm", "status": "ok", "statistics": {"gap_m": {"mean": 1.0, "std": 0.1,
           "lower": 0.7, "upper": 1.3, "nominal": 1.0}}, "a_future_field": [1, 2]}
    rep = parse_report(old)
    assert rep.model_dump(mode="json") == old  # nothing added, nothing lost


def test_report_document_checks_and_keeps_the_dict() -> None:
    class Holder(BaseModel):
        result: ReportDocument | None

    doc = {"method": "nominal", "status": "ok", "metrics": {"gap_m": 0.1}}
    assert Holder.model_validate({"result": doc}).result is doc
    with pytest.raises(ValidationError):
        Holder.model_validate({"result": {"method": "fosm", "status": "ok", "statistics": {"a": {"mean": "x"}}}})
    with pytest.raises(ValidationError):
        Holder.model_validate({"result": {"method": "unknown", "status": "ok"}})
