"""The run queue: what workers do with runs (claim, heartbeat, look, publish, release, reap),
one transaction per call, rules from ``app.queue.rules``, SQL in ``app.repositories``.

It is one ``JobQueue`` (``app.queue.port``); ``run_kind`` pairs it with the run's work: the
engine's ``run_analysis`` - or, for a Monte Carlo run of more than one shard, the FOSM part and
the plan, which ``publish`` turns into shard jobs (``app.shard_service.ShardQueue.split``).
"""

from __future__ import annotations

import secrets
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from sepengine import statistics
from sepengine.analysis import AnalysisSpec, Cancelled, run_analysis
from sepengine.case import SeparationCase

from .db import Database
from .ids import utcnow
from .queue import rules
from .queue.port import Cancel, Checkpoint, JobKind, LeaseLost, Outcome, ReapReport
from .repositories import Claim, RunRepository, any_queued_run, run_lease_state
from .run_results import designed_case, finished_run
from .settings import Settings
from .shard_service import ShardQueue, is_sharded


@dataclass(frozen=True)
class Split:
    """The work's product for a run to be sharded: its FOSM part and Monte Carlo plan."""

    setup: statistics.MonteCarloSetup


class RunQueue:
    """The runs' ``JobQueue``: claim, heartbeat, look, publish, release, reap."""

    def __init__(self, db: Database, settings: Settings) -> None:
        self.db = db
        self.settings = settings

    def claim(self, worker_id: str) -> Claim | None:
        # An idle worker polls: a read tells it the queue is empty without a write transaction.
        with self.db.read_connection() as conn:
            if not any_queued_run(conn):
                return None
        now = utcnow()
        with self.db.write() as s:
            return RunRepository(s).claim(worker_id, secrets.token_hex(16), now,
                                          rules.lease_expiry(now, self.settings.lease_seconds))

    def heartbeat(self, claim: Claim, progress: float | None = None) -> bool:
        """Extend the lease; returns whether cancellation was requested; raises LeaseLost."""
        expiry = rules.lease_expiry(utcnow(), self.settings.lease_seconds)
        with self.db.write() as s:
            flag = RunRepository(s).extend_lease(claim.run_id, claim.token, expiry, progress)
        if flag is None:
            raise LeaseLost(claim.run_id)
        return flag

    def look(self, claim: Claim) -> bool:
        """``heartbeat``'s answer from a read (nothing renewed): whether cancellation was
        requested; raises LeaseLost."""
        with self.db.read_connection() as conn:
            flag = run_lease_state(conn, claim.run_id, claim.token)
        if flag is None:
            raise LeaseLost(claim.run_id)
        return flag

    def publish(self, claim: Claim, outcome: Outcome) -> str:
        if isinstance(outcome, Cancel):
            self.cancelled(claim)
            return "cancelled"
        if isinstance(outcome, rules.Failure):
            self.fail(claim, outcome.code, outcome.message)
            return "failed"
        if isinstance(outcome.value, Split):
            return ShardQueue(self.db, self.settings).split(claim, outcome.value.setup)
        if not self.succeed(claim, outcome.value):
            return "lost"
        return rules.result_outcome(outcome.value).status

    def succeed(self, claim: Claim, result: dict[str, Any]) -> bool:
        """Publish a result; False (and nothing stored) when the lease was lost meanwhile.  A
        numerical failure fails the run and keeps the result (``run_results.finished_run``); the
        time history is served only for succeeded runs, so only theirs is stored."""
        timeseries = result.get("timeseries")
        stored = {k: v for k, v in result.items() if k != "timeseries"}
        design = designed_case(stored)  # a design's case version: its id goes into the result
        status, values = finished_run(stored)
        now = utcnow()
        with self.db.write() as s:
            repo = RunRepository(s)
            ok = repo.finish(claim.run_id, claim.token, now, status=status, values=values)
            if ok and status == "succeeded" and timeseries is not None:
                repo.add_timeseries(claim.run_id, timeseries)
            if ok and status == "succeeded" and design is not None:
                repo.add_designed_case(claim.run_id, design)
            repo.close_execution(claim.token, now, status if ok else "stale",
                                 None if ok else "the lease had been lost; the result was discarded")
        return ok

    def fail(self, claim: Claim, code: str, message: str) -> bool:
        now = utcnow()
        with self.db.write() as s:
            repo = RunRepository(s)
            ok = repo.finish(claim.run_id, claim.token, now, status="failed",
                             values={"error": {"code": code, "message": message}})
            repo.close_execution(claim.token, now, "failed" if ok else "stale", message)
        return ok

    def cancelled(self, claim: Claim) -> bool:
        now = utcnow()
        with self.db.write() as s:
            repo = RunRepository(s)
            ok = repo.finish(claim.run_id, claim.token, now, status="cancelled", values={})
            repo.close_execution(claim.token, now, "cancelled" if ok else "stale")
        return ok

    def release(self, claim: Claim) -> bool:
        now = utcnow()
        with self.db.write() as s:
            repo = RunRepository(s)
            ok = repo.release(claim.run_id, claim.token)
            repo.close_execution(claim.token, now, "released", "worker stopped before finishing")
        return ok

    def reap(self) -> ReapReport:
        """Expired run leases, in one transaction: requeue, fail (out of attempts) or cancel."""
        report = ReapReport()
        now, limit = utcnow(), self.settings.max_attempts
        with self.db.write() as s:
            repo = RunRepository(s)
            for run in repo.expired(now):
                action = rules.reap_action(attempts=run.attempts, max_attempts=limit,
                                           cancel_requested=run.cancel_requested)
                values = rules.reaped_values(action, now, attempts=run.attempts, max_attempts=limit, noun="run")
                if repo.reap_one(run, values):
                    report.add(action, run.run_id)
                    if run.token is not None:
                        repo.close_execution(run.token, now, "lost", "lease expired without a heartbeat")
        return report


def run_kind(queue: RunQueue, analyze: Callable[..., dict[str, Any]] = run_analysis) -> JobKind[Claim]:
    """Runs as a job kind: the work is ``analyze`` (the engine's ``run_analysis``), or the plan
    of a run to be sharded."""
    settings = queue.settings

    def work(claim: Claim, checkpoint: Checkpoint) -> Any:
        case = SeparationCase.model_validate(claim.case)
        spec = AnalysisSpec.model_validate(claim.analysis)
        if is_sharded(spec, settings):
            if checkpoint.should_cancel():
                raise Cancelled(claim.run_id)
            return Split(statistics.prepare_montecarlo(case, spec))
        return analyze(case, spec, progress=checkpoint.progress, should_cancel=checkpoint.should_cancel)

    return JobKind(noun="run", queue=queue, work=work, label=lambda c: f"run {c.run_id}",
                   method=lambda c: c.analysis.get("method"))

