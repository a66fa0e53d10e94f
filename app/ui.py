"""/ui: server-rendered pages for browsing runs, cases and comparisons (issue 6), and the
renderer of the HTML report.  Jinja2 templates in app/templates, one stylesheet in app/static;
no JavaScript.  Left out of the OpenAPI document: it is for people, not clients.

Every page reads through the same services as the JSON API (``RunService.list`` with the API's
own ``RunListQuery``, ``RunService.compare``), so a filter or a comparison means one thing."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any
from urllib.parse import urlencode

from fastapi import APIRouter, Depends, Query, Request
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from jinja2 import Environment, FileSystemLoader, select_autoescape
from pydantic import ValidationError

from .dependencies import Services, caller_ui, services
from .problems import Problem
from .queries import RunListQuery
from .services import MAX_COMPARE
from .ui_service import Limits, UiService, case_parameters

HERE = Path(__file__).resolve().parent
CSS_PATH = HERE / "static" / "ui.css"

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


def differs(values: list[Any]) -> bool:
    """Whether a comparison row's values are not all equal (relative 1e-12: round-off is equal)."""
    nums = [v for v in values if v is not None]
    if len(nums) != len(values):
        return len(nums) > 0
    if not nums:
        return False
    base = nums[0]
    return any(abs(v - base) > 1e-12 * max(abs(base), abs(v), 1e-300) for v in nums)


env = Environment(loader=FileSystemLoader(HERE / "templates"), autoescape=select_autoescape(["html"]),
                  trim_blocks=True, lstrip_blocks=True)
env.filters["num"] = fmt_number
env.filters["pct"] = fmt_percent
env.filters["short"] = lambda s: s[:8]
env.globals["differs"] = differs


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
    return page("run.html", v=view, report_query=urlencode({"max_body_rate_deg_s": 2, "min_clearance_m": 0.05}))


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
                 only_diff: bool = False) -> HTMLResponse:
    ids = [i for i in dict.fromkeys(s.strip() for s in run_id) if i]  # de-duplicated, form order
    if len(ids) < 2:
        return page("error.html", status_code=422, title="Choose two or more runs",
                    detail="Tick two or more runs in the runs list (or give run_id twice), then compare.")
    try:
        comparison, runs = ui.compare_view(ids)
    except Problem as e:
        return error_page(e)
    # histogram bins are thousands of leaves; they are compared in the histogram plots instead
    metrics = [m for m in comparison.metrics if not m.path.startswith("histograms.")]
    if only_diff:
        metrics = [m for m in metrics if differs(m.values)]
    overlay = all(r.method == "nominal" and r.status == "succeeded" and r.analysis.history for r in runs)
    return page("compare.html", comparison=comparison, runs=runs, metrics=metrics, only_diff=only_diff,
                ids_query=urlencode([("run_id", i) for i in ids]), overlay=overlay,
                n_differ=sum(differs(m.values) for m in metrics))


def render_report(ui: UiService, run_id: str, limits: Limits) -> str:
    """The self-contained HTML report: the stylesheet inline and every plot as a base64 PNG, so
    the file can be saved, mailed or archived and still shows everything."""
    view = ui.run_view(run_id)
    return env.get_template("report.html").render(
        v=view, verdicts=ui.verdicts(view.run, limits), limits=limits, css=CSS_PATH.read_text(),
        images=ui.embedded_plots(view.run), inputs=view.case.case.model_dump(mode="json"))
