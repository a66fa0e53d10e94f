"""The workers' rows (``workers``): beats, stops, and the reaper of silent ones - the database
``WorkerRegistry`` of the worker loop (``app.queue.port``); SQL in ``WorkerRepository``."""

from __future__ import annotations

import datetime as dt

from .db import Database
from .ids import utcnow
from .repositories import WorkerRepository
from .settings import Settings


class WorkerRegistry:
    def __init__(self, db: Database, settings: Settings) -> None:
        self.db = db
        self.settings = settings

    def worker_beat(self, worker_id: str, hostname: str, pid: int) -> None:
        with self.db.write() as s:
            WorkerRepository(s).beat(worker_id, hostname, pid, utcnow())

    def worker_stopped(self, worker_id: str) -> None:
        with self.db.write() as s:
            WorkerRepository(s).stopped(worker_id, utcnow())

    def reap_workers(self) -> list[str]:
        """Mark stopped the workers whose row has not been renewed for a lease (SIGKILLed, or on a
        host that went away); returns their ids."""
        now = utcnow()
        with self.db.write() as s:
            return WorkerRepository(s).reap_silent(now - dt.timedelta(seconds=self.settings.lease_seconds), now)
