"""The database job queue, through the service layer: claims, leases, tokens, reaping, cancel."""

from __future__ import annotations

import datetime as dt
import threading
import time
from typing import Any

import pytest
from sqlalchemy import update

from app.db import Database
from app.models import Run
from app.queue import LeaseLost
from app.repositories import RunRepository
from app.run_queue import RunQueue
from app.schemas import RunCreate
from app.services import RunService
from app.settings import Settings
from app.worker import execute, run_worker
from sepengine.analysis import AnalysisSpec, run_analysis
from sepengine.case import SeparationCase

from .helpers import work_one


def _submit(database: Database, settings: Settings, case: dict, **analysis: Any) -> str:
    out, _ = RunService(database, settings).submit(RunCreate(case=SeparationCase.model_validate(case),
                                                             analysis=AnalysisSpec(**analysis)))
    return out.id


def _run(database: Database, run_id: str) -> Run:
    with database.read() as s:
        run = RunRepository(s).get(run_id)
        assert run is not None
        return run


def _expire(database: Database, run_id: str) -> None:
    with database.write() as s:
        s.execute(update(Run).where(Run.id == run_id)
                  .values(lease_expires_at=dt.datetime.now(dt.UTC) - dt.timedelta(seconds=1)))


def test_claim_sets_lease_token_and_attempt(database: Database, settings: Settings, cheap_case: dict) -> None:
    rid = _submit(database, settings, cheap_case)
    q = RunQueue(database, settings)
    claim = q.claim("w1")
    assert claim is not None and claim.run_id == rid and claim.attempt == 1 and len(claim.token) == 32
    run = _run(database, rid)
    assert run.status == "running" and run.lease_token == claim.token and run.worker_id == "w1"
    assert run.lease_expires_at is not None and run.lease_expires_at > dt.datetime.now(dt.UTC)
    assert q.claim("w2") is None  # nothing else queued
    assert q.heartbeat(claim, 0.5) is False
    assert _run(database, rid).progress == 0.5


def test_reaper_requeues_then_fails_and_stale_worker_cannot_publish(database: Database, settings: Settings,
                                                                    cheap_case: dict) -> None:
    rid = _submit(database, settings, cheap_case)
    q = RunQueue(database, settings)
    first = q.claim("w1")
    assert first is not None
    _expire(database, rid)
    assert q.reap().requeued == [rid]
    assert _run(database, rid).status == "queued"
    with pytest.raises(LeaseLost):
        q.heartbeat(first)
    assert q.succeed(first, {"status": "ok"}) is False  # presumed dead: its result is refused

    second = q.claim("w2")
    assert second is not None and second.attempt == 2 and second.token != first.token
    _expire(database, rid)
    report = q.reap()
    assert report.failed == [rid]  # settings.max_attempts == 2
    run = _run(database, rid)
    assert run.status == "failed" and run.error is not None and run.error["code"] == "lease_expired"
    assert q.succeed(second, {"status": "ok"}) is False
    with database.read() as s:
        outcomes = [e.outcome for e in RunRepository(s).executions(rid)]
    assert outcomes == ["lost", "lost"]


def test_cancel_running_run_stops_at_next_checkpoint(database: Database, settings: Settings,
                                                     cheap_case: dict) -> None:
    rid = _submit(database, settings, cheap_case)
    started = threading.Event()
    checkpoints: list[float] = []

    def slow(case: SeparationCase, spec: AnalysisSpec, *, progress: Any, should_cancel: Any) -> dict:
        for k in range(200):
            started.set()
            time.sleep(0.02)
            checkpoints.append(k / 200)
            progress(k / 200)
        raise AssertionError("the cancel was never seen")

    result: list[Any] = []
    t = threading.Thread(target=lambda: result.append(work_one(database, settings, slow)))
    t.start()
    assert started.wait(5)
    time.sleep(0.3)
    out = RunService(database, settings).cancel(rid)
    assert out.status == "running" and out.cancel_requested
    t.join(10)
    assert result == [(rid, "cancelled")]
    run = _run(database, rid)
    assert run.status == "cancelled" and run.finished_at is not None and run.lease_token is None
    assert len(checkpoints) < 200


def test_engine_errors_fail_the_run_with_a_clear_error(database: Database, settings: Settings,
                                                       cheap_case: dict) -> None:
    def missing(*_a: Any, **_k: Any) -> dict:
        raise ImportError("cannot import name 'analyze' from 'sepengine.statistics'")

    def broken(*_a: Any, **_k: Any) -> dict:
        raise ValueError("integration.output_every: too many rows")

    a = _submit(database, settings, cheap_case, method="fosm")
    assert work_one(database, settings, missing) == (a, "failed")
    err = _run(database, a).error
    assert err is not None and err["code"] == "method_unavailable" and "'fosm'" in err["message"]
    b = _submit(database, settings, cheap_case)
    assert work_one(database, settings, broken) == (b, "failed")
    err = _run(database, b).error
    assert err == {"code": "engine_error", "message": "ValueError: integration.output_every: too many rows"}


def test_engine_failure_status_fails_the_run_and_keeps_the_result(database: Database, settings: Settings,
                                                                  cheap_case: dict) -> None:
    """A numerical failure fails the run with the engine's reason; the result stays, to explain it."""
    rid = _submit(database, settings, cheap_case)

    def diverged(*_a: Any, progress: Any, **_k: Any) -> dict:
        progress(1.0)
        return {"case": "x", "method": "nominal", "status": "diverged", "reason": "state became NaN",
                "metrics": {"gap_m": None}, "timeseries": {"t_s": [0.0]}}

    assert work_one(database, settings, diverged) == (rid, "failed")
    run = _run(database, rid)
    assert run.status == "failed"
    assert run.error == {"code": "numerical_failure", "message": "state became NaN"}
    assert run.result is not None and run.result["status"] == "diverged" and run.gap_m is None
    with database.read() as s:
        assert RunRepository(s).timeseries(rid) is None


def test_stopping_worker_releases_its_run(database: Database, settings: Settings, cheap_case: dict) -> None:
    rid = _submit(database, settings, cheap_case)
    q = RunQueue(database, settings)
    claim = q.claim("w1")
    assert claim is not None
    stop = threading.Event()

    def interrupted(*_a: Any, progress: Any, **_k: Any) -> dict:
        stop.set()  # as the SIGTERM handler does
        progress(0.1)
        raise AssertionError("not reached")

    assert execute(q, claim, settings, stop, interrupted) == "released"
    run = _run(database, rid)
    assert run.status == "queued" and run.attempts == 0 and run.lease_token is None


def test_lease_thread_keeps_a_long_quiet_run_alive(database: Database, settings: Settings,
                                                   cheap_case: dict) -> None:
    s = settings.model_copy(update={"lease_seconds": 0.6})
    rid = _submit(database, s, cheap_case)

    def quiet(*_a: Any, **_k: Any) -> dict:
        time.sleep(1.5)  # no checkpoint for longer than the lease
        assert RunQueue(database, s).reap().requeued == []
        return {"status": "ok", "metrics": {}}

    assert work_one(database, s, quiet) == (rid, "succeeded")


def _has_statistics() -> bool:
    try:
        from sepengine import statistics
    except ImportError:
        return False
    return hasattr(statistics, "analyze")


@pytest.mark.skipif(not _has_statistics(), reason="sepengine.statistics.analyze is not available yet")
@pytest.mark.parametrize("method", ["fosm", "montecarlo"])
def test_statistical_methods(database: Database, settings: Settings, paper_case: dict, method: str) -> None:
    rid = _submit(database, settings, paper_case, method=method, samples=500)
    assert work_one(database, settings) == (rid, "succeeded")
    run = _run(database, rid)
    assert run.result is not None and "statistics" in run.result and "sensitivity" in run.result
    assert run.max_body_rate_deg_s is not None and run.relative_velocity_m_s is not None


def test_run_worker_loop_drains_the_queue(database: Database, settings: Settings, cheap_case: dict) -> None:
    ids = [_submit(database, settings, cheap_case, history=False) for _ in range(5)]
    stop = threading.Event()
    t = threading.Thread(target=run_worker, args=(settings, stop))
    t.start()
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and any(_run(database, i).status != "succeeded" for i in ids):
            time.sleep(0.1)
    finally:
        stop.set()
        t.join(30)
    assert [_run(database, i).status for i in ids] == ["succeeded"] * 5
    from app.repositories import WorkerRepository

    with database.read() as s:
        workers = WorkerRepository(s).all()
    assert len(workers) == 1 and workers[0].stopped_at is not None


def test_concurrent_submits_with_one_idempotency_key_make_one_run(database: Database, settings: Settings,
                                                                   cheap_case: dict) -> None:
    """Racing requests with the same key: one creates the run, the others get it back (on
    PostgreSQL the losers hit the unique constraint and re-read)."""
    svc = RunService(database, settings)
    req = RunCreate(case=SeparationCase.model_validate(cheap_case))
    barrier = threading.Barrier(4)
    results: list[tuple[str, bool]] = []
    errors: list[BaseException] = []

    def submit() -> None:
        barrier.wait()
        try:
            out, created = svc.submit(req, "same-key")
            results.append((out.id, created))
        except BaseException as e:
            errors.append(e)

    threads = [threading.Thread(target=submit) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    assert errors == []
    assert len({rid for rid, _ in results}) == 1
    assert sorted(created for _, created in results) == [False, False, False, True]


def test_readiness_reports_an_unreachable_database(tmp_path) -> None:
    from app.health_service import HealthService

    url = f"sqlite:///{tmp_path / 'missing-dir' / 'x.db'}"
    settings = Settings(database_url=url)
    db = Database.connect(url)
    (tmp_path / "missing-dir").rmdir()  # make_engine created it; without it SQLite cannot open the file
    try:
        r = HealthService(db, settings).readiness()
    finally:
        db.dispose()
    assert r.status == "not ready" and r.checks["database"].startswith("unreachable")


def test_worker_waits_for_migrations(tmp_path, cheap_case: dict) -> None:
    """A worker started before the schema exists waits for it instead of crashing."""
    from app.db import upgrade_to_head

    url = f"sqlite:///{tmp_path / 'late.db'}"
    s = Settings(database_url=url, poll_interval_s=0.05)
    stop = threading.Event()
    t = threading.Thread(target=run_worker, args=(s, stop))
    t.start()
    db = Database.connect(url)
    try:
        time.sleep(0.5)
        assert t.is_alive()
        upgrade_to_head(url)
        rid = _submit(db, s, cheap_case, history=False)
        deadline = time.monotonic() + 30
        while _run(db, rid).status != "succeeded" and time.monotonic() < deadline:
            time.sleep(0.1)
        assert _run(db, rid).status == "succeeded"
    finally:
        stop.set()
        t.join(30)
        db.dispose()


def test_stop_signal_abandons_a_slow_warm_up(database: Database, settings: Settings) -> None:
    """SIGTERM while the kernels compile (no run held) stops the worker at once instead of after
    the compilation, which can take minutes on a loaded machine."""
    import os
    import signal

    from app.worker import install_stop_signals

    previous = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
    stop = threading.Event()
    install_stop_signals(stop)

    def slow_compile(*_a: Any, **_k: Any) -> dict:
        time.sleep(30)
        raise AssertionError("the warm-up was not interrupted")

    timer = threading.Timer(0.3, os.kill, args=(os.getpid(), signal.SIGTERM))
    t0 = time.monotonic()
    timer.start()
    try:
        run_worker(settings, stop, analyze=slow_compile)
    finally:
        timer.cancel()
        for s, h in previous.items():
            signal.signal(s, h)
    assert stop.is_set() and time.monotonic() - t0 < 10
    from app.repositories import WorkerRepository

    with database.read() as s:
        assert WorkerRepository(s).all() == []  # it never reported alive



def test_a_short_run_takes_two_write_transactions_and_an_idle_poll_none(
        database: Database, settings: Settings, cheap_case: dict, monkeypatch: pytest.MonkeyPatch) -> None:
    """On SQLite every write transaction holds the database's only write lock, which submits wait
    for: a run shorter than the progress interval writes its claim and its result, nothing more,
    and a worker finding nothing queued (no run, no shard) writes nothing."""
    from contextlib import contextmanager

    from app.queue.execution import step
    from app.worker import job_kinds
    from app.worker_registry import WorkerRegistry

    writes: list[str] = []
    original = Database.write

    @contextmanager
    def counted(self: Database):  # type: ignore[no-untyped-def]
        writes.append("write")
        with original(self) as s:
            yield s

    rid = _submit(database, settings, cheap_case)
    monkeypatch.setattr(Database, "write", counted)
    kinds, registry = job_kinds(database, settings, run_analysis), WorkerRegistry(database, settings)
    _, idle = step(kinds, registry, settings, threading.Event(), "w1", time.monotonic())
    assert not idle and _run(database, rid).status == "succeeded"
    assert len(writes) == 2
    assert _run(database, rid).progress == 1.0
    writes.clear()
    _, idle = step(kinds, registry, settings, threading.Event(), "w1", time.monotonic())
    assert idle and writes == []


def test_a_long_run_still_reports_progress(database: Database, settings: Settings, cheap_case: dict) -> None:
    """Progress is written at most every PROGRESS_WRITE_INTERVAL_S, the first one that long after
    the claim (not at once): a run that reports progress for longer shows it while it runs."""
    from app.queue.execution import PROGRESS_WRITE_INTERVAL_S

    rid = _submit(database, settings, cheap_case)
    seen: list[float] = []

    def slow(case: SeparationCase, spec: AnalysisSpec, *, progress: Any, should_cancel: Any) -> dict:
        t0 = time.monotonic()
        progress(0.0)
        seen.append(_run(database, rid).progress)  # nothing written yet: the claim's 0
        while time.monotonic() - t0 < 2.5 * PROGRESS_WRITE_INTERVAL_S:
            time.sleep(0.01)
            progress(0.4)
        seen.append(_run(database, rid).progress)
        return run_analysis(case, spec)

    assert work_one(database, settings, slow) == (rid, "succeeded")
    assert seen == [0.0, 0.4]


def test_a_cancel_between_claim_and_start_is_honoured_at_the_first_checkpoint(
        database: Database, settings: Settings, cheap_case: dict) -> None:
    """The first checkpoint comes before any progress write is due, and reads the cancel flag."""
    rid = _submit(database, settings, cheap_case)
    queue = RunQueue(database, settings)
    claim = queue.claim("w1")
    assert claim is not None
    assert RunService(database, settings).cancel(rid).cancel_requested
    assert execute(queue, claim, settings, threading.Event()) == "cancelled"
    assert _run(database, rid).status == "cancelled"
