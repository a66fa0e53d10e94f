"""The FOSM band of a norm output (|omega|, v_R, d_R) from the Gaussian of its components, and the
reliability flags: closed forms for the norm of a Gaussian, the paper's case against Monte Carlo,
and synthetic outputs that must (and must not) be flagged."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.special import ndtr

from sepengine import fosm as F
from sepengine import statistics as S
from sepengine.analysis import AnalysisSpec, run_analysis
from sepengine.batch import Parameter

NORMS = ["body_rate_deg_s.ongoing", "body_rate_deg_s.spent", "relative_velocity_m_s", "relative_distance_m"]
# binomial standard error of the empirical CDF at the tail point of NORM_DRAWS draws
_CDF_SE = math.sqrt(S.TAIL_P * (1 - S.TAIL_P) / F.NORM_DRAWS)


@pytest.mark.parametrize("mu,sigma", [(0.0, 1.0), (0.3, 1.0), (-1.638, 0.671), (5.0, 0.5)])
def test_folded_normal_closed_form(mu: float, sigma: float) -> None:
    # |X| for X ~ N(mu, sigma^2): E|X| = sigma sqrt(2/pi) exp(-mu^2/2sigma^2) + mu (1 - 2 Phi(-mu/sigma)),
    # E|X|^2 = mu^2 + sigma^2, and P(|X| <= q) = Phi((q - mu)/sigma) - Phi((-q - mu)/sigma).
    b = F.norm_of_gaussian(np.array([mu]), np.array([[sigma**2]]))
    mean = sigma * math.sqrt(2 / math.pi) * math.exp(-mu * mu / (2 * sigma * sigma)) + mu * (1 - 2 * ndtr(-mu / sigma))
    std = math.sqrt(mu * mu + sigma * sigma - mean * mean)
    assert b["mean"] == pytest.approx(mean, abs=4 * std / math.sqrt(F.NORM_DRAWS))
    assert b["std"] == pytest.approx(std, rel=5e-3)

    def cdf(q: float) -> float:
        return float(ndtr((q - mu) / sigma) - ndtr((-q - mu) / sigma))

    assert 0.0 <= b["lower"] <= b["upper"]
    assert cdf(b["lower"]) == pytest.approx(S.TAIL_P, abs=4 * _CDF_SE)
    assert cdf(b["upper"]) == pytest.approx(1 - S.TAIL_P, abs=4 * _CDF_SE)


def test_rayleigh_closed_form_and_correlated_singular_covariance() -> None:
    # 2-D isotropic zero mean: |X| is Rayleigh, quantile sigma sqrt(-2 ln(1 - p)); a third component
    # perfectly correlated with the first (singular covariance) must be handled.
    s = 0.7
    b = F.norm_of_gaussian(np.zeros(2), np.eye(2) * s * s)
    for p, q in ((S.TAIL_P, b["lower"]), (1 - S.TAIL_P, b["upper"])):
        exact = s * math.sqrt(-2 * math.log(1 - p))
        assert 1 - math.exp(-q * q / (2 * s * s)) == pytest.approx(p, abs=4 * _CDF_SE), exact
    assert b["mean"] == pytest.approx(s * math.sqrt(math.pi / 2), rel=3e-3)
    a = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0]])  # X3 = X1
    c = F.norm_of_gaussian(np.zeros(3), s * s * a @ a.T)
    assert c["lower"] >= 0.0 and math.isfinite(c["upper"])
    # deterministic: a fixed seed, the same band every time
    assert F.norm_of_gaussian(np.zeros(2), np.eye(2) * s * s) == b


@pytest.fixture(scope="module")
def paper_fosm(paper_case):
    return run_analysis(paper_case, AnalysisSpec(method="fosm"))


def test_paper_case_norm_bands_are_magnitudes_containing_the_nominal(paper_fosm) -> None:
    st = paper_fosm["statistics"]
    for name in NORMS:
        s = st[name]
        assert s["band_method"] == "norm_of_gaussian_components"
        assert 0.0 <= s["lower"] <= s["nominal"] <= s["upper"], (name, s)
        assert s["fosm_reliable"] is True and s["fosm_caveat"] is None
    # the direct route is kept and shows what it got wrong (issue 12: -0.337 ... 3.649, 0.530 ... 0.877)
    assert st["body_rate_deg_s.ongoing"]["direct"]["lower"] < 0.0
    d = st["body_rate_deg_s.spent"]["direct"]
    assert not d["lower"] <= st["body_rate_deg_s.spent"]["nominal"] <= d["upper"]


# 10^6 Monte Carlo of the paper's case (seed 2006, docs/statistics.md): the 0.135 % / 99.865 % points.
MC_1E6 = {"body_rate_deg_s.ongoing": (0.16409, 3.66779), "body_rate_deg_s.spent": (0.17009, 2.16753),
          "relative_velocity_m_s": (0.933575, 0.998829), "relative_distance_m": (6.39761, 6.69709)}


def test_paper_case_norm_bands_match_monte_carlo(paper_case, paper_fosm) -> None:
    # against the 10^6-sample reference within 1 % of the band width, and against a fresh 2*10^4
    # sample run by the comparison's own criterion (10 % of the width plus 3 standard errors)
    for name, (lo, hi) in MC_1E6.items():
        s = paper_fosm["statistics"][name]
        tol = 0.01 * (hi - lo)
        assert abs(s["lower"] - lo) <= tol and abs(s["upper"] - hi) <= tol, (name, s, lo, hi)
    mc = run_analysis(paper_case, AnalysisSpec(method="montecarlo", samples=20_000, seed=5))
    for name in NORMS:
        assert mc["comparison"][name]["flag"] is False, (name, mc["comparison"][name])
        assert mc["fosm"]["statistics"][name]["fosm_reliable"] is True


def _synthetic(fn, x0: np.ndarray, sigma: np.ndarray, names: list[str]) -> S.EngineFosm:
    params = [Parameter(f"p{i}", float(x0[i]), float(sigma[i]), "normal", 3 * float(sigma[i]), "")
              for i in range(x0.shape[0])]
    r = S.fosm(fn, x0, sigma)
    return S.EngineFosm(params, names, r, np.zeros(2 * x0.shape[0] + 1, dtype=np.int64), {})


def test_flags_follow_the_second_order_ratio() -> None:
    x0, sigma = np.array([1.0, 2.0]), np.array([0.1, 0.2])

    def fn(x: np.ndarray) -> np.ndarray:
        lin = 3 * x[:, 0] - x[:, 1]
        mild = lin + 0.05 * (x[:, 0] - 1.0) ** 2  # second order 0.0005 vs first order ~0.36
        strong = (x[:, 0] - 1.0) ** 2 + 0.001 * x[:, 1]  # second order dominates
        pure = (x[:, 1] - 2.0) ** 2  # no first-order spread at all
        const = 0.0 * x[:, 0] + 4.0
        return np.stack([lin, mild, strong, pure, const], axis=1)

    rows = F.reliability(_synthetic(fn, x0, sigma, ["lin", "mild", "strong", "pure", "const"]))
    assert rows["pure"]["fosm_reliable"] is False and rows["pure"]["second_order_ratio"] is None
    assert "all of the spread" in rows["pure"]["fosm_caveat"]
    assert rows["const"]["fosm_reliable"] is True and rows["const"]["second_order_ratio"] == 0.0
    assert rows["lin"]["fosm_reliable"] and rows["lin"]["second_order_ratio"] == pytest.approx(0.0, abs=1e-6)
    assert rows["mild"]["fosm_reliable"]
    assert rows["strong"]["fosm_reliable"] is False
    assert rows["strong"]["second_order_ratio"] > F.SECOND_ORDER_MAX
    assert "second-order" in rows["strong"]["fosm_caveat"]


def test_a_norm_with_linear_components_is_reliable_and_its_band_is_the_gaussians() -> None:
    # |omega| of linear components r = x0, q = x1, p = 0.1 x0 + x1: the norm band is that of the
    # exact component Gaussian, whatever the nonlinearity of the norm itself.
    x0, sigma = np.array([0.05, 0.2]), np.array([0.6, 0.03])
    names = ["ongoing.r_deg_s", "ongoing.q_deg_s", "ongoing.p_deg_s", "body_rate_deg_s.ongoing"]

    def fn(x: np.ndarray) -> np.ndarray:
        comp = np.stack([x[:, 0], x[:, 1], 0.1 * x[:, 0] + x[:, 1]], axis=1)
        return np.concatenate([comp, np.linalg.norm(comp, axis=1)[:, None]], axis=1)

    row = F.reliability(_synthetic(fn, x0, sigma, names))["body_rate_deg_s.ongoing"]
    a = np.array([[1.0, 0.0], [0.0, 1.0], [0.1, 1.0]])
    exact = F.norm_of_gaussian(a @ x0, a @ np.diag(sigma**2) @ a.T)
    assert row["band_method"] == "norm_of_gaussian_components" and row["fosm_reliable"] is True
    assert row["lower"] == pytest.approx(exact["lower"], rel=1e-9)
    assert row["upper"] == pytest.approx(exact["upper"], rel=1e-9)
    # eqs 21-22 on the norm itself: a band above its own nominal (the spent body's failure)
    assert row["lower"] <= row["nominal"] < row["direct"]["lower"]


def test_a_monte_carlo_disagreement_flags_the_fosm_row() -> None:
    fosm_stats = {"a": {"mean": 0.0, "std": 1.0, "lower": -3.0, "upper": 3.0, "fosm_reliable": True,
                        "fosm_caveat": None}}
    mc = {"a": {"mean": 0.0, "std": 1.0, "lower": -1.0, "upper": 6.0, "mean_se": 0.01, "lower_se": 0.01,
                "upper_se": 0.01}}
    cmp = S.compare(fosm_stats, mc)
    assert cmp["a"]["flag"] is True
    out = S.flag_from_comparison(fosm_stats, cmp)
    assert out["a"]["fosm_reliable"] is False and "Monte Carlo" in out["a"]["fosm_caveat"]
    assert fosm_stats["a"]["fosm_reliable"] is True  # the input is not changed


# ----------------------------------------------------------------------------- quadrature (issue 14)

from sepengine import dispersion  # noqa: E402
from sepengine import norm_band as NB  # noqa: E402


def _maxwell_cdf(r: float, s: float) -> float:
    x = r / s
    return float(math.erf(x / math.sqrt(2.0)) - math.sqrt(2.0 / math.pi) * x * math.exp(-0.5 * x * x))


def test_quadrature_meets_the_closed_forms_to_round_off() -> None:
    """Folded normal (1 component), Rayleigh (2, isotropic, zero mean), Maxwell (3): the band
    ends solve the exact CDFs to 1e-9; the means within 1e-6 std, but 2e-3 std for Maxwell (the
    cone point of |X| at a zero mean lies inside the outer variables' rule)."""
    for mu, sigma in [(0.0, 1.0), (0.3, 1.0), (-1.638, 0.671), (5.0, 0.5)]:
        b = NB.norm_band(np.array([mu]), np.array([[sigma**2]]), S.TAIL_P)
        cdf = lambda q: float(ndtr((q - mu) / sigma) - ndtr((-q - mu) / sigma))  # noqa: E731
        assert cdf(b["lower"]) == pytest.approx(S.TAIL_P, abs=1e-9)
        assert cdf(b["upper"]) == pytest.approx(1 - S.TAIL_P, abs=1e-9)
        mean = sigma * math.sqrt(2 / math.pi) * math.exp(-mu * mu / (2 * sigma * sigma)) + mu * (1 - 2 * ndtr(-mu / sigma))
        assert b["mean"] == pytest.approx(mean, abs=1e-6 * b["std"])
    s = 0.7
    b = NB.norm_band(np.zeros(2), np.eye(2) * s * s, S.TAIL_P)
    for p, q in ((S.TAIL_P, b["lower"]), (1 - S.TAIL_P, b["upper"])):
        assert q == pytest.approx(s * math.sqrt(-2 * math.log(1 - p)), rel=1e-9)
    b = NB.norm_band(np.zeros(3), np.eye(3) * s * s, S.TAIL_P)
    assert _maxwell_cdf(b["lower"], s) == pytest.approx(S.TAIL_P, abs=1e-9)
    assert _maxwell_cdf(b["upper"], s) == pytest.approx(1 - S.TAIL_P, abs=1e-9)
    assert b["mean"] == pytest.approx(2 * s * math.sqrt(2 / math.pi), abs=2e-3 * b["std"])
    assert b["std"] == pytest.approx(s * math.sqrt(3 - 8 / math.pi), abs=2e-3 * b["std"])


def _gaussians(paper_case) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    f = F.engine_fosm(paper_case)
    idx = {n: k for k, n in enumerate(f.names)}
    var = dispersion.variances(f.params)
    out = {n: F.component_gaussian(f.result, idx, F.NORM_OUTPUTS[n], var)[:2] for n in NORMS}
    out["near zero, anisotropic"] = (np.array([0.1, 0.0, 0.05]), np.diag([1.0, 0.01, 0.3]))
    out["singular (rank 1)"] = (np.array([1.0, 0.5, 0.0]), 0.2 * np.array([[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 0.0]]))
    out["correlated, one component without spread"] = (np.array([0.2, -0.1, 0.4]),
                                                        np.array([[0.04, 0.01, 0.0], [0.01, 0.09, 0.0], [0.0, 0.0, 0.0]]))
    return out


def test_quadrature_band_agrees_with_two_million_draws(paper_case) -> None:
    """The paper's four norms and harder Gaussians: the quadrature band ends lie within 4
    standard errors of the 0.135 % / 99.865 % points of 2^21 draws (order-statistic error
    sqrt(p (1 - p) / N) / density, from the quadrature's own density), the mean and std within 4
    standard errors plus 1e-3 std; and within 4 standard errors of the previous 2^18-draw band."""
    n = 1 << 21
    for k, (name, (mu, cov)) in enumerate(_gaussians(paper_case).items()):
        d = NB.NormDistribution(mu, cov)
        band = NB.norm_band(mu, cov, S.TAIL_P)
        z = np.random.default_rng(100 + k).standard_normal((n, mu.shape[0]))
        lo = np.array(NB._pivoted_cholesky(cov.tolist())).T if np.any(cov) else np.zeros((mu.shape[0], 0))
        r = np.sqrt(np.sum((mu + z[:, :lo.shape[1]] @ lo.T) ** 2, axis=1))
        std = float(np.std(r, ddof=1))
        _, dens = d.cdf_pdf(np.array([band["lower"], band["upper"]]))
        for end, p, de in (("lower", S.TAIL_P, dens[0]), ("upper", 1 - S.TAIL_P, dens[1])):
            se = math.sqrt(p * (1 - p) / n) / de
            assert abs(band[end] - np.quantile(r, p)) <= 4 * se, (name, end, band[end], np.quantile(r, p), se)
            old = F.norm_draws(mu, cov)
            se_old = math.sqrt(p * (1 - p) / old.shape[0]) / de
            assert abs(band[end] - np.quantile(old, p)) <= 4 * se_old, (name, end)
        assert abs(band["mean"] - r.mean()) <= 4 * std / math.sqrt(n) + 1e-3 * std, name
        assert abs(band["std"] - std) <= 4 * std / math.sqrt(2 * n) + 1e-3 * std, name


def test_quadrature_band_is_deterministic_and_converged(paper_case) -> None:
    """The same bits on every call; the rule converged: 96 nodes per dimension move the band
    ends by less than 1e-4 of the norm's std."""
    for mu, cov in _gaussians(paper_case).values():
        a = NB.norm_band(mu, cov, S.TAIL_P)
        assert NB.norm_band(mu, cov, S.TAIL_P) == a
        fine = NB.norm_band(mu, cov, S.TAIL_P, nodes=96)
        for end in ("lower", "upper"):
            assert abs(fine[end] - a[end]) <= 1e-4 * max(a["std"], 1e-12), (end, fine[end], a[end])
