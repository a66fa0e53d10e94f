"""All SQL of parameter studies (``studies``, and the study columns of ``runs``): like the other
repositories it takes a Session owned by the caller and never commits.

A study's points are runs (``runs.study_id``, ``runs.point_index``): they are claimed, leased,
reaped, cancelled and published by the run queue's own statements.  What is a study's own is
``point_ended``, which every statement giving a run its terminal status calls in its transaction
(``RunRepository.finish``, ``cancel_queued``, ``reap_one``, ``ShardRepository.finish_run``): it
counts the study's points, and when the last one has ended it gives the study its terminal status
and writes the study's webhook intent - in that same transaction, so a crash can neither lose
the study's end nor deliver its webhook twice.

A layer below ``app.repositories`` and ``app.shard_repository`` (they call ``point_ended``) and
above ``app.webhook_repository``; so the label filter is written here rather than borrowed from
``repositories.labelled``.

Locking: ``point_ended`` locks the study row (``FOR UPDATE`` on PostgreSQL; SQLite's write lock
serialises anyway) *after* the run's own UPDATE, and counts the points after taking it.  Under
READ COMMITTED two transactions ending the last two points thus cannot both see the other's point
still running: the second to get the lock counts after the first has committed.  Every
transaction takes run locks before the study lock (a study cancel locks its point runs first,
``lock_points``), so there is no lock cycle.
"""

from __future__ import annotations

import datetime as dt
from collections import Counter
from dataclasses import dataclass
from typing import Any, cast

from sqlalchemy import (
    ColumnElement,
    CursorResult,
    Result,
    Table,
    and_,
    bindparam,
    exists,
    func,
    insert,
    or_,
    select,
    update,
)
from sqlalchemy.orm import Session

from .models import STUDY_TERMINAL_STATUSES, Case, Label, Run, Study
from .study_rules import finished_points, study_outcome
from .webhook_repository import enqueue_study_callback

_RUNS = cast(Table, Run.__table__)
_STUDIES = cast(Table, Study.__table__)
_LABELS = cast(Table, Label.__table__)

#: Built once: it runs in every transaction that ends a run, most of them not a study's point.
_STUDY_OF_RUN = select(_RUNS.c.study_id).where(_RUNS.c.id == bindparam("run_id"))


def _rowcount(result: Result[Any]) -> int:
    return cast(CursorResult[Any], result).rowcount


def _counts(s: Session, study_id: str) -> Counter[str]:
    rows = s.execute(select(_RUNS.c.status, func.count()).where(_RUNS.c.study_id == study_id)
                     .group_by(_RUNS.c.status))
    return Counter({str(status): int(n) for status, n in rows})


def point_ended(s: Session, run_id: str, now: dt.datetime) -> None:
    """The study's side of a run reaching a terminal status, in that run's transaction: a no-op
    (one primary-key read) for a run that is no study's point; otherwise the study's finished
    count, and, when this was its last point, its terminal status and webhook intent."""
    study_id = s.execute(_STUDY_OF_RUN, {"run_id": run_id}).scalar()
    if study_id is not None:
        settle(s, study_id, now)


def settle(s: Session, study_id: str, now: dt.datetime) -> None:
    """Count the study's ended points (study row locked) and end the study if none is left."""
    st = _STUDIES.c
    row = s.execute(select(st.points, st.cancel_requested, st.status).where(st.id == study_id)
                    .with_for_update()).one()
    if row.status in STUDY_TERMINAL_STATUSES:
        return
    counts = _counts(s, study_id)
    outcome = study_outcome(counts, row.points, cancel_requested=bool(row.cancel_requested))
    values: dict[str, Any] = {"finished_points": finished_points(counts), "status": outcome or "running"}
    if outcome is not None:
        values["finished_at"] = now
    res = s.execute(update(_STUDIES).where(st.id == study_id, st.status.not_in(STUDY_TERMINAL_STATUSES))
                    .values(**values))
    if outcome is not None and _rowcount(res) == 1:
        enqueue_study_callback(s, study_id, now)  # once: the study ends exactly once


@dataclass(frozen=True)
class PointRow:
    id: str
    point_index: int
    case_id: str
    status: str
    error: dict[str, Any] | None
    requirements: list[Any] | None


def _owned(only_owner: str | None) -> list[ColumnElement[bool]]:
    return [] if only_owner is None else [Study.owner_id == only_owner]


class StudyRepository:
    def __init__(self, session: Session) -> None:
        self.s = session

    def insert(self, study: dict[str, Any], cases: list[dict[str, Any]], runs: list[dict[str, Any]]) -> None:
        """A new study with its points' case versions and runs, from column values (Core
        INSERTs, one statement per table); a duplicate Idempotency-Key raises IntegrityError."""
        conn = self.s.connection()
        conn.execute(insert(_STUDIES).values(**study))
        if cases:
            conn.execute(insert(cast(Table, Case.__table__)), cases)
        if runs:
            conn.execute(insert(_RUNS), runs)

    def get(self, study_id: str, only_owner: str | None = None) -> Study | None:
        """The study, if it exists and is visible (``only_owner``: a non-admin key's id, or None)."""
        return self.s.scalars(select(Study).where(Study.id == study_id, *_owned(only_owner))).first()

    def by_idempotency_key(self, scope: str, key: str) -> Study | None:
        return self.s.scalars(select(Study).where(Study.idempotency_scope == scope,
                                                  Study.idempotency_key == key)).first()

    def page(self, limit: int, after: tuple[dt.datetime, str] | None, descending: bool,
             only_owner: str | None = None, labels: tuple[tuple[str, str], ...] = (),
             status: str | None = None, case_id: str | None = None) -> list[Study]:
        conds = _owned(only_owner)
        lb = _LABELS.c
        conds += [exists().where(lb.subject == "study", lb.key == k, lb.value == v, lb.subject_id == Study.id)
                  for k, v in labels]
        if status is not None:
            conds.append(Study.status == status)
        if case_id is not None:
            conds.append(Study.case_id == case_id)
        if after is not None:
            t, last = after
            if descending:
                conds.append(or_(Study.created_at < t, and_(Study.created_at == t, Study.id < last)))
            else:
                conds.append(or_(Study.created_at > t, and_(Study.created_at == t, Study.id > last)))
        order = (Study.created_at.desc(), Study.id.desc()) if descending else (Study.created_at, Study.id)
        return list(self.s.scalars(select(Study).where(*conds).order_by(*order).limit(limit)))

    def insert_runs(self, runs: list[dict[str, Any]]) -> None:
        """More point runs of the same columns (the points that failed at once)."""
        self.s.connection().execute(insert(_RUNS), runs)

    def point_rows(self, study_id: str) -> list[PointRow]:
        """The study's points for its status document, in point order: their run's state and only
        the ``requirements`` member of its result (a JSON path read by the database: a point's
        whole result is not decoded for a status request)."""
        q = select(Run.id, Run.point_index, Run.case_id, Run.status, Run.error,
                   Run.result["requirements"].label("requirements")).where(Run.study_id == study_id) \
            .order_by(Run.point_index)
        return [PointRow(r.id, int(r.point_index), r.case_id, r.status, r.error, r.requirements)
                for r in self.s.execute(q)]

    def points(self, study_id: str) -> list[Run]:
        """The study's point runs, in point order."""
        return list(self.s.scalars(select(Run).where(Run.study_id == study_id).order_by(Run.point_index)))

    def counts(self, study_id: str) -> Counter[str]:
        """The study's point runs per status."""
        return _counts(self.s, study_id)

    def counts_many(self, study_ids: list[str]) -> dict[str, Counter[str]]:
        out: dict[str, Counter[str]] = {i: Counter() for i in study_ids}
        if study_ids:
            rows = self.s.execute(select(Run.study_id, Run.status, func.count())
                                  .where(Run.study_id.in_(study_ids)).group_by(Run.study_id, Run.status))
            for sid, status, n in rows:
                out[str(sid)][str(status)] = int(n)
        return out

    def lock_points(self, study_id: str) -> list[tuple[str, str]]:
        """Lock the study's point runs (in id order, before the study row: module doc) and return
        (run id, status) of those not yet ended."""
        rows = self.s.execute(select(Run.id, Run.status).where(Run.study_id == study_id)
                              .order_by(Run.id).with_for_update())
        return [(r.id, r.status) for r in rows if r.status in ("queued", "running")]

    def request_cancel(self, study_id: str) -> bool:
        """Mark the study's cancel as requested; False if it had already ended."""
        res = self.s.execute(update(Study).where(Study.id == study_id,
                                                 Study.status.not_in(STUDY_TERMINAL_STATUSES))
                             .values(cancel_requested=True))
        return _rowcount(res) == 1
