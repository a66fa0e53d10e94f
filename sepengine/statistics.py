"""Statistics of the separation outputs under parameter dispersion (Jeyakumar & Nageswara Rao 2006,
Sec. 3): the first-order second-moment method of eqs (21)-(22), variance-share sensitivities, a
shardable Monte Carlo, and the comparison of the two.

FOSM (eqs 21-22).  For an output Psi(x_1..x_n) of independent parameters with means x* and
variances Var(x_i)::

    E(Psi)   ~ Psi(x*) + 1/2 sum_i Var(x_i) d2Psi/dx_i2      (21)
    Var(Psi) ~ sum_i Var(x_i) (dPsi/dx_i)^2                   (22)

The derivatives are central differences with step h_i = sigma_i (one standard deviation of
parameter i, case units), all 2n+1 cases (nominal, +h_i, -h_i) integrated in ONE batched engine
call.  Why h = sigma: the first difference is then the secant over +-1 sigma - the slope that
matters for the variance over the band the parameter actually spans, rather than a tangent at one
point - and the second difference (Psi+ - 2 Psi0 + Psi-)/h^2 is exact for a quadratic, so eq (21)
is exact for quadratic outputs; a smaller h would only amplify the engine's round-off (the
outputs are smooth in the parameters because the step is a fixed fraction of the quarter period,
so the step count never changes).  Band: E +- 3 sqrt(Var) (the paper's 99.9 % statement).

Derived outputs (|omega| per body, eq 18; v_R, eq 19; d_R, eq 20) are given two ways:

* ``direct`` (the default, reported under ``statistics``): eqs (21)-(22) applied to the derived
  output as a function of the parameters.  It keeps every correlation - r, q, p of a body share
  the same inputs, the two bodies' positions are tied by the spring impulse - so it is the
  method's own answer for the quantity;
* ``postprocessed`` (reported under ``statistics_postprocessed``): the paper's route (Sec. 4,
  "utilizing the statistical data of Table 4"), eqs (21)-(22) applied to sqrt(sum w_k^2) with the
  components w_k taken as independent random variables with the component means and variances
  (for v_R and d_R the components are the ongoing-minus-spent differences, variances added).
  It reproduces the paper's |omega|, v_R and d_R numbers from its own Table 4 (tests), but it
  ignores the correlations and is poor when the norm is near zero, where |omega| is far from
  linear in its components (the spent body).

Monte Carlo.  N samples in fixed blocks of ``BLOCK_SIZE``; block k draws its scores from
``SeedSequence(seed, spawn_key=(k,))`` (= ``SeedSequence(seed).spawn(K)[k]``), so a block's
numbers do not depend on which process or chunk ran it.  A block's reduction is kept per block
(count, mean, M2, min, max per output); the final moments fold the blocks in block order (Chan et
al.'s pairwise update), so the floating-point sums are the same whether the blocks ran in one
chunk or in many shards.  Tail quantiles are exact: each partial keeps the ``k`` smallest and
largest values per output, which merge exactly (``tail_size``).  Histograms use bin edges fixed
before sampling from the FOSM band, so counts merge by addition.  ``run_blocks(plan, a, b)``
returns a partial for blocks [a, b), ``merge`` combines partials, ``finalize`` gives the numbers.

Latin hypercube with blocking: each block is its own Latin hypercube of its size (stratified per
block, not across the N samples), so blocks stay independent and shardable; the union keeps the
per-block stratification.  The standard errors quoted use the i.i.d. formulas, which are
conservative for LHS on outputs monotone in their inputs.

Quantiles are numpy's default ("linear") definition on the valid samples: the value at position
(n - 1) p of the sorted sample, interpolated.  ``lower``/``upper`` of a Monte Carlo output are the
0.135 % and 99.865 % points, the probability content of the FOSM's +-3 sigma for a normal output.
"""

from __future__ import annotations

import base64
import math
import secrets
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import __version__, batch, dispersion
from . import layout as L
from .analysis import AnalysisSpec, Cancelled, Progress, ShouldCancel
from .batch import CaseArrays, Parameter
from .case import SeparationCase
from .nominal import run_nominal
from .results import outputs
from .separation import simulate

#: Samples per Monte Carlo block: the unit of random streams, of reduction and of sharding.
BLOCK_SIZE = 4096
#: Lower and upper tail probability of the Monte Carlo band (the normal mass outside +-3 sigma).
TAIL_P = 0.0013498980316301035
#: Monte Carlo histogram: bins over the FOSM band widened (``_histogram_edges``), plus under/overflow.
HIST_BINS = 64
#: Comparison flag: a band end may differ from the Monte Carlo's by this fraction of the Monte
#: Carlo band width (upper - lower), plus 3 standard errors of that quantile.
BAND_MARGIN = 0.10
#: Two-sided 95 % normal quantile, for order-statistic confidence intervals of the MC quantiles.
_Z95 = 1.959963984540054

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
    (eq 19), d_R (eq 20), the separation gap and the minimum clearance of each critical pair."""
    names = [f"{b}.{d}" for b in L.BODY_NAMES for d in L.DOF_NAMES]
    names += [f"body_rate_deg_s.{b}" for b in L.BODY_NAMES]
    names += ["relative_velocity_m_s", "relative_distance_m", "gap_m"]
    names += [f"clearance.{p.name}.min_m" for p in case.critical_pairs]
    return names


# ----------------------------------------------------------------------------- FOSM (eqs 21-22)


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
    """Integrate one batch of parameter rows (case units) at ``case.integration.step``; returns
    the (B, K) outputs ``names`` (NaN where a case failed) and the (B,) kernel status."""
    base = batch.pack(case) if base is None else base
    arrays = dispersion.apply(base, params, values)
    assert case.integration.step is not None  # SeparationCase fills the model's default step
    res = simulate(arrays.params, arrays.springs, arrays.points, case.integration.step)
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


# ----------------------------------------------------------------------------- Monte Carlo


def tail_size(samples: int, p: float = TAIL_P) -> int:
    """How many smallest (and largest) values per output a partial keeps: enough for the linear
    quantile at position (n-1)p and for its 95 % order-statistic interval, for any n <= samples."""
    np_ = samples * p
    return int(min(samples, math.floor(np_ + 3.0 * math.sqrt(np_ * (1.0 - p))) + 3))


@dataclass(frozen=True)
class MonteCarloPlan:
    """Everything fixed before sampling: the case, its dispersion table, the outputs, the seed and
    sample count, the sampling scheme, the block size and the histogram edges."""

    case: SeparationCase
    params: tuple[Parameter, ...]
    names: tuple[str, ...]
    seed: int
    samples: int
    sampling: str
    block_size: int
    edges: np.ndarray  # (K, HIST_BINS + 1)
    base: CaseArrays = field(repr=False)

    @property
    def blocks(self) -> int:
        return -(-self.samples // self.block_size)

    @property
    def tail(self) -> int:
        return tail_size(self.samples)

    def block_range(self, k: int) -> tuple[int, int]:
        lo = k * self.block_size
        return lo, min(lo + self.block_size, self.samples)


@dataclass
class Partial:
    """Mergeable reduction of some blocks of a plan.

    ``moments[k]`` = (count, mean, M2, min, max) rows (5, K) of block k; ``low``/``high`` = the
    ``tail`` smallest / largest values per output (K, tail), padded with +inf / -inf;
    ``hist`` = counts (K, HIST_BINS + 2): underflow, bins, overflow; ``invalid`` = rejected
    samples per reason; ``failed`` = integrated samples per failing kernel status."""

    moments: dict[int, np.ndarray]
    low: np.ndarray
    high: np.ndarray
    hist: np.ndarray
    invalid: dict[str, int]
    failed: dict[str, int]


def _histogram_edges(f: EngineFosm) -> np.ndarray:
    """Bin edges per output decided before sampling: E +- (6 sigma + 3 |E - Psi0|) from the FOSM,
    widened so the second-order shift of a strongly nonlinear output (|omega| near zero) is
    covered; a zero-width band gets a band of 1e-9 relative around the nominal."""
    r = f.result
    half = 6.0 * r.std + 3.0 * np.abs(r.mean - r.nominal)
    centre = np.where(np.isfinite(r.mean), r.mean, 0.0)
    half = np.where(np.isfinite(half) & (half > 0.0), half, 1e-9 * np.maximum(np.abs(centre), 1.0))
    return np.linspace(centre - half, centre + half, HIST_BINS + 1, axis=1)


def plan_montecarlo(case: SeparationCase, samples: int, seed: int | None = None, sampling: str = "random",
                    fosm_result: EngineFosm | None = None, block_size: int = BLOCK_SIZE) -> MonteCarloPlan:
    """Fix a Monte Carlo analysis.  ``seed`` None draws a fresh 63-bit seed from ``secrets`` (it is
    stored in the plan and the result, so the run can be repeated)."""
    if samples < 1:
        raise ValueError("samples must be positive")
    if sampling not in ("random", "lhs"):
        raise ValueError(f"unknown sampling {sampling!r}")
    if seed is None:
        seed = secrets.randbits(63)
    f = engine_fosm(case) if fosm_result is None else fosm_result
    return MonteCarloPlan(case, tuple(f.params), tuple(f.names), int(seed), int(samples), sampling,
                          int(block_size), _histogram_edges(f), batch.pack(case))


def block_values(plan: MonteCarloPlan, k: int) -> np.ndarray:
    """Parameter values (m, n) of block k, case units, from block k's own stream."""
    lo, hi = plan.block_range(k)
    rng = np.random.default_rng(np.random.SeedSequence(plan.seed, spawn_key=(k,)))
    z = dispersion.standard_scores(rng, hi - lo, len(plan.params), plan.sampling)  # type: ignore[arg-type]
    return dispersion.values_from_scores(plan.params, z)


def empty_partial(plan: MonteCarloPlan) -> Partial:
    """The partial of no blocks."""
    kk = len(plan.names)
    return Partial({}, np.full((kk, plan.tail), np.inf), np.full((kk, plan.tail), -np.inf),
                   np.zeros((kk, HIST_BINS + 2), dtype=np.int64), {}, {})


def _add_counts(into: dict[str, int], more: dict[str, int]) -> None:
    for key, n in more.items():
        into[key] = into.get(key, 0) + n


def _block(plan: MonteCarloPlan, k: int, acc: Partial) -> None:
    values = block_values(plan, k)
    ok, reasons = dispersion.validity(plan.case, plan.params, values)
    psi, status = engine_outputs(plan.case, plan.params, values[ok], plan.names, plan.base)
    reduce_block(plan, k, psi, status, reasons, acc)


def reduce_block(plan: MonteCarloPlan, k: int, psi: np.ndarray, status: np.ndarray, reasons: dict[str, int],
                 acc: Partial) -> None:
    """Fold block k's outputs ``psi`` (m, K), kernel ``status`` (m,) and rejection counts into ``acc``."""
    _add_counts(acc.invalid, reasons)
    for code in np.unique(status[status != L.STATUS_OK]):
        _add_counts(acc.failed, {L.STATUS_NAMES[int(code)]: int(np.count_nonzero(status == code))})
    x = np.ascontiguousarray(psi.T)  # (K, m): reductions along contiguous rows
    kk, tail = x.shape[0], plan.tail
    mom = np.full((5, kk), np.nan)
    low, high = np.full((kk, tail), np.inf), np.full((kk, tail), -np.inf)
    for j in range(kk):
        v = x[j][np.isfinite(x[j])]
        n = v.shape[0]
        mom[0, j] = n
        if n:
            mean = np.mean(v)
            mom[1, j], mom[2, j] = mean, np.sum((v - mean) ** 2)
            mom[3, j], mom[4, j] = np.min(v), np.max(v)
            s = np.sort(v)
            low[j, :min(n, tail)] = s[:tail]
            high[j, :min(n, tail)] = s[::-1][:tail]
            idx = np.searchsorted(plan.edges[j], v, side="right")  # 0 underflow .. HIST_BINS+1 overflow
            acc.hist[j] += np.bincount(idx, minlength=HIST_BINS + 2)
    acc.moments[k] = mom
    acc.low = np.sort(np.concatenate([acc.low, low], axis=1), axis=1)[:, :tail]
    acc.high = -np.sort(-np.concatenate([acc.high, high], axis=1), axis=1)[:, :tail]


#: The outputs ``sample_table`` lists beside the sampled inputs.
SAMPLE_OUTPUTS = ("relative_velocity_m_s", "relative_distance_m", "gap_m", "body_rate_deg_s.ongoing",
                  "body_rate_deg_s.spent")


def sample_table(plan: MonteCarloPlan, start: int, count: int,
                 outputs_: Sequence[str] = SAMPLE_OUTPUTS) -> dict[str, list[Any]]:
    """Samples [start, start + count) of a Monte Carlo plan, regenerated from the plan's seed:
    each sample's index, its parameter values (case units, by path), whether it was a physically
    possible body (``valid``; rejected samples are not integrated), the kernel status and the
    outputs.  Nothing is stored per sample: the blocks' own streams make any sample reproducible,
    so an export of a million-sample run costs only the integration of what is exported."""
    if start < 0 or count < 0 or start + count > plan.samples:
        raise ValueError(f"samples [{start}, {start + count}) outside [0, {plan.samples})")
    cols: dict[str, list[Any]] = {"sample": [], **{p.path: [] for p in plan.params}, "valid": [], "status": [],
                                  **{n: [] for n in outputs_}}
    k = start // plan.block_size
    while count > 0 and k < plan.blocks:
        lo, hi = plan.block_range(k)
        a, b = max(start, lo), min(start + count, hi)
        values = block_values(plan, k)[a - lo:b - lo]
        ok, _ = dispersion.validity(plan.case, plan.params, values)
        psi = np.full((b - a, len(outputs_)), np.nan)
        status = np.full(b - a, -1, dtype=np.int64)
        if ok.any():
            psi[ok], status[ok] = engine_outputs(plan.case, plan.params, values[ok], outputs_, plan.base)
        cols["sample"].extend(range(a, b))
        for j, p in enumerate(plan.params):
            cols[p.path].extend(float(v) for v in values[:, j])
        cols["valid"].extend(bool(v) for v in ok)
        cols["status"].extend(L.STATUS_NAMES.get(int(c), "rejected") if c >= 0 else "rejected" for c in status)
        for j, n in enumerate(outputs_):
            cols[n].extend(_f(v) for v in psi[:, j])
        count -= b - a
        start = b
        k += 1
    return cols


def run_blocks(plan: MonteCarloPlan, a: int, b: int, *, progress: Progress | None = None,
               should_cancel: ShouldCancel | None = None, progress_span: tuple[float, float] = (0.0, 1.0)) -> Partial:
    """Integrate and reduce blocks [a, b) of the plan, one engine call per block.

    ``should_cancel`` is asked before every block (raises ``Cancelled``); ``progress`` is told the
    fraction done, mapped into ``progress_span``, after every block."""
    if not (0 <= a <= b <= plan.blocks):
        raise ValueError(f"blocks [{a}, {b}) outside [0, {plan.blocks})")
    acc = empty_partial(plan)
    p0, p1 = progress_span
    for k in range(a, b):
        if should_cancel is not None and should_cancel():
            raise Cancelled("cancelled")
        _block(plan, k, acc)
        if progress is not None:
            progress(p0 + (p1 - p0) * (k + 1 - a) / max(b - a, 1))
    return acc


def merge(plan: MonteCarloPlan, partials: Sequence[Partial]) -> Partial:
    """Combine partials of disjoint block ranges, in any order: the result is exact (blocks are
    kept apart until ``finalize``; tails and histograms merge exactly)."""
    acc = empty_partial(plan)
    for p in partials:
        overlap = acc.moments.keys() & p.moments.keys()
        if overlap:
            raise ValueError(f"blocks {sorted(overlap)} appear in two partials")
        acc.moments.update(p.moments)
        acc.low = np.sort(np.concatenate([acc.low, p.low], axis=1), axis=1)[:, :plan.tail]
        acc.high = -np.sort(-np.concatenate([acc.high, p.high], axis=1), axis=1)[:, :plan.tail]
        acc.hist += p.hist
        _add_counts(acc.invalid, p.invalid)
        _add_counts(acc.failed, p.failed)
    return acc


def array_to_json(a: np.ndarray) -> dict[str, Any]:
    """An array as JSON-ready data that loads back bit for bit: dtype, shape and the raw
    little-endian bytes in base64 (decimal text would lose the exactness of NaN payloads and
    cost a float formatting per value; +-inf padding needs no special case)."""
    a = np.ascontiguousarray(a)
    dtype = a.dtype.newbyteorder("<")
    return {"dtype": dtype.str, "shape": list(a.shape), "data": base64.b64encode(a.astype(dtype).tobytes()).decode()}


def array_from_json(d: dict[str, Any]) -> np.ndarray:
    """The inverse of ``array_to_json`` (a writable native-order copy)."""
    raw = base64.b64decode(d["data"])
    return np.frombuffer(raw, dtype=np.dtype(d["dtype"])).reshape(d["shape"]).astype(np.dtype(d["dtype"]).newbyteorder("="))


def partial_to_json(p: Partial) -> dict[str, Any]:
    """A partial as JSON-ready data (``partial_from_json`` restores it exactly), so a shard's
    reduction can be stored by one process and merged by another."""
    blocks = sorted(p.moments)
    moments = np.stack([p.moments[k] for k in blocks]) if blocks else np.zeros((0, 5, p.low.shape[0]))
    return {"blocks": blocks, "moments": array_to_json(moments), "low": array_to_json(p.low),
            "high": array_to_json(p.high), "hist": array_to_json(p.hist),
            "invalid": dict(p.invalid), "failed": dict(p.failed)}


def partial_from_json(d: dict[str, Any]) -> Partial:
    """The inverse of ``partial_to_json``."""
    moments = array_from_json(d["moments"])
    return Partial({int(k): moments[i] for i, k in enumerate(d["blocks"])}, array_from_json(d["low"]),
                   array_from_json(d["high"]), array_from_json(d["hist"]),
                   {str(k): int(v) for k, v in d["invalid"].items()}, {str(k): int(v) for k, v in d["failed"].items()})


def restore_plan(case: SeparationCase, samples: int, seed: int, sampling: str, edges: np.ndarray,
                 block_size: int = BLOCK_SIZE) -> MonteCarloPlan:
    """The plan ``plan_montecarlo`` made, rebuilt from its stored seed and histogram edges without
    the FOSM (the table and output names follow from the case alone), so every shard of a run
    samples and bins exactly as the process that planned it."""
    return MonteCarloPlan(case, tuple(dispersion.table(case)), tuple(output_names(case)), int(seed), int(samples),
                          sampling, int(block_size), np.asarray(edges, dtype=float), batch.pack(case))


def _quantile(low: np.ndarray, high: np.ndarray, n: int, p: float) -> tuple[float, float]:
    """Linear-interpolated quantile at position (n-1)p from the kept tails, and its standard
    error from the distribution-free 95 % order-statistic interval np -+ 1.96 sqrt(np(1-p))."""
    if n == 0:
        return math.nan, math.nan

    def order(i: int) -> float:  # i-th smallest (0-based) of the n values
        i = min(max(i, 0), n - 1)
        if i < low.shape[0]:
            return float(low[i])
        if n - 1 - i < high.shape[0]:
            return float(high[n - 1 - i])
        raise ValueError(f"order statistic {i} of {n} is outside the kept tails (tail_size too small)")

    pos = (n - 1) * p
    i = math.floor(pos)
    q = order(i) + (pos - i) * (order(i + 1) - order(i)) if i + 1 < n else order(i)
    half = _Z95 * math.sqrt(n * p * (1.0 - p))
    se = (order(math.ceil(n * p + half)) - order(math.floor(n * p - half))) / (2.0 * _Z95)
    return q, se


def finalize(plan: MonteCarloPlan, part: Partial) -> dict[str, Any]:
    """Monte Carlo statistics per output from a partial holding every block of the plan.

    Per output: mean, std (n-1), lower/upper = the TAIL_P and 1-TAIL_P quantiles, min, max,
    valid count n, standard errors of mean (s/sqrt n), std (s/sqrt(2(n-1)), normal theory) and
    of both quantiles (order-statistic interval)."""
    missing = sorted(set(range(plan.blocks)) - part.moments.keys())
    if missing:
        raise ValueError(f"blocks missing: {missing[:10]}{'...' if len(missing) > 10 else ''}")
    kk = len(plan.names)
    n = np.zeros(kk)
    mean = np.zeros(kk)
    m2 = np.zeros(kk)
    lo = np.full(kk, np.inf)
    hi = np.full(kk, -np.inf)
    for k in range(plan.blocks):  # block order: the same float operations for any sharding
        mom = part.moments[k]
        nb = mom[0]
        has = nb > 0
        tot = n + nb
        delta = np.where(has, mom[1] - mean, 0.0)
        w = np.divide(nb, tot, out=np.zeros(kk), where=tot > 0)
        mean = mean + delta * w
        m2 = m2 + np.where(has, mom[2] + delta**2 * n * w, 0.0)
        lo = np.where(has, np.minimum(lo, mom[3]), lo)
        hi = np.where(has, np.maximum(hi, mom[4]), hi)
        n = tot
    stats: dict[str, Any] = {}
    for j, name in enumerate(plan.names):
        nj = int(n[j])
        if nj == 0:
            stats[name] = {"mean": None, "std": None, "lower": None, "upper": None, "n": 0}
            continue
        std = math.sqrt(m2[j] / (nj - 1)) if nj > 1 else math.nan
        ql, ql_se = _quantile(part.low[j], part.high[j], nj, TAIL_P)
        qu, qu_se = _quantile(part.low[j], part.high[j], nj, 1.0 - TAIL_P)
        stats[name] = {
            "mean": _f(mean[j]), "std": _f(std), "lower": _f(ql), "upper": _f(qu),
            "min": _f(lo[j]), "max": _f(hi[j]), "n": nj,
            "mean_se": _f(std / math.sqrt(nj)) if nj > 1 else None,
            "std_se": _f(std / math.sqrt(2.0 * (nj - 1))) if nj > 1 else None,
            "lower_se": _f(ql_se), "upper_se": _f(qu_se),
        }
    rejected = part.invalid.get("rejected", 0)
    return {
        "seed": plan.seed,
        "samples": plan.samples,
        "sampling": plan.sampling,
        "block_size": plan.block_size,
        "valid_samples": plan.samples - rejected,
        "invalid_samples": rejected,
        "invalid_reasons": {k: v for k, v in sorted(part.invalid.items()) if k != "rejected"},
        "failed_samples": dict(sorted(part.failed.items())),
        "statistics": stats,
        "histograms": {
            name: {"edges": [float(e) for e in plan.edges[j]],
                   "counts": [int(c) for c in part.hist[j, 1:-1]],
                   "underflow": int(part.hist[j, 0]), "overflow": int(part.hist[j, -1])}
            for j, name in enumerate(plan.names)
        },
    }


def run_montecarlo(plan: MonteCarloPlan, *, progress: Progress | None = None,
                   should_cancel: ShouldCancel | None = None,
                   progress_span: tuple[float, float] = (0.0, 1.0)) -> dict[str, Any]:
    """All blocks of the plan in this process, then ``finalize``."""
    return finalize(plan, run_blocks(plan, 0, plan.blocks, progress=progress, should_cancel=should_cancel,
                                     progress_span=progress_span))


# ----------------------------------------------------------------------------- comparison


def compare(fosm_stats: dict[str, dict[str, Any]], mc_stats: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """FOSM beside Monte Carlo per output.

    ``flag`` is True when a FOSM band end (E -+ 3 sigma) differs from the Monte Carlo point
    (0.135 % / 99.865 %) by more than BAND_MARGIN of the Monte Carlo band width plus 3 standard
    errors of that point: a tenth of the band is where a design margin read from the FOSM band
    is materially wrong, and the standard-error term keeps sampling noise at modest N from
    raising the flag.  ``mean_z`` is (E_FOSM - mean_MC) / SE(mean_MC) (None, like ``std_ratio``,
    for an output whose Monte Carlo spread is round-off only)."""
    out: dict[str, Any] = {}
    for name, m in mc_stats.items():
        f = fosm_stats.get(name)
        if f is None or m.get("mean") is None or f.get("mean") is None or f.get("std") is None:
            continue
        width = (m["upper"] - m["lower"]) if m.get("upper") is not None and m.get("lower") is not None else None
        row: dict[str, Any] = {"fosm": {k: f[k] for k in ("mean", "std", "lower", "upper")},
                               "montecarlo": {k: m.get(k) for k in ("mean", "std", "lower", "upper")}}
        # an output that does not vary has only round-off spread: no z-score or ratio is meaningful
        varies = bool(m.get("std")) and m["std"] > 1e-12 * max(abs(m["mean"]), 1.0)
        row["mean_z"] = _f((f["mean"] - m["mean"]) / m["mean_se"]) if varies and m.get("mean_se") else None
        row["std_ratio"] = _f(f["std"] / m["std"]) if varies else None
        flag = None
        if width is not None:
            tol_l = BAND_MARGIN * width + 3.0 * (m.get("lower_se") or 0.0)
            tol_u = BAND_MARGIN * width + 3.0 * (m.get("upper_se") or 0.0)
            d_l, d_u = f["lower"] - m["lower"], f["upper"] - m["upper"]
            row["lower_diff"], row["upper_diff"] = _f(d_l), _f(d_u)
            scale = max(abs(m["mean"]), 1.0) * 1e-12  # an undispersed output: round-off only
            flag = bool(abs(d_l) > max(tol_l, scale) or abs(d_u) > max(tol_u, scale))
        row["flag"] = flag
        out[name] = row
    return out


# ----------------------------------------------------------------------------- entry point


def _fosm_report(f: EngineFosm) -> dict[str, Any]:
    r = f.result
    idx = {n: k for k, n in enumerate(f.names)}
    stats = {n: f.stats(k) | {"nominal": _f(r.nominal[k])} for n, k in idx.items()}
    pp = postprocessed({n: float(r.mean[k]) for n, k in idx.items()},
                       {n: float(r.variance[k]) for n, k in idx.items()})
    post = {}
    for n, (e, v) in pp.items():
        s = math.sqrt(v) if v >= 0.0 else math.nan
        post[n] = {"mean": _f(e), "std": _f(s), "lower": _f(e - 3.0 * s), "upper": _f(e + 3.0 * s)}
    sens = {n: sensitivity(r.terms[k], float(r.variance[k]), f.params) for n, k in idx.items()}
    return {"statistics": stats, "statistics_postprocessed": post, "sensitivity": sens}


def _analysis_head(case: SeparationCase, spec: AnalysisSpec) -> tuple[dict[str, Any], EngineFosm, dict[str, Any]]:
    """FOSM, the nominal run and the part of the result both methods share; (head, FOSM, report)."""
    f = engine_fosm(case)
    rep = _fosm_report(f)
    out: dict[str, Any] = {
        "case": case.name,
        "method": spec.method,
        "status": "ok",
        "reason": None,
        "engine": {"version": __version__, "spring_model": case.springs.model, "step": case.integration.step},
        "parameters": dispersion.table_json(f.params),
        "nominal": {n: _f(f.result.nominal[k]) for k, n in enumerate(f.names)},
        "fosm_step": "h_i = sigma_i (central differences, 2n+1 cases in one batch)",
        "derived_default": "direct",
        "sensitivity": rep["sensitivity"],
    }
    # The nominal run's report, so that every analysis answers with the same metrics/final_state
    # as ``sepengine run --json`` (one more case: negligible beside the 2n+1).
    nominal_run = run_nominal(case, history=False)
    out.update({k: nominal_run[k] for k in ("metrics", "final_state", "release_state")})
    if not f.ok:
        bad = {L.STATUS_NAMES[int(c)]: int(np.count_nonzero(f.status == c)) for c in np.unique(f.status) if c != 0}
        reason = "FOSM: " + ", ".join(
            [f"{n} of the 2n+1 cases {s}" for s, n in bad.items()] +
            [f"{n} difference points are unphysical ({r})" for r, n in f.invalid_points.items() if r != "rejected"])
        out.update(status="failed", reason=reason)
    return out, f, rep


@dataclass
class MonteCarloSetup:
    """What a Monte Carlo analysis computes once, before sampling: the JSON-ready ``head`` of the
    result (FOSM under ``fosm``, nominal run, parameters), whether the FOSM's 2n+1 cases all
    succeeded (the comparison needs it) and the plan.  A sharded run stores ``head``, ``fosm_ok``
    and the plan's edges and seed, so the FOSM is not recomputed per shard."""

    head: dict[str, Any]
    fosm_ok: bool
    plan: MonteCarloPlan


def prepare_montecarlo(case: SeparationCase, spec: AnalysisSpec) -> MonteCarloSetup:
    """The FOSM part of a Monte Carlo analysis and its plan (``spec.seed`` None draws one)."""
    head, f, rep = _analysis_head(case, spec)
    head["fosm"] = {"statistics": rep["statistics"], "statistics_postprocessed": rep["statistics_postprocessed"]}
    return MonteCarloSetup(head, f.ok, plan_montecarlo(case, spec.samples, spec.seed, spec.sampling, f))


def montecarlo_result(head: dict[str, Any], fosm_ok: bool, mc: dict[str, Any]) -> dict[str, Any]:
    """The Monte Carlo analysis result from its ``head`` (``MonteCarloSetup``) and ``finalize``'s
    output ``mc``: sampling statistics, histograms and the FOSM-vs-Monte-Carlo comparisons."""
    fosm_part = head["fosm"]
    out = {k: v for k, v in head.items() if k != "fosm"}
    out.update({k: mc[k] for k in ("seed", "samples", "sampling", "block_size", "valid_samples", "invalid_samples",
                                   "invalid_reasons", "failed_samples", "histograms")})
    out["statistics"] = mc["statistics"]
    out["fosm"] = fosm_part
    out["comparison"] = compare(fosm_part["statistics"], mc["statistics"]) if fosm_ok else None
    # the paper's route for |omega|, v_R, d_R against the same Monte Carlo
    out["comparison_postprocessed"] = compare(
        fosm_part["statistics_postprocessed"],
        {n: mc["statistics"][n] for n in fosm_part["statistics_postprocessed"]},
    ) if fosm_ok else None
    if mc["valid_samples"] == 0 or all(s["n"] == 0 for s in mc["statistics"].values()):
        out.update(status="failed", reason="Monte Carlo: no sample could be integrated")
    return out


def analyze(case: SeparationCase, spec: AnalysisSpec, progress: Progress | None = None,
            should_cancel: ShouldCancel | None = None) -> dict[str, Any]:
    """FOSM (eqs 21-22) or Monte Carlo of ``case``; the JSON-ready result (module doc).

    ``statistics`` holds, per output, mean, std, lower, upper: +-3 sigma of eqs (21)-(22) for
    ``fosm`` (derived outputs by the direct route), the 0.135 % / 99.865 % points for
    ``montecarlo``.  A Monte Carlo result also holds the FOSM (``fosm``), their ``comparison``
    and ``comparison_postprocessed`` (the paper's post-processed derived outputs vs the MC)."""
    if spec.method not in ("fosm", "montecarlo"):
        raise ValueError(f"statistics.analyze does not run method {spec.method!r}")
    if should_cancel is not None and should_cancel():
        raise Cancelled("cancelled")
    if spec.method == "fosm":
        out, _, rep = _analysis_head(case, spec)
        if progress is not None:
            progress(1.0)
        out["statistics"] = rep["statistics"]
        out["statistics_postprocessed"] = rep["statistics_postprocessed"]
        out["comparison"] = None
        return out
    setup = prepare_montecarlo(case, spec)
    if progress is not None:
        progress(0.02)
    mc = run_montecarlo(setup.plan, progress=progress, should_cancel=should_cancel, progress_span=(0.02, 1.0))
    return montecarlo_result(setup.head, setup.fosm_ok, mc)
