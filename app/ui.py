"""/ui: server-rendered pages for browsing runs, cases and comparisons (issue 6), and the
renderer of the HTML report.  Jinja2 templates in app/templates, one stylesheet in app/static;
no JavaScript but one self-hosted script, the run page's 3-D clearance view (``static/view3d.js``,
loaded only on the page of a run that has the scene, under ``middleware.VIEWER_CSP``; the page
reads fully without it).  Left out of the OpenAPI document: it is for people, not clients.

Every page reads through the same services as the JSON API (``RunService.list`` with the API's
own ``RunListQuery``, ``RunService.compare``, ``RunService.cancel``), so a filter, a comparison or
a cancellation means one thing.  Outputs are named by ``sepengine.labels``.

The one write, cancelling a run, is a POST form (no JavaScript) guarded against cross-site
requests by its Origin (or, without one, Referer) header, which must name this host: a token per
process would not do, because ``sepengine serve`` runs several API processes behind one port and
the form's next request may reach another one."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any
from urllib.parse import urlencode, urlsplit

from fastapi import APIRouter, Depends, Query, Request
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from jinja2 import Environment, FileSystemLoader, select_autoescape
from pydantic import ValidationError

from sepengine import labels

from .dependencies import Services, caller_ui, services
from .exports import export_pool
from .middleware import VIEWER_CSP
from .problems import Problem
from .queries import RunListQuery, StudyListQuery, label_pairs
from .services import MAX_COMPARE
from .study_service import study_plot_names
from .ui_compare import DEFAULT_THRESHOLD_PERCENT, compare_view
from .ui_service import Limits, UiService, case_parameters, plot_caption, study_view

HERE = Path(__file__).resolve().parent
CSS_PATH = HERE / "static" / "ui.css"
VIEWER_PATH = HERE / "static" / "view3d.js"

router = APIRouter(include_in_schema=False)


def fmt_number(v: Any, digits: int = 6) -> str:
    """A number for a table cell: 6 significant digits, '-' for a missing value."""
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return f"{v:.{digits}g}" if math.isfinite(v) else str(v)
    return str(v)


def fmt_percent(v: float | None) -> str:
    return "-" if v is None else f"{100.0 * v:.1f} %"


env = Environment(loader=FileSystemLoader(HERE / "templates"), autoescape=select_autoescape(["html"]),
                  trim_blocks=True, lstrip_blocks=True)
env.filters["num"] = fmt_number
env.filters["pct"] = fmt_percent
env.filters["short"] = lambda s: s[:8]
env.filters["label"] = labels.label
env.filters["output_name"] = labels.text
env.filters["plot_caption"] = plot_caption

#: Seconds between reloads of the page of a run that is queued or running.
REFRESH_SECONDS = 3
#: ... and of a study's page: each reload recomputes its table (and plots) in the export pool.
STUDY_REFRESH_SECONDS = 10


def page(name: str, status_code: int = 200, **ctx: Any) -> HTMLResponse:
    return HTMLResponse(env.get_template(name).render(**ctx), status_code=status_code)


def error_page(exc: Problem) -> HTMLResponse:
    """A service error shown to a person: the same status and detail the API would give."""
    return page("error.html", status_code=exc.status, title=exc.title, detail=exc.detail)


@router.get("/ui")
def ui_root() -> RedirectResponse:
    return RedirectResponse("/ui/runs", status_code=307)


@router.get("/ui/static/ui.css")
def stylesheet() -> Response:
    return Response(CSS_PATH.read_text(), media_type="text/css", headers={"Cache-Control": "max-age=3600"})


@router.get("/ui/static/view3d.js")
def viewer_script() -> Response:
    """The run page's 3-D view of the envelopes at the minimum clearance (self-hosted, no library)."""
    return Response(VIEWER_PATH.read_text(), media_type="text/javascript", headers={"Cache-Control": "max-age=3600"})


#: The list filters the form offers, in order (the API's RunListQuery fields).
THRESHOLDS = ("max_body_rate_deg_s", "relative_velocity_m_s", "relative_distance_m", "gap_m")


@router.get("/ui/runs")
def runs_page(request: Request, svc: Annotated[Services, Depends(services)]) -> HTMLResponse:
    """The runs list with the API's filters.  Empty form fields are dropped (a GET form sends
    every field), then the query is validated by the API's own model."""
    params = {k: v for k, v in request.query_params.items() if v.strip() != ""}
    errors: list[str] = []
    try:
        q = RunListQuery.model_validate(params)
        result = svc.runs.list(q.to_filter(), q.sort, q.limit, q.cursor)
    except ValidationError as e:
        errors = [f"{'.'.join(map(str, err['loc']))}: {err['msg']}" for err in e.errors()]
        q, result = None, None
    except Problem as e:
        errors = [e.detail]
        q, result = None, None
    next_url = None
    if result is not None and result.next_cursor:
        next_url = "/ui/runs?" + urlencode({**{k: v for k, v in params.items() if k != "cursor"},
                                            "cursor": result.next_cursor})
    first_url = ("/ui/runs?" + urlencode({k: v for k, v in params.items() if k != "cursor"})) \
        if "cursor" in params else None
    return page("runs.html", status_code=422 if errors else 200, params=params, errors=errors,
                page=result, next_url=next_url, first_url=first_url, thresholds=THRESHOLDS,
                max_compare=MAX_COMPARE)


@router.get("/ui/runs/{run_id}")
def run_page(run_id: str, ui: Annotated[UiService, Depends(caller_ui)]) -> HTMLResponse:
    try:
        view = ui.run_view(run_id)
    except Problem as e:
        return error_page(e)
    live = view.run.status in ("queued", "running")
    out = page("run.html", v=view, report_query=urlencode({"max_body_rate_deg_s": 2, "min_clearance_m": 0.05}),
               refresh_seconds=REFRESH_SECONDS if live else None,
               can_cancel=live and not view.run.cancel_requested)
    if view.scene:  # the page loads the 3-D viewer's script (this origin's file only)
        out.headers["Content-Security-Policy"] = VIEWER_CSP
    return out


def same_origin(request: Request) -> bool:
    """Whether a form POST came from a page of this service: its Origin header (sent by browsers
    with every POST) or, when absent, its Referer names the host the request was sent to.  A
    request with neither is refused: a browser sends at least one, and scripts use the API."""
    source = request.headers.get("origin") or request.headers.get("referer")
    host = request.headers.get("host")
    if not source or not host or source == "null":
        return False
    parts = urlsplit(source)
    return parts.scheme in ("http", "https") and parts.netloc == host


@router.post("/ui/runs/{run_id}/cancel")
def cancel_run_form(run_id: str, request: Request, ui: Annotated[UiService, Depends(caller_ui)]) -> Response:
    """The run page's cancel button: ``RunService.cancel`` (as ``POST /v1/runs/{id}/cancel``),
    acting for the caller, then back to the run page (303, so a reload does not post again)."""
    if not same_origin(request):
        return page("error.html", status_code=403, title="Cross-site request refused",
                    detail="This form must be sent from this service's own run page (Origin or Referer "
                           "naming this host). To cancel from a script, POST /v1/runs/{id}/cancel.")
    try:
        ui.runs.cancel(run_id)
    except Problem as e:
        return error_page(e)
    return RedirectResponse(f"/ui/runs/{run_id}", status_code=303)


@router.get("/ui/cases/{case_id}")
def case_page(case_id: str, svc: Annotated[Services, Depends(services)]) -> HTMLResponse:
    try:
        case = svc.cases.get(case_id)
    except Problem as e:
        return error_page(e)
    return page("case.html", case=case, parameters=case_parameters(case.case, dispersed_only=False),
                body=case.case.model_dump(mode="json"))


@router.get("/ui/compare")
def compare_page(ui: Annotated[UiService, Depends(caller_ui)],
                 run_id: Annotated[list[str], Query()] = [],  # noqa: B006 - FastAPI copies defaults
                 threshold: Annotated[float, Query(ge=0.0, le=1e6, description="percent")] =
                 DEFAULT_THRESHOLD_PERCENT) -> HTMLResponse:
    """Outputs that differ most first (relative difference to the baseline of at least
    ``threshold`` percent, largest first), then the inputs that differ, the rest folded."""
    ids = [i for i in dict.fromkeys(s.strip() for s in run_id) if i]  # de-duplicated, form order
    if len(ids) < 2:
        return page("error.html", status_code=422, title="Choose two or more runs",
                    detail="Tick two or more runs in the runs list (or give run_id twice), then compare.")
    try:
        comparison, runs = ui.compare_view(ids)
    except Problem as e:
        return error_page(e)
    overlay = all(r.method == "nominal" and r.status == "succeeded" and r.analysis.history for r in runs)
    return page("compare.html", c=compare_view(comparison, runs, threshold), runs=runs, ids=ids,
                ids_query=urlencode([("run_id", i) for i in ids]), overlay=overlay)


# -- studies ---------------------------------------------------------------------------------------
@router.get("/ui/studies")
def studies_page(request: Request, svc: Annotated[Services, Depends(services)]) -> HTMLResponse:
    """The studies list (status, label filters), with the API's own ``StudyListQuery``."""
    params = {k: v for k, v in request.query_params.items() if v.strip() != "" and k != "label"}
    params_label = [v for k, v in request.query_params.multi_items() if k == "label" and v.strip()]
    errors: list[str] = []
    result = None
    try:
        q = StudyListQuery.model_validate({**params, "label": params_label})
        result = svc.studies.list(q.limit, q.cursor, label_pairs(q.label), q.status, q.case_id, q.sort)
    except ValidationError as e:
        errors = [f"{'.'.join(map(str, err['loc']))}: {err['msg']}" for err in e.errors()]
    except Problem as e:
        errors = [e.detail]
    next_url = None
    if result is not None and result.next_cursor:
        next_url = "/ui/studies?" + urlencode([*((k, v) for k, v in params.items() if k != "cursor"),
                                               *(("label", lab) for lab in params_label),
                                               ("cursor", result.next_cursor)])
    return page("studies.html", status_code=422 if errors else 200, params=params, label=" ".join(params_label),
                errors=errors, page=result, next_url=next_url)


@router.get("/ui/studies/{study_id}")
def study_page(study_id: str, request: Request, svc: Annotated[Services, Depends(services)]) -> HTMLResponse:
    """A study: its facts and progress, the best point, the feasibility map and response plots,
    and a table row per point linking to the point's run.  The table is computed in the export
    pool (``StudyService.table``)."""
    try:
        study = svc.studies.get(study_id)
        table = svc.studies.table(study_id, export_pool(request.app.state, svc.settings))
    except Problem as e:
        return error_page(e)
    view = study_view(study, table, study_plot_names(study.study))
    return page("study.html", v=view, refresh_seconds=STUDY_REFRESH_SECONDS if view.live else None,
                can_cancel=view.live and not study.cancel_requested)


@router.post("/ui/studies/{study_id}/cancel")
def cancel_study_form(study_id: str, request: Request, svc: Annotated[Services, Depends(services)]) -> Response:
    """The study page's cancel button: ``StudyService.cancel`` (as ``POST /v1/studies/{id}/cancel``)."""
    if not same_origin(request):
        return page("error.html", status_code=403, title="Cross-site request refused",
                    detail="This form must be sent from this service's own study page (Origin or Referer "
                           "naming this host). To cancel from a script, POST /v1/studies/{id}/cancel.")
    try:
        svc.studies.cancel(study_id)
    except Problem as e:
        return error_page(e)
    return RedirectResponse(f"/ui/studies/{study_id}", status_code=303)


def render_report(ui: UiService, run_id: str, limits: Limits) -> str:
    """The self-contained HTML report: the stylesheet inline and every plot as a base64 PNG, so
    the file can be saved, mailed or archived and still shows everything."""
    view = ui.run_view(run_id)
    return env.get_template("report.html").render(
        v=view, verdicts=ui.verdicts(view.run, limits), limits=limits, css=CSS_PATH.read_text(),
        images=ui.embedded_plots(view.run), inputs=view.case.case.model_dump(mode="json"))
