"""Engine and session set-up, and the Alembic entry points used at start-up.

SQLite is configured for several processes writing concurrently: WAL journal (readers never block
the writer), ``busy_timeout`` (a writer waits for the lock instead of failing), foreign keys on, and
every write transaction opened with ``BEGIN IMMEDIATE`` so it takes the write lock up front.  With
pysqlite's default deferred ``BEGIN``, two transactions that both read then write deadlock and
one gets "database is locked" at once, ignoring busy_timeout.  The recipe is SQLAlchemy's
documented one for pysqlite (disable the driver's own BEGIN, emit ours from the ``begin`` event).
Read-only sessions (``read_sessions``) use a plain deferred ``BEGIN`` so polling clients do not
queue behind the write lock.

The processes of one service also queue for that lock in front of SQLite (``WriteGate``): waiting
in SQLite's own busy handler is unfair.  It polls with sleeps that grow to 100 ms, so a writer that
commits and begins again at once (a worker finishing one run and claiming the next) keeps the lock
while the sleepers miss every release: under load, submits waited up to a second for a lock that
was free half the time (docs/reliability.md).
"""

from __future__ import annotations

import fcntl
import logging
import os
import select
import sqlite3
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Generic, TypeVar

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import Engine, create_engine, event, text
from sqlalchemy.engine import Connection, make_url
from sqlalchemy.exc import DisconnectionError, OperationalError
from sqlalchemy.orm import Session, sessionmaker

if TYPE_CHECKING:
    from .settings import Settings

#: The Alembic scripts live at the repository root, next to alembic.ini; an installed package (the
#: container image) has no repository around it and names their folder in SEP_MIGRATIONS_DIR.
MIGRATIONS_DIR = Path(os.environ.get("SEP_MIGRATIONS_DIR") or Path(__file__).resolve().parent.parent / "migrations")

_READ_ONLY = "sep_read_only"

#: The key of the PostgreSQL advisory lock that serialises migrations (any constant bigint that no
#: other code of this database uses; this one is "sepmigr" in ASCII).
MIGRATION_LOCK_KEY = 0x7365706D696772

log = logging.getLogger("app.db")


def _configure_sqlite(engine: Engine, busy_timeout_ms: int) -> None:
    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection: Any, _record: Any) -> None:
        # Stop pysqlite from emitting its own BEGIN; SQLAlchemy's begin event below does it.
        dbapi_connection.isolation_level = None
        cur = dbapi_connection.cursor()
        cur.execute("PRAGMA journal_mode=WAL")
        cur.execute(f"PRAGMA busy_timeout={int(busy_timeout_ms)}")
        cur.execute("PRAGMA foreign_keys=ON")
        cur.execute("PRAGMA synchronous=NORMAL")
        cur.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn: Connection) -> None:
        if conn.get_execution_options().get(_READ_ONLY):
            conn.exec_driver_sql("BEGIN")
        else:
            conn.exec_driver_sql("BEGIN IMMEDIATE")


@dataclass(frozen=True)
class PoolOptions:
    """How a PostgreSQL engine keeps its connections (SQLite ignores these).

    ``size`` connections stay open once made and ``overflow`` more may be opened beside them;
    SQLAlchemy's default (5 + 10) closed every connection beyond the fifth when it came back, so
    under 50 clients an API process opened and closed about a connection per request, each a
    new PostgreSQL backend process (a fork and an authentication).  ``ping_idle_s``: a connection
    that has lain in the pool longer than this is pinged before use (a round trip); one used more
    recently is only checked for a closed socket (``_liveness``), which costs no round trip.  0
    pings every checkout (SQLAlchemy's ``pool_pre_ping``).  ``read_autocommit``: read
    transactions run without BEGIN/COMMIT (``Database.read``)."""

    size: int = 20
    overflow: int = 20
    ping_idle_s: float = 10.0
    read_autocommit: bool = True


def _socket_closed(dbapi_connection: Any) -> bool:
    """Whether an idle PostgreSQL connection's socket has something to read, i.e. the server has
    closed it or sent its last words (a backend terminated by a restart, ``pg_terminate_backend``,
    ``idle_session_timeout``): an idle connection of ours is sent nothing otherwise (no LISTEN)."""
    try:
        fd = dbapi_connection.fileno()
    except Exception:  # noqa: BLE001 - a connection psycopg already knows to be closed
        return True
    readable, _, _ = select.select([fd], [], [], 0)
    return bool(readable)


def _liveness(engine: Engine, ping_idle_s: float) -> None:
    """The pool's check of a connection at checkout, in place of a ping on every checkout: under
    load the ping was a round trip (and, with the backend process to wake, a context switch on a
    busy machine) added to every transaction.  A dead connection raises ``DisconnectionError``,
    which makes the pool discard it and open a new one (SQLAlchemy's documented contract for the
    checkout event).  A connection silently cut off (a network drop, with no FIN) is only caught
    by the ping after ``ping_idle_s``; before that, the first statement fails, the request answers
    503 and the pool's disconnect handling replaces the pool's older connections."""

    @event.listens_for(engine, "checkin")
    def _on_checkin(_dbapi_connection: Any, record: Any) -> None:
        record.info["sep_idle_since"] = time.monotonic()

    @event.listens_for(engine, "checkout")
    def _on_checkout(dbapi_connection: Any, record: Any, _proxy: Any) -> None:
        if _socket_closed(dbapi_connection):
            raise DisconnectionError("the server closed this pooled connection")
        since = record.info.get("sep_idle_since")
        if since is not None and time.monotonic() - since > ping_idle_s:
            try:
                engine.dialect.do_ping(dbapi_connection)
                dbapi_connection.rollback()  # the ping began a transaction (psycopg, not autocommit)
            except Exception as e:  # any failure of the ping means a dead connection
                raise DisconnectionError(f"ping failed: {e}") from e


def make_engine(url: str, *, sqlite_busy_timeout_ms: int = 30_000, pool: PoolOptions | None = None) -> Engine:
    """Create the engine for ``url``; for a SQLite file, create its directory first."""
    u = make_url(url)
    is_sqlite = u.get_backend_name() == "sqlite"
    if is_sqlite and u.database and u.database != ":memory:":
        Path(u.database).parent.mkdir(parents=True, exist_ok=True)
    kwargs: dict[str, Any] = {}
    pool = pool or PoolOptions()
    if not is_sqlite:
        kwargs.update(pool_size=pool.size, max_overflow=pool.overflow, pool_pre_ping=pool.ping_idle_s <= 0)
    engine = create_engine(url, **kwargs)
    if is_sqlite:
        _configure_sqlite(engine, sqlite_busy_timeout_ms)
    elif pool.ping_idle_s > 0:
        _liveness(engine, pool.ping_idle_s)
    return engine


class WriteGate:
    """The queue of this service's write transactions on one SQLite file, in front of SQLite's own
    write lock: one thread per process at a time (a ``threading.Lock``), and one process at a time
    (an exclusive ``flock`` on ``<database file>.write.lock``, which the kernel drops when a
    process dies, so a crash never leaves it held).

    A waiting thread sleeps on the in-process lock and is woken by its release; a waiting process
    polls the file lock every 0.1-1 ms.  So the wait for the lock is the time it is really held, not
    a busy-handler sleep of up to 100 ms, and with one poller per process no process can keep the
    lock by beginning again before the others wake.  The gate is a courtesy among this service's
    processes: a writer that does not take it (Alembic, the ``sqlite3`` shell) is still kept out
    by SQLite's lock and ``busy_timeout``.  A wait longer than ``timeout_s`` raises the
    ``OperationalError`` SQLite would have raised ("database is locked"): the API answers it 503
    and a worker retries."""

    #: Bounds of the pause between two tries of the file lock, s (doubling from the first).
    POLL_MIN_S = 0.0001
    POLL_MAX_S = 0.001

    def __init__(self, path: Path, timeout_s: float) -> None:
        self.path = path
        self.timeout_s = timeout_s
        self._threads = threading.Lock()
        self._fd: int | None = None
        self._fd_pid = -1

    def _file(self) -> int:
        # A descriptor per process: a child made by fork() must not share its parent's (flock
        # belongs to the open file description, which fork shares).
        if self._fd is None or self._fd_pid != os.getpid():
            self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
            self._fd_pid = os.getpid()
        return self._fd

    def _timeout(self) -> OperationalError:
        return OperationalError("BEGIN IMMEDIATE", None, sqlite3.OperationalError(
            f"database is locked (no write slot within {self.timeout_s:g} s)"))

    @contextmanager
    def hold(self) -> Iterator[None]:
        deadline = time.monotonic() + self.timeout_s
        if not self._threads.acquire(timeout=max(self.timeout_s, 0.0)):
            raise self._timeout()
        try:
            fd = self._file()
            pause = self.POLL_MIN_S
            while True:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    break
                except BlockingIOError:
                    if time.monotonic() >= deadline:
                        raise self._timeout() from None
                    time.sleep(pause)
                    pause = min(pause * 2.0, self.POLL_MAX_S)
            try:
                yield
            finally:
                fcntl.flock(fd, fcntl.LOCK_UN)
        finally:
            self._threads.release()

    def close(self) -> None:
        if self._fd is not None and self._fd_pid == os.getpid():
            os.close(self._fd)
        self._fd = None


def write_gate(url: str, timeout_s: float) -> WriteGate | None:
    """The gate of a SQLite database file; None for PostgreSQL (row locks, no single write lock)
    and for an in-memory SQLite database (private to its process)."""
    u = make_url(url)
    if u.get_backend_name() != "sqlite" or not u.database or u.database == ":memory:":
        return None
    path = Path(u.database)  # its directory: made by make_engine
    return WriteGate(path.with_name(path.name + ".write.lock"), timeout_s)


T = TypeVar("T")


class _Job(Generic[T]):
    __slots__ = ("work", "result", "error", "done", "lead")

    def __init__(self, work: Callable[[Session], T]) -> None:
        self.work = work
        self.result: T | None = None
        self.error: BaseException | None = None
        self.done = threading.Event()
        self.lead = False


class GroupCommit:
    """Group commit of small write jobs: the jobs that threads of this process hand in while a
    transaction is being made or waited for share the next one, so a burst of N submits takes
    the write lock about twice, not N times, and no submit queues behind N-1 others.

    The first thread to arrive leads: it takes whatever jobs are waiting, runs them in one write
    transaction, each in a savepoint of its own (so that one job's error - an Idempotency-Key
    already taken - rolls back that job only and is raised in its own thread), commits, and wakes
    their threads.  Then it hands the lead to the next waiting thread, if any, and returns: no
    thread works on for others after its own job is done.  If the transaction fails as a whole
    (the commit, the lock's timeout), every job of it raises that error: none is reported done
    that was not committed."""

    def __init__(self, write: Callable[[], AbstractContextManager[Session]]) -> None:
        self._write = write
        self._mutex = threading.Lock()
        self._waiting: list[_Job[Any]] = []
        self._leading = False

    def run(self, work: Callable[[Session], T]) -> T:
        job: _Job[T] = _Job(work)
        with self._mutex:
            self._waiting.append(job)
            job.lead = not self._leading
            self._leading = True
        if not job.lead:
            job.done.wait()
        if job.lead:  # first in, or handed the lead by the previous leader
            self._lead()
        if job.error is not None:
            raise job.error
        return job.result  # type: ignore[return-value]

    def _lead(self) -> None:
        with self._mutex:
            batch, self._waiting = self._waiting, []
        try:
            self._commit(batch)
        finally:
            with self._mutex:
                if self._waiting:
                    successor = self._waiting[0]
                    successor.lead = True
                    successor.done.set()
                else:
                    self._leading = False
            for job in batch:
                job.done.set()

    def _commit(self, batch: list[_Job[Any]]) -> None:
        try:
            with self._write() as session:
                if len(batch) == 1:  # alone: its error ends the transaction, as a plain write would
                    batch[0].result = batch[0].work(session)
                    return
                for job in batch:
                    try:
                        with session.begin_nested():
                            job.result = job.work(session)
                    except Exception as e:  # noqa: BLE001 - raised again in the job's own thread
                        job.error = e
        except BaseException as e:  # noqa: BLE001 - every job of a failed transaction fails with it
            for job in batch:
                if job.error is None:
                    job.error, job.result = e, None


@dataclass(frozen=True)
class Database:
    """The engine plus its two session factories (write: BEGIN IMMEDIATE on SQLite; read: deferred)."""

    engine: Engine
    #: ``engine`` with the read-only option (deferred BEGIN): ``read_sessions`` and
    #: ``read_connection`` run on it.
    reader: Engine
    write_sessions: sessionmaker[Session]
    read_sessions: sessionmaker[Session]
    gate: WriteGate | None = None
    batcher: GroupCommit | None = field(default=None, compare=False)

    @classmethod
    def connect(cls, url: str, *, sqlite_busy_timeout_ms: int = 30_000, pool: PoolOptions | None = None) -> Database:
        pool = pool or PoolOptions()
        engine = make_engine(url, sqlite_busy_timeout_ms=sqlite_busy_timeout_ms, pool=pool)
        read_options: dict[str, Any] = {_READ_ONLY: True}
        if engine.dialect.name == "postgresql" and pool.read_autocommit:
            # A read transaction at READ COMMITTED takes a new snapshot for every statement anyway,
            # so running its statements in autocommit changes nothing they see, and saves the
            # BEGIN and COMMIT round trips of every poll and every authentication.  (Nothing in a
            # read transaction locks: FOR UPDATE is only ever in write transactions.)
            read_options["isolation_level"] = "AUTOCOMMIT"
        reader = engine.execution_options(**read_options)
        db = cls(
            engine=engine,
            reader=reader,
            write_sessions=sessionmaker(engine, expire_on_commit=False),
            read_sessions=sessionmaker(reader, expire_on_commit=False),
            gate=write_gate(url, sqlite_busy_timeout_ms / 1000.0),
        )
        if db.gate is not None:  # SQLite's one write lock is what batching saves; PostgreSQL has none
            object.__setattr__(db, "batcher", GroupCommit(db.write))
        return db

    @classmethod
    def for_settings(cls, settings: Settings) -> Database:
        """``connect`` with the database and pool settings of ``settings``."""
        return cls.connect(settings.database_url, sqlite_busy_timeout_ms=settings.sqlite_busy_timeout_ms,
                           pool=PoolOptions(size=settings.db_pool_size, overflow=settings.db_pool_overflow,
                                            ping_idle_s=settings.db_ping_idle_s,
                                            read_autocommit=settings.db_read_autocommit))

    def write_job(self, work: Callable[[Session], T]) -> T:
        """``work(session)`` in a write transaction, committed before this returns; on SQLite the
        transaction may be shared with other threads' jobs (``GroupCommit``), so ``work`` must do
        its database work only, and keep it short."""
        if self.batcher is None:
            with self.write() as session:
                return work(session)
        return self.batcher.run(work)

    @contextmanager
    def write(self) -> Iterator[Session]:
        """One write transaction: committed when the block ends, rolled back on an exception.  On
        SQLite it is taken through the ``WriteGate``; keep it short, it holds the only write lock."""
        with self.gate.hold() if self.gate is not None else nullcontext(), self.write_sessions.begin() as session:
            yield session

    @contextmanager
    def read(self) -> Iterator[Session]:
        """One read transaction (nothing is committed)."""
        with self.read_sessions() as session, session.begin():
            yield session

    @contextmanager
    def read_connection(self) -> Iterator[Connection]:
        """One read transaction on a bare Core connection, without an ORM session: for the small
        statements every request makes (authentication), where the session's machinery cost more
        than the query."""
        with self.reader.connect() as conn, conn.begin():
            yield conn

    def dispose(self) -> None:
        self.engine.dispose()
        if self.gate is not None:
            self.gate.close()


def alembic_config(url: str) -> Config:
    """An Alembic config for ``url`` that works from any working directory."""
    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS_DIR))
    cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return cfg


@contextmanager
def migration_lock(url: str) -> Iterator[None]:
    """Hold the cross-process lock that serialises migrations of the database at ``url``: a
    session-level ``pg_advisory_lock`` on PostgreSQL (held on a connection of its own, released
    when it closes, also by a crash), an exclusive ``flock`` on ``<database file>.migrate.lock`` on
    SQLite (the kernel drops it when the process dies).  An in-memory SQLite database is private
    to its process and needs none."""
    u = make_url(url)
    if u.get_backend_name() == "sqlite":
        if not u.database or u.database == ":memory:":
            yield
            return
        path = Path(u.database).with_name(Path(u.database).name + ".migrate.lock")
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("a") as f:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(f.fileno(), fcntl.LOCK_UN)
        return
    engine = create_engine(url)
    try:
        with engine.connect() as conn:
            conn.execute(text("SELECT pg_advisory_lock(:k)"), {"k": MIGRATION_LOCK_KEY})
            conn.commit()
            try:
                yield
            finally:
                conn.execute(text("SELECT pg_advisory_unlock(:k)"), {"k": MIGRATION_LOCK_KEY})
                conn.commit()
    finally:
        engine.dispose()


def upgrade_to_head(url: str) -> None:
    """Apply every pending migration (idempotent), under ``migration_lock``: the supervisor at
    start-up and a worker that finds the database behind its code (``migrate_if_behind``) may
    run at the same time, and the second one then finds nothing left to do."""
    with migration_lock(url):
        command.upgrade(alembic_config(url), "head")


def schema_state(url: str, revision: str | None) -> str:
    """``current`` (at the code's head), ``behind`` (empty, or at an ancestor of the head: the
    code's migrations bring it up to date) or ``ahead`` (a revision this code does not know: the
    database was migrated by newer code, which this code must not touch)."""
    script = ScriptDirectory.from_config(alembic_config(url))
    head = script.get_current_head()
    if revision == head:
        return "current"
    if revision is None:
        return "behind"
    known = {rev.revision for rev in script.walk_revisions()}
    return "behind" if revision in known else "ahead"


def migrate_if_behind(url: str) -> tuple[str | None, str | None] | None:
    """Bring a database that is behind the code's head up to it, under ``migration_lock``; the
    revision is read again under the lock, so of several processes doing this at once exactly one
    migrates.  Returns ``(from, to)`` when this call applied migrations, else None (already
    current, ahead, or migrated by another process meanwhile)."""
    with migration_lock(url):
        engine = make_engine(url)
        try:
            with engine.connect() as conn:
                rev = current_revision(conn)
        finally:
            engine.dispose()
        if schema_state(url, rev) != "behind":
            return None
        command.upgrade(alembic_config(url), "head")
        return rev, head_revision(url)


def head_revision(url: str) -> str | None:
    return ScriptDirectory.from_config(alembic_config(url)).get_current_head()


def current_revision(conn: Connection) -> str | None:
    return MigrationContext.configure(conn).get_current_revision()
