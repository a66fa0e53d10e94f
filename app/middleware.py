"""Pure ASGI middlewares: the request body size limit and the security headers.

``BodySizeLimit``: the body is read (up to the limit) before the app sees it, so an oversized
request gets a 413 problem even when it is sent chunked without a Content-Length; bodies here
are JSON documents of at most a few hundred kilobytes, so buffering them is cheap.

``SecurityHeaders`` (issue 17.7): every answer says ``X-Content-Type-Options: nosniff`` and
``Referrer-Policy: no-referrer``; HTML and SVG answers also carry a Content-Security-Policy that
allows no script, except the API documentation pages (see :data:`DOCS_CSP`).  Escaping is what
keeps injected text inert; the policy is the second wall should an escape ever be missed.
Pure ASGI rather than ``BaseHTTPMiddleware``, which would run every response through a task and
a memory stream (and buffer nothing less for streamed exports).
"""

from __future__ import annotations

import json

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from .problems import PROBLEM_JSON, TYPE_BASE, PayloadTooLarge, ProblemDetail

#: The /ui pages: their stylesheet, plot images and form targets are all this origin's.
UI_CSP = ("default-src 'self'; script-src 'none'; object-src 'none'; base-uri 'none'; form-action 'self'; "
          "frame-ancestors 'none'")
#: A run page with the 3-D clearance view (``app.ui.run_page`` sets it): the /ui policy plus this
#: origin's scripts - the one file ``/ui/static/view3d.js`` - and never an inline one or eval.
VIEWER_CSP = UI_CSP.replace("script-src 'none'", "script-src 'self'")
#: The report is one self-contained file: an inline stylesheet and PNG plots as data: URIs, nothing
#: fetched, no forms, no script.
REPORT_CSP = ("default-src 'none'; style-src 'unsafe-inline'; img-src data:; base-uri 'none'; "
              "form-action 'none'; frame-ancestors 'none'")
#: A matplotlib SVG: an inline <style> element, nothing else (an SVG opened directly can run script).
SVG_CSP = "default-src 'none'; style-src 'unsafe-inline'; img-src data:"
#: /docs and /redoc: Swagger UI and ReDoc start from an inline <script> block that embeds the
#: schema's URL, so the only pages where inline script runs are these, which render no user data
#: from the HTML itself.  Their assets are served from /docs/assets (app/api_docs.py), so nothing
#: outside the service is allowed (ReDoc's bundled remote logo is blocked, and the page renders
#: without it).  ReDoc's search runs in a blob: worker.
DOCS_CSP = ("default-src 'self'; script-src 'self' 'unsafe-inline'; style-src 'self' 'unsafe-inline'; "
            "font-src 'self' data:; img-src 'self' data:; worker-src 'self' blob:; object-src 'none'; "
            "base-uri 'none'; frame-ancestors 'none'")
DOCS_PATHS = frozenset({"/docs", "/redoc", "/docs/oauth2-redirect"})

_ALWAYS = ((b"x-content-type-options", b"nosniff"), (b"referrer-policy", b"no-referrer"))


def content_security_policy(path: str, content_type: str) -> str | None:
    """The policy of an answer with this path and media type; None for non-document answers
    (JSON, CSV, PNG, CSS), which a browser does not render as a page that could run script."""
    media = content_type.split(";", 1)[0].strip().lower()
    if media == "image/svg+xml":
        return SVG_CSP
    if media != "text/html":
        return None
    if path in DOCS_PATHS:
        return DOCS_CSP
    if path.startswith("/v1/runs/") and path.endswith("/report"):
        return REPORT_CSP
    return UI_CSP


class SecurityHeaders:
    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        path = scope.get("path", "")

        async def send_with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = list(message.get("headers", ()))
                names = {k.lower() for k, _ in headers}
                headers.extend(h for h in _ALWAYS if h[0] not in names)
                if b"content-security-policy" not in names:
                    ctype = next((v for k, v in headers if k.lower() == b"content-type"), b"")
                    csp = content_security_policy(path, ctype.decode("latin-1"))
                    if csp is not None:
                        headers.append((b"content-security-policy", csp.encode()))
                message = {**message, "headers": headers}
            await send(message)

        await self.app(scope, receive, send_with_headers)


class BodySizeLimit:
    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = dict(scope.get("headers") or []).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > self.max_bytes:
            await self._refuse(scope, send)
            return
        chunks: list[bytes] = []
        size = 0
        while True:
            message = await receive()
            if message["type"] == "http.disconnect":
                return
            body = message.get("body", b"")
            size += len(body)
            if size > self.max_bytes:
                await self._refuse(scope, send)
                return
            chunks.append(body)
            if not message.get("more_body", False):
                break
        sent = False

        async def replay() -> Message:
            nonlocal sent
            if not sent:
                sent = True
                return {"type": "http.request", "body": b"".join(chunks), "more_body": False}
            return await receive()

        await self.app(scope, replay, send)

    async def _refuse(self, scope: Scope, send: Send) -> None:
        body = json.dumps(ProblemDetail(
            type=TYPE_BASE + PayloadTooLarge.type_name, title=PayloadTooLarge.title, status=413,
            detail=f"the request body exceeds {self.max_bytes} bytes", instance=scope.get("path"),
        ).model_dump(exclude_none=True)).encode()
        await send({"type": "http.response.start", "status": 413,
                    "headers": [(b"content-type", PROBLEM_JSON.encode()),
                                (b"content-length", str(len(body)).encode()), (b"connection", b"close")]})
        await send({"type": "http.response.body", "body": body})
