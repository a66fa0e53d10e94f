"""Parameter studies (issue 16 items 2 and 5): the API's rules for studies, one transaction per
call; SQL in ``app.study_repository``; the engine's side (spec, design, point cases, rows, the
table) in ``sepengine.study``.

**A study point is a run.**  Creating a study validates its spec against its case, computes the
design points and, in one transaction, stores the study, one child case version per point
(``cases.parent_id`` = the study's case, named ``<case> / <study> #i``) and one queued run per
point (the study's analysis; ``runs.study_id``, ``point_index`` and ``queue_rank`` =
``rules.queue_rank(i)``).  So points are jobs of the one run queue - shared fairly with single
runs (the claim order is ``(queue_rank, created_at, id)``), resumable after a crash, cancellable,
each with its own run page, report, comparison and exports.  A point whose values make an
impossible case (``sepengine.study.PointError``) is stored as a run that failed at once
(``error.code = invalid_case``) of the study's own case: it is that point's failure, not the
study's.  The study ends in the transaction that ends its last point
(``study_repository.point_ended``), which writes its webhook's intent once.

Heavy work a request triggers - the table (a row per point from each point's result), its CSV
and Parquet, the plots - runs in the export pool (``app.exports.ExportPool``): the API process
checks that the caller may see the study and hands over its id; the module-level functions below
(``table_doc``, ``table_bytes``, ``plot_bytes``) compute in the pool's process.
"""

from __future__ import annotations

import copy
import io
from collections import Counter
from collections.abc import Callable
from typing import Any, Literal, Protocol, TypeVar

from pydantic import ValidationError
from sqlalchemy.exc import IntegrityError

from sepengine import study as engine_study
from sepengine.case import SeparationCase
from sepengine.study import StudySpec

from . import limits
from .auth import LOCAL, Viewer
from .cursors import decode_cursor, encode_cursor
from .db import Database
from .ids import canonical_json, new_id, sha256, utcnow
from .models import Run, Study
from .problems import Conflict, FieldError, IdempotencyMismatch, InvalidRequest, NotFound, Problem
from .queue import rules
from .repositories import CaseRepository, RunRepository, add_labels
from .schemas import (
    RunAnalysis,
    StudyColumn,
    StudyCreate,
    StudyIn,
    StudyOut,
    StudyPage,
    StudyPoint,
    StudySummary,
    StudyTable,
    WebhookStatus,
)
from .settings import Settings
from .shard_service import cancel_split
from .study_repository import StudyRepository, settle
from .study_rules import finished_points, live_status
from .webhooks import check_callback_url, study_webhook_status

T = TypeVar("T")

TableFormat = Literal["csv", "parquet"]
PlotFormat = Literal["svg", "png"]
#: Plot-name prefix of a response plot: ``response.<output>``.
RESPONSE = "response."


class Pool(Protocol):
    """Where heavy work runs (``app.exports.ExportPool.call``)."""

    def call(self, fn: Callable[..., T], *args: Any) -> T: ...


class NotAcceptable(Problem):
    status, type_name, title = 406, "not-acceptable", "This representation is not available"


def _refuse(field: str, reason: str) -> InvalidRequest:
    return InvalidRequest(f"{field}: {reason}", errors=[FieldError(field=field, reason=reason)])


def point_name(case_name: str, study_name: str, index: int) -> str:
    """The name of point ``index``'s case version: ``<case> / <study> #i`` (at most 200 characters,
    the case name shortened first so the point number is kept)."""
    tail = f" / {study_name} #{index}"
    return (case_name[: max(0, 200 - len(tail))] + tail)[:200]


class StudyService:
    """Studies as seen by one viewer (``as_viewer``): another key's study is "not found", as runs."""

    def __init__(self, db: Database, settings: Settings, viewer: Viewer = LOCAL) -> None:
        self.db = db
        self.settings = settings
        self.viewer = viewer

    def as_viewer(self, viewer: Viewer) -> StudyService:
        bound = copy.copy(self)
        bound.viewer = viewer
        return bound

    # -- create ------------------------------------------------------------------------------------
    def create(self, req: StudyCreate, request_hash: str, idempotency_key: str | None = None) -> tuple[StudyOut, bool]:
        """Store a study and queue its points; returns it and whether it was created (False: an
        idempotent replay).  ``request_hash`` is the hash of the request body as sent (the spec's
        seed is chosen when omitted, so the parsed request would hash differently each time)."""
        if req.callback_url is not None:
            check_callback_url(req.callback_url, self.settings)
        scope = self.viewer.key_id or ""
        if idempotency_key is not None:
            with self.db.read() as s:
                existing = StudyRepository(s).by_idempotency_key(scope, idempotency_key)
                if existing is not None:
                    return self._replay(s, existing, request_hash), False
        if req.case is not None:
            case, case_field, stored_id = req.case, "case", None
        else:
            assert req.case_id is not None
            case, stored_id = self._stored_case(req.case_id), req.case_id
            case_field = "case_id"
        spec = req.study
        self._check(case, spec, case_field)
        plan = self._plan(case, spec)
        try:
            return self._insert(req, case, stored_id, plan, idempotency_key, request_hash), True
        except IntegrityError:
            if idempotency_key is None:
                raise
            with self.db.read() as s:
                existing = StudyRepository(s).by_idempotency_key(scope, idempotency_key)
                if existing is None:
                    raise
                return self._replay(s, existing, request_hash), False

    def _replay(self, s: Any, existing: Study, request_hash: str) -> StudyOut:
        if existing.request_hash != request_hash:
            raise IdempotencyMismatch("this Idempotency-Key was used for a different request body; use a new key")
        return _study_out(existing, StudyRepository(s))

    def _stored_case(self, case_id: str) -> SeparationCase:
        with self.db.read() as s:
            row = CaseRepository(s).get(case_id, self.viewer.only_owner)
            if row is None:
                raise _refuse("case_id", "no case with this id")
            body = row.body
        try:
            return SeparationCase.model_validate(body)
        except ValidationError as e:
            from .problems import from_validation_error

            raise from_validation_error(e, ("case",)) from e

    def _check(self, case: SeparationCase, spec: StudySpec, case_field: str) -> None:
        """The 422s of a study the server will not run, each naming the field."""
        try:
            engine_study.check_study(case, spec)
        except engine_study.StudyError as e:
            raise _refuse(f"study.{e.field}", e.reason) from None
        n = spec.size
        if n > self.settings.max_study_points:
            raise _refuse("study.levels" if spec.design == "grid" else "study.points",
                          f"the study has {n} points; this server runs at most {self.settings.max_study_points} "
                          "(SEP_MAX_STUDY_POINTS) per study")
        a = spec.analysis
        if a.method == "montecarlo" and a.samples > self.settings.max_samples:
            raise _refuse("study.analysis.samples", f"at most {self.settings.max_samples} samples per point")
        point_spec = a.model_copy(update={"history": False})
        limits.check_run(case, point_spec, self.settings, case_field)

    def _plan(self, case: SeparationCase, spec: StudySpec) -> list[tuple[list[float], SeparationCase | str]]:
        """Each design point's values and its case - or, for an impossible one, why."""
        values = engine_study.design_points(spec)
        out: list[tuple[list[float], SeparationCase | str]] = []
        for i, x in enumerate(values):
            xs = [float(v) for v in x]
            try:
                pc = engine_study.point_case(case, spec, xs, i)
            except engine_study.PointError as e:
                out.append((xs, str(e)))
                continue
            pc = pc.model_copy(update={"name": point_name(case.name, spec.name, i)})
            steps = limits.integration_steps(pc)
            if steps > self.settings.max_steps:
                raise _refuse("study.variables", f"point {i} ({_values_text(spec, xs)}) needs about {steps} "
                              f"integration steps per trajectory (limit {self.settings.max_steps}): narrow the "
                              "variables' ranges or raise the case's integration.step")
            out.append((xs, pc))
        return out

    def _insert(self, req: StudyCreate, case: SeparationCase, stored_id: str | None,
                plan: list[tuple[list[float], SeparationCase | str]], key: str | None,
                request_hash: str) -> StudyOut:
        spec = req.study
        owner = self.viewer.key_id
        now = utcnow()
        study_id = new_id()
        analysis = RunAnalysis.model_validate(spec.analysis.model_copy(update={"history": False}).model_dump())
        analysis_json = analysis.model_dump(mode="json")
        spec_json = spec.model_dump(mode="json")
        case_rows: list[dict[str, Any]] = []
        queued: list[dict[str, Any]] = []
        invalid: list[dict[str, Any]] = []
        base_body = case.model_dump(mode="json") if stored_id is None else None
        with self.db.write() as s:
            cases = CaseRepository(s)
            if stored_id is None:
                assert base_body is not None
                content_hash = sha256(canonical_json(base_body))
                base_id = cases.id_by_hash(content_hash, owner)
                if base_id is None:
                    base_id = new_id()
                    cases.insert(dict(id=base_id, name=case.name, parent_id=None, content_hash=content_hash,
                                      body=base_body, created_at=now, owner_id=owner))
            else:
                base_id = stored_id
            for i, (_xs, pc) in enumerate(plan):
                run: dict[str, Any] = dict(
                    id=new_id(), method=analysis.method, analysis=analysis_json, progress=0.0,
                    cancel_requested=False, attempts=0, created_at=now, owner_id=owner,
                    idempotency_scope=owner or "", study_id=study_id, point_index=i,
                    queue_rank=rules.queue_rank(i))
                if isinstance(pc, str):
                    invalid.append({**run, "case_id": base_id, "status": "failed", "finished_at": now,
                                    "error": {"code": "invalid_case", "message": pc}})
                    continue
                body = pc.model_dump(mode="json")
                cid = new_id()
                case_rows.append(dict(id=cid, name=pc.name, parent_id=base_id, content_hash=sha256(canonical_json(body)),
                                      body=body, created_at=now, owner_id=owner, idempotency_scope=owner or ""))
                queued.append({**run, "case_id": cid, "status": "queued"})
            study = dict(id=study_id, case_id=base_id, name=spec.name, spec=spec_json,
                         design=[xs for xs, _ in plan], status="queued",
                         points=len(plan), finished_points=0, cancel_requested=False, created_at=now,
                         owner_id=owner, idempotency_key=key, request_hash=request_hash if key else None,
                         idempotency_scope=owner or "", labels=req.labels or None, callback_url=req.callback_url)
            repo = StudyRepository(s)
            repo.insert(study, case_rows, queued)
            if invalid:
                repo.insert_runs(invalid)
                settle(s, study_id, now)  # a study of impossible points only ends here
            add_labels(s, "study", study_id, req.labels)
            row = repo.get(study_id)
            assert row is not None
            return _study_out(row, repo)

    # -- read --------------------------------------------------------------------------------------
    def get(self, study_id: str) -> StudyOut:
        with self.db.read() as s:
            repo = StudyRepository(s)
            row = repo.get(study_id, self.viewer.only_owner)
            if row is None:
                raise NotFound(f"no study {study_id}")
            return _study_out(row, repo)

    def check(self, study_id: str) -> StudySummary:
        """The study's summary, or the 404 of a study the caller may not see (before the pool is asked)."""
        with self.db.read() as s:
            repo = StudyRepository(s)
            row = repo.get(study_id, self.viewer.only_owner)
            if row is None:
                raise NotFound(f"no study {study_id}")
            return _summary(row, repo.counts(study_id))

    def list(self, limit: int, cursor: str | None, labels: tuple[tuple[str, str], ...] = (),
             status: str | None = None, case_id: str | None = None, sort: str = "-created_at") -> StudyPage:
        descending = sort.startswith("-")
        after = decode_cursor(cursor, sort) if cursor else None
        with self.db.read() as s:
            repo = StudyRepository(s)
            rows = repo.page(limit + 1, after, descending, self.viewer.only_owner, labels, status, case_id)
            more = len(rows) > limit
            rows = rows[:limit]
            counts = repo.counts_many([r.id for r in rows])
            nxt = encode_cursor(sort, rows[-1].created_at, rows[-1].id) if more and rows else None
            return StudyPage(items=[_summary(r, counts[r.id]) for r in rows], next_cursor=nxt)

    def webhook(self, study_id: str) -> WebhookStatus:
        with self.db.read() as s:
            row = StudyRepository(s).get(study_id, self.viewer.only_owner)
            if row is None:
                raise NotFound(f"no study {study_id}")
            return study_webhook_status(s, row.callback_url, study_id)

    # -- cancel ------------------------------------------------------------------------------------
    def cancel(self, study_id: str) -> StudyOut:
        """Cancel every point not yet ended, by the runs' own cancel rules: a queued point at once,
        a running one at its next checkpoint.  The study ends (``cancelled``) with its last point."""
        now = utcnow()
        with self.db.write() as s:
            repo = StudyRepository(s)
            row = repo.get(study_id, self.viewer.only_owner)
            if row is None:
                raise NotFound(f"no study {study_id}")
            open_points = repo.lock_points(study_id)  # run locks before the study's (study_repository)
            if repo.request_cancel(study_id):
                runs = RunRepository(s)
                for run_id, _status in open_points:
                    if not runs.cancel_queued(run_id, now) and runs.request_cancel_running(run_id):
                        cancel_split(s, run_id, now)  # a split Monte Carlo point: its shards
            s.refresh(row)
            if row.status in ("succeeded", "failed", "partial"):
                raise Conflict(f"study {study_id} already {row.status}; it cannot be cancelled")
            return _study_out(row, repo)

    # -- heavy work, in the pool -------------------------------------------------------------------
    def table(self, study_id: str, pool: Pool | None = None) -> StudyTable:
        self.check(study_id)
        doc = pool.call(table_doc, self.settings, study_id) if pool else table_doc(self.settings, study_id)
        return StudyTable.model_validate(doc)

    def table_bytes(self, study_id: str, fmt: TableFormat, pool: Pool | None = None) -> bytes:
        self.check(study_id)
        if fmt == "parquet" and not parquet_available():
            raise NotAcceptable("table.parquet needs pyarrow on the server (pip install pyarrow, part of the "
                                "sepengine[service] extra); table.csv has the same columns")
        return pool.call(table_bytes, self.settings, study_id, fmt) if pool else \
            table_bytes(self.settings, study_id, fmt)

    def plot(self, study_id: str, name: str, fmt: PlotFormat, pool: Pool | None = None) -> bytes:
        """PNG/SVG of one plot of the study (``plot_names``; ``response`` alone: of its first
        requirement's output), drawn in the pool; 404 for a plot the study does not have."""
        self.check(study_id)
        with self.db.read() as s:
            row = StudyRepository(s).get(study_id)
            assert row is not None
            spec = StudySpec.model_validate(row.spec)
        names = study_plot_names(spec)
        if name == "response":
            name = next(n for n in names if n.startswith(RESPONSE))
        if name not in names:
            raise NotFound(f"study {study_id} has no plot {name!r}; it has: {', '.join(names)}")
        if fmt not in ("png", "svg"):
            raise NotFound(f"no plot format {fmt!r}: png or svg")
        args = (self.settings, study_id, name, fmt)
        return pool.call(plot_bytes, *args) if pool else plot_bytes(*args)


def study_plot_names(spec: StudySpec) -> list[str]:
    """The plots a study has: ``feasibility`` (with requirements and two or more variables) and
    ``response.<output>`` per table output, requirement outputs first."""
    outs = list(dict.fromkeys([r.output for r in spec.analysis.requirements] + engine_study.table_outputs(spec)))
    names = ["feasibility"] if spec.analysis.requirements and len(spec.variables) >= 2 else []
    return names + [RESPONSE + o for o in outs]


def _values_text(spec: StudySpec, xs: list[float]) -> str:
    return ", ".join(f"{p} = {x:.6g}" for p, x in zip(spec.paths, xs))


def _summary(row: Study, counts: Counter[str]) -> StudySummary:
    done = finished_points(counts) if row.status not in ("succeeded", "failed", "partial", "cancelled") \
        else row.points
    return StudySummary(id=row.id, name=row.name, case_id=row.case_id, status=live_status(row.status, counts),  # type: ignore[arg-type]
                        points=row.points, finished_points=done,
                        progress=(done / row.points) if row.points else 1.0,
                        cancel_requested=row.cancel_requested, created_at=row.created_at,
                        finished_at=row.finished_at, labels=row.labels or {})


def _study_out(row: Study, repo: StudyRepository) -> StudyOut:
    spec = StudySpec.model_validate(row.spec)
    points = repo.point_rows(row.id)
    counts = Counter(p.status for p in points)
    summary = _summary(row, counts)
    out = []
    for p in points:
        verdicts = [v.get("verdict") if isinstance(v, dict) else None for v in (p.requirements or [])] \
            if p.status == "succeeded" else []
        xs = row.design[p.point_index] if p.point_index < len(row.design) else []
        out.append(StudyPoint(index=p.point_index, values=dict(zip(spec.paths, (float(x) for x in xs))),
                              run_id=p.id, case_id=p.case_id, status=p.status, error=p.error,  # type: ignore[arg-type]
                              verdict=engine_study.overall_verdict(verdicts) if verdicts else None,  # type: ignore[arg-type]
                              verdicts=verdicts))
    return StudyOut(**summary.model_dump(), study=StudyIn.model_validate(spec.model_dump(mode="json")), counts=dict(counts), callback_url=row.callback_url,
                    point_runs=out)


# -- what runs in the export pool's processes ------------------------------------------------------
_dbs: dict[str, Database] = {}


def _pool_db(settings: Settings) -> Database:
    """One engine per database URL per process (as ``app.exports``)."""
    db = _dbs.get(settings.database_url)
    if db is None:
        db = _dbs[settings.database_url] = Database.connect(settings.database_url,
                                                            sqlite_busy_timeout_ms=settings.sqlite_busy_timeout_ms)
    return db


def _point_status(run: Run) -> tuple[str, str | None]:
    """A point's row status (``sepengine.study.point_row``): the report's own status when the run
    has a result (ok, or a numerical failure), else the run's (queued, running, failed,
    cancelled), with the run's error message as the reason."""
    if run.result is not None:
        return str(run.result.get("status", "ok")), None
    if run.error and run.error.get("code") == "invalid_case" and run.study_id is not None:
        return "invalid", str(run.error.get("message"))
    return run.status, (run.error or {}).get("message")


def study_rows(settings: Settings, study_id: str) -> tuple[StudySpec, SeparationCase, list[dict[str, Any]]]:
    """The study's spec, case and one row per point, read as the local operator (the API process
    checked the caller's right)."""
    db = _pool_db(settings)
    with db.read() as s:
        repo = StudyRepository(s)
        row = repo.get(study_id)
        if row is None:
            raise NotFound(f"no study {study_id}")
        spec = StudySpec.model_validate(row.spec)
        case_row = CaseRepository(s).get(row.case_id)
        assert case_row is not None
        case = SeparationCase.model_validate(case_row.body)
        values = row.design
        rows = []
        for run in repo.points(study_id):
            status, reason = _point_status(run)
            i = int(run.point_index or 0)
            rows.append(engine_study.point_row(spec, i, values[i], run.result, status, reason))
    return spec, case, rows


def table_doc(settings: Settings, study_id: str) -> dict[str, Any]:
    spec, case, rows = study_rows(settings, study_id)
    cols = engine_study.study_table(spec, rows, case)
    summary = engine_study.summarize(spec, rows)
    return StudyTable(columns=[StudyColumn(key=c.key, header=c.header, unit=c.unit) for c in cols], rows=rows,
                      best=summary.get("best"), summary=summary).model_dump(mode="json")


def parquet_available() -> bool:
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        return False
    return True


def table_bytes(settings: Settings, study_id: str, fmt: TableFormat) -> bytes:
    """The table as CSV (``sepengine.study.table_csv``) or Parquet (one column per row key, named
    by the key, its header and unit in the column's metadata)."""
    spec, case, rows = study_rows(settings, study_id)
    if fmt == "csv":
        return engine_study.table_csv(spec, rows, case).encode()
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols = engine_study.study_table(spec, rows, case)
    fields, arrays = [], []
    for c in cols:
        arr = pa.array(c.values)
        fields.append(pa.field(c.key, arr.type, metadata={"header": c.header, "unit": c.unit}))
        arrays.append(arr)
    buf = io.BytesIO()
    pq.write_table(pa.Table.from_arrays(arrays, schema=pa.schema(fields)), buf)
    return buf.getvalue()


def plot_bytes(settings: Settings, study_id: str, name: str, fmt: str) -> bytes:
    """PNG/SVG bytes of a study plot (``sepengine.plots.study_response`` / ``study_feasibility``),
    drawn in this (pool) process; ``name`` was checked by ``StudyService.plot``."""
    from sepengine import plots

    spec, case, rows = study_rows(settings, study_id)
    if name == "feasibility":
        fig = plots.study_feasibility(spec, rows, case_name=case.name)
    else:
        fig = plots.study_response(spec, rows, name[len(RESPONSE):], case.name)
    return plots.render(fig, fmt)

