"""/v1/runs and /v1/compare: submit analyses, follow them, read and compare their results."""

from __future__ import annotations

import datetime as dt
from typing import Annotated, Literal

from fastapi import APIRouter, Depends, Header, Query, Request, Response, status
from fastapi.responses import JSONResponse
from pydantic import AfterValidator, BaseModel, BeforeValidator, ConfigDict, Field

from ..dependencies import Services, services
from ..exports import export_pool
from ..params import FiniteFloat
from ..problems import responses
from ..repositories import RunFilter
from ..schemas import Comparison, Method, RunCreate, RunOut, RunPage, RunStatus
from ..services import MAX_COMPARE, MAX_PAGE

router = APIRouter(tags=["runs"])


@router.post("/v1/runs", status_code=status.HTTP_202_ACCEPTED, response_model=RunOut,
             responses={200: {"model": RunOut, "description": "Idempotent replay: the run created earlier "
                              "with this Idempotency-Key"}, **responses(400, 413, 422)})
def submit_run(
    req: RunCreate,
    response: Response,
    svc: Annotated[Services, Depends(services)],
    idempotency_key: Annotated[str | None, Header(max_length=200, description=(
        "makes the request safe to retry: the same key with the same body returns the same run; "
        "with a different body it is refused (422)"))] = None,
) -> RunOut:
    """Queue an analysis of a stored case (``case_id``) or an inline ``case``.  Answers 202 with
    ``Location`` at once; poll the run until its status is final."""
    out, created = svc.runs.submit(req, idempotency_key)
    response.status_code = status.HTTP_202_ACCEPTED if created else status.HTTP_200_OK
    response.headers["Location"] = f"/v1/runs/{out.id}"
    return out


def _iso_instant(value: object) -> object:
    """Only ISO 8601 text is an instant here (pydantic would also read ``0.5`` as a Unix time)."""
    if isinstance(value, (int, float)) or (isinstance(value, str) and _is_number(value)):
        raise ValueError("expected an ISO 8601 date-time, e.g. 2026-12-14T10:00:00Z")
    return value


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _utc(value: dt.datetime) -> dt.datetime:
    """An instant without an offset is read as UTC, the service's only time zone."""
    return value.replace(tzinfo=dt.UTC) if value.tzinfo is None else value


Instant = Annotated[dt.datetime, BeforeValidator(_iso_instant), AfterValidator(_utc)]


class RunListQuery(BaseModel):
    """Filters, order and page of ``GET /v1/runs``."""

    model_config = ConfigDict(extra="forbid")

    case_id: str | None = None
    status: RunStatus | None = None
    method: Method | None = None
    created_after: Instant | None = Field(
        None, description="only runs created after this instant (ISO 8601; UTC if no offset)")
    created_before: Instant | None = Field(
        None, description="only runs created before this instant (ISO 8601; UTC if no offset)")
    max_body_rate_deg_s_gt: FiniteFloat | None = Field(None, description="larger final body rate above this, deg/s")
    max_body_rate_deg_s_lt: FiniteFloat | None = Field(None, description="larger final body rate below this, deg/s")
    relative_velocity_m_s_gt: FiniteFloat | None = Field(None, description="final relative velocity above this, m/s")
    relative_velocity_m_s_lt: FiniteFloat | None = Field(None, description="final relative velocity below this, m/s")
    relative_distance_m_gt: FiniteFloat | None = Field(None, description="final relative distance above this, m")
    relative_distance_m_lt: FiniteFloat | None = Field(None, description="final relative distance below this, m")
    gap_m_gt: FiniteFloat | None = Field(None, description="gap at spring release above this, m")
    gap_m_lt: FiniteFloat | None = Field(None, description="gap at spring release below this, m")
    sort: str = Field("-created_at", description=(
        "created_at, max_body_rate_deg_s, relative_velocity_m_s, relative_distance_m or gap_m; prefix - "
        "for descending.  Sorting by a result column lists only runs that have that value"))
    limit: int = Field(50, ge=1, le=MAX_PAGE, description="page size")
    cursor: str | None = Field(None, description="next_cursor of the previous page (same filters and sort)")

    def to_filter(self) -> RunFilter:
        thresholds = []
        for col in ("max_body_rate_deg_s", "relative_velocity_m_s", "relative_distance_m", "gap_m"):
            for suffix, op in (("_gt", ">"), ("_lt", "<")):
                v = getattr(self, col + suffix)
                if v is not None:
                    thresholds.append((col, op, v))
        return RunFilter(case_id=self.case_id, status=self.status, method=self.method,
                         created_after=self.created_after, created_before=self.created_before,
                         thresholds=tuple(thresholds))


@router.get("/v1/runs", response_model=RunPage, responses=responses(422))
def list_runs(q: Annotated[RunListQuery, Query()], svc: Annotated[Services, Depends(services)]) -> RunPage:
    """Runs matching every given filter, keyset-paginated (newest first by default)."""
    return svc.runs.list(q.to_filter(), q.sort, q.limit, q.cursor)


@router.get("/v1/runs/{run_id}", response_model=RunOut, responses=responses(404))
def get_run(run_id: str, svc: Annotated[Services, Depends(services)]) -> RunOut:
    """The run's state; ``result`` once it succeeded (the time history is served separately)."""
    return svc.runs.get(run_id)


@router.get("/v1/runs/{run_id}/timeseries", responses={
    200: {"description": "columns of the time history: JSON {column: [values]} or CSV with a header row",
          "content": {"application/json": {}, "text/csv": {}}}, **responses(404, 409, 422)})
def get_timeseries(
    run_id: str,
    svc: Annotated[Services, Depends(services)],
    request: Request,
    format: Annotated[Literal["json", "csv"], Query(description="json or csv")] = "json",
) -> Response:
    """The nominal time history of a succeeded run; column names carry their units.  The CSV is
    written outside the API process and streamed; 503 with Retry-After while the server already
    streams its most exports at once."""
    if format == "json":
        return JSONResponse(svc.runs.timeseries(run_id))
    return export_pool(request.app.state, svc.settings).timeseries_response(
        svc.runs, run_id, headers={"Content-Disposition": f'attachment; filename="{run_id}.csv"'})


@router.post("/v1/runs/{run_id}/cancel", response_model=RunOut, responses=responses(404, 409))
def cancel_run(run_id: str, svc: Annotated[Services, Depends(services)]) -> RunOut:
    """A queued run is cancelled at once; a running one stops at its next progress checkpoint
    (``cancel_requested`` is true until then)."""
    return svc.runs.cancel(run_id)


@router.get("/v1/compare", response_model=Comparison, tags=["compare"], responses=responses(404, 422))
def compare(
    svc: Annotated[Services, Depends(services)],
    run_id: Annotated[list[str], Query(min_length=2, max_length=MAX_COMPARE,
                                       description="two or more run ids; the first is the baseline")],
) -> Comparison:
    """Runs side by side: each numeric result value with its absolute and relative difference to
    the first run, and the case parameters that differ, by dotted path."""
    return svc.runs.compare(run_id)
