"""The sharded Monte Carlo queue: split a run into shard jobs, claim/heartbeat/publish shards,
reap lost ones, and settle the parent run - one transaction per call.  ``ShardQueue`` is the
shards' ``JobQueue`` (``app.queue.port``) and ``shard_kind`` its job kind; the lease, reap and
outcome rules are ``app.queue.rules``, shared with runs; what is particular to shards is here
(the split, the parent lock and ``_settle``).

Lifecycle.  A worker claims a Monte Carlo run as usual; if it has more blocks than one shard
(``Settings.shard_samples``), the worker computes the FOSM part and the plan once
(``statistics.prepare_montecarlo``) and ``split`` stores them with one queued shard per range of
blocks, in the transaction that drops the run's lease.  Any worker then claims shards (lease,
token, heartbeat and reaper as for runs; every claim is a ``run_executions`` row naming the
shard) and publishes each shard's ``Partial`` as exact JSON.

Settling.  Every transaction that changes a shard's state first locks the parent run, then
updates the shard, then ``_settle``s the parent from the shard counts it now reads: all shards
succeeded -> merge the partials, ``finalize`` and write the result; a shard failed -> fail the run
and cancel its queued shards; cancel requested -> cancel queued shards and, once none runs,
cancel the run; otherwise record progress (shards succeeded / shards).  Because the lock
serialises these transactions per run and each reads the counts after the earlier ones
committed, exactly one of them - the one that records the last partial - sees every shard
succeeded: two workers finishing the last two shards at once can neither both reduce nor both
skip.  The result is also written conditionally on the run still running without a lease.
"""

from __future__ import annotations

import datetime as dt
import logging
import secrets
from typing import Any

from sqlalchemy.orm import Session

from sepengine import statistics
from sepengine.analysis import AnalysisSpec
from sepengine.case import SeparationCase

from .db import Database
from .ids import utcnow
from .models import McPlan
from .queue import rules
from .queue.port import Cancel, Checkpoint, JobKind, LeaseLost, Outcome, ReapReport
from .repositories import CaseRepository, Claim, RunRepository
from .run_results import finished_run
from .settings import Settings
from .shard_repository import ExpiredShard, ShardClaim, ShardRepository, any_queued_shard, shard_lease_state

log = logging.getLogger("app.shard_service")


def shard_blocks(settings: Settings) -> int:
    """Blocks per shard: ``shard_samples`` rounded up to whole blocks (blocks are the unit of
    random streams and of reduction, so a shard boundary can only fall between blocks)."""
    return -(-settings.shard_samples // statistics.BLOCK_SIZE)


def shard_ranges(samples: int, settings: Settings) -> list[tuple[int, int]]:
    """The [start, stop) block ranges of a run of ``samples`` samples, in block order."""
    blocks = -(-samples // statistics.BLOCK_SIZE)
    size = shard_blocks(settings)
    return [(a, min(a + size, blocks)) for a in range(0, blocks, size)]


def is_sharded(spec: AnalysisSpec, settings: Settings) -> bool:
    """A Monte Carlo run of more than one shard is split; anything else runs in one claim."""
    return spec.method == "montecarlo" and len(shard_ranges(spec.samples, settings)) > 1


class ShardQueue:
    """What workers do with shards: split a claimed run, claim, heartbeat, publish, release, reap."""

    def __init__(self, db: Database, settings: Settings) -> None:
        self.db = db
        self.settings = settings

    def _expiry(self, now: dt.datetime) -> dt.datetime:
        return rules.lease_expiry(now, self.settings.lease_seconds)

    def split(self, claim: Claim, setup: statistics.MonteCarloSetup) -> str:
        """Store the planned run's FOSM part and plan and queue its shards.  Returns ``sharded``;
        ``cancelled`` when a cancel arrived while the FOSM was computed (nothing is queued, the
        run ends cancelled); ``lost`` (nothing stored) when the run's lease was lost meanwhile."""
        ranges = shard_ranges(setup.plan.samples, self.settings)
        now = utcnow()
        plan = McPlan(run_id=claim.run_id, seed=setup.plan.seed, block_size=setup.plan.block_size,
                      shards=len(ranges), edges=statistics.array_to_json(setup.plan.edges), head=setup.head,
                      fosm_ok=setup.fosm_ok, created_at=now)
        with self.db.write() as s:
            runs, repo = RunRepository(s), ShardRepository(s)
            parent = repo.lock_run(claim.run_id)
            if parent is not None and parent.cancel_requested:
                ok = runs.finish(claim.run_id, claim.token, now, status="cancelled", values={})
                runs.close_execution(claim.token, now, "cancelled" if ok else "stale")
                return "cancelled" if ok else "lost"
            ok = repo.split(claim.run_id, claim.token, plan, ranges)
            runs.close_execution(
                claim.token, now, "sharded" if ok else "stale",
                f"split into {len(ranges)} shards of up to {shard_blocks(self.settings)} blocks" if ok
                else "the lease had been lost; the plan was discarded")
        return "sharded" if ok else "lost"

    def claim(self, worker_id: str) -> ShardClaim | None:
        # A worker looks for shards before every run it takes, and there rarely are any: a read
        # answers that without the write transaction (on SQLite, the database's only write lock).
        with self.db.read_connection() as conn:
            if not any_queued_shard(conn):
                return None
        now = utcnow()
        with self.db.write() as s:
            return ShardRepository(s).claim(worker_id, secrets.token_hex(16), now, self._expiry(now))

    def heartbeat(self, claim: ShardClaim, progress: float | None = None) -> bool:
        """Extend the shard's lease; returns whether the shard should stop; raises LeaseLost.
        (A shard keeps no progress of its own: its run's is shards succeeded / shards.)"""
        with self.db.write() as s:
            parent = ShardRepository(s).extend_lease(claim.shard_id, claim.run_id, claim.token,
                                                     self._expiry(utcnow()))
        if parent is None:
            raise LeaseLost(claim.run_id)
        return rules.should_stop(cancel_requested=parent.cancel_requested, parent_running=parent.status == "running")

    def look(self, claim: ShardClaim) -> bool:
        """``heartbeat``'s answer from a read (nothing renewed); raises LeaseLost."""
        with self.db.read_connection() as conn:
            parent = shard_lease_state(conn, claim.shard_id, claim.token)
        if parent is None:
            raise LeaseLost(claim.run_id)
        return rules.should_stop(cancel_requested=parent.cancel_requested, parent_running=parent.status == "running")

    def publish(self, claim: ShardClaim, outcome: Outcome) -> str:
        if isinstance(outcome, Cancel):
            self.cancelled(claim)
            return "cancelled"
        if isinstance(outcome, rules.Failure):
            # A failed shard fails its run with the same code (``_settle``), a time limit too,
            # rather than going back to the queue to time out again.
            self.fail(claim, outcome.code, outcome.message)
            return "failed"
        return self.succeed(claim, outcome.value)

    def succeed(self, claim: ShardClaim, part: statistics.Partial) -> str:
        """Record the shard's partial and settle the run, in one transaction (module doc).
        Returns ``reduced`` (this call wrote the run's result), ``succeeded`` or ``lost``."""
        data = statistics.partial_to_json(part)
        now = utcnow()
        with self.db.write() as s:
            repo = ShardRepository(s)
            repo.lock_run(claim.run_id)
            ok = repo.finish(claim.shard_id, claim.token, now, status="succeeded", values={"partial": data})
            RunRepository(s).close_execution(claim.token, now, "succeeded" if ok else "stale",
                                             None if ok else "the lease had been lost; the partial was discarded")
            if not ok:
                return "lost"
            return "reduced" if self._settle(s, claim.run_id, now) else "succeeded"

    def fail(self, claim: ShardClaim, code: str, message: str) -> bool:
        """A shard's permanent failure; it fails the run (``_settle``)."""
        now = utcnow()
        with self.db.write() as s:
            repo = ShardRepository(s)
            repo.lock_run(claim.run_id)
            ok = repo.finish(claim.shard_id, claim.token, now, status="failed",
                             values={"error": {"code": code, "message": message}})
            RunRepository(s).close_execution(claim.token, now, "failed" if ok else "stale", message)
            if ok:
                self._settle(s, claim.run_id, now)
        return ok

    def cancelled(self, claim: ShardClaim) -> bool:
        """The shard stopped because its run was cancelled or ended."""
        now = utcnow()
        with self.db.write() as s:
            repo = ShardRepository(s)
            repo.lock_run(claim.run_id)
            ok = repo.finish(claim.shard_id, claim.token, now, status="cancelled", values={})
            RunRepository(s).close_execution(claim.token, now, "cancelled" if ok else "stale")
            if ok:
                self._settle(s, claim.run_id, now)
        return ok

    def release(self, claim: ShardClaim) -> bool:
        now = utcnow()
        with self.db.write() as s:
            ok = ShardRepository(s).release(claim.shard_id, claim.token)
            RunRepository(s).close_execution(claim.token, now, "released", "worker stopped before finishing")
        return ok

    def reap(self) -> ReapReport:
        """Expired shard leases: requeue, or fail (out of attempts: the run fails), or cancel
        (the run was cancelled or has ended); each in its own transaction, parent lock first."""
        now = utcnow()
        with self.db.read() as s:
            expired = ShardRepository(s).expired(now)
        report = ReapReport()
        for shard in expired:
            with self.db.write() as s:
                self._reap_one(s, shard, now, report)
        return report

    def _reap_one(self, s: Session, shard: ExpiredShard, now: dt.datetime, report: ReapReport) -> None:
        repo = ShardRepository(s)
        parent = repo.lock_run(shard.run_id)
        if parent is None:
            return
        limit = self.settings.max_attempts
        action = rules.reap_action(attempts=shard.attempts, max_attempts=limit,
                                   cancel_requested=parent.cancel_requested, parent_running=parent.status == "running")
        values = rules.reaped_values(action, now, attempts=shard.attempts, max_attempts=limit, noun="shard")
        if repo.reap_one(shard, now, values):
            report.add(action, shard.shard_id)
            if shard.token is not None:
                RunRepository(s).close_execution(shard.token, now, "lost", "lease expired without a heartbeat")
            self._settle(s, shard.run_id, now)

    def _settle(self, s: Session, run_id: str, now: dt.datetime) -> bool:
        """Move the (locked) parent run on from its shards' states; True when this call wrote
        the run's result.  Only called after this transaction changed a shard (module doc)."""
        repo = ShardRepository(s)
        parent = repo.lock_run(run_id)  # already held by the caller: re-reads the state under it
        plan = repo.plan(run_id)
        if parent is None or plan is None or parent.status != "running":
            return False
        counts = repo.counts(run_id)
        if counts["succeeded"] == plan.shards:
            try:
                result = self._reduce(s, run_id, plan)
            except Exception as e:  # an engine error in the reduction ends the run, once
                log.exception("run %s: reducing the shards failed", run_id)
                repo.finish_run(run_id, now, status="failed", values={"error": {
                    "code": "engine_error", "message": f"Monte Carlo reduction failed: {type(e).__name__}: {e}"}})
                return False
            status, values = finished_run(result)  # a numerical failure fails it, as an unsharded run's
            return repo.finish_run(run_id, now, status=status, values=values)
        failed = repo.first_failure(run_id)
        if failed is not None:
            repo.cancel_queued(run_id, now)
            assert failed.error is not None
            repo.finish_run(run_id, now, status="failed", values={"error": {
                "code": failed.error["code"],
                "message": f"Monte Carlo shard {failed.index + 1} of {plan.shards} (blocks {failed.block_start} to "
                           f"{failed.block_stop - 1}) failed: {failed.error['message']}"}})
            return False
        if parent.cancel_requested:
            cancel_split(s, run_id, now)
            return False
        repo.set_progress(run_id, counts["succeeded"] / plan.shards)
        return False

    def _reduce(self, s: Session, run_id: str, plan_row: McPlan) -> dict[str, Any]:
        """Merge every shard's partial and finalize: the result ``statistics.analyze`` gives in
        one process (block order fixes the float operations; tails and histograms merge exactly)."""
        run = RunRepository(s).get(run_id)
        assert run is not None
        case_row = CaseRepository(s).get(run.case_id)
        assert case_row is not None
        spec = AnalysisSpec.model_validate(run.analysis)
        plan = statistics.restore_plan(SeparationCase.model_validate(case_row.body), spec.samples, plan_row.seed,
                                       spec.sampling, statistics.array_from_json(plan_row.edges), plan_row.block_size,
                                       invalid_samples=spec.invalid_samples, requirements=spec.requirements)
        parts = [statistics.partial_from_json(p) for p in ShardRepository(s).partials(run_id)]
        mc = statistics.finalize(plan, statistics.merge(plan, parts))
        return statistics.montecarlo_result(plan_row.head, plan_row.fosm_ok, mc)


def cancel_split(s: Session, run_id: str, now: dt.datetime) -> None:
    """A cancel of a split run (the caller holds its lock and set ``cancel_requested``): queued
    shards never start, and the run ends ``cancelled`` once no shard is running (a running shard
    stops at its next checkpoint and comes back here through ``_settle``).  Nothing for a run
    that was never split."""
    repo = ShardRepository(s)
    if repo.plan(run_id) is None:
        return
    repo.cancel_queued(run_id, now)
    if repo.counts(run_id)["running"] == 0:
        repo.finish_run(run_id, now, status="cancelled", values={})


def shard_kind(shards: ShardQueue) -> JobKind[ShardClaim]:
    """Shards as a job kind: rebuild the plan from the stored seed and edges (no FOSM) and run
    the shard's blocks, a checkpoint before every block; the partial is what ``publish`` records."""

    def work(claim: ShardClaim, checkpoint: Checkpoint) -> statistics.Partial:
        case = SeparationCase.model_validate(claim.case)
        spec = AnalysisSpec.model_validate(claim.analysis)
        plan = statistics.restore_plan(case, spec.samples, claim.seed, spec.sampling,
                                       statistics.array_from_json(claim.edges), claim.block_size,
                                       invalid_samples=spec.invalid_samples, requirements=spec.requirements)
        return statistics.run_blocks(plan, claim.block_start, claim.block_stop, progress=checkpoint.progress,
                                     should_cancel=checkpoint.should_cancel)

    return JobKind(noun="shard", queue=shards, work=work,
                   label=lambda c: f"run {c.run_id} shard {c.index + 1}/{c.shards}",
                   time_limit_hint="e.g. fewer samples, or a smaller SEP_SHARD_SAMPLES",
                   method=lambda c: c.analysis.get("method"))
