"""Shared helpers: drive the queue in-process (no worker processes)."""

from __future__ import annotations

import os
import secrets
import threading
from collections.abc import Iterator
from typing import Any

import pytest
from sqlalchemy.engine import make_url

from app.db import Database
from app.run_queue import RunQueue
from app.settings import Settings
from app.worker import Analyze, execute
from sepengine.analysis import run_analysis


def work_one(database: Database, settings: Settings, analyze: Analyze = run_analysis,
             worker_id: str = "test-worker") -> tuple[str, str] | None:
    """Claim and execute the oldest queued run here; (run id, outcome) or None if the queue is empty."""
    queue = RunQueue(database, settings)
    claim = queue.claim(worker_id)
    if claim is None:
        return None
    return claim.run_id, execute(queue, claim, settings, threading.Event(), analyze)


def work_all(database: Database, settings: Settings, analyze: Analyze = run_analysis) -> list[tuple[str, str]]:
    done = []
    while (item := work_one(database, settings, analyze)) is not None:
        done.append(item)
    return done


def strip_timeseries(result: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in result.items() if k != "timeseries"}


PG_DEFAULT = "postgresql+psycopg://postgres@127.0.0.1:5432/test"


def _pg_admin_url() -> str:
    return os.environ.get("SEP_TEST_DATABASE_URL", PG_DEFAULT)


def postgres_database() -> Iterator[str]:
    """Create a uniquely named database, yield its URL, drop it when the generator is closed."""
    import psycopg

    admin = make_url(_pg_admin_url())
    conninfo = dict(host=admin.host or "127.0.0.1", port=admin.port or 5432, user=admin.username,
                    password=admin.password, dbname=admin.database or "postgres", connect_timeout=3)
    try:
        conn = psycopg.connect(autocommit=True, **{k: v for k, v in conninfo.items() if v is not None})
    except psycopg.OperationalError as e:
        msg = f"no PostgreSQL server answers at {admin.host}:{admin.port or 5432} ({e})"
        if os.environ.get("SEP_REQUIRE_POSTGRES") == "1":
            pytest.fail(msg + " and SEP_REQUIRE_POSTGRES=1")
        pytest.skip(msg)
    name = f"sep_test_{secrets.token_hex(6)}"
    with conn:
        conn.execute(f'CREATE DATABASE "{name}"')
        try:
            yield admin.set(database=name).render_as_string(hide_password=False)
        finally:
            conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
