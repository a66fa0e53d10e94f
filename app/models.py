"""ORM models (SQLAlchemy 2.x typed mappings).  The queue lives in ``runs``: a claim sets
``lease_token``/``lease_expires_at`` and increments ``attempts``; every claim also writes a row in
``run_executions`` so "each run executed exactly once" can be checked after the fact."""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    MetaData,
    String,
    Text,
    TypeDecorator,
    UniqueConstraint,
)
from sqlalchemy.engine import Dialect
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

#: Constraint names are fixed so migrations and the ORM metadata agree on every backend.
NAMING = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}

RUN_STATUSES = ("queued", "running", "succeeded", "failed", "cancelled")
TERMINAL_STATUSES = ("succeeded", "failed", "cancelled")
STUDY_STATUSES = ("queued", "running", "succeeded", "failed", "partial", "cancelled")
STUDY_TERMINAL_STATUSES = ("succeeded", "failed", "partial", "cancelled")


class UTCDateTime(TypeDecorator[dt.datetime]):
    """Timezone-aware UTC datetimes on every backend (SQLite stores no offset and returns naive)."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: dt.datetime | None, dialect: Dialect) -> dt.datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError("naive datetime given to a UTC column")
        return value.astimezone(dt.UTC)

    def process_result_value(self, value: dt.datetime | None, dialect: Dialect) -> dt.datetime | None:
        if value is None:
            return None
        return value.replace(tzinfo=dt.UTC) if value.tzinfo is None else value.astimezone(dt.UTC)


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING)
    type_annotation_map = {dt.datetime: UTCDateTime, dict[str, Any]: JSON}


class ApiKey(Base):
    """A bearer API key.  Only a SHA-256 hash of the key is stored: keys are 256-bit random, so the
    hash cannot be inverted by guessing and a fast hash keeps each request's lookup cheap."""

    __tablename__ = "api_keys"

    id: Mapped[str] = mapped_column(String(36), primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    key_hash: Mapped[str] = mapped_column(String(64), unique=True)
    is_admin: Mapped[bool] = mapped_column(Boolean, default=False)
    created_at: Mapped[dt.datetime]
    revoked_at: Mapped[dt.datetime | None]


class Case(Base):
    """A stored, immutable separation case (the validated SeparationCase as JSON)."""

    __tablename__ = "cases"

    id: Mapped[str] = mapped_column(String(36), primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    parent_id: Mapped[str | None] = mapped_column(ForeignKey("cases.id"), index=True)
    content_hash: Mapped[str] = mapped_column(String(64), index=True)
    body: Mapped[dict[str, Any]]
    created_at: Mapped[dt.datetime]
    #: The API key that stored the case; NULL when it was stored while authentication was off.
    owner_id: Mapped[str | None] = mapped_column(ForeignKey("api_keys.id"), index=True)
    #: The Idempotency-Key of the POST that stored it, unique per owner as for runs.
    idempotency_key: Mapped[str | None] = mapped_column(String(200))
    request_hash: Mapped[str | None] = mapped_column(String(64))
    idempotency_scope: Mapped[str] = mapped_column(String(36), default="", server_default="")
    #: The case's labels ({key: value}), returned as they were given; filtering reads ``labels``.
    labels: Mapped[dict[str, Any] | None] = mapped_column(JSON)

    __table_args__ = (
        Index("ix_cases_created_at_id", "created_at", "id"),
        UniqueConstraint("idempotency_scope", "idempotency_key"),
    )


class Run(Base):
    """One analysis of one case, and its place in the job queue."""

    __tablename__ = "runs"

    id: Mapped[str] = mapped_column(String(36), primary_key=True)
    case_id: Mapped[str] = mapped_column(ForeignKey("cases.id"), index=True)
    method: Mapped[str] = mapped_column(String(16))
    analysis: Mapped[dict[str, Any]]
    status: Mapped[str] = mapped_column(String(16))
    progress: Mapped[float] = mapped_column(Float, default=0.0)
    cancel_requested: Mapped[bool] = mapped_column(Boolean, default=False)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    lease_token: Mapped[str | None] = mapped_column(String(64))
    lease_expires_at: Mapped[dt.datetime | None]
    worker_id: Mapped[str | None] = mapped_column(String(100))
    created_at: Mapped[dt.datetime]
    started_at: Mapped[dt.datetime | None]
    finished_at: Mapped[dt.datetime | None]
    error: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    result: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    idempotency_key: Mapped[str | None] = mapped_column(String(200))
    request_hash: Mapped[str | None] = mapped_column(String(64))
    # Denormalised from ``result`` so list filters and sorts are plain indexed SQL.
    max_body_rate_deg_s: Mapped[float | None] = mapped_column(Float)
    relative_velocity_m_s: Mapped[float | None] = mapped_column(Float)
    relative_distance_m: Mapped[float | None] = mapped_column(Float)
    gap_m: Mapped[float | None] = mapped_column(Float)
    #: The API key that submitted the run; NULL when it was submitted while authentication was off.
    owner_id: Mapped[str | None] = mapped_column(ForeignKey("api_keys.id"), index=True)
    #: The owner id, or '' for keyless runs: the Idempotency-Key is unique per owner, and a NULL
    #: here would make every keyless row distinct in the UNIQUE constraint (on both backends).
    idempotency_scope: Mapped[str] = mapped_column(String(36), default="", server_default="")
    #: The run's labels ({key: value}), returned as they were given; filtering reads ``labels``.
    labels: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    #: Where the completion webhook is POSTed when the run ends (``webhook_outbox``); NULL: none.
    callback_url: Mapped[str | None] = mapped_column(String(2000))
    #: The study this run is a point of (``studies``), and which point; NULL for a single run.
    study_id: Mapped[str | None] = mapped_column(ForeignKey("studies.id"), index=True)
    point_index: Mapped[int | None] = mapped_column(Integer)
    #: The claim order's first key (``app.queue.rules.queue_rank``): 0 for a single run, the point
    #: index for a study's point, so a single run or another study never waits for a whole study.
    queue_rank: Mapped[int] = mapped_column(Integer, default=0, server_default="0")

    __table_args__ = (
        Index("ix_runs_status_created_at", "status", "created_at"),
        Index("ix_runs_created_at_id", "created_at", "id"),
        Index("ix_runs_status_queue_rank_created_at_id", "status", "queue_rank", "created_at", "id"),
        UniqueConstraint("idempotency_scope", "idempotency_key"),
    )


class Study(Base):
    """A parameter study of one case (issue 16 item 2): its spec (``sepengine.study.StudySpec``)
    and its points, each a run of a child case version (``runs.study_id``, ``runs.point_index``).
    ``status`` is ``queued`` until its first point ends, then ``running``, and it takes its
    terminal status (``app.study_rules.study_outcome``) in the transaction that ends its last point
    (``study_repository.point_ended``), which also writes its webhook's intent."""

    __tablename__ = "studies"

    id: Mapped[str] = mapped_column(String(36), primary_key=True)
    case_id: Mapped[str] = mapped_column(ForeignKey("cases.id"), index=True)
    name: Mapped[str] = mapped_column(String(200))
    spec: Mapped[dict[str, Any]]
    #: The design points as computed at creation, ``[[x_0, ..., x_k-1], ...]`` in the variables'
    #: order and units (kept, not recomputed: another scipy could scramble differently).
    design: Mapped[list[list[float]]] = mapped_column(JSON)
    status: Mapped[str] = mapped_column(String(16))
    points: Mapped[int] = mapped_column(Integer)
    #: Points whose run has a terminal status (progress = finished_points / points).
    finished_points: Mapped[int] = mapped_column(Integer, default=0)
    cancel_requested: Mapped[bool] = mapped_column(Boolean, default=False)
    created_at: Mapped[dt.datetime]
    finished_at: Mapped[dt.datetime | None]
    owner_id: Mapped[str | None] = mapped_column(ForeignKey("api_keys.id"), index=True)
    idempotency_key: Mapped[str | None] = mapped_column(String(200))
    request_hash: Mapped[str | None] = mapped_column(String(64))
    idempotency_scope: Mapped[str] = mapped_column(String(36), default="", server_default="")
    labels: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    callback_url: Mapped[str | None] = mapped_column(String(2000))

    __table_args__ = (
        Index("ix_studies_created_at_id", "created_at", "id"),
        UniqueConstraint("idempotency_scope", "idempotency_key"),
    )


class RunTimeseries(Base):
    """The bulky time history of a succeeded run, kept out of ``runs`` so listing stays cheap."""

    __tablename__ = "run_timeseries"

    run_id: Mapped[str] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), primary_key=True)
    columns: Mapped[dict[str, Any]]


class RunExecution(Base):
    """One claim of a run by a worker: the audit log of who executed what, and how it ended."""

    __tablename__ = "run_executions"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    run_id: Mapped[str] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), index=True)
    attempt: Mapped[int] = mapped_column(Integer)
    token: Mapped[str] = mapped_column(String(64), unique=True)
    worker_id: Mapped[str] = mapped_column(String(100))
    claimed_at: Mapped[dt.datetime]
    finished_at: Mapped[dt.datetime | None]
    # succeeded | failed | cancelled | released | lost | stale (a result refused: token no longer current)
    # | sharded (the claim planned a Monte Carlo run and split it into shards)
    outcome: Mapped[str | None] = mapped_column(String(16))
    detail: Mapped[str | None] = mapped_column(Text)
    #: The Monte Carlo shard this claim executed (its ``mc_shards.index``); NULL for a claim of the run.
    shard: Mapped[int | None] = mapped_column(Integer)


class Worker(Base):
    """A worker process's liveness record (read by /readyz)."""

    __tablename__ = "workers"

    id: Mapped[str] = mapped_column(String(100), primary_key=True)
    hostname: Mapped[str] = mapped_column(String(255))
    pid: Mapped[int] = mapped_column(Integer)
    started_at: Mapped[dt.datetime]
    heartbeat_at: Mapped[dt.datetime] = mapped_column(index=True)
    stopped_at: Mapped[dt.datetime | None]


class McPlan(Base):
    """The planning of a sharded Monte Carlo run, written once when a worker splits the run: the
    result's FOSM part (computed once, not per shard) and what rebuilds the sampling plan."""

    __tablename__ = "mc_plans"

    run_id: Mapped[str] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), primary_key=True)
    seed: Mapped[int] = mapped_column(BigInteger)
    block_size: Mapped[int] = mapped_column(Integer)
    shards: Mapped[int] = mapped_column(Integer)
    #: Histogram edges fixed before sampling (``statistics.array_to_json``: exact bytes).
    edges: Mapped[dict[str, Any]]
    #: ``statistics.MonteCarloSetup.head``: the result without its sampling part.
    head: Mapped[dict[str, Any]]
    fosm_ok: Mapped[bool] = mapped_column(Boolean)
    created_at: Mapped[dt.datetime]


class McShard(Base):
    """Blocks [block_start, block_stop) of a sharded Monte Carlo run: a queue item with the same
    lease/token discipline as ``runs``, holding its reduction (``partial``) once it succeeded."""

    __tablename__ = "mc_shards"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    run_id: Mapped[str] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), index=True)
    index: Mapped[int] = mapped_column(Integer)
    block_start: Mapped[int] = mapped_column(Integer)
    block_stop: Mapped[int] = mapped_column(Integer)
    # queued | running | succeeded | failed | cancelled
    status: Mapped[str] = mapped_column(String(16))
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    lease_token: Mapped[str | None] = mapped_column(String(64))
    lease_expires_at: Mapped[dt.datetime | None]
    worker_id: Mapped[str | None] = mapped_column(String(100))
    started_at: Mapped[dt.datetime | None]
    finished_at: Mapped[dt.datetime | None]
    #: ``statistics.partial_to_json`` of the shard's blocks (succeeded shards only).
    partial: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    error: Mapped[dict[str, Any] | None] = mapped_column(JSON)

    __table_args__ = (
        UniqueConstraint("run_id", "index", name="uq_mc_shards_run_id_index"),
        Index("ix_mc_shards_status_run_id", "status", "run_id"),
    )


class Label(Base):
    """One label of a case, a run or a study (``subject``: case | run | study): the
    indexed copy of the ``labels`` column that list filters read.  A JSON column alone would be
    filtered with ``json_extract`` (SQLite) or ``->>`` (PostgreSQL) on every row of the list,
    without an index on either (PostgreSQL's ``json``, unlike ``jsonb``, has no GIN index); a
    row per label gives both backends one B-tree index, ``(subject, key, value, subject_id)``,
    so ``label=k:v`` is an index lookup per label.  Labels never change after creation, so the
    two copies are written once, in the creating transaction.  No foreign key: the subject is
    one of several tables (cases and runs are never deleted)."""

    __tablename__ = "labels"

    subject: Mapped[str] = mapped_column(String(16), primary_key=True)
    subject_id: Mapped[str] = mapped_column(String(36), primary_key=True)
    key: Mapped[str] = mapped_column(String(63), primary_key=True)
    value: Mapped[str] = mapped_column(String(200))

    __table_args__ = (Index("ix_labels_subject_key_value", "subject", "key", "value", "subject_id"),)


class WebhookOutbox(Base):
    """The intent to deliver a run's (or a study's) completion webhook, written in the transaction
    that ends the run or study (so a crash can neither lose it nor, with the unique subject id,
    write it twice) and claimed by a worker's sender thread under a lease, like a job
    (``app.webhooks``).  Exactly one of ``run_id`` and ``study_id`` is set."""

    __tablename__ = "webhook_outbox"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    run_id: Mapped[str | None] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), unique=True)
    study_id: Mapped[str | None] = mapped_column(ForeignKey("studies.id", ondelete="CASCADE"), unique=True)
    # pending | delivered | failed (out of attempts)
    state: Mapped[str] = mapped_column(String(16))
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    next_attempt_at: Mapped[dt.datetime]
    lease_token: Mapped[str | None] = mapped_column(String(64))
    lease_expires_at: Mapped[dt.datetime | None]
    created_at: Mapped[dt.datetime]
    finished_at: Mapped[dt.datetime | None]

    __table_args__ = (Index("ix_webhook_outbox_state_next_attempt_at", "state", "next_attempt_at"),)


class WebhookDelivery(Base):
    """One delivery attempt of a completion webhook: what the receiver answered, or why not."""

    __tablename__ = "webhook_deliveries"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    run_id: Mapped[str | None] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), index=True)
    study_id: Mapped[str | None] = mapped_column(ForeignKey("studies.id", ondelete="CASCADE"), index=True)
    attempt: Mapped[int] = mapped_column(Integer)
    attempted_at: Mapped[dt.datetime]
    #: The HTTP status the receiver answered; NULL when no answer came (``error`` says why).
    status_code: Mapped[int | None] = mapped_column(Integer)
    error: Mapped[str | None] = mapped_column(Text)
    duration_ms: Mapped[float] = mapped_column(Float)
