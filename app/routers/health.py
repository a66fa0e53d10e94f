"""Liveness and readiness probes."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends
from fastapi.responses import JSONResponse

from ..dependencies import Services, app_services
from ..problems import PROBLEM_JSON, TYPE_BASE
from ..schemas import Health, Readiness

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=Health)
def healthz() -> Health:
    """The process is up and serving HTTP."""
    return Health(status="ok")


@router.get("/readyz", response_model=Readiness, responses={503: {
    "description": "Not ready: a problem document whose `checks` member says which check failed",
    "content": {PROBLEM_JSON: {}}}})
def readyz(svc: Annotated[Services, Depends(app_services)]) -> JSONResponse:
    """The database answers, its schema is at the code's migration head, and a worker has sent a
    heartbeat recently (unless SEP_READY_REQUIRES_WORKER=false)."""
    r = svc.health.readiness()
    if r.status == "ready":
        return JSONResponse(r.model_dump())
    body = {"type": TYPE_BASE + "not-ready", "title": "Service not ready", "status": 503,
            "detail": "; ".join(f"{k}: {v}" for k, v in r.checks.items() if v != "ok"), "checks": r.checks}
    return JSONResponse(body, status_code=503, media_type=PROBLEM_JSON)
