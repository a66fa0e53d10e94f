"""The FastAPI application factory.  ``create_app`` builds one app around one Settings/Database
pair; the module-level ``app`` (for ``uvicorn app.main:app``) reads its settings from SEP_*."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI

from sepengine import __version__

from . import problems, ui
from .db import Database
from .dependencies import Services
from .middleware import BodySizeLimit
from .routers import cases, health, plots, reports, runs
from .services import CaseService, HealthService, RunService
from .settings import Settings

DESCRIPTION = """Separation-dynamics analyses (Jeyakumar & Nageswara Rao 2006) as a service.

Store a case, submit runs (nominal, FOSM or Monte Carlo) that worker processes execute from a
database-backed queue, poll them, read results and time histories, and compare runs.  Units are
SI (angles in degrees) and carried in every field name.  Errors are RFC 9457 problem documents.
"""


def create_app(settings: Settings | None = None, database: Database | None = None) -> FastAPI:
    """Build the app.  The database is opened here (and disposed at shutdown when we opened it);
    migrations are *not* applied here - ``app.serve`` does that once before starting processes."""
    settings = settings or Settings()
    db = database or Database.connect(settings.database_url, sqlite_busy_timeout_ms=settings.sqlite_busy_timeout_ms)

    @asynccontextmanager
    async def lifespan(_app: FastAPI) -> AsyncIterator[None]:
        yield
        if database is None:
            db.dispose()

    app = FastAPI(title="sepengine", version=__version__, description=DESCRIPTION, lifespan=lifespan)
    app.state.services = Services(settings=settings, db=db, cases=CaseService(db), runs=RunService(db, settings),
                                  health=HealthService(db, settings))
    problems.install(app)
    app.include_router(health.router)
    app.include_router(cases.router)
    app.include_router(runs.router)
    app.include_router(plots.router)
    app.include_router(reports.router)
    app.include_router(ui.router)
    app.add_middleware(BodySizeLimit, max_bytes=settings.max_body_bytes)
    return app


def __getattr__(name: str) -> FastAPI:
    """``app.main:app`` for ``uvicorn``, built on first access so importing this module opens no
    database (and creates no ./var directory)."""
    if name == "app":
        instance = create_app()
        globals()["app"] = instance
        return instance
    raise AttributeError(name)
