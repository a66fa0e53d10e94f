"""Eqs (21)-(22) on synthetic functions (no engine): exactness where the method is exact, and the
paper's post-processing of its own Table 4."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sepengine import statistics as S


def test_linear_function_of_independent_normals_is_exact() -> None:
    # Psi = a . x + b with x_i ~ N(mu_i, sigma_i^2): E = a . mu + b, Var = sum a_i^2 sigma_i^2 exactly.
    rng = np.random.default_rng(7)
    a = rng.normal(size=(6, 3))  # 3 outputs of 6 parameters
    b = rng.normal(size=3)
    mu = rng.normal(size=6) * 10.0
    sigma = np.abs(rng.normal(size=6)) + 0.1
    calls = []

    def f(x: np.ndarray) -> np.ndarray:
        calls.append(x.shape[0])
        return x @ a + b

    r = S.fosm(f, mu, sigma)
    assert calls == [2 * 6 + 1]  # one batched call of 2n+1 points
    np.testing.assert_allclose(r.mean, mu @ a + b, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(r.variance, (a**2).T @ sigma**2, rtol=1e-10)
    np.testing.assert_allclose(r.derivative, a.T, rtol=1e-9)


def test_quadratic_mean_is_exact_with_h_equal_sigma() -> None:
    # Psi = sum c_i x_i^2: E = sum c_i (mu_i^2 + sigma_i^2); the central second difference is exact.
    c = np.array([1.0, -2.0, 0.5])
    mu = np.array([1.0, 3.0, -2.0])
    sigma = np.array([0.1, 0.5, 2.0])
    r = S.fosm(lambda x: (x**2) @ c, mu, sigma)
    assert r.mean[0] == pytest.approx(float(c @ (mu**2 + sigma**2)), rel=1e-12)
    # eq (22) keeps only the linear term: Var = sum (2 c_i mu_i)^2 sigma_i^2
    assert r.variance[0] == pytest.approx(float(((2 * c * mu) ** 2) @ sigma**2), rel=1e-10)


def test_undispersed_parameter_contributes_nothing() -> None:
    r = S.fosm(lambda x: x @ np.array([[2.0], [3.0]]), [1.0, 1.0], [0.5, 0.0])
    assert r.variance[0] == pytest.approx(1.0)
    assert r.terms[0, 1] == 0.0


def test_sensitivity_shares_sum_to_one_and_are_ranked() -> None:
    from sepengine.batch import Parameter

    params = [Parameter(f"p{i}", 0.0, s, "normal", 3 * s, "") for i, s in enumerate((1.0, 3.0, 2.0))]
    r = S.fosm(lambda x: x.sum(axis=1), [0.0, 0.0, 0.0], [p.sigma for p in params])
    ranked = S.sensitivity(r.terms[0], float(r.variance[0]), params)
    assert [e["parameter"] for e in ranked] == ["p1", "p2", "p0"]
    assert sum(e["variance_share"] for e in ranked) == pytest.approx(1.0)
    assert ranked[0]["variance_share"] == pytest.approx(9.0 / 14.0)


# The paper's Table 4 (expected value, standard deviation) of the 24 dof.
TABLE4 = {
    "ongoing": {"v_x_m_s": (1.37196, 0.01089), "v_y_m_s": (-0.28197, 0.05270), "v_z_m_s": (0.4754, 0.00373),
                "x_m": (0.10321, 0.00102), "y_m": (-0.01211, 0.00012), "z_m": (4.36191, 0.00173),
                "r_deg_s": (1.49115, 1.0214), "q_deg_s": (0.06009, 0.11469), "p_deg_s": (0.02311, 0.01022)},
    "spent": {"v_x_m_s": (1.36914, 0.00609), "v_y_m_s": (-0.16397, 0.02479), "v_z_m_s": (-0.49118, 0.00282),
              "x_m": (0.10321, 0.00092), "y_m": (-0.01219, 0.00012), "z_m": (-2.18456, 0.05),
              "r_deg_s": (0.06419, 0.66693), "q_deg_s": (-0.04549, 0.02467), "p_deg_s": (-0.00173, 0.00587)},
}


def test_postprocessing_reproduces_the_papers_body_rates_from_its_table4() -> None:
    mean = {f"{b}.{k}": v[0] for b, d in TABLE4.items() for k, v in d.items()}
    var = {f"{b}.{k}": v[1] ** 2 for b, d in TABLE4.items() for k, v in d.items()}
    pp = S.postprocessed(mean, var)
    # Sec. 4: expected 1.49762 / 1.02737 deg/s, maximum (E + 3 sigma) 4.55899 / 2.65991 deg/s
    for body, e, mx in (("ongoing", 1.49762, 4.55899), ("spent", 1.02737, 2.65991)):
        m, v = pp[f"body_rate_deg_s.{body}"]
        assert m == pytest.approx(e, rel=2e-3)
        assert m + 3 * math.sqrt(v) == pytest.approx(mx, rel=2e-3)
    # v_R, d_R bands: the widths (6 sigma) follow from Table 4; the paper's means differ in the
    # 3rd-4th digit (0.97556 vs 0.97488, 6.54647 vs 6.54609), recorded in docs/statistics.md.
    m, v = pp["relative_velocity_m_s"]
    assert 6 * math.sqrt(v) == pytest.approx(1.00023 - 0.94954, rel=5e-3)
    assert m == pytest.approx(0.97488, rel=2e-3)
    m, v = pp["relative_distance_m"]
    assert 6 * math.sqrt(v) == pytest.approx(6.69618 - 6.39599, rel=1e-3)
    assert m == pytest.approx(6.54609, rel=1e-4)


def test_norm_postprocess_at_zero_mean_is_undefined() -> None:
    e, v = S.norm_postprocess(np.zeros(3), np.ones(3))
    assert math.isnan(e) and math.isnan(v)
