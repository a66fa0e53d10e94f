"""Physically impossible Monte Carlo draws: counted and reported under ``reject``, replaced from
the seed under ``resample`` (N valid samples, independent of how the blocks are split)."""

from __future__ import annotations

import numpy as np
import pytest

from sepengine import dispersion
from sepengine import statistics as S
from sepengine.analysis import AnalysisSpec, run_analysis

N = 3 * 1024 + 17  # three blocks and a short one


@pytest.fixture(scope="module")
def plans(paper_case):
    f = S.engine_fosm(paper_case)
    return {pol: S.plan_montecarlo(paper_case, N, 99, "random", f, block_size=1024, invalid_samples=pol)
            for pol in ("reject", "resample")}


def test_reject_counts_what_validity_finds(paper_case, plans) -> None:
    plan = plans["reject"]
    expected = 0
    for k in range(plan.blocks):
        ok, _ = dispersion.validity(paper_case, plan.params, S.block_values(plan, k))
        expected += int(np.count_nonzero(~ok))
    assert expected > 0  # the paper's spent-body inertia tolerances give impossible tensors
    r = S.finalize(plan, S.run_blocks(plan, 0, plan.blocks))
    rej = r["rejected"]
    assert rej["count"] == expected == r["invalid_samples"] and rej["draws"] == N
    assert rej["fraction"] == pytest.approx(expected / N) and rej["policy"] == "reject" and rej["truncated"] is True
    assert rej["reasons"] == {"bodies.spent.inertia_triangle_inequality": expected}
    assert r["valid_samples"] == N - expected
    assert r["statistics"]["relative_velocity_m_s"]["n"] == N - expected
    assert "dropped" in rej["note"] and "truncated" in rej["note"]


def test_resample_keeps_n_valid_samples_and_replaces_only_the_rejected(paper_case, plans) -> None:
    rej, res = plans["reject"], plans["resample"]
    for k in range(res.blocks):
        v0 = S.block_values(rej, k)
        ok0, _ = dispersion.validity(paper_case, rej.params, v0)
        v1, ok1, reasons = S.block_sample(res, k)
        assert ok1.all() and dispersion.validity(paper_case, res.params, v1)[0].all()
        np.testing.assert_array_equal(v1[ok0], v0[ok0])  # accepted draws are the reject plan's draws
        assert reasons.get("rejected", 0) >= np.count_nonzero(~ok0)  # replacements can be rejected too
    r = S.finalize(res, S.run_blocks(res, 0, res.blocks))
    assert r["valid_samples"] == N and r["rejected"]["policy"] == "resample"
    assert r["rejected"]["draws"] == N + r["rejected"]["count"] and r["rejected"]["count"] > 0
    assert r["statistics"]["relative_velocity_m_s"]["n"] == N
    assert "replaced" in r["rejected"]["note"]


def test_resample_is_bit_identical_across_splits(plans) -> None:
    plan = plans["resample"]
    whole = S.finalize(plan, S.run_blocks(plan, 0, plan.blocks))
    parts = [S.run_blocks(plan, 2, 4), S.run_blocks(plan, 0, 1), S.run_blocks(plan, 1, 2)]
    split = S.finalize(plan, S.merge(plan, parts))
    assert split == whole
    restored = S.restore_plan(plan.case, N, plan.seed, plan.sampling, plan.edges, 1024, invalid_samples="resample")
    json_parts = [S.partial_from_json(S.partial_to_json(p)) for p in parts]
    assert S.finalize(restored, S.merge(restored, json_parts)) == whole


def test_analysis_spec_offers_the_policy(paper_case) -> None:
    r = run_analysis(paper_case, AnalysisSpec(method="montecarlo", samples=2000, seed=3, invalid_samples="resample"))
    assert r["valid_samples"] == 2000 and r["rejected"]["policy"] == "resample"
    with pytest.raises(ValueError):
        AnalysisSpec(method="montecarlo", invalid_samples="clip")  # type: ignore[arg-type]


def test_sample_export_regenerates_the_resampled_draws(plans) -> None:
    plan = plans["resample"]
    values, _, _ = S.block_sample(plan, 1)
    cols = S.sample_table(plan, 1024 + 10, 50, outputs_=("relative_velocity_m_s",))
    assert cols["sample"] == list(range(1034, 1084)) and all(cols["valid"])
    for j, p in enumerate(plan.params):
        assert cols[p.path] == [float(v) for v in values[10:60, j]]
