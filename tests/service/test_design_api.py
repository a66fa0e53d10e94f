"""Designs through the service: a run with ``analysis.method = "design"`` (or ``POST
/v1/designs``) stores its designed case as a child version of the run's case in the transaction
of the run's success, names it in ``designed_case_id``, shows it on the run page; bad designs are
422s naming the field; and the whole thing over real HTTP with worker processes."""

from __future__ import annotations

import copy
import json
import time
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from app.db import Database
from app.models import Case
from app.repositories import Claim
from app.run_queue import RunQueue
from app.settings import Settings
from sepengine.case import SeparationCase
from sepengine.cli import main

from .helpers import work_all
from .procs import running_server, wait_until

REQS = [{"output": "body_rate_deg_s.ongoing", "max": 2.5}]


def _offset(case: dict) -> dict:
    """The paper's case with 20 mm more lateral CG offset on the satellite (issue 16)."""
    c = copy.deepcopy(case)
    c["bodies"]["ongoing"]["cg_y_m"]["nominal"] += 0.020
    return c


def _analysis(samples: int = 10_000) -> dict[str, Any]:
    return {"method": "design", "samples": samples, "seed": 2006, "requirements": REQS}


def _cases(database: Database) -> int:
    with database.read() as s:
        return int(s.scalar(select(func.count()).select_from(Case)) or 0)


def test_design_run_stores_a_child_case_version(client: TestClient, database: Database, settings: Settings,
                                                cheap_case: dict) -> None:
    parent = client.post("/v1/cases", json={**_offset(cheap_case), "labels": {"mission": "x"}}).json()
    r = client.post("/v1/runs", json={"case_id": parent["id"], "analysis": _analysis(), "labels": {"iteration": "7"}})
    assert r.status_code == 202, r.text
    run_id = r.json()["id"]
    assert r.json()["method"] == "design" and r.json()["designed_case_id"] is None
    assert work_all(database, settings) == [(run_id, "succeeded")]
    run = client.get(f"/v1/runs/{run_id}").json()
    res = run["result"]
    child_id = run["designed_case_id"]
    assert child_id and res["designed_case_id"] == child_id
    assert res["objective"]["after"] < 0.05 < 3.0 < res["objective"]["before"]
    assert res["met"] is True and res["requirements"][0]["verdict"] == "met"
    child = client.get(f"/v1/cases/{child_id}").json()
    assert child["parent_id"] == parent["id"] == run["case_id"]
    assert child["labels"] == {"mission": "x"}  # a version is labelled like its parent
    assert child["case"] == SeparationCase.model_validate(res["designed_case"]).model_dump(mode="json")
    assert [c["id"] for c in client.get("/v1/cases", params={"label": "mission:x"}).json()["items"]] == [
        parent["id"], child_id]
    # the version runs like any case and has the design's nominal tip-off
    r2 = client.post("/v1/runs", json={"case_id": child_id, "analysis": {"method": "nominal", "history": False}})
    work_all(database, settings)
    got = client.get(f"/v1/runs/{r2.json()['id']}").json()["result"]["metrics"]["body_rate_deg_s"]["ongoing"]
    assert got == pytest.approx(res["objective"]["after"], rel=1e-12)
    # the run page: the arrangement table, before/after and the link to the new version
    page = client.get(f"/ui/runs/{run_id}")
    assert page.status_code == 200
    assert 'id="design"' in page.text and f'href="/ui/cases/{child_id}"' in page.text
    assert page.text.count('class="design-spring"') == 12
    report = client.get(f"/v1/runs/{run_id}/report")
    assert report.status_code == 200 and 'id="design"' in report.text


def test_a_lost_lease_stores_no_case_version(database: Database, settings: Settings, client: TestClient,
                                             cheap_case: dict) -> None:
    r = client.post("/v1/runs", json={"case": _offset(cheap_case), "analysis": _analysis()})
    queue = RunQueue(database, settings)
    claim = queue.claim("w")
    assert claim is not None and claim.run_id == r.json()["id"]
    from sepengine.analysis import AnalysisSpec, run_analysis

    result = run_analysis(SeparationCase.model_validate(claim.case), AnalysisSpec.model_validate(claim.analysis))
    before = _cases(database)
    stale = Claim(claim.run_id, "not-the-token", claim.attempt, claim.case, claim.analysis)
    assert queue.succeed(stale, dict(result)) is False
    assert _cases(database) == before  # the version is written with the success or not at all
    assert queue.succeed(claim, dict(result)) is True
    assert _cases(database) == before + 1


def test_post_designs_is_the_same_run(client: TestClient, database: Database, settings: Settings,
                                      cheap_case: dict) -> None:
    body = {"case": _offset(cheap_case), "design": {"verify": {"method": "fosm"}}, "requirements": REQS}
    a = client.post("/v1/designs", json=body)
    assert a.status_code == 202, a.text
    assert a.headers["location"] == f"/v1/runs/{a.json()['id']}"
    b = client.post("/v1/runs", json={"case": body["case"], "analysis": {
        "method": "design", "design": body["design"], "requirements": REQS, "history": False}})
    assert a.json()["analysis"] == b.json()["analysis"] and a.json()["case_id"] == b.json()["case_id"]
    assert a.json()["analysis"]["seed"] is None  # FOSM verification: no seed chosen
    work_all(database, settings)
    ra, rb = (client.get(f"/v1/runs/{x.json()['id']}").json() for x in (a, b))
    assert ra["status"] == rb["status"] == "succeeded"
    assert ra["designed_case_id"] != rb["designed_case_id"]  # each run its own version
    # design runs are runs: listed by method, compared like any two runs
    listed = client.get("/v1/runs", params={"method": "design"}).json()["items"]
    assert {r["id"] for r in listed} == {ra["id"], rb["id"]}
    cmp = client.get("/v1/compare", params=[("run_id", ra["id"]), ("run_id", rb["id"])])
    assert cmp.status_code == 200 and any(m["path"] == "objective.after" for m in cmp.json()["metrics"])
    strip = ("designed_case_id",)
    assert {k: v for k, v in ra["result"].items() if k not in strip} == \
        {k: v for k, v in rb["result"].items() if k not in strip}


def test_bad_designs_are_422_naming_the_field(client: TestClient, cheap_case: dict) -> None:
    def fields(analysis: dict[str, Any]) -> list[str]:
        r = client.post("/v1/runs", json={"case": cheap_case, "analysis": analysis})
        assert r.status_code == 422, r.text
        assert r.headers["content-type"].startswith("application/problem+json")
        return [e["field"] for e in r.json()["errors"]]

    assert fields({"method": "design", "design": {"free_springs": [40]}}) == ["analysis.design.free_springs.0"]
    assert fields({"method": "design", "design": {"objective": "nope"}}) == ["analysis.design.objective"]
    assert fields({"method": "design", "design": {"max_iterations": 0}}) == ["analysis.design.max_iterations"]
    assert fields({"method": "design", "samples": 10**7}) == ["analysis.samples"]
    assert "analysis" in fields({"method": "fosm", "design": {}})[0]


@pytest.mark.slow
def test_design_over_http_with_real_workers(tmp_path: Path, paper_case: dict,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    """``python -m app.serve`` with a worker process: submit, wait, read the child case."""
    with running_server(f"sqlite:///{tmp_path / 'design.db'}", tmp_path, workers=1) as server, \
            server.client() as c:
        case = _offset(paper_case)
        r = c.post("/v1/designs", json={"case": case, "requirements": REQS, "samples": 10_000, "seed": 2006})
        assert r.status_code == 202, r.text
        run_id = r.json()["id"]

        def final() -> dict | None:
            run = c.get(f"/v1/runs/{run_id}").json()
            return run if run["status"] in ("succeeded", "failed", "cancelled") else None

        t0 = time.monotonic()
        run = wait_until(final, 300.0, what=f"design run {run_id}")
        assert run["status"] == "succeeded", run.get("error")
        assert time.monotonic() - t0 < 300.0
        res = run["result"]
        assert res["objective"]["after"] < 0.05
        tip = res["verification"]["after"]["requirements"][0]
        assert tip["verdict"] == "met" and tip["montecarlo"]["n"] > 9000
        assert res["verification"]["before"]["requirements"][0]["verdict"] == "not met"
        child = c.get(f"/v1/cases/{run['designed_case_id']}").json()
        assert child["parent_id"] == run["case_id"]
        assert c.get(f"/ui/runs/{run_id}").status_code == 200
        # the CLI against the same server: a design run there, the new version written here
        case_file, design_file, out = tmp_path / "case.json", tmp_path / "design.yaml", tmp_path / "new.json"
        case_file.write_text(json.dumps(case))
        design_file.write_text(json.dumps({"verify": {"method": "fosm"}, "requirements": REQS}))
        assert main(["design", str(case_file), str(design_file), "--server", server.base_url, "--out", str(out),
                     "--json"]) == 0
        remote = json.loads(capsys.readouterr().out)
        assert remote["method"] == "design" and remote["designed_case_id"]
        assert json.loads(out.read_text()) == c.get(f"/v1/cases/{remote['designed_case_id']}").json()["case"]
