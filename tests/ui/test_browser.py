"""The /ui pages in a real browser: headless Chromium (Debian's ``chromium``) driven by Playwright,
against the real service (``python -m app.serve``, no workers) on the seeded database.

Skips with the reason when Playwright or /usr/bin/chromium is missing (fails instead when
SEP_REQUIRE_BROWSER=1, as in CI); Playwright's own browser download is never used
(``executable_path``)."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path
from urllib.parse import urlsplit

import httpx
import pytest
from service.procs import running_server

from .conftest import Seeded

CHROMIUM = Path("/usr/bin/chromium")

# CI sets SEP_REQUIRE_BROWSER=1 (.ci/run installs Chromium): there a missing browser is a failure,
# not a skip, so the browser tests can never silently stop running.
if os.environ.get("SEP_REQUIRE_BROWSER") == "1":
    import playwright.sync_api as sync_api

    if not CHROMIUM.exists():
        raise RuntimeError(f"SEP_REQUIRE_BROWSER=1 but {CHROMIUM} is missing (apt-get install chromium)")
else:
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (pip install playwright)")
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync"]

pytestmark = [
    pytest.mark.skipif(not CHROMIUM.exists(), reason=f"{CHROMIUM} is missing (apt-get install chromium)"),
    pytest.mark.timeout(120),
]

#: Every <img> on the page decoded to a real picture (naturalWidth is 0 for a broken image).
IMAGES_LOADED = "() => [...document.images].every(i => i.complete && i.naturalWidth > 0)"
IMAGE_WIDTHS = "() => [...document.images].map(i => i.naturalWidth)"


@pytest.fixture(scope="module")
def base_url(seeded: Seeded, tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    with running_server(seeded.url, tmp_path_factory.mktemp("serve"), workers=0) as server:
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
    pg.set_default_timeout(30_000)
    yield pg
    ctx.close()


def test_open_the_runs_list(page, seeded: Seeded) -> None:  # type: ignore[no-untyped-def]
    page.goto("/ui")
    assert page.url.endswith("/ui/runs")
    assert page.locator("h1").inner_text() == "Runs"
    rows = page.locator("#runs tbody tr")
    assert rows.count() == 6
    # filter with the form, as a person would
    page.select_option("select[name=method]", "fosm")
    page.click("button:has-text('Apply')")
    page.wait_for_url("**/ui/runs?*method=fosm*")
    assert page.locator("#runs tbody tr").count() == 1
    assert seeded.fosm[:8] in page.locator("#runs tbody").inner_text()


def test_open_a_run_and_its_plots_load(page, seeded: Seeded) -> None:  # type: ignore[no-untyped-def]
    page.goto("/ui/runs?method=nominal&sort=created_at")
    page.click(f"a[href='/ui/runs/{seeded.nominal}']")
    page.wait_for_url(f"**/ui/runs/{seeded.nominal}")
    assert "Metrics" in page.locator("main").inner_text()
    page.wait_for_function(IMAGES_LOADED)
    widths = page.evaluate(IMAGE_WIDTHS)
    assert len(widths) == 5 and all(w > 0 for w in widths)


def test_montecarlo_run_shows_histograms_and_tornados(page, seeded: Seeded) -> None:  # type: ignore[no-untyped-def]
    page.goto(f"/ui/runs/{seeded.montecarlo}")
    page.wait_for_function(IMAGES_LOADED)
    srcs = page.eval_on_selector_all("img", "els => els.map(e => e.getAttribute('src'))")
    assert sum("histogram." in s for s in srcs) == 5 and sum("sensitivity." in s for s in srcs) == 5


def test_compare_two_runs(page, seeded: Seeded, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    page.goto("/ui/runs?method=nominal")
    page.check(f"input[value='{seeded.nominal}']")
    page.check(f"input[value='{seeded.nominal_stiff}']")
    page.click("#compare-button")
    page.wait_for_url("**/ui/compare?*")
    assert page.locator("h1").inner_text() == "Compare 2 runs"
    assert "springs.stiffness_n_per_m.nominal" in page.locator("#case-differences").inner_text()
    assert page.locator("#compare-metrics tr.diff").count() > 0
    # highlighted rows really look different from plain ones
    diff_bg = page.eval_on_selector("#compare-metrics tr.diff td", "e => getComputedStyle(e).backgroundColor")
    assert diff_bg not in ("rgba(0, 0, 0, 0)", "transparent")
    page.wait_for_function(IMAGES_LOADED)
    assert len(page.evaluate(IMAGE_WIDTHS)) == 4
    page.screenshot(path=str(tmp_path / "compare.png"), full_page=True)


def _offline(page) -> list[str]:  # type: ignore[no-untyped-def]
    """Abort every request that is not to the local server, as on a machine without internet;
    returns the list the aborted URLs are appended to."""
    blocked: list[str] = []

    def handle(route) -> None:  # type: ignore[no-untyped-def]
        host = urlsplit(route.request.url).hostname
        if host in ("127.0.0.1", "localhost"):
            route.continue_()
        else:
            blocked.append(route.request.url)
            route.abort()

    page.route("**/*", handle)
    return blocked


def _operations(base_url: str) -> int:
    """Operations of the served OpenAPI document as both UIs list them: once under each tag."""
    spec = httpx.get(base_url + "/openapi.json", timeout=10).json()
    return sum(max(1, len(op.get("tags") or [])) for item in spec["paths"].values()
               for m, op in item.items() if m in ("get", "post", "put", "patch", "delete"))


def test_swagger_ui_renders_the_operations_offline(page, base_url: str, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    blocked = _offline(page)
    page.goto("/docs")
    page.wait_for_selector(".opblock-summary", timeout=30_000)
    n = page.locator(".opblock").count()
    assert n == _operations(base_url) and n >= 10
    assert "sepengine" in page.locator(".info .title").inner_text()
    assert blocked == []  # nothing was even asked of another host
    page.screenshot(path=str(tmp_path / "docs.png"), full_page=False)


def test_redoc_renders_the_operations_offline(page, base_url: str, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    blocked = _offline(page)
    page.goto("/redoc")
    page.wait_for_selector("[id^='operation/']", timeout=30_000)
    assert page.locator("[id^='operation/']").count() == _operations(base_url)
    assert "sepengine" in page.locator("h1").first.inner_text()
    # ReDoc's bundle references one remote logo image ("Powered by"); nothing else may be asked
    assert all(u.startswith("https://cdn.redoc.ly/") for u in blocked), blocked
    page.screenshot(path=str(tmp_path / "redoc.png"), full_page=False)


def test_ui_links_to_the_offline_docs(page) -> None:  # type: ignore[no-untyped-def]
    blocked = _offline(page)
    page.goto("/ui/runs")
    page.click("header nav a:has-text('API docs')")
    page.wait_for_url("**/docs")
    page.wait_for_selector(".opblock-summary", timeout=30_000)
    assert blocked == []


def test_queued_run_page_reloads_and_shows_cancel(page, seeded: Seeded) -> None:  # type: ignore[no-untyped-def]
    page.goto(f"/ui/runs/{seeded.queued}")
    assert page.locator("#cancel-button").is_visible()
    assert page.locator("meta[http-equiv=refresh]").count() == 1
    with page.expect_navigation(timeout=15_000):  # the meta refresh reloads the page by itself
        pass
    page.goto(f"/ui/runs/{seeded.nominal}")
    assert page.locator("#cancel-button").count() == 0 and page.locator("meta[http-equiv=refresh]").count() == 0


def test_compare_page_folds_all_but_the_differing_outputs(page, seeded: Seeded, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    page.goto(f"/ui/compare?run_id={seeded.fosm}&run_id={seeded.montecarlo}")
    assert page.locator("#compare-metrics tbody tr").count() > 0
    assert not page.locator("#compare-same").is_visible()  # folded in a closed <details>
    page.click("#compare-same-details > summary")
    assert page.locator("#compare-same").is_visible()
    page.fill("input[name=threshold]", "50")
    page.click("form.filters button")
    page.wait_for_url("**threshold=50**")
    assert page.locator("#compare-metrics tbody tr").count() > 0
    page.screenshot(path=str(tmp_path / "compare-stat.png"), full_page=True)
