"""An in-memory queue and worker registry behind the same port as the database (``port``), for
unit tests of the worker loop that run in milliseconds: no database, same rules (``rules``).

Not a production queue: one process, no persistence.  A test drives it directly (``submit``,
``request_cancel``, ``expire``) and reads the jobs' states back (``jobs``).
"""

from __future__ import annotations

import datetime as dt
import secrets
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from . import rules
from .port import Cancel, Done, LeaseLost, Outcome, ReapReport


@dataclass(frozen=True)
class MemoryClaim:
    job_id: str
    token: str
    attempt: int
    payload: Any


@dataclass
class MemoryJob:
    id: str
    payload: Any
    status: str = "queued"
    attempts: int = 0
    token: str | None = None
    lease_expires_at: dt.datetime | None = None
    cancel_requested: bool = False
    progress: float = 0.0
    result: Any = None
    error: dict[str, str] | None = None
    #: Every outcome name published for this job, and every release: a test checks "exactly once".
    history: list[str] = field(default_factory=list)


class MemoryQueue:
    """A ``JobQueue`` of ``MemoryClaim``s.  ``clock`` gives "now" (a test may move it on)."""

    def __init__(self, *, lease_seconds: float = 30.0, max_attempts: int = 3,
                 clock: Callable[[], dt.datetime] = lambda: dt.datetime.now(dt.UTC)) -> None:
        self.lease_seconds, self.max_attempts, self.clock = lease_seconds, max_attempts, clock
        self.jobs: dict[str, MemoryJob] = {}
        self.heartbeats = 0
        self._lock = threading.Lock()

    # -- what a test does --------------------------------------------------------------------------
    def submit(self, payload: Any, job_id: str | None = None) -> str:
        job = MemoryJob(id=job_id or f"job-{len(self.jobs) + 1}", payload=payload)
        self.jobs[job.id] = job
        return job.id

    def request_cancel(self, job_id: str) -> None:
        job = self.jobs[job_id]
        if job.status == "queued":
            job.status = "cancelled"
        job.cancel_requested = True

    def expire(self, job_id: str) -> None:
        """Let the job's lease run out now (as if its worker had stopped answering)."""
        self.jobs[job_id].lease_expires_at = self.clock() - dt.timedelta(seconds=1)

    # -- the port ------------------------------------------------------------------------------------
    def _held(self, claim: MemoryClaim) -> MemoryJob | None:
        job = self.jobs.get(claim.job_id)
        if job is None or job.status != "running" or job.token != claim.token:
            return None
        return job

    def claim(self, worker_id: str) -> MemoryClaim | None:
        with self._lock:
            job = next((j for j in self.jobs.values() if j.status == "queued"), None)
            if job is None:
                return None
            job.status, job.token = "running", secrets.token_hex(8)
            job.attempts += 1
            job.lease_expires_at = rules.lease_expiry(self.clock(), self.lease_seconds)
            return MemoryClaim(job.id, job.token, job.attempts, job.payload)

    def heartbeat(self, claim: MemoryClaim, progress: float | None = None) -> bool:
        with self._lock:
            self.heartbeats += 1
            job = self._held(claim)
            if job is None:
                raise LeaseLost(claim.job_id)
            job.lease_expires_at = rules.lease_expiry(self.clock(), self.lease_seconds)
            if progress is not None:
                job.progress = progress
            return job.cancel_requested

    def look(self, claim: MemoryClaim) -> bool:
        with self._lock:
            job = self._held(claim)
            if job is None:
                raise LeaseLost(claim.job_id)
            return job.cancel_requested

    def publish(self, claim: MemoryClaim, outcome: Outcome) -> str:
        with self._lock:
            job = self._held(claim)
            if job is None:
                return "lost"
            if isinstance(outcome, Done):
                res = rules.result_outcome(outcome.value) if isinstance(outcome.value, Mapping) else None
                job.status = "succeeded" if res is None else res.status
                job.result, job.error, job.progress = outcome.value, None if res is None else res.error, 1.0
            elif isinstance(outcome, Cancel):
                job.status = "cancelled"
            else:
                job.status, job.error = "failed", outcome.error()
            job.token = job.lease_expires_at = None
            job.history.append(job.status)
            return job.status

    def release(self, claim: MemoryClaim) -> bool:
        with self._lock:
            job = self._held(claim)
            if job is None:
                return False
            job.status, job.token, job.lease_expires_at = "queued", None, None
            job.attempts -= 1
            job.history.append("released")
            return True

    def reap(self) -> ReapReport:
        now = self.clock()
        report = ReapReport()
        with self._lock:
            for job in self.jobs.values():
                if job.status != "running" or job.lease_expires_at is None or job.lease_expires_at >= now:
                    continue
                action = rules.reap_action(attempts=job.attempts, max_attempts=self.max_attempts,
                                           cancel_requested=job.cancel_requested)
                values = rules.reaped_values(action, now, attempts=job.attempts, max_attempts=self.max_attempts,
                                             noun="job")
                job.status, job.error = values["status"], values.get("error")
                job.token = job.lease_expires_at = None
                report.add(action, job.id)
        return report


class MemoryRegistry:
    """A ``WorkerRegistry`` in a dict: worker id -> alive."""

    def __init__(self) -> None:
        self.workers: dict[str, bool] = {}

    def worker_beat(self, worker_id: str, hostname: str, pid: int) -> None:
        self.workers[worker_id] = True

    def worker_stopped(self, worker_id: str) -> None:
        self.workers[worker_id] = False

    def reap_workers(self) -> list[str]:
        return []
