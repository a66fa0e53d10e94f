"""The /ui pages read at a glance (issue 12): outputs by name and unit, grouped; the compare page
leading with the outputs that differ most; a running run's page that reloads itself and cancels."""

from __future__ import annotations

import html as htmllib
import re
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from service.helpers import work_all

from app.auth import KeyService
from app.db import Database, upgrade_to_head
from app.main import create_app
from app.settings import Settings
from app.ui_compare import _score
from sepengine import labels

from .conftest import Seeded, _case


def _text(fragment: str) -> str:
    return re.sub(r"\s+", " ", htmllib.unescape(re.sub(r"<[^>]+>", " ", fragment))).strip()


def _section(html: str, start: str, end: str) -> str:
    i = html.index(start)
    return html[i:html.index(end, i + len(start))]


def _keys(fragment: str) -> list[str]:
    return re.findall(r'<code class="key">([^<]+)</code>', fragment)


# -- names, units, groups --------------------------------------------------------------------------
def test_run_pages_name_outputs_with_units_in_groups(client: TestClient, seeded: Seeded) -> None:
    html = client.get(f"/ui/runs/{seeded.nominal}").text
    table = _section(html, 'id="metrics"', "</table>")
    groups = re.findall(r'<tr class="group"><th colspan="3">([^<]+)</th>', table)
    assert groups[:3] == [labels.SEPARATION, labels.ONGOING, labels.SPENT]
    assert groups == sorted(groups, key=labels.GROUPS.index)
    assert re.search(r"relative velocity v_R \(eq 19\) <code class=\"key\">relative_velocity_m_s</code></td>"
                     r"<td>m/s</td>", table)
    # every row of a group is an output of that group
    for block in table.split('<tr class="group">')[1:]:
        group = re.match(r'<th colspan="3">([^<]+)<', block)[1]  # type: ignore[index]
        assert all(labels.label(k).group == group for k in _keys(block)), group

    html = client.get(f"/ui/runs/{seeded.fosm}").text
    stats = _section(html, "<h2>Statistics</h2>", "</table>")
    keys = _keys(stats)
    assert keys and [labels.group_index(k) for k in keys] == sorted(labels.group_index(k) for k in keys)
    assert "ongoing body rate |omega| <code" in stats
    sens = _section(html, "<h2>Sensitivity", "<h2>")
    assert f"<caption>{htmllib.escape(labels.text('body_rate_deg_s.ongoing'))}</caption>" in sens


def test_plot_captions_and_the_report_use_the_label_table(client: TestClient, seeded: Seeded) -> None:
    html = client.get(f"/ui/runs/{seeded.montecarlo}").text
    caption = htmllib.escape(f"histogram of {labels.text('gap_m')}")
    assert f"<figcaption>{caption} (<a" in html
    report = client.get(f"/v1/runs/{seeded.montecarlo}/report").text
    assert f"<figcaption>{caption}</figcaption>" in report
    assert labels.text("relative_velocity_m_s").split(" (")[0] in report


def test_runs_list_says_its_numbers_are_nominal(client: TestClient) -> None:
    note = _text(_section(client.get("/ui/runs").text, 'id="nominal-note"', "</p>"))
    assert "nominal" in note and "FOSM or Monte Carlo" in note


def test_every_page_links_to_the_api_docs(client: TestClient, seeded: Seeded) -> None:
    for url in ("/ui/runs", f"/ui/runs/{seeded.fosm}", f"/ui/cases/{seeded.case_id}"):
        html = client.get(url).text
        assert 'href="/docs"' in html and 'href="/redoc"' in html, url


# -- compare -------------------------------------------------------------------------------------
def _api_scores(client: TestClient, ids: list[str]) -> dict[str, float | None]:
    from app.schemas import MetricComparison

    api = client.get("/v1/compare", params={"run_id": ids}).json()
    return {m["path"]: _score(MetricComparison.model_validate(m)) for m in api["metrics"]
            if not m["path"].startswith("histograms.")}


@pytest.mark.parametrize("pair", ["nominal", "statistics"])
def test_compare_leads_with_the_outputs_that_differ_most(client: TestClient, seeded: Seeded, pair: str) -> None:
    ids = [seeded.nominal, seeded.nominal_stiff] if pair == "nominal" else [seeded.fosm, seeded.montecarlo]
    scores = _api_scores(client, ids)
    html = client.get("/ui/compare", params={"run_id": ids}).text
    # the first section after the runs table is the differing outputs, then the inputs
    assert html.index("Outputs that differ most") < html.index("Case parameters that differ") \
        < html.index("Everything else")
    top = _keys(_section(html, 'id="compare-metrics"', "</table>"))
    expected = [p for p, s in scores.items() if s is not None and s >= 1e-3 and labels.describe_path(p)[0]]
    assert top and sorted(top) == sorted(expected)
    assert [scores[p] for p in top] == sorted((scores[p] for p in top), reverse=True)  # type: ignore[misc]
    # the header counts what the page holds
    summary = _text(_section(html, 'id="compare-summary"', "</p>"))
    numbers = [int(n) for n in re.findall(r"\b(\d+) (?:numeric|output|differ|other|exist|are)", summary)]
    assert numbers[0] == len(scores) and numbers[1] == len(top), summary
    folded = {name: _keys(_section(html, f'id="{name}-details"', "</details>"))
              for name in ("compare-smaller", "compare-others", "compare-partial", "compare-same")}
    assert numbers[2:] == [len(folded[n]) for n in folded], summary
    assert len(top) + sum(len(v) for v in folded.values()) == len(scores)
    assert sorted(top + [k for v in folded.values() for k in v]) == sorted(scores)
    assert all(scores[p] == 0.0 for p in folded["compare-same"])
    assert all(scores[p] is None for p in folded["compare-partial"])


def test_compare_threshold_moves_rows_between_shown_and_folded(client: TestClient, seeded: Seeded) -> None:
    ids = [seeded.nominal, seeded.nominal_stiff]
    scores = _api_scores(client, ids)
    html = client.get("/ui/compare", params={"run_id": ids, "threshold": "5"}).text
    top = _keys(_section(html, 'id="compare-metrics"', "</table>"))
    smaller = _keys(_section(html, 'id="compare-smaller-details"', "</details>"))
    assert top and all((scores[p] or 0) >= 0.05 for p in top)
    assert smaller and all(0 < (scores[p] or 0) < 0.05 for p in smaller)
    assert 'name="threshold" type="number" min="0" step="any" value="5.0"' in html  # a no-JS form keeps it
    assert len(re.findall(r'<input type="hidden" name="run_id"', html)) == 2
    huge = client.get("/ui/compare", params={"run_id": ids, "threshold": "1e6"}).text
    assert "No output differs by" in huge
    assert client.get("/ui/compare", params={"run_id": ids, "threshold": "-1"}).status_code == 422


# -- a live run: refresh and cancel ------------------------------------------------------------------
def test_a_queued_run_page_reloads_itself_and_a_finished_one_does_not(client: TestClient, seeded: Seeded) -> None:
    live = client.get(f"/ui/runs/{seeded.queued}").text
    assert re.search(r'<meta http-equiv="refresh" content="\d+">', live)
    assert f'<form class="inline" method="post" action="/ui/runs/{seeded.queued}/cancel">' in live
    done = client.get(f"/ui/runs/{seeded.nominal}").text
    assert 'http-equiv="refresh"' not in done and "/cancel" not in done


@pytest.fixture
def fresh(tmp_path: Path) -> Iterator[tuple[TestClient, Database]]:
    """An app on a database of its own: these tests add runs and keys."""
    url = f"sqlite:///{tmp_path / 'cancel.db'}"
    upgrade_to_head(url)
    db = Database.connect(url)
    with TestClient(create_app(Settings(database_url=url, workers=0), db), raise_server_exceptions=False) as c:
        yield c, db
    db.dispose()


def _queued(c: TestClient, headers: dict[str, str] | None = None) -> str:
    r = c.post("/v1/runs", json={"case": _case(), "analysis": {"method": "nominal"}}, headers=headers or {})
    assert r.status_code == 202, r.text
    return str(r.json()["id"])


SAME = {"Origin": "http://testserver"}


def test_cancel_button_cancels_through_the_run_service(fresh: tuple[TestClient, Database]) -> None:
    c, db = fresh
    settings = c.app.state.services.settings  # type: ignore[attr-defined]
    run = _queued(c)
    r = c.post(f"/ui/runs/{run}/cancel", headers=SAME, follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"] == f"/ui/runs/{run}"
    assert c.get(f"/v1/runs/{run}").json()["status"] == "cancelled"
    page = c.get(f"/ui/runs/{run}").text
    assert 'http-equiv="refresh"' not in page and "cancel-button" not in page
    assert c.post(f"/ui/runs/{run}/cancel", headers=SAME, follow_redirects=False).status_code == 303  # idempotent
    # a succeeded run cannot be cancelled: the API's 409, as a page
    done = _queued(c)
    assert dict(work_all(db, settings))[done] == "succeeded"
    again = c.post(f"/ui/runs/{done}/cancel", headers=SAME)
    assert again.status_code == 409 and 'role="alert"' in again.text and "succeeded" in again.text
    assert c.post("/ui/runs/nope/cancel", headers=SAME).status_code == 404


@pytest.mark.parametrize("headers", [{}, {"Origin": "http://evil.example"}, {"Origin": "null"},
                                     {"Referer": "http://evil.example/ui/runs/x"},
                                     {"Origin": "http://testserver.evil.example"}])
def test_cancel_refuses_a_cross_site_form(fresh: tuple[TestClient, Database], headers: dict[str, str]) -> None:
    c, _ = fresh
    run = _queued(c)
    r = c.post(f"/ui/runs/{run}/cancel", headers=headers)
    assert r.status_code == 403 and "Cross-site" in r.text
    assert c.get(f"/v1/runs/{run}").json()["status"] == "queued"


def test_cancel_accepts_a_same_origin_referer(fresh: tuple[TestClient, Database]) -> None:
    c, _ = fresh
    run = _queued(c)
    r = c.post(f"/ui/runs/{run}/cancel", headers={"Referer": f"http://testserver/ui/runs/{run}"},
               follow_redirects=False)
    assert r.status_code == 303 and c.get(f"/v1/runs/{run}").json()["status"] == "cancelled"


def test_cancel_keeps_the_ownership_rules(fresh: tuple[TestClient, Database]) -> None:
    c, db = fresh
    keys = KeyService(db)
    _, alice = keys.create("alice")
    _, bob = keys.create("bob")
    run = _queued(c, {"Authorization": f"Bearer {alice}"})
    assert c.post(f"/ui/runs/{run}/cancel", headers=SAME).status_code == 401  # no key: refused
    r = c.post(f"/ui/runs/{run}/cancel", headers={**SAME, "Authorization": f"Bearer {bob}"})
    assert r.status_code == 404  # another key's run is not found
    assert c.get(f"/v1/runs/{run}", headers={"Authorization": f"Bearer {alice}"}).json()["status"] == "queued"
    r = c.post(f"/ui/runs/{run}/cancel", headers={**SAME, "Authorization": f"Bearer {alice}"},
               follow_redirects=False)
    assert r.status_code == 303


# -- offline API docs ------------------------------------------------------------------------------
@pytest.mark.parametrize("url", ["/docs", "/redoc"])
def test_api_docs_pages_load_only_local_assets(fresh: tuple[TestClient, Database], url: str) -> None:
    c, db = fresh
    KeyService(db).create("alice")  # with keys on, the docs stay open (they describe, they hold no data)
    page = c.get(url)
    assert page.status_code == 200 and "text/html" in page.headers["content-type"]
    refs = re.findall(r'(?:src|href)="([^"]+)"', page.text) + re.findall(r"url: '([^']+)'", page.text)
    assert refs and all(r.startswith("/") for r in refs), refs  # nothing from a CDN or Google Fonts
    assert "fonts.googleapis" not in page.text and "cdn.jsdelivr" not in page.text
    for ref in refs:
        r = c.get(ref)
        assert r.status_code == 200 and len(r.content) > 500, ref
    assert c.get("/docs/assets/../main.py").status_code == 404
    assert "/docs" not in c.get("/openapi.json").json()["paths"]
