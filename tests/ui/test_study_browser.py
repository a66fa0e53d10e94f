"""The study pages in a real browser (headless Chromium via Playwright, as tests/ui/test_browser.py:
it skips without Playwright or /usr/bin/chromium, and fails instead when SEP_REQUIRE_BROWSER=1),
against the real service (``python -m app.serve``, no workers; the plots drawn by its export
pool's processes) on a database holding a finished 8-point FOSM study."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from service.procs import running_server

from .test_browser import ARGS, CHROMIUM, IMAGE_WIDTHS, IMAGES_LOADED, sync_api
from .test_study_pages import Studies, seed_studies

pytestmark = [
    pytest.mark.skipif(not CHROMIUM.exists(), reason=f"{CHROMIUM} is missing (apt-get install chromium)"),
    pytest.mark.timeout(300),
]


@pytest.fixture(scope="module")
def studies(tmp_path_factory: pytest.TempPathFactory) -> Studies:
    return seed_studies(f"sqlite:///{Path(tmp_path_factory.mktemp('bstudies')) / 's.db'}")


@pytest.fixture(scope="module")
def base_url(studies: Studies, tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    with running_server(studies.url, tmp_path_factory.mktemp("serve"), workers=0) as server:
        yield server.base_url


@pytest.fixture(scope="module")
def page(base_url: str):  # type: ignore[no-untyped-def]
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        ctx = b.new_context(base_url=base_url, viewport={"width": 1400, "height": 1000})
        pg = ctx.new_page()
        pg.set_default_timeout(60_000)
        yield pg
        ctx.close()
        b.close()


def test_browse_to_a_study_see_its_plots_and_open_a_point(page, studies: Studies, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    page.goto("/ui/runs")
    page.click("header nav a:has-text('Studies')")
    page.wait_for_url("**/ui/studies")
    assert page.locator("#studies tbody tr").count() == 2
    page.click(f"a[href='/ui/studies/{studies.done}']")
    page.wait_for_url(f"**/ui/studies/{studies.done}")
    assert "8 of 8 points finished" in page.locator("#study-status").inner_text()
    assert page.locator("#points tbody tr").count() == 8
    assert "verdict met" in page.locator("#best-point").inner_text()
    page.wait_for_function(IMAGES_LOADED)  # the feasibility map and the response plots, drawn by the pool
    widths = page.evaluate(IMAGE_WIDTHS)
    assert len(widths) >= 2 and all(w > 0 for w in widths)
    page.screenshot(path=str(tmp_path / "study.png"), full_page=True)
    # the best point's link opens that point's run page
    page.click("#best-point a")
    page.wait_for_url("**/ui/runs/*")
    assert "/ cg and stiffness #" in page.locator("h1").inner_text()
    assert "Requirements" in page.locator("main").inner_text()


def test_compare_two_points_like_runs(page, studies: Studies) -> None:  # type: ignore[no-untyped-def]
    page.goto(f"/ui/studies/{studies.done}")
    boxes = page.locator("#points input[type=checkbox]")
    boxes.nth(0).check()
    boxes.nth(1).check()
    page.click("#compare-button")
    page.wait_for_url("**/ui/compare?*")
    assert page.locator("h1").inner_text() == "Compare 2 runs"
    assert "bodies.ongoing.cg_y_m.nominal" in page.locator("#case-differences").inner_text()


def test_cancel_one_point_from_its_run_page(page, studies: Studies, base_url: str) -> None:  # type: ignore[no-untyped-def]
    """A point is a run: its run page's cancel button cancels that point alone (and the button works in a
    browser, which sends the form's Origin only under the pages' same-origin referrer policy)."""
    point = httpx.get(f"{base_url}/v1/studies/{studies.queued}").json()["point_runs"][0]["run_id"]
    page.goto(f"/ui/runs/{point}")
    with page.expect_navigation(wait_until="domcontentloaded"):
        page.click("#cancel-button")
    assert page.url.endswith(f"/ui/runs/{point}"), page.locator("main").inner_text()
    assert "cancelled" in page.locator("dl.facts").inner_text()
    study = httpx.get(f"{base_url}/v1/studies/{studies.queued}").json()
    assert study["status"] == "running" and study["counts"] == {"cancelled": 1, "queued": 1}


def test_cancel_a_queued_study_from_its_page(page, studies: Studies) -> None:  # type: ignore[no-untyped-def]
    page.goto(f"/ui/studies/{studies.queued}")
    assert page.locator("meta[http-equiv=refresh]").count() == 1
    with page.expect_navigation(wait_until="domcontentloaded"):  # the 303 back to the study page
        page.click("#cancel-button")
    assert page.url.endswith(f"/ui/studies/{studies.queued}"), page.locator("main").inner_text()
    assert page.locator("#study-status").inner_text().startswith("cancelled")
    assert page.locator("#cancel-button").count() == 0 and page.locator("meta[http-equiv=refresh]").count() == 0
