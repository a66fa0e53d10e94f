"""The ``workers`` table's definition of alive: a row is alive while ``stopped_at IS NULL``; the
reaper (``WorkerRepository.reap_silent``, called by every worker's reap step) marks stopped a row
whose heartbeat is older than a lease, and a worker that was only silent (paused, cut off from the
database) is alive again at its next heartbeat.  The process-level check (SIGKILLed workers'
rows are stopped, live busy workers' rows are not) is in test_shard_crash.py."""

from __future__ import annotations

import datetime as dt

from app.db import Database
from app.ids import utcnow
from app.repositories import WorkerRepository


def test_silent_worker_rows_are_marked_stopped_and_revive_on_a_beat(db: Database) -> None:
    now = utcnow()
    with db.write() as s:
        repo = WorkerRepository(s)
        repo.beat("dead", "h", 1, now - dt.timedelta(seconds=10))
        repo.beat("live", "h", 2, now)
        repo.beat("gone", "h", 3, now - dt.timedelta(seconds=20))
        repo.stopped("gone", now - dt.timedelta(seconds=20))  # stopped cleanly long ago: left as it is
    with db.write() as s:
        assert WorkerRepository(s).reap_silent(now - dt.timedelta(seconds=3), now) == ["dead"]
    with db.write() as s:
        assert WorkerRepository(s).reap_silent(now - dt.timedelta(seconds=3), now) == []  # once
    with db.read() as s:
        rows = {w.id: w for w in WorkerRepository(s).all()}
        alive = [w.id for w in WorkerRepository(s).alive()]
    assert alive == ["live"] and rows["dead"].stopped_at is not None and rows["gone"].stopped_at is not None
    with db.write() as s:
        WorkerRepository(s).beat("dead", "h", 1, utcnow())  # it was only silent
    with db.read() as s:
        assert sorted(w.id for w in WorkerRepository(s).alive()) == ["dead", "live"]
