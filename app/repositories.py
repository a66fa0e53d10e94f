"""All SQL lives here.  Repositories take a Session owned by the caller (the service layer decides
transaction boundaries) and never commit.

The queue statements are written so they stay correct on PostgreSQL under READ COMMITTED: the claim
selects a candidate ``FOR UPDATE SKIP LOCKED`` (ignored by SQLite, whose BEGIN IMMEDIATE already
serialises writers) and then updates it conditionally on ``status = 'queued'``, so two claimers can
never both win a run; every later write by a worker is conditional on its lease token.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Collection
from dataclasses import dataclass
from typing import Any, cast

from sqlalchemy import (
    ColumnElement,
    CursorResult,
    Result,
    Table,
    and_,
    bindparam,
    column,
    exists,
    func,
    insert,
    or_,
    select,
    table,
    update,
)
from sqlalchemy.engine import Connection
from sqlalchemy.orm import InstrumentedAttribute, Session

from .models import TERMINAL_STATUSES, ApiKey, Case, Label, Run, RunExecution, RunTimeseries, Worker
from .queries import RunFilter
from .study_repository import point_ended
from .webhook_repository import enqueue_callback

#: The tables behind the models, for the Core statements of the hot paths (see RunRepository's queue).
_RUNS = cast(Table, Run.__table__)
_CASES = cast(Table, Case.__table__)
_EXECUTIONS = cast(Table, RunExecution.__table__)
_LABELS = cast(Table, Label.__table__)


def _rowcount(result: Result[Any]) -> int:
    """Rows matched by an UPDATE (a CursorResult at run time; typed as the general Result)."""
    return cast(CursorResult[Any], result).rowcount


def _owned(col: InstrumentedAttribute[str | None], only_owner: str | None) -> list[ColumnElement[bool]]:
    """The visibility condition: rows of ``only_owner``, or no condition when it is None (admin)."""
    return [] if only_owner is None else [col == only_owner]


def add_labels(s: Session, subject: str, subject_id: str, labels: dict[str, str]) -> None:
    """The filterable copy of a new subject's labels (``models.Label``), in its creating transaction."""
    if labels:
        s.connection().execute(insert(_LABELS), [{"subject": subject, "subject_id": subject_id, "key": k, "value": v}
                                                 for k, v in labels.items()])


def labelled(subject: str, id_col: InstrumentedAttribute[str],
             labels: tuple[tuple[str, str], ...]) -> list[ColumnElement[bool]]:
    """One EXISTS per wanted label (their AND), each an index lookup on ``ix_labels_subject_key_value``;
    plain conditions, so the keyset order and cursors of a list are those of the unfiltered list."""
    lb = _LABELS.c
    return [exists().where(lb.subject == subject, lb.key == k, lb.value == v, lb.subject_id == id_col)
            for k, v in labels]


@dataclass(frozen=True)
class Claim:
    """What a worker gets from a claim: ids and plain data, never ORM objects."""

    run_id: str
    token: str
    attempt: int
    case: dict[str, Any]
    analysis: dict[str, Any]


@dataclass(frozen=True)
class ExpiredRun:
    run_id: str
    attempts: int
    cancel_requested: bool
    token: str | None


class CaseRepository:
    def __init__(self, session: Session) -> None:
        self.s = session

    def add(self, case: Case) -> None:
        self.s.add(case)
        self.s.flush()

    def get(self, case_id: str, only_owner: str | None = None) -> Case | None:
        """The case, if it exists and is visible (``only_owner``: see ``_owned``)."""
        return self.s.scalars(select(Case).where(Case.id == case_id, *_owned(Case.owner_id, only_owner))).first()

    def get_many(self, ids: Collection[str]) -> dict[str, Case]:
        rows = self.s.scalars(select(Case).where(Case.id.in_(list(ids))))
        return {c.id: c for c in rows}

    def insert(self, values: dict[str, Any]) -> None:
        """Insert one case from its column values (a Core INSERT: no ORM unit of work; the
        submit path builds the row's values before its transaction)."""
        self.s.connection().execute(insert(Case).values(**values))

    def id_by_hash(self, content_hash: str, owner_id: str | None) -> str | None:
        """The id of ``find_by_hash``'s case, without loading (and decoding) its body."""
        owner = Case.owner_id.is_(None) if owner_id is None else Case.owner_id == owner_id
        return self.s.connection().execute(
            select(Case.id).where(Case.content_hash == content_hash, owner).order_by(Case.created_at, Case.id).limit(1)
        ).scalar()

    def find_by_hash(self, content_hash: str, owner_id: str | None) -> Case | None:
        """The oldest case with this content stored by exactly this owner (an inline case is never
        deduplicated into another owner's case, which its submitter could not then read)."""
        owner = Case.owner_id.is_(None) if owner_id is None else Case.owner_id == owner_id
        return self.s.scalars(
            select(Case).where(Case.content_hash == content_hash, owner).order_by(Case.created_at, Case.id).limit(1)
        ).first()

    def by_idempotency_key(self, scope: str, key: str) -> Case | None:
        """The case stored earlier with this Idempotency-Key by this owner (``scope``: owner id or '')."""
        return self.s.scalars(select(Case).where(Case.idempotency_scope == scope,
                                                 Case.idempotency_key == key)).first()

    def page(self, limit: int, after: tuple[dt.datetime, str] | None, only_owner: str | None = None,
             labels: tuple[tuple[str, str], ...] = ()) -> list[Case]:
        q = select(Case).where(*_owned(Case.owner_id, only_owner), *labelled("case", Case.id, labels))
        if after is not None:
            q = q.where(or_(Case.created_at > after[0], and_(Case.created_at == after[0], Case.id > after[1])))
        return list(self.s.scalars(q.order_by(Case.created_at, Case.id).limit(limit)))


#: Columns a run list may be sorted by (API name -> column).
RUN_SORT_COLUMNS: dict[str, InstrumentedAttribute[Any]] = {
    "created_at": Run.created_at,
    "max_body_rate_deg_s": Run.max_body_rate_deg_s,
    "relative_velocity_m_s": Run.relative_velocity_m_s,
    "relative_distance_m": Run.relative_distance_m,
    "gap_m": Run.gap_m,
}


class RunRepository:
    def __init__(self, session: Session) -> None:
        self.s = session

    # -- resources -------------------------------------------------------------------------------
    def add(self, run: Run) -> None:
        self.s.add(run)
        self.s.flush()

    def get(self, run_id: str, only_owner: str | None = None) -> Run | None:
        """The run, if it exists and is visible (``only_owner``: see ``_owned``)."""
        return self.s.scalars(select(Run).where(Run.id == run_id, *_owned(Run.owner_id, only_owner))).first()

    def insert(self, values: dict[str, Any]) -> None:
        """Insert one run from its column values (a Core INSERT, as ``CaseRepository.insert``);
        a duplicate Idempotency-Key of the same scope raises IntegrityError."""
        self.s.connection().execute(insert(Run).values(**values))

    def get_many(self, ids: Collection[str], only_owner: str | None = None) -> dict[str, Run]:
        q = select(Run).where(Run.id.in_(list(ids)), *_owned(Run.owner_id, only_owner))
        return {r.id: r for r in self.s.scalars(q)}

    def by_idempotency_key(self, scope: str, key: str) -> Run | None:
        """The run made earlier with this Idempotency-Key by this owner (``scope``: owner id or '')."""
        return self.s.scalars(select(Run).where(Run.idempotency_scope == scope, Run.idempotency_key == key)).first()

    def timeseries(self, run_id: str) -> dict[str, Any] | None:
        row = self.s.get(RunTimeseries, run_id)
        return None if row is None else row.columns

    def executions(self, run_id: str | None = None) -> list[RunExecution]:
        q = select(RunExecution).order_by(RunExecution.id)
        if run_id is not None:
            q = q.where(RunExecution.run_id == run_id)
        return list(self.s.scalars(q))

    def page(self, f: RunFilter, sort: str, descending: bool, limit: int,
             after: tuple[Any, str] | None) -> list[Run]:
        col = RUN_SORT_COLUMNS[sort]
        conds: list[ColumnElement[bool]] = _owned(Run.owner_id, f.only_owner)
        if f.case_id is not None:
            conds.append(Run.case_id == f.case_id)
        if f.status is not None:
            conds.append(Run.status == f.status)
        if f.method is not None:
            conds.append(Run.method == f.method)
        if f.created_after is not None:
            conds.append(Run.created_at > f.created_after)
        if f.created_before is not None:
            conds.append(Run.created_at < f.created_before)
        for name, op, value in f.thresholds:
            c = RUN_SORT_COLUMNS[name]
            conds.append(c > value if op == ">" else c < value)
        conds.extend(labelled("run", Run.id, f.labels))
        if sort != "created_at":
            conds.append(col.is_not(None))  # keyset order needs a total order; NULL rows are left out
        if after is not None:
            v, last_id = after
            if descending:
                conds.append(or_(col < v, and_(col == v, Run.id < last_id)))
            else:
                conds.append(or_(col > v, and_(col == v, Run.id > last_id)))
        order = (col.desc(), Run.id.desc()) if descending else (col.asc(), Run.id.asc())
        return list(self.s.scalars(select(Run).where(*conds).order_by(*order).limit(limit)))

    def cancel_queued(self, run_id: str, now: dt.datetime) -> bool:
        """Cancel a run that no worker holds; True when it was queued."""
        res = self.s.execute(
            update(Run).where(Run.id == run_id, Run.status == "queued")
            .values(status="cancelled", cancel_requested=True, finished_at=now)
        )
        if _rowcount(res) != 1:
            return False
        enqueue_callback(self.s, run_id, now)
        point_ended(self.s, run_id, now)  # a study's point: the study may end with it
        return True

    def request_cancel_running(self, run_id: str) -> bool:
        res = self.s.execute(
            update(Run).where(Run.id == run_id, Run.status == "running").values(cancel_requested=True)
        )
        return _rowcount(res) == 1

    # -- queue -----------------------------------------------------------------------------------
    # The worker's statements are Core statements on the tables (``_RUNS``, ``_EXECUTIONS``): on
    # SQLite every one of them runs under the database's single write lock, which the API's
    # submits wait for, and the ORM's per-statement work (entity loading, synchronising the
    # session's objects after an UPDATE) cost more than the SQL.  They go through the session, so
    # it still autoflushes pending objects first.
    def claim(self, worker_id: str, token: str, now: dt.datetime, lease_expires_at: dt.datetime) -> Claim | None:
        """Take the first queued run in ``(queue_rank, created_at, id)`` order (``rules.queue_rank``:
        study points share the queue fairly; ``ix_runs_status_queue_rank_created_at_id`` serves
        it): one UPDATE conditional on it still being queued."""
        runs = _RUNS.c
        for _ in range(5):
            run_id = self.s.execute(
                select(runs.id).where(runs.status == "queued").order_by(runs.queue_rank, runs.created_at, runs.id)
                .limit(1).with_for_update(skip_locked=True)
            ).scalar()
            if run_id is None:
                return None
            res = self.s.execute(
                update(_RUNS).where(runs.id == run_id, runs.status == "queued").values(
                    status="running", lease_token=token, lease_expires_at=lease_expires_at,
                    attempts=runs.attempts + 1, worker_id=worker_id,
                    started_at=func.coalesce(runs.started_at, now),
                )
            )
            if _rowcount(res) == 1:
                break
        else:
            return None
        row = self.s.execute(
            select(runs.attempts, runs.analysis, _CASES.c.body).join(_CASES, _CASES.c.id == runs.case_id)
            .where(runs.id == run_id)
        ).one()
        self.s.execute(insert(_EXECUTIONS).values(run_id=run_id, attempt=row.attempts, token=token,
                                                  worker_id=worker_id, claimed_at=now))
        return Claim(run_id=run_id, token=token, attempt=row.attempts, case=row.body, analysis=row.analysis)

    def extend_lease(self, run_id: str, token: str, lease_expires_at: dt.datetime,
                     progress: float | None) -> bool | None:
        """Renew the lease (and record progress); returns the cancel flag, or None if the lease is lost."""
        runs = _RUNS.c
        values: dict[str, Any] = {"lease_expires_at": lease_expires_at}
        if progress is not None:
            values["progress"] = progress
        res = self.s.execute(
            update(_RUNS).where(runs.id == run_id, runs.lease_token == token, runs.status == "running").values(**values)
        )
        if _rowcount(res) != 1:
            return None
        return run_lease_state(self.s.connection(), run_id, token)  # the same answer as the read, `look`

    def finish(self, run_id: str, token: str, now: dt.datetime, *, status: str,
               values: dict[str, Any]) -> bool:
        """Publish a terminal state; accepted only while ``token`` still holds the lease."""
        runs = _RUNS.c
        res = self.s.execute(
            update(_RUNS).where(runs.id == run_id, runs.lease_token == token, runs.status == "running").values(
                status=status, finished_at=now, lease_token=None, lease_expires_at=None, **values)
        )
        if _rowcount(res) != 1:
            return False
        enqueue_callback(self.s, run_id, now)  # the webhook's intent, in the transaction that ends the run
        point_ended(self.s, run_id, now)  # a study's point: the study may end with it
        return True

    def add_designed_case(self, run_id: str, values: dict[str, Any]) -> None:
        """Store a design run's designed case as a new version of the run's case (``parent_id``),
        owned by the run's owner and labelled like its parent; in the transaction that records the
        run's success (``RunQueue.succeed``), so the run and its case version exist together."""
        runs, cases = _RUNS.c, _CASES.c
        row = self.s.execute(
            select(runs.case_id, runs.owner_id, cases.labels).join(_CASES, cases.id == runs.case_id)
            .where(runs.id == run_id)
        ).one()
        labels = dict(row.labels or {})
        self.s.execute(insert(_CASES).values(**values, parent_id=row.case_id, owner_id=row.owner_id,
                                             idempotency_scope=row.owner_id or "", labels=labels or None))
        add_labels(self.s, "case", str(values["id"]), labels)

    def release(self, run_id: str, token: str) -> bool:
        """Give a claimed run back to the queue (worker shutting down); the claim does not count."""
        runs = _RUNS.c
        res = self.s.execute(
            update(_RUNS).where(runs.id == run_id, runs.lease_token == token, runs.status == "running").values(
                status="queued", lease_token=None, lease_expires_at=None, worker_id=None,
                attempts=runs.attempts - 1)
        )
        return _rowcount(res) == 1

    def add_timeseries(self, run_id: str, columns: dict[str, Any]) -> None:
        self.s.add(RunTimeseries(run_id=run_id, columns=columns))

    def close_execution(self, token: str, now: dt.datetime, outcome: str, detail: str | None = None) -> None:
        ex = _EXECUTIONS.c
        self.s.execute(
            update(_EXECUTIONS).where(ex.token == token, ex.outcome.is_(None))
            .values(finished_at=now, outcome=outcome, detail=detail)
        )

    def expired(self, now: dt.datetime) -> list[ExpiredRun]:
        """Running runs whose lease has expired, locked (``SKIP LOCKED``: a run another reaper is
        handling is left to it) until the transaction ends."""
        rows = self.s.execute(
            select(Run.id, Run.attempts, Run.cancel_requested, Run.lease_token)
            .where(Run.status == "running", Run.lease_expires_at < now).with_for_update(skip_locked=True)
        )
        return [ExpiredRun(r.id, r.attempts, bool(r.cancel_requested), r.lease_token) for r in rows]

    def reap_one(self, run: ExpiredRun, values: dict[str, Any]) -> bool:
        """Move one expired run on (requeue, fail or cancel: ``values``), dropping its lease,
        conditional on the lease being the one that expired."""
        res = self.s.execute(update(Run).where(Run.id == run.run_id, Run.lease_token == run.token,
                                               Run.status == "running")
                             .values(lease_token=None, lease_expires_at=None, **values))
        if _rowcount(res) != 1:
            return False
        if values.get("status") in TERMINAL_STATUSES:
            enqueue_callback(self.s, run.run_id, values["finished_at"])
            point_ended(self.s, run.run_id, values["finished_at"])
        return True


class WorkerRepository:
    def __init__(self, session: Session) -> None:
        self.s = session

    def beat(self, worker_id: str, hostname: str, pid: int, now: dt.datetime) -> None:
        """Record that the worker is alive.  A row the reaper had marked stopped (``reap_silent``:
        the worker was only silent, e.g. paused or cut off from the database) is alive again."""
        w = self.s.get(Worker, worker_id)
        if w is None:
            self.s.add(Worker(id=worker_id, hostname=hostname, pid=pid, started_at=now, heartbeat_at=now))
        else:
            w.heartbeat_at = now
            w.stopped_at = None
        self.s.flush()

    def reap_silent(self, silent_since: dt.datetime, now: dt.datetime) -> list[str]:
        """Mark stopped (``stopped_at = now``, ``heartbeat_at`` kept as the last sign of life) every
        worker not stopped whose last heartbeat is older than ``silent_since``: a live worker beats
        every lease/3 from a thread of its own, so a row silent for a whole lease belongs to a
        SIGKILLed or otherwise vanished process.  So a worker is alive exactly while its row has
        ``stopped_at IS NULL``, up to one lease plus one reap interval after its death."""
        ids = list(self.s.scalars(select(Worker.id).where(Worker.stopped_at.is_(None),
                                                          Worker.heartbeat_at < silent_since)))
        if ids:
            self.s.execute(update(Worker).where(Worker.id.in_(ids), Worker.stopped_at.is_(None),
                                                Worker.heartbeat_at < silent_since).values(stopped_at=now))
        return ids

    def alive(self) -> list[Worker]:
        """The workers whose row says they are alive (see ``reap_silent``)."""
        return list(self.s.scalars(select(Worker).where(Worker.stopped_at.is_(None)).order_by(Worker.started_at)))

    def stopped(self, worker_id: str, now: dt.datetime) -> None:
        self.s.execute(update(Worker).where(Worker.id == worker_id).values(stopped_at=now, heartbeat_at=now))

    def latest_heartbeat(self) -> dt.datetime | None:
        return self.s.scalar(select(func.max(Worker.heartbeat_at)).where(Worker.stopped_at.is_(None)))

    def all(self) -> list[Worker]:
        return list(self.s.scalars(select(Worker).order_by(Worker.started_at)))


_KEYS = cast(Table, ApiKey.__table__)
#: The two statements every authenticated request runs, built once: per request SQLAlchemy then
#: only finds them in its compiled cache instead of building the expression again.
_ANY_ACTIVE_KEY = select(_KEYS.c.id).where(_KEYS.c.revoked_at.is_(None)).limit(1)
_ANY_KEY = select(_KEYS.c.id).limit(1)  # revoked or not: whether keys were ever in use (app.auth)
_ACTIVE_BY_HASH = select(_KEYS.c.id, _KEYS.c.is_admin).where(_KEYS.c.key_hash == bindparam("key_hash"),
                                                            _KEYS.c.revoked_at.is_(None))


_ANY_QUEUED_RUN = select(_RUNS.c.id).where(_RUNS.c.status == "queued").limit(1)


def any_queued_run(conn: Connection) -> bool:
    """Whether some run is queued: the claim's first look, a read on a bare connection
    (``Database.read_connection``), so that a worker finding nothing takes no write lock."""
    return conn.execute(_ANY_QUEUED_RUN).first() is not None


_RUN_LEASE = select(_RUNS.c.cancel_requested).where(
    _RUNS.c.id == bindparam("run_id"), _RUNS.c.lease_token == bindparam("token"), _RUNS.c.status == "running")


def run_lease_state(conn: Connection, run_id: str, token: str) -> bool | None:
    """``extend_lease``'s answer without the write: the cancel flag while ``token`` holds the
    run's lease, None once it does not."""
    row = conn.execute(_RUN_LEASE, {"run_id": run_id, "token": token}).first()
    return None if row is None else bool(row[0])


class KeyLookupRepository:
    """The key lookups of authentication, on a bare connection (``Database.read_connection``):
    every request makes one, and through an ORM session (its transaction, identity map and
    events) it cost 293 us here against 115 us this way."""

    def __init__(self, conn: Connection) -> None:
        self.c = conn

    def any_active(self) -> bool:
        return self.c.execute(_ANY_ACTIVE_KEY).first() is not None

    def any_ever(self) -> bool:
        """Whether any key, revoked or not, exists (rows are revoked, never deleted)."""
        return self.c.execute(_ANY_KEY).first() is not None

    def active_by_hash(self, key_hash: str) -> tuple[str, bool] | None:
        """(id, is_admin) of the unrevoked key with this hash, or None."""
        row = self.c.execute(_ACTIVE_BY_HASH, {"key_hash": key_hash}).first()
        return None if row is None else (row[0], bool(row[1]))


class ApiKeyRepository:
    def __init__(self, session: Session) -> None:
        self.s = session

    def add(self, key: ApiKey) -> None:
        self.s.add(key)
        self.s.flush()

    def get(self, key_id: str) -> ApiKey | None:
        return self.s.get(ApiKey, key_id)

    def all(self) -> list[ApiKey]:
        return list(self.s.scalars(select(ApiKey).order_by(ApiKey.created_at, ApiKey.id)))

    def revoke(self, key_id: str, now: dt.datetime) -> None:
        """Revoke a key (revoking twice keeps the first time)."""
        self.s.execute(update(ApiKey).where(ApiKey.id == key_id, ApiKey.revoked_at.is_(None)).values(revoked_at=now))


_ALEMBIC_VERSION = table("alembic_version", column("version_num"))
_SCHEMA_REVISION = select(_ALEMBIC_VERSION.c.version_num).limit(1)


def schema_revision(conn: Connection) -> str | None:
    """The database's migration revision, read directly (Alembic's own reader logs each call);
    raises when the database has no ``alembic_version`` table (never migrated)."""
    value = conn.execute(_SCHEMA_REVISION).scalar()
    return None if value is None else str(value)
