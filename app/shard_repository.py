"""SQL of the Monte Carlo shard queue (``mc_plans``, ``mc_shards``); like ``repositories``, it
takes a Session owned by the caller and never commits.

A sharded run keeps ``status = 'running'`` with no lease of its own once it is split: the run
reaper and the run claim never see it again, and only the shard transactions below move it on.
Every transaction that may move the parent run locks it first (``lock_run``: ``SELECT ... FOR NO
KEY UPDATE`` on PostgreSQL; on SQLite the write transaction's ``BEGIN IMMEDIATE`` already
serialises all writers), so the parent lock is always taken before any shard row lock: a fixed
order, hence no deadlock between a publishing shard, the reaper and a cancel.  ``NO KEY`` because
inserting a ``run_executions`` row (a shard claim) takes ``FOR KEY SHARE`` on the parent, which a
plain ``FOR UPDATE`` would block.
"""

from __future__ import annotations

import datetime as dt
from collections import Counter
from dataclasses import dataclass
from typing import Any

from sqlalchemy import bindparam, func, select, update
from sqlalchemy.engine import Connection
from sqlalchemy.orm import Session

from .models import Case, McPlan, McShard, Run, RunExecution
from .repositories import _rowcount
from .study_repository import point_ended
from .webhook_repository import enqueue_callback


@dataclass(frozen=True)
class ShardClaim:
    """What a worker gets from a shard claim: plain data to rebuild the plan and run its blocks."""

    run_id: str
    shard_id: int
    index: int
    shards: int
    block_start: int
    block_stop: int
    token: str
    attempt: int
    case: dict[str, Any]
    analysis: dict[str, Any]
    seed: int
    block_size: int
    edges: dict[str, Any]


@dataclass(frozen=True)
class ParentState:
    status: str
    cancel_requested: bool


@dataclass(frozen=True)
class ExpiredShard:
    shard_id: int
    run_id: str
    token: str | None
    attempts: int


_ANY_QUEUED_SHARD = select(McShard.id).where(McShard.status == "queued").limit(1)


def any_queued_shard(conn: Connection) -> bool:
    """Whether some shard is queued: the shard claim's first look (see ``any_queued_run``)."""
    return conn.execute(_ANY_QUEUED_SHARD).first() is not None


_SHARD_LEASE = (select(Run.status, Run.cancel_requested).join(McShard, McShard.run_id == Run.id)
                .where(McShard.id == bindparam("shard_id"), McShard.lease_token == bindparam("token"),
                       McShard.status == "running"))


def shard_lease_state(conn: Connection, shard_id: int, token: str) -> ParentState | None:
    """``ShardRepository.extend_lease``'s answer without the write: the parent run's state while
    ``token`` holds the shard's lease, None once it does not."""
    row = conn.execute(_SHARD_LEASE, {"shard_id": shard_id, "token": token}).first()
    return None if row is None else ParentState(row.status, bool(row.cancel_requested))


class ShardRepository:
    def __init__(self, session: Session) -> None:
        self.s = session

    def lock_run(self, run_id: str) -> ParentState | None:
        """Lock the parent run row until the transaction ends (module doc) and read its state."""
        row = self.s.execute(
            select(Run.status, Run.cancel_requested).where(Run.id == run_id).with_for_update(key_share=True)
        ).first()
        return None if row is None else ParentState(row.status, bool(row.cancel_requested))

    def split(self, run_id: str, token: str, plan: McPlan, ranges: list[tuple[int, int]]) -> bool:
        """Turn a claimed run into shards, conditional on ``token`` still holding its lease: the
        run drops its lease (it stays ``running``), the plan and one queued shard per range are
        inserted.  False (nothing written) when the lease was lost meanwhile."""
        res = self.s.execute(
            update(Run).where(Run.id == run_id, Run.lease_token == token, Run.status == "running")
            .values(lease_token=None, lease_expires_at=None, worker_id=None, progress=0.0)
        )
        if _rowcount(res) != 1:
            return False
        self.s.add(plan)
        self.s.add_all([McShard(run_id=run_id, index=i, block_start=a, block_stop=b, status="queued", attempts=0)
                        for i, (a, b) in enumerate(ranges)])
        self.s.flush()
        return True

    def plan(self, run_id: str) -> McPlan | None:
        return self.s.get(McPlan, run_id)

    def claim(self, worker_id: str, token: str, now: dt.datetime, lease_expires_at: dt.datetime) -> ShardClaim | None:
        """Take the first queued shard of the oldest running, uncancelled run: one UPDATE
        conditional on the shard still being queued (the run claim's discipline)."""
        for _ in range(5):
            shard_id = self.s.scalars(
                select(McShard.id).join(Run, Run.id == McShard.run_id)
                .where(McShard.status == "queued", Run.status == "running", Run.cancel_requested.is_(False))
                .order_by(Run.created_at, Run.id, McShard.index).limit(1)
                .with_for_update(skip_locked=True, of=McShard)
            ).first()
            if shard_id is None:
                return None
            res = self.s.execute(
                update(McShard).where(McShard.id == shard_id, McShard.status == "queued").values(
                    status="running", lease_token=token, lease_expires_at=lease_expires_at,
                    attempts=McShard.attempts + 1, worker_id=worker_id,
                    started_at=func.coalesce(McShard.started_at, now))
            )
            if _rowcount(res) == 1:
                break
        else:
            return None
        shard = self.s.get(McShard, shard_id, populate_existing=True)
        assert shard is not None
        run = self.s.get(Run, shard.run_id)
        plan = self.s.get(McPlan, shard.run_id)
        assert run is not None and plan is not None
        case = self.s.get(Case, run.case_id)
        assert case is not None
        self.s.add(RunExecution(run_id=run.id, attempt=shard.attempts, token=token, worker_id=worker_id,
                                claimed_at=now, shard=shard.index))
        self.s.flush()
        return ShardClaim(run_id=run.id, shard_id=shard.id, index=shard.index, shards=plan.shards,
                          block_start=shard.block_start, block_stop=shard.block_stop, token=token,
                          attempt=shard.attempts, case=case.body, analysis=run.analysis, seed=plan.seed,
                          block_size=plan.block_size, edges=plan.edges)

    def extend_lease(self, shard_id: int, run_id: str, token: str,
                     lease_expires_at: dt.datetime) -> ParentState | None:
        """Renew a shard's lease; returns its parent run's state, or None if the lease is lost."""
        res = self.s.execute(
            update(McShard).where(McShard.id == shard_id, McShard.lease_token == token, McShard.status == "running")
            .values(lease_expires_at=lease_expires_at)
        )
        if _rowcount(res) != 1:
            return None
        return shard_lease_state(self.s.connection(), shard_id, token)  # the same answer as the read, `look`

    def finish(self, shard_id: int, token: str, now: dt.datetime, *, status: str, values: dict[str, Any]) -> bool:
        """Give a shard a terminal state; accepted only while ``token`` still holds its lease."""
        res = self.s.execute(
            update(McShard).where(McShard.id == shard_id, McShard.lease_token == token, McShard.status == "running")
            .values(status=status, finished_at=now, lease_token=None, lease_expires_at=None, **values)
        )
        return _rowcount(res) == 1

    def release(self, shard_id: int, token: str) -> bool:
        """Give a claimed shard back to the queue (worker shutting down); the claim does not count."""
        res = self.s.execute(
            update(McShard).where(McShard.id == shard_id, McShard.lease_token == token, McShard.status == "running")
            .values(status="queued", lease_token=None, lease_expires_at=None, worker_id=None,
                    attempts=McShard.attempts - 1)
        )
        return _rowcount(res) == 1

    def counts(self, run_id: str) -> Counter[str]:
        rows = self.s.execute(select(McShard.status, func.count()).where(McShard.run_id == run_id)
                              .group_by(McShard.status))
        return Counter({status: int(n) for status, n in rows})

    def partials(self, run_id: str) -> list[dict[str, Any]]:
        """The stored partials of the run's succeeded shards, in shard order."""
        return [p for p in self.s.scalars(select(McShard.partial).where(
            McShard.run_id == run_id, McShard.status == "succeeded").order_by(McShard.index)) if p is not None]

    def first_failure(self, run_id: str) -> McShard | None:
        return self.s.scalars(select(McShard).where(McShard.run_id == run_id, McShard.status == "failed")
                              .order_by(McShard.index).limit(1)).first()

    def cancel_queued(self, run_id: str, now: dt.datetime) -> None:
        """Cancel the run's shards no worker holds, so they never start."""
        self.s.execute(update(McShard).where(McShard.run_id == run_id, McShard.status == "queued")
                       .values(status="cancelled", finished_at=now))

    def finish_run(self, run_id: str, now: dt.datetime, *, status: str, values: dict[str, Any]) -> bool:
        """Give a split run its terminal state (the caller holds its lock): a split run is the
        only running run without a lease token, so a run claimed normally can never match."""
        res = self.s.execute(
            update(Run).where(Run.id == run_id, Run.status == "running", Run.lease_token.is_(None))
            .values(status=status, finished_at=now, **values)
        )
        if _rowcount(res) != 1:
            return False
        enqueue_callback(self.s, run_id, now)  # the webhook's intent, in the transaction that ends the run
        point_ended(self.s, run_id, now)  # a study's point: the study may end with it
        return True

    def set_progress(self, run_id: str, progress: float) -> None:
        self.s.execute(update(Run).where(Run.id == run_id, Run.status == "running").values(progress=progress))

    def expired(self, now: dt.datetime) -> list[ExpiredShard]:
        """Running shards whose lease has expired (read without locks: each is then handled in
        its own transaction, parent lock first)."""
        rows = self.s.execute(
            select(McShard.id, McShard.run_id, McShard.lease_token, McShard.attempts)
            .where(McShard.status == "running", McShard.lease_expires_at < now)
            .order_by(McShard.run_id, McShard.index)
        )
        return [ExpiredShard(r.id, r.run_id, r.lease_token, r.attempts) for r in rows]

    def reap_one(self, shard: ExpiredShard, now: dt.datetime, values: dict[str, Any]) -> bool:
        """Move one expired shard on (requeue, fail or cancel), conditional on it being unchanged."""
        res = self.s.execute(
            update(McShard).where(McShard.id == shard.shard_id, McShard.lease_token == shard.token,
                                  McShard.status == "running", McShard.lease_expires_at < now)
            .values(lease_token=None, lease_expires_at=None, **values)
        )
        return _rowcount(res) == 1
