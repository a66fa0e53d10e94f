"""The FastAPI application factory.  ``create_app`` builds one app around one Settings/Database
pair; the module-level ``app`` (for ``uvicorn app.main:app``) reads its settings from SEP_*."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import APIRouter, Depends, FastAPI
from fastapi.dependencies.models import Dependant

from sepengine import __version__

from . import api_docs, problems, ui
from .auth import KeyService, authenticate, log_keyless_setting
from .db import Database
from .dependencies import Services
from .health_service import HealthService
from .middleware import BodySizeLimit, SecurityHeaders
from .routers import cases, designs, health, plots, reports, runs, studies
from .services import CaseService, RunService
from .settings import Settings
from .study_service import StudyService
from .ui_service import ui_service

DESCRIPTION = """Separation-dynamics analyses (Jeyakumar & Nageswara Rao 2006) as a service.

Store a case, submit runs (nominal, FOSM or Monte Carlo) that worker processes execute from a
database-backed queue, poll them, read results and time histories, and compare runs.  Units are
SI (angles in degrees) and carried in every field name.  Errors are RFC 9457 problem documents.
"""


def create_app(settings: Settings | None = None, database: Database | None = None) -> FastAPI:
    """Build the app.  The database is opened here (and disposed at shutdown when we opened it);
    migrations are *not* applied here - ``app.serve`` does that once before starting processes."""
    settings = settings or Settings()
    db = database or Database.for_settings(settings)

    @asynccontextmanager
    async def lifespan(_app: FastAPI) -> AsyncIterator[None]:
        yield
        exports = getattr(_app.state, "exports", None)  # app.exports: started on the first export
        if exports is not None:
            exports.shutdown()
        if database is None:
            db.dispose()

    # docs_url/redoc_url None: FastAPI's pages load Swagger UI and ReDoc from a CDN; api_docs
    # serves the same pages from packaged files, so they work offline.
    app = FastAPI(title="sepengine", version=__version__, description=DESCRIPTION, lifespan=lifespan,
                  docs_url=None, redoc_url=None)
    api_docs.install(app)
    app.state.services = Services(settings=settings, db=db, cases=CaseService(db), runs=RunService(db, settings),
                                  health=HealthService(db, settings),
                                  keys=KeyService(db, allow_keyless=settings.allow_keyless),
                                  studies=StudyService(db, settings))
    log_keyless_setting(settings.allow_keyless)
    problems.install(app)
    app.include_router(health.router)  # probes stay open: orchestrators call them without a key
    # Every other router authenticates even where a route forgets to ask for the caller.
    authenticated = (cases.router, runs.router, designs.router, studies.router, plots.router, reports.router, ui.router)
    _refuse_unscoped(authenticated)
    for router in authenticated:
        # Each of their operations reads the database (authentication does), so each may answer 503.
        app.include_router(router, dependencies=[Depends(authenticate)], responses=problems.responses(401, 503))
    _document_optional_auth(app)
    app.add_middleware(BodySizeLimit, max_bytes=settings.max_body_bytes)
    app.add_middleware(SecurityHeaders)  # outermost: the body limit's own 413 carries them too
    return app


def _refuse_unscoped(routers: tuple[APIRouter, ...]) -> None:
    """Refuse to build an app in which a route depends on the plain ``ui_service`` (which acts for
    nobody in particular and would show every owner's runs) instead of ``caller_ui``.

    This used to be enforced by ``app.dependency_overrides[ui_service] = caller_ui``, but FastAPI
    rebuilds the dependency tree of *every* request from the endpoints' signatures while any
    override is set (``inspect.signature`` per dependency, about 1 ms of CPU per request here),
    so the rule is now checked once, when the app is built."""
    def uses(d: Dependant) -> bool:
        return any(sub.call is ui_service or uses(sub) for sub in d.dependencies)

    for router in routers:
        for route in router.routes:
            dependant = getattr(route, "dependant", None)
            if isinstance(dependant, Dependant) and uses(dependant):
                raise RuntimeError(f"route {getattr(route, 'path', route)!r} depends on the unscoped "
                                   "app.ui_service.ui_service; depend on app.dependencies.caller_ui instead")


def _document_optional_auth(app: FastAPI) -> None:
    """Each authenticated operation documents "bearer key, or none": a key is required except
    while the service listens on loopback and no key was ever created (``app.auth``), so the OpenAPI
    document must not claim that a request without one is always refused."""
    generate = app.openapi

    def openapi() -> dict[str, Any]:
        schema = generate()  # built once and cached by FastAPI; the edit below is idempotent
        for item in schema.get("paths", {}).values():
            for op in item.values():
                if isinstance(op, dict) and op.get("security") and {} not in op["security"]:
                    op["security"].append({})
        return schema

    app.openapi = openapi  # type: ignore[method-assign]


def __getattr__(name: str) -> FastAPI:
    """``app.main:app`` for ``uvicorn``, built on first access so importing this module opens no
    database (and creates no ./var directory)."""
    if name == "app":
        instance = create_app()
        globals()["app"] = instance
        return instance
    raise AttributeError(name)
