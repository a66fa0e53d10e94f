"""The case and run services: the API's rules for cases and runs, one transaction per call.

Routers call these with plain values and get API schemas back.  The worker side of the queue is
``app.queue`` with its kinds ``app.run_queue`` and ``app.shard_service``; the helpers these
services use are ``app.ids`` (ids, hashes, canonical JSON), ``app.cursors`` and ``app.compare``.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import secrets
from collections.abc import Sequence
from typing import Any

from pydantic import ValidationError
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from sepengine.case import SeparationCase

from . import limits
from .auth import LOCAL, Viewer
from .compare import compare_runs
from .cursors import decode_cursor, encode_cursor
from .db import Database
from .ids import canonical_json, new_id, sha256, utcnow
from .models import Case, Run
from .problems import (
    Conflict,
    FieldError,
    IdempotencyMismatch,
    InvalidRequest,
    NotFound,
    from_validation_error,
)
from .queries import MAX_COMPARE, RUN_SORT_KEYS, RunFilter
from .repositories import CaseRepository, RunRepository, add_labels
from .schemas import (
    CaseOut,
    CasePage,
    CaseSummary,
    CompareRun,
    Comparison,
    RunCreate,
    RunOut,
    RunPage,
    RunSummary,
    WebhookStatus,
)
from .settings import Settings
from .shard_service import cancel_split
from .webhooks import check_callback_url, webhook_status


def _request_json(req: RunCreate, case_json: str) -> str:
    """``canonical_json(req.model_dump(mode="json"))`` with the case's canonical JSON given rather
    than computed again: a canonical object is its members' canonical JSON in sorted key order."""
    members = {k: canonical_json(v) for k, v in req.model_dump(mode="json", exclude={"case"}).items()}
    members["case"] = case_json
    return "{" + ",".join(f"{json.dumps(k)}:{members[k]}" for k in sorted(members)) + "}"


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

    def create(self, case: SeparationCase, parent_id: str | None = None,
               idempotency_key: str | None = None, labels: dict[str, str] | None = None) -> tuple[CaseOut, bool]:
        """Store a case; returns it and whether it was created (False: an idempotent replay of
        the request that made it, answered as ``RunService.submit`` answers one)."""
        body = case.model_dump(mode="json")
        labels = labels or {}
        # labels join the request hash only when given, so earlier requests' hashes stay as stored
        request_hash = sha256(canonical_json({"case": body, "parent_id": parent_id, **({"labels": labels}
                                                                                       if labels else {})}))
        try:
            return self._create(case, body, parent_id, idempotency_key, request_hash, labels)
        except IntegrityError:
            # Lost a race with a concurrent request carrying the same key: that one made the case.
            if idempotency_key is None:
                raise
            return self._create(case, body, parent_id, idempotency_key, request_hash, labels)

    def _create(self, case: SeparationCase, body: dict[str, Any], parent_id: str | None, key: str | None,
                request_hash: str, labels: dict[str, str]) -> tuple[CaseOut, bool]:
        with self.db.write() as s:
            repo = CaseRepository(s)
            if key is not None:
                existing = repo.by_idempotency_key(self.viewer.key_id or "", key)
                if existing is not None:
                    if existing.request_hash != request_hash:
                        raise IdempotencyMismatch(
                            "this Idempotency-Key was used for a different request body; use a new key")
                    return _case_out(existing), False
            if parent_id is not None and repo.get(parent_id, self.viewer.only_owner) is None:
                raise InvalidRequest(f"parent_id: no case {parent_id}",
                                     errors=[FieldError(field="parent_id", reason="no case with this id")])
            row = _new_case(case, body, parent_id, self.viewer.key_id)
            if key is not None:
                row.idempotency_key, row.request_hash = key, request_hash
            row.labels = labels or None
            repo.add(row)
            add_labels(s, "case", row.id, labels)
            return _case_out(row), True

    def get(self, case_id: str) -> CaseOut:
        with self.db.read() as s:
            row = CaseRepository(s).get(case_id, self.viewer.only_owner)
            if row is None:
                raise NotFound(f"no case {case_id}")
            return _case_out(row)

    def list(self, limit: int, cursor: str | None, labels: tuple[tuple[str, str], ...] = ()) -> CasePage:
        after = decode_cursor(cursor, "created_at") if cursor else None
        with self.db.read() as s:
            rows = CaseRepository(s).page(limit + 1, after, self.viewer.only_owner, labels)
            more = len(rows) > limit
            rows = rows[:limit]
            nxt = encode_cursor("created_at", rows[-1].created_at, rows[-1].id) if more and rows else None
            return CasePage(items=[CaseSummary.model_validate(r) for r in rows], next_cursor=nxt)


def _new_case(case: SeparationCase, body: dict[str, Any], parent_id: str | None, owner_id: str | None) -> Case:
    return Case(id=new_id(), name=case.name, parent_id=parent_id, content_hash=sha256(canonical_json(body)),
                body=body, created_at=utcnow(), owner_id=owner_id, idempotency_scope=owner_id or "")


def _case_out(row: Case) -> CaseOut:
    return CaseOut(id=row.id, name=row.name, parent_id=row.parent_id, content_hash=row.content_hash,
                   created_at=row.created_at, labels=row.labels or {}, case=SeparationCase.model_validate(row.body))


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
        if req.callback_url is not None:
            check_callback_url(req.callback_url, self.settings)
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
        verify_mc = spec.method == "design" and spec.design is not None and spec.design.verify.method == "montecarlo"
        if (spec.method == "montecarlo" or verify_mc) and spec.seed is None:
            # Chosen here and stored, so the run can be repeated exactly.
            spec = spec.model_copy(update={"seed": secrets.randbelow(2**63)})
        return dict(id=new_id(), case_id=case_id, method=spec.method, analysis=spec.model_dump(mode="json"),
                    status="queued", progress=0.0, cancel_requested=False, attempts=0, created_at=utcnow(),
                    idempotency_key=key, request_hash=request_hash if key else None,
                    owner_id=self.viewer.key_id, idempotency_scope=self.viewer.key_id or "",
                    labels=req.labels or None, callback_url=req.callback_url)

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
            add_labels(s, "run", str(values["id"]), req.labels)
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
            add_labels(s, "run", str(values["id"]), req.labels)
            return _run_out(Run(**values)), True

    def get(self, run_id: str) -> RunOut:
        with self.db.read() as s:
            run = RunRepository(s).get(run_id, self.viewer.only_owner)
            if run is None:
                raise NotFound(f"no run {run_id}")
            return _run_out(run)

    def webhook(self, run_id: str) -> WebhookStatus:
        return webhook_status(self.db, run_id, self.viewer.only_owner)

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
                cancel_split(s, run_id, utcnow())  # a split Monte Carlo run: its shards
            s.refresh(run)  # the UPDATEs above bypassed the loaded object
            if run.status in ("succeeded", "failed"):
                raise Conflict(f"run {run_id} already {run.status}; it cannot be cancelled")
            return _run_out(run)

    def list(self, f: RunFilter, sort: str, limit: int, cursor: str | None) -> RunPage:
        descending = sort.startswith("-")
        key = sort.lstrip("-")
        if key not in RUN_SORT_KEYS:
            raise InvalidRequest(f"sort: unknown sort key {key!r}", errors=[FieldError(
                field="sort", reason=f"one of {', '.join(RUN_SORT_KEYS)}, optionally prefixed with -")])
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
