"""The narrow port between the worker loop and a queue (as Procrastinate's connector): what the
loop asks of a queue of one job kind, and what it asks of the worker registry.

Implementations: the database (``app.run_queue.RunQueue``, ``app.shard_service.ShardQueue``,
``app.worker_registry.WorkerRegistry`` - the only production ones) and memory
(``app.queue.memory``, for unit tests of the loop without a database).  Claims are plain frozen
data (ids, tokens, JSON), never ORM objects.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Generic, Protocol, TypeVar

from .rules import Failure, ReapAction

C = TypeVar("C")


class LeaseLost(Exception):
    """The job's lease is no longer ours (reaped after missed heartbeats): stop and publish nothing."""


@dataclass(frozen=True)
class Done:
    """The work finished: ``value`` is what the kind's work returned (a result, a partial...)."""

    value: Any


@dataclass(frozen=True)
class Cancel:
    """The job stopped at a checkpoint because its cancel was requested."""


#: What a worker publishes for a job it holds.
Outcome = Done | Failure | Cancel


@dataclass(frozen=True)
class ReapReport:
    """Ids of the expired jobs one reap requeued, failed (lease_expired) and cancelled."""

    requeued: list[Any] = field(default_factory=list)
    failed: list[Any] = field(default_factory=list)
    cancelled: list[Any] = field(default_factory=list)

    def __bool__(self) -> bool:
        return bool(self.requeued or self.failed or self.cancelled)

    def add(self, action: ReapAction, job_id: Any) -> None:
        {"requeue": self.requeued, "fail": self.failed, "cancel": self.cancelled}[action].append(job_id)


class JobQueue(Protocol[C]):
    """One job kind's queue.  Every call is one short transaction, and every call after the claim
    is accepted only while the claim's token holds the lease."""

    def claim(self, worker_id: str) -> C | None:
        """Take the next queued job (lease, token, attempt + 1), or None when there is none."""

    def heartbeat(self, claim: C, progress: float | None = None) -> bool:
        """Renew the lease (and record progress if the kind keeps it); whether the job should
        stop (cancel requested); raises ``LeaseLost``."""

    def look(self, claim: C) -> bool:
        """``heartbeat``'s answer from a read, nothing renewed; raises ``LeaseLost``."""

    def publish(self, claim: C, outcome: Outcome) -> str:
        """Record the job's outcome; returns its name (``succeeded``, ``failed``, ``cancelled``,
        kind-specific ones such as ``sharded`` or ``reduced``, or ``lost`` when refused)."""

    def release(self, claim: C) -> bool:
        """Hand the job back unfinished (worker shutting down); the attempt does not count."""

    def reap(self) -> ReapReport:
        """Move every job whose lease expired on (``rules.reap_action``)."""


class WorkerRegistry(Protocol):
    """The workers' own rows: who is alive (``/readyz``), and who died without saying so."""

    def worker_beat(self, worker_id: str, hostname: str, pid: int) -> None: ...

    def worker_stopped(self, worker_id: str) -> None: ...

    def reap_workers(self) -> list[str]:
        """Mark stopped the workers silent for a lease; their ids."""


class Checkpoint(Protocol):
    """What a job's work gets: the engine's progress callback (raises ``Cancelled`` when the job
    must stop) and its should-cancel question."""

    def progress(self, fraction: float) -> None: ...

    def should_cancel(self) -> bool: ...


@dataclass(frozen=True)
class JobKind(Generic[C]):
    """One kind of job the worker runs: its queue, its work, and the words for it.

    ``work(claim, checkpoint)`` computes with no transaction open and returns the value that
    ``queue.publish(claim, Done(value))`` records; it calls ``checkpoint.progress`` often
    enough to stop in time, and raises ``sepengine.analysis.Cancelled`` (from ``progress``) when
    told to stop.  ``method`` names the analysis method for the ``method_unavailable`` message."""

    noun: str
    queue: JobQueue[C]
    work: Callable[[C, Checkpoint], Any]
    label: Callable[[C], str]
    #: How to ask for less work, in the time_limit message.
    time_limit_hint: str = "e.g. fewer samples"
    method: Callable[[C], object] = lambda _claim: None
