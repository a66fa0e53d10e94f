"""The PostgreSQL connection pool (app/db.py ``PoolOptions``): sized from settings, a dead pooled
connection replaced before use without a ping on every checkout, reads without BEGIN/COMMIT."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from sqlalchemy import create_engine, event, text
from sqlalchemy.pool import NullPool

from app.db import Database, PoolOptions
from app.settings import Settings

pytestmark = pytest.mark.postgres


@pytest.fixture
def pg_url(backend: str, db_url: str) -> str:
    if backend != "postgresql":
        pytest.skip("PostgreSQL pool behaviour")
    return db_url


@pytest.fixture
def pg_db(pg_url: str) -> Iterator[Database]:
    db = Database.connect(pg_url, pool=PoolOptions(size=3, overflow=2, ping_idle_s=60.0))
    yield db
    db.dispose()


def _statements(db: Database) -> list[str]:
    seen: list[str] = []
    event.listen(db.engine, "before_cursor_execute",
                 lambda _c, _cur, statement, *_a: seen.append(statement.strip()))
    return seen


def _backend_pid(db: Database) -> int:
    with db.read_connection() as conn:
        return int(conn.execute(text("SELECT pg_backend_pid()")).scalar_one())


def test_the_pool_is_sized_from_settings(pg_url: str) -> None:
    db = Database.for_settings(Settings(database_url=pg_url, db_pool_size=7, db_pool_overflow=3))
    try:
        assert db.engine.pool.size() == 7  # type: ignore[attr-defined]
        assert db.engine.pool._max_overflow == 3  # type: ignore[attr-defined]
    finally:
        db.dispose()


def test_a_terminated_pooled_connection_is_replaced_before_use(pg_url: str, pg_db: Database) -> None:
    pid = _backend_pid(pg_db)
    assert _backend_pid(pg_db) == pid  # the pool hands the same connection back
    other = create_engine(pg_url, poolclass=NullPool)
    try:
        with other.connect() as conn:
            assert conn.execute(text("SELECT pg_terminate_backend(:p, 5000)"), {"p": pid}).scalar_one()
    finally:
        other.dispose()
    # Without a check at checkout (and no ping: it was used a moment ago) the pooled connection's
    # first statement would fail here; the request would answer 503.
    assert _backend_pid(pg_db) != pid


def test_a_recently_used_connection_is_not_pinged(pg_db: Database) -> None:
    _backend_pid(pg_db)
    seen = _statements(pg_db)
    _backend_pid(pg_db)
    assert seen == ["SELECT pg_backend_pid()"]  # no ping, no BEGIN/COMMIT


def test_a_connection_idle_past_the_threshold_is_pinged(pg_url: str) -> None:
    db = Database.connect(pg_url, pool=PoolOptions(size=2, overflow=0, ping_idle_s=0.01))
    try:
        pid = _backend_pid(db)
        pings: list[int] = []
        real = db.engine.dialect.do_ping
        db.engine.dialect.do_ping = lambda c: pings.append(1) or real(c)  # type: ignore[method-assign]
        import time

        time.sleep(0.05)
        assert _backend_pid(db) == pid
        assert pings == [1]
    finally:
        db.dispose()


def test_reads_run_in_autocommit_and_writes_in_a_transaction(pg_db: Database) -> None:
    with pg_db.read() as s:
        # Autocommit: every statement is its own transaction, so the transaction start is now.
        a = s.execute(text("SELECT txid_current()")).scalar_one()
        b = s.execute(text("SELECT txid_current()")).scalar_one()
        assert a != b
    with pg_db.write() as s:
        a = s.execute(text("SELECT txid_current()")).scalar_one()
        b = s.execute(text("SELECT txid_current()")).scalar_one()
        assert a == b
    with pytest.raises(RuntimeError), pg_db.write() as s:
        s.execute(text("CREATE TABLE pool_probe (x int)"))
        raise RuntimeError("rolled back")
    with pg_db.read() as s:
        assert s.execute(text("SELECT to_regclass('pool_probe')")).scalar() is None


def test_reads_in_a_transaction_when_autocommit_is_off(pg_url: str) -> None:
    db = Database.connect(pg_url, pool=PoolOptions(read_autocommit=False))
    try:
        with db.read() as s:
            a = s.execute(text("SELECT txid_current()")).scalar_one()
            assert s.execute(text("SELECT txid_current()")).scalar_one() == a
    finally:
        db.dispose()
