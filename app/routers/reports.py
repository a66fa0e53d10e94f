"""/v1/runs/{id}/report: one self-contained HTML page of a run (issue 6).

The page's content is built by ``app.ui_service`` and rendered by ``app.ui`` (the same templates
as /ui); this router only reads the limits from the query."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Query, Request
from fastapi.responses import HTMLResponse, StreamingResponse

from ..dependencies import Services, caller_ui, services
from ..exports import export_pool
from ..params import FiniteFloat
from ..problems import responses
from ..ui import render_report
from ..ui_service import Limits, UiService

router = APIRouter(tags=["runs"])


@router.get("/v1/runs/{run_id}/report", response_class=HTMLResponse,
            responses={200: {"description": "the report, HTML with its plots embedded as PNG",
                             "content": {"text/html": {}}}, **responses(404, 422)})
def run_report(
    run_id: str,
    ui: Annotated[UiService, Depends(caller_ui)],
    max_body_rate_deg_s: Annotated[FiniteFloat | None, Query(
        description="limit on the larger body rate, deg/s (the paper's target is 2)")] = None,
    min_clearance_m: Annotated[FiniteFloat | None, Query(
        description="limit on the smallest critical-point clearance, m")] = None,
    min_relative_velocity_m_s: Annotated[FiniteFloat | None, Query(
        description="limit on the final relative velocity, m/s")] = None,
) -> HTMLResponse:
    """Inputs, tolerance table, results (with bands), sensitivity, plots and a PASS/FAIL verdict
    per limit given.  A FOSM or Monte Carlo run is judged on the unfavourable end of its band."""
    limits = Limits(max_body_rate_deg_s=max_body_rate_deg_s, min_clearance_m=min_clearance_m,
                    min_relative_velocity_m_s=min_relative_velocity_m_s)
    return HTMLResponse(render_report(ui, run_id, limits))


#: Most samples one request regenerates (each is an engine integration).
MAX_SAMPLE_ROWS = 100_000


@router.get("/v1/runs/{run_id}/samples.csv", response_class=StreamingResponse,
            responses={200: {"description": "one row per sample: index, every dispersed parameter (case units, "
                             "by path), valid, kernel status, the main outputs", "content": {"text/csv": {}}},
                       **responses(404, 422)})
def run_samples(
    run_id: str,
    request: Request,
    svc: Annotated[Services, Depends(services)],
    offset: Annotated[int, Query(ge=0, description="first sample")] = 0,
    limit: Annotated[int, Query(ge=1, le=MAX_SAMPLE_ROWS, description="how many samples")] = 10_000,
) -> StreamingResponse:
    """Samples of a succeeded Monte Carlo run, regenerated from its stored seed: the same values
    the run integrated, bit for bit.  Computed outside the API process and streamed; 503 with
    Retry-After while the server already streams its most exports at once."""
    return export_pool(request.app.state, svc.settings).samples_response(
        svc.runs, run_id, offset, limit,
        headers={"Content-Disposition": f'attachment; filename="{run_id}-samples.csv"'})
