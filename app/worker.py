"""A queue worker process: claim a job, run its work in this process, publish the outcome.

The process is here (schema wait, warm-up, signals, the worker's own heartbeat, retries while
the database is away); the job lifecycle is ``app.queue.execution`` - one execution path for
every job kind (``job_kinds``), with the lease thread and the stop ladder written once.

A Monte Carlo run of more than one shard (``SEP_SHARD_SAMPLES``) is planned by the worker that
claims it and split into shard jobs (``app.shard_service``); workers claim shards before runs.

``python -m app.worker`` runs one worker with settings from SEP_* (and ``--database-url``).
"""

from __future__ import annotations

import argparse
import ctypes
import logging
import os
import secrets
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import Any

from sqlalchemy.engine import make_url
from sqlalchemy.exc import DBAPIError, InterfaceError, OperationalError

from sepengine.analysis import run_analysis

from .db import Database, current_revision, head_revision, migrate_if_behind, schema_state
from .queue import execution
from .queue.port import JobKind
from .run_queue import Claim, RunQueue, run_kind
from .settings import Settings
from .shard_service import ShardClaim, ShardQueue, shard_kind
from .warmup import Interrupted as _Interrupted
from .warmup import warm_up
from .warmup import warming as _warming
from .webhooks import WebhookSender
from .worker_registry import WorkerRegistry

log = logging.getLogger("app.worker")

Analyze = Callable[..., dict[str, Any]]


def job_kinds(db: Database, settings: Settings, analyze: Analyze = run_analysis) -> list[JobKind[Any]]:
    """The job kinds this worker runs, in priority order: shards first (they belong to runs
    already started, which then finish before new ones begin), then runs.  A new kind (e.g. the
    points of a design study) is one more entry here."""
    return [shard_kind(ShardQueue(db, settings)), run_kind(RunQueue(db, settings), analyze)]


def execute(queue: RunQueue, claim: Claim, settings: Settings, stop_event: threading.Event,
            analyze: Analyze = run_analysis) -> str:
    """Run one claimed run to a published outcome (``app.queue.execution.execute`` for the run
    kind); a Monte Carlo run of more than one shard is only planned and split (``sharded``)."""
    return execution.execute(run_kind(queue, analyze), claim, settings, stop_event)


def execute_shard(shards: ShardQueue, claim: ShardClaim, settings: Settings, stop_event: threading.Event) -> str:
    """Run one claimed shard and publish its partial (``reduced`` when its transaction wrote the
    run's result)."""
    return execution.execute(shard_kind(shards), claim, settings, stop_event)


def wait_for_schema(db: Database, url: str, stop: threading.Event, interval_s: float = 2.0) -> bool:
    """Wait until the database is reachable and migrated to the code's head.  A worker started on
    its own (``sepengine worker``, a separate container) may come up before ``serve`` has applied
    the migrations; waiting beats crash-looping.  A database *behind* the code (empty, or migrated
    by older code: a worker restarted after a code update while the supervisor that migrated at
    its own start keeps running) is migrated here, under the same cross-process lock as the
    supervisor's start-up migration (``app.db.migrate_if_behind``).  A database *ahead* of the
    code (migrated by newer code) is never touched: the worker waits, saying so.  False if
    stopped first."""
    head = head_revision(url)
    while not stop.is_set():
        try:
            with db.engine.connect() as conn:
                rev = current_revision(conn)
        except OperationalError as e:
            rev, why = None, f"database unreachable ({e.orig})"
        else:
            state = schema_state(url, rev)
            if state == "current":
                return True
            if state == "behind":
                log.info("worker: database at revision %s, behind the code (%s): migrating it under the "
                         "migration lock", rev, head)
                try:
                    done = migrate_if_behind(url)
                except OperationalError as e:
                    why = f"migrating from revision {rev} to {head} failed ({e.orig})"
                else:
                    if done is not None:
                        log.warning("worker migrated the database from revision %s to %s", *done)
                    continue  # read the revision again (another process may have migrated it)
            else:
                why = (f"database at revision {rev}, which this code does not know (its head is {head}): "
                       "it was migrated by newer code; this worker will not touch it and runs nothing until "
                       "it is replaced by code of that version")
        log.warning("worker waiting for the schema: %s", why)
        stop.wait(interval_s)
    return False


def exit_with_parent(parent_pid: int) -> bool:
    """Ask the kernel (Linux ``prctl(PR_SET_PDEATHSIG, SIGTERM)``) to send this process SIGTERM
    when its parent dies, so a SIGKILLed supervisor leaves no orphan computing for an hour: the
    worker stops at its next checkpoint and hands its run back (``release``).  Then checks that the
    parent is still ``parent_pid``: if it died before the call, no signal will ever come.  Returns
    False if the parent is already gone.  Elsewhere (no prctl) the loop's getppid() check, between
    two jobs, is all there is."""
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            if libc.prctl(1, int(signal.SIGTERM), 0, 0, 0) != 0:  # 1 = PR_SET_PDEATHSIG
                log.warning("prctl(PR_SET_PDEATHSIG) failed: errno %d", ctypes.get_errno())
        except (OSError, AttributeError) as e:
            log.warning("prctl(PR_SET_PDEATHSIG) unavailable: %s", e)
    return os.getppid() == parent_pid


class _WorkerBeat:
    """A thread that renews this worker's ``workers`` row every ``interval_s`` for as long as the
    process lives, also while it computes a long job (the loop beats only between jobs): the
    reaper takes a row silent for a lease (``SEP_LEASE_SECONDS``) for a dead worker and marks it
    stopped (``WorkerRepository.reap_silent``)."""

    def __init__(self, registry: WorkerRegistry, worker_id: str, hostname: str, pid: int, interval_s: float) -> None:
        self.registry, self.args, self.interval_s = registry, (worker_id, hostname, pid), interval_s
        self.done = threading.Event()
        self.thread = threading.Thread(target=self._run, name="worker-beat", daemon=True)

    def _run(self) -> None:
        while not self.done.wait(self.interval_s):
            try:
                self.registry.worker_beat(*self.args)
            except DBAPIError as e:  # the database is away: skip this beat, as for a lease
                log.warning("worker heartbeat skipped: %s", type(e.orig or e).__name__)

    def start(self) -> None:
        self.thread.start()

    def stop(self) -> None:
        self.done.set()
        self.thread.join()


#: Pauses of a worker between two attempts while the database is unavailable, s (doubling).
DB_RETRY_MIN_S = 0.5
DB_RETRY_MAX_S = 5.0


def is_transient(e: DBAPIError) -> bool:
    """Whether a database error is the database being away (worth retrying) rather than a bug."""
    return isinstance(e, (OperationalError, InterfaceError)) or bool(e.connection_invalidated)


def _first_line(e: BaseException) -> str:
    text = str(e).strip()
    return text.splitlines()[0] if text else ""


def run_worker(settings: Settings, stop_event: threading.Event | None = None, *,
               analyze: Analyze = run_analysis, parent_pid: int | None = None) -> None:
    """Claim and execute runs until ``stop_event`` is set (or the parent process is gone)."""
    stop = stop_event or threading.Event()
    db = Database.for_settings(settings)
    kinds = job_kinds(db, settings, analyze)
    registry = WorkerRegistry(db, settings)
    hostname, pid = socket.gethostname(), os.getpid()
    worker_id = f"{hostname}-{pid}-{secrets.token_hex(3)}"
    if parent_pid is not None and not exit_with_parent(parent_pid):
        db.dispose()
        log.warning("worker %s: supervisor %d is already gone, not starting", worker_id, parent_pid)
        return
    try:
        ready = wait_for_schema(db, settings.database_url, stop)
        if ready:
            warm_up(analyze)
    except _Interrupted:
        ready = False
    if not ready:
        db.dispose()
        log.info("worker %s stopped before it started work", worker_id)
        return
    registry.worker_beat(worker_id, hostname, pid)
    beat = _WorkerBeat(registry, worker_id, hostname, pid, settings.heartbeat_interval_s)
    beat.start()
    # Completion webhooks go out from a thread of their own, so a delivery never waits for the job
    # this worker computes, nor a job for a slow receiver (app.webhooks).
    sender = WebhookSender(db, settings)
    sender.start(settings.poll_interval_s)
    log.info("worker %s started on %s", worker_id,  # never the database password in a log line
             make_url(settings.database_url).render_as_string(hide_password=True))
    last_reap = time.monotonic()
    backoff = DB_RETRY_MIN_S
    try:
        while not stop.is_set():
            if parent_pid is not None and os.getppid() != parent_pid:
                log.warning("worker %s: supervisor %d is gone, stopping", worker_id, parent_pid)
                break
            try:
                last_reap, idle = execution.step(kinds, registry, settings, stop, worker_id, last_reap)
            except DBAPIError as e:
                if not is_transient(e):
                    raise
                # The database went away (a restart, a failover, a dropped connection): the worker
                # keeps its process and retries; the pool's pre-ping replaces dead connections.  A
                # job whose publication failed is left to its lease, and the reaper requeues it.
                log.warning("worker %s: database unavailable (%s: %s); retrying in %.1f s", worker_id,
                            type(e.orig or e).__name__, _first_line(e.orig or e), backoff)
                stop.wait(backoff)
                backoff = min(backoff * 2, DB_RETRY_MAX_S)
                continue
            backoff = DB_RETRY_MIN_S
            if idle:
                stop.wait(settings.poll_interval_s)
    finally:
        sender.stop()
        beat.stop()
        try:
            registry.worker_stopped(worker_id)
        except DBAPIError as e:  # the database is away: the reaper marks the row stopped later
            log.warning("worker %s: could not record its stop (%s)", worker_id, type(e.orig or e).__name__)
        db.dispose()
        log.info("worker %s stopped", worker_id)


def install_stop_signals(stop: threading.Event) -> None:
    """SIGTERM and SIGINT ask the loop to stop after (or, at a checkpoint, during) the current run."""

    def _handler(signum: int, _frame: FrameType | None) -> None:
        log.info("worker: signal %d, stopping", signum)
        stop.set()
        if _warming.is_set():
            raise _Interrupted

    signal.signal(signal.SIGTERM, _handler)
    signal.signal(signal.SIGINT, _handler)


def lower_priority(nice: int) -> None:
    """Add ``nice`` to the niceness of every thread of this process (SEP_WORKER_NICE).  On Linux
    niceness belongs to each thread: threads started later (the heartbeat, the lease keepers,
    numba's) inherit the starting thread's, but the ones that importing numpy already started
    (OpenBLAS's pool) must be reniced one by one.  A worker is batch work beside the API
    processes, whose latency is what clients see: under bench/load.py, nice 10 cut the submit p99
    by about a quarter (docs/reliability.md) and left the runs' turnaround as it was, because a
    nice worker still has every CPU cycle the API does not want."""
    if nice <= 0:
        return
    tasks = Path("/proc/self/task")
    tids = [int(t.name) for t in tasks.iterdir()] if tasks.is_dir() else [0]
    for tid in tids:
        try:
            os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + nice))
        except OSError as e:  # a thread that just ended; or not permitted (it only lowers priority)
            log.debug("could not lower thread %d's priority: %s", tid, e)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m app.worker", description="Run one sepengine queue worker.")
    parser.add_argument("--database-url", help="overrides SEP_DATABASE_URL")
    parser.add_argument("--parent-pid", type=int, help="stop when this process (the supervisor) is gone")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s[%(process)d] %(message)s")
    overrides = {"database_url": args.database_url} if args.database_url else {}
    settings = Settings(**overrides)
    lower_priority(settings.worker_nice)
    stop = threading.Event()
    install_stop_signals(stop)
    run_worker(settings, stop, parent_pid=args.parent_pid)
    return 0


if __name__ == "__main__":
    sys.exit(main())
