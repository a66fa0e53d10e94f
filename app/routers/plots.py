"""/v1/runs/{id}/plots and /v1/compare/plots: figures of runs as PNG or SVG (issue 6); and
/v1/runs/{id}/clearance/scene, the 3-D scene at the minimum envelope clearance (issue 15) the run
page's viewer draws.

Thin: the plot names a run has, the rendering and the cache are ``app.ui_service.UiService``."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, Query, Response

from sepengine.scene import ClearanceScene

from ..dependencies import caller_ui
from ..problems import responses
from ..services import MAX_COMPARE
from ..ui_service import UiService

router = APIRouter(tags=["plots"])

MEDIA = {"png": "image/png", "svg": "image/svg+xml"}
_IMAGE: dict[int | str, dict[str, Any]] = {200: {"description": "the figure", "content": {"image/png": {}, "image/svg+xml": {}}}}
# Succeeded runs never change, so a browser may keep a figure; a day bounds the damage if a
# renderer change alters a figure under the same URL.
_CACHE_CONTROL = "private, max-age=86400"


@router.get("/v1/runs/{run_id}/plots/{name}.{fmt}", response_class=Response,
            responses={**_IMAGE, **responses(404, 422)})
def run_plot(run_id: str, name: str, fmt: Literal["png", "svg"],
             ui: Annotated[UiService, Depends(caller_ui)]) -> Response:
    """One plot of a succeeded run.  Nominal runs (with their time history): ``distance``,
    ``velocity``, ``body_rates``, ``attitude``, ``clearance``.  FOSM and Monte Carlo runs:
    ``sensitivity.<output>`` (tornado chart of variance shares); Monte Carlo runs also
    ``histogram.<output>`` (with the FOSM +-3 sigma band).  ``<output>`` is one of
    relative_velocity_m_s, relative_distance_m, body_rate_deg_s.ongoing, body_rate_deg_s.spent,
    gap_m.  404 for an unknown run, a run that has not succeeded, or a plot it does not have."""
    return Response(ui.run_plot(run_id, name, fmt), media_type=MEDIA[fmt],
                    headers={"Cache-Control": _CACHE_CONTROL})


@router.get("/v1/compare/plots/{name}.{fmt}", response_class=Response, tags=["compare"],
            responses={**_IMAGE, **responses(404, 422)})
def compare_plot(
    name: str,
    fmt: Literal["png", "svg"],
    ui: Annotated[UiService, Depends(caller_ui)],
    run_id: Annotated[list[str], Query(min_length=2, max_length=MAX_COMPARE,
                                       description="two or more ids of succeeded nominal runs")],
) -> Response:
    """The time histories of several nominal runs overlaid: ``distance``, ``velocity``,
    ``body_rates`` or ``clearance``."""
    return Response(ui.compare_plot(run_id, name, fmt), media_type=MEDIA[fmt],
                    headers={"Cache-Control": _CACHE_CONTROL})


@router.get("/v1/runs/{run_id}/clearance/scene", response_model=ClearanceScene, tags=["runs"],
            responses=responses(404))
def clearance_scene(run_id: str, ui: Annotated[UiService, Depends(caller_ui)]) -> Response:
    """Both bodies' envelopes at the moment of minimum clearance as triangle meshes posed in the
    CBI frame (eqs 9-10), metres, with each shape's name, the witness points and the distance
    (``sepengine.scene.ClearanceScene``): what the run page's 3-D view draws.  Curved shapes are
    tessellated to 1 mm (each shape states its bound); meshes are as given.  404 for an unknown
    run, a run that has not succeeded, or one that is not a nominal run of a case with envelopes."""
    return Response(ui.run_scene(run_id), media_type="application/json",
                    headers={"Cache-Control": _CACHE_CONTROL})
