"""/v1/runs and /v1/compare: submit analyses, follow them, read and compare their results."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Depends, Header, Query, Request, Response, status
from fastapi.responses import JSONResponse

from ..dependencies import Services, services
from ..exports import export_pool
from ..problems import responses
from ..queries import RunListQuery
from ..schemas import Comparison, RunCreate, RunOut, RunPage, WebhookStatus
from ..services import MAX_COMPARE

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


@router.get("/v1/runs", response_model=RunPage, responses=responses(422))
def list_runs(q: Annotated[RunListQuery, Query()], svc: Annotated[Services, Depends(services)]) -> RunPage:
    """Runs matching every given filter, keyset-paginated (newest first by default)."""
    return svc.runs.list(q.to_filter(), q.sort, q.limit, q.cursor)


@router.get("/v1/runs/{run_id}", response_model=RunOut, responses=responses(404))
def get_run(run_id: str, svc: Annotated[Services, Depends(services)]) -> RunOut:
    """The run's state; ``result`` once it succeeded (the time history is served separately)."""
    return svc.runs.get(run_id)


@router.get("/v1/runs/{run_id}/webhook", response_model=WebhookStatus, responses=responses(404))
def get_webhook(run_id: str, svc: Annotated[Services, Depends(services)]) -> WebhookStatus:
    """The run's completion webhook (``callback_url``): its state and every delivery attempt."""
    return svc.runs.webhook(run_id)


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
