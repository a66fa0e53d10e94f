"""The queue's rules as pure functions: no database, no clock, no threads.

Every job kind (a run, a Monte Carlo shard, and the kinds to come) uses these, so a rule changed
here changes for all of them; ``tests/service/test_queue_rules.py`` tests them on their own.

* lease: a claim (or a renewal) holds the job until ``lease_expiry``;
* reap: a job whose lease expired is requeued, failed (``lease_expired``) once it has been
  claimed ``max_attempts`` times, or cancelled when its cancel was requested (or its parent run
  is no longer running) - ``reap_action`` decides, ``reaped_values`` gives the columns;
* outcome: an engine result whose own ``status`` is not ``ok`` is a numerical failure
  (``result_outcome``); an exception is ``invalid_case``, ``method_unavailable`` or
  ``engine_error`` (``exception_outcome``); running past SEP_MAX_RUN_SECONDS is ``time_limit``;
* stop: why a job that raised ``Cancelled`` stopped (``stop_reason``): the lease was lost, the
  time limit passed, its cancel was requested, or the worker is shutting down (release).
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

from pydantic import ValidationError

ReapAction = Literal["requeue", "fail", "cancel"]
StopReason = Literal["lost", "time_limit", "cancelled", "released"]


def lease_expiry(now: dt.datetime, lease_seconds: float) -> dt.datetime:
    """When a lease taken or renewed at ``now`` expires."""
    return now + dt.timedelta(seconds=lease_seconds)


def reap_action(*, attempts: int, max_attempts: int, cancel_requested: bool,
                parent_running: bool = True) -> ReapAction:
    """What becomes of a job whose lease expired.  A cancel wins over everything (the job would
    only be cancelled at its first checkpoint); then a job claimed ``max_attempts`` times is not
    retried again (it probably kills its worker); anything else goes back to the queue."""
    if should_stop(cancel_requested=cancel_requested, parent_running=parent_running):
        return "cancel"
    if attempts >= max_attempts:
        return "fail"
    return "requeue"


def should_stop(*, cancel_requested: bool, parent_running: bool = True) -> bool:
    """A heartbeat's answer: the job stops at its next checkpoint when its cancel was requested
    or, for a part of a larger job (a shard), when that job is no longer running (cancelled, or
    failed by another part)."""
    return cancel_requested or not parent_running


def reaped_values(action: ReapAction, now: dt.datetime, *, attempts: int, max_attempts: int,
                  noun: str) -> dict[str, Any]:
    """The column values ``action`` writes on the expired job (``noun``: "run", "shard")."""
    if action == "cancel":
        return {"status": "cancelled", "finished_at": now}
    if action == "fail":
        return {"status": "failed", "finished_at": now, "error": {
            "code": "lease_expired",
            "message": f"the worker running this {noun} stopped answering and the {noun} has been claimed "
                       f"{attempts} times (limit {max_attempts}); it is not retried again"}}
    return {"status": "queued", "worker_id": None}


@dataclass(frozen=True)
class ResultOutcome:
    status: Literal["succeeded", "failed"]
    error: dict[str, str] | None = None


def result_outcome(result: Mapping[str, Any]) -> ResultOutcome:
    """A result whose ``status`` is not ``ok`` (diverged, gimbal lock, no release...) is a
    numerical failure: a *failed* job with the engine's reason, though the engine did not fail."""
    if result.get("status", "ok") == "ok":
        return ResultOutcome("succeeded")
    return ResultOutcome("failed", {"code": "numerical_failure",
                                    "message": str(result.get("reason") or result.get("status"))})


@dataclass(frozen=True)
class Failure:
    """A job's permanent failure: ``error = {code, message}``."""

    code: str
    message: str

    def error(self) -> dict[str, str]:
        return {"code": self.code, "message": self.message}


def exception_outcome(e: Exception, method: object = None) -> Failure:
    """The failure an exception from the job's work stands for.  A ``ValidationError``: the
    stored case no longer passes the engine's models (rules tightened since it was stored); an
    ``ImportError``: the engine lacks the analysis method; anything else is an engine error."""
    if isinstance(e, ValidationError):
        return Failure("invalid_case", f"the stored case is not valid for this engine: {e}")
    if isinstance(e, ImportError):
        return Failure("method_unavailable", f"analysis method {method!r} is not available in this engine: {e}")
    return Failure("engine_error", f"{type(e).__name__}: {e}")


def time_limit(noun: str, max_seconds: float, hint: str) -> Failure:
    """SEP_MAX_RUN_SECONDS passed: the job fails (rather than going back to the queue to time
    out again); ``hint`` says how to ask for less work."""
    return Failure("time_limit", f"the {noun} exceeded SEP_MAX_RUN_SECONDS ({max_seconds:g} s) and was "
                                 f"stopped at its next checkpoint; ask for less work ({hint})")


def stop_reason(*, lost: bool, timed_out: bool, cancel: bool) -> StopReason:
    """Why a job stopped at a checkpoint, most binding first: a lost lease publishes nothing
    (another worker may hold the job), a time limit fails it, a cancel cancels it, and otherwise
    the worker is shutting down and hands the job back without counting the attempt."""
    if lost:
        return "lost"
    if timed_out:
        return "time_limit"
    if cancel:
        return "cancelled"
    return "released"


def queue_rank(point_index: int | None) -> int:
    """The first key of the claim order ``(queue_rank, created_at, id)``: 0 for a single run, the
    point's index for a study's point.  So a single run submitted after a 32-point study waits for
    at most one point per study ahead of it, not for all 32, and studies submitted together
    interleave point by point (point 0 of each, then point 1 of each...).  A study submitted
    later than another's first points catches up with it before they share again: each study's
    i-th point is due together with every other study's i-th point."""
    return 0 if point_index is None else int(point_index)
