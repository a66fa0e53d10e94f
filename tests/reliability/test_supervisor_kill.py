"""SIGKILL of the supervisor (``python -m app.serve``) while its worker computes a long run.

Its workers must not outlive it: each asks the kernel for SIGTERM when its parent dies
(``prctl(PR_SET_PDEATHSIG)``, app/worker.py), stops at the engine's next checkpoint and hands the
run back to the queue (``released``).  Before that a worker only checked ``getppid()`` between two
jobs, so an orphan went on computing its run to the end (with a longer run, for an hour) and only
then exited.  Here the run takes 10 to 35 s of compute (idle to loaded machine) and the workers
must be gone within 8 s of the kill (they take 0.5 to 1.5 s); then a new service on the same
database must complete the run, exactly once.  The new service splits it into shards (the default
``SEP_SHARD_SAMPLES``), so its 2 workers share the recomputation.
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from service.procs import alive, running_server, wait_until

from app.db import Database
from app.repositories import RunRepository
from sepengine.examples import jeyakumar2006

from .support import audit, children, holders, sigkill

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]

# ~10 s of compute on an idle core here (~28 000 samples/s), ~35 s with the machine loaded: an
# orphan that finishes its run first is still alive 8 s after the kill.
SPEC = {"method": "montecarlo", "samples": 300_000, "seed": 7}
ENV = {"SEP_LEASE_SECONDS": "3", "SEP_REAP_INTERVAL_S": "0.5", "SEP_POLL_INTERVAL_S": "0.1"}
FIRST = {**ENV, "SEP_SHARD_SAMPLES": "1000000"}  # one claim, not shards: the orphan question is about a long job


def test_killed_supervisor_leaves_no_worker_and_its_run_completes_once(db_url: str, db: Database,
                                                                       tmp_path: Path) -> None:
    body = {"case": jeyakumar2006().model_dump(mode="json"), "analysis": SPEC}
    survivors: list[int] = []
    (tmp_path / "first").mkdir()
    try:
        with running_server(db_url, tmp_path / "first", workers=2, extra_env=FIRST) as srv, srv.client() as c:
            run_id = c.post("/v1/runs", json=body).json()["id"]

            def computing() -> bool:
                run = c.get(f"/v1/runs/{run_id}").json()
                return run["status"] == "running" and run["progress"] > 0.0

            wait_until(computing, 120, interval=0.1, what="the run to compute")
            workers = children(srv.proc.pid)
            assert len(workers) == 2 and holders(db)[run_id] in workers, (workers, holders(db))
            survivors = workers
            assert sigkill(srv.proc.pid)
            srv.proc.wait(10)
            t_kill = time.monotonic()
            wait_until(lambda: not any(alive(p) for p in workers), 8, interval=0.05,
                       what=f"the workers {workers} to exit after their supervisor was SIGKILLed")
            gone_after = time.monotonic() - t_kill
    finally:
        for pid in survivors:  # never leave an orphan behind, even when the test fails
            if alive(pid):
                sigkill(pid)

    # The worker that held the run handed it back on its way out.
    with db.read() as s:
        run = RunRepository(s).get(run_id)
        assert run is not None
        state = (run.status, run.lease_token, run.attempts)
        outcomes = [e.outcome for e in RunRepository(s).executions(run_id)]
    assert state == ("queued", None, 0) and outcomes == ["released"], (state, outcomes)

    (tmp_path / "second").mkdir()
    t_start = time.monotonic()
    with running_server(db_url, tmp_path / "second", workers=2, extra_env=ENV) as srv, srv.client() as c:
        ready_after = time.monotonic() - t_start  # API answering and a worker warmed up (issue 17 item 6)
        final = wait_until(lambda: (r := c.get(f"/v1/runs/{run_id}").json())["status"]
                           in ("succeeded", "failed", "cancelled") and r, 180, interval=0.5,
                           what="the new service to complete the interrupted run")
    assert final["status"] == "succeeded" and final["attempts"] == 1, final
    with db.read() as s:
        execs = RunRepository(s).executions(run_id)
        outcomes = [e.outcome for e in execs if e.shard is None]
        shards = sorted((e.shard, e.outcome) for e in execs if e.shard is not None)
    assert outcomes == ["released", "sharded"], outcomes
    assert shards == [(i, "succeeded") for i in range(len(shards))] and len(shards) == 5, shards
    report = audit(db, {run_id})
    assert report.problems == []
    print(f"\nSUPERVISOR KILL: workers gone {gone_after:.1f} s after the kill; the new service ready "
          f"{ready_after:.1f} s after its start; run {outcomes}")
