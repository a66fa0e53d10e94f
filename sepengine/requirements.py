"""Verdicts of requirements on the separation outputs (``case.Requirement``: an output within
[min, max] with a probability P, the Monte Carlo verdict at a confidence c).  Pure arithmetic on
an analysis result; ``docs/statistics.md`` ("Requirements") states the rules.

Monte Carlo.  Of the n samples whose output is finite, k violate.  The probability of violation
p = P(output outside [min, max]) gets two ONE-SIDED Clopper-Pearson bounds at confidence c each::

    upper = Beta^-1(c; k + 1, n - k)       (1 when k = n)
    lower = Beta^-1(1 - c; k, n - k + 1)   (0 when k = 0)

Met when upper <= 1 - P (p is below the allowed violation with confidence c), not met when
lower > 1 - P (p is above it with confidence c), undecided otherwise.  One-sided because each
verdict is a one-sided claim: "99.865 % at 95 % confidence" is the reliability engineer's
demonstration, whose zero-failure case is the success-run formula upper = 1 - (1 - c)^(1/n)
(n >= ln(1 - c) / ln(P) = 2218 samples for the defaults).  Together the two bounds are a
two-sided interval of level 2c - 1 (90 % for c = 95 %); c > 0.5 keeps them ordered.

FOSM.  An ordinary output is taken as Gaussian with the FOSM row's mean and standard deviation
(eqs 21-22).  The reliability index of a bound is beta = margin / sigma (margin = mean - min or
max - mean); the probability of violation is Phi(-beta_min) + Phi(-beta_max) (the sides are
disjoint), the probability of holding its complement, and the verdict is met when that
probability >= P - for a one-sided requirement the same as beta >= Phi^-1(P) (3 for the default
P).  A norm output (|omega|, v_R, d_R) is not Gaussian where it is near zero (the spent |omega|
of the paper's case is skewed: its 99.865 % point is 2.16 deg/s where mean + 3 std is 1.70), so
its violation probability is that of |X|, X the components' FOSM Gaussian (eqs 21-22 with their
cross terms), by the quadrature that gives its band (``norm_band.NormDistribution``,
``norm_violations``): P(|X| > max) = 1 - F(max), P(|X| < min) = F(min), F the CDF of |X| - so a
requirement whose bound is an end of the band violates with the band's tail probability, and a
verdict cannot disagree with the band shown beside it.  beta is then the generalised index
Phi^-1(1 - p_violation) (= margin / sigma for a Gaussian), and the moments' margin / sigma is
kept as ``beta_moments``.  The row's ``fosm_reliable`` flag and caveat are carried into
the verdict.

A Monte Carlo run has both: its verdict is the Monte Carlo's, ``disagree`` is True when the
Monte Carlo decided (met / not met) and the FOSM says the other.  A nominal run is its value
against the bounds, which says nothing about probability.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from scipy.stats import beta as beta_dist
from scipy.stats import norm

from . import dispersion
from . import layout as L
from .case import Requirement
from .fosm import NORM_OUTPUTS, EngineFosm, component_gaussian
from .norm_band import NormDistribution

MET, NOT_MET, UNDECIDED = "met", "not met", "undecided"


# ----------------------------------------------------------------------------- the statistics


def clopper_pearson(k: int, n: int, confidence: float) -> tuple[float, float]:
    """The one-sided Clopper-Pearson (lower, upper) bounds, each at ``confidence``, of a binomial
    probability from k events in n trials (module doc)."""
    if not (0 <= k <= n) or n < 1:
        raise ValueError(f"need 0 <= k <= n and n >= 1, got k={k}, n={n}")
    if not 0.0 < confidence < 1.0:
        raise ValueError("confidence must be in (0, 1)")
    lower = 0.0 if k == 0 else float(beta_dist.ppf(1.0 - confidence, k, n - k + 1))
    upper = 1.0 if k == n else float(beta_dist.ppf(confidence, k + 1, n - k))
    return lower, upper


def zero_failure_samples(probability: float, confidence: float) -> int:
    """Samples with no violation that demonstrate ``probability`` at ``confidence`` (success run)."""
    return math.ceil(math.log(1.0 - confidence) / math.log(probability))


def binomial_verdict(k: int, n: int, probability: float, confidence: float) -> dict[str, Any]:
    """The Monte Carlo verdict of k violations in n samples (module doc)."""
    allowed = 1.0 - probability
    if n == 0:
        return {"verdict": UNDECIDED, "n": 0, "violations": 0, "violation_probability": None,
                "interval": None, "allowed_violation_probability": allowed}
    lower, upper = clopper_pearson(k, n, confidence)
    verdict = MET if upper <= allowed else NOT_MET if lower > allowed else UNDECIDED
    return {"verdict": verdict, "n": n, "violations": k, "violation_probability": k / n,
            "interval": [lower, upper], "allowed_violation_probability": allowed}


def gaussian_verdict(mean: float, std: float, lo: float | None, hi: float | None, probability: float) -> dict[str, Any]:
    """The FOSM verdict of a Gaussian output N(mean, std^2) against [lo, hi] (module doc).  The
    index ``beta`` is that of the governing (smaller) side; None for an infinite index."""
    sides = []
    if lo is not None:
        sides.append(mean - lo)
    if hi is not None:
        sides.append(hi - mean)
    if std > 0.0:
        betas = [m / std for m in sides]
        p_violation = float(sum(norm.sf(b) for b in betas))
    else:  # an undispersed output: holds surely or fails surely
        betas = [math.copysign(math.inf, m) if m != 0.0 else 0.0 for m in sides]
        p_violation = float(sum(1.0 if b < 0.0 else 0.5 if b == 0.0 else 0.0 for b in betas))
    b = min(betas)
    p_hold = max(0.0, 1.0 - p_violation)
    return {"verdict": MET if p_violation <= 1.0 - probability else NOT_MET,
            "beta": b if math.isfinite(b) else None, "probability": p_hold,
            "violation_probability": p_violation,
            "required_beta": float(norm.isf(1.0 - probability)) if len(sides) == 1 else None}


def bounds_verdict(value: float | None, lo: float | None, hi: float | None) -> str:
    """Met when ``value`` lies in [lo, hi]; undecided without a value."""
    if value is None or not math.isfinite(value):
        return UNDECIDED
    return MET if (lo is None or value >= lo) and (hi is None or value <= hi) else NOT_MET


# ----------------------------------------------------------------------------- outputs


def check_outputs(names: Iterable[str], requirements: Sequence[Requirement]) -> list[tuple[int, str]]:
    """(index, reason) of each requirement naming an output that ``names`` (the case's
    ``fosm.output_names``) does not hold."""
    have = set(names)
    bad = []
    for i, r in enumerate(requirements):
        if r.output not in have:
            pairs = sorted(n.split(".")[1] for n in have if n.startswith("clearance."))
            hint = (f"; the case's critical pairs are {', '.join(pairs) or 'none'}" if r.output.startswith("clearance.")
                    else "; outputs are <body>.<dof>, body_rate_deg_s.<body>, relative_velocity_m_s, "
                    "relative_distance_m, gap_m, clearance.<pair>.min_m, min_clearance_m (envelopes on both bodies)")
            bad.append((i, f"no output {r.output!r} for this case{hint}"))
    return bad


def bounds_array(names: Sequence[str], requirements: Sequence[Requirement]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(output index, lower bound, upper bound) arrays of the requirements, -inf / +inf for an
    omitted bound: what a Monte Carlo block counts violations with."""
    index = {n: j for j, n in enumerate(names)}
    missing = check_outputs(names, requirements)
    if missing:
        raise ValueError(f"analysis.requirements.{missing[0][0]}.output: {missing[0][1]}")
    j = np.array([index[r.output] for r in requirements], dtype=np.int64)
    lo = np.array([-math.inf if r.min is None else r.min for r in requirements], dtype=float)
    hi = np.array([math.inf if r.max is None else r.max for r in requirements], dtype=float)
    return j, lo, hi


def count_violations(psi: np.ndarray, j: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(R, 2) int64 counts per requirement of a block's outputs ``psi`` (m, K): [finite values,
    violations].  Integer counts, so partials merge exactly by addition in any order."""
    out = np.zeros((j.shape[0], 2), dtype=np.int64)
    for r in range(j.shape[0]):
        v = psi[:, j[r]]
        v = v[np.isfinite(v)]
        out[r, 0] = v.shape[0]
        out[r, 1] = np.count_nonzero((v < lo[r]) | (v > hi[r]))
    return out


def norm_violations(f: EngineFosm, requirements: Sequence[Requirement]) -> list[float | None]:
    """Per requirement on a norm output: the probability that |X| lies outside [min, max], X the
    components' FOSM Gaussian, by the quadrature of the row's band (module doc); None for other
    outputs or a failed FOSM."""
    idx = {n: k for k, n in enumerate(f.names)}
    variance = dispersion.variances(f.params)
    out: list[float | None] = []
    cache: dict[str, NormDistribution] = {}
    for r in requirements:
        comps = NORM_OUTPUTS.get(r.output)
        if comps is None or not f.ok or not all(p in idx and (m is None or m in idx) for p, m in comps):
            out.append(None)
            continue
        if r.output not in cache:
            mu, cov, _ = component_gaussian(f.result, idx, comps, variance)
            cache[r.output] = NormDistribution(mu, cov)
        d = cache[r.output]
        below = 0.0 if r.min is None else d.cdf(r.min)
        above = 0.0 if r.max is None else 1.0 - d.cdf(r.max)
        out.append(min(max(below + above, 0.0), 1.0))
    return out


def nominal_value(result: dict[str, Any], output: str) -> float | None:
    """An output's nominal value: the ``nominal`` table of a statistical result, else read off a
    nominal run's metrics and final state (the same numbers, ``results.outputs``)."""
    if result.get("nominal") is not None:
        return result["nominal"].get(output)
    m = result.get("metrics") or {}
    head, _, rest = output.partition(".")
    if head in L.BODY_NAMES:
        return ((result.get("final_state") or {}).get(head) or {}).get(rest)
    if head == "body_rate_deg_s":
        return (m.get("body_rate_deg_s") or {}).get(rest)
    if head == "clearance":
        pair, _, key = rest.rpartition(".")
        return ((m.get("critical_points") or {}).get(pair) or {}).get(key)
    if output == "min_clearance_m":  # the envelopes' minimum (issue 15)
        return (m.get("envelope") or {}).get(output)
    return m.get(output)


# ----------------------------------------------------------------------------- verdicts


def _head(r: Requirement, result: dict[str, Any]) -> dict[str, Any]:
    return {"name": r.label, "output": r.output, "min": r.min, "max": r.max, "probability": r.probability,
            "confidence": r.confidence, "nominal": nominal_value(result, r.output)}


def _fosm(r: Requirement, row: dict[str, Any] | None, norm_p: float | None) -> dict[str, Any]:
    if not row or row.get("mean") is None or row.get("std") is None:
        return {"verdict": UNDECIDED, "note": "no FOSM mean and standard deviation for this output",
                "fosm_reliable": False}
    out = gaussian_verdict(float(row["mean"]), float(row["std"]), r.min, r.max, r.probability)
    out.update(mean=row["mean"], std=row["std"], fosm_reliable=row.get("fosm_reliable"),
               fosm_caveat=row.get("fosm_caveat"), gaussian="eqs 21-22: E and sqrt(Var)")
    if norm_p is None:
        return out
    p = float(norm_p)
    out["beta_moments"] = out["beta"]
    out.update(verdict=MET if p <= 1.0 - r.probability else NOT_MET, violation_probability=p,
               probability=1.0 - p, beta=float(norm.isf(p)) if 0.0 < p < 1.0 else None,
               gaussian="norm of the components' FOSM Gaussian: its band's distribution (quadrature) "
                        "outside the bounds")
    return out


def verdicts(result: dict[str, Any], requirements: Sequence[Requirement],
             counts: Sequence[Sequence[int]] | None = None,
             norms: Sequence[float | None] | None = None) -> list[dict[str, Any]]:
    """The ``requirements`` part of a result: one verdict per requirement (module doc).
    ``counts`` = [finite samples, violations] per requirement of a Monte Carlo run; ``norms`` =
    ``norm_violations`` (None: the FOSM of a norm falls back to its moments' Gaussian)."""
    method = result.get("method")
    out = []
    for i, r in enumerate(requirements):
        v = _head(r, result)
        if method == "nominal":
            v.update(verdict=bounds_verdict(v["nominal"], r.min, r.max), basis="nominal",
                     note="the nominal value against the bounds: says nothing about the probability")
            out.append(v)
            continue
        fosm_rows = (result.get("fosm") or {}).get("statistics") if method == "montecarlo" else result.get("statistics")
        f = _fosm(r, (fosm_rows or {}).get(r.output), norms[i] if norms is not None else None)
        v["fosm"] = f
        notes = []
        if f.get("fosm_reliable") is False:
            notes.append("FOSM not reliable for this output" + (f" ({f['fosm_caveat']})" if f.get("fosm_caveat") else ""))
        if method != "montecarlo":
            v.update(verdict=f["verdict"], basis="fosm", disagree=None)
        else:
            n, k = (int(x) for x in counts[i]) if counts is not None else (0, 0)
            mc = binomial_verdict(k, n, r.probability, r.confidence)
            valid = result.get("valid_samples")
            mc["failed"] = max(int(valid) - n, 0) if valid is not None else None
            mc["zero_failure_samples"] = zero_failure_samples(r.probability, r.confidence)
            v.update(montecarlo=mc, verdict=mc["verdict"], basis="montecarlo")
            rejected = int(((result.get("rejected") or {}).get("count")) or result.get("invalid_samples") or 0)
            mc["truncated"] = rejected > 0
            if rejected:
                notes.append(f"the samples are of the distribution truncated to physical bodies ({rejected} draws "
                             "rejected)")
            if mc["failed"]:
                notes.append(f"{mc['failed']} samples failed to integrate and are not counted")
            if mc["verdict"] == UNDECIDED and n:
                notes.append(f"undecided: with no violation {mc['zero_failure_samples']} samples would demonstrate "
                             f"P = {r.probability:g} at {100 * r.confidence:g} % confidence")
            v["disagree"] = mc["verdict"] != UNDECIDED and f["verdict"] != UNDECIDED and f["verdict"] != mc["verdict"]
            if v["disagree"]:
                notes.append(f"FOSM and Monte Carlo disagree (FOSM: {f['verdict']}, Monte Carlo: {mc['verdict']}); "
                             "the Monte Carlo verdict stands")
        v["note"] = "; ".join(notes) or None
        out.append(v)
    return out
