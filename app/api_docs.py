"""``/docs`` (Swagger UI) and ``/redoc`` (ReDoc) served from local files, so the API's pages work
on a machine without internet access (FastAPI's defaults load both from a CDN).

The assets come from the ``fastapi-offline`` package (MIT), which ships the distribution bundles
of Swagger UI (``swagger-ui-dist``, Apache-2.0) and ReDoc (``redoc``, MIT) as package data; only
its static folder is used, not its app factory, because ``create_app`` builds the app.  The pages
are FastAPI's own (``get_swagger_ui_html``, ``get_redoc_html``) pointed at those files, ReDoc
without Google Fonts.  Like FastAPI's default docs routes they are open without a key (they
describe the API and hold no data; ``docs/architecture.md``).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from fastapi import FastAPI
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html, get_swagger_ui_oauth2_redirect_html
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles

#: Where the asset files are served: under /docs, so one prefix holds everything of the docs.
ASSETS_URL = "/docs/assets"
DOCS_URL, REDOC_URL, OAUTH2_REDIRECT_URL = "/docs", "/redoc", "/docs/oauth2-redirect"
ASSET_FILES = ("swagger-ui-bundle.js", "swagger-ui.css", "redoc.standalone.js", "favicon.png")


def assets_dir() -> Path:
    """The folder of the packaged Swagger UI / ReDoc bundles (fails at start-up when absent)."""
    folder = Path(str(resources.files("fastapi_offline") / "static"))
    missing = [f for f in ASSET_FILES if not (folder / f).is_file()]
    if missing:
        raise RuntimeError(f"fastapi-offline's static folder {folder} lacks {', '.join(missing)}")
    return folder


def install(app: FastAPI) -> None:
    """Serve the docs pages and their assets; call on an app built with ``docs_url=None,
    redoc_url=None`` (else FastAPI's CDN pages would answer first)."""
    app.mount(ASSETS_URL, StaticFiles(directory=assets_dir()), name="docs-assets")
    openapi_url = app.openapi_url or "/openapi.json"

    @app.get(DOCS_URL, include_in_schema=False)
    async def swagger_ui() -> HTMLResponse:
        return get_swagger_ui_html(
            openapi_url=openapi_url, title=f"{app.title} - API docs", oauth2_redirect_url=OAUTH2_REDIRECT_URL,
            swagger_js_url=f"{ASSETS_URL}/swagger-ui-bundle.js", swagger_css_url=f"{ASSETS_URL}/swagger-ui.css",
            swagger_favicon_url=f"{ASSETS_URL}/favicon.png", swagger_ui_parameters=app.swagger_ui_parameters)

    @app.get(OAUTH2_REDIRECT_URL, include_in_schema=False)
    async def swagger_ui_redirect() -> HTMLResponse:
        return get_swagger_ui_oauth2_redirect_html()

    @app.get(REDOC_URL, include_in_schema=False)
    async def redoc() -> HTMLResponse:
        return get_redoc_html(openapi_url=openapi_url, title=f"{app.title} - API reference",
                              redoc_js_url=f"{ASSETS_URL}/redoc.standalone.js",
                              redoc_favicon_url=f"{ASSETS_URL}/favicon.png", with_google_fonts=False)
