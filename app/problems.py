"""RFC 9457 problem details: every error the API returns is ``application/problem+json`` with
``type``, ``title``, ``status``, ``detail`` (and ``errors`` for validation), never a traceback.

Services raise :class:`Problem` subclasses; ``install`` turns them, FastAPI's request validation
errors and any unexpected exception into problem responses.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field, ValidationError
from sqlalchemy.exc import DBAPIError, InterfaceError, OperationalError
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match

log = logging.getLogger(__name__)

PROBLEM_JSON = "application/problem+json"
TYPE_BASE = "https://sepengine.dev/problems/"

# The engine's validators report "field_name: reason" from a model-level check; the field name
# is moved from the message into the location so clients see e.g. ``bodies.ongoing.mass_kg``.
_FIELD_PREFIX = re.compile(r"^(?:Value error, )?([a-z][a-z0-9_]*): (.+)$", re.DOTALL)


class FieldError(BaseModel):
    field: str = Field(description="dotted path of the offending field in the request, e.g. bodies.ongoing.mass_kg")
    reason: str = Field(description="why the value was refused")


class ProblemDetail(BaseModel):
    """The RFC 9457 body of every error response."""

    type: str
    title: str
    status: int
    detail: str
    instance: str | None = None
    errors: list[FieldError] | None = None


class Problem(Exception):
    """An error with an HTTP status and a stable problem type; raised by services."""

    status: int = 500
    type_name: str = "internal-error"
    title: str = "Internal server error"

    def __init__(self, detail: str, *, errors: Sequence[FieldError] | None = None,
                 headers: dict[str, str] | None = None) -> None:
        super().__init__(detail)
        self.detail = detail
        self.errors = list(errors) if errors is not None else None
        self.headers = headers


class Unauthorized(Problem):
    """No valid API key.  The challenge header tells clients which scheme to use (RFC 6750)."""

    status, type_name, title = 401, "unauthorized", "Authentication required"

    def __init__(self, detail: str) -> None:
        super().__init__(detail, headers={"WWW-Authenticate": 'Bearer realm="sepengine"'})


class NotFound(Problem):
    status, type_name, title = 404, "not-found", "Resource not found"


class Conflict(Problem):
    status, type_name, title = 409, "conflict", "Conflict with the resource's state"


class InvalidRequest(Problem):
    status, type_name, title = 422, "validation-error", "The request is not valid"


class IdempotencyMismatch(Problem):
    status, type_name, title = 422, "idempotency-key-reused", "Idempotency-Key reused with a different request"


class PayloadTooLarge(Problem):
    status, type_name, title = 413, "payload-too-large", "Request body too large"


def field_errors(errors: Iterable[Mapping[str, Any]], prefix: Sequence[str | int] = ()) -> list[FieldError]:
    """Pydantic error dicts -> ``FieldError`` with dotted paths (``prefix`` is prepended)."""
    out: list[FieldError] = []
    for e in errors:
        loc = [*prefix, *e.get("loc", ())]
        msg = str(e.get("msg", "invalid value"))
        m = _FIELD_PREFIX.match(msg)
        if m and e.get("type") == "value_error":
            name, msg = m.group(1), m.group(2)
            if not loc or loc[-1] != name:
                loc.append(name)
        elif msg.startswith("Value error, "):
            msg = msg[len("Value error, "):]
        out.append(FieldError(field=".".join(str(p) for p in loc) or "(body)", reason=msg))
    return out


def from_validation_error(exc: ValidationError, prefix: Sequence[str | int] = ()) -> InvalidRequest:
    errs = field_errors(exc.errors(include_url=False, include_input=False), prefix)
    return InvalidRequest(_summary(errs), errors=errs)


def _summary(errs: list[FieldError]) -> str:
    if not errs:
        return "the request is not valid"
    first = f"{errs[0].field}: {errs[0].reason}"
    return first if len(errs) == 1 else f"{first} (and {len(errs) - 1} more)"


def problem_response(status: int, type_name: str, title: str, detail: str, *, instance: str | None = None,
                     errors: list[FieldError] | None = None, headers: dict[str, str] | None = None,
                     extra: dict[str, Any] | None = None) -> JSONResponse:
    body = ProblemDetail(type=TYPE_BASE + type_name, title=title, status=status, detail=detail,
                         instance=instance, errors=errors).model_dump(exclude_none=True)
    if extra:
        body.update(extra)
    return JSONResponse(body, status_code=status, media_type=PROBLEM_JSON, headers=headers)


def _allowed_methods(request: Request) -> list[str]:
    methods: set[str] = set()
    for route in request.app.router.routes:
        match, _ = route.matches({**request.scope, "method": "__none__"})
        if match != Match.NONE:
            methods |= set(getattr(route, "methods", None) or ())
    return sorted(methods)


def install(app: FastAPI) -> None:
    """Register the handlers that make every error a problem document."""

    @app.exception_handler(Problem)
    async def _problem(request: Request, exc: Problem) -> JSONResponse:
        return problem_response(exc.status, exc.type_name, exc.title, exc.detail, instance=request.url.path,
                                errors=exc.errors, headers=exc.headers)

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError) -> JSONResponse:
        raw = list(exc.errors())
        # FastAPI prefixes locations with where the value came from; the body prefix is noise for
        # clients ("bodies.ongoing.mass_kg" reads better than "body.bodies.ongoing.mass_kg").
        for e in raw:
            loc = tuple(e.get("loc", ()))
            e["loc"] = loc[1:] if loc[:1] == ("body",) else loc
            if e.get("type") == "json_invalid":
                e["msg"] = "the body is not valid JSON: " + str(e.get("ctx", {}).get("error", e.get("msg")))
        errs = field_errors(raw)
        return problem_response(422, InvalidRequest.type_name, InvalidRequest.title, _summary(errs),
                                instance=request.url.path, errors=errs)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        title = _HTTP_TITLES.get(exc.status_code, "HTTP error")
        headers = dict(getattr(exc, "headers", None) or {})
        if exc.status_code == 405:
            # Starlette names only the first route matching the path; list every method it has.
            headers["Allow"] = ", ".join(_allowed_methods(request))
        return problem_response(exc.status_code, f"http-{exc.status_code}", title, str(exc.detail),
                                instance=request.url.path, headers=headers or None)

    @app.exception_handler(DBAPIError)
    async def _database(request: Request, exc: DBAPIError) -> JSONResponse:
        # The database being away (a restart, a failover, a dropped connection, SQLite's lock held
        # past busy_timeout) is the service's temporary state, not a bug: 503 with Retry-After, and
        # a one-line log (a traceback per request would flood the log for the outage's length).
        if isinstance(exc, (OperationalError, InterfaceError)) or exc.connection_invalidated:
            log.warning("database unavailable on %s %s: %s", request.method, request.url.path,
                        type(exc.orig or exc).__name__)
            return problem_response(503, "database-unavailable", "Database unavailable",
                                    "the database cannot be reached right now; retry shortly (a submission "
                                    "with an Idempotency-Key is safe to retry)", instance=request.url.path,
                                    headers={"Retry-After": "1"})
        log.exception("unhandled database error on %s %s", request.method, request.url.path)
        return problem_response(500, Problem.type_name, Problem.title,
                                "the server failed to handle the request; the error was logged",
                                instance=request.url.path)

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return problem_response(500, Problem.type_name, Problem.title,
                                "the server failed to handle the request; the error was logged",
                                instance=request.url.path)


_HTTP_TITLES = {400: "Bad request", 404: "Resource not found", 405: "Method not allowed"}

_RESPONSE_DESCRIPTIONS = {
    400: "Malformed request (e.g. a body that cannot be parsed)",
    401: "No valid API key (send Authorization: Bearer <key>)",
    404: "Not found",
    409: "Conflict",
    413: "Body too large",
    422: "Invalid request (problem with field errors)",
    503: "The database is unavailable for now (restarting, failing over, or its write lock busy past the "
         "timeout); retry after Retry-After seconds (a submission with an Idempotency-Key is safe to retry)",
}

#: Headers documented with a status (a 503 always says when to retry).
_RESPONSE_HEADERS: dict[int, dict[str, Any]] = {
    503: {"Retry-After": {"description": "seconds to wait before retrying", "schema": {"type": "integer"}}},
}


def responses(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses`` entries documenting problem bodies for the given statuses."""
    return {s: {"model": ProblemDetail, "content": {PROBLEM_JSON: {}},
                "description": _RESPONSE_DESCRIPTIONS.get(s, "Error"),
                **({"headers": _RESPONSE_HEADERS[s]} if s in _RESPONSE_HEADERS else {})} for s in statuses}
