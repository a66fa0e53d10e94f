"""/v1/studies: parameter studies of a case (issue 16 item 2) - submit, follow, cancel, and their
table and plots.  Thin: the rules are ``app.study_service.StudyService``; the table's rows and the
plots are computed in the export pool (``app.exports``), never in the API process."""

from __future__ import annotations

import json
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, Header, Query, Request, Response, status

from ..dependencies import Services, services
from ..exports import export_pool
from ..ids import canonical_json, sha256
from ..problems import responses
from ..queries import StudyListQuery, label_pairs
from ..schemas import StudyCreate, StudyOut, StudyPage, StudyTable, WebhookStatus

router = APIRouter(tags=["studies"])

_MEDIA = {"png": "image/png", "svg": "image/svg+xml"}
_IMAGE: dict[int | str, dict[str, Any]] = {
    200: {"description": "the figure", "content": {"image/png": {}, "image/svg+xml": {}}}}


async def body_hash(request: Request) -> str:
    """The hash of the request body as sent (canonical JSON when it is JSON): an Idempotency-Key
    replay is the same body, and the parsed study would differ in its chosen seed."""
    raw = await request.body()  # read once by FastAPI already; cached on the request
    try:
        return sha256(canonical_json(json.loads(raw)))
    except ValueError:
        return sha256(raw.decode("utf-8", "replace"))


@router.post("/v1/studies", status_code=status.HTTP_202_ACCEPTED, response_model=StudyOut,
             responses={200: {"model": StudyOut, "description": "Idempotent replay: the study created earlier "
                              "with this Idempotency-Key"}, **responses(400, 413, 422)})
def submit_study(
    req: StudyCreate,
    response: Response,
    svc: Annotated[Services, Depends(services)],
    request_hash: Annotated[str, Depends(body_hash)],
    idempotency_key: Annotated[str | None, Header(max_length=200, description=(
        "makes the request safe to retry: the same key with the same body returns the same study; "
        "with a different body it is refused (422)"))] = None,
) -> StudyOut:
    """Store a study of a stored case (``case_id``) or an inline ``case`` and queue its points:
    each design point is a child case version and a queued run of the study's analysis, run by
    the workers with the other runs.  Answers 202 with ``Location`` at once; poll the study.
    422 naming the field for a path the case has no settable value at, more points than
    SEP_MAX_STUDY_POINTS, bad bounds, a requirement on an output the case lacks."""
    out, created = svc.studies.create(req, request_hash, idempotency_key)
    response.status_code = status.HTTP_202_ACCEPTED if created else status.HTTP_200_OK
    response.headers["Location"] = f"/v1/studies/{out.id}"
    return out


@router.get("/v1/studies", response_model=StudyPage, responses=responses(422))
def list_studies(q: Annotated[StudyListQuery, Query()], svc: Annotated[Services, Depends(services)]) -> StudyPage:
    """Studies matching every given filter, keyset-paginated (newest first by default)."""
    return svc.studies.list(q.limit, q.cursor, label_pairs(q.label), q.status, q.case_id, q.sort)


@router.get("/v1/studies/{study_id}", response_model=StudyOut, responses=responses(404))
def get_study(study_id: str, svc: Annotated[Services, Depends(services)]) -> StudyOut:
    """The study's status and progress, and every point: its values, run id, run status and
    verdicts (the full results are the points' runs)."""
    return svc.studies.get(study_id)


@router.post("/v1/studies/{study_id}/cancel", response_model=StudyOut, responses=responses(404, 409))
def cancel_study(study_id: str, svc: Annotated[Services, Depends(services)]) -> StudyOut:
    """Cancel every point not yet ended (queued ones at once, running ones at their next
    checkpoint); the study is ``cancelled`` once its last point has ended.  409 for a study that
    already ended otherwise."""
    return svc.studies.cancel(study_id)


@router.get("/v1/studies/{study_id}/webhook", response_model=WebhookStatus, responses=responses(404))
def get_study_webhook(study_id: str, svc: Annotated[Services, Depends(services)]) -> WebhookStatus:
    """The study's completion webhook (``callback_url``): its state and every delivery attempt."""
    return svc.studies.webhook(study_id)


@router.get("/v1/studies/{study_id}/table", response_model=StudyTable, responses=responses(404, 503))
def get_study_table(study_id: str, svc: Annotated[Services, Depends(services)], request: Request) -> StudyTable:
    """The study's table as JSON: a row per point (values, per output nominal / mean / std / band,
    per requirement verdict, value, margin, beta, Monte Carlo violation bound), its columns with
    headers and units, and the best point.  Rows of points not yet ended have their status and no
    values."""
    return svc.studies.table(study_id, export_pool(request.app.state, svc.settings))


@router.get("/v1/studies/{study_id}/table.{fmt}", response_class=Response, responses={
    200: {"description": "the table: CSV (headers `name (unit) [key]`) or Parquet (columns named by key, header "
          "and unit in each field's metadata)", "content": {"text/csv": {}, "application/vnd.apache.parquet": {}}},
    **responses(404, 406, 422)})
def get_study_table_file(study_id: str, fmt: Literal["csv", "parquet"], svc: Annotated[Services, Depends(services)],
                         request: Request) -> Response:
    """The study's table as a file.  ``table.parquet`` needs pyarrow on the server: without it,
    406 problem+json (``table.csv`` has the same columns)."""
    data = svc.studies.table_bytes(study_id, fmt, export_pool(request.app.state, svc.settings))
    media = "text/csv" if fmt == "csv" else "application/vnd.apache.parquet"
    return Response(data, media_type=media,
                    headers={"Content-Disposition": f'attachment; filename="study-{study_id}.{fmt}"'})


@router.get("/v1/studies/{study_id}/plots/{name}.{fmt}", response_class=Response,
            responses={**_IMAGE, **responses(404, 422)})
def study_plot(study_id: str, name: str, fmt: Literal["png", "svg"], svc: Annotated[Services, Depends(services)],
               request: Request) -> Response:
    """``response.<output>``: the output against each design variable, the requirement lines
    drawn and each point marked by its verdict (``response`` alone: the first requirement's
    output); ``feasibility``: the points over the first two variables, marked by verdict (a study
    with requirements and two or more variables).  ``<output>`` is any column output of the
    study's table.  Drawn in the export pool; not cached (a study changes until it ends)."""
    data = svc.studies.plot(study_id, name, fmt, export_pool(request.app.state, svc.settings))
    return Response(data, media_type=_MEDIA[fmt], headers={"Cache-Control": "no-store"})
