"""The SQL of the completion webhooks (``app.webhooks``): the outbox row written by every
transaction that ends a run (or a study: ``enqueue_study_callback``), the sender's leased claim
of a due row, and the delivery log.

A layer below ``app.repositories`` and ``app.shard_repository`` (both end runs, and siblings of
one layer may not import each other), above the models.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass
from typing import Any, cast

from sqlalchemy import (
    CursorResult,
    Executable,
    Table,
    and_,
    bindparam,
    exists,
    func,
    insert,
    literal,
    or_,
    select,
    update,
)
from sqlalchemy.orm import Session

from .models import Run, Study, UTCDateTime, WebhookDelivery, WebhookOutbox

_RUNS = cast(Table, Run.__table__)
_STUDIES = cast(Table, Study.__table__)
_OUTBOX = cast(Table, WebhookOutbox.__table__)
_DELIVERIES = cast(Table, WebhookDelivery.__table__)


def _enqueue_statement() -> Executable:
    runs, out = _RUNS.c, _OUTBOX.c
    when = bindparam("now", type_=UTCDateTime())
    src = select(runs.id, literal("pending"), literal(0), when, when).where(
        runs.id == bindparam("run_id"), runs.callback_url.is_not(None),
        ~exists().where(out.run_id == bindparam("run_id")))
    return insert(_OUTBOX).from_select(["run_id", "state", "attempts", "next_attempt_at", "created_at"], src)


#: Built once: it runs in every transaction that ends a run, most of them without a callback.
_ENQUEUE = _enqueue_statement()


def _enqueue_study_statement() -> Executable:
    st, out = _STUDIES.c, _OUTBOX.c
    when = bindparam("now", type_=UTCDateTime())
    src = select(st.id, literal("pending"), literal(0), when, when).where(
        st.id == bindparam("study_id"), st.callback_url.is_not(None),
        ~exists().where(out.study_id == bindparam("study_id")))
    return insert(_OUTBOX).from_select(["study_id", "state", "attempts", "next_attempt_at", "created_at"], src)


_ENQUEUE_STUDY = _enqueue_study_statement()


def enqueue_study_callback(s: Session, study_id: str, now: dt.datetime) -> None:
    """``enqueue_callback`` for a study, called by the transaction that ends its last point."""
    s.execute(_ENQUEUE_STUDY, {"study_id": study_id, "now": now})


def enqueue_callback(s: Session, run_id: str, now: dt.datetime) -> None:
    """Record, in the caller's transaction (the one that ends the run), that the run's webhook is
    to be delivered - if it has a ``callback_url``.  One INSERT ... SELECT, a no-op for a run
    without one; the outbox's unique run id and the NOT EXISTS make a second call harmless."""
    s.execute(_ENQUEUE, {"run_id": run_id, "now": now})


@dataclass(frozen=True)
class DeliveryClaim:
    """A claimed delivery: the outbox row, its lease, and what the webhook's body says."""

    outbox_id: int
    token: str
    attempt: int
    run_id: str | None
    url: str
    status: str
    finished_at: dt.datetime | None
    labels: dict[str, Any]
    #: Set (and ``run_id`` None) for a study's webhook.
    study_id: str | None = None


class WebhookRepository:
    def __init__(self, session: Session) -> None:
        self.s = session

    def claim(self, token: str, now: dt.datetime, lease_expires_at: dt.datetime) -> DeliveryClaim | None:
        """Take the longest-due pending delivery whose lease (if any) has run out: the SELECT skips
        rows another sender has locked (PostgreSQL), the UPDATE is conditional on the row being
        unleased still, so two senders never both win one."""
        out = _OUTBOX.c
        free = or_(out.lease_expires_at.is_(None), out.lease_expires_at < now)
        due = and_(out.state == "pending", out.next_attempt_at <= now, free)
        row_id = self.s.execute(select(out.id).where(due).order_by(out.next_attempt_at, out.id).limit(1)
                                .with_for_update(skip_locked=True)).scalar()
        if row_id is None:
            return None
        res = self.s.execute(update(_OUTBOX).where(out.id == row_id, due).values(
            lease_token=token, lease_expires_at=lease_expires_at, attempts=out.attempts + 1))
        if cast(CursorResult[Any], res).rowcount != 1:
            return None
        runs, st = _RUNS.c, _STUDIES.c
        r = self.s.execute(select(out.attempts, out.run_id, out.study_id,
                                  func.coalesce(runs.callback_url, st.callback_url).label("url"),
                                  func.coalesce(runs.status, st.status).label("status"),
                                  func.coalesce(runs.finished_at, st.finished_at).label("finished_at"),
                                  runs.labels.label("run_labels"), st.labels.label("study_labels"))
                           .select_from(_OUTBOX).outerjoin(_RUNS, runs.id == out.run_id)
                           .outerjoin(_STUDIES, st.id == out.study_id).where(out.id == row_id)).one()
        return DeliveryClaim(outbox_id=row_id, token=token, attempt=r.attempts, run_id=r.run_id, url=r.url,
                             status=r.status, finished_at=r.finished_at,
                             labels=(r.run_labels if r.run_id is not None else r.study_labels) or {},
                             study_id=r.study_id)

    def record(self, claim: DeliveryClaim, now: dt.datetime, *, status_code: int | None, error: str | None,
               duration_ms: float, state: str, next_attempt_at: dt.datetime | None) -> bool:
        """Log the attempt and move the outbox row on (``state`` delivered / failed, or pending
        again at ``next_attempt_at``), conditional on the claim's lease: a sender whose lease ran
        out (and whose row another sender took) records its attempt but moves nothing."""
        self.s.execute(insert(_DELIVERIES).values(run_id=claim.run_id, study_id=claim.study_id,
                                                  attempt=claim.attempt, attempted_at=now,
                                                  status_code=status_code, error=error, duration_ms=duration_ms))
        out = _OUTBOX.c
        values: dict[str, Any] = {"state": state, "lease_token": None, "lease_expires_at": None}
        if next_attempt_at is not None:
            values["next_attempt_at"] = next_attempt_at
        if state != "pending":
            values["finished_at"] = now
        res = self.s.execute(update(_OUTBOX).where(out.id == claim.outbox_id, out.lease_token == claim.token)
                             .values(**values))
        return cast(CursorResult[Any], res).rowcount == 1

    def outbox(self, run_id: str) -> WebhookOutbox | None:
        return self.s.scalars(select(WebhookOutbox).where(WebhookOutbox.run_id == run_id)).first()

    def deliveries(self, run_id: str) -> list[WebhookDelivery]:
        return list(self.s.scalars(select(WebhookDelivery).where(WebhookDelivery.run_id == run_id)
                                   .order_by(WebhookDelivery.id)))

    def study_outbox(self, study_id: str) -> WebhookOutbox | None:
        return self.s.scalars(select(WebhookOutbox).where(WebhookOutbox.study_id == study_id)).first()

    def study_deliveries(self, study_id: str) -> list[WebhookDelivery]:
        return list(self.s.scalars(select(WebhookDelivery).where(WebhookDelivery.study_id == study_id)
                                   .order_by(WebhookDelivery.id)))
