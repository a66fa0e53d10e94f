"""Readiness (``/readyz``): the database answers, its schema is at the code's head, a worker is alive.

Probes call this every few seconds, so it is cheap and quiet: the code's head revision is read
from the migration scripts once per process (they do not change under a running process), and
the database's revision is one ``SELECT`` on ``alembic_version`` - not an Alembic
``MigrationContext``, which logs two lines each time it is made (827 lines in one start-up)."""

from __future__ import annotations

import functools

from sqlalchemy import select
from sqlalchemy.exc import DBAPIError

from .db import Database, head_revision
from .ids import utcnow
from .repositories import WorkerRepository, schema_revision
from .schemas import Readiness
from .settings import Settings
from .warmup import compile_status


@functools.cache
def code_head(database_url: str) -> str | None:
    """The code's migration head, once per process and URL."""
    return head_revision(database_url)


class HealthService:
    def __init__(self, db: Database, settings: Settings) -> None:
        self.db = db
        self.settings = settings

    def _db_revision(self) -> str | None:
        try:
            with self.db.read_connection() as conn:
                return schema_revision(conn)
        except DBAPIError:  # the database answered a moment ago: no alembic_version, not migrated
            return None

    def readiness(self) -> Readiness:
        checks: dict[str, str] = {}
        try:
            with self.db.read() as s:
                s.execute(select(1))
                checks["database"] = "ok"
                rev, head = self._db_revision(), code_head(self.settings.database_url)
                checks["migrations"] = "ok" if rev == head else f"database at {rev}, code at {head}"
                if self.settings.ready_requires_worker:
                    last = WorkerRepository(s).latest_heartbeat()
                    age = None if last is None else (utcnow() - last).total_seconds()
                    if age is None:
                        checks["worker"] = "no worker has reported"
                    elif age > self.settings.ready_heartbeat_s:
                        checks["worker"] = f"last worker heartbeat {age:.0f} s ago"
                    else:
                        checks["worker"] = "ok"
                    if checks["worker"] != "ok":  # say so while this host's workers compile kernels
                        checks["worker"] = compile_status() or checks["worker"]
        except Exception as e:  # noqa: BLE001 - readiness reports any failure instead of raising
            checks.setdefault("database", f"unreachable: {type(e).__name__}")
        ready = all(v == "ok" for v in checks.values())
        return Readiness(status="ready" if ready else "not ready", checks=checks)
