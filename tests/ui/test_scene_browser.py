"""The run page's interactive 3-D view of the envelopes at the minimum clearance (issue 15 item 4)
in a real browser: headless Chromium via Playwright, as tests/ui/test_browser.py (skips without
Playwright or /usr/bin/chromium, fails instead when SEP_REQUIRE_BROWSER=1), against the real
service (``python -m app.serve``, no workers; the scene built by its export pool's process) on a
database holding a nominal run of the envelopes example and one of the plain paper case.

What a person sees: a canvas that draws both bodies in their two colours, which turns when dragged
and zooms with the wheel; no error, nothing fetched from elsewhere, no policy violation; the text
without JavaScript; and no viewer on the page of a run without envelopes."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from service.helpers import work_all
from service.procs import running_server

from app.db import Database, upgrade_to_head
from app.main import create_app
from app.settings import Settings
from sepengine.examples import jeyakumar2006, jeyakumar2006_envelopes

from .test_browser import ARGS, CHROMIUM, _offline, sync_api

pytestmark = [
    pytest.mark.skipif(not CHROMIUM.exists(), reason=f"{CHROMIUM} is missing (apt-get install chromium)"),
    pytest.mark.timeout(600),
]


@dataclass(frozen=True)
class Runs:
    url: str
    envelopes: str
    plain: str


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Runs]:
    url = f"sqlite:///{Path(tmp_path_factory.mktemp('scene')) / 'scene.db'}"
    upgrade_to_head(url)
    settings = Settings(database_url=url, workers=0)
    db = Database.connect(url)
    try:
        plain = jeyakumar2006().model_dump(mode="json")
        plain["integration"] = {**plain["integration"], "step": 0.1}
        with TestClient(create_app(settings, db)) as c:
            # no history: the run has no plots, so its page loads the scene alone (eight plots drawn
            # first by the pool's one process took minutes on a loaded machine)
            ids = [c.post("/v1/runs", json={"case": case, "analysis": {"method": "nominal", "history": history}}
                          ).json()["id"]
                   for case, history in ((jeyakumar2006_envelopes().model_dump(mode="json"), False), (plain, True))]
            done = dict(work_all(db, settings))
            assert all(done[i] == "succeeded" for i in ids), done
        yield Runs(url=url, envelopes=ids[0], plain=ids[1])
    finally:
        db.dispose()


@pytest.fixture(scope="module")
def base_url(runs: Runs, tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    with running_server(runs.url, tmp_path_factory.mktemp("serve"), workers=0) as server:
        yield server.base_url


@pytest.fixture(scope="module")
def browser() -> Iterator[object]:
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        yield b
        b.close()


@pytest.fixture
def page(browser, base_url: str):  # type: ignore[no-untyped-def]
    ctx = browser.new_context(base_url=base_url, viewport={"width": 1400, "height": 1000})
    pg = ctx.new_page()
    pg.set_default_timeout(240_000)  # the first scene starts the export pool's process
    yield pg
    ctx.close()


#: The canvas's pixels, summarised: how many are not the white background, how many are near each
#: body's colour (Okabe-Ito blue and orange, at any shade), and a coarse fingerprint of the image.
PIXELS = """() => {
  const c = document.querySelector('#scene3d canvas');
  const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
  let ink = 0, blue = 0, orange = 0; const cells = new Array(64).fill(0);
  for (let i = 0; i < d.length; i += 4) {
    const r = d[i], g = d[i + 1], b = d[i + 2];
    if (r < 250 || g < 250 || b < 250) {
      ink++;
      const p = i / 4, x = p % c.width, y = Math.floor(p / c.width);
      cells[8 * Math.floor(8 * y / c.height) + Math.floor(8 * x / c.width)]++;
    }
    if (b > 60 && b > r + 40 && b > g) blue++;            // 0,114,178 shaded
    if (r > 60 && r > b + 60 && g > b + 20 && r > g) orange++;  // 230,159,0 shaded
  }
  return {ink, blue, orange, total: d.length / 4, cells};
}"""

FRAME = "() => new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))"


def _watch(page) -> list[str]:  # type: ignore[no-untyped-def]
    """Console errors and uncaught exceptions (a CSP violation is a console error)."""
    errors: list[str] = []
    # the browser's own request for /favicon.ico (the service has none) is not the page's error
    page.on("console", lambda m: errors.append(m.text)
            if m.type == "error" and not (m.location.get("url") or "").endswith("/favicon.ico") else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    return errors


def test_the_viewer_draws_and_turns_when_dragged(page, runs: Runs, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    blocked = _offline(page)
    errors = _watch(page)
    page.goto(f"/ui/runs/{runs.envelopes}", wait_until="domcontentloaded")
    page.wait_for_selector("#scene3d[data-state=ready] canvas")
    page.evaluate(FRAME)
    before = page.evaluate(PIXELS)
    # it draws something: a good part of the canvas is ink, in both bodies' colours
    assert 0.05 * before["total"] < before["ink"] < 0.95 * before["total"], before["ink"]
    assert before["blue"] > 500 and before["orange"] > 500, (before["blue"], before["orange"])
    assert not page.locator(".scene3d-fallback").is_visible()  # the no-script note is hidden
    assert "minimum clearance 12.97 mm" in page.locator("#scene3d figcaption").inner_text()
    canvas = page.locator("#scene3d canvas")
    canvas.scroll_into_view_if_needed()  # the mouse acts within the viewport only
    canvas.screenshot(path=str(tmp_path / "scene-before.png"))
    box = canvas.bounding_box()
    cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(cx, cy)
    page.mouse.down()
    for i in range(1, 11):
        page.mouse.move(cx + 15 * i, cy + 6 * i)
    page.mouse.up()
    page.evaluate(FRAME)
    after = page.evaluate(PIXELS)
    changed = sum(abs(a - b) for a, b in zip(before["cells"], after["cells"]))
    assert changed > 0.05 * before["ink"], changed  # the image turned, not a pixel or two
    canvas.screenshot(path=str(tmp_path / "scene-dragged.png"))

    page.mouse.move(cx, cy)
    page.mouse.wheel(0, -600)  # zoom in about the closest points
    page.evaluate(FRAME)
    zoomed = page.evaluate(PIXELS)
    assert zoomed["cells"] != after["cells"]
    canvas.dblclick()  # back to the first view
    page.evaluate(FRAME)
    assert page.evaluate(PIXELS)["cells"] == before["cells"]
    assert errors == [] and blocked == []


def test_without_javascript_the_text_stays(browser, base_url: str, runs: Runs) -> None:  # type: ignore[no-untyped-def]
    ctx = browser.new_context(base_url=base_url, java_script_enabled=False)
    try:
        pg = ctx.new_page()
        pg.goto(f"/ui/runs/{runs.envelopes}")
        assert pg.locator("#scene3d canvas").count() == 0
        text = pg.locator("#scene3d figcaption").inner_text()
        assert "minimum clearance 12.97 mm" in text and "needs JavaScript" in text
        assert "antenna" in text and "adapter_cone" in text
    finally:
        ctx.close()


def test_a_run_without_envelopes_has_no_viewer(page, runs: Runs) -> None:  # type: ignore[no-untyped-def]
    errors = _watch(page)
    page.goto(f"/ui/runs/{runs.plain}", wait_until="domcontentloaded")
    assert "Metrics" in page.locator("main").inner_text()
    assert page.locator("#scene3d").count() == 0 and page.locator("canvas").count() == 0
    assert page.locator("script").count() == 0
    assert errors == []
