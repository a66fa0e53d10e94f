"""First-order second-moment statistics of the separation outputs (Jeyakumar & Nageswara Rao 2006,
Sec. 3, eqs 21-22), the band of a norm output from the FOSM of its components, and the indicators
that say where the FOSM band is not to be trusted.  ``statistics`` explains the method; this
module holds its arithmetic.

Norm outputs (|omega| per body, eq 18; v_R, eq 19; d_R, eq 20) are norms |X| of a component
vector X.  Eqs (21)-(22) applied to |X| itself (the ``direct`` route) linearise the norm, which is
wrong where |X| is not far from zero compared with its spread: the paper's case gives an ongoing
|omega| band reaching -0.34 deg/s and a spent |omega| band 0.53 ... 0.88 deg/s that excludes its
own nominal 0.23 deg/s.  The FOSM's own answer for a norm is therefore taken from the FOSM of the
components: X ~ N(mu, Sigma) with mu the eq (21) means of the components and
Sigma_ij = sum_p Var(x_p) dX_i/dx_p dX_j/dx_p (the cross terms of eq 22), and the band is the
0.135 % / 99.865 % points of |X| for that Gaussian (``norm_of_gaussian``, by quadrature,
``norm_band``).  It is never negative and keeps the correlations of the components.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import batch, dispersion
from . import layout as L
from .batch import CaseArrays, Parameter
from .case import SeparationCase
from .norm_band import norm_band
from .results import outputs
from .separation import simulate
from .stepping import step_for

#: Lower and upper tail probability of a band (the normal mass outside +-3 sigma).
TAIL_P = 0.0013498980316301035
#: Draws of a norm's component Gaussian (``norm_draws``) and their fixed seed: what the norm bands
#: and the norm requirements' FOSM verdicts used before both moved to quadrature
#: (``norm_of_gaussian``, ``requirements.norm_violations``); kept for the test that compares the
#: quadrature band with them (tests/statistics/test_norm_band.py).  The 0.135 % point of 2^18 draws has a standard error of about 0.016 sigma of the
#: norm (order statistics), the mean about 0.002 sigma.
NORM_DRAWS = 1 << 18
NORM_SEED = 2006
#: A FOSM band is flagged when the second-order terms of the output (or of a norm's components)
#: have a spread of more than this fraction of the first-order spread: a quadratic output with
#: that ratio has skewness ~0.4, which moves the 3-sigma points by about a tenth of the band
#: (Cornish-Fisher), the margin ``statistics.BAND_MARGIN`` calls material.
SECOND_ORDER_MAX = 0.10
#: The norm outputs and the components they are the norm of: (output, [(plus, minus) component
#: names]) - a minus name (v_R, d_R: ongoing minus spent) is subtracted.
NORM_OUTPUTS: dict[str, list[tuple[str, str | None]]] = {
    **{f"body_rate_deg_s.{b}": [(f"{b}.{c}", None) for c in ("r_deg_s", "q_deg_s", "p_deg_s")]
       for b in L.BODY_NAMES},
    "relative_velocity_m_s": [(f"ongoing.{c}", f"spent.{c}") for c in ("v_x_m_s", "v_y_m_s", "v_z_m_s")],
    "relative_distance_m": [(f"ongoing.{c}", f"spent.{c}") for c in ("x_m", "y_m", "z_m")],
}
BAND_DIRECT = "mean_pm_3sigma"
BAND_NORM = "norm_of_gaussian_components"

_DOF_GROUPS = {
    "velocity": ("v_x_m_s", "v_y_m_s", "v_z_m_s"),
    "position": ("x_m", "y_m", "z_m"),
    "rate": ("r_deg_s", "q_deg_s", "p_deg_s"),
}


def _f(x: Any) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def output_names(case: SeparationCase) -> list[str]:
    """The outputs the statistics cover: the 12 dof of each body, |omega| per body (eq 18), v_R
    (eq 19), d_R (eq 20), the separation gap, the minimum clearance of each critical pair and, with
    envelopes on both bodies, the minimum clearance between the envelopes (``min_clearance_m``)."""
    names = [f"{b}.{d}" for b in L.BODY_NAMES for d in L.DOF_NAMES]
    names += [f"body_rate_deg_s.{b}" for b in L.BODY_NAMES]
    names += ["relative_velocity_m_s", "relative_distance_m", "gap_m"]
    names += [f"clearance.{p.name}.min_m" for p in case.critical_pairs]
    if case.has_envelopes:
        names += ["min_clearance_m"]  # between the bodies' envelopes (issue 15)
    return names


@dataclass
class Fosm:
    """Eqs (21)-(22) for K outputs of n parameters.

    ``derivative[k, i]`` = dPsi_k/dx_i and ``second[k, i]`` = d2Psi_k/dx_i2 (central differences,
    output unit per case unit of x_i); ``mean`` is eq (21), ``variance`` eq (22); ``terms[k, i]``
    = Var(x_i) (dPsi_k/dx_i)^2, the summands of eq (22)."""

    nominal: np.ndarray  # (K,)
    derivative: np.ndarray  # (K, n)
    second: np.ndarray  # (K, n)
    terms: np.ndarray  # (K, n)
    mean: np.ndarray  # (K,)
    variance: np.ndarray  # (K,)
    h: np.ndarray  # (n,)

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(self.variance)


def fosm_design(x0: np.ndarray, h: np.ndarray) -> np.ndarray:
    """The 2n+1 evaluation points (rows): x0, then x0 + h_i e_i (i = 1..n), then x0 - h_i e_i."""
    n = x0.shape[0]
    x = np.repeat(x0[None, :], 2 * n + 1, axis=0)
    idx = np.arange(n)
    x[1 + idx, idx] += h
    x[1 + n + idx, idx] -= h
    return x


def fosm_from_evaluations(psi: np.ndarray, variance: np.ndarray, h: np.ndarray) -> Fosm:
    """Eqs (21)-(22) from outputs ``psi`` (2n+1, K) at the points of ``fosm_design``.

    ``variance`` (n,) = Var(x_i); ``h`` (n,) the difference steps."""
    n = variance.shape[0]
    psi0 = psi[0]
    plus, minus = psi[1:1 + n].T, psi[1 + n:].T  # (K, n)
    d1 = (plus - minus) / (2.0 * h)
    d2 = (plus - 2.0 * psi0[:, None] + minus) / h**2
    terms = variance * d1**2
    mean = psi0 + 0.5 * np.sum(variance * d2, axis=1)  # eq (21)
    var = np.sum(terms, axis=1)  # eq (22)
    return Fosm(psi0, d1, d2, terms, mean, var, h)


def fosm(func: Callable[[np.ndarray], np.ndarray], x0: Sequence[float], sigma: Sequence[float],
         h_over_sigma: float = 1.0) -> Fosm:
    """Eqs (21)-(22) for any vectorised ``func``: (B, n) parameter rows -> (B, K) outputs, called
    once on the 2n+1 points with h_i = h_over_sigma * sigma_i (parameters with sigma 0 are not
    differenced: their terms are 0)."""
    x0_a = np.asarray(x0, dtype=float)
    sigma_a = np.asarray(sigma, dtype=float)
    h = np.where(sigma_a > 0.0, h_over_sigma * sigma_a, 1.0)
    psi = np.asarray(func(fosm_design(x0_a, h)), dtype=float)
    if psi.ndim == 1:
        psi = psi[:, None]
    return fosm_from_evaluations(psi, sigma_a**2, h)


def norm_postprocess(mean: np.ndarray, variance: np.ndarray) -> tuple[float, float]:
    """The paper's post-processing: eqs (21)-(22) applied to |w| = sqrt(sum_k w_k^2) with the
    components w_k independent, means ``mean`` and variances ``variance``.

    d|w|/dw_k = w_k/|w|, d2|w|/dw_k2 = (|w|^2 - w_k^2)/|w|^3 at the component means; returns
    (E|w|, Var|w|), NaN when the mean vector is zero (the norm is not differentiable there)."""
    mean = np.asarray(mean, dtype=float)
    variance = np.asarray(variance, dtype=float)
    w = float(np.sqrt(np.sum(mean**2)))
    if w == 0.0:
        return math.nan, math.nan
    e = w + 0.5 * float(np.sum(variance * (w * w - mean**2) / w**3))  # eq (21)
    v = float(np.sum(variance * (mean / w) ** 2))  # eq (22)
    return e, v


def postprocessed(mean: dict[str, float], variance: dict[str, float]) -> dict[str, tuple[float, float]]:
    """(E, Var) of |omega| per body, v_R and d_R by the paper's route from the 24 component
    statistics (``norm_postprocess``; v_R, d_R from ongoing-minus-spent components)."""
    out: dict[str, tuple[float, float]] = {}
    for b in L.BODY_NAMES:
        names = [f"{b}.{d}" for d in _DOF_GROUPS["rate"]]
        out[f"body_rate_deg_s.{b}"] = norm_postprocess(np.array([mean[n] for n in names]),
                                                       np.array([variance[n] for n in names]))
    for name, group in (("relative_velocity_m_s", "velocity"), ("relative_distance_m", "position")):
        comps = _DOF_GROUPS[group]
        m = np.array([mean[f"ongoing.{c}"] - mean[f"spent.{c}"] for c in comps])
        v = np.array([variance[f"ongoing.{c}"] + variance[f"spent.{c}"] for c in comps])
        out[name] = norm_postprocess(m, v)
    return out


def engine_outputs(case: SeparationCase, params: Sequence[Parameter], values: np.ndarray,
                   names: Sequence[str], base: CaseArrays | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Integrate one batch of parameter rows (case units) at ``case.integration.step`` (omitted: the
    step ``stepping.choose_step`` chooses from the nominal case; the analyses resolve it once,
    ``stepping.resolved``, so that a Monte Carlo's blocks do not repeat the choice); returns
    the (B, K) outputs ``names`` (NaN where a case failed) and the (B,) kernel status."""
    base = batch.pack(case) if base is None else base
    arrays = dispersion.apply(base, params, values)
    res = simulate(arrays.params, arrays.springs, arrays.points, step_for(case), envelopes=arrays.envelopes)
    out = outputs(arrays.params, res, [p.name for p in case.critical_pairs])
    return np.stack([out[n] for n in names], axis=1), res.status


@dataclass
class EngineFosm:
    """FOSM of a case: the table, output names, eqs (21)-(22) and the status of the 2n+1 runs."""

    params: list[Parameter]
    names: list[str]
    result: Fosm
    status: np.ndarray  # (2n+1,)
    invalid_points: dict[str, int]

    @property
    def ok(self) -> bool:
        return bool(np.all(self.status == L.STATUS_OK)) and not self.invalid_points

    def stats(self, k: int) -> dict[str, float | None]:
        m, s = self.result.mean[k], self.result.std[k]
        return {"mean": _f(m), "std": _f(s), "lower": _f(m - 3.0 * s), "upper": _f(m + 3.0 * s)}


def engine_fosm(case: SeparationCase, params: list[Parameter] | None = None) -> EngineFosm:
    """Eqs (21)-(22) for every output of ``output_names(case)``: one batched call of 2n+1 cases."""
    params = dispersion.table(case) if params is None else params
    names = output_names(case)
    x0 = np.array([p.nominal for p in params], dtype=float)
    sigma = np.array([p.sigma for p in params], dtype=float)
    h = sigma.copy()  # h_i = sigma_i (module doc)
    x = fosm_design(x0, h)
    _, invalid = dispersion.validity(case, params, x)
    psi, status = engine_outputs(case, params, x, names)
    return EngineFosm(params, names, fosm_from_evaluations(psi, sigma**2, h), status, invalid)


def sensitivity(terms: np.ndarray, variance: float, params: Sequence[Parameter]) -> list[dict[str, Any]]:
    """Variance shares Var(x_i)(dPsi/dx_i)^2 / Var(Psi) (the summands of eq 22), largest first."""
    if not (variance > 0.0 and math.isfinite(variance)):
        return []
    share = terms / variance
    order = np.argsort(-share, kind="stable")
    return [{"parameter": params[i].path, "variance_share": _f(share[i])} for i in order]


# ----------------------------------------------------------------------------- norm bands


def _cholesky(cov: np.ndarray) -> list[list[float]]:
    """Lower-triangular L with L L^T = cov for a small positive semi-definite matrix, in plain
    floats: unique (unlike an eigen-decomposition, whose vector signs may differ between LAPACK
    builds and thread counts) and free of BLAS, so every process draws the same norm samples.  A
    pivot at round-off level (a singular covariance) gives a zero column."""
    c = cov.shape[0]
    lo = [[0.0] * c for _ in range(c)]
    scale = max(max(float(cov[i, i]) for i in range(c)), 0.0)
    for j in range(c):
        d = float(cov[j, j]) - sum(lo[j][k] ** 2 for k in range(j))
        lo[j][j] = math.sqrt(d) if d > 1e-14 * scale else 0.0
        for i in range(j + 1, c):
            if lo[j][j] > 0.0:
                lo[i][j] = (float(cov[i, j]) - sum(lo[i][k] * lo[j][k] for k in range(j))) / lo[j][j]
    return lo


@functools.lru_cache(maxsize=4)
def _standard_normals(components: int, draws: int, seed: int) -> np.ndarray:
    """The (components, draws) standard normals of a seed, drawn once per process: every norm band
    of every analysis uses the same ones (the band is a function of the FOSM only), and drawing
    them was a third of a band's cost.  Read-only, so no caller can change the cached draws."""
    z = np.random.default_rng(np.random.SeedSequence(seed)).standard_normal((components, draws))
    z.flags.writeable = False
    return z


def norm_draws(mu: np.ndarray, cov: np.ndarray, draws: int = NORM_DRAWS, seed: int = NORM_SEED) -> np.ndarray:
    """``draws`` samples of |X| for X ~ N(mu, cov) (X = mu + L z, fixed seed): the sample the norm
    bands and verdicts used before the quadrature (``NORM_DRAWS``); the engine no longer uses it."""
    mu = np.asarray(mu, dtype=float)
    cov = np.asarray(cov, dtype=float)
    lo = _cholesky(0.5 * (cov + cov.T))
    z = _standard_normals(mu.shape[0], draws, seed)
    r2 = np.zeros(draws)
    for i in range(mu.shape[0]):
        x = np.full(draws, float(mu[i]))
        for j in range(i + 1):
            if lo[i][j] != 0.0:
                x += lo[i][j] * z[j]
        r2 += x * x
    return np.sqrt(r2)


def norm_of_gaussian(mu: np.ndarray, cov: np.ndarray) -> dict[str, float]:
    """Mean, std and the TAIL_P / 1 - TAIL_P points of |X| for X ~ N(mu, cov), by quadrature
    (``norm_band``: the along-the-slice variable exact, Gauss-Legendre over the others; a
    singular ``cov`` is allowed).  Against 2^24 draws the band ends agree within the draws' own
    standard error (~0.005 std), where the 2^18 draws used before carried 0.016 std; 4 bands of
    the paper's case cost ~3 ms instead of 40 ms.  Element-wise arithmetic only, so the band is
    bit-identical in every process."""
    return norm_band(mu, cov, TAIL_P)


def _second_order_spread(r: Fosm, rows: np.ndarray | list[int], weights: np.ndarray, variance: np.ndarray) -> float:
    """Std of the diagonal second-order terms 1/2 d2Psi/dx_i2 (x_i - x_i*)^2 summed over ``rows``
    with ``weights`` (+1 / -1): sqrt(sum_i 1/2 (sum_r w_r d2_ri Var_i)^2)."""
    d2 = np.zeros_like(variance)
    for w, row in zip(weights, rows):
        d2 = d2 + float(w) * r.second[row]
    return float(np.sqrt(0.5 * np.sum((d2 * variance) ** 2)))


def component_gaussian(r: Fosm, idx: dict[str, int], comps: list[tuple[str, str | None]],
                       variance: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """(mu, Sigma, second-order spread) of a norm's component vector from the FOSM of its parts:
    mu = eq (21) means, Sigma = sum_p Var(x_p) d_i d_j (eq 22 with its cross terms)."""
    d = np.stack([r.derivative[idx[p]] - (r.derivative[idx[m]] if m else 0.0) for p, m in comps])  # (c, n)
    mu = np.array([r.mean[idx[p]] - (r.mean[idx[m]] if m else 0.0) for p, m in comps])
    # element-wise sums rather than a BLAS product: the same bits in every process
    cov = np.array([[float(np.sum(d[i] * variance * d[j])) for j in range(d.shape[0])] for i in range(d.shape[0])])
    second = 0.0
    for p, m in comps:
        rows = [idx[p]] + ([idx[m]] if m else [])
        second += _second_order_spread(r, rows, np.array([1.0, -1.0][:len(rows)]), variance) ** 2
    return mu, cov, math.sqrt(second)


def reliability(f: EngineFosm) -> dict[str, dict[str, Any]]:
    """Per output: the band (norm outputs by ``norm_of_gaussian``), how it was computed, and
    whether FOSM represents the output well (``fosm_reliable``; ``fosm_caveat`` says why not).

    Indicators: the second-order ratio (spread of the diagonal second-order terms over the
    first-order spread; for a norm, of its components over sqrt(tr Sigma)) above
    SECOND_ORDER_MAX; a band that excludes the nominal value; a FOSM whose 2n+1 cases did not
    all succeed."""
    r = f.result
    variance = dispersion.variances(f.params)
    idx = {n: k for k, n in enumerate(f.names)}
    out: dict[str, dict[str, Any]] = {}
    for name, k in idx.items():
        row: dict[str, Any] = dict(f.stats(k))
        row["nominal"] = _f(r.nominal[k])
        comps = NORM_OUTPUTS.get(name)
        if comps is not None and all(p in idx and (m is None or m in idx) for p, m in comps) and f.ok:
            mu, cov, second = component_gaussian(r, idx, comps, variance)
            row["direct"] = {key: row[key] for key in ("mean", "std", "lower", "upper")}
            row.update({key: _f(v) for key, v in norm_of_gaussian(mu, cov).items()})
            row["band_method"] = BAND_NORM
            spread = math.sqrt(max(float(np.trace(cov)), 0.0))
        else:
            row["band_method"] = BAND_DIRECT
            second = _second_order_spread(r, [k], np.array([1.0]), variance)
            spread = float(r.std[k])
        eps = 1e-12 * max(abs(float(r.nominal[k])), 1.0)
        # no first-order spread: a constant output (ratio 0) or a purely quadratic one (infinite)
        ratio = second / spread if spread > eps else (math.inf if second > eps else 0.0)
        row["second_order_ratio"] = _f(ratio)
        caveats = []
        if not f.ok:
            caveats.append("not every one of the 2n+1 FOSM cases could be integrated")
        if ratio > SECOND_ORDER_MAX:
            size = f"{100 * ratio:.0f} % of the first-order spread" if math.isfinite(ratio) else "all of the spread"
            caveats.append(f"second-order terms are {size} (limit {100 * SECOND_ORDER_MAX:.0f} %): the output is "
                           "not linear over +-1 sigma")
        lo, hi, nom = row.get("lower"), row.get("upper"), row["nominal"]
        # round-off slack: an undispersed output's band is its nominal up to the eq (21) shift
        slack = 1e-12 * max(abs(nom), 1.0) if nom is not None else 0.0
        if lo is not None and hi is not None and nom is not None and not (lo - slack <= nom <= hi + slack):
            caveats.append("the band excludes the nominal value")
        row["fosm_reliable"] = not caveats
        row["fosm_caveat"] = "; ".join(caveats) or None
        out[name] = row
    return out
