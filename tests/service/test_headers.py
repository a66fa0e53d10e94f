"""Security headers (issue 17.7): nosniff and no-referrer on every answer, a script-free
Content-Security-Policy on every HTML and SVG answer (the documentation pages alone may run
their inline bootstrap), and pages whose content the policy does not break."""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path
from urllib.parse import urlsplit

import pytest
from fastapi.testclient import TestClient

from app.db import Database
from app.main import create_app
from app.middleware import DOCS_CSP, REPORT_CSP, SVG_CSP, UI_CSP
from app.settings import Settings

from .helpers import work_all

TEMPLATES = Path(__file__).resolve().parents[2] / "app" / "templates"


@pytest.fixture
def runs(client: TestClient, database: Database, settings: Settings, cheap_case: dict) -> Iterator[dict[str, str]]:
    nominal = client.post("/v1/runs", json={"case": cheap_case, "analysis": {"method": "nominal"}}).json()
    work_all(database, settings)
    yield {"nominal": nominal["id"], "case": nominal["case_id"]}


def _policy(header: str) -> dict[str, list[str]]:
    out = {}
    for part in header.split(";"):
        if part.strip():
            name, *sources = part.split()
            out[name] = sources
    return out


def _no_script(policy: dict[str, list[str]]) -> None:
    script = policy.get("script-src", policy.get("default-src"))
    assert script is not None and ("'none'" in script or script == ["'self'"]), policy
    assert "'unsafe-inline'" not in script and "'unsafe-eval'" not in script, policy


def test_every_kind_of_answer_has_the_headers(client: TestClient, runs: dict[str, str]) -> None:
    rid, cid = runs["nominal"], runs["case"]
    pages = {"/ui/runs": UI_CSP, f"/ui/runs/{rid}": UI_CSP, f"/ui/cases/{cid}": UI_CSP,
             "/ui/runs/no-such-run": UI_CSP,  # the HTML error page too
             f"/v1/runs/{rid}/report": REPORT_CSP, f"/v1/runs/{rid}/plots/distance.svg": SVG_CSP,
             "/docs": DOCS_CSP, "/redoc": DOCS_CSP}
    for url, expected in pages.items():
        r = client.get(url)
        assert r.status_code in (200, 404), (url, r.status_code)
        assert r.headers["x-content-type-options"] == "nosniff", url
        assert r.headers["referrer-policy"] == "no-referrer", url
        assert r.headers["content-security-policy"] == expected, url
        if url not in ("/docs", "/redoc"):
            _no_script(_policy(expected))
    for url in ("/v1/runs", f"/v1/runs/{rid}/plots/distance.png", f"/v1/runs/{rid}/timeseries?format=csv",
                "/healthz", "/v1/runs/nope"):
        r = client.get(url)
        assert r.headers["x-content-type-options"] == "nosniff", url
        assert r.headers["referrer-policy"] == "no-referrer", url
        assert "content-security-policy" not in r.headers, url  # not a document: no policy needed


def test_a_refused_oversized_body_has_the_headers(client: TestClient) -> None:
    r = client.post("/v1/cases", content=b"x" * (300 * 1024), headers={"Content-Type": "application/json"})
    assert r.status_code == 413 and r.headers["x-content-type-options"] == "nosniff"


#: The one script a template may load: the run page's 3-D view, this origin's file, never inline
#: (the page that loads it answers ``VIEWER_CSP``: script-src 'self').
VIEWER_TAG = '<script src="/ui/static/view3d.js" defer></script>'


def test_the_templates_need_no_script() -> None:
    """What lets the /ui and report policies forbid script: no element, handler or URL runs any,
    but the 3-D viewer's own file on the run page."""
    assert VIEWER_TAG in (TEMPLATES / "run.html").read_text()
    for path in TEMPLATES.glob("*.html"):
        text = path.read_text().replace(VIEWER_TAG, "") if path.name == "run.html" else path.read_text()
        assert not re.search(r"<script|\son[a-z]+\s*=|javascript:", text, re.IGNORECASE), path.name


def _resources(html: str) -> list[str]:
    return re.findall(r"""<(?:img|script|link|iframe|source)\b[^>]*?\s(?:src|href)=["']([^"']+)""", html)


def test_the_pages_fetch_only_what_their_policy_allows(client: TestClient, runs: dict[str, str]) -> None:
    rid = runs["nominal"]
    report = client.get(f"/v1/runs/{rid}/report").text
    images = _resources(report)
    assert images and all(u.startswith("data:image/png;base64,") for u in images)  # img-src data: only
    assert "<style>" in report and "<link" not in report  # the inline stylesheet style-src allows
    svg = client.get(f"/v1/runs/{rid}/plots/distance.svg").text
    assert "<script" not in svg and not re.search(r"(?:href|src)=[\"'](?!#|data:)", svg)
    for url in ("/ui/runs", f"/ui/runs/{rid}"):
        for u in _resources(client.get(url).text):
            assert not urlsplit(u).netloc and u.startswith("/"), (url, u)  # same origin: 'self'
    docs = _policy(DOCS_CSP)
    assert not any(src.startswith("http") for v in docs.values() for src in v)  # no outside host at all
    for url in ("/docs", "/redoc"):
        for u in _resources(client.get(url).text):
            assert not urlsplit(u).netloc, (url, u)  # every asset is the service's own


def test_a_header_the_app_sets_itself_is_kept(settings: Settings, database: Database) -> None:
    app = create_app(settings, database)

    @app.get("/custom")
    def custom() -> object:
        from fastapi.responses import HTMLResponse
        return HTMLResponse("<p>x</p>", headers={"Content-Security-Policy": "default-src 'none'"})

    with TestClient(app) as c:
        assert c.get("/custom").headers.get_list("content-security-policy") == ["default-src 'none'"]


def test_user_text_is_escaped_on_every_page(client: TestClient, database: Database, settings: Settings,
                                            cheap_case: dict) -> None:
    """The first wall (the policy is the second): a case named like markup shows as text."""
    evil = '<script>alert(1)</script><img src=x onerror=alert(2)>"\''
    r = client.post("/v1/runs", json={"case": {**cheap_case, "name": evil}, "analysis": {"method": "nominal"}})
    rid, cid = r.json()["id"], r.json()["case_id"]
    work_all(database, settings)
    for url in (f"/ui/runs/{rid}", f"/ui/cases/{cid}", f"/v1/runs/{rid}/report", "/ui/runs"):
        html = client.get(url).text
        assert "<script>alert(1)" not in html and "<img src=x" not in html, url
        if url != "/ui/runs":  # the list shows ids, not names
            assert "&lt;script&gt;alert(1)&lt;/script&gt;" in html, url
