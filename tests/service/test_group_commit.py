"""Group commit of submits (app.db.GroupCommit, Database.write_job): concurrent jobs share a
transaction, one job's error is its own, a failed transaction fails every job in it, and
concurrent submits (the same Idempotency-Key included) keep their meaning."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest
from sqlalchemy import event, func, select
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import Session

from app.db import Database, upgrade_to_head
from app.models import ApiKey, Run
from app.schemas import RunCreate
from app.services import RunService
from app.settings import Settings
from sepengine.analysis import AnalysisSpec
from sepengine.case import SeparationCase

from .test_write_gate import _holder


@pytest.fixture
def sqlite_db(tmp_path: Path):  # type: ignore[no-untyped-def]
    url = f"sqlite:///{tmp_path / 'g.db'}"
    upgrade_to_head(url)
    db = Database.connect(url, sqlite_busy_timeout_ms=2000)
    commits: list[int] = []
    event.listen(db.engine, "commit", lambda _conn: commits.append(1))
    yield db, commits
    db.dispose()


def _key(name: str):  # type: ignore[no-untyped-def]
    import datetime as dt

    def work(s: Session) -> str:
        s.add(ApiKey(id=name, name=name, key_hash=name * 4, is_admin=False, created_at=dt.datetime.now(dt.UTC)))
        s.flush()
        return name

    return work


def _until(predicate, timeout: float = 10.0) -> None:  # type: ignore[no-untyped-def]
    import time

    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.001)


def _count_keys(db: Database) -> int:
    with db.read() as s:
        return int(s.scalar(select(func.count()).select_from(ApiKey)) or 0)


def test_jobs_that_wait_share_one_transaction_and_an_error_stays_with_its_job(sqlite_db) -> None:  # type: ignore[no-untyped-def]
    db, commits = sqlite_db
    assert db.batcher is not None
    release, results, errors = threading.Event(), {}, {}

    def slow_first(s: Session) -> str:
        release.wait(10)  # the leader's transaction is open while the others queue
        return _key("a")(s)

    def failing(s: Session) -> str:
        _key("c")(s)
        raise ValueError("job c fails")

    def submit(name: str, work) -> None:  # type: ignore[no-untyped-def]
        try:
            results[name] = db.write_job(work)
        except Exception as e:
            errors[name] = e

    first = threading.Thread(target=submit, args=("a", slow_first))
    first.start()
    _until(lambda: db.batcher._leading)
    others = [threading.Thread(target=submit, args=(n, failing if n == "c" else _key(n))) for n in "bcd"]
    for t in others:
        t.start()
    _until(lambda: len(db.batcher._waiting) == 3)
    release.set()
    for t in [first, *others]:
        t.join(10)
    assert results == {"a": "a", "b": "b", "d": "d"}
    assert isinstance(errors.get("c"), ValueError) and set(errors) == {"c"}
    assert len(commits) == 2  # a alone, then b, c and d together
    with db.read() as s:
        assert sorted(s.scalars(select(ApiKey.id))) == ["a", "b", "d"]  # c's savepoint rolled back


def test_a_failed_transaction_fails_every_job_in_it(sqlite_db) -> None:  # type: ignore[no-untyped-def]
    db, _ = sqlite_db
    assert db.gate is not None
    holder = _holder(db.gate.path, 30.0)  # another process keeps the write gate: the transaction times out
    try:
        errors: list[BaseException] = []

        def submit(name: str) -> None:
            try:
                db.write_job(_key(name))
            except Exception as e:
                errors.append(e)

        threads = [threading.Thread(target=submit, args=(n,)) for n in "xyz"]
        for t in threads:
            t.start()
        for t in threads:
            t.join(30)
        assert len(errors) == 3 and all(isinstance(e, OperationalError) for e in errors)
    finally:
        holder.kill()
        holder.wait()
    assert _count_keys(db) == 0
    assert db.write_job(_key("after")) == "after"  # the lead was handed back


def test_concurrent_submits_one_key_make_one_run_and_fresh_keys_one_each(sqlite_db, cheap_case: dict) -> None:  # type: ignore[no-untyped-def]
    db, _ = sqlite_db
    holds: list[int] = []
    hold = db.gate.hold

    def counted_hold():  # type: ignore[no-untyped-def]
        holds.append(1)
        return hold()

    db.gate.hold = counted_hold  # the write transactions, each one pass through the gate
    svc = RunService(db, Settings(database_url=str(db.engine.url), workers=0))
    req = RunCreate(case=SeparationCase.model_validate(cheap_case), analysis=AnalysisSpec())
    start = threading.Barrier(24)
    outcomes: list[tuple[str, bool, str | None]] = []
    lock = threading.Lock()

    def submit(key: str | None) -> None:
        start.wait(10)
        out, created = svc.submit(req, key)
        with lock:
            outcomes.append((out.id, created, key))

    threads = [threading.Thread(target=submit, args=("same" if k < 12 else f"fresh-{k}",)) for k in range(24)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    same = [o for o in outcomes if o[2] == "same"]
    assert len(outcomes) == 24
    assert len({o[0] for o in same}) == 1 and sum(o[1] for o in same) == 1  # one run made, 11 replays
    fresh = [o for o in outcomes if o[2] != "same"]
    assert len({o[0] for o in fresh}) == 12 and all(o[1] for o in fresh)
    with db.read() as s:
        assert s.scalar(select(func.count()).select_from(Run)) == 13
    assert len(holds) < 24  # the submits shared transactions (one each without group commit)
