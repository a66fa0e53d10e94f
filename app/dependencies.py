"""FastAPI dependencies: the services built once per app in ``create_app`` (``app.state``)."""

from __future__ import annotations

from dataclasses import dataclass

from fastapi import Request

from .db import Database
from .services import CaseService, HealthService, RunService
from .settings import Settings


@dataclass(frozen=True)
class Services:
    settings: Settings
    db: Database
    cases: CaseService
    runs: RunService
    health: HealthService


def services(request: Request) -> Services:
    svc: Services = request.app.state.services
    return svc
