"""The statistics table of the run page and the report: band method, FOSM reliability flags,
rejected Monte Carlo samples, and verdicts read off a flagged FOSM band."""

from __future__ import annotations

import re
from types import SimpleNamespace
from typing import Any

from fastapi.testclient import TestClient

from app.ui import env
from app.ui_service import Limits, StatRow, UiService

from .conftest import Seeded


def test_montecarlo_page_and_report_state_the_rejected_samples(client: TestClient, seeded: Seeded) -> None:
    res = client.get(f"/v1/runs/{seeded.montecarlo}").json()["result"]
    rej = res["rejected"]
    for html in (client.get(f"/ui/runs/{seeded.montecarlo}").text, client.get(f"/v1/runs/{seeded.montecarlo}/report").text):
        note = re.search(r'<p class="rejected" id="rejected-samples">(.*?)</p>', html, re.DOTALL)
        assert note, html[:2000]
        text = " ".join(note.group(1).split())
        assert f"{rej['count']} of {rej['draws']} draws" in text and "truncated" in text
        assert "FOSM reliable?" in html


def test_fosm_page_shows_the_band_method_and_the_flag_column(client: TestClient, seeded: Seeded) -> None:
    html = client.get(f"/ui/runs/{seeded.fosm}").text
    row = re.search(r'<tr[^>]*><td>[^<]*<code class="key">body_rate_deg_s\.spent</code>.*?</tr>', html, re.DOTALL)
    assert row and "norm of Gaussian components" in row.group(0)
    assert "rejected-samples" not in html  # FOSM draws no samples


def test_a_flagged_row_is_tinted_and_says_why() -> None:
    rows = [StatRow("gap_m", 1.0, 1.0, 0.1, 0.7, 1.3, band_method="mean_pm_3sigma", fosm_reliable=True),
            StatRow("clearance.a.min_m", 0.1, 0.1, 0.0, 0.1, 0.1, band_method="mean_pm_3sigma",
                    fosm_reliable=False, fosm_caveat="second-order terms are 40 % of the first-order spread")]
    html = env.get_template("_macros.html").module.statistics_table(rows, "fosm")  # type: ignore[attr-defined]
    flagged = re.search(r'<tr class="flag"><td>[^<]*<code class="key">clearance\.a\.min_m</code>.*?</tr>', str(html), re.DOTALL)
    assert flagged and "second-order terms are 40 %" in flagged.group(0) and "<strong>no</strong>" in flagged.group(0)
    assert re.search(r'<tr><td>[^<]*<code class="key">gap_m</code>', str(html))


def _run(method: str, stats: dict[str, Any]) -> Any:
    return SimpleNamespace(method=method, result={"method": method, "status": "ok", "statistics": stats})


def test_a_verdict_from_a_flagged_fosm_band_carries_the_flag() -> None:
    bad = {"mean": 1.0, "std": 0.3, "lower": 0.1, "upper": 1.9, "fosm_reliable": False, "fosm_caveat": "why"}
    good = {"mean": 1.0, "std": 0.3, "lower": 0.1, "upper": 1.5, "fosm_reliable": True, "fosm_caveat": None}
    stats = {"body_rate_deg_s.ongoing": bad, "body_rate_deg_s.spent": good, "relative_velocity_m_s": good}
    limits = Limits(max_body_rate_deg_s=2.0, min_relative_velocity_m_s=0.05)
    v = {x.name: x for x in UiService.verdicts(_run("fosm", stats), limits)}
    assert v["max_body_rate_deg_s"].passed is True
    assert v["max_body_rate_deg_s"].caveat and "body_rate_deg_s.ongoing: why" in v["max_body_rate_deg_s"].caveat
    assert v["min_relative_velocity_m_s"].caveat is None
    # a Monte Carlo verdict comes from the Monte Carlo points: no FOSM flag
    mc = {k: {kk: vv for kk, vv in s.items() if not kk.startswith("fosm")} for k, s in stats.items()}
    assert all(x.caveat is None for x in UiService.verdicts(_run("montecarlo", mc), limits))
