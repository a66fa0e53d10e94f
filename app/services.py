"""The service layer: every rule of the API and of the queue, one transaction per call.

Routers call these with plain values and get API schemas back; workers call ``QueueService`` with
run ids and tokens.  Nothing here holds a transaction open while the engine computes.
"""

from __future__ import annotations

import base64
import copy
import dataclasses
import datetime as dt
import hashlib
import json
import math
import secrets
import uuid
from collections.abc import Sequence
from typing import Any

from pydantic import ValidationError
from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from sepengine.case import SeparationCase

from . import limits
from .auth import LOCAL, Viewer
from .db import Database, current_revision, head_revision
from .models import Case, Run
from .problems import (
    Conflict,
    FieldError,
    IdempotencyMismatch,
    InvalidRequest,
    NotFound,
    from_validation_error,
)
from .repositories import (
    RUN_SORT_COLUMNS,
    CaseRepository,
    Claim,
    ReapReport,
    RunFilter,
    RunRepository,
    WorkerRepository,
    any_queued_run,
    run_lease_state,
)
from .schemas import (
    CaseOut,
    CasePage,
    CaseSummary,
    CompareRun,
    Comparison,
    MetricComparison,
    ParameterDifference,
    Readiness,
    RunCreate,
    RunOut,
    RunPage,
    RunSummary,
)
from .settings import Settings
from .shard_repository import ShardRepository
from .warmup import compile_status

MAX_PAGE = 100
MAX_COMPARE = 20


def utcnow() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


def canonical_json(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


def _request_json(req: RunCreate, case_json: str) -> str:
    """``canonical_json(req.model_dump(mode="json"))`` with the case's canonical JSON given rather
    than computed again: a canonical object is its members' canonical JSON in sorted key order."""
    members = {k: canonical_json(v) for k, v in req.model_dump(mode="json", exclude={"case"}).items()}
    members["case"] = case_json
    return "{" + ",".join(f"{json.dumps(k)}:{members[k]}" for k in sorted(members)) + "}"


def sha256(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def new_id() -> str:
    return str(uuid.uuid4())


# -- cursors ---------------------------------------------------------------------------------------
def encode_cursor(sort: str, value: Any, last_id: str) -> str:
    if isinstance(value, dt.datetime):
        value = value.isoformat()
    raw = json.dumps([sort, value, last_id], separators=(",", ":")).encode()
    return base64.urlsafe_b64encode(raw).decode().rstrip("=")


def decode_cursor(cursor: str, sort: str) -> tuple[Any, str]:
    """The (sort value, id) a page continues after; 422 when the cursor is not one of ours."""
    try:
        raw = base64.urlsafe_b64decode(cursor + "=" * (-len(cursor) % 4))
        key, value, last_id = json.loads(raw)
        if key != sort or not isinstance(last_id, str):
            raise ValueError("cursor was issued for another sort order")
        if sort.lstrip("-") == "created_at":
            value = dt.datetime.fromisoformat(value)
        elif not isinstance(value, (int, float)):
            raise ValueError("bad cursor value")
        return value, last_id
    except (ValueError, TypeError, json.JSONDecodeError) as e:
        raise InvalidRequest("cursor: not a cursor returned by this list with this sort order",
                             errors=[FieldError(field="cursor", reason=str(e) or "malformed cursor")]) from e


# -- cases -----------------------------------------------------------------------------------------
class CaseService:
    """Cases as seen by one viewer (``as_viewer``): a key reads only the cases it stored, and
    another key's case is "not found" rather than forbidden, so ids reveal nothing."""

    def __init__(self, db: Database, viewer: Viewer = LOCAL) -> None:
        self.db = db
        self.viewer = viewer

    def as_viewer(self, viewer: Viewer) -> CaseService:
        bound = copy.copy(self)
        bound.viewer = viewer
        return bound

    def create(self, case: SeparationCase, parent_id: str | None = None) -> CaseOut:
        with self.db.write() as s:
            repo = CaseRepository(s)
            if parent_id is not None and repo.get(parent_id, self.viewer.only_owner) is None:
                raise InvalidRequest(f"parent_id: no case {parent_id}",
                                     errors=[FieldError(field="parent_id", reason="no case with this id")])
            row = _new_case(case, parent_id, self.viewer.key_id)
            repo.add(row)
            return _case_out(row)

    def get(self, case_id: str) -> CaseOut:
        with self.db.read() as s:
            row = CaseRepository(s).get(case_id, self.viewer.only_owner)
            if row is None:
                raise NotFound(f"no case {case_id}")
            return _case_out(row)

    def list(self, limit: int, cursor: str | None) -> CasePage:
        after = decode_cursor(cursor, "created_at") if cursor else None
        with self.db.read() as s:
            rows = CaseRepository(s).page(limit + 1, after, self.viewer.only_owner)
            more = len(rows) > limit
            rows = rows[:limit]
            nxt = encode_cursor("created_at", rows[-1].created_at, rows[-1].id) if more and rows else None
            return CasePage(items=[CaseSummary.model_validate(r) for r in rows], next_cursor=nxt)


def _new_case(case: SeparationCase, parent_id: str | None, owner_id: str | None) -> Case:
    body = case.model_dump(mode="json")
    return Case(id=new_id(), name=case.name, parent_id=parent_id, content_hash=sha256(canonical_json(body)),
                body=body, created_at=utcnow(), owner_id=owner_id)


def _case_out(row: Case) -> CaseOut:
    return CaseOut(id=row.id, name=row.name, parent_id=row.parent_id, content_hash=row.content_hash,
                   created_at=row.created_at, case=SeparationCase.model_validate(row.body))


# -- runs ------------------------------------------------------------------------------------------
class RunService:
    """Runs as seen by one viewer (``as_viewer``), with the same not-found rule as ``CaseService``;
    the Idempotency-Key is scoped to the viewer's key, so two clients cannot collide on one."""

    def __init__(self, db: Database, settings: Settings, viewer: Viewer = LOCAL) -> None:
        self.db = db
        self.settings = settings
        self.viewer = viewer

    def as_viewer(self, viewer: Viewer) -> RunService:
        bound = copy.copy(self)
        bound.viewer = viewer
        return bound

    def submit(self, req: RunCreate, idempotency_key: str | None = None) -> tuple[RunOut, bool]:
        """Queue a run; returns it and whether it was created (False: an idempotent replay)."""
        if req.case_id is not None:
            request_hash = sha256(canonical_json(req.model_dump(mode="json")))
            try:
                return self._submit_stored(req, idempotency_key, request_hash)
            except IntegrityError:
                # Lost a race with a concurrent request carrying the same key: that one created the run.
                if idempotency_key is None:
                    raise
                return self._submit_stored(req, idempotency_key, request_hash)
        assert req.case is not None
        limits.check_run(req.case, req.analysis, self.settings, "case")
        # The case is serialised once: its canonical JSON gives both the case's content hash and,
        # spliced into the request's, the request hash (``_request_json`` equals canonical_json
        # of the whole request, which is what earlier versions stored).
        body = req.case.model_dump(mode="json")
        case_json = canonical_json(body)
        request_hash = sha256(_request_json(req, case_json))
        try:
            return self._submit_inline(req, idempotency_key, request_hash, body, sha256(case_json)), True
        except IntegrityError:
            # The run's INSERT found this Idempotency-Key taken (an earlier or concurrent request
            # made that run, and it is committed): the transaction is gone, so look the run up in
            # a new one.  The common case - a fresh key - thus costs no lookup at all.
            if idempotency_key is None:
                raise
            with self.db.read() as s:
                existing = RunRepository(s).by_idempotency_key(self.viewer.key_id or "", idempotency_key)
                if existing is None:
                    raise
                return self._replay(existing, request_hash), False

    @staticmethod
    def _replay(existing: Run, request_hash: str) -> RunOut:
        if existing.request_hash != request_hash:
            raise IdempotencyMismatch("this Idempotency-Key was used for a different request body; use a new key")
        return _run_out(existing)

    def _new_run(self, req: RunCreate, case_id: str, key: str | None, request_hash: str) -> dict[str, Any]:
        """The column values of a new queued run."""
        spec = req.analysis
        if spec.method == "montecarlo" and spec.seed is None:
            # Chosen here and stored, so the run can be repeated exactly.
            spec = spec.model_copy(update={"seed": secrets.randbelow(2**63)})
        return dict(id=new_id(), case_id=case_id, method=spec.method, analysis=spec.model_dump(mode="json"),
                    status="queued", progress=0.0, cancel_requested=False, attempts=0, created_at=utcnow(),
                    idempotency_key=key, request_hash=request_hash if key else None,
                    owner_id=self.viewer.key_id, idempotency_scope=self.viewer.key_id or "")

    def _submit_inline(self, req: RunCreate, key: str | None, request_hash: str, body: dict[str, Any],
                       content_hash: str) -> RunOut:
        """One write transaction, kept short (on SQLite it holds the database's only write lock):
        everything but the case lookup and the two INSERTs is computed before it starts."""
        assert req.case is not None
        owner = self.viewer.key_id
        case_row = dict(id=new_id(), name=req.case.name, parent_id=None, content_hash=content_hash,
                        body=body, created_at=utcnow(), owner_id=owner)

        def insert(s: Session) -> dict[str, Any]:
            cases = CaseRepository(s)
            case_id = cases.id_by_hash(content_hash, owner)
            if case_id is None:
                cases.insert(case_row)
                case_id = str(case_row["id"])
            values = self._new_run(req, case_id, key, request_hash)
            RunRepository(s).insert(values)
            return values

        # Concurrent submits share a transaction on SQLite (Database.write_job): a burst takes the
        # write lock about twice instead of once per submit.
        return _run_out(Run(**self.db.write_job(insert)))

    def _submit_stored(self, req: RunCreate, key: str | None, request_hash: str) -> tuple[RunOut, bool]:
        """A run of a stored case: a replay is answered before the case is validated again."""
        assert req.case_id is not None
        with self.db.write() as s:
            runs, cases = RunRepository(s), CaseRepository(s)
            if key is not None:
                existing = runs.by_idempotency_key(self.viewer.key_id or "", key)
                if existing is not None:
                    return self._replay(existing, request_hash), False
            case = cases.get(req.case_id, self.viewer.only_owner)
            if case is None:
                raise InvalidRequest(f"case_id: no case {req.case_id}",
                                     errors=[FieldError(field="case_id", reason="no case with this id")])
            limits.check_run(_revalidated(case), req.analysis, self.settings, "case_id")
            values = self._new_run(req, case.id, key, request_hash)
            runs.insert(values)
            return _run_out(Run(**values)), True

    def get(self, run_id: str) -> RunOut:
        with self.db.read() as s:
            run = RunRepository(s).get(run_id, self.viewer.only_owner)
            if run is None:
                raise NotFound(f"no run {run_id}")
            return _run_out(run)

    def timeseries(self, run_id: str) -> dict[str, list[float]]:
        with self.db.read() as s:
            repo = RunRepository(s)
            run = repo.get(run_id, self.viewer.only_owner)
            if run is None:
                raise NotFound(f"no run {run_id}")
            if run.status != "succeeded":
                raise Conflict(f"run {run_id} is {run.status}; a time history exists only for a succeeded run")
            cols = repo.timeseries(run_id)
            if cols is None:
                raise NotFound(f"run {run_id} kept no time history "
                               "(analysis.history was false, the method keeps none, or the run did not end ok)")
            return cols

    def cancel(self, run_id: str) -> RunOut:
        with self.db.write() as s:
            repo = RunRepository(s)
            run = repo.get(run_id, self.viewer.only_owner)
            if run is None:
                raise NotFound(f"no run {run_id}")
            if not repo.cancel_queued(run_id, utcnow()) and repo.request_cancel_running(run_id):
                ShardRepository(s).cancel_split(run_id, utcnow())  # a split Monte Carlo run: its shards
            s.refresh(run)  # the UPDATEs above bypassed the loaded object
            if run.status in ("succeeded", "failed"):
                raise Conflict(f"run {run_id} already {run.status}; it cannot be cancelled")
            return _run_out(run)

    def list(self, f: RunFilter, sort: str, limit: int, cursor: str | None) -> RunPage:
        descending = sort.startswith("-")
        key = sort.lstrip("-")
        if key not in RUN_SORT_COLUMNS:
            raise InvalidRequest(f"sort: unknown sort key {key!r}", errors=[FieldError(
                field="sort", reason=f"one of {', '.join(RUN_SORT_COLUMNS)}, optionally prefixed with -")])
        after = decode_cursor(cursor, sort) if cursor else None
        with self.db.read() as s:
            f = dataclasses.replace(f, only_owner=self.viewer.only_owner)
            rows = RunRepository(s).page(f, key, descending, limit + 1, after)
            more = len(rows) > limit
            rows = rows[:limit]
            nxt = None
            if more and rows:
                nxt = encode_cursor(sort, getattr(rows[-1], key), rows[-1].id)
            return RunPage(items=[RunSummary.model_validate(r) for r in rows], next_cursor=nxt)

    def compare(self, run_ids: Sequence[str]) -> Comparison:
        if not 2 <= len(run_ids) <= MAX_COMPARE:
            raise InvalidRequest(f"run_id: give between 2 and {MAX_COMPARE} run ids",
                                 errors=[FieldError(field="run_id", reason=f"2 to {MAX_COMPARE} values")])
        with self.db.read() as s:
            runs = RunRepository(s).get_many(run_ids, self.viewer.only_owner)
            missing = [i for i in run_ids if i not in runs]
            if missing:
                raise NotFound(f"no run {', '.join(missing)}")
            ordered = [runs[i] for i in run_ids]
            cases = CaseRepository(s).get_many({r.case_id for r in ordered})
            return compare_runs(
                [CompareRun.model_validate({"id": r.id, "case_id": r.case_id, "method": r.method, "status": r.status})
                 for r in ordered],
                [r.result for r in ordered], [cases[r.case_id].body for r in ordered])


def _revalidated(case: Case) -> SeparationCase:
    """A stored case checked again by the engine's model before it is run: the rules may have
    been tightened since it was stored, and a case must pass the rules of the code that runs it."""
    try:
        return SeparationCase.model_validate(case.body)
    except ValidationError as e:
        raise from_validation_error(e, ("case",)) from e


def _run_out(run: Run) -> RunOut:
    return RunOut.model_validate(run)


# -- compare ---------------------------------------------------------------------------------------
def flatten(obj: Any, prefix: str = "") -> dict[str, Any]:
    """Leaves of nested dicts/lists keyed by dotted path.  List items are keyed by index, except
    lists of records naming themselves (a ``parameter`` or ``path`` string, as in the engine's
    sensitivity rankings and parameter tables), keyed by that name so runs line up by meaning
    rather than by rank."""
    out: dict[str, Any] = {}
    if isinstance(obj, dict):
        for k, v in obj.items():
            out.update(flatten(v, f"{prefix}{k}."))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            key: Any = i
            if isinstance(v, dict):
                field = next((f for f in ("parameter", "path") if isinstance(v.get(f), str)), None)
                if field is not None:
                    key = v[field]
                    v = {k: x for k, x in v.items() if k != field}
            out.update(flatten(v, f"{prefix}{key}."))
    else:
        out[prefix[:-1]] = obj
    return out


def _number(v: Any) -> float | None:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    return float(v) if math.isfinite(v) else None


def compare_runs(runs: list[CompareRun], results: list[dict[str, Any] | None],
                 cases: list[dict[str, Any]]) -> Comparison:
    """Every numeric result leaf side by side (differences to the first run) and the differing
    case parameters.  Paths are the union over runs, so a statistic only one run has still shows."""
    flat = [flatten(r) if r else {} for r in results]
    paths: dict[str, None] = {}
    for f in flat:
        for p, v in f.items():
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                paths.setdefault(p)
    metrics = []
    for p in paths:
        values = [_number(f.get(p)) for f in flat]
        base = values[0]
        absd = [None if base is None or v is None else v - base for v in values]
        reld = [None if a is None or base is None or base == 0.0 else a / abs(base) for a in absd]
        metrics.append(MetricComparison(path=p, values=values, abs_diff=absd, rel_diff=reld))
    flat_cases = [flatten(c) for c in cases]
    keys: dict[str, None] = {}
    for f in flat_cases:
        for p in f:
            keys.setdefault(p)
    diffs = [ParameterDifference(path=p, values=[f.get(p) for f in flat_cases])
             for p in keys if len({canonical_json(f.get(p)) for f in flat_cases}) > 1]
    return Comparison(runs=runs, metrics=metrics, case_differences=diffs)


# -- queue (worker side) ---------------------------------------------------------------------------
class LeaseLost(Exception):
    """The run's lease is no longer ours (reaped after a missed heartbeat): stop and publish nothing."""


def denormalised(result: dict[str, Any]) -> dict[str, float | None]:
    """The result columns kept on ``runs`` for filtering: a nominal run's metrics, or for FOSM and
    Monte Carlo the nominal case's values the engine reports under ``nominal``."""
    cols: dict[str, float | None] = dict.fromkeys(
        ("max_body_rate_deg_s", "relative_velocity_m_s", "relative_distance_m", "gap_m"))
    if result.get("status") != "ok":
        return cols
    m = result.get("metrics")
    if isinstance(m, dict):
        rates = [_number(v) for v in (m.get("body_rate_deg_s") or {}).values()]
        values = {k: _number(m.get(k)) for k in ("relative_velocity_m_s", "relative_distance_m", "gap_m")}
    elif isinstance(result.get("nominal"), dict):
        n = result["nominal"]
        rates = [_number(n.get("body_rate_deg_s.ongoing")), _number(n.get("body_rate_deg_s.spent"))]
        values = {k: _number(n.get(k)) for k in ("relative_velocity_m_s", "relative_distance_m", "gap_m")}
    else:
        return cols
    rates_ok = [r for r in rates if r is not None]
    cols.update(values, max_body_rate_deg_s=max(rates_ok) if rates_ok else None)
    return cols


class QueueService:
    """What workers do to the queue: claim, heartbeat, publish, release, reap."""

    def __init__(self, db: Database, settings: Settings) -> None:
        self.db = db
        self.settings = settings

    def _expiry(self, now: dt.datetime) -> dt.datetime:
        return now + dt.timedelta(seconds=self.settings.lease_seconds)

    def claim(self, worker_id: str) -> Claim | None:
        # An idle worker polls: a read tells it the queue is empty without a write transaction.
        with self.db.read_connection() as conn:
            if not any_queued_run(conn):
                return None
        now = utcnow()
        with self.db.write() as s:
            return RunRepository(s).claim(worker_id, secrets.token_hex(16), now, self._expiry(now))

    def heartbeat(self, claim: Claim, progress: float | None = None) -> bool:
        """Extend the lease; returns whether cancellation was requested; raises LeaseLost."""
        now = utcnow()
        with self.db.write() as s:
            flag = RunRepository(s).extend_lease(claim.run_id, claim.token, self._expiry(now), progress)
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

    def succeed(self, claim: Claim, result: dict[str, Any]) -> bool:
        """Publish a result; False (and nothing stored) when the lease was lost meanwhile.

        A result whose ``status`` is not ``ok`` (diverged, gimbal lock, no release...) is a
        numerical failure: the run is *failed* with the engine's reason, and the result is kept
        because its partial states explain the failure; the time history is served only for
        succeeded runs, so it is not stored."""
        timeseries = result.get("timeseries")
        stored = {k: v for k, v in result.items() if k != "timeseries"}
        numerical_ok = stored.get("status", "ok") == "ok"
        values: dict[str, Any] = {"result": stored, "progress": 1.0, **denormalised(stored)}
        if not numerical_ok:
            values["error"] = {"code": "numerical_failure",
                               "message": str(stored.get("reason") or stored.get("status"))}
        status = "succeeded" if numerical_ok else "failed"
        now = utcnow()
        with self.db.write() as s:
            repo = RunRepository(s)
            ok = repo.finish(claim.run_id, claim.token, now, status=status, values=values)
            if ok and numerical_ok and timeseries is not None:
                repo.add_timeseries(claim.run_id, timeseries)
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
        with self.db.write() as s:
            return RunRepository(s).reap(utcnow(), self.settings.max_attempts)

    def worker_beat(self, worker_id: str, hostname: str, pid: int) -> None:
        with self.db.write() as s:
            WorkerRepository(s).beat(worker_id, hostname, pid, utcnow())

    def worker_stopped(self, worker_id: str) -> None:
        with self.db.write() as s:
            WorkerRepository(s).stopped(worker_id, utcnow())


# -- health ----------------------------------------------------------------------------------------
class HealthService:
    def __init__(self, db: Database, settings: Settings) -> None:
        self.db = db
        self.settings = settings
        self._head: str | None = None

    def _code_head(self) -> str | None:
        """The migration head of the code, read once: scripts do not change under a running process."""
        if self._head is None:
            self._head = head_revision(self.settings.database_url)
        return self._head

    def readiness(self) -> Readiness:
        checks: dict[str, str] = {}
        try:
            with self.db.read() as s:
                s.execute(select(1))
                checks["database"] = "ok"
                rev, head = current_revision(s.connection()), self._code_head()
                checks["migrations"] = "ok" if rev == head else f"database at {rev}, code at {head}"
                if self.settings.ready_requires_worker:
                    last = WorkerRepository(s).latest_heartbeat()
                    age = None if last is None else (utcnow() - last).total_seconds()
                    if age is None:
                        checks["worker"] = "no worker has reported"
                    elif age > self.settings.ready_heartbeat_s:
                        checks["worker"] = f"last worker heartbeat {age:.0f} s ago"
                    else:
                        checks["worker"] = "ok"
                    if checks["worker"] != "ok":  # say so while this host's workers compile kernels
                        checks["worker"] = compile_status() or checks["worker"]
        except Exception as e:  # noqa: BLE001 - readiness reports any failure instead of raising
            checks.setdefault("database", f"unreachable: {type(e).__name__}")
        ready = all(v == "ok" for v in checks.values())
        return Readiness(status="ready" if ready else "not ready", checks=checks)

