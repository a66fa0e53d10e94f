"""The run's ``result`` in the API: described field by field by ``sepengine.report`` in the OpenAPI
document, served as the engine wrote it, and the sample limit the document advertises is the one
the server applies."""

from __future__ import annotations

import json

from fastapi.testclient import TestClient

from app.settings import Settings
from sepengine.report import FosmReport, MonteCarloReport, NominalReport, parse_report

from .helpers import work_all
from .test_openapi import COMMITTED


def test_openapi_describes_the_result_and_the_servers_sample_limit() -> None:
    doc = json.loads(COMMITTED.read_text())
    schemas = doc["components"]["schemas"]
    result = schemas["RunOut"]["properties"]["result"]["anyOf"][0]
    assert result["discriminator"]["propertyName"] == "method"
    assert set(result["discriminator"]["mapping"]) == {"nominal", "fosm", "montecarlo", "design"}
    fosm_row = schemas["FosmStatistics"]["properties"]
    assert {"band_method", "fosm_reliable", "fosm_caveat", "direct"} <= set(fosm_row)
    assert {"count", "fraction", "reasons", "policy"} <= set(schemas["RejectedSamples"]["properties"])
    samples = schemas["RunAnalysis"]["properties"]["samples"]
    assert samples["maximum"] == Settings.model_fields["max_samples"].default == 1_000_000
    assert "AnalysisSpec" not in schemas  # no schema advertises the engine's own 10^7 bound
    assert set(schemas["RunAnalysis"]["properties"]["invalid_samples"]["enum"]) == {"reject", "resample"}


def test_results_of_every_method_are_served_as_the_model_describes(client: TestClient, database, settings,
                                                                   cheap_case: dict) -> None:
    cid = client.post("/v1/cases", json=cheap_case).json()["id"]
    ids = {m: client.post("/v1/runs", json={"case_id": cid, "analysis": a}).json()["id"]
           for m, a in (("nominal", {}), ("fosm", {"method": "fosm"}),
                        ("montecarlo", {"method": "montecarlo", "samples": 300, "seed": 1,
                                        "invalid_samples": "resample"}))}
    work_all(database, settings)
    for method, model in (("nominal", NominalReport), ("fosm", FosmReport), ("montecarlo", MonteCarloReport)):
        res = client.get(f"/v1/runs/{ids[method]}").json()["result"]
        rep = parse_report(res)
        assert isinstance(rep, model) and rep.model_dump(mode="json") == res
    mc = parse_report(client.get(f"/v1/runs/{ids['montecarlo']}").json()["result"])
    assert isinstance(mc, MonteCarloReport) and mc.valid_samples == 300 and mc.rejected is not None
    assert mc.rejected.policy == "resample"


def test_more_samples_than_the_server_allows_is_refused_naming_the_field(client: TestClient, cheap_case: dict) -> None:
    r = client.post("/v1/runs", json={"case": cheap_case, "analysis": {"method": "montecarlo", "samples": 1_000_001}})
    assert r.status_code == 422
    assert [e["field"] for e in r.json()["errors"]] == ["analysis.samples"]
