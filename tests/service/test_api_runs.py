"""/v1/runs, /v1/compare and the health probes, with the queue driven in-process."""

from __future__ import annotations

import copy
import csv
import io

import pytest
from fastapi.testclient import TestClient

from app.db import Database
from app.settings import Settings
from sepengine.analysis import AnalysisSpec, run_analysis
from sepengine.case import SeparationCase

from .helpers import strip_timeseries, work_all
from .test_api_cases import _assert_problem


def test_submit_by_case_id_runs_and_publishes(client: TestClient, database: Database, settings: Settings,
                                              paper_case: dict) -> None:
    cid = client.post("/v1/cases", json=paper_case).json()["id"]
    r = client.post("/v1/runs", json={"case_id": cid})
    assert r.status_code == 202, r.text
    run = r.json()
    assert r.headers["location"] == f"/v1/runs/{run['id']}"
    assert run["status"] == "queued" and run["progress"] == 0.0 and run["attempts"] == 0
    assert run["analysis"]["method"] == "nominal"

    assert work_all(database, settings) == [(run["id"], "succeeded")]
    done = client.get(r.headers["location"]).json()
    assert done["status"] == "succeeded" and done["progress"] == 1.0 and done["attempts"] == 1
    assert done["started_at"] and done["finished_at"] and done["error"] is None
    expected = strip_timeseries(run_analysis(SeparationCase.model_validate(paper_case), AnalysisSpec()))
    assert done["result"] == expected
    assert done["max_body_rate_deg_s"] == max(expected["metrics"]["body_rate_deg_s"].values())
    assert done["gap_m"] == expected["metrics"]["gap_m"]

    ts = client.get(f"/v1/runs/{run['id']}/timeseries").json()
    assert set(ts) >= {"t_s", "relative_velocity_m_s", "ongoing.r_deg_s"}
    rows = list(csv.reader(io.StringIO(client.get(f"/v1/runs/{run['id']}/timeseries?format=csv").text)))
    assert rows[0] == list(ts) and len(rows) == len(ts["t_s"]) + 1
    assert float(rows[-1][0]) == ts["t_s"][-1]


def test_inline_case_is_stored_once(client: TestClient, cheap_case: dict) -> None:
    a = client.post("/v1/runs", json={"case": cheap_case, "analysis": {"history": False}}).json()
    b = client.post("/v1/runs", json={"case": cheap_case}).json()
    assert a["case_id"] == b["case_id"] and a["id"] != b["id"]
    assert client.get(f"/v1/cases/{a['case_id']}").json()["case"] == cheap_case


def test_idempotency_key(client: TestClient, cheap_case: dict) -> None:
    body = {"case": cheap_case}
    first = client.post("/v1/runs", json=body, headers={"Idempotency-Key": "k1"})
    again = client.post("/v1/runs", json=body, headers={"Idempotency-Key": "k1"})
    assert first.status_code == 202 and again.status_code == 200
    assert again.json()["id"] == first.json()["id"] and again.headers["location"] == first.headers["location"]
    other = _assert_problem(client.post("/v1/runs", json={"case": cheap_case, "analysis": {"method": "fosm"}},
                                        headers={"Idempotency-Key": "k1"}), 422)
    assert other["type"].endswith("idempotency-key-reused")
    assert client.post("/v1/runs", json=body, headers={"Idempotency-Key": "k2"}).json()["id"] != first.json()["id"]


def test_bad_run_requests(client: TestClient, cheap_case: dict) -> None:
    e = _assert_problem(client.post("/v1/runs", json={}), 422)
    assert e["errors"][0]["field"] == "case_id"
    e = _assert_problem(client.post("/v1/runs", json={"case_id": "missing"}), 422)
    assert e["errors"][0]["field"] == "case_id"
    e = _assert_problem(client.post("/v1/runs", json={"case": cheap_case, "analysis": {"method": "magic"}}), 422)
    assert e["errors"][0]["field"] == "analysis.method"
    e = _assert_problem(client.post("/v1/runs", json={"case": cheap_case,
                                                      "analysis": {"method": "montecarlo", "samples": 10**6}}), 422)
    assert e["errors"][0]["field"] == "analysis.samples"
    bad = copy.deepcopy(cheap_case)
    bad["bodies"]["ongoing"]["mass_kg"] = -1
    e = _assert_problem(client.post("/v1/runs", json={"case": bad}), 422)
    assert e["errors"][0]["field"] == "case.bodies.ongoing.mass_kg"
    _assert_problem(client.get("/v1/runs/missing"), 404)


def test_montecarlo_seed_is_chosen_and_stored(client: TestClient, cheap_case: dict) -> None:
    run = client.post("/v1/runs", json={"case": cheap_case, "analysis": {"method": "montecarlo",
                                                                         "samples": 100}}).json()
    assert isinstance(run["analysis"]["seed"], int)


def test_cancel_queued_run_never_starts(client: TestClient, database: Database, settings: Settings,
                                        cheap_case: dict) -> None:
    run = client.post("/v1/runs", json={"case": cheap_case}).json()
    r = client.post(f"/v1/runs/{run['id']}/cancel")
    assert r.status_code == 200 and r.json()["status"] == "cancelled" and r.json()["finished_at"]
    assert work_all(database, settings) == []
    assert client.get(f"/v1/runs/{run['id']}").json()["attempts"] == 0
    _assert_problem(client.get(f"/v1/runs/{run['id']}/timeseries"), 409)
    assert client.post(f"/v1/runs/{run['id']}/cancel").json()["status"] == "cancelled"  # idempotent


def test_cancel_finished_run_is_a_conflict(client: TestClient, database: Database, settings: Settings,
                                           cheap_case: dict) -> None:
    run = client.post("/v1/runs", json={"case": cheap_case, "analysis": {"history": False}}).json()
    work_all(database, settings)
    _assert_problem(client.post(f"/v1/runs/{run['id']}/cancel"), 409)
    _assert_problem(client.get(f"/v1/runs/{run['id']}/timeseries"), 404)  # history was off


def _submit(client: TestClient, case: dict, mass: float) -> str:
    c = copy.deepcopy(case)
    c["bodies"]["spent"]["mass_kg"]["nominal"] = mass
    return client.post("/v1/runs", json={"case": c, "analysis": {"history": False}}).json()["id"]


def test_list_filters_sort_and_cursor(client: TestClient, database: Database, settings: Settings,
                                      cheap_case: dict) -> None:
    ids = [_submit(client, cheap_case, m) for m in (2000.0, 3200.0, 5000.0, 8000.0)]
    work_all(database, settings)
    queued = client.post("/v1/runs", json={"case": cheap_case}).json()["id"]
    runs = {i: client.get(f"/v1/runs/{i}").json() for i in ids}

    page = client.get("/v1/runs").json()
    assert [r["id"] for r in page["items"]] == [queued, *reversed(ids)]  # newest first
    assert [r["id"] for r in client.get("/v1/runs", params={"status": "queued"}).json()["items"]] == [queued]
    assert len(client.get("/v1/runs", params={"method": "fosm"}).json()["items"]) == 0

    rates = sorted(r["max_body_rate_deg_s"] for r in runs.values())
    cut = (rates[1] + rates[2]) / 2
    above = client.get("/v1/runs", params={"max_body_rate_deg_s_gt": cut}).json()["items"]
    assert {r["id"] for r in above} == {i for i, r in runs.items() if r["max_body_rate_deg_s"] > cut}
    assert len(above) == 2

    # sorted by a result column, two per page, following the cursor
    seen, cursor = [], None
    while True:
        params = {"sort": "-gap_m", "limit": 2, **({"cursor": cursor} if cursor else {})}
        page = client.get("/v1/runs", params=params).json()
        seen += page["items"]
        cursor = page["next_cursor"]
        if not cursor:
            break
    assert [r["id"] for r in seen] == sorted(ids, key=lambda i: runs[i]["gap_m"], reverse=True)

    created = runs[ids[1]]["created_at"]
    after = client.get("/v1/runs", params={"created_after": created, "sort": "created_at"}).json()["items"]
    assert [r["id"] for r in after] == [ids[2], ids[3], queued]
    _assert_problem(client.get("/v1/runs", params={"sort": "bogus"}), 422)
    _assert_problem(client.get("/v1/runs", params={"limit": 500}), 422)
    _assert_problem(client.get("/v1/runs", params={"sort": "gap_m", "cursor": page.get("next_cursor") or "x"}), 422)
    _assert_problem(client.get("/v1/runs", params={"max_body_rate_deg_s_gt": "high"}), 422)


def test_compare_runs(client: TestClient, database: Database, settings: Settings, cheap_case: dict) -> None:
    a = _submit(client, cheap_case, 3200.0)
    b = _submit(client, cheap_case, 3520.0)
    work_all(database, settings)
    cmp = client.get("/v1/compare", params=[("run_id", a), ("run_id", b)]).json()
    assert [r["id"] for r in cmp["runs"]] == [a, b]
    assert cmp["case_differences"] == [{"path": "bodies.spent.mass_kg.nominal", "values": [3200.0, 3520.0]}]
    m = {x["path"]: x for x in cmp["metrics"]}
    gap = m["metrics.gap_m"]
    ra, rb = (client.get(f"/v1/runs/{i}").json()["result"] for i in (a, b))
    assert gap["values"] == [ra["metrics"]["gap_m"], rb["metrics"]["gap_m"]]
    assert gap["abs_diff"][0] == 0.0 and gap["abs_diff"][1] == pytest.approx(gap["values"][1] - gap["values"][0])
    assert gap["rel_diff"][1] == pytest.approx(gap["abs_diff"][1] / abs(gap["values"][0]))
    assert "final_state.ongoing.r_deg_s" in m and "metrics.body_rate_deg_s.spent" in m
    assert "metrics.recontact" not in m  # booleans are not metrics
    _assert_problem(client.get("/v1/compare", params={"run_id": a}), 422)
    _assert_problem(client.get("/v1/compare", params=[("run_id", a), ("run_id", "nope")]), 404)


def test_health_and_readiness(client: TestClient, database: Database, settings: Settings) -> None:
    assert client.get("/healthz").json() == {"status": "ok"}
    r = client.get("/readyz")
    body = _assert_problem(r, 503)
    assert body["checks"] == {"database": "ok", "migrations": "ok", "worker": "no worker has reported"}
    from app.worker_registry import WorkerRegistry

    WorkerRegistry(database, settings).worker_beat("w1", "host", 1)
    r = client.get("/readyz")
    assert r.status_code == 200 and r.json()["status"] == "ready"
