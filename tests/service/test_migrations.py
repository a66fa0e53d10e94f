"""Migrations and ORM metadata describe the same schema, on every backend."""

from __future__ import annotations

from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import inspect

from app.db import Database, head_revision
from app.models import Base


def test_migrated_schema_matches_orm_metadata(db_url: str) -> None:
    db = Database.connect(db_url)
    try:
        with db.engine.connect() as conn:
            diffs = compare_metadata(MigrationContext.configure(conn, opts={"compare_type": True}), Base.metadata)
            assert diffs == []
            assert MigrationContext.configure(conn).get_current_revision() == head_revision(db_url)
            assert set(inspect(conn).get_table_names()) >= {"cases", "runs", "run_executions", "run_timeseries",
                                                             "workers"}
    finally:
        db.dispose()


def test_sqlite_pragmas(tmp_path) -> None:
    from app.db import upgrade_to_head

    url = f"sqlite:///{tmp_path / 'p.db'}"
    upgrade_to_head(url)
    db = Database.connect(url, sqlite_busy_timeout_ms=1234)
    try:
        with db.engine.connect() as conn:
            assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
            assert conn.exec_driver_sql("PRAGMA busy_timeout").scalar() == 1234
            assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
    finally:
        db.dispose()


def test_sqlite_writers_wait_for_each_other_instead_of_failing(tmp_path) -> None:
    """Two read-then-write transactions at once: with BEGIN IMMEDIATE the second waits for the
    first (busy_timeout) instead of failing with 'database is locked' on its upgrade to a writer."""
    import threading

    from sqlalchemy import select, update

    from app.db import upgrade_to_head
    from app.models import Worker
    from app.repositories import WorkerRepository
    from app.services import utcnow

    url = f"sqlite:///{tmp_path / 'w.db'}"
    upgrade_to_head(url)
    db = Database.connect(url, sqlite_busy_timeout_ms=10_000)
    with db.write() as s:
        WorkerRepository(s).beat("w", "h", 1, utcnow())
    inside = threading.Event()
    errors: list[BaseException] = []

    def bump(hold: bool) -> None:
        try:
            with db.write() as s:
                pid = s.scalar(select(Worker.pid).where(Worker.id == "w"))
                if hold:
                    inside.set()
                    threading.Event().wait(0.3)
                s.execute(update(Worker).where(Worker.id == "w").values(pid=pid + 1))
        except BaseException as e:
            errors.append(e)

    first = threading.Thread(target=bump, args=(True,))
    first.start()
    inside.wait(5)
    bump(False)
    first.join()
    try:
        assert errors == []
        with db.read() as s:
            assert s.scalar(select(Worker.pid)) == 3  # neither increment was lost
    finally:
        db.dispose()
