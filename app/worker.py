"""A queue worker: claim a run, run the engine in this process, publish the result.

Transactions are short and never span the computation: claim (one transaction), then the engine
runs with no transaction open, then publish (one transaction, accepted only while our lease token
is current).  A background thread renews the lease every ``lease_seconds / 3`` so a long stretch
between the engine's progress checkpoints (or the first call's JIT compilation) does not lose it;
the progress callback itself records progress, reads the cancel flag and raises ``Cancelled``.

A Monte Carlo run of more than one shard (``SEP_SHARD_SAMPLES``) is planned by the worker that
claims it and split into shard jobs (``app.shard_service``); workers claim shards before runs.

``python -m app.worker`` runs one worker with settings from SEP_* (and ``--database-url``).
"""

from __future__ import annotations

import argparse
import ctypes
import datetime as dt
import logging
import math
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

from pydantic import ValidationError
from sqlalchemy.engine import make_url
from sqlalchemy.exc import DBAPIError, InterfaceError, OperationalError

from sepengine import statistics
from sepengine.analysis import AnalysisSpec, Cancelled, run_analysis
from sepengine.case import SeparationCase

from .db import Database, current_revision, head_revision, migrate_if_behind, schema_state
from .repositories import Claim, WorkerRepository
from .services import LeaseLost, QueueService, utcnow
from .settings import Settings
from .shard_repository import ShardClaim
from .shard_service import ShardQueue, is_sharded
from .warmup import Interrupted as _Interrupted
from .warmup import warm_up
from .warmup import warming as _warming

log = logging.getLogger("app.worker")

Analyze = Callable[..., dict[str, Any]]

#: Shortest pause between two progress writes from the progress callback, s.  The first one comes
#: this long after the claim, and none is forced at the end: the claim already says ``running`` and
#: the publish writes 1.0, so a run shorter than this (most nominal runs) writes twice, claim and
#: result, not four times; each write holds SQLite's only write lock, which submits wait for.  The
#: engine's first checkpoint still learns at once of a cancel that came after the claim, by a read.
PROGRESS_WRITE_INTERVAL_S = 0.25


class _Execution:
    """The flags shared by the engine thread (progress/should_cancel) and the lease thread.

    ``heartbeat(progress)`` renews the claim's lease (a run's or a shard's), returns whether the
    work should stop (cancelled) and raises ``LeaseLost``; ``look()`` answers the same from a
    read, without renewing anything (the first checkpoint's question, before any write is due)."""

    def __init__(self, heartbeat: Callable[[float | None], bool], label: str, stop_event: threading.Event,
                 max_seconds: float = math.inf, look: Callable[[], bool] | None = None) -> None:
        self.heartbeat = heartbeat
        self.look = look
        self.label = label
        self.stop_event = stop_event
        self.cancel = threading.Event()
        self.lost = threading.Event()
        self.done = threading.Event()
        self.timed_out = threading.Event()
        self._last_write = time.monotonic()
        self._looked = False  # the first checkpoint has asked (a look or a beat)
        self._deadline = time.monotonic() + max_seconds

    def _beat(self, progress: float | None) -> None:
        self._ask(lambda: self.heartbeat(progress))

    def _ask(self, question: Callable[[], bool]) -> None:
        try:
            if question():
                self.cancel.set()
        except LeaseLost:
            self.lost.set()
        except DBAPIError as e:
            # A beat the database could not take (a dropped connection, a lock timeout) is skipped:
            # the lease has slack for more beats, and if the database stays away the lease expires
            # and the reaper requeues the run, as after a crash.  Failing the run here would turn a
            # transient fault into a permanent failure of a run whose lease was still valid.
            log.warning("heartbeat of %s skipped: %s", self.label, type(e.orig or e).__name__)

    def should_cancel(self) -> bool:
        if time.monotonic() > self._deadline:
            self.timed_out.set()  # SEP_MAX_RUN_SECONDS: the run is failed, not handed back
        return self.cancel.is_set() or self.lost.is_set() or self.stop_event.is_set() or self.timed_out.is_set()

    def progress(self, fraction: float) -> None:
        """The engine's checkpoint: record progress, learn about cancellation, stop if asked."""
        now = time.monotonic()
        if now - self._last_write >= PROGRESS_WRITE_INTERVAL_S:
            self._last_write = now
            self._looked = True
            self._beat(min(max(float(fraction), 0.0), 1.0))
        elif self.look is not None and not self._looked:
            self._looked = True
            self._ask(self.look)
        if self.should_cancel():
            raise Cancelled(self.label)

    def keep_lease(self, interval_s: float) -> None:
        while not self.done.wait(interval_s):
            self._beat(None)
            if self.lost.is_set():
                return


def execute(queue: QueueService, claim: Claim, settings: Settings, stop_event: threading.Event,
            analyze: Analyze = run_analysis) -> str:
    """Run one claimed run to a published outcome; returns the outcome's name.  A Monte Carlo
    run of more than one shard is only planned here (FOSM and plan, once) and split into shard
    jobs (outcome ``sharded``); ``execute_shard`` runs those."""
    ex = _Execution(lambda progress: queue.heartbeat(claim, progress), claim.run_id, stop_event,
                    settings.max_run_seconds, look=lambda: queue.look(claim))
    lease = threading.Thread(target=ex.keep_lease, args=(settings.heartbeat_interval_s,),
                             name=f"lease-{claim.run_id[:8]}", daemon=True)
    lease.start()
    try:
        try:
            case = SeparationCase.model_validate(claim.case)
            spec = AnalysisSpec.model_validate(claim.analysis)
            if is_sharded(spec, settings):
                if ex.should_cancel():
                    raise Cancelled(claim.run_id)
                setup = statistics.prepare_montecarlo(case, spec)
                return "lost" if ex.lost.is_set() else ShardQueue(queue.db, settings).split(claim, setup)
            result = analyze(case, spec, progress=ex.progress, should_cancel=ex.should_cancel)
        except Cancelled:
            if ex.lost.is_set():
                return "lost"
            if ex.timed_out.is_set():
                queue.fail(claim, "time_limit", f"the run exceeded SEP_MAX_RUN_SECONDS ({settings.max_run_seconds:g} s) "
                           "and was stopped at its next checkpoint; ask for less work (e.g. fewer samples)")
                return "failed"
            if ex.cancel.is_set():
                queue.cancelled(claim)
                return "cancelled"
            queue.release(claim)  # shutting down: another worker takes it from the start
            return "released"
        except ValidationError as e:
            # The stored case no longer passes the engine's models (rules tightened since it was
            # stored): say which fields, as the API would, instead of running it.
            queue.fail(claim, "invalid_case", f"the stored case is not valid for this engine: {e}")
            return "failed"
        except ImportError as e:
            queue.fail(claim, "method_unavailable",
                       f"analysis method {claim.analysis.get('method')!r} is not available in this engine: {e}")
            return "failed"
        except Exception as e:  # any engine error ends this run, not the worker
            log.exception("run %s failed", claim.run_id)
            queue.fail(claim, "engine_error", f"{type(e).__name__}: {e}")
            return "failed"
        if ex.lost.is_set():
            return "lost"
        if not queue.succeed(claim, result):
            return "lost"
        return "succeeded" if result.get("status", "ok") == "ok" else "failed"  # see QueueService.succeed
    finally:
        ex.done.set()
        lease.join()


def execute_shard(shards: ShardQueue, claim: ShardClaim, settings: Settings, stop_event: threading.Event) -> str:
    """Run one claimed shard's blocks and publish its partial (``reduced`` when it was the last
    shard and its transaction wrote the run's result); returns the outcome's name."""
    ex = _Execution(lambda _progress: shards.heartbeat(claim), f"{claim.run_id} shard {claim.index}", stop_event,
                    settings.max_run_seconds, look=lambda: shards.look(claim))
    lease = threading.Thread(target=ex.keep_lease, args=(settings.heartbeat_interval_s,),
                             name=f"lease-{claim.run_id[:8]}-{claim.index}", daemon=True)
    lease.start()
    try:
        try:
            case = SeparationCase.model_validate(claim.case)
            spec = AnalysisSpec.model_validate(claim.analysis)
            plan = statistics.restore_plan(case, spec.samples, claim.seed, spec.sampling,
                                           statistics.array_from_json(claim.edges), claim.block_size)
            part = statistics.run_blocks(plan, claim.block_start, claim.block_stop, progress=ex.progress,
                                         should_cancel=ex.should_cancel)
        except Cancelled:
            if ex.lost.is_set():
                return "lost"
            if ex.timed_out.is_set():
                # Like an unsharded run: the shard fails, which fails its run with the same code
                # (ShardQueue._settle), rather than going back to the queue to time out again.
                shards.fail(claim, "time_limit",
                            f"the shard exceeded SEP_MAX_RUN_SECONDS ({settings.max_run_seconds:g} s) and was "
                            "stopped at its next checkpoint; ask for less work (e.g. fewer samples, or a smaller "
                            "SEP_SHARD_SAMPLES)")
                return "failed"
            if ex.cancel.is_set():
                shards.cancelled(claim)
                return "cancelled"
            shards.release(claim)
            return "released"
        except Exception as e:  # any engine error ends this shard (and its run), not the worker
            log.exception("run %s shard %d failed", claim.run_id, claim.index)
            shards.fail(claim, "engine_error", f"{type(e).__name__}: {e}")
            return "failed"
        if ex.lost.is_set():
            return "lost"
        return shards.succeed(claim, part)
    finally:
        ex.done.set()
        lease.join()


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

    def __init__(self, queue: QueueService, worker_id: str, hostname: str, pid: int, interval_s: float) -> None:
        self.queue, self.args, self.interval_s = queue, (worker_id, hostname, pid), interval_s
        self.done = threading.Event()
        self.thread = threading.Thread(target=self._run, name="worker-beat", daemon=True)

    def _run(self) -> None:
        while not self.done.wait(self.interval_s):
            try:
                self.queue.worker_beat(*self.args)
            except DBAPIError as e:  # the database is away: skip this beat, as for a lease
                log.warning("worker heartbeat skipped: %s", type(e.orig or e).__name__)

    def start(self) -> None:
        self.thread.start()

    def stop(self) -> None:
        self.done.set()
        self.thread.join()


def reap_workers(db: Database, settings: Settings) -> list[str]:
    """Mark stopped the workers whose row has not been renewed for a lease (SIGKILLed, or on a
    host that went away); returns their ids."""
    now = utcnow()
    with db.write() as s:
        return WorkerRepository(s).reap_silent(now - dt.timedelta(seconds=settings.lease_seconds), now)


#: Pauses of a worker between two attempts while the database is unavailable, s (doubling).
DB_RETRY_MIN_S = 0.5
DB_RETRY_MAX_S = 5.0


def is_transient(e: DBAPIError) -> bool:
    """Whether a database error is the database being away (worth retrying) rather than a bug."""
    return isinstance(e, (OperationalError, InterfaceError)) or bool(e.connection_invalidated)


def _first_line(e: BaseException) -> str:
    text = str(e).strip()
    return text.splitlines()[0] if text else ""


def _step(db: Database, queue: QueueService, shards: ShardQueue, settings: Settings, stop: threading.Event,
          analyze: Analyze, worker_id: str, last_reap: float) -> tuple[float, bool]:
    """One turn of the worker loop: reap if due, then claim and execute one shard or run.
    Returns the new last reap time and whether there was nothing to do."""
    now = time.monotonic()
    if now - last_reap >= settings.reap_interval_s:
        last_reap = now
        report = queue.reap()
        if report.requeued or report.failed or report.cancelled:
            log.warning("reaped expired leases: requeued %s, failed %s, cancelled %s",
                        report.requeued, report.failed, report.cancelled)
        shard_report = shards.reap()
        if shard_report.requeued or shard_report.failed or shard_report.cancelled:
            log.warning("reaped expired shard leases: requeued %s, failed %s, cancelled %s",
                        shard_report.requeued, shard_report.failed, shard_report.cancelled)
        if silent := reap_workers(db, settings):
            log.warning("marked stopped %d worker(s) silent for %g s: %s", len(silent),
                        settings.lease_seconds, ", ".join(silent))
    # Shards first: they belong to runs already started, which then finish before new ones.
    shard = shards.claim(worker_id)
    if shard is not None:
        outcome = execute_shard(shards, shard, settings, stop)
        log.info("run %s shard %d/%d (attempt %d): %s", shard.run_id, shard.index + 1, shard.shards,
                 shard.attempt, outcome)
        return last_reap, False
    claim = queue.claim(worker_id)
    if claim is None:
        return last_reap, True
    outcome = execute(queue, claim, settings, stop, analyze)
    log.info("run %s (attempt %d): %s", claim.run_id, claim.attempt, outcome)
    return last_reap, False


def run_worker(settings: Settings, stop_event: threading.Event | None = None, *,
               analyze: Analyze = run_analysis, parent_pid: int | None = None) -> None:
    """Claim and execute runs until ``stop_event`` is set (or the parent process is gone)."""
    stop = stop_event or threading.Event()
    db = Database.connect(settings.database_url, sqlite_busy_timeout_ms=settings.sqlite_busy_timeout_ms)
    queue = QueueService(db, settings)
    shards = ShardQueue(db, settings)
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
    queue.worker_beat(worker_id, hostname, pid)
    beat = _WorkerBeat(queue, worker_id, hostname, pid, settings.heartbeat_interval_s)
    beat.start()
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
                last_reap, idle = _step(db, queue, shards, settings, stop, analyze, worker_id, last_reap)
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
        beat.stop()
        try:
            queue.worker_stopped(worker_id)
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
