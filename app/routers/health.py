"""Liveness and readiness probes."""

from __future__ import annotations

import os
from typing import Annotated

from fastapi import APIRouter, Depends, Response
from fastapi.responses import JSONResponse

from ..dependencies import Services, app_services
from ..problems import PROBLEM_JSON, TYPE_BASE
from ..schemas import Health, Readiness

router = APIRouter(tags=["health"])


#: Response header of /healthz naming the API process that answered (``serve`` runs
#: SEP_API_PROCESSES of them on one port), so an operator or a test can tell them apart.
PROCESS_HEADER = "X-Process-Id"


@router.get("/healthz", response_model=Health, responses={200: {"headers": {PROCESS_HEADER: {
    "description": "pid of the API process that answered", "schema": {"type": "integer"}}}}})
async def healthz(response: Response) -> Health:
    """The process is up and serving HTTP."""
    response.headers[PROCESS_HEADER] = str(os.getpid())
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
