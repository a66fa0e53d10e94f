"""The worker's one execution path: hold a claimed job's lease while its work computes, stop it
at a checkpoint when asked, and publish exactly one outcome - for every job kind.

Transactions are short and never span the computation: the claim (one transaction), then the
work with no transaction open, then the publish (one transaction, accepted only while the lease
token is current).  A lease thread renews the lease every ``heartbeat_interval_s`` so a long
stretch between checkpoints (or the first call's JIT compilation) does not lose it; the
checkpoint records progress at most every ``PROGRESS_WRITE_INTERVAL_S``, learns of a cancel and
raises ``Cancelled``.  The loop's ``step`` reaps every kind when due, then runs one job of the
first kind (in priority order) that has one.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

from sqlalchemy.exc import DBAPIError

from sepengine.analysis import Cancelled

from ..settings import Settings
from . import rules
from .port import Cancel, Done, JobKind, LeaseLost, WorkerRegistry

log = logging.getLogger("app.worker")

#: Shortest pause between two progress writes from the progress callback, s.  The first one comes
#: this long after the claim, and none is forced at the end: the claim already says ``running`` and
#: the publish writes 1.0, so a run shorter than this (most nominal runs) writes twice, claim and
#: result, not four times; each write holds SQLite's only write lock, which submits wait for.  The
#: engine's first checkpoint still learns at once of a cancel that came after the claim, by a read.
PROGRESS_WRITE_INTERVAL_S = 0.25


class Lease:
    """The flags shared by the work's thread (``progress``/``should_cancel``) and the lease thread.

    ``heartbeat(progress)`` renews the claim's lease, returns whether the work should stop
    (cancelled) and raises ``LeaseLost``; ``look()`` answers the same from a read, without
    renewing anything (the first checkpoint's question, before any write is due)."""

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
            # and the reaper requeues the job, as after a crash.  Failing the job here would turn a
            # transient fault into a permanent failure of a job whose lease was still valid.
            log.warning("heartbeat of %s skipped: %s", self.label, type(e.orig or e).__name__)

    def should_cancel(self) -> bool:
        if time.monotonic() > self._deadline:
            self.timed_out.set()  # SEP_MAX_RUN_SECONDS: the job is failed, not handed back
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

    def keep(self, interval_s: float) -> None:
        """The lease thread's loop: renew until the job is done or the lease is lost."""
        while not self.done.wait(interval_s):
            self._beat(None)
            if self.lost.is_set():
                return


def execute(kind: JobKind[Any], claim: Any, settings: Settings, stop_event: threading.Event) -> str:
    """Run one claimed job to one published outcome; returns the outcome's name."""
    q = kind.queue
    label = kind.label(claim)
    lease = Lease(lambda progress: q.heartbeat(claim, progress), label, stop_event, settings.max_run_seconds,
                  look=lambda: q.look(claim))
    keeper = threading.Thread(target=lease.keep, args=(settings.heartbeat_interval_s,),
                              name=f"lease-{label[:16]}", daemon=True)
    keeper.start()
    try:
        try:
            value = kind.work(claim, lease)
        except Cancelled:
            why = rules.stop_reason(lost=lease.lost.is_set(), timed_out=lease.timed_out.is_set(),
                                    cancel=lease.cancel.is_set())
            if why == "lost":
                return "lost"
            if why == "time_limit":
                return q.publish(claim, rules.time_limit(kind.noun, settings.max_run_seconds, kind.time_limit_hint))
            if why == "cancelled":
                return q.publish(claim, Cancel())
            q.release(claim)  # shutting down: another worker takes it from the start
            return "released"
        except Exception as e:  # any error of the work ends this job, not the worker
            failure = rules.exception_outcome(e, kind.method(claim))
            if failure.code == "engine_error":
                log.exception("%s failed", label)
            return q.publish(claim, failure)
        if lease.lost.is_set():
            return "lost"
        return q.publish(claim, Done(value))
    finally:
        lease.done.set()
        keeper.join()


def reap(kinds: Sequence[JobKind[Any]], registry: WorkerRegistry, settings: Settings) -> None:
    """Reap every kind's expired leases, then the silent workers; log what moved."""
    for kind in kinds:
        report = kind.queue.reap()
        if report:
            log.warning("reaped expired %s leases: requeued %s, failed %s, cancelled %s", kind.noun,
                        report.requeued, report.failed, report.cancelled)
    if silent := registry.reap_workers():
        log.warning("marked stopped %d worker(s) silent for %g s: %s", len(silent),
                    settings.lease_seconds, ", ".join(silent))


def step(kinds: Sequence[JobKind[Any]], registry: WorkerRegistry, settings: Settings, stop: threading.Event,
         worker_id: str, last_reap: float) -> tuple[float, bool]:
    """One turn of the worker loop: reap if due, then claim and execute one job of the first kind
    that has one (``kinds`` in priority order: shards before runs, so started runs finish before
    new ones begin).  Returns the new last reap time and whether there was nothing to do."""
    now = time.monotonic()
    if now - last_reap >= settings.reap_interval_s:
        last_reap = now
        reap(kinds, registry, settings)
    for kind in kinds:
        claim = kind.queue.claim(worker_id)
        if claim is not None:
            outcome = execute(kind, claim, settings, stop)
            log.info("%s (attempt %d): %s", kind.label(claim), getattr(claim, "attempt", 0), outcome)
            return last_reap, False
    return last_reap, True
