"""Requirements through the service: 422s naming the field, FOSM and Monte Carlo runs returning
the verdicts the engine gives in process, a sharded run's verdicts equal to the in-process ones,
and the requirements table on the run page and in the report."""

from __future__ import annotations

import json
import threading
from typing import Any

from fastapi.testclient import TestClient

from app.db import Database
from app.run_queue import RunQueue
from app.schemas import RunCreate
from app.services import RunService
from app.settings import Settings
from app.shard_service import ShardQueue
from app.worker import execute, execute_shard
from sepengine import statistics
from sepengine.analysis import AnalysisSpec, run_analysis
from sepengine.case import SeparationCase

from .helpers import work_all

REQS = [{"output": "body_rate_deg_s.ongoing", "max": 2.0},
        {"output": "relative_velocity_m_s", "min": 0.8, "max": 1.2, "name": "v_R band"},
        {"output": "clearance.interface_rim_0deg.min_m", "min": 0.01, "probability": 0.999, "confidence": 0.9}]


def _problem_fields(r: Any) -> list[str]:
    assert r.status_code == 422, r.text
    assert r.headers["content-type"].startswith("application/problem+json")
    return [e["field"] for e in r.json()["errors"]]


def test_bad_requirements_are_422_naming_the_field(client: TestClient, cheap_case: dict) -> None:
    def post(reqs: list[dict[str, Any]]) -> Any:
        return client.post("/v1/runs", json={"case": cheap_case, "analysis": {"method": "fosm", "requirements": reqs}})

    assert _problem_fields(post([REQS[0], {"output": "clearance.nope.min_m", "min": 0}])) == [
        "analysis.requirements.1.output"]
    assert _problem_fields(post([{"output": "gap_m", "min": 1, "max": 0}])) == ["analysis.requirements.0.min"]
    assert _problem_fields(post([{"output": "gap_m", "min": 0, "probability": 1.5}])) == [
        "analysis.requirements.0.probability"]
    cid = client.post("/v1/cases", json=cheap_case).json()["id"]
    r = client.post("/v1/runs", json={"case_id": cid, "analysis": {"requirements": [{"output": "nope", "max": 1}]}})
    assert _problem_fields(r) == ["analysis.requirements.0.output"]


def test_fosm_and_montecarlo_runs_return_the_verdicts(client: TestClient, database: Database, settings: Settings,
                                                      cheap_case: dict) -> None:
    ids = {}
    for method in ("fosm", "montecarlo"):
        analysis = {"method": method, "samples": 3000, "seed": 11, "requirements": REQS}
        r = client.post("/v1/runs", json={"case": cheap_case, "analysis": analysis})
        assert r.status_code == 202, r.text
        ids[method] = r.json()["id"]
    assert len(work_all(database, settings)) == 2
    case = SeparationCase.model_validate(cheap_case)
    for method, run_id in ids.items():
        run = client.get(f"/v1/runs/{run_id}").json()
        assert run["status"] == "succeeded"
        got = run["result"]["requirements"]
        expected = json.loads(json.dumps(run_analysis(case, AnalysisSpec.model_validate(run["analysis"]))["requirements"]))
        assert got == expected
        assert [v["name"] for v in got] == ["body_rate_deg_s.ongoing <= 2", "v_R band",
                                            "clearance.interface_rim_0deg.min_m >= 0.01"]
        assert got[0]["verdict"] == "not met" and got[1]["verdict"] == "met"  # the paper's case: |omega| ~1.65 +- 0.65
        assert all(v["basis"] == method for v in got)
        if method == "montecarlo":
            mc = got[0]["montecarlo"]
            assert mc["violations"] > 0 and mc["interval"][0] > 1 - got[0]["probability"]
            assert all(v["disagree"] is False for v in got)
        page = client.get(f"/ui/runs/{run_id}")
        assert page.status_code == 200 and 'id="requirements"' in page.text and "v_R band" in page.text
        report = client.get(f"/v1/runs/{run_id}/report")
        assert report.status_code == 200 and 'id="requirements"' in report.text
        if method == "montecarlo":
            assert "Clopper" in page.text and "violations / n" in report.text
    # the comparison lines the runs up by requirement: the API's leaves and the page's verdict table
    pair = [("run_id", ids["fosm"]), ("run_id", ids["montecarlo"])]
    paths = {m["path"] for m in client.get("/v1/compare", params=pair).json()["metrics"]}
    assert {"requirements.v_R band.fosm.beta_moments", "requirements.v_R band.montecarlo.interval.1"} <= paths
    page = client.get("/ui/compare", params=pair).text
    assert 'id="compare-requirements"' in page and "v_R band" in page and "montecarlo:" in page


def test_a_sharded_run_gives_the_in_process_verdicts(database: Database, settings: Settings, cheap_case: dict) -> None:
    settings = settings.model_copy(update={"shard_samples": statistics.BLOCK_SIZE})
    spec = AnalysisSpec(method="montecarlo", samples=2 * statistics.BLOCK_SIZE + 500, seed=5, requirements=REQS)
    case = SeparationCase.model_validate(cheap_case)
    out, _ = RunService(database, settings).submit(RunCreate(case=case, analysis=spec.model_dump()))
    queue = RunQueue(database, settings)
    claim = queue.claim("planner")
    assert claim is not None and execute(queue, claim, settings, threading.Event()) == "sharded"
    shards = ShardQueue(database, settings)
    claims = []
    while (c := shards.claim(f"w{len(claims)}")) is not None:
        claims.append(c)
    assert len(claims) == 3
    outcomes = [execute_shard(shards, c, settings, threading.Event()) for c in reversed(claims)]
    assert outcomes[-1] == "reduced"
    run = RunService(database, settings).get(out.id)
    assert run.status == "succeeded" and run.result is not None
    reference = json.loads(json.dumps(run_analysis(case, spec)))
    assert run.result["requirements"] == reference["requirements"]
    assert sum(v["montecarlo"]["n"] for v in reference["requirements"][:1]) == reference["statistics"][
        "body_rate_deg_s.ongoing"]["n"]
