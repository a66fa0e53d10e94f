"""The label table (sepengine.labels) names every key the engine emits: the outputs of a FOSM and
a Monte Carlo result, the nominal report's metrics and states, and the time-history columns."""

from __future__ import annotations

from typing import Any

import pytest

from sepengine import labels
from sepengine.analysis import AnalysisSpec, run_analysis
from sepengine.examples import jeyakumar2006

pytestmark = pytest.mark.timeout(900)


def _leaves(obj: Any, prefix: str = "") -> list[str]:
    if isinstance(obj, dict):
        return [k for key, v in obj.items() for k in _leaves(v, f"{prefix}{key}.")]
    return [prefix[:-1]]


@pytest.fixture(scope="module")
def emitted() -> dict[str, list[str]]:
    case = jeyakumar2006().model_copy(deep=True)
    case.integration.step = 0.1  # the keys do not depend on the step; a coarse one is fast
    nominal = run_analysis(case, AnalysisSpec(method="nominal"))
    fosm = run_analysis(case, AnalysisSpec(method="fosm"))
    mc = run_analysis(case, AnalysisSpec(method="montecarlo", samples=64, seed=3))
    assert case.critical_pairs, "the paper's case has critical pairs: their keys must be checked too"
    return {
        "metrics": _leaves(nominal["metrics"]),
        "final_state": _leaves(nominal["final_state"]),
        "release_state": ["at_release." + k for k in _leaves(nominal["release_state"])],
        "timeseries": list(nominal["timeseries"]),
        "fosm outputs": list(fosm["nominal"]) + list(fosm["statistics"]),
        "montecarlo outputs": list(mc["statistics"]) + list(mc["histograms"]),
    }


def test_every_key_the_engine_emits_has_a_label(emitted: dict[str, list[str]]) -> None:
    missing = {where: [k for k in keys if labels.lookup(k) is None] for where, keys in emitted.items()}
    assert not any(missing.values()), missing
    for keys in emitted.values():
        for k in keys:
            lab = labels.label(k)
            assert lab.group in labels.GROUPS and lab.group != labels.OTHER, k
            assert lab.name and lab != labels.fallback(k) and lab.name != k, (k, lab.name)


def test_units_agree_with_the_unit_in_the_key(emitted: dict[str, list[str]]) -> None:
    for keys in emitted.values():
        for k in keys:
            lab = labels.label(k)
            if k.endswith("_m") and not k.endswith("_min_m"):
                assert lab.unit == "m", k
            if k.endswith("_deg_s") or k.startswith(("body_rate_deg_s.", "at_release.body_rate_deg_s.")):
                assert lab.unit == "deg/s", k
            if k.endswith("_s") and not k.endswith(("_m_s", "_deg_s")):
                assert lab.unit == "s", k


def test_groups_split_the_bodies(emitted: dict[str, list[str]]) -> None:
    assert labels.label("body_rate_deg_s.ongoing").group == labels.ONGOING
    assert labels.label("spent.v_x_m_s").group == labels.SPENT
    assert labels.label("relative_velocity_m_s").group == labels.SEPARATION
    assert labels.label("clearance.interface_rim_0deg.min_m").group == labels.CRITICAL
    assert labels.label("critical_points.interface_rim_0deg.min_m") == labels.label(
        "clearance.interface_rim_0deg.min_m")
    grouped = labels.grouped(emitted["fosm outputs"])
    order = [g for g, _ in grouped]
    assert order == sorted(order, key=labels.GROUPS.index) and len(order) == len(set(order))
    assert grouped[0][1][:2] == [k for k in emitted["fosm outputs"] if labels.label(k).group == order[0]][:2]


def test_time_history_headers_are_unique_and_keep_the_key(emitted: dict[str, list[str]]) -> None:
    cols = emitted["timeseries"]
    header = labels.csv_header(cols)
    assert len(set(header)) == len(header)
    assert all(h.endswith(f"[{c}]") for h, c in zip(header, cols, strict=True))
    assert header[cols.index("relative_velocity_m_s")] == "relative velocity v_R (eq 19) (m/s) [relative_velocity_m_s]"


def test_an_unknown_key_falls_back_to_a_readable_label() -> None:
    lab = labels.label("spring_preload_force_n")
    assert (lab.name, lab.unit, lab.group) == ("spring preload force", "N", labels.OTHER)
    assert labels.label("some.new_rate_deg_s").unit == "deg/s"
    assert labels.label("flag").text == "flag"
    assert labels.lookup("spring_preload_force_n") is None


def test_result_paths_are_described_by_section() -> None:
    lab, qual = labels.describe_path("statistics.gap_m.upper")
    assert lab == labels.label("gap_m") and qual == "upper"
    lab, qual = labels.describe_path("fosm.statistics.body_rate_deg_s.spent.lower")
    assert lab == labels.label("body_rate_deg_s.spent") and qual == "FOSM lower"
    lab, qual = labels.describe_path("release_state.spent.q_deg_s")
    assert lab == labels.label("at_release.spent.q_deg_s") and qual == ""
    lab, qual = labels.describe_path("metrics.body_rate_deg_s.spent")
    assert lab == labels.label("body_rate_deg_s.spent") and qual == ""
    lab, _ = labels.describe_path("final_state.ongoing.psi_deg")
    assert lab == labels.label("ongoing.psi_deg")
    assert labels.describe_path("engine.step") == (None, "")
