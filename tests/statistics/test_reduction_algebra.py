"""The Monte Carlo reduction on synthetic block outputs (no integration): any split of the blocks
into shards, merged in any order, finalizes to the same numbers bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sepengine import statistics as S


@pytest.fixture(scope="module")
def plan(paper_case):
    return S.plan_montecarlo(paper_case, 40 * 100 + 37, seed=3, block_size=100)


def _outputs(plan, k: int) -> np.ndarray:
    lo, hi = plan.block_range(k)
    rng = np.random.default_rng(k)
    x = rng.lognormal(size=(hi - lo, len(plan.names)))
    x[rng.random(hi - lo) < 0.05] = np.nan  # failed cases carry NaN outputs
    return x


def _partial(plan, a: int, b: int):
    acc = S.empty_partial(plan)
    for k in range(a, b):
        psi = _outputs(plan, k)
        status = np.where(np.isnan(psi[:, 0]), 1, 0)
        S.reduce_block(plan, k, psi, status, {"rejected": 1}, acc)
    return acc


@settings(max_examples=25, deadline=None)
@given(cuts=st.lists(st.integers(1, 40), max_size=6, unique=True), order=st.randoms(use_true_random=False))
def test_any_sharding_is_bit_identical(plan, cuts, order) -> None:
    whole = S.finalize(plan, _partial(plan, 0, plan.blocks))
    bounds = [0, *sorted(cuts), plan.blocks]
    parts = [_partial(plan, a, b) for a, b in zip(bounds[:-1], bounds[1:])]
    order.shuffle(parts)
    assert S.finalize(plan, S.merge(plan, parts)) == whole


def test_reduction_matches_pooled_sample(plan) -> None:
    res = S.finalize(plan, _partial(plan, 0, plan.blocks))
    x = np.concatenate([_outputs(plan, k) for k in range(plan.blocks)])
    assert res["failed_samples"] == {"diverged": int(np.isnan(x[:, 0]).sum())}
    x = x[~np.isnan(x[:, 0])]
    for j, name in enumerate(plan.names[:5]):
        s = res["statistics"][name]
        assert s["lower"] == np.quantile(x[:, j], S.TAIL_P)
        assert s["upper"] == np.quantile(x[:, j], 1 - S.TAIL_P)
        assert s["mean"] == pytest.approx(x[:, j].mean(), rel=1e-13)
        assert s["std"] == pytest.approx(x[:, j].std(ddof=1), rel=1e-11)
