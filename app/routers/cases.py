"""/v1/cases: store and read immutable separation cases."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Header, Query, Response, status

from ..dependencies import Services, services
from ..problems import responses
from ..queries import LABEL_FILTER_DOC, MAX_PAGE, LabelFilter, label_pairs
from ..schemas import MAX_LABELS, CaseCreate, CaseOut, CasePage

router = APIRouter(prefix="/v1/cases", tags=["cases"])


@router.post("", status_code=status.HTTP_201_CREATED, response_model=CaseOut,
             responses={200: {"model": CaseOut, "description": "Idempotent replay: the case stored earlier "
                              "with this Idempotency-Key"}, **responses(400, 413, 422)})
def create_case(
    case: CaseCreate,
    response: Response,
    svc: Annotated[Services, Depends(services)],
    parent_id: Annotated[str | None, Query(description="id of the case this one is a new version of")] = None,
    idempotency_key: Annotated[str | None, Header(max_length=200, description=(
        "makes the request safe to retry: the same key with the same body (and parent_id) returns the same "
        "case (200); with a different one it is refused (422)"))] = None,
) -> CaseOut:
    """Store a case (the body is a SeparationCase, with optional ``labels``).  Cases never change:
    a new version is a new case whose ``parent_id`` names the old one."""
    out, created = svc.cases.create(case.case_only(), parent_id, idempotency_key, case.labels)
    response.status_code = status.HTTP_201_CREATED if created else status.HTTP_200_OK
    response.headers["Location"] = f"/v1/cases/{out.id}"
    return out


@router.get("", response_model=CasePage, responses=responses(422))
def list_cases(
    svc: Annotated[Services, Depends(services)],
    limit: Annotated[int, Query(ge=1, le=MAX_PAGE, description="page size")] = 50,
    cursor: Annotated[str | None, Query(description="next_cursor of the previous page")] = None,
    label: Annotated[list[LabelFilter] | None, Query(max_length=MAX_LABELS, description=LABEL_FILTER_DOC)] = None,
) -> CasePage:
    """Cases, oldest first, keyset-paginated."""
    return svc.cases.list(limit, cursor, label_pairs(label))


@router.get("/{case_id}", response_model=CaseOut, responses=responses(404))
def get_case(case_id: str, svc: Annotated[Services, Depends(services)]) -> CaseOut:
    return svc.cases.get(case_id)
