"""The distribution of the norm |X| of a Gaussian vector X ~ N(mu, Sigma) (1-3 components), by
quadrature: the band of a norm output (|omega| per body, eq 18; v_R, eq 19; d_R, eq 20) from the
FOSM Gaussian of its components (``fosm.norm_of_gaussian``; Jeyakumar & Nageswara Rao 2006
Sec. 3, eqs 21-22 with their cross terms).

X = mu + L w with w standard normal and L the pivoted Cholesky factor of Sigma (its k = rank
columns; plain floats).  P(|X| <= r) integrates over w_0 .. w_{k-2} and solves the last one
exactly: given the others, |X|^2 is a quadratic in w_{k-1}, so the ball is an interval
[t1, t2] of it and contributes Phi(t2) - Phi(t1).  Each outer variable is integrated over the
interval where the ball meets the rest of the affine slice (the distance from the origin to that
slice <= r, again a quadratic inequality), clipped to +-``W_MAX``, by Gauss-Legendre after
t = mid + half cos(theta): the square-root edge of the slice's measure at a real interval end
becomes smooth in theta, so the rule converges fast whether |mu| is large against the spread
(v_R, d_R: no edge within +-8) or comparable with it (the spent body's |omega|).  The quantiles
solve that CDF for r (Newton in log-log, safeguarded); E|X| is a Gauss-Legendre rule over w
(the last variable split at its kink; Gauss-Hermite over the outer ones) and
Var|X| = |mu|^2 + tr Sigma - (E|X|)^2.

Accuracy (tests/statistics/test_norm_band.py): against 2^24 draws, whose own standard error at
the 0.135 % point is about 0.004 of the norm's std, the band ends agree within that error for
the paper's four norms and for zero-mean, near-zero-mean, anisotropic and singular Gaussians;
the draws used before (2^18) carried a standard error of 0.016 std there.  Element-wise
arithmetic and plain-float factorisations only (no LAPACK): the same bits in every process.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numba import njit

#: Gauss-Legendre points per outer variable of the CDF; for E|X|, Gauss-Legendre points per side of
#: the last variable's kink and Gauss-Hermite points per outer variable.
NODES = 32
MEAN_NODES = 32
MEAN_OUTER_NODES = 24
#: The outer variables are integrated over +-W_MAX standard deviations (the mass beyond: 1e-15).
W_MAX = 7.0
#: Tolerance of the quantiles' root search (of sqrt(tr Sigma)), and its iteration bound.
XTOL = 1e-7
MAX_ITERATIONS = 60


@functools.lru_cache(maxsize=8)
def _hermite(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Nodes and weights of the n-point Gauss-Hermite rule for the standard normal (weights sum to 1)."""
    x, w = np.polynomial.hermite_e.hermegauss(n)
    w = w / math.sqrt(2.0 * math.pi)
    x.flags.writeable = False
    w.flags.writeable = False
    return x, w


@functools.lru_cache(maxsize=8)
def _legendre(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Nodes and weights of the n-point Gauss-Legendre rule on [-1, 1]."""
    x, w = np.polynomial.legendre.leggauss(n)
    x.flags.writeable = False
    w.flags.writeable = False
    return x, w


@functools.lru_cache(maxsize=8)
def _maps(n: int) -> tuple[np.ndarray, np.ndarray]:
    """The four node maps g(v) of [0, 1] onto itself and their derivatives times the
    Gauss-Legendre weights, (4, n): index 0 linear (both ends clipped), 1 cosine at the low end,
    2 at the high end, 3 at both (``_map_nodes``)."""
    u, gw = _legendre(n)
    v = 0.5 * (u + 1.0)
    g = np.stack([v, 1.0 - np.cos(0.5 * math.pi * v), np.sin(0.5 * math.pi * v), 0.5 * (1.0 - np.cos(math.pi * v))])
    dg = np.stack([np.ones_like(v), 0.5 * math.pi * np.sin(0.5 * math.pi * v), 0.5 * math.pi * np.cos(0.5 * math.pi * v),
                   0.5 * math.pi * np.sin(math.pi * v)])
    dgw = dg * 0.5 * gw[None, :]  # dv/du = 1/2
    g.flags.writeable = False
    dgw.flags.writeable = False
    return g, dgw


_SQRT_2PI = math.sqrt(2.0 * math.pi)
_SQRT2 = math.sqrt(2.0)


def _pivoted_cholesky(cov: list[list[float]]) -> list[list[float]]:
    """Columns l_j (each a list of c floats) with sum_j l_j l_j^T = cov, the smallest remaining
    pivot above round-off first (a pivot at round-off is a direction without spread and is
    dropped, so the columns are independent and k = the rank).  Smallest first: the last column,
    the variable the CDF solves exactly, then carries the largest conditional spread, and its
    Phi terms are smooth in the outer variables."""
    c = len(cov)
    a = [row[:] for row in cov]
    scale = max(max(cov[i][i] for i in range(c)), 0.0)
    cols: list[list[float]] = []
    free = list(range(c))
    while free:
        live = [i for i in free if a[i][i] > 1e-13 * scale]
        if not live:
            break
        j = min(live, key=lambda i: a[i][i])
        d = a[j][j]
        col = [a[i][j] / math.sqrt(d) for i in range(c)]
        cols.append(col)
        for i in range(c):
            for m in range(c):
                a[i][m] -= col[i] * col[m]
        free = [i for i in live if i != j]
    return cols


def _orthonormal(vectors: list[list[float]]) -> list[list[float]]:
    """Gram-Schmidt (twice) of independent vectors."""
    out: list[list[float]] = []
    for v in vectors:
        u = v[:]
        for _ in range(2):
            for q in out:
                d = sum(a * b for a, b in zip(u, q))
                u = [a - d * b for a, b in zip(u, q)]
        n = math.sqrt(sum(a * a for a in u))
        out.append([a / n for a in u])
    return out


@njit(cache=True)
def _interval(b: np.ndarray, col: np.ndarray, proj: np.ndarray, r: float) -> tuple[float, float, int, bool]:
    """Where the ball |x| <= r meets the slice b + col t + (inner columns): |P (b + col t)| <= r,
    clipped to +-W_MAX; returns (lo, hi, node map index, non-empty)."""
    c = b.shape[0]
    aa = 0.0
    bb = 0.0
    pp = 0.0
    for i in range(c):
        pi = 0.0
        qi = 0.0
        for m in range(c):
            pi += proj[i, m] * b[m]
            qi += proj[i, m] * col[m]
        aa += qi * qi
        bb += pi * qi
        pp += pi * pi
    disc = bb * bb - aa * (pp - r * r)
    if not disc > 0.0:
        return 0.0, 0.0, 0, False
    sq = math.sqrt(disc)
    lo_raw = (-bb - sq) / aa
    hi_raw = (-bb + sq) / aa
    lo = min(max(lo_raw, -W_MAX), W_MAX)
    hi = min(max(hi_raw, -W_MAX), W_MAX)
    mode = (1 if lo_raw > -W_MAX else 0) + (2 if hi_raw < W_MAX else 0)
    return lo, hi, mode, hi > lo


@njit(cache=True)
def _leaf(b: np.ndarray, col: np.ndarray, r: float) -> tuple[float, float]:
    """P(|b + col t| <= r) over t ~ N(0, 1), and its derivative in r (an interval of t)."""
    aa = 0.0
    bb = 0.0
    cc = -r * r
    for i in range(b.shape[0]):
        aa += col[i] * col[i]
        bb += b[i] * col[i]
        cc += b[i] * b[i]
    disc = bb * bb - aa * cc
    if not disc > 0.0:
        return 0.0, 0.0
    sq = math.sqrt(disc)
    t1 = (-bb - sq) / aa
    t2 = (-bb + sq) / aa
    p = 0.5 * math.erfc(-t2 / _SQRT2) - 0.5 * math.erfc(-t1 / _SQRT2)
    d = (math.exp(-0.5 * t1 * t1) + math.exp(-0.5 * t2 * t2)) / _SQRT_2PI * r / sq
    return p, d


@njit(cache=True)
def _cdf_pdf(mu: np.ndarray, cols: np.ndarray, projs: np.ndarray, r: np.ndarray, g: np.ndarray,
             dgw: np.ndarray, cdf: np.ndarray, pdf: np.ndarray) -> None:
    """The module doc's nested rule for k = 1-3 columns, per r."""
    k = cols.shape[0]
    c = mu.shape[0]
    n = g.shape[1]
    b1 = np.empty(c)
    b2 = np.empty(c)
    for ir in range(r.shape[0]):
        rr = r[ir]
        f_sum = 0.0
        d_sum = 0.0
        if k == 1:
            f_sum, d_sum = _leaf(mu, cols[0], rr)
        else:
            lo, hi, mode, ok = _interval(mu, cols[0], projs[0], rr)
            if ok:
                span = hi - lo
                for i in range(n):
                    t = lo + span * g[mode, i]
                    w = span * dgw[mode, i] * math.exp(-0.5 * t * t) / _SQRT_2PI
                    for m in range(c):
                        b1[m] = mu[m] + t * cols[0, m]
                    if k == 2:
                        f, d = _leaf(b1, cols[1], rr)
                        f_sum += w * f
                        d_sum += w * d
                        continue
                    lo2, hi2, mode2, ok2 = _interval(b1, cols[1], projs[1], rr)
                    if not ok2:
                        continue
                    span2 = hi2 - lo2
                    for j in range(n):
                        t2 = lo2 + span2 * g[mode2, j]
                        w2 = w * span2 * dgw[mode2, j] * math.exp(-0.5 * t2 * t2) / _SQRT_2PI
                        for m in range(c):
                            b2[m] = b1[m] + t2 * cols[1, m]
                        f, d = _leaf(b2, cols[2], rr)
                        f_sum += w2 * f
                        d_sum += w2 * d
        cdf[ir] = f_sum
        pdf[ir] = d_sum


@njit(cache=True)
def _mean_leaf(b: np.ndarray, col: np.ndarray, u: np.ndarray, gw: np.ndarray) -> float:
    """E_t |b + col t| over t ~ N(0, 1): Gauss-Legendre on each side of the point of the line
    nearest the origin, where |b + col t| has its kink (its cone point when the line meets 0),
    over +-W_MAX."""
    aa = 0.0
    bb = 0.0
    for i in range(b.shape[0]):
        aa += col[i] * col[i]
        bb += b[i] * col[i]
    t0 = min(max(-bb / aa, -W_MAX), W_MAX)
    total = 0.0
    for lo, hi in ((-W_MAX, t0), (t0, W_MAX)):
        half = 0.5 * (hi - lo)
        if half <= 0.0:
            continue
        mid = 0.5 * (hi + lo)
        for i in range(u.shape[0]):
            t = mid + half * u[i]
            s = 0.0
            for e in range(b.shape[0]):
                v = b[e] + t * col[e]
                s += v * v
            total += half * gw[i] * math.exp(-0.5 * t * t) / _SQRT_2PI * math.sqrt(s)
    return total


@njit(cache=True)
def _mean_norm(mu: np.ndarray, cols: np.ndarray, x: np.ndarray, w: np.ndarray, u: np.ndarray,
               gw: np.ndarray) -> float:
    """E|mu + sum_j cols_j w_j|: the outer variables by the Gauss-Hermite rule (x, w), the last by
    ``_mean_leaf`` (Gauss-Legendre (u, gw) on each side of its kink)."""
    k = cols.shape[0]
    c = mu.shape[0]
    if k == 1:
        return _mean_leaf(mu, cols[0], u, gw)
    n = x.shape[0]
    b1 = np.empty(c)
    b2 = np.empty(c)
    total = 0.0
    for i in range(n):
        for e in range(c):
            b1[e] = mu[e] + x[i] * cols[0, e]
        if k == 2:
            total += w[i] * _mean_leaf(b1, cols[1], u, gw)
            continue
        for j in range(n):
            for e in range(c):
                b2[e] = b1[e] + x[j] * cols[1, e]
            total += w[i] * w[j] * _mean_leaf(b2, cols[2], u, gw)
    return total


class NormDistribution:
    """|X| for X ~ N(mu, cov), 1-3 components (module doc)."""

    def __init__(self, mu: np.ndarray, cov: np.ndarray, nodes: int = NODES) -> None:
        mu = np.asarray(mu, dtype=float)
        cov = np.asarray(cov, dtype=float)
        c = mu.shape[0]
        if not 1 <= c <= 3 or cov.shape != (c, c):
            raise ValueError("a norm of 1-3 Gaussian components")
        sym = [[0.5 * (float(cov[i, j]) + float(cov[j, i])) for j in range(c)] for i in range(c)]
        self.mu = mu.copy()
        self.m = math.sqrt(float(np.sum(mu * mu)))
        self.trace = float(sum(sym[i][i] for i in range(c)))
        self.scale = math.sqrt(max(self.trace, 0.0))
        self.cols = [np.array(col) for col in _pivoted_cholesky(sym)]
        k = len(self.cols)
        # for outer variable j, the projection off the span of the inner columns j+1..k-1
        self.proj = []
        for j in range(k - 1):
            q = _orthonormal([list(v) for v in self.cols[j + 1:]])
            p = np.eye(c)
            for v in q:
                p = p - np.outer(v, v)
            self.proj.append(p)
        self.nodes = nodes
        c_ = mu.shape[0]
        self._cols = np.array(self.cols).reshape(len(self.cols), c_)
        self._projs = np.array(self.proj).reshape(len(self.proj), c_, c_) if self.proj else np.zeros((1, c_, c_))

    def cdf_pdf(self, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """P(|X| <= r) and its derivative, for an array of r (module doc)."""
        r = np.maximum(np.asarray(r, dtype=float), 0.0)
        if not self.cols:
            return (self.m <= r).astype(float), np.zeros(r.shape[0])
        g, dgw = _maps(self.nodes)
        cdf, pdf = np.empty(r.shape[0]), np.empty(r.shape[0])
        _cdf_pdf(self.mu, self._cols, self._projs, r, g, dgw, cdf, pdf)
        return cdf, pdf

    def cdf(self, r: float) -> float:
        """P(|X| <= r)."""
        return float(self.cdf_pdf(np.array([r]))[0][0])

    def quantiles(self, p: np.ndarray, start: np.ndarray | None = None) -> np.ndarray:
        """The r with P(|X| <= r) = p, for an array of p: Newton on log F against log r (F ~ r^k
        near 0, so the lower tail of a norm near zero converges as fast as the upper), safeguarded
        by bisection in [0, |mu| + (W_MAX + 1) sqrt(tr cov)]."""
        p = np.asarray(p, dtype=float)
        if not self.cols:
            return np.full(p.shape, self.m)
        lo = np.zeros(p.shape)
        hi = np.full(p.shape, self.m + (W_MAX + 1.0) * self.scale)
        x = 0.5 * hi if start is None else np.asarray(start, dtype=float)
        x = np.where((x > lo) & (x < hi), x, 0.5 * (lo + hi))
        tol = XTOL * self.scale
        for _ in range(MAX_ITERATIONS):
            f, d = self.cdf_pdf(x)
            below = f < p
            lo, hi = np.where(below, x, lo), np.where(below, hi, x)
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                # log F(r) - log p = 0 in log r: step -(log F - log p) F / (r f)
                nxt = x * np.exp(-(np.log(f) - np.log(p)) * f / (x * d))
            bad = ~np.isfinite(nxt) | (nxt < lo) | (nxt > hi)
            nxt = np.where(bad, 0.5 * (lo + hi), nxt)
            conv = (np.abs(nxt - x) <= tol) | (hi - lo <= tol)
            x = np.where(conv, x, nxt)  # a converged end stays put while the other one iterates
            if conv.all():
                break
        return x

    def quantile(self, p: float) -> float:
        return float(self.quantiles(np.array([p]))[0])

    def moments(self, nodes: int = MEAN_NODES) -> tuple[float, float]:
        """(E|X|, std |X|): ``_mean_norm``; E|X|^2 = |mu|^2 + tr cov."""
        k = len(self.cols)
        if k == 0:
            return self.m, 0.0
        x, w = _hermite(MEAN_OUTER_NODES)
        u, gw = _legendre(nodes)
        mean = _mean_norm(self.mu, self._cols, x, w, u, gw)
        var = self.m * self.m + self.trace - mean * mean
        return mean, math.sqrt(max(var, 0.0))


def norm_band(mu: np.ndarray, cov: np.ndarray, tail_p: float, nodes: int = NODES) -> dict[str, float]:
    """Mean, std and the ``tail_p`` / 1 - ``tail_p`` points of |X| for X ~ N(mu, cov)."""
    d = NormDistribution(mu, cov, nodes)
    mean, std = d.moments()
    lower, upper = d.quantiles(np.array([tail_p, 1.0 - tail_p]), np.array([mean - 3.0 * std, mean + 3.0 * std]))
    return {"mean": mean, "std": std, "lower": float(lower), "upper": float(upper)}
