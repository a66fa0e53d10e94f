"""FastAPI dependencies: the services built once per app in ``create_app`` (``app.state``).

``services`` and ``caller_ui`` hand routes those services *bound to the authenticated caller*, so
authentication (401) and ownership (another key's case or run is not found) hold for every route
that reads or writes cases and runs, without each router repeating the rule.  Routes take the UI
service through ``caller_ui``; ``create_app`` refuses to build an app in which a route depends on
the plain, unscoped ``ui_service``.  Only the probes use ``app_services``, unauthenticated."""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, Request

from .auth import Caller, KeyService
from .db import Database
from .exports import export_pool
from .health_service import HealthService
from .services import CaseService, RunService
from .settings import Settings
from .study_service import StudyService
from .ui_service import UiService, ui_service


@dataclass(frozen=True)
class Services:
    settings: Settings
    db: Database
    cases: CaseService
    runs: RunService
    health: HealthService
    keys: KeyService
    studies: StudyService


# The dependencies below do no I/O, so they are coroutines: FastAPI runs a plain ``def``
# dependency in its thread pool, a hop (and GIL hand-over) per dependency per request.
async def app_services(request: Request) -> Services:
    """The app's services, not bound to any caller (health probes only)."""
    svc: Services = request.app.state.services
    return svc


async def services(svc: Annotated[Services, Depends(app_services)], viewer: Caller) -> Services:
    """The app's services acting for the caller (401 without a valid key when one is required)."""
    return dataclasses.replace(svc, cases=svc.cases.as_viewer(viewer), runs=svc.runs.as_viewer(viewer),
                               studies=svc.studies.as_viewer(viewer))


async def caller_ui(request: Request, viewer: Caller) -> UiService:
    """The UI service acting for the caller.  It shares the app's plot cache, which is safe because
    every plot is looked up only after its run was read (and so its visibility checked).  A plot
    not in the cache is drawn by the app's export pool (``app.exports``, issue 17.4), so no route
    runs matplotlib in the API process.  Calls ``ui_service`` directly, not as a dependency: no
    route may depend on it (``app.main``)."""
    ui = ui_service(request)
    bound = copy.copy(ui)  # a copy, not UiService(..., cache=): an empty cache is falsy there
    bound.runs, bound.cases = ui.runs.as_viewer(viewer), ui.cases.as_viewer(viewer)
    bound.renderer = export_pool(request.app.state, request.app.state.services.settings)
    return bound
