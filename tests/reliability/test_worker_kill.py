"""SIGKILL of a worker in the middle of a computation, on SQLite and on PostgreSQL.

tests/service/test_end_to_end.py had a SQLite-only copy of the first half (the worker holding a
run killed as soon as the run was ``running``, the run succeeding on attempt 2); it was removed as
this test's duplicate on 2026-12-18.  Here: both backends; the kill lands mid-computation
(after the engine reported progress, not during set-up); the retried result must equal the
engine's own result for the same seed (a retry must not publish something different); the retry
is done by a different worker; and a run whose every claim is killed ends ``failed`` with
``lease_expired`` after ``max_attempts`` claims, with no result published.
"""

from __future__ import annotations

from pathlib import Path

import httpx
import pytest
from service.procs import alive, running_server, wait_until

from app.db import Database
from app.repositories import RunRepository, WorkerRepository
from sepengine.analysis import AnalysisSpec, run_analysis
from sepengine.examples import jeyakumar2006

from .support import audit, children, holders, sigkill

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]

# 60 000 Monte Carlo samples of the paper's case take ~1.5 s here on the lane kernel (~40 000
# samples/s with the statistics): long enough to be killed after the first progress write, which
# comes 0.25 s after the claim (20 000 samples, ~0.5 s, were too short for it to be seen reliably),
# short enough for the retry.  One claim, not shards.  A 3 s lease with 0.5 s reaping gets the run
# back in ~4 s.
SPEC = {"method": "montecarlo", "samples": 60_000, "seed": 1}
ENV = {"SEP_LEASE_SECONDS": "3", "SEP_REAP_INTERVAL_S": "0.5", "SEP_POLL_INTERVAL_S": "0.1",
       "SEP_MAX_ATTEMPTS": "2", "SEP_SHARD_SAMPLES": "1000000"}


def _kill_mid_run(c: httpx.Client, db: Database, server_pid: int, run_id: str, attempt: int) -> int:
    """Wait until ``run_id`` is on its ``attempt``-th claim with progress recorded, SIGKILL the
    worker holding it, return that pid."""
    def computing() -> bool:
        run = c.get(f"/v1/runs/{run_id}").json()
        return run["status"] == "running" and run["attempts"] == attempt and run["progress"] > 0.0

    wait_until(computing, 60, interval=0.05, what=f"run {run_id} to compute (attempt {attempt})")
    pid = holders(db)[run_id]
    # The pid comes from the workers table; it must be one of this server's worker children,
    # or the test would be killing something else.
    assert pid in children(server_pid), (pid, children(server_pid))
    assert sigkill(pid)
    wait_until(lambda: not alive(pid), 10, what=f"worker {pid} to die")
    return pid


def test_killed_worker_run_is_finished_by_another_with_one_result(db_url: str, db: Database,
                                                                  tmp_path: Path) -> None:
    case = jeyakumar2006()
    expected = run_analysis(case, AnalysisSpec.model_validate(SPEC))
    expected.pop("timeseries", None)
    body = {"case": case.model_dump(mode="json"), "analysis": SPEC}
    with running_server(db_url, tmp_path, workers=2, extra_env=ENV) as srv, srv.client() as c:
        run_id = c.post("/v1/runs", json=body).json()["id"]
        victim = _kill_mid_run(c, db, srv.proc.pid, run_id, attempt=1)

        def final() -> dict | None:
            run = c.get(f"/v1/runs/{run_id}").json()
            return run if run["status"] in ("succeeded", "failed", "cancelled") else None

        run = wait_until(final, 90, what="the retried run to finish")
        assert run["status"] == "succeeded" and run["attempts"] == 2, run
        assert run["result"] == expected, "the retry published a different result than the engine computes"

        # A run killed on every claim: failed after max_attempts (2), nothing published.
        doomed = c.post("/v1/runs", json=body).json()["id"]
        _kill_mid_run(c, db, srv.proc.pid, doomed, attempt=1)
        _kill_mid_run(c, db, srv.proc.pid, doomed, attempt=2)
        run2 = wait_until(lambda: (r := c.get(f"/v1/runs/{doomed}").json())["status"] != "running"
                          and r["status"] != "queued" and r, 30, what="the doomed run to be failed")
        assert run2["status"] == "failed" and run2["error"]["code"] == "lease_expired", run2
        assert run2["attempts"] == 2 and run2["result"] is None
        log = srv.log.read_text()

    with db.read() as s:
        repo = RunRepository(s)
        first = [(e.attempt, e.outcome, e.worker_id) for e in repo.executions(run_id)]
        second = [(e.attempt, e.outcome) for e in repo.executions(doomed)]
        victim_ids = {w.id for w in WorkerRepository(s).all() if w.pid == victim}
    assert [(a, o) for a, o, _ in first] == [(1, "lost"), (2, "succeeded")], first
    assert first[0][2] in victim_ids and first[1][2] not in victim_ids, "the killed worker is not the one logged"
    assert second == [(1, "lost"), (2, "lost")]
    report = audit(db, {run_id, doomed})
    assert report.problems == []
    assert log.count("restarting") >= 3, "the supervisor did not restart the three killed workers"
