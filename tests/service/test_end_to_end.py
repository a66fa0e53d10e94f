"""The real service over real HTTP: ``python -m app.serve`` with worker processes.

A SIGKILLed worker's run being requeued and finished by another worker, with the execution log
``[(1, lost), (2, succeeded)]``, is tests/reliability/test_worker_kill.py (both backends, the kill
mid-computation, the retried result equal to the engine's); the SQLite-only copy of it that was
here, with a server of its own, was removed on 2026-12-18 (docs/architecture.md, "Tests").
"""

from __future__ import annotations

import copy
import signal
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from app.db import Database, upgrade_to_head
from app.repositories import WorkerRepository
from sepengine.analysis import AnalysisSpec, run_analysis
from sepengine.examples import jeyakumar2006

from .helpers import postgres_database
from .procs import Server, alive, running_server, wait_until

pytestmark = pytest.mark.slow


def _db(tmp: Path) -> str:
    return f"sqlite:///{tmp / 'e2e.db'}"


@pytest.fixture(scope="module")
def expected() -> dict:
    """The engine's result for the paper's case, computed here first: this also fills Numba's
    on-disk cache, so the worker processes start from compiled code instead of each compiling."""
    return run_analysis(jeyakumar2006(), AnalysisSpec())


@pytest.fixture(scope="module", params=["sqlite", pytest.param("postgresql", marks=pytest.mark.postgres)])
def server(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory,
           expected: dict) -> Iterator[Server]:
    """One server with two workers per backend, shared by the tests of this module."""
    tmp = tmp_path_factory.mktemp("e2e")
    if request.param == "sqlite":
        with running_server(_db(tmp), tmp, workers=2) as s:
            yield s
        return
    databases = postgres_database()
    url = next(databases)
    try:
        with running_server(url, tmp, workers=2) as s:
            yield s
    finally:
        databases.close()


def _wait_final(c: httpx.Client, run_id: str, timeout: float = 120.0) -> dict:
    def final() -> dict | None:
        run = c.get(f"/v1/runs/{run_id}").json()
        return run if run["status"] in ("succeeded", "failed", "cancelled") else None

    return wait_until(final, timeout, what=f"run {run_id} to finish")


def test_paper_case_results_equal_the_engine(server: Server, expected: dict) -> None:
    case = jeyakumar2006()
    with server.client() as c:
        stored = c.post("/v1/cases", json=case.model_dump(mode="json"))
        assert stored.status_code == 201
        r = c.post("/v1/runs", json={"case_id": stored.json()["id"], "analysis": {"method": "nominal"}})
        assert r.status_code == 202
        run = _wait_final(c, r.json()["id"])
        assert run["status"] == "succeeded", run
        expected = dict(expected)
        timeseries = expected.pop("timeseries")
        assert run["result"] == expected
        assert c.get(f"/v1/runs/{run['id']}/timeseries").json() == timeseries

        heavier = copy.deepcopy(case.model_dump(mode="json"))
        heavier["bodies"]["spent"]["mass_kg"]["nominal"] = 3500.0
        v2 = c.post("/v1/cases", params={"parent_id": stored.json()["id"]}, json=heavier).json()
        run2 = _wait_final(c, c.post("/v1/runs", json={"case_id": v2["id"]}).json()["id"])
        cmp = c.get("/v1/compare", params=[("run_id", run["id"]), ("run_id", run2["id"])]).json()
        assert cmp["case_differences"] == [{"path": "bodies.spent.mass_kg.nominal", "values": [3200.0, 3500.0]}]
        rv = next(m for m in cmp["metrics"] if m["path"] == "metrics.relative_velocity_m_s")
        assert rv["abs_diff"][1] == pytest.approx(rv["values"][1] - rv["values"][0])


def test_cancel_running_montecarlo(server: Server) -> None:
    body = {"case": jeyakumar2006().model_dump(mode="json"),
            "analysis": {"method": "montecarlo", "samples": 1_000_000, "seed": 7}}
    with server.client() as c:
        run_id = c.post("/v1/runs", json=body).json()["id"]
        wait_until(lambda: c.get(f"/v1/runs/{run_id}").json()["progress"] > 0.02, 120,
                   what="the Monte Carlo run to make progress")
        assert c.post(f"/v1/runs/{run_id}/cancel").json()["cancel_requested"] is True
        t0 = time.monotonic()
        run = _wait_final(c, run_id, timeout=60)
        assert run["status"] == "cancelled" and run["progress"] < 1.0
        assert time.monotonic() - t0 < 30


def test_sigterm_stops_api_and_workers_and_a_killed_worker_is_replaced(tmp_path: Path) -> None:
    url = _db(tmp_path)
    upgrade_to_head(url)
    db = Database.connect(url)

    def live_workers() -> list[int]:
        with db.read() as s:
            return [w.pid for w in WorkerRepository(s).all() if w.stopped_at is None and alive(w.pid)]

    try:
        with running_server(url, tmp_path, workers=2) as srv:
            pids = wait_until(lambda: (p := live_workers()) and len(p) == 2 and p, 60, what="two workers")
            victim = pids[0]
            import os

            os.kill(victim, signal.SIGKILL)
            wait_until(lambda: not alive(victim), 10, what="the killed worker to die")
            replaced = wait_until(lambda: (p := live_workers()) and len(p) == 2 and victim not in p and p, 60,
                                  what="a replacement worker")
            srv.proc.send_signal(signal.SIGTERM)
            assert srv.proc.wait(40) == 0
            wait_until(lambda: not any(alive(p) for p in replaced), 10, what="workers to exit")
            log = srv.log.read_text()
            assert "restarting" in log and "Traceback" not in log
    finally:
        db.dispose()
