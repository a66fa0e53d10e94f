"""Sharded Monte Carlo: a run split into shard jobs gives the in-process result bit for bit for
any shard size and finishing order, reduces exactly once, retries lost shards, stops on cancel
and fails with a clear error when a shard fails for good."""

from __future__ import annotations

import datetime as dt
import json
import random
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import func, select, update

from app.db import Database
from app.ids import canonical_json
from app.models import McPlan, McShard, Run, RunExecution
from app.repositories import RunRepository
from app.run_queue import RunQueue
from app.schemas import RunCreate
from app.services import RunService
from app.settings import Settings
from app.shard_repository import ShardClaim, ShardRepository
from app.shard_service import ShardQueue
from app.worker import execute, execute_shard
from sepengine import statistics
from sepengine.analysis import AnalysisSpec, run_analysis
from sepengine.case import SeparationCase

from .procs import running_server, wait_until

SEED = 20261214
#: Five blocks, the last one short: shard sizes of 1, 2 and 3 blocks give 5, 3 and 2 shards.
SAMPLES = 4 * statistics.BLOCK_SIZE + 3596


@pytest.fixture(scope="module")
def reference() -> dict[str, Any]:
    """The whole analysis in this process, as the stored JSON would hold it."""
    return _reference(SAMPLES, "random")


def _reference(samples: int, sampling: str) -> dict[str, Any]:
    return json.loads(json.dumps(run_analysis(_case(), _spec(samples, sampling))))


def _case() -> SeparationCase:
    from sepengine.examples import jeyakumar2006

    case = jeyakumar2006().model_copy(deep=True)
    case.integration.step = 0.1  # cheap; the shard logic does not depend on the step
    return case


def _spec(samples: int = SAMPLES, sampling: str = "random") -> AnalysisSpec:
    return AnalysisSpec(method="montecarlo", samples=samples, seed=SEED, sampling=sampling)  # type: ignore[arg-type]


def _with_shards(settings: Settings, shard_samples: int) -> Settings:
    return settings.model_copy(update={"shard_samples": shard_samples})


def _submit_and_split(database: Database, settings: Settings, spec: AnalysisSpec | None = None) -> str:
    """Queue a Monte Carlo run and let a worker (here) claim and split it."""
    out, _ = RunService(database, settings).submit(RunCreate(case=_case(), analysis=spec or _spec()))
    queue = RunQueue(database, settings)
    claim = queue.claim("planner")
    assert claim is not None and claim.run_id == out.id
    assert execute(queue, claim, settings, threading.Event()) == "sharded"
    return out.id


def _claim_all(shards: ShardQueue) -> list[ShardClaim]:
    claims: list[ShardClaim] = []
    while (c := shards.claim(f"worker-{len(claims)}")) is not None:
        claims.append(c)
    return claims


def _run(database: Database, run_id: str) -> Run:
    with database.read() as s:
        run = RunRepository(s).get(run_id)
        assert run is not None
        return run


def _shard_statuses(database: Database, run_id: str) -> list[str]:
    with database.read() as s:
        return list(s.scalars(select(McShard.status).where(McShard.run_id == run_id).order_by(McShard.index)))


def _expire_shard(database: Database, shard_id: int) -> None:
    with database.write() as s:
        s.execute(update(McShard).where(McShard.id == shard_id)
                  .values(lease_expires_at=dt.datetime.now(dt.UTC) - dt.timedelta(seconds=1)))


def _partial(claim: ShardClaim) -> statistics.Partial:
    spec = AnalysisSpec.model_validate(claim.analysis)
    plan = statistics.restore_plan(SeparationCase.model_validate(claim.case), spec.samples, claim.seed,
                                   spec.sampling, statistics.array_from_json(claim.edges), claim.block_size)
    return statistics.run_blocks(plan, claim.block_start, claim.block_stop)


@pytest.mark.parametrize("shard_samples", [4096, 8192, 12288])
def test_sharded_result_is_bit_identical_in_any_finishing_order(
        database: Database, settings: Settings, reference: dict[str, Any], shard_samples: int,
        monkeypatch: pytest.MonkeyPatch) -> None:
    settings = _with_shards(settings, shard_samples)
    fosm_calls: list[int] = []
    real_fosm = statistics.engine_fosm

    def counted_fosm(*a: Any, **k: Any) -> statistics.EngineFosm:
        fosm_calls.append(1)
        return real_fosm(*a, **k)

    monkeypatch.setattr(statistics, "engine_fosm", counted_fosm)

    run_id = _submit_and_split(database, settings)
    shards = ShardQueue(database, settings)
    claims = _claim_all(shards)
    expected = -(-5 // (shard_samples // statistics.BLOCK_SIZE))
    assert len(claims) == expected and len({c.token for c in claims}) == expected
    assert _run(database, run_id).status == "running" and _run(database, run_id).progress == 0.0

    order = list(range(expected))
    random.Random(shard_samples).shuffle(order)
    if order == sorted(order):
        order.reverse()  # never the natural order
    outcomes = []
    for done, i in enumerate(order, start=1):
        outcomes.append(execute_shard(shards, claims[i], settings, threading.Event()))
        run = _run(database, run_id)
        if done < expected:
            assert run.status == "running" and run.progress == pytest.approx(done / expected)
    assert outcomes == ["succeeded"] * (expected - 1) + ["reduced"]

    run = _run(database, run_id)
    assert run.status == "succeeded" and run.progress == 1.0 and run.error is None and run.result is not None
    assert canonical_json(run.result) == canonical_json(reference)  # every statistic, bit for bit
    assert run.relative_velocity_m_s == reference["nominal"]["relative_velocity_m_s"]
    assert len(fosm_calls) == 1, "the FOSM must be computed once, when the run is planned"
    with database.read() as s:
        execs = list(s.execute(select(RunExecution.shard, RunExecution.outcome).where(RunExecution.run_id == run_id)
                               .order_by(RunExecution.id)))
        plan = s.get(McPlan, run_id)
    assert execs[0] == (None, "sharded")
    assert sorted(execs[1:]) == [(i, "succeeded") for i in range(expected)]  # each shard exactly once
    assert plan is not None and plan.shards == expected and plan.seed == SEED


def test_lhs_sharded_equals_in_process(database: Database, settings: Settings) -> None:
    settings = _with_shards(settings, 8192)
    run_id = _submit_and_split(database, settings, _spec(sampling="lhs"))
    shards = ShardQueue(database, settings)
    claims = _claim_all(shards)
    for claim in reversed(claims):
        execute_shard(shards, claim, settings, threading.Event())
    run = _run(database, run_id)
    assert run.status == "succeeded" and run.result is not None
    assert canonical_json(run.result) == canonical_json(_reference(SAMPLES, "lhs"))


def test_resampled_sharded_equals_in_process(database: Database, settings: Settings) -> None:
    """invalid_samples="resample" redraws rejected samples from (seed, block, round) streams, so
    shards that restore the plan must redraw exactly what one process does (the shard job has to
    pass the policy on: without it the shards would reject and the result would differ)."""
    settings = _with_shards(settings, 8192)
    spec = _spec().model_copy(update={"invalid_samples": "resample"})
    run_id = _submit_and_split(database, settings, spec)
    shards = ShardQueue(database, settings)
    claims = _claim_all(shards)
    for claim in reversed(claims):
        execute_shard(shards, claim, settings, threading.Event())
    run = _run(database, run_id)
    assert run.status == "succeeded" and run.result is not None
    assert run.result["rejected"]["policy"] == "resample" and run.result["rejected"]["count"] > 0
    expected = json.loads(json.dumps(run_analysis(_case(), spec)))
    assert canonical_json(run.result) == canonical_json(expected)


def test_last_two_shards_landing_together_reduce_exactly_once(database: Database, settings: Settings,
                                                              reference: dict[str, Any]) -> None:
    """The two last partials are published while a third transaction holds the run's lock: both
    must wait for it (the lock is what serialises them), then exactly one reduces."""
    settings = _with_shards(settings, 8192)
    run_id = _submit_and_split(database, settings)
    shards = ShardQueue(database, settings)
    claims = _claim_all(shards)
    assert len(claims) == 3
    assert shards.succeed(claims[1], _partial(claims[1])) == "succeeded"
    parts = {c.index: _partial(c) for c in (claims[0], claims[2])}

    outcomes: list[str] = []
    errors: list[BaseException] = []

    def publish(claim: ShardClaim) -> None:
        try:
            outcomes.append(shards.succeed(claim, parts[claim.index]))
        except BaseException as e:
            errors.append(e)

    threads = [threading.Thread(target=publish, args=(c,)) for c in (claims[0], claims[2])]
    with database.write() as s:
        assert ShardRepository(s).lock_run(run_id) is not None
        for t in threads:
            t.start()
        time.sleep(1.0)
        assert all(t.is_alive() for t in threads), "a shard published without waiting for the run's lock"
    for t in threads:
        t.join(30)
    assert errors == []
    assert sorted(outcomes) == ["reduced", "succeeded"]
    run = _run(database, run_id)
    assert run.status == "succeeded" and run.result is not None
    assert canonical_json(run.result) == canonical_json(reference)


def test_concurrent_last_shards_without_a_holder(database: Database, settings: Settings) -> None:
    """Five runs whose last two shards are published at the same instant: one reduction each."""
    settings = _with_shards(settings, 12288)
    shards = ShardQueue(database, settings)
    work = []
    for _ in range(5):
        run_id = _submit_and_split(database, settings)
        claims = _claim_all(shards)
        assert len(claims) == 2
        work.append((run_id, [(c, _partial(c)) for c in claims]))
    barrier = threading.Barrier(2)
    outcomes: dict[str, list[str]] = {run_id: [] for run_id, _ in work}

    def publish(run_id: str, claim: ShardClaim, part: statistics.Partial) -> None:
        barrier.wait(10)
        outcomes[run_id].append(shards.succeed(claim, part))

    for run_id, pairs in work:
        threads = [threading.Thread(target=publish, args=(run_id, c, p)) for c, p in pairs]
        for t in threads:
            t.start()
        for t in threads:
            t.join(30)
    assert all(sorted(v) == ["reduced", "succeeded"] for v in outcomes.values()), outcomes
    assert all(_run(database, run_id).status == "succeeded" for run_id, _ in work)


def test_small_montecarlo_runs_in_one_claim_as_before(database: Database, settings: Settings) -> None:
    spec = _spec(samples=2 * statistics.BLOCK_SIZE)
    out, _ = RunService(database, settings).submit(RunCreate(case=_case(), analysis=spec))
    queue = RunQueue(database, settings)
    claim = queue.claim("w")
    assert claim is not None
    assert execute(queue, claim, settings, threading.Event()) == "succeeded"  # default 16-block shards
    run = _run(database, out.id)
    assert run.status == "succeeded" and run.result is not None
    assert canonical_json(run.result) == canonical_json(_reference(2 * statistics.BLOCK_SIZE, "random"))
    with database.read() as s:
        assert s.scalar(select(func.count()).select_from(McShard)) == 0
        assert s.get(McPlan, out.id) is None


def test_cancel_stops_queued_and_running_shards(database: Database, settings: Settings) -> None:
    settings = _with_shards(settings, 4096)
    run_id = _submit_and_split(database, settings)
    shards = ShardQueue(database, settings)
    held = shards.claim("w1")
    assert held is not None
    out = RunService(database, settings).cancel(run_id)
    assert out.status == "running" and out.cancel_requested  # one shard still runs
    assert _shard_statuses(database, run_id) == ["running"] + ["cancelled"] * 4  # queued ones never start
    assert shards.claim("w2") is None
    assert execute_shard(shards, held, settings, threading.Event()) == "cancelled"  # stopped at its checkpoint
    run = _run(database, run_id)
    assert run.status == "cancelled" and run.result is None and run.finished_at is not None

    idle = _submit_and_split(database, settings)  # no shard running: cancelled at once
    out = RunService(database, settings).cancel(idle)
    assert out.status == "cancelled"
    assert set(_shard_statuses(database, idle)) == {"cancelled"}


def test_cancel_while_planning_queues_no_shard(database: Database, settings: Settings) -> None:
    settings = _with_shards(settings, 4096)
    out, _ = RunService(database, settings).submit(RunCreate(case=_case(), analysis=_spec()))
    queue = RunQueue(database, settings)
    claim = queue.claim("planner")
    assert claim is not None
    assert RunService(database, settings).cancel(out.id).status == "running"  # the planner holds it
    assert execute(queue, claim, settings, threading.Event()) == "cancelled"
    assert _run(database, out.id).status == "cancelled"
    assert _shard_statuses(database, out.id) == []


def test_stopping_worker_releases_its_shard(database: Database, settings: Settings) -> None:
    settings = _with_shards(settings, 8192)
    run_id = _submit_and_split(database, settings)
    shards = ShardQueue(database, settings)
    claim = shards.claim("w1")
    assert claim is not None
    stop = threading.Event()
    stop.set()
    assert execute_shard(shards, claim, settings, stop) == "released"
    assert _shard_statuses(database, run_id) == ["queued"] * 3
    again = shards.claim("w2")
    assert again is not None and again.shard_id == claim.shard_id and again.attempt == 1  # not counted


def test_failed_shard_fails_the_run_with_a_clear_error(database: Database, settings: Settings,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    settings = _with_shards(settings, 8192)
    run_id = _submit_and_split(database, settings)
    shards = ShardQueue(database, settings)
    first, second = shards.claim("w1"), shards.claim("w2")
    assert first is not None and second is not None

    def broken(*_a: Any, **_k: Any) -> statistics.Partial:
        raise FloatingPointError("overflow in block 2")

    monkeypatch.setattr(statistics, "run_blocks", broken)
    assert execute_shard(shards, second, settings, threading.Event()) == "failed"
    run = _run(database, run_id)
    assert run.status == "failed" and run.error is not None
    assert run.error["code"] == "engine_error"
    assert run.error["message"] == ("Monte Carlo shard 2 of 3 (blocks 2 to 3) failed: "
                                    "FloatingPointError: overflow in block 2")
    assert _shard_statuses(database, run_id) == ["running", "failed", "cancelled"]
    assert shards.heartbeat(first) is True  # the running shard is told to stop
    monkeypatch.undo()
    assert execute_shard(shards, first, settings, threading.Event()) == "cancelled"
    assert _run(database, run_id).status == "failed"


def test_reduction_error_fails_the_run_once(database: Database, settings: Settings,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    settings = _with_shards(settings, 12288)
    run_id = _submit_and_split(database, settings)
    shards = ShardQueue(database, settings)
    claims = _claim_all(shards)

    def broken(*_a: Any, **_k: Any) -> dict[str, Any]:
        raise ValueError("order statistic 7 of 9 is outside the kept tails")

    monkeypatch.setattr(statistics, "finalize", broken)
    assert [execute_shard(shards, c, settings, threading.Event()) for c in claims] == ["succeeded", "succeeded"]
    run = _run(database, run_id)
    assert run.status == "failed" and run.result is None
    assert run.error == {"code": "engine_error", "message": "Monte Carlo reduction failed: ValueError: "
                                                            "order statistic 7 of 9 is outside the kept tails"}
    assert _shard_statuses(database, run_id) == ["succeeded", "succeeded"]


def test_numerical_failure_of_the_reduced_result_fails_the_run(database: Database, settings: Settings,
                                                               monkeypatch: pytest.MonkeyPatch) -> None:
    """A reduced result whose status is not ok fails the run, as an unsharded run's would, and is kept."""
    settings = _with_shards(settings, 12288)
    run_id = _submit_and_split(database, settings)
    shards = ShardQueue(database, settings)
    real = statistics.montecarlo_result

    def no_sample(*a: Any, **k: Any) -> dict[str, Any]:
        return real(*a, **k) | {"status": "failed", "reason": "Monte Carlo: no sample could be integrated"}

    monkeypatch.setattr(statistics, "montecarlo_result", no_sample)
    assert [execute_shard(shards, c, settings, threading.Event()) for c in _claim_all(shards)][-1] == "reduced"
    run = _run(database, run_id)
    assert run.status == "failed" and run.result is not None and run.result["status"] == "failed"
    assert run.error == {"code": "numerical_failure", "message": "Monte Carlo: no sample could be integrated"}


def test_lost_shard_is_retried_then_fails_the_run(database: Database, settings: Settings,
                                                  reference: dict[str, Any]) -> None:
    settings = _with_shards(settings, 8192)
    shards = ShardQueue(database, settings)

    # A lost shard is requeued and its retry completes the run; the lost worker cannot publish.
    run_id = _submit_and_split(database, settings)
    claims = _claim_all(shards)
    lost = claims[1]
    _expire_shard(database, lost.shard_id)
    assert shards.reap().requeued == [lost.shard_id]
    retry = shards.claim("w-retry")
    assert retry is not None and retry.shard_id == lost.shard_id and retry.attempt == 2
    assert shards.succeed(lost, _partial(lost)) == "lost"
    for claim in (claims[0], claims[2], retry):
        execute_shard(shards, claim, settings, threading.Event())
    run = _run(database, run_id)
    assert run.status == "succeeded" and run.result is not None
    assert canonical_json(run.result) == canonical_json(reference)

    # Out of attempts (max_attempts = 2): the shard fails for good, and so does the run.
    run_id = _submit_and_split(database, settings)
    claims = _claim_all(shards)
    for _ in range(2):
        _expire_shard(database, claims[0].shard_id)
        shards.reap()
        if (again := shards.claim("w-again")) is not None:
            claims[0] = again
    run = _run(database, run_id)
    assert run.status == "failed" and run.error is not None and run.error["code"] == "lease_expired"
    assert run.error["message"].startswith("Monte Carlo shard 1 of 3 (blocks 0 to 1) failed: the worker")
    assert _shard_statuses(database, run_id) == ["failed", "running", "running"]
    assert all(shards.heartbeat(c) is True for c in claims[1:])  # told to stop at their next checkpoint


@pytest.mark.slow
def test_end_to_end_with_worker_processes(db_url: str, tmp_path: Path, reference: dict[str, Any]) -> None:
    """Two real worker processes under ``serve`` share the shards of one run over HTTP."""
    with running_server(db_url, tmp_path, workers=2, extra_env={"SEP_SHARD_SAMPLES": "4096"}) as server, \
            server.client() as http:
        body = {"case": _case().model_dump(mode="json"), "analysis": _spec().model_dump(mode="json")}
        r = http.post("/v1/runs", json=body)
        assert r.status_code == 202, r.text
        run_id = r.json()["id"]
        final = wait_until(lambda: (x := http.get(f"/v1/runs/{run_id}").json())["status"] in
                           ("succeeded", "failed", "cancelled") and x, 240, what="the sharded run")
    assert final["status"] == "succeeded", final
    assert canonical_json(final["result"]) == canonical_json(reference)
    db = Database.connect(db_url)
    try:
        with db.read() as s:
            execs = list(s.execute(select(RunExecution.shard, RunExecution.outcome, RunExecution.worker_id)
                                   .where(RunExecution.run_id == run_id, RunExecution.shard.is_not(None))))
    finally:
        db.dispose()
    assert sorted((e.shard, e.outcome) for e in execs) == [(i, "succeeded") for i in range(5)]
    assert "Traceback" not in server.log.read_text()
