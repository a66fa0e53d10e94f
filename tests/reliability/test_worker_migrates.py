"""A worker started against a database *behind* its code migrates it, under the cross-process
migration lock the supervisor's start-up migration also takes; a database *ahead* of its code is
left alone and the worker waits, saying why (docs/reliability.md, finding 2).

Before, a worker restarted after a code update (new migration installed while ``app.serve`` kept
running, since it migrates only at its own start) waited in ``wait_for_schema`` forever for a
revision nobody applied, and the pool silently shrank to zero.
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from alembic import command
from alembic.script import ScriptDirectory
from service.procs import REPO, service_env, stop_processes, wait_until
from sqlalchemy import text

from app.db import Database, alembic_config, current_revision, head_revision, migration_lock, upgrade_to_head
from app.repositories import RunRepository
from app.schemas import RunCreate
from app.services import RunService
from app.settings import Settings
from sepengine.analysis import AnalysisSpec
from sepengine.examples import jeyakumar2006

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]

MIGRATED = "worker migrated the database from revision"


def _previous(url: str) -> str:
    down = ScriptDirectory.from_config(alembic_config(url)).get_revision(head_revision(url)).down_revision
    assert isinstance(down, str)
    return down


def _revision(db: Database) -> str | None:
    with db.engine.connect() as conn:
        return current_revision(conn)


@contextmanager
def _workers(db_url: str, tmp: Path, n: int) -> Iterator[list[tuple[subprocess.Popen[bytes], Path]]]:
    """``n`` standalone ``python -m app.worker`` processes (no supervisor), each with its own log."""
    env = service_env(db_url, SEP_LEASE_SECONDS="6")
    procs = []
    try:
        for i in range(n):
            log = tmp / f"worker-{i}.log"
            with log.open("wb") as out:
                procs.append((subprocess.Popen([sys.executable, "-m", "app.worker"], cwd=REPO, env=env,
                                               stdout=out, stderr=subprocess.STDOUT), log))
        yield procs
    finally:
        stop_processes([p for p, _ in procs])


def _logs(procs: list[tuple[subprocess.Popen[bytes], Path]]) -> list[str]:
    return [log.read_text(errors="replace") for _, log in procs]


def test_two_workers_behind_the_code_migrate_once_and_run(db_url: str, db: Database, tmp_path: Path) -> None:
    head, previous = head_revision(db_url), _previous(db_url)
    command.downgrade(alembic_config(db_url), previous)
    assert _revision(db) == previous
    lock = threading.Event()
    release = threading.Event()

    def hold() -> None:  # the supervisor's start-up migration, say, holds the lock
        with migration_lock(db_url):
            lock.set()
            release.wait(120)

    holder = threading.Thread(target=hold)
    holder.start()
    try:
        assert lock.wait(30)
        with _workers(db_url, tmp_path, 2) as procs:
            # Both find the database behind and queue for the lock; neither migrates meanwhile.
            wait_until(lambda: all("behind the code" in t for t in _logs(procs)), 120,
                       what="both workers to find the database behind the code")
            assert _revision(db) == previous and all(p.poll() is None for p, _ in procs)
            release.set()
            holder.join(30)
            wait_until(lambda: all("started on" in t for t in _logs(procs)), 120, what="both workers to start")
            logs = _logs(procs)
            assert sum(t.count(MIGRATED) for t in logs) == 1, logs  # one of them migrated, once
            assert _revision(db) == head
            settings = Settings(database_url=db_url, workers=0)
            case = jeyakumar2006().model_copy(deep=True)
            case.integration.step = 0.1
            run_id = RunService(db, settings).submit(RunCreate(case=case, analysis=AnalysisSpec(history=False)))[0].id

            def done() -> bool:
                with db.read() as s:
                    run = RunRepository(s).get(run_id)
                    return run is not None and run.status == "succeeded"

            wait_until(done, 60, what="the run to be executed by the migrated workers")
    finally:
        release.set()
        holder.join(30)


def test_worker_ahead_database_waits_and_touches_nothing(db_url: str, db: Database, tmp_path: Path) -> None:
    with db.engine.begin() as conn:
        conn.execute(text("UPDATE alembic_version SET version_num = '9999'"))  # newer code's revision
    with _workers(db_url, tmp_path, 1) as procs:
        wait_until(lambda: "which this code does not know" in _logs(procs)[0], 60,
                   what="the worker to say the database is ahead of it")
        assert procs[0][0].poll() is None and _revision(db) == "9999"
        assert "started on" not in _logs(procs)[0]
    assert procs[0][0].returncode == 0  # it stopped on SIGTERM while waiting


def test_start_up_migration_waits_for_the_migration_lock(db_url: str, db: Database) -> None:
    """``upgrade_to_head`` (the supervisor's start-up migration) takes the same lock."""
    head, previous = head_revision(db_url), _previous(db_url)
    command.downgrade(alembic_config(db_url), previous)
    with migration_lock(db_url):
        t = threading.Thread(target=upgrade_to_head, args=(db_url,))
        t.start()
        time.sleep(1.0)  # long enough for an unlocked upgrade here; a slower machine only weakens the check
        assert t.is_alive() and _revision(db) == previous
    t.join(60)
    assert not t.is_alive() and _revision(db) == head
