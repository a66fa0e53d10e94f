"""Sharded Monte Carlo under crashes, on SQLite and on PostgreSQL.

A Monte Carlo run of 8 shards (``SEP_SHARD_SAMPLES`` = 4 blocks) goes through the real service
with 2 workers while the test SIGKILLs workers that hold one of its shards, until 3 kills have
landed (the dead worker still held the shard).  The reaper requeues each lost shard when its
lease expires and another worker (or the restarted one) runs it again.  At the end the run must be
succeeded, reduced exactly once (one ``reduced`` outcome in the workers' log; every shard has
exactly one published partial in the execution log), the shards' attempt counts must show the
retries, and the stored statistics must equal, bit for bit (canonical JSON of every number),
``run_analysis`` of the same case and seed in this process.  The killed workers' ``workers`` rows
must be marked stopped by the reaper while the live workers' rows stay alive.

Also (in-process, both backends): a shard that runs past ``SEP_MAX_RUN_SECONDS`` fails its run
with ``error.code = time_limit``, like an unsharded run.
"""

from __future__ import annotations

import json
import random
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from service.procs import alive, running_server, wait_until
from sqlalchemy import select

from app.db import Database
from app.ids import canonical_json
from app.models import McShard, Run, Worker
from app.repositories import RunRepository, WorkerRepository
from app.run_queue import RunQueue
from app.schemas import RunCreate
from app.services import RunService
from app.settings import Settings
from app.shard_service import ShardQueue
from app.worker import execute, execute_shard
from sepengine import statistics
from sepengine.analysis import AnalysisSpec, run_analysis
from sepengine.case import SeparationCase
from sepengine.examples import jeyakumar2006

from .support import audit, children, scan_log, shard_holders, sigkill

BLOCKS_PER_SHARD = 4
SHARDS = 8
SAMPLES = SHARDS * BLOCKS_PER_SHARD * statistics.BLOCK_SIZE  # 131 072: ~5 s of compute here, idle
SPEC = {"method": "montecarlo", "samples": SAMPLES, "seed": 20261214}
LANDED = 3
MAX_KILLS = 8
# A lost shard comes back after ~3.5 s (3 s lease, 0.5 s reaping).  4 claims per shard: the kills
# may hit the same shard up to 3 times and it still succeeds ("succeeded" must be a property of
# the queue, not of where the kills happened to land; lease_expired is tested in tests/service).
ENV = {"SEP_LEASE_SECONDS": "3", "SEP_REAP_INTERVAL_S": "0.5", "SEP_POLL_INTERVAL_S": "0.1",
       "SEP_MAX_ATTEMPTS": "4", "SEP_SHARD_SAMPLES": str(BLOCKS_PER_SHARD * statistics.BLOCK_SIZE)}


def _case() -> SeparationCase:
    return jeyakumar2006()


@pytest.fixture(scope="module")
def reference() -> dict[str, Any]:
    """The whole analysis in this process, as the stored JSON holds it (computed before any server
    starts, so it does not compete with the workers for the 2 cores)."""
    res = run_analysis(_case(), AnalysisSpec.model_validate(SPEC))
    res.pop("timeseries", None)
    return json.loads(json.dumps(res))


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_sharded_run_survives_killed_shard_workers(db_url: str, db: Database, backend: str, tmp_path: Path,
                                                   reference: dict[str, Any]) -> None:
    rng = random.Random(5)
    body = {"case": _case().model_dump(mode="json"), "analysis": SPEC}
    t0 = time.monotonic()
    kills: list[tuple[int, int]] = []  # (pid, shard index it held when chosen)
    landed: list[tuple[int, int]] = []  # kills whose worker died still holding that shard
    with running_server(db_url, tmp_path, workers=2, extra_env=ENV) as srv, srv.client() as c:
        r = c.post("/v1/runs", json=body)
        assert r.status_code == 202, r.text
        run_id = r.json()["id"]

        def target() -> tuple[int, int] | None:
            live = set(children(srv.proc.pid))
            held = sorted((index, pid) for (rid, index), pid in shard_holders(db).items()
                          if rid == run_id and pid in live)
            return rng.choice(held) if held else None

        while len(landed) < LANDED:
            assert len(kills) < MAX_KILLS, f"only {len(landed)} of {len(kills)} kills landed on a held shard"
            index, pid = wait_until(target, 120, interval=0.02, what="a worker to hold a shard of the run")
            time.sleep(rng.uniform(0.05, 0.3))  # into the shard's computation
            if not sigkill(pid):
                continue
            kills.append((pid, index))
            wait_until(lambda p=pid: not alive(p), 10, interval=0.02, what=f"worker {pid} to die")
            # Dead, so its rows can only change by the reaper: still holding = the kill landed.
            if shard_holders(db).get((run_id, index)) == pid:
                landed.append((pid, index))

        def final() -> dict | None:
            run = c.get(f"/v1/runs/{run_id}").json()
            return run if run["status"] in ("succeeded", "failed", "cancelled") else None

        run = wait_until(final, 180, interval=0.5, what="the sharded run to finish after the kills")
        assert run["status"] == "succeeded", run.get("error")

        # The killed workers' rows are marked stopped by the reaper (a lease after their last
        # heartbeat); the live workers' rows are not, although they were busy computing.
        killed = {pid for pid, _ in kills}

        def rows_settled() -> bool:
            with db.read() as s:
                rows = WorkerRepository(s).all()
            live = set(children(srv.proc.pid))
            stopped_ok = all(w.stopped_at is not None for w in rows if w.pid in killed)
            alive_ok = {w.pid for w in rows if w.stopped_at is None} == live
            return stopped_ok and alive_ok

        wait_until(rows_settled, 60, interval=0.5, what="killed workers' rows marked stopped, live ones alive")
        wall = time.monotonic() - t0
        log = srv.log

    with db.read() as s:
        stored = s.get(Run, run_id)
        assert stored is not None
        result = stored.result
        shards = list(s.scalars(select(McShard).where(McShard.run_id == run_id).order_by(McShard.index)))
        executions = [(e.shard, e.attempt, e.outcome) for e in RunRepository(s).executions(run_id)]
        workers = list(s.scalars(select(Worker)))
    assert canonical_json(result) == canonical_json(reference), "the reduced result differs from the engine's"
    report = audit(db, {run_id})
    assert report.problems == [], report.problems
    assert report.sharded_runs == 1 and len(shards) == SHARDS
    assert all(sh.status == "succeeded" for sh in shards)
    assert sum(sh.attempts - 1 for sh in shards) == report.shard_retries >= len(landed)
    for _pid, index in landed:  # every landed kill shows as a lost claim of that shard, then a retry
        outcomes = [o for sh, _a, o in executions if sh == index]
        assert "lost" in outcomes and outcomes[-1] == "succeeded", (index, outcomes)
    assert report.outcomes["lost"] >= len(landed), report.outcomes
    reduced = scan_log(log, (f"run {run_id} shard",))
    reduced = [line for line in reduced if line.endswith(": reduced")]
    assert len(reduced) == 1, reduced  # one reduction, by the transaction of the last partial
    bad = scan_log(log, ("Traceback", "database is locked", "deadlock"))
    assert bad == [], bad[:5]
    print(f"\nSHARD CRASH {backend}: {SHARDS} shards, kills {len(kills)} (holding a shard: {len(landed)}), "
          f"shard attempts {[sh.attempts for sh in shards]}, executions {dict(report.outcomes)}, "
          f"reductions {len(reduced)}, worker rows {len(workers)} "
          f"({sum(w.stopped_at is not None for w in workers)} stopped), wall {wall:.1f} s")


def test_shard_past_max_run_seconds_fails_the_run_with_time_limit(db_url: str, db: Database) -> None:
    """SEP_MAX_RUN_SECONDS bounds each shard job: a shard still computing after it is failed at
    its next checkpoint (before its first block, with this tiny limit) with ``time_limit``, which
    fails the run with that code, and its other shards never run."""
    settings = Settings(database_url=db_url, workers=0, shard_samples=statistics.BLOCK_SIZE, lease_seconds=30.0)
    case = jeyakumar2006().model_copy(deep=True)
    case.integration.step = 0.1
    spec = AnalysisSpec(method="montecarlo", samples=3 * statistics.BLOCK_SIZE, seed=1)
    run = RunService(db, settings).submit(RunCreate(case=case, analysis=spec))[0]
    queue = RunQueue(db, settings)
    claim = queue.claim("planner")
    assert claim is not None and claim.run_id == run.id
    assert execute(queue, claim, settings, threading.Event()) == "sharded"  # planning is not the timed part
    shards = ShardQueue(db, settings)
    shard = shards.claim("w1")
    assert shard is not None
    tight = settings.model_copy(update={"max_run_seconds": 1e-6})
    assert execute_shard(shards, shard, tight, threading.Event()) == "failed"
    with db.read() as s:
        stored = RunRepository(s).get(run.id)
        assert stored is not None
        status, error, result = stored.status, stored.error, stored.result
        statuses = list(s.scalars(select(McShard.status).where(McShard.run_id == run.id).order_by(McShard.index)))
    assert status == "failed" and error is not None and error["code"] == "time_limit", error
    assert "SEP_MAX_RUN_SECONDS" in error["message"] and result is None
    assert statuses == ["failed", "cancelled", "cancelled"]
    assert audit(db, {run.id}).problems == []
