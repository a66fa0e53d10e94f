"""The audit used by the crash tests must itself catch violations, or a clean audit means nothing:
forge a second publication, a lost run and a drifted attempt count, and expect each reported."""

from __future__ import annotations

import datetime as dt

import pytest
from sqlalchemy import update

from app.db import Database
from app.models import Run, RunExecution
from app.run_queue import RunQueue
from app.schemas import RunCreate
from app.services import RunService
from app.settings import Settings
from sepengine.analysis import AnalysisSpec
from sepengine.examples import jeyakumar2006

from .support import audit


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)
def test_audit_reports_forged_violations(db_url: str, db: Database) -> None:
    settings = Settings(database_url=db_url, workers=0)
    case = jeyakumar2006().model_copy(deep=True)
    case.integration.step = 0.1
    runs = RunService(db, settings)
    queue = RunQueue(db, settings)
    done = runs.submit(RunCreate(case=case, analysis=AnalysisSpec(history=False)))[0].id
    waiting = runs.submit(RunCreate(case=case, analysis=AnalysisSpec(history=False)))[0].id
    claim = queue.claim("w1")
    assert claim is not None and claim.run_id == done
    assert queue.succeed(claim, {"status": "ok", "metrics": {}})
    clean = audit(db, {done, waiting})
    assert clean.problems == [f"run {waiting}: still queued"]

    with db.write() as s:
        s.add(RunExecution(run_id=done, attempt=2, token="forged", worker_id="w2",
                           claimed_at=dt.datetime.now(dt.UTC), outcome="succeeded"))
        s.execute(update(Run).where(Run.id == waiting).values(status="cancelled"))
    problems = " | ".join(audit(db, {done, waiting, "never-stored"}).problems)
    assert f"run {done}: 2 results published" in problems
    assert f"run {done}: 2 outcomes published by workers" in problems
    assert f"run {done}: attempts=1 but 2 claims logged" in problems
    assert "1 accepted run(s) missing" in problems


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)
def test_audit_reports_forged_shard_violations(db_url: str, db: Database) -> None:
    """The sharded part of the audit: a clean sharded run passes; a second published partial of a
    shard, a drifted shard attempt count and a run split twice are each reported."""
    import threading

    from app.models import McShard
    from app.shard_service import ShardQueue
    from app.worker import execute, execute_shard
    from sepengine import statistics

    settings = Settings(database_url=db_url, workers=0, shard_samples=statistics.BLOCK_SIZE)
    case = jeyakumar2006().model_copy(deep=True)
    case.integration.step = 0.1
    run = RunService(db, settings).submit(RunCreate(case=case, analysis=AnalysisSpec(
        method="montecarlo", samples=2 * statistics.BLOCK_SIZE, seed=3)))[0].id
    queue, shards = RunQueue(db, settings), ShardQueue(db, settings)
    claim = queue.claim("planner")
    assert claim is not None and execute(queue, claim, settings, threading.Event()) == "sharded"
    outcomes = []
    while (sc := shards.claim("w")) is not None:
        outcomes.append(execute_shard(shards, sc, settings, threading.Event()))
    assert outcomes == ["succeeded", "reduced"]
    clean = audit(db, {run})
    assert clean.problems == [] and clean.sharded_runs == 1

    now = dt.datetime.now(dt.UTC)
    with db.write() as s:
        s.add(RunExecution(run_id=run, attempt=2, token="forged-shard", worker_id="w2", claimed_at=now,
                           outcome="succeeded", shard=0))
        s.add(RunExecution(run_id=run, attempt=2, token="forged-split", worker_id="w2", claimed_at=now,
                           outcome="sharded"))
        s.execute(update(McShard).where(McShard.run_id == run, McShard.index == 1).values(attempts=3))
    problems = " | ".join(audit(db, {run}).problems)
    assert f"run {run} shard 0: 2 outcomes published by workers" in problems
    assert f"run {run} shard 0: succeeded with 2 partial(s) published" in problems
    assert f"run {run} shard 1: attempts=3 but claims [1]" in problems
    assert f"run {run}: split 2 times" in problems
