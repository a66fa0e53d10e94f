"""Issue 16's done-when test for studies, over real HTTP with real workers: a 2-variable Sobol study
of 32 points, FOSM each, of the paper's case with a tip-off requirement, finishes with a table, a
feasibility plot and a verdict per point; a worker SIGKILLed in the middle of a point loses no
point and does none twice (every point's run executed to success exactly once, by the
``run_executions`` log); and a loopback receiver gets exactly one signed delivery for the study.
SQLite and PostgreSQL (the ``db_url`` backends)."""

from __future__ import annotations

import hashlib
import hmac
import http.server
import json
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from reliability.support import audit, children, holders, sigkill
from sqlalchemy import select

from app.db import Database
from app.models import Run, RunExecution
from sepengine.examples import jeyakumar2006

from .procs import alive, running_server, wait_until

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]

SECRET = "e2e-study-secret"
ENV = {"SEP_LEASE_SECONDS": "3", "SEP_REAP_INTERVAL_S": "0.5", "SEP_POLL_INTERVAL_S": "0.1",
       "SEP_MAX_ATTEMPTS": "3", "SEP_WEBHOOK_SECRET": SECRET, "SEP_WEBHOOK_BACKOFF_S": "0.2"}
# tip-off (the ongoing body's final rate) at most 3.5 deg/s at 99.865 %, over the lateral CG offset and
# one spring's stiffness (the paper's insight: the two trade against each other): met near the axis,
# not met at the largest offsets (at 2 deg/s no point of this range meets it with the case's tolerances)
STUDY = {"name": "cg vs spring 3", "design": "sobol", "points": 32, "seed": 16,
         "variables": [{"path": "bodies.ongoing.cg_y_m", "lower": -0.02, "upper": 0.03},
                       {"path": "springs.stiffness_n_per_m[3]", "lower": 8000.0, "upper": 11000.0}],
         "analysis": {"method": "fosm", "requirements": [{"output": "body_rate_deg_s.ongoing", "max": 3.5}]}}


@pytest.fixture
def receiver() -> Iterator[tuple[str, list[tuple[dict[str, str], bytes]]]]:
    got: list[tuple[dict[str, str], bytes]] = []

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_POST(self) -> None:
            got.append(({k.lower(): v for k, v in self.headers.items()},
                        self.rfile.read(int(self.headers["Content-Length"]))))
            self.send_response(200)
            self.send_header("Content-Length", "0")
            self.end_headers()

        def log_message(self, *args: Any) -> None:
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}/hook", got
    finally:
        server.shutdown()
        server.server_close()


def _kill_a_worker_mid_point(db: Database, server_pid: int, study_id: str) -> str:
    """SIGKILL the worker holding some point of the study while that point is still computing
    (its run still running under the same lease after the worker died); the point's run id."""
    for _ in range(20):
        def running() -> dict[str, int] | None:
            with db.read() as s:
                mine = set(s.scalars(select(Run.id).where(Run.study_id == study_id, Run.status == "running")))
            held = {r: p for r, p in holders(db).items() if r in mine}
            return held or None

        held = wait_until(running, 120, interval=0.05, what="a point of the study to be running")
        run_id, pid = next(iter(held.items()))
        with db.read() as s:
            token = s.scalar(select(Run.lease_token).where(Run.id == run_id))
        assert pid in children(server_pid), (pid, children(server_pid))  # one of this server's workers
        assert sigkill(pid)
        wait_until(lambda p=pid: not alive(p), 10, what=f"worker {pid} to die")
        with db.read() as s:
            row = s.execute(select(Run.status, Run.lease_token).where(Run.id == run_id)).one()
        if row.status == "running" and row.lease_token == token:
            return run_id  # killed while computing that point
    raise AssertionError("could not kill a worker in the middle of a point in 20 tries")


def test_a_sobol_fosm_study_survives_a_worker_kill(db_url: str, tmp_path: Path, receiver: tuple) -> None:
    url, got = receiver
    case = jeyakumar2006().model_dump(mode="json")
    db = Database.connect(db_url)
    try:
        with running_server(db_url, tmp_path, workers=2, extra_env=ENV) as srv, srv.client() as c:
            r = c.post("/v1/studies", json={"case": case, "study": STUDY, "callback_url": url,
                                            "labels": {"mission": "e2e"}}, headers={"Idempotency-Key": "e2e-1"})
            assert r.status_code == 202, r.text
            sid = r.json()["id"]
            killed_point = _kill_a_worker_mid_point(db, srv.proc.pid, sid)

            def finished() -> dict | None:
                s = c.get(f"/v1/studies/{sid}").json()
                return s if s["status"] not in ("queued", "running") else None

            study = wait_until(finished, 420, interval=0.5, what="the study to finish")
            assert study["status"] == "succeeded", study["counts"]
            assert study["progress"] == 1.0 and study["finished_points"] == 32
            points = study["point_runs"]
            assert [p["index"] for p in points] == list(range(32))
            assert all(p["verdict"] in ("met", "not met", "undecided") for p in points), points
            assert len({p["verdict"] for p in points}) >= 2  # the design spans the requirement's edge

            # the first export of an API process starts its pool's process (the engine's imports:
            # tens of seconds on this loaded machine), hence the long timeout of this one request
            table = c.get(f"/v1/studies/{sid}/table", timeout=240).json()
            assert len(table["rows"]) == 32 and all(row["status"] == "ok" for row in table["rows"])
            assert [row["verdict"] for row in table["rows"]] == [p["verdict"] for p in points]
            for row in table["rows"]:  # the verdict is the FOSM margin's sign
                assert (row["requirements.0.margin"] >= 0) == (row["verdict"] == "met")
            csv = c.get(f"/v1/studies/{sid}/table.csv", timeout=120)
            assert csv.status_code == 200 and len(csv.text.splitlines()) == 33
            plot = c.get(f"/v1/studies/{sid}/plots/feasibility.png", timeout=120)  # drawn by the export pool
            assert plot.status_code == 200 and plot.content.startswith(b"\x89PNG")
            assert c.get(f"/ui/studies/{sid}", timeout=120).status_code == 200

            wait_until(lambda: got, 30, what="the study's webhook")
            time.sleep(2.0)  # a duplicate would have arrived by now
            webhook = c.get(f"/v1/studies/{sid}/webhook").json()
    finally:
        db.dispose()

    # no point lost or done twice: each point's run was executed to success exactly once
    run_ids = {p["run_id"] for p in points}
    db = Database.connect(db_url)
    try:
        with db.read() as s:
            execs = list(s.scalars(select(RunExecution).where(RunExecution.run_id.in_(run_ids))))
        report = audit(db, run_ids)
    finally:
        db.dispose()
    assert report.problems == [], report.problems
    succeeded = {rid: sum(e.run_id == rid and e.outcome == "succeeded" for e in execs) for rid in run_ids}
    assert set(succeeded.values()) == {1}, succeeded
    killed = [(e.attempt, e.outcome) for e in sorted(execs, key=lambda e: e.id) if e.run_id == killed_point]
    assert killed[0] == (1, "lost") and killed[-1][1] == "succeeded", killed

    # exactly one signed delivery for the study
    assert len(got) == 1, [b for _, b in got]
    (headers, body), = got
    expected = "sha256=" + hmac.new(SECRET.encode(), body, hashlib.sha256).hexdigest()
    assert hmac.compare_digest(headers["x-sepengine-signature"], expected)
    doc = json.loads(body)
    assert doc["event"] == "study.finished" and doc["study_id"] == sid and doc["status"] == "succeeded"
    assert doc["labels"] == {"mission": "e2e"}
    assert webhook["state"] == "delivered" and len(webhook["attempts"]) == 1
