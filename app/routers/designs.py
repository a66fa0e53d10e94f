"""/v1/designs: a spring-arrangement design, sugar for ``POST /v1/runs`` with
``analysis.method = "design"`` (the same run: queue, pages, labels, webhooks, client, CLI)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Header, Response, status
from fastapi.exceptions import RequestValidationError
from pydantic import ValidationError

from ..dependencies import Services, services
from ..problems import responses
from ..schemas import DesignCreate, RunOut

router = APIRouter(tags=["runs"])


@router.post("/v1/designs", status_code=status.HTTP_202_ACCEPTED, response_model=RunOut,
             responses={200: {"model": RunOut, "description": "Idempotent replay: the run created earlier "
                              "with this Idempotency-Key"}, **responses(400, 413, 422)})
def submit_design(
    req: DesignCreate,
    response: Response,
    svc: Annotated[Services, Depends(services)],
    idempotency_key: Annotated[str | None, Header(max_length=200, description=(
        "as for POST /v1/runs: the same key with the same body returns the same run"))] = None,
) -> RunOut:
    """Queue a design of a stored case (``case_id``) or an inline ``case``: exactly ``POST
    /v1/runs`` with ``analysis = {method: design, design, requirements, samples, seed}``.  The run's
    ``designed_case_id`` names the new case version once it succeeded."""
    try:
        run = req.run_request()
    except ValidationError as exc:  # a rule of the run the design body did not check: still a 422
        raise RequestValidationError([{**e, "loc": ("body", *e["loc"])} for e in exc.errors()]) from exc
    out, created = svc.runs.submit(run, idempotency_key)
    response.status_code = status.HTTP_202_ACCEPTED if created else status.HTTP_200_OK
    response.headers["Location"] = f"/v1/runs/{out.id}"
    return out
