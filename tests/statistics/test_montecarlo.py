"""Monte Carlo: shard/chunk invariance bit for bit, exact quantiles, seeds, and agreement with FOSM
on near-linear outputs."""

from __future__ import annotations

import numpy as np
import pytest

from sepengine import statistics as S


@pytest.fixture(scope="module")
def fosm(paper_case):
    return S.engine_fosm(paper_case)


@pytest.fixture(scope="module")
def plan(paper_case, fosm):
    # 5 blocks of 256 (the last one short) keep the test fast; the block logic is size-independent.
    return S.plan_montecarlo(paper_case, 1200, seed=20261214, fosm_result=fosm, block_size=256)


@pytest.fixture(scope="module")
def whole(plan):
    return S.finalize(plan, S.run_blocks(plan, 0, plan.blocks))


def test_shards_give_bit_identical_results(plan, whole) -> None:
    parts = [S.run_blocks(plan, 3, 5), S.run_blocks(plan, 0, 1), S.run_blocks(plan, 1, 3)]
    sharded = S.finalize(plan, S.merge(plan, parts))
    assert sharded == whole  # dict equality of Python floats: bit for bit
    one_by_one = S.finalize(plan, S.merge(plan, [S.run_blocks(plan, k, k + 1) for k in range(plan.blocks)][::-1]))
    assert one_by_one == whole


def test_merge_refuses_overlap_and_finalize_refuses_gaps(plan) -> None:
    a = S.run_blocks(plan, 0, 2)
    with pytest.raises(ValueError, match="two partials"):
        S.merge(plan, [a, S.run_blocks(plan, 1, 2)])
    with pytest.raises(ValueError, match="missing"):
        S.finalize(plan, a)


def _all_outputs(plan) -> np.ndarray:
    rows = []
    for k in range(plan.blocks):
        v = S.block_values(plan, k)
        ok, _ = S.dispersion.validity(plan.case, plan.params, v)
        psi, _ = S.engine_outputs(plan.case, plan.params, v[ok], plan.names)
        rows.append(psi)
    return np.concatenate(rows)


def test_statistics_equal_the_pooled_sample(plan, whole) -> None:
    x = _all_outputs(plan)
    assert whole["valid_samples"] == x.shape[0] == plan.samples - whole["invalid_samples"]
    for j, name in enumerate(plan.names):
        s = whole["statistics"][name]
        assert s["lower"] == np.quantile(x[:, j], S.TAIL_P)  # exact order statistics
        assert s["upper"] == np.quantile(x[:, j], 1 - S.TAIL_P)
        assert s["min"] == x[:, j].min() and s["max"] == x[:, j].max()
        assert s["mean"] == pytest.approx(x[:, j].mean(), rel=1e-12, abs=1e-15)
        assert s["std"] == pytest.approx(x[:, j].std(ddof=1), rel=1e-9, abs=1e-15)
        h = whole["histograms"][name]
        assert h["underflow"] + sum(h["counts"]) + h["overflow"] == x.shape[0]


def test_seed_is_stored_and_reproduces(paper_case, fosm, whole) -> None:
    p = S.plan_montecarlo(paper_case, 300, seed=None, fosm_result=fosm, block_size=256)
    assert 0 <= p.seed < 2**63
    again = S.plan_montecarlo(paper_case, 300, seed=p.seed, fosm_result=fosm, block_size=256)
    assert S.run_montecarlo(p) == S.run_montecarlo(again)
    other = S.plan_montecarlo(paper_case, 1200, seed=1, fosm_result=fosm, block_size=256)
    assert S.run_montecarlo(other)["statistics"] != whole["statistics"]


def test_lhs_plan_runs_and_shards(paper_case, fosm) -> None:
    p = S.plan_montecarlo(paper_case, 600, seed=5, sampling="lhs", fosm_result=fosm, block_size=256)
    a = S.finalize(p, S.run_blocks(p, 0, p.blocks))
    b = S.finalize(p, S.merge(p, [S.run_blocks(p, 2, 3), S.run_blocks(p, 0, 2)]))
    assert a == b and a["sampling"] == "lhs"


@pytest.fixture(scope="module")
def agreement(paper_case, fosm):
    p = S.plan_montecarlo(paper_case, 16384, seed=42, fosm_result=fosm)
    return S.run_montecarlo(p)["statistics"]


NEAR_LINEAR = ["relative_distance_m", "relative_velocity_m_s", "gap_m", "ongoing.x_m", "ongoing.y_m", "ongoing.z_m",
               "spent.x_m", "spent.y_m", "spent.z_m", "ongoing.v_z_m_s", "spent.v_z_m_s"]


@pytest.mark.parametrize("name", NEAR_LINEAR)
def test_fosm_agrees_with_montecarlo_on_near_linear_outputs(fosm, agreement, name) -> None:
    # 3 standard errors: a fixed seed makes this deterministic, and a 3-SE miss would be a real
    # disagreement at the 0.3 % level, not noise.
    k = fosm.names.index(name)
    mc = agreement[name]
    assert abs(fosm.result.mean[k] - mc["mean"]) < 3 * mc["mean_se"]
    assert abs(fosm.result.std[k] - mc["std"]) < 3 * mc["std_se"]


def test_block_stream_is_the_spawned_child(plan) -> None:
    # block k's scores come from SeedSequence(seed).spawn(K)[k]: any worker can draw any block alone
    k = 3
    child = np.random.SeedSequence(plan.seed).spawn(plan.blocks)[k]
    lo, hi = plan.block_range(k)
    z = np.random.default_rng(child).standard_normal((hi - lo, len(plan.params)))
    expected = S.dispersion.values_from_scores(plan.params, z)
    np.testing.assert_array_equal(S.block_values(plan, k), expected)


def test_tail_size_covers_the_quantile_interval() -> None:
    for n in (2, 10, 1000, 4096, 1_000_000, 10_000_000):
        k = S.tail_size(n)
        np_ = n * S.TAIL_P
        assert k >= min(n, int(np_ + 1.96 * (np_ * (1 - S.TAIL_P)) ** 0.5) + 2)
