"""Parameter studies over the API, in-process (issue 16 items 2 and 5): a study point is a run -
child case versions and queued runs made in one transaction, claimed fairly with single runs,
cancelled by the runs' own rules; the study's status, progress and one webhook per finished study;
the table (JSON, CSV, Parquet) and the 422s naming the field.  Real worker processes and a
SIGKILL: tests/service/test_studies_e2e.py."""

from __future__ import annotations

import datetime as dt
import io
import threading
import time
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select, update

from app.auth import KeyService
from app.db import Database
from app.models import Case, Run, Study, WebhookOutbox
from app.run_queue import RunQueue
from app.settings import Settings
from app.webhooks import WebhookSender
from app.worker import execute
from sepengine.analysis import run_analysis

from .helpers import work_all, work_one
from .test_labels_webhooks import SECRET, Receiver, _drain, _verify, receiver  # noqa: F401 - the fixture

SOBOL = {"name": "cg and stiffness", "design": "sobol", "points": 8, "seed": 2006,
         "variables": [{"path": "bodies.ongoing.cg_y_m", "lower": -0.02, "upper": 0.03},
                       {"path": "springs.stiffness_n_per_m[3]", "lower": 8000.0, "upper": 11000.0}],
         "analysis": {"method": "fosm", "requirements": [{"output": "body_rate_deg_s.ongoing", "max": 3.5}]}}
GRID = {"name": "cg", "design": "grid", "levels": 3,
        "variables": [{"path": "bodies.ongoing.cg_y_m", "lower": 0.0, "upper": 0.02}],
        "analysis": {"method": "nominal", "requirements": [{"output": "body_rate_deg_s.ongoing", "max": 2.0}]}}


@pytest.fixture
def settings(db_url: str) -> Settings:
    return Settings(database_url=db_url, workers=0, lease_seconds=5.0, max_attempts=2, poll_interval_s=0.05,
                    reap_interval_s=0.2, max_samples=50_000, max_body_bytes=256 * 1024, max_study_points=64,
                    webhook_secret=SECRET, webhook_backoff_s=0.05, webhook_max_attempts=3, webhook_timeout_s=2.0,
                    export_pool="thread")


def _submit(client: TestClient, case: dict, study: dict, **extra: Any) -> dict:
    r = client.post("/v1/studies", json={"case": case, "study": study, **extra})
    assert r.status_code == 202, r.text
    assert r.headers["Location"] == f"/v1/studies/{r.json()['id']}"
    return dict(r.json())


# -- a study is runs ---------------------------------------------------------------------------------
def test_a_study_is_child_cases_and_queued_runs(client: TestClient, database: Database, settings: Settings,
                                                cheap_case: dict) -> None:
    s = _submit(client, cheap_case, SOBOL, labels={"mission": "x"})
    assert s["status"] == "queued" and s["points"] == 8 and s["progress"] == 0.0 and s["labels"] == {"mission": "x"}
    assert s["study"]["seed"] == 2006 and [p["index"] for p in s["point_runs"]] == list(range(8))
    with database.read() as sess:
        runs = {r.id: r for r in sess.scalars(select(Run).where(Run.study_id == s["id"]))}
        cases = {c.id: c for c in sess.scalars(select(Case).where(Case.parent_id == s["case_id"]))}
    assert len(runs) == 8 and len(cases) == 8
    for p in s["point_runs"]:
        run = runs[p["run_id"]]
        assert (run.status, run.point_index, run.queue_rank, run.method) == ("queued", p["index"], p["index"], "fosm")
        assert run.analysis["requirements"][0]["max"] == 3.5 and run.analysis["history"] is False
        case = cases[run.case_id]
        assert case.name == f"{cheap_case['name']} / cg and stiffness #{p['index']}"
        # the point's values are its case's nominals, tolerances kept
        assert case.body["bodies"]["ongoing"]["cg_y_m"]["nominal"] == pytest.approx(p["values"]["bodies.ongoing.cg_y_m"])
        assert case.body["bodies"]["ongoing"]["cg_y_m"]["tolerance"] == \
            cheap_case["bodies"]["ongoing"]["cg_y_m"]["tolerance"]
        over = {o["index"]: o for o in case.body["springs"]["overrides"]}
        assert over[3]["stiffness_n_per_m"] == pytest.approx(p["values"]["springs.stiffness_n_per_m[3]"])
        assert -0.02 <= p["values"]["bodies.ongoing.cg_y_m"] <= 0.03
    # each point is a run of the runs API, with its own page
    rid = s["point_runs"][0]["run_id"]
    assert client.get(f"/v1/runs/{rid}").json()["status"] == "queued"

    work_one(database, settings)
    mid = client.get(f"/v1/studies/{s['id']}").json()
    assert mid["status"] == "running" and mid["finished_points"] == 1 and mid["progress"] == pytest.approx(1 / 8)
    assert len(work_all(database, settings)) == 7
    done = client.get(f"/v1/studies/{s['id']}").json()
    assert done["status"] == "succeeded" and done["progress"] == 1.0 and done["finished_at"] is not None
    assert done["counts"] == {"succeeded": 8}
    verdicts = [p["verdict"] for p in done["point_runs"]]
    assert set(verdicts) == {"met", "not met"}  # 3.5 deg/s: met near the axis, not at the largest offsets
    for p in done["point_runs"]:
        result = client.get(f"/v1/runs/{p['run_id']}").json()["result"]
        assert p["verdicts"] == [result["requirements"][0]["verdict"]]


def test_the_table_in_json_csv_and_parquet(client: TestClient, database: Database, settings: Settings,
                                           cheap_case: dict) -> None:
    s = _submit(client, cheap_case, SOBOL)
    work_all(database, settings)
    t = client.get(f"/v1/studies/{s['id']}/table")
    assert t.status_code == 200, t.text
    doc = t.json()
    cols = {c["key"]: c for c in doc["columns"]}
    assert cols["bodies.ongoing.cg_y_m"]["unit"] == "m" and cols["requirements.0.margin"]["unit"] == "deg/s"
    rows = doc["rows"]
    assert [r["point"] for r in rows] == list(range(8))
    pts = client.get(f"/v1/studies/{s['id']}").json()["point_runs"]
    for r, p in zip(rows, pts):
        result = client.get(f"/v1/runs/{p['run_id']}").json()["result"]
        stat = result["statistics"]["body_rate_deg_s.ongoing"]
        assert r["status"] == "ok" and r["body_rate_deg_s.ongoing.std"] == stat["std"]
        assert r["requirements.0.margin"] == pytest.approx(3.5 - stat["upper"])
        assert r["verdict"] == p["verdict"]
        assert r["bodies.ongoing.cg_y_m"] == p["values"]["bodies.ongoing.cg_y_m"]
    best = doc["best"]
    assert best["value"] == max(r["requirements.0.margin"] for r in rows) and best["verdict"] == "met"

    csv_r = client.get(f"/v1/studies/{s['id']}/table.csv")
    assert csv_r.status_code == 200 and csv_r.headers["content-type"].startswith("text/csv")
    lines = csv_r.text.splitlines()
    assert len(lines) == 9 and "bodies.ongoing.cg_y_m (m) [bodies.ongoing.cg_y_m]" in lines[0]

    pq = pytest.importorskip("pyarrow.parquet")
    p_r = client.get(f"/v1/studies/{s['id']}/table.parquet")
    assert p_r.status_code == 200, p_r.text
    table = pq.read_table(io.BytesIO(p_r.content))
    assert table.num_rows == 8
    assert table.column("requirements.0.margin").to_pylist() == [r["requirements.0.margin"] for r in rows]
    assert table.schema.field("bodies.ongoing.cg_y_m").metadata[b"unit"] == b"m"


def test_parquet_without_pyarrow_is_406(client: TestClient, cheap_case: dict, monkeypatch: pytest.MonkeyPatch) -> None:
    from app import study_service

    s = _submit(client, cheap_case, GRID)
    monkeypatch.setattr(study_service, "parquet_available", lambda: False)
    r = client.get(f"/v1/studies/{s['id']}/table.parquet")
    assert r.status_code == 406 and r.headers["content-type"] == "application/problem+json"
    assert "pyarrow" in r.json()["detail"]


# -- bad input ---------------------------------------------------------------------------------------
@pytest.mark.parametrize(("change", "field"), [
    ({"variables": [{"path": "bodies.ongoing.nope_m", "lower": 0.0, "upper": 1.0}]}, "study.variables.0.path"),
    ({"variables": [{"path": "springs.stiffness_n_per_m[99]", "lower": 1.0, "upper": 2.0}]}, "study.variables.0.path"),
    ({"variables": [{"path": "bodies.ongoing.cg_y_m", "lower": 0.02, "upper": 0.01}]}, "study.variables.0.upper"),
    ({"points": 128}, "study.points"),  # the server's SEP_MAX_STUDY_POINTS (64 here)
    ({"points": 12}, "study.points"),  # Sobol: powers of two only
    ({"analysis": {"method": "fosm", "requirements": [{"output": "no_such_output", "max": 1.0}]}},
     "study.analysis.requirements.0.output"),
    ({"analysis": {"method": "montecarlo", "samples": 60_000}, "points": 2}, "study.analysis.samples"),
    ({"design": "bogus"}, "study.design"),
])
def test_bad_studies_are_422_naming_the_field(client: TestClient, cheap_case: dict, change: dict, field: str) -> None:
    r = client.post("/v1/studies", json={"case": cheap_case, "study": {**SOBOL, **change}})
    assert r.status_code == 422, r.text
    assert r.headers["content-type"] == "application/problem+json"
    assert any(e["field"] == field for e in r.json()["errors"]), r.json()


def test_a_grid_over_the_server_limit_names_its_levels(client: TestClient, cheap_case: dict) -> None:
    r = client.post("/v1/studies", json={"case": cheap_case, "study": {**GRID, "levels": 65}})
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "study.levels"
    assert "SEP_MAX_STUDY_POINTS" in r.json()["errors"][0]["reason"]


def test_case_id_and_case_rules(client: TestClient, cheap_case: dict) -> None:
    r = client.post("/v1/studies", json={"case_id": "00000000-0000-0000-0000-000000000000", "study": GRID})
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "case_id"
    r = client.post("/v1/studies", json={"study": GRID})
    assert r.status_code == 422
    stored = client.post("/v1/cases", json=cheap_case).json()["id"]
    s = client.post("/v1/studies", json={"case_id": stored, "study": GRID})
    assert s.status_code == 202 and s.json()["case_id"] == stored
    r = client.post("/v1/studies", json={"case": cheap_case, "study": GRID, "callback_url": "http://example.com/h"})
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "callback_url"


def test_idempotency_key(client: TestClient, database: Database, cheap_case: dict) -> None:
    body = {"case": cheap_case, "study": {**SOBOL, "seed": None}}  # the seed is chosen by the server
    a = client.post("/v1/studies", json=body, headers={"Idempotency-Key": "k1"})
    b = client.post("/v1/studies", json=body, headers={"Idempotency-Key": "k1"})
    assert a.status_code == 202 and b.status_code == 200 and a.json()["id"] == b.json()["id"]
    assert a.json()["study"]["seed"] == b.json()["study"]["seed"]
    c = client.post("/v1/studies", json={**body, "labels": {"x": "1"}}, headers={"Idempotency-Key": "k1"})
    assert c.status_code == 422 and c.json()["type"].endswith("idempotency-key-reused")
    with database.read() as s:
        assert s.scalar(select(func.count()).select_from(Study)) == 1
        assert s.scalar(select(func.count()).select_from(Run)) == 8


def test_an_impossible_point_fails_alone(client: TestClient, database: Database, settings: Settings,
                                         cheap_case: dict) -> None:
    # izz = 2000 breaks the inertia triangle inequality: that point's failure, not the study's
    study = {"name": "inertia", "design": "grid", "variables": [{"path": "bodies.ongoing.izz_kg_m2",
                                                                 "levels": [800.0, 2000.0]}],
             "analysis": {"method": "nominal"}}
    s = _submit(client, cheap_case, study)
    bad = s["point_runs"][1]
    assert bad["status"] == "failed" and bad["error"]["code"] == "invalid_case" and "triangle" in bad["error"]["message"]
    assert s["finished_points"] == 1 and s["status"] == "running"
    work_all(database, settings)
    done = client.get(f"/v1/studies/{s['id']}").json()
    assert done["status"] == "partial" and done["counts"] == {"succeeded": 1, "failed": 1}
    rows = client.get(f"/v1/studies/{s['id']}/table").json()["rows"]
    assert [r["status"] for r in rows] == ["ok", "invalid"]


def test_a_study_of_impossible_points_only_ends_at_once(client: TestClient, database: Database,
                                                        settings: Settings, cheap_case: dict,
                                                        receiver: Receiver) -> None:  # noqa: F811
    study = {"name": "inertia", "design": "grid", "variables": [{"path": "bodies.ongoing.izz_kg_m2",
                                                                 "levels": [2000.0, 3000.0]}],
             "analysis": {"method": "nominal"}}
    s = _submit(client, cheap_case, study, callback_url=receiver.url)
    assert s["status"] == "failed" and s["progress"] == 1.0
    assert _drain(WebhookSender(database, settings)) == 1
    (doc,) = [_verify(h, b) for h, b in receiver.got]
    assert doc["event"] == "study.finished" and doc["study_id"] == s["id"] and doc["status"] == "failed"


# -- the queue: fair sharing ---------------------------------------------------------------------------
def _claim_order(database: Database, settings: Settings) -> list[str]:
    order = []
    while (item := work_one(database, settings)) is not None:
        order.append(item[0])
    return order


def test_a_single_run_does_not_wait_for_a_whole_study(client: TestClient, database: Database,
                                                      settings: Settings, cheap_case: dict) -> None:
    a = _submit(client, cheap_case, {**GRID, "name": "a", "levels": 4})
    single = client.post("/v1/runs", json={"case": cheap_case, "analysis": {"method": "nominal",
                                                                             "history": False}}).json()["id"]
    b = _submit(client, cheap_case, {**GRID, "name": "b", "levels": 3})
    pa = [p["run_id"] for p in a["point_runs"]]
    pb = [p["run_id"] for p in b["point_runs"]]
    # rank 0: a#0, the single run, b#0 (by creation); then a#1, b#1; a#2, b#2; a#3
    assert _claim_order(database, settings) == [pa[0], single, pb[0], pa[1], pb[1], pa[2], pb[2], pa[3]]


def test_the_claim_uses_the_rank_index(database: Database, backend: str) -> None:
    from app.ids import utcnow
    from app.repositories import RunRepository

    with database.read() as s:
        conn = s.connection()
        stmt = "EXPLAIN QUERY PLAN " if backend == "sqlite" else "EXPLAIN "
        sql = ("SELECT id FROM runs WHERE status = 'queued' ORDER BY queue_rank, created_at, id LIMIT 1")
        plan = " ".join(str(r) for r in conn.exec_driver_sql(stmt + sql))
    if backend == "sqlite":
        assert "ix_runs_status_queue_rank_created_at_id" in plan, plan
    with database.write() as s:  # the repository's own claim on an empty queue
        assert RunRepository(s).claim("w", "t", utcnow(), utcnow()) is None


# -- cancel ------------------------------------------------------------------------------------------
def test_cancel_a_study_cancels_its_points(client: TestClient, database: Database, settings: Settings,
                                           cheap_case: dict, receiver: Receiver) -> None:  # noqa: F811
    s = _submit(client, cheap_case, {**GRID, "levels": 4}, callback_url=receiver.url)
    work_one(database, settings)  # point 0 succeeds
    queue = RunQueue(database, settings)
    claim = queue.claim("w")  # point 1 is running
    assert claim is not None and claim.run_id == s["point_runs"][1]["run_id"]
    c = client.post(f"/v1/studies/{s['id']}/cancel")
    assert c.status_code == 200, c.text
    body = c.json()
    assert body["cancel_requested"] and body["status"] == "running"
    assert [p["status"] for p in body["point_runs"]] == ["succeeded", "running", "cancelled", "cancelled"]
    assert client.get(f"/v1/runs/{claim.run_id}").json()["cancel_requested"] is True
    sender = WebhookSender(database, settings)
    assert _drain(sender) == 0  # a point is still running: the study has not ended
    assert execute(queue, claim, settings, threading.Event()) == "cancelled"  # stops at its checkpoint
    done = client.get(f"/v1/studies/{s['id']}").json()
    assert done["status"] == "cancelled" and done["progress"] == 1.0
    assert _drain(sender) == 1
    (doc,) = [_verify(h, b) for h, b in receiver.got]
    assert doc["status"] == "cancelled" and doc["event"] == "study.finished"
    assert client.post(f"/v1/studies/{s['id']}/cancel").status_code == 200  # cancelling again: as it is


def test_cancel_a_finished_study_is_409(client: TestClient, database: Database, settings: Settings,
                                        cheap_case: dict) -> None:
    s = _submit(client, cheap_case, GRID)
    work_all(database, settings)
    r = client.post(f"/v1/studies/{s['id']}/cancel")
    assert r.status_code == 409
    assert client.post("/v1/studies/00000000-0000-0000-0000-000000000000/cancel").status_code == 404


def test_a_point_cancelled_alone_makes_the_study_partial(client: TestClient, database: Database,
                                                         settings: Settings, cheap_case: dict) -> None:
    s = _submit(client, cheap_case, GRID)
    client.post(f"/v1/runs/{s['point_runs'][2]['run_id']}/cancel")
    work_all(database, settings)
    assert client.get(f"/v1/studies/{s['id']}").json()["status"] == "partial"


# -- one webhook per finished study --------------------------------------------------------------------
def test_exactly_one_signed_delivery_per_finished_study(client: TestClient, database: Database,
                                                        settings: Settings, cheap_case: dict,
                                                        receiver: Receiver) -> None:  # noqa: F811
    ids = [_submit(client, cheap_case, {**GRID, "name": f"s{i}"}, callback_url=receiver.url,
                   labels={"i": str(i)})["id"] for i in range(2)]
    plain = _submit(client, cheap_case, GRID)["id"]
    sender = WebhookSender(database, settings)
    assert client.get(f"/v1/studies/{ids[0]}/webhook").json()["state"] == "waiting"
    while work_one(database, settings) is not None:
        _drain(sender)  # after every point: only a finished study has anything to deliver
    time.sleep(0.2)
    docs = [_verify(h, b) for h, b in receiver.got]
    assert sorted(d["study_id"] for d in docs) == sorted(ids)
    for d in docs:
        assert d["event"] == "study.finished" and d["status"] == "succeeded" and d["attempt"] == 1
        assert d["labels"] == {"i": str(ids.index(d["study_id"]))}
        assert d["links"]["study"] == f"/v1/studies/{d['study_id']}"
    w = client.get(f"/v1/studies/{ids[0]}/webhook").json()
    assert w["state"] == "delivered" and [a["status_code"] for a in w["attempts"]] == [200]
    assert client.get(f"/v1/studies/{plain}/webhook").json()["state"] == "none"
    with database.read() as s:
        assert s.scalar(select(func.count()).select_from(WebhookOutbox)) == 2


def test_a_study_whose_last_point_is_failed_by_the_reaper_ends(client: TestClient, database: Database,
                                                               settings: Settings, cheap_case: dict,
                                                               receiver: Receiver) -> None:  # noqa: F811
    s = _submit(client, cheap_case, {**GRID, "levels": 2}, callback_url=receiver.url)
    work_one(database, settings)
    last = s["point_runs"][1]["run_id"]
    queue = RunQueue(database, settings)
    for _ in range(settings.max_attempts):  # every claim of the last point lost
        assert queue.claim("vanishing-worker") is not None
        with database.write() as sess:
            sess.execute(update(Run).where(Run.id == last)
                         .values(lease_expires_at=dt.datetime.now(dt.UTC) - dt.timedelta(seconds=1)))
        queue.reap()
    done = client.get(f"/v1/studies/{s['id']}").json()
    assert done["status"] == "partial" and done["point_runs"][1]["error"]["code"] == "lease_expired"
    assert _drain(WebhookSender(database, settings)) == 1


def test_the_last_two_points_ending_at_once_end_the_study_once(client: TestClient, database: Database,
                                                               settings: Settings, cheap_case: dict) -> None:
    """Two workers publishing the study's last two points concurrently: whichever commits second
    sees the other's point ended (the study row lock), so the study ends once, with one intent."""
    s = _submit(client, cheap_case, {**GRID, "levels": 2}, callback_url="http://127.0.0.1:9/hook")
    queue = RunQueue(database, settings)
    claims = [queue.claim("w1"), queue.claim("w2")]
    assert all(c is not None for c in claims)
    case = cheap_case
    from sepengine.analysis import AnalysisSpec
    from sepengine.case import SeparationCase

    result = run_analysis(SeparationCase.model_validate(case), AnalysisSpec(history=False))
    barrier = threading.Barrier(2)
    ok: list[bool] = []

    def publish(c: Any) -> None:
        barrier.wait()
        ok.append(queue.succeed(c, dict(result)))

    threads = [threading.Thread(target=publish, args=(c,)) for c in claims]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert ok == [True, True]
    done = client.get(f"/v1/studies/{s['id']}").json()
    assert done["status"] == "succeeded" and done["finished_points"] == 2
    with database.read() as sess:
        assert sess.scalar(select(func.count()).select_from(WebhookOutbox)
                           .where(WebhookOutbox.study_id == s["id"])) == 1


# -- lists and owners ----------------------------------------------------------------------------------
def test_list_filters_and_keyset_pagination(client: TestClient, cheap_case: dict) -> None:
    made = [_submit(client, cheap_case, {**GRID, "name": f"s{i}", "levels": 2},
                    labels={"mission": "x" if i % 2 == 0 else "y"})["id"] for i in range(5)]
    for sort, expect in (("-created_at", [made[4], made[2], made[0]]), ("created_at", [made[0], made[2], made[4]])):
        seen: list[str] = []
        cursor = None
        while True:
            params: list[tuple[str, Any]] = [("label", "mission:x"), ("limit", 2), ("sort", sort)]
            if cursor:
                params.append(("cursor", cursor))
            page = client.get("/v1/studies", params=params).json()
            seen += [i["id"] for i in page["items"]]
            cursor = page["next_cursor"]
            if cursor is None:
                break
        assert seen == expect
    assert client.get("/v1/studies", params={"label": "nocolon"}).status_code == 422
    assert client.get("/v1/studies", params={"cursor": "bogus"}).json()["errors"][0]["field"] == "cursor"
    assert len(client.get("/v1/studies", params={"status": "queued"}).json()["items"]) == 5


def test_another_keys_study_is_not_found_on_every_route(client: TestClient, database: Database,
                                                        settings: Settings, cheap_case: dict) -> None:
    from .test_auth import bearer, routes

    keys = KeyService(database)
    alice, bob = bearer(keys.create("alice")[1]), bearer(keys.create("bob")[1])
    r = client.post("/v1/studies", json={"case": cheap_case, "study": GRID}, headers=alice)
    sid = r.json()["id"]
    work_all(database, settings)
    assert client.get(f"/v1/studies/{sid}", headers=alice).json()["status"] == "succeeded"
    checked = 0
    for path, methods in routes(client.app):
        if "{study_id}" not in path:
            continue
        url = path.replace("{study_id}", sid).replace("{name}.{fmt}", "response.svg").replace("{fmt}", "csv")
        for method in methods - {"HEAD"}:  # (the Origin: the /ui form's same-origin check passes)
            assert client.request(method, url, headers={**bob, "Origin": "http://testserver"}).status_code == 404, url
            checked += 1
    assert checked >= 6
    assert client.get("/v1/studies", headers=bob).json()["items"] == []
    assert client.get("/v1/studies").status_code == 401


# -- plots ---------------------------------------------------------------------------------------------
def test_study_plots(client: TestClient, database: Database, settings: Settings, cheap_case: dict) -> None:
    s = _submit(client, cheap_case, SOBOL)
    work_all(database, settings)
    base = f"/v1/studies/{s['id']}/plots"
    for name in ("feasibility", "response", "response.body_rate_deg_s.ongoing", "response.gap_m"):
        png = client.get(f"{base}/{name}.png")
        assert png.status_code == 200, (name, png.text)
        assert png.headers["content-type"] == "image/png" and png.content.startswith(b"\x89PNG")
    svg = client.get(f"{base}/feasibility.svg")
    assert svg.headers["content-type"].startswith("image/svg+xml") and b"<svg" in svg.content
    assert b"feasibility" in svg.content  # the title says what it is
    r = client.get(f"{base}/response.no_such_output.png")
    assert r.status_code == 404 and "feasibility" in r.json()["detail"]  # names the plots it has
    one = _submit(client, cheap_case, GRID)
    assert client.get(f"/v1/studies/{one['id']}/plots/feasibility.png").status_code == 404  # one variable
    assert client.get(f"/v1/studies/{one['id']}/plots/response.png").status_code == 200  # drawn before it ends
