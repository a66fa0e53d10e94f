"""Requirements: the Clopper-Pearson bounds and the reliability index against closed forms, the
verdict rules, exact violation counts across shards, and the verdicts of each method."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from pydantic import ValidationError
from scipy.stats import binom, norm

from sepengine import requirements as R
from sepengine import statistics as S
from sepengine.analysis import AnalysisSpec, run_analysis
from sepengine.case import Requirement
from sepengine.norm_band import NormDistribution
from sepengine.report import parse_report, report_json


@pytest.mark.parametrize("n", [1, 10, 2218, 100_000])
@pytest.mark.parametrize("c", [0.9, 0.95, 0.99])
def test_zero_and_all_failures_are_the_success_run_formula(n, c) -> None:
    lo, up = R.clopper_pearson(0, n, c)
    assert lo == 0.0 and up == pytest.approx(1.0 - (1.0 - c) ** (1.0 / n), rel=1e-10)
    lo, up = R.clopper_pearson(n, n, c)
    assert up == 1.0 and lo == pytest.approx((1.0 - c) ** (1.0 / n), rel=1e-10)


@pytest.mark.parametrize(("k", "n"), [(1, 10), (3, 50), (17, 2000), (499, 1000)])
def test_bounds_are_where_the_binomial_tail_is_one_minus_confidence(k, n) -> None:
    c = 0.95
    lo, up = R.clopper_pearson(k, n, c)
    # the defining equations of the one-sided bounds: P(X <= k | up) = 1 - c, P(X >= k | lo) = 1 - c
    assert binom.cdf(k, n, up) == pytest.approx(1.0 - c, rel=1e-8)
    assert binom.sf(k - 1, n, lo) == pytest.approx(1.0 - c, rel=1e-8)
    assert lo < k / n < up
    # symmetry: the lower bound of k events is one minus the upper bound of n - k
    assert lo == pytest.approx(1.0 - R.clopper_pearson(n - k, n, c)[1], rel=1e-10)


def test_one_failure_in_ten_known_value() -> None:
    assert R.clopper_pearson(1, 10, 0.95)[1] == pytest.approx(0.39416, abs=5e-5)  # reliability tables


def test_binomial_verdict_rules() -> None:
    p, c = 0.99865, 0.95
    need = math.ceil(math.log(1 - c) / math.log(p))
    assert R.zero_failure_samples(p, c) == need == 2218
    assert R.binomial_verdict(0, need, p, c)["verdict"] == R.MET
    assert R.binomial_verdict(0, need - 1, p, c)["verdict"] == R.UNDECIDED
    assert R.binomial_verdict(1, need, p, c)["verdict"] == R.UNDECIDED
    v = R.binomial_verdict(20, 2000, p, c)  # 1 %: far above 0.135 %
    assert v["verdict"] == R.NOT_MET and v["interval"][0] > 1 - p
    assert R.binomial_verdict(0, 0, p, c)["verdict"] == R.UNDECIDED


def test_reliability_index_of_a_gaussian_output() -> None:
    # one-sided: beta = margin / sigma, the probability Phi(beta), met iff beta >= Phi^-1(P)
    v = R.gaussian_verdict(1.0, 0.1, None, 1.31, 0.99865)
    assert v["beta"] == pytest.approx(3.1) and v["probability"] == pytest.approx(norm.cdf(3.1))
    assert v["required_beta"] == pytest.approx(norm.ppf(0.99865)) and v["verdict"] == R.MET
    assert R.gaussian_verdict(1.0, 0.1, None, 1.29, 0.99865)["verdict"] == R.NOT_MET
    lo = R.gaussian_verdict(1.0, 0.1, 0.75, None, 0.99)
    assert lo["beta"] == pytest.approx(2.5) and lo["verdict"] == R.MET  # Phi(2.5) = 0.9938
    # two-sided: the violation probabilities of the two sides add
    two = R.gaussian_verdict(1.0, 0.1, 0.75, 1.2, 0.95)
    assert two["beta"] == pytest.approx(2.0)
    assert two["probability"] == pytest.approx(norm.cdf(2.0) - norm.cdf(-2.5))
    assert two["verdict"] == R.MET and two["required_beta"] is None  # 0.9710 >= 0.95
    assert R.gaussian_verdict(1.0, 0.1, 0.75, 1.2, 0.99)["verdict"] == R.NOT_MET
    # an undispersed output holds surely or fails surely
    assert R.gaussian_verdict(1.0, 0.0, None, 2.0, 0.999)["verdict"] == R.MET
    assert R.gaussian_verdict(3.0, 0.0, None, 2.0, 0.999)["verdict"] == R.NOT_MET


def test_requirement_schema() -> None:
    with pytest.raises(ValidationError, match="min must be below max"):
        Requirement(output="gap_m", min=1.0, max=0.5)
    with pytest.raises(ValidationError, match="give min, max or both"):
        Requirement(output="gap_m")
    for bad in ({"probability": 1.0}, {"probability": 0.0}, {"confidence": 0.5}, {"max": math.inf}):
        with pytest.raises(ValidationError):
            Requirement.model_validate({"output": "gap_m", "min": 0.0, **bad})
    r = Requirement(output="gap_m", min=0.01)
    assert r.probability == pytest.approx(norm.cdf(3.0), abs=1e-15) and r.confidence == 0.95
    assert r.label == "gap_m >= 0.01"


def test_unknown_output_is_named() -> None:
    reqs = [Requirement(output="gap_m", min=0.0), Requirement(output="clearance.nope.min_m", min=0.0)]
    assert [i for i, _ in R.check_outputs(["gap_m"], reqs)] == [1]


# ----------------------------------------------------------------------------- Monte Carlo counts

REQS = (Requirement(output="body_rate_deg_s.ongoing", max=2.0),
        Requirement(output="relative_velocity_m_s", min=0.95, max=0.98, confidence=0.9),
        Requirement(output="gap_m", min=0.01))


@pytest.fixture(scope="module")
def plan(paper_case):
    return S.plan_montecarlo(paper_case, 1200, seed=7, block_size=256, requirements=REQS)


def test_violation_counts_merge_exactly_and_equal_the_pooled_count(plan) -> None:
    whole = S.finalize(plan, S.run_blocks(plan, 0, plan.blocks))
    parts = [S.partial_from_json(S.partial_to_json(S.run_blocks(plan, a, b))) for a, b in ((3, 5), (0, 2), (2, 3))]
    assert S.finalize(plan, S.merge(plan, parts)) == whole
    # brute force: every block's outputs, counted directly
    psi = []
    for k in range(plan.blocks):
        values, ok, _ = S.block_sample(plan, k)
        psi.append(S.engine_outputs(plan.case, plan.params, values[ok], plan.names, plan.base)[0])
    x = np.concatenate(psi)
    for r, got in zip(REQS, whole["requirement_counts"], strict=True):
        v = x[:, plan.names.index(r.output)]
        v = v[np.isfinite(v)]
        lo = -np.inf if r.min is None else r.min
        hi = np.inf if r.max is None else r.max
        assert (got["n"], got["violations"]) == (v.size, int(np.count_nonzero((v < lo) | (v > hi))))
    assert whole["requirement_counts"][0]["violations"] > 0  # the test can see a violation


def test_merge_refuses_partials_of_another_requirement_set(plan, paper_case) -> None:
    other = S.restore_plan(paper_case, plan.samples, plan.seed, plan.sampling, plan.edges, plan.block_size)
    with pytest.raises(ValueError, match="requirements"):
        S.merge(plan, [S.run_blocks(plan, 0, 1), S.run_blocks(other, 1, 2)])


# ----------------------------------------------------------------------------- verdicts per method


def test_verdicts_of_each_method(paper_case) -> None:
    spec = {"requirements": [r.model_dump() for r in REQS], "samples": 1200, "seed": 7, "history": False}
    nominal = run_analysis(paper_case, AnalysisSpec(method="nominal", **spec))
    fosm = run_analysis(paper_case, AnalysisSpec(method="fosm", **spec))
    for doc in (nominal, fosm):
        typed = parse_report(doc)
        assert typed.requirements is not None and len(typed.requirements) == len(REQS)
        assert report_json(typed) == json.loads(json.dumps(doc))  # the typed result drops nothing
    for vn, vf, r in zip(nominal["requirements"], fosm["requirements"], REQS, strict=True):
        # the nominal run's value read off its metrics is the statistical result's nominal table
        assert vn["nominal"] == pytest.approx(fosm["nominal"][r.output], rel=1e-12)
        assert vn["basis"] == "nominal" and "nothing about the probability" in vn["note"]
        assert vn["verdict"] == R.bounds_verdict(vn["nominal"], r.min, r.max)
        row = fosm["statistics"][r.output]
        margins = [m for m in ((row["mean"] - r.min) if r.min is not None else None,
                               (r.max - row["mean"]) if r.max is not None else None) if m is not None]
        if row["band_method"] == S.BAND_NORM:  # a norm: the generalised index of its band's distribution
            assert vf["fosm"]["beta_moments"] == pytest.approx(min(margins) / row["std"], rel=1e-12)
            p = vf["fosm"]["violation_probability"]
            assert "quadrature" in vf["fosm"]["gaussian"] and vf["fosm"]["probability"] == 1 - p
            assert vf["fosm"]["beta"] is None or vf["fosm"]["beta"] == pytest.approx(norm.isf(p), rel=1e-12)
        else:
            assert vf["fosm"]["beta"] == pytest.approx(min(margins) / row["std"], rel=1e-12)
        assert vf["fosm"]["fosm_reliable"] == row.get("fosm_reliable")
        assert vf["verdict"] == vf["fosm"]["verdict"]
    assert [v["verdict"] for v in fosm["requirements"]] == [R.NOT_MET, R.NOT_MET, R.MET]


def test_the_norm_distribution_gives_the_closed_form_tail() -> None:
    # a one-component "norm" |X|, X ~ N(1, 0.5^2): P(|X| > 1.9) = Phi(-1.8) + Phi(-5.8),
    # P(|X| < 0.2) = Phi(-1.6) - Phi(-2.4)
    d = NormDistribution(np.array([1.0]), np.array([[0.25]]))
    assert 1.0 - d.cdf(1.9) == pytest.approx(float(norm.sf(1.8) + norm.cdf(-5.8)), rel=1e-9)
    assert d.cdf(0.2) == pytest.approx(float(norm.cdf(-1.6) - norm.cdf(-2.4)), rel=1e-9)


def test_a_norm_verdict_at_the_band_edge_violates_with_the_band_tail(paper_case) -> None:
    """The verdict and the band beside it come from one distribution: a requirement whose bound is
    an end of the norm's FOSM band violates with the band's tail probability TAIL_P, to the
    quadrature's root tolerance (2^18 draws would be off by their sampling error, ~7e-5, and
    could not resolve it finer than 1 / 2^18 = 3.8e-6)."""
    rows = run_analysis(paper_case, AnalysisSpec(method="fosm"))["statistics"]
    for output in ("body_rate_deg_s.spent", "relative_velocity_m_s"):
        band = rows[output]
        assert band["band_method"] == S.BAND_NORM
        reqs = [Requirement(output=output, max=band["upper"]), Requirement(output=output, min=band["lower"]),
                Requirement(output=output, min=band["lower"], max=band["upper"])]
        doc = run_analysis(paper_case, AnalysisSpec(method="fosm", requirements=reqs))
        assert doc["statistics"][output]["upper"] == band["upper"]
        upper, lower, both = (v["fosm"] for v in doc["requirements"])
        assert upper["violation_probability"] == pytest.approx(S.TAIL_P, abs=1e-8), output
        assert lower["violation_probability"] == pytest.approx(S.TAIL_P, abs=1e-8), output
        assert both["violation_probability"] == pytest.approx(2 * S.TAIL_P, abs=2e-8), output
        assert upper["beta"] == pytest.approx(float(norm.isf(S.TAIL_P)), abs=1e-5)  # 3 sigma
        # P = 1 - TAIL_P: the band's end is where the requirement is just met
        assert upper["probability"] == pytest.approx(1 - S.TAIL_P, abs=1e-8)


def test_a_skewed_norm_is_judged_on_its_draws_not_its_moments(paper_case) -> None:
    # the spent |omega| of the paper's case: mean + 3 std = 1.70 deg/s, its 99.865 % point 2.16
    req = [Requirement(output="body_rate_deg_s.spent", max=1.9)]
    doc = run_analysis(paper_case, AnalysisSpec(method="fosm", requirements=req))
    f = doc["requirements"][0]["fosm"]
    assert f["beta_moments"] > 3.0  # the moments' Gaussian would call it met
    assert f["verdict"] == R.NOT_MET and f["beta"] < 3.0
    row = doc["statistics"]["body_rate_deg_s.spent"]
    assert row["upper"] > 1.9  # consistent with the band: 1.9 lies below its 99.865 % point


def test_disagreement_is_reported() -> None:
    doc = {"method": "montecarlo", "nominal": {"y": 1.0}, "valid_samples": 3000, "rejected": {"count": 0},
           "fosm": {"statistics": {"y": {"mean": 1.0, "std": 0.1, "fosm_reliable": False, "fosm_caveat": "skewed"}}}}
    req = [Requirement(output="y", max=1.5)]  # FOSM: beta = 5, met
    v = R.verdicts(doc, req, [(3000, 30)])[0]  # Monte Carlo: 1 % violate, not met
    assert v["verdict"] == R.NOT_MET and v["fosm"]["verdict"] == R.MET and v["disagree"] is True
    assert "disagree" in v["note"] and "FOSM not reliable" in v["note"]
    assert R.verdicts(doc, req, [(3000, 0)])[0]["disagree"] is False
    undecided = R.verdicts(doc, req, [(100, 0)])[0]
    assert undecided["verdict"] == R.UNDECIDED and undecided["disagree"] is False and "2218" in undecided["note"]
