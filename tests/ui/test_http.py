"""Plot, report and /ui endpoints over HTTP (TestClient, no browser)."""

from __future__ import annotations

import re

import pytest
from fastapi.testclient import TestClient

from app.ui_service import PlotCache
from sepengine import plots

from .conftest import Seeded

PNG = b"\x89PNG\r\n\x1a\n"


def _problem(r, status: int) -> dict:  # type: ignore[no-untyped-def]
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith("application/problem+json")
    return dict(r.json())


# -- run plots -------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", list(plots.RUN_PLOTS))
def test_nominal_run_plots_png_and_svg(client: TestClient, seeded: Seeded, name: str) -> None:
    png = client.get(f"/v1/runs/{seeded.nominal}/plots/{name}.png")
    assert png.status_code == 200 and png.headers["content-type"] == "image/png"
    assert png.content.startswith(PNG) and len(png.content) > 5000
    svg = client.get(f"/v1/runs/{seeded.nominal}/plots/{name}.svg")
    assert svg.status_code == 200 and svg.headers["content-type"] == "image/svg+xml"
    assert b"<svg" in svg.content[:2000]


@pytest.mark.parametrize("output", plots.MAIN_OUTPUTS)
def test_fosm_has_a_tornado_per_main_output_and_no_histogram(client: TestClient, seeded: Seeded, output: str) -> None:
    r = client.get(f"/v1/runs/{seeded.fosm}/plots/sensitivity.{output}.png")
    assert r.status_code == 200 and r.content.startswith(PNG)
    p = _problem(client.get(f"/v1/runs/{seeded.fosm}/plots/histogram.{output}.png"), 404)
    assert "sensitivity." in p["detail"]  # the detail lists the plots the run does have


@pytest.mark.parametrize("output", plots.MAIN_OUTPUTS)
def test_montecarlo_has_histograms_and_tornados(client: TestClient, seeded: Seeded, output: str) -> None:
    for name in (f"histogram.{output}", f"sensitivity.{output}"):
        r = client.get(f"/v1/runs/{seeded.montecarlo}/plots/{name}.png")
        assert r.status_code == 200 and r.content.startswith(PNG), name


def test_histogram_draws_the_fosm_band_over_the_mc_bins(client: TestClient, seeded: Seeded) -> None:
    result = client.get(f"/v1/runs/{seeded.montecarlo}").json()["result"]
    fig = plots.histogram(result, "relative_velocity_m_s", "x")
    ax = fig.axes[0]
    h = result["histograms"]["relative_velocity_m_s"]
    assert len(ax.patches) >= len(h["counts"])  # the bars (plus the band's patch)
    xs = {round(float(line.get_xdata()[0]), 12) for line in ax.lines}
    f = result["fosm"]["statistics"]["relative_velocity_m_s"]
    assert {round(f["lower"], 12), round(f["upper"], 12), round(f["mean"], 12)} <= xs
    assert "(m/s)" in ax.get_xlabel() and "x" in ax.get_title() and result["case"] in ax.get_title()


@pytest.mark.parametrize("name", ["bogus", "sensitivity.gap_m", "histogram.nope", "distance.extra"])
def test_unknown_plot_name_is_404(client: TestClient, seeded: Seeded, name: str) -> None:
    p = _problem(client.get(f"/v1/runs/{seeded.nominal}/plots/{name}.png"), 404)
    assert name in p["detail"]


def test_runs_without_the_needed_data_are_404(client: TestClient, seeded: Seeded) -> None:
    _problem(client.get("/v1/runs/no-such-run/plots/distance.png"), 404)
    assert "queued" in _problem(client.get(f"/v1/runs/{seeded.queued}/plots/distance.png"), 404)["detail"]
    _problem(client.get(f"/v1/runs/{seeded.nominal_nohistory}/plots/distance.png"), 404)


def test_a_format_other_than_png_or_svg_is_refused(client: TestClient, seeded: Seeded) -> None:
    _problem(client.get(f"/v1/runs/{seeded.nominal}/plots/distance.gif"), 422)


def test_plots_are_cached_by_run_name_and_format(client: TestClient, seeded: Seeded) -> None:
    # the runs in an order no other test asks for, so the first request is a miss
    url, ids = "/v1/compare/plots/clearance.{}", {"run_id": [seeded.nominal_stiff, seeded.nominal]}
    cache = client.app.state.ui_service.cache  # type: ignore[attr-defined]
    hits, misses = cache.hits, cache.misses
    first = client.get(url.format("svg"), params=ids)
    assert (cache.hits, cache.misses) == (hits, misses + 1)
    again = client.get(url.format("svg"), params=ids)
    assert again.content == first.content and (cache.hits, cache.misses) == (hits + 1, misses + 1)
    client.get(url.format("png"), params=ids)
    assert (cache.hits, cache.misses) == (hits + 1, misses + 2)  # another format is another entry


def test_plot_cache_evicts_least_recently_used() -> None:
    cache = PlotCache(max_entries=2, max_bytes=10)
    cache.get_or_render(("a",), lambda: b"1234")
    cache.get_or_render(("b",), lambda: b"1234")
    cache.get_or_render(("a",), lambda: b"unused")  # a is now the most recent
    cache.get_or_render(("c",), lambda: b"1234")
    assert cache.get_or_render(("a",), lambda: b"new") == b"1234" and len(cache) == 2
    assert cache.get_or_render(("b",), lambda: b"new") == b"new"  # b was evicted
    cache.get_or_render(("big",), lambda: b"x" * 9)  # over max_bytes with anything else: only it stays
    assert len(cache) == 1


# -- comparison plots ------------------------------------------------------------------------------
@pytest.mark.parametrize("name", list(plots.COMPARE_PLOTS))
def test_compare_plots_overlay_the_runs(client: TestClient, seeded: Seeded, name: str) -> None:
    r = client.get(f"/v1/compare/plots/{name}.png", params={"run_id": [seeded.nominal, seeded.nominal_stiff]})
    assert r.status_code == 200 and r.content.startswith(PNG)


def test_compare_plot_overlays_one_line_per_run() -> None:
    ts = {"t_s": [0.0, 1.0], "relative_velocity_m_s": [0.0, 1.0]}
    fig = plots.compare_velocity([("a", ts), ("b", ts), ("c", ts)])
    assert [line.get_label() for line in fig.axes[0].lines] == ["a", "b", "c"]


def test_compare_plot_errors(client: TestClient, seeded: Seeded) -> None:
    two = {"run_id": [seeded.nominal, seeded.nominal_stiff]}
    _problem(client.get("/v1/compare/plots/bogus.png", params=two), 404)
    _problem(client.get("/v1/compare/plots/velocity.png", params={"run_id": [seeded.nominal]}), 422)
    p = _problem(client.get("/v1/compare/plots/velocity.png", params={"run_id": [seeded.nominal, seeded.fosm]}), 404)
    assert "fosm" in p["detail"]
    _problem(client.get("/v1/compare/plots/velocity.png", params={"run_id": [seeded.nominal, "nope"]}), 404)


# -- report ----------------------------------------------------------------------------------------
def _verdicts(html: str) -> dict[str, tuple[str, str]]:
    """{limit name: (value cell, verdict)} from the report's verdict table."""
    rows = re.findall(r'<tr class="verdict-\w+"><td><code>(\w+)</code></td><td>.*?</td><td class="n">[^<]*</td>\s*'
                      r'<td class="n">([^<]*)</td><td><strong>(\w+)</strong>', html, re.DOTALL)
    return {name: (value, word) for name, value, word in rows}


def test_report_is_self_contained_with_every_plot(client: TestClient, seeded: Seeded) -> None:
    r = client.get(f"/v1/runs/{seeded.nominal}/report")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    html = r.text
    assert html.count('src="data:image/png;base64,') == len(plots.RUN_PLOTS)
    assert not re.search(r'(src|href)="/', html), "a self-contained report must not link to the service"
    assert "<style>" in html and "Tolerance table" in html and "springs.stiffness_n_per_m" in html


def test_report_verdicts_against_user_limits(client: TestClient, seeded: Seeded) -> None:
    run = client.get(f"/v1/runs/{seeded.nominal}").json()
    rate = max(run["result"]["metrics"]["body_rate_deg_s"].values())
    html = client.get(f"/v1/runs/{seeded.nominal}/report",
                      params={"max_body_rate_deg_s": rate * 0.9, "min_clearance_m": 0.0,
                              "min_relative_velocity_m_s": 100.0}).text
    v = _verdicts(html)
    assert v["max_body_rate_deg_s"] == (f"{rate:.6g}", "FAIL")
    assert v["min_clearance_m"][1] == "PASS"
    assert v["min_relative_velocity_m_s"][1] == "FAIL"
    v = _verdicts(client.get(f"/v1/runs/{seeded.nominal}/report", params={"max_body_rate_deg_s": rate * 1.1}).text)
    assert v == {"max_body_rate_deg_s": (f"{rate:.6g}", "PASS")}


def test_statistical_report_judges_the_band_end(client: TestClient, seeded: Seeded) -> None:
    run = client.get(f"/v1/runs/{seeded.montecarlo}").json()
    st = run["result"]["statistics"]
    upper = max(st["body_rate_deg_s.ongoing"]["upper"], st["body_rate_deg_s.spent"]["upper"])
    html = client.get(f"/v1/runs/{seeded.montecarlo}/report", params={"max_body_rate_deg_s": 2}).text
    assert _verdicts(html)["max_body_rate_deg_s"] == (f"{upper:.6g}", "PASS" if upper <= 2 else "FAIL")
    assert "Results with bands" in html and "FOSM upper" in html
    assert html.count('src="data:image/png;base64,') == 2 * len(plots.MAIN_OUTPUTS)


def test_report_errors(client: TestClient, seeded: Seeded) -> None:
    _problem(client.get("/v1/runs/nope/report"), 404)
    _problem(client.get(f"/v1/runs/{seeded.nominal}/report", params={"max_body_rate_deg_s": "fast"}), 422)
    # a queued run has a report too (inputs and tolerances), with no plots and no results
    r = client.get(f"/v1/runs/{seeded.queued}/report", params={"max_body_rate_deg_s": 2})
    assert r.status_code == 200 and "data:image" not in r.text and "N/A" in r.text


def test_samples_csv_regenerates_the_runs_own_samples(client: TestClient, seeded: Seeded) -> None:
    """The result stores no samples (moments, tails, histograms only); samples.csv regenerates them
    from the stored seed, and they are the ones the run integrated: their mean, extremes and
    rejections reproduce the stored statistics exactly."""
    import csv
    import io
    import math

    result = client.get(f"/v1/runs/{seeded.montecarlo}").json()["result"]
    n = result["samples"]

    def per_sample(v: object) -> bool:  # any list as long as the sample count, at any depth
        if isinstance(v, list):
            return len(v) == n or any(per_sample(x) for x in v)
        return isinstance(v, dict) and any(per_sample(x) for x in v.values())

    assert n == 400 and not per_sample(result)
    r = client.get(f"/v1/runs/{seeded.montecarlo}/samples.csv", params={"limit": n})
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(r.text)))
    assert [int(x["sample"]) for x in rows] == list(range(n))
    v_r = [float(x["relative_velocity_m_s"]) for x in rows if x["valid"] == "True" and x["status"] == "ok"]
    stats = result["statistics"]["relative_velocity_m_s"]
    assert math.fsum(v_r) / len(v_r) == pytest.approx(stats["mean"], rel=1e-12)
    assert min(v_r) == stats["min"] and max(v_r) == stats["max"]
    assert sum(x["valid"] == "False" for x in rows) == result["invalid_samples"]
    part = list(csv.DictReader(io.StringIO(client.get(
        f"/v1/runs/{seeded.montecarlo}/samples.csv", params={"offset": 390, "limit": 50}).text)))
    assert [x["sample"] for x in part] == [x["sample"] for x in rows[390:]] and part == rows[390:]
    _problem(client.get(f"/v1/runs/{seeded.montecarlo}/samples.csv", params={"offset": n}), 422)
    _problem(client.get(f"/v1/runs/{seeded.fosm}/samples.csv"), 404)


# -- /ui pages -------------------------------------------------------------------------------------
def test_ui_is_not_in_the_openapi_schema_but_plots_and_report_are(client: TestClient) -> None:
    paths = client.get("/openapi.json").json()["paths"]
    assert not [p for p in paths if p.startswith("/ui")]
    assert {"/v1/runs/{run_id}/plots/{name}.{fmt}", "/v1/compare/plots/{name}.{fmt}",
            "/v1/runs/{run_id}/report"} <= set(paths)


def test_runs_list_and_filters(client: TestClient, seeded: Seeded) -> None:
    r = client.get("/ui", follow_redirects=True)
    assert r.status_code == 200 and seeded.fosm[:8] in r.text and seeded.nominal[:8] in r.text
    # a GET form sends empty fields: they mean "no filter"
    r = client.get("/ui/runs", params={"method": "fosm", "status": "", "case_id": "", "gap_m_gt": ""})
    assert r.status_code == 200 and seeded.fosm[:8] in r.text and seeded.nominal[:8] not in r.text
    r = client.get("/ui/runs", params={"status": "queued"})
    assert seeded.queued[:8] in r.text and seeded.fosm[:8] not in r.text
    stiff = client.get(f"/v1/runs/{seeded.nominal_stiff}").json()["max_body_rate_deg_s"]
    r = client.get("/ui/runs", params={"method": "nominal", "max_body_rate_deg_s_gt": stiff * 0.999})
    assert seeded.nominal_stiff[:8] in r.text and f'href="/ui/runs/{seeded.nominal}"' not in r.text


def test_runs_list_filters_by_creation_time(client: TestClient, seeded: Seeded) -> None:
    created = client.get(f"/v1/runs/{seeded.queued}").json()["created_at"]  # the newest run
    r = client.get("/ui/runs", params={"created_before": created})
    assert r.status_code == 200 and seeded.nominal[:8] in r.text and f"/ui/runs/{seeded.queued}" not in r.text
    assert client.get("/ui/runs", params={"created_after": "yesterday"}).status_code == 422


def test_runs_list_shows_validation_errors(client: TestClient) -> None:
    r = client.get("/ui/runs", params={"gap_m_gt": "wide"})
    assert r.status_code == 422 and "gap_m_gt" in r.text and 'role="alert"' in r.text


def _walk_pages(client: TestClient, url: str | None) -> list[str]:
    """Run ids of every page, following the 'next page' links."""
    seen: list[str] = []
    while url:
        r = client.get(url)
        assert r.status_code == 200, r.text
        seen += re.findall(r'<a href="/ui/runs/([0-9a-f-]{36})">', r.text)
        m = re.search(r'<a href="([^"]+)" rel="next">', r.text)
        url = m.group(1).replace("&amp;", "&") if m else None
    return seen


def _all_ids(seeded: Seeded) -> list[str]:
    return sorted({seeded.nominal, seeded.nominal_stiff, seeded.nominal_nohistory, seeded.fosm,
                   seeded.montecarlo, seeded.queued})


def test_runs_list_paginates(client: TestClient, seeded: Seeded) -> None:
    seen = _walk_pages(client, "/ui/runs?limit=2&sort=created_at")
    assert len(seen) == len(set(seen)) and sorted(seen) == _all_ids(seeded)


def test_runs_list_paginates_in_the_default_order(client: TestClient, seeded: Seeded) -> None:
    """Regression: the cursors of the default order, -created_at, used to be refused (422)."""
    assert sorted(_walk_pages(client, "/ui/runs?limit=2")) == _all_ids(seeded)


def test_run_page_shows_tables_and_plot_images(client: TestClient, seeded: Seeded) -> None:
    html = client.get(f"/ui/runs/{seeded.montecarlo}").text
    assert "Statistics" in html and "Sensitivity" in html and "FOSM band off?" in html
    srcs = re.findall(r'<img src="([^"]+)"', html)
    assert len(srcs) == 2 * len(plots.MAIN_OUTPUTS)
    for src in srcs:  # every img points at a plot endpoint that answers
        assert client.get(src).status_code == 200, src
    html = client.get(f"/ui/runs/{seeded.nominal}").text
    assert "metrics" in html.lower() and "relative_velocity_m_s" in html
    assert len(re.findall(r'<img src="/v1/runs/[^"]+\.png"', html)) == len(plots.RUN_PLOTS)
    assert client.get("/ui/runs/nope").status_code == 404


def test_case_page_lists_nominal_and_tolerance(client: TestClient, seeded: Seeded) -> None:
    html = client.get(f"/ui/cases/{seeded.case_id}").text
    assert re.search(r"<code>springs.stiffness_n_per_m</code></td><td class=\"n\">9360</td><td class=\"n\">280.8</td>",
                     html), "nominal 9360 N/m with its 3 % tolerance"
    assert client.get("/ui/cases/nope").status_code == 404


def test_compare_page_uses_the_api_comparison(client: TestClient, seeded: Seeded) -> None:
    ids = [seeded.nominal, seeded.nominal_stiff]
    api = client.get("/v1/compare", params={"run_id": ids}).json()
    html = client.get("/ui/compare", params={"run_id": ids}).text
    assert "springs.stiffness_n_per_m.nominal" in html
    differing = [m["path"] for m in api["metrics"] if any(d not in (None, 0.0) for d in m["abs_diff"])]
    assert differing
    for path in differing:  # every differing result is on the page, highlighted (shown or folded)
        assert re.search(rf'<tr class="diff"><td>[^<]*<code class="key">{re.escape(path)}</code>', html), path
    assert len(re.findall(r'<img src="/v1/compare/plots/', html)) == len(plots.COMPARE_PLOTS)
    assert client.get("/ui/compare", params={"run_id": [seeded.nominal]}).status_code == 422
    assert client.get("/ui/compare", params={"run_id": [seeded.nominal, "nope"]}).status_code == 404
