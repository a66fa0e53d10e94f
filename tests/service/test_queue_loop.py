"""The worker loop's one execution path (app.queue.execution) against the in-memory queue
(app.queue.memory): the lease thread, the checkpoints and the stop ladder, without a database.
Each test runs in milliseconds."""

from __future__ import annotations

import threading
import time
from typing import Any

import pytest

from app.queue import execution
from app.queue.memory import MemoryClaim, MemoryQueue, MemoryRegistry
from app.queue.port import Checkpoint, JobKind
from app.settings import Settings


def _settings(**kw: Any) -> Settings:
    return Settings(database_url="sqlite:///unused.db", workers=0, lease_seconds=kw.pop("lease_seconds", 30.0),
                    reap_interval_s=1000.0, **kw)


def _kind(q: MemoryQueue, work: Any, noun: str = "job") -> JobKind[MemoryClaim]:
    return JobKind(noun=noun, queue=q, work=work, label=lambda c: f"{noun} {c.job_id}",
                   method=lambda c: c.payload.get("method") if isinstance(c.payload, dict) else None)


def _claim(q: MemoryQueue) -> MemoryClaim:
    claim = q.claim("w1")
    assert claim is not None
    return claim


def test_a_result_is_published_once() -> None:
    q = MemoryQueue()
    jid = q.submit({"x": 2})
    claim = _claim(q)
    out = execution.execute(_kind(q, lambda c, cp: {"status": "ok", "y": c.payload["x"] * 2}), claim, _settings(),
                            threading.Event())
    assert out == "succeeded"
    assert q.jobs[jid].result == {"status": "ok", "y": 4} and q.jobs[jid].history == ["succeeded"]


def test_a_cancel_between_claim_and_start_stops_at_the_first_checkpoint() -> None:
    q = MemoryQueue()
    jid = q.submit({})
    claim = _claim(q)
    q.request_cancel(jid)
    ran: list[str] = []

    def work(c: MemoryClaim, cp: Checkpoint) -> dict:
        cp.progress(0.0)  # the first checkpoint asks (a read: nothing renewed)
        ran.append("computed")
        return {"status": "ok"}

    assert execution.execute(_kind(q, work), claim, _settings(), threading.Event()) == "cancelled"
    assert ran == [] and q.jobs[jid].status == "cancelled" and q.jobs[jid].history == ["cancelled"]
    assert q.heartbeats == 0  # the look answered; no write was due


def test_a_lost_lease_is_noticed_at_a_checkpoint_and_nothing_is_published(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(execution, "PROGRESS_WRITE_INTERVAL_S", 0.0)  # every checkpoint renews
    q = MemoryQueue()
    jid = q.submit({})
    claim = _claim(q)
    steps: list[int] = []

    def work(c: MemoryClaim, cp: Checkpoint) -> dict:
        for i in range(100):
            if i == 3:  # the worker is presumed dead: its lease expires and is reaped
                q.expire(c.job_id)
                assert q.reap().requeued == [c.job_id]
            steps.append(i)
            cp.progress(i / 100)
        return {"status": "ok"}

    assert execution.execute(_kind(q, work), claim, _settings(), threading.Event()) == "lost"
    assert steps == [0, 1, 2, 3]  # stopped at the first checkpoint after the reap
    assert q.jobs[jid].status == "queued" and q.jobs[jid].history == []


def test_a_result_after_the_lease_was_lost_is_refused() -> None:
    q = MemoryQueue()
    jid = q.submit({})
    claim = _claim(q)

    def work(c: MemoryClaim, cp: Checkpoint) -> dict:
        q.expire(c.job_id)
        q.reap()
        return {"status": "ok"}

    assert execution.execute(_kind(q, work), claim, _settings(), threading.Event()) == "lost"
    assert q.jobs[jid].status == "queued" and q.jobs[jid].result is None


def test_shutdown_releases_the_job_without_counting_the_attempt() -> None:
    q = MemoryQueue()
    jid = q.submit({})
    claim = _claim(q)
    stop = threading.Event()

    def work(c: MemoryClaim, cp: Checkpoint) -> dict:
        stop.set()  # SIGTERM while computing
        cp.progress(0.5)
        raise AssertionError("the checkpoint should have stopped the work")

    assert execution.execute(_kind(q, work), claim, _settings(), stop) == "released"
    job = q.jobs[jid]
    assert job.status == "queued" and job.attempts == 0 and job.history == ["released"]


def test_a_numerical_failure_is_a_failed_job_that_keeps_its_result() -> None:
    q = MemoryQueue()
    jid = q.submit({})
    result = {"status": "diverged", "reason": "the state grew past 1e12"}
    assert execution.execute(_kind(q, lambda c, cp: result), _claim(q), _settings(), threading.Event()) == "failed"
    job = q.jobs[jid]
    assert job.error == {"code": "numerical_failure", "message": "the state grew past 1e12"}
    assert job.result == result


def test_engine_exceptions_fail_the_job_not_the_worker(caplog: pytest.LogCaptureFixture) -> None:
    q = MemoryQueue()
    a, b = q.submit({"method": "fosm"}), q.submit({})

    def broken(c: MemoryClaim, cp: Checkpoint) -> dict:
        raise ValueError("integration.output_every: too many rows")

    def missing(c: MemoryClaim, cp: Checkpoint) -> dict:
        raise ImportError("cannot import name 'fosm'")

    assert execution.execute(_kind(q, missing), _claim(q), _settings(), threading.Event()) == "failed"
    assert execution.execute(_kind(q, broken), _claim(q), _settings(), threading.Event()) == "failed"
    assert q.jobs[a].error is not None and q.jobs[a].error["code"] == "method_unavailable"
    assert "'fosm'" in q.jobs[a].error["message"]
    assert q.jobs[b].error == {"code": "engine_error", "message": "ValueError: integration.output_every: too many rows"}
    assert any("job job-2 failed" in r.getMessage() and r.exc_info for r in caplog.records)  # logged with its traceback


def test_the_time_limit_fails_the_job_at_its_next_checkpoint() -> None:
    q = MemoryQueue()
    jid = q.submit({})

    def slow(c: MemoryClaim, cp: Checkpoint) -> dict:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 5.0:
            time.sleep(0.002)
            cp.progress(0.1)
        raise AssertionError("not stopped")

    kind = JobKind(noun="shard", queue=q, work=slow, label=lambda c: c.job_id, time_limit_hint="e.g. fewer samples")
    t0 = time.monotonic()
    assert execution.execute(kind, _claim(q), _settings(max_run_seconds=0.02), threading.Event()) == "failed"
    assert time.monotonic() - t0 < 1.0
    err = q.jobs[jid].error
    assert err is not None and err["code"] == "time_limit" and err["message"].startswith("the shard exceeded")


def test_the_lease_thread_renews_while_the_work_computes() -> None:
    q = MemoryQueue(lease_seconds=0.03)
    q.submit({})

    def quiet(c: MemoryClaim, cp: Checkpoint) -> dict:
        time.sleep(0.1)  # no checkpoint at all: only the lease thread keeps the lease
        return {"status": "ok"}

    assert execution.execute(_kind(q, quiet), _claim(q), _settings(lease_seconds=0.03), threading.Event()) == "succeeded"
    assert q.heartbeats >= 3


def test_step_takes_kinds_in_priority_order_and_reaps_every_kind() -> None:
    first, second = MemoryQueue(), MemoryQueue()
    done: list[str] = []

    def work(c: MemoryClaim, cp: Checkpoint) -> dict:
        done.append(c.payload)
        return {"status": "ok"}

    kinds = [_kind(first, work, "shard"), _kind(second, work, "run")]
    second.submit("run a")
    stuck = second.submit("run b")
    assert second.claim("dead worker") is not None  # run a, held by a worker that died
    second.expire("job-1")
    first.submit("shard 1")
    registry, settings, stop = MemoryRegistry(), _settings(), threading.Event()
    assert execution.step(kinds, registry, settings, stop, "w1", last_reap=-1e9)[1] is False
    assert done == ["shard 1"]
    assert second.jobs["job-1"].status == "queued"  # reaped by that step, before any claim
    execution.step(kinds, registry, settings, stop, "w1", time.monotonic())
    execution.step(kinds, registry, settings, stop, "w1", time.monotonic())
    assert done == ["shard 1", "run a", "run b"] and second.jobs[stuck].status == "succeeded"
    assert execution.step(kinds, registry, settings, stop, "w1", time.monotonic())[1] is True  # idle
