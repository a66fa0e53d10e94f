"""Sampling and physical validity of dispersed parameters."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import ndtr

from sepengine import batch, dispersion
from sepengine.batch import Parameter


def test_table_is_the_dispersed_parameters(paper_case) -> None:
    params = dispersion.table(paper_case)
    assert [p.path for p in params] == [p.path for p in batch.parameters(paper_case) if p.sigma > 0]
    assert len(params) == 23
    dist = next(p for p in params if p.path == "mission.disturbance_rate_deg_s")
    assert dist.sigma == pytest.approx(2.0 / 3.0)  # 0 +- 2 deg/s as 3 sigma


def test_latin_hypercube_has_one_sample_per_stratum() -> None:
    rng = np.random.default_rng(3)
    z = dispersion.standard_scores(rng, 500, 4, "lhs")
    strata = np.floor(ndtr(z) * 500).astype(int)
    for j in range(4):
        assert sorted(strata[:, j]) == list(range(500))


def test_random_scores_are_standard_normal() -> None:
    z = dispersion.standard_scores(np.random.default_rng(1), 200_000, 2, "random")
    assert abs(z.mean()) < 0.01 and abs(z.std() - 1.0) < 0.01


def test_uniform_and_normal_values() -> None:
    params = [Parameter("a", 10.0, 2.0, "normal", 6.0, ""), Parameter("b", 5.0, 1.0 / np.sqrt(3), "uniform", 1.0, "")]
    z = dispersion.standard_scores(np.random.default_rng(2), 100_000, 2, "random")
    v = dispersion.values_from_scores(params, z)
    assert v[:, 0].mean() == pytest.approx(10.0, abs=0.05) and v[:, 0].std() == pytest.approx(2.0, rel=0.02)
    assert v[:, 1].min() >= 4.0 and v[:, 1].max() <= 6.0
    assert v[:, 1].std() == pytest.approx(1.0 / np.sqrt(3), rel=0.02)


def test_validity_rejects_unphysical_inertia_and_mass(paper_case) -> None:
    params = dispersion.table(paper_case)
    col = {p.path: i for i, p in enumerate(params)}
    x = np.tile([p.nominal for p in params], (4, 1))
    x[1, col["bodies.spent.ixx_kg_m2"]] = 40000.0  # Iyy + Izz = 36150 < 40000: triangle inequality
    x[2, col["bodies.ongoing.ixy_kg_m2"]] = 800.0  # |Ixy| > sqrt(Ixx Iyy): not positive definite
    x[3, col["bodies.ongoing.mass_kg"]] = -1.0
    ok, reasons = dispersion.validity(paper_case, params, x)
    assert ok.tolist() == [True, False, False, False]
    assert reasons == {"bodies.spent.inertia_triangle_inequality": 1, "bodies.ongoing.inertia_not_positive_definite": 1,
                       "bodies.ongoing.mass_kg<=0": 1, "rejected": 3}


def test_apply_writes_each_parameter(paper_case) -> None:
    params = dispersion.table(paper_case)
    x = np.tile([p.nominal for p in params], (2, 1))
    i = [p.path for p in params].index("springs.stiffness_n_per_m")
    x[1, i] *= 1.02
    arrays = dispersion.apply(batch.pack(paper_case), params, x)
    np.testing.assert_allclose(arrays.springs[1, :, 0], 1.02 * arrays.springs[0, :, 0])
