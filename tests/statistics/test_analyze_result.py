"""``statistics.analyze``: the result shape, JSON-readiness, progress and cancellation."""

from __future__ import annotations

import json

import pytest

from sepengine.analysis import AnalysisSpec, Cancelled, run_analysis

MAIN = ["relative_velocity_m_s", "relative_distance_m", "gap_m", "body_rate_deg_s.ongoing", "body_rate_deg_s.spent",
        "ongoing.r_deg_s", "spent.psi_deg"]


def _check_common(r: dict) -> None:
    json.dumps(r, allow_nan=False)  # JSON-ready: no NaN, no numpy types
    for key in ("case", "method", "status", "statistics", "sensitivity", "parameters", "nominal", "comparison"):
        assert key in r
    for name in MAIN:
        assert set(r["statistics"][name]) >= {"mean", "std", "lower", "upper"}
    ranked = r["sensitivity"]["relative_distance_m"]
    shares = [e["variance_share"] for e in ranked]
    assert shares == sorted(shares, reverse=True) and sum(shares) == pytest.approx(1.0)


def test_fosm_result(paper_case) -> None:
    seen = []
    r = run_analysis(paper_case, AnalysisSpec(method="fosm"), progress=seen.append)
    _check_common(r)
    assert r["method"] == "fosm" and r["status"] == "ok" and r["comparison"] is None
    s = r["statistics"]["gap_m"]
    assert s["band_method"] == "mean_pm_3sigma" and s["lower"] == pytest.approx(s["mean"] - 3 * s["std"])
    s = r["statistics"]["relative_distance_m"]  # a norm: the band of |X| for the components' Gaussian
    assert s["band_method"] == "norm_of_gaussian_components"
    assert s["direct"]["lower"] == pytest.approx(s["direct"]["mean"] - 3 * s["direct"]["std"])
    assert all(isinstance(row["fosm_reliable"], bool) for row in r["statistics"].values())
    assert set(r["statistics_postprocessed"]) == {"body_rate_deg_s.ongoing", "body_rate_deg_s.spent",
                                                  "relative_velocity_m_s", "relative_distance_m"}
    assert seen == [1.0]
    # the 2 deg/s (3 sigma) yaw disturbance dominates the spent body's yaw rate
    assert r["sensitivity"]["spent.r_deg_s"][0]["parameter"] == "mission.disturbance_rate_deg_s"


def test_montecarlo_result(paper_case) -> None:
    seen = []
    r = run_analysis(paper_case, AnalysisSpec(method="montecarlo", samples=5000, seed=11), progress=seen.append)
    _check_common(r)
    assert r["seed"] == 11 and r["samples"] == 5000
    assert r["valid_samples"] + r["invalid_samples"] == 5000
    assert r["invalid_samples"] == sum(r["invalid_reasons"].values())  # one reason per rejected sample here
    h = r["histograms"]["relative_velocity_m_s"]
    assert len(h["edges"]) == len(h["counts"]) + 1
    assert seen == sorted(seen) and seen[-1] == 1.0
    row = r["comparison"]["relative_distance_m"]
    assert row["flag"] is False
    # the spent |omega| is near zero, far from linear in its components: the norm band of the
    # components' Gaussian agrees with the MC points, the paper's post-processed route does not
    assert r["comparison"]["body_rate_deg_s.spent"]["flag"] is False
    assert r["fosm"]["statistics"]["body_rate_deg_s.spent"]["fosm_reliable"] is True
    assert set(r["comparison_postprocessed"]) == set(r["fosm"]["statistics_postprocessed"])
    assert r["comparison_postprocessed"]["body_rate_deg_s.spent"]["flag"] is True
    assert r["rejected"]["count"] == r["invalid_samples"] and r["rejected"]["policy"] == "reject"
    assert r["rejected"]["fraction"] == pytest.approx(r["invalid_samples"] / 5000)


def test_seedless_run_stores_its_seed(paper_case) -> None:
    r = run_analysis(paper_case, AnalysisSpec(method="montecarlo", samples=100))
    again = run_analysis(paper_case, AnalysisSpec(method="montecarlo", samples=100, seed=r["seed"]))
    assert again["statistics"] == r["statistics"]


def test_cancel_at_a_checkpoint(paper_case) -> None:
    calls = []

    def cancel() -> bool:
        calls.append(1)
        return len(calls) > 2  # let the FOSM and the first block run

    with pytest.raises(Cancelled):
        run_analysis(paper_case, AnalysisSpec(method="montecarlo", samples=20000, seed=1), should_cancel=cancel)
    assert len(calls) == 3
