"""The shardable Monte Carlo of the separation outputs (``statistics`` explains the method):
plan, blocks and their random streams, mergeable partial reductions, and the final statistics.

Block k draws its scores from ``SeedSequence(seed, spawn_key=(k,))``; a partial keeps per-block
moments, exact tails and fixed-edge histograms, so any split of the blocks over processes gives
bit-identical numbers.

Invalid samples (``dispersion.validity``: a body no physics admits) are handled by the plan's
``invalid_samples`` policy:

* ``reject`` (the default): the sample is not integrated; the run has fewer than N valid samples;
* ``resample``: each rejected sample of block k is replaced by a draw from the block's child
  stream ``SeedSequence(seed, spawn_key=(k, r))`` (round r = 0, 1, ...), repeated until the block
  holds its full count of valid samples.  The replacements depend only on the seed and the block,
  so the sharding stays exact.  A replacement is a plain random draw, also under LHS (the block's
  stratification then holds for its accepted samples only).

Either way the statistics are those of the parameter distribution truncated to physical bodies,
and the result says how many draws were rejected, why, and under which policy (``rejected``).

Requirements (``case.Requirement``): a partial also counts, per requirement, the finite values
of its output and those outside the bounds (``requirements.count_violations``), integers summed
over blocks, so the counts merge exactly and the verdicts (``requirements.verdicts``) are the
same for any sharding.
"""

from __future__ import annotations

import base64
import math
import secrets
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numba import njit, prange

from . import batch, dispersion, stepping
from . import layout as L
from . import requirements as req
from .batch import CaseArrays, Parameter
from .case import Requirement, SeparationCase
from .fosm import TAIL_P, EngineFosm, _f, engine_fosm, engine_outputs, output_names

#: Samples per Monte Carlo block: the unit of random streams, of reduction and of sharding.
BLOCK_SIZE = 4096
#: Monte Carlo histogram: bins over the FOSM band widened (``_histogram_edges``), plus under/overflow.
HIST_BINS = 64
#: Two-sided 95 % normal quantile, for order-statistic confidence intervals of the MC quantiles.
_Z95 = 1.959963984540054
#: Resampling rounds a block may take before the case is declared unsuitable for resampling
#: (at a rejection fraction f the expected number of rounds is about log(m)/log(1/f)).
MAX_RESAMPLE_ROUNDS = 64
INVALID_POLICIES = ("reject", "resample")

Progress = Callable[[float], None]
ShouldCancel = Callable[[], bool]


class Cancelled(Exception):
    """Raised inside an analysis when ``should_cancel`` answered True at a checkpoint."""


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
    invalid_samples: str = "reject"  # the policy for physically impossible draws (module doc)
    requirements: tuple[Requirement, ...] = ()  # whose violations each block counts (module doc)

    def __post_init__(self) -> None:
        # resolved once (and checked: an unknown output is misuse here; the service refuses it with a 422)
        object.__setattr__(self, "_bounds", req.bounds_array(self.names, self.requirements))

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(output index, lower, upper) per requirement (``requirements.bounds_array``)."""
        return self._bounds  # type: ignore[attr-defined]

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
    samples per reason; ``failed`` = integrated samples per failing kernel status;
    ``violations`` = (R, 2) int64 [finite values, violations] per requirement of the plan;
    ``below_margin`` = (2,) int64 [finite min_clearance_m values, those <= the case's
    clearance_margin_m] (cases with envelopes; zeros otherwise)."""

    moments: dict[int, np.ndarray]
    low: np.ndarray
    high: np.ndarray
    hist: np.ndarray
    invalid: dict[str, int]
    failed: dict[str, int]
    violations: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), dtype=np.int64))
    below_margin: np.ndarray = field(default_factory=lambda: np.zeros(2, dtype=np.int64))


#: The envelope clearance output whose probability of lying at or below the margin a run counts.
CLEARANCE_OUTPUT = "min_clearance_m"
#: Confidence of each one-sided Clopper-Pearson bound on that probability.
CLEARANCE_CONFIDENCE = 0.95


def clearance_probability(margin_m: float, n: int, below: int) -> dict[str, Any]:
    """P(min_clearance_m <= margin) from ``below`` of ``n`` samples, with its one-sided 95 %
    Clopper-Pearson bounds (``requirements.clopper_pearson``; docs/statistics.md): ``upper`` is
    the number to quote ("below the margin with probability at most ..., 95 % confidence")."""
    if n == 0:
        return {"margin_m": margin_m, "n": 0, "below": 0, "probability": None, "lower": None, "upper": None,
                "confidence": CLEARANCE_CONFIDENCE}
    lo, hi = req.clopper_pearson(below, n, CLEARANCE_CONFIDENCE)
    return {"margin_m": margin_m, "n": n, "below": below, "probability": below / n, "lower": lo, "upper": hi,
            "confidence": CLEARANCE_CONFIDENCE}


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
                    fosm_result: EngineFosm | None = None, block_size: int = BLOCK_SIZE,
                    invalid_samples: str = "reject", requirements: Sequence[Requirement] = ()) -> MonteCarloPlan:
    """Fix a Monte Carlo analysis.  ``seed`` None draws a fresh 63-bit seed from ``secrets`` (it is
    stored in the plan and the result, so the run can be repeated); ``requirements`` are those
    whose violations are counted."""
    if samples < 1:
        raise ValueError("samples must be positive")
    if sampling not in ("random", "lhs"):
        raise ValueError(f"unknown sampling {sampling!r}")
    if invalid_samples not in INVALID_POLICIES:
        raise ValueError(f"unknown invalid_samples policy {invalid_samples!r}")
    if seed is None:
        seed = secrets.randbits(63)
    case = stepping.resolved(case)  # the step is fixed in the plan: its blocks integrate at it
    f = engine_fosm(case) if fosm_result is None else fosm_result
    return MonteCarloPlan(case, tuple(f.params), tuple(f.names), int(seed), int(samples), sampling,
                          int(block_size), _histogram_edges(f), batch.pack(case), invalid_samples, tuple(requirements))


def block_values(plan: MonteCarloPlan, k: int) -> np.ndarray:
    """Parameter values (m, n) of block k, case units, from block k's own stream."""
    lo, hi = plan.block_range(k)
    rng = np.random.default_rng(np.random.SeedSequence(plan.seed, spawn_key=(k,)))
    z = dispersion.standard_scores(rng, hi - lo, len(plan.params), plan.sampling)  # type: ignore[arg-type]
    return dispersion.values_from_scores(plan.params, z)


def block_sample(plan: MonteCarloPlan, k: int) -> tuple[np.ndarray, np.ndarray, dict[str, int]]:
    """Block k's parameter values (m, n), its valid mask and the rejection counts per reason,
    under the plan's ``invalid_samples`` policy (module doc): with ``resample`` every row is
    valid and the counts are those of the draws replaced."""
    values = block_values(plan, k)
    ok, reasons = dispersion.validity(plan.case, plan.params, values)
    if plan.invalid_samples != "resample" or ok.all():
        return values, ok, reasons
    todo = np.flatnonzero(~ok)
    for r in range(MAX_RESAMPLE_ROUNDS):
        rng = np.random.default_rng(np.random.SeedSequence(plan.seed, spawn_key=(k, r)))
        extra = dispersion.values_from_scores(plan.params, dispersion.standard_scores(rng, todo.size, len(plan.params)))
        ok_x, more = dispersion.validity(plan.case, plan.params, extra)
        _add_counts(reasons, more)
        good = extra[ok_x]
        values[todo[:good.shape[0]]] = good
        todo = todo[good.shape[0]:]
        if not todo.size:
            return values, np.ones(values.shape[0], dtype=bool), reasons
    raise ValueError(f"analysis.invalid_samples: block {k} still has {todo.size} invalid samples after "
                     f"{MAX_RESAMPLE_ROUNDS} resampling rounds; the dispersion mostly describes impossible bodies")


def empty_partial(plan: MonteCarloPlan) -> Partial:
    """The partial of no blocks."""
    kk = len(plan.names)
    return Partial({}, np.full((kk, plan.tail), np.inf), np.full((kk, plan.tail), -np.inf),
                   np.zeros((kk, HIST_BINS + 2), dtype=np.int64), {}, {},
                   np.zeros((len(plan.requirements), 2), dtype=np.int64))


def _add_counts(into: dict[str, int], more: dict[str, int]) -> None:
    for key, n in more.items():
        into[key] = into.get(key, 0) + n


def _block(plan: MonteCarloPlan, k: int, acc: Partial) -> None:
    values, ok, reasons = block_sample(plan, k)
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
    _reduce_rows(x, np.ascontiguousarray(plan.edges, dtype=float), mom, low, high, acc.hist, acc.low, acc.high)
    acc.moments[k] = mom
    if plan.requirements:
        acc.violations = acc.violations + req.count_violations(psi, *plan.bounds)
    if CLEARANCE_OUTPUT in plan.names:  # integer counts: sharded runs stay exact
        v = psi[:, plan.names.index(CLEARANCE_OUTPUT)]
        v = v[np.isfinite(v)]
        acc.below_margin = acc.below_margin + np.array(
            [v.shape[0], np.count_nonzero(v <= plan.case.clearance_margin_m)], dtype=np.int64)
    acc.low, acc.high = _merge_tails(acc.low, low, acc.high, high)


@njit(cache=True, parallel=True)
def _reduce_rows(x: np.ndarray, edges: np.ndarray, mom: np.ndarray, low: np.ndarray, high: np.ndarray,
                 hist: np.ndarray, low_so_far: np.ndarray, high_so_far: np.ndarray) -> None:
    """One block's reduction, an output per row of x (K, m), rows in parallel (each row's
    arithmetic is sequential, so the bits do not depend on the threads): over the finite values,
    count, mean, M2 = sum (v - mean)^2, min, max into ``mom`` (5, K); the histogram counts added
    to ``hist`` (K, bins + 2: underflow, bins, overflow; a value on an edge goes to the bin above,
    as numpy's searchsorted side="right"); and into ``low`` / ``high`` (K, tail, padded) the
    block's smallest / largest values that can still enter the partial's tails: only values
    <= the tail-th smallest so far (``low_so_far``) or >= the tail-th largest are candidates, so
    after the first blocks a handful per output are sorted instead of the whole block (the merged
    tails are the same values either way)."""
    kk, m = x.shape
    tail = low.shape[1]
    nb = edges.shape[1]
    for j in prange(kk):
        v = np.empty(m)
        n = 0
        for i in range(m):
            if np.isfinite(x[j, i]):
                v[n] = x[j, i]
                n += 1
        mom[0, j] = n
        if n == 0:
            continue
        total = 0.0
        lo_v = v[0]
        hi_v = v[0]
        for i in range(n):
            total += v[i]
            lo_v = min(lo_v, v[i])
            hi_v = max(hi_v, v[i])
        mean = total / n
        m2 = 0.0
        for i in range(n):
            m2 += (v[i] - mean) * (v[i] - mean)
        mom[1, j] = mean
        mom[2, j] = m2
        mom[3, j] = lo_v
        mom[4, j] = hi_v
        e0 = edges[j, 0]
        width = edges[j, nb - 1] - e0
        cut_lo = low_so_far[j, tail - 1]
        cut_hi = high_so_far[j, tail - 1]
        cand_lo = np.empty(n)
        cand_hi = np.empty(n)
        n_lo = 0
        n_hi = 0
        for i in range(n):
            val = v[i]
            if val <= cut_lo:
                cand_lo[n_lo] = val
                n_lo += 1
            if val >= cut_hi:
                cand_hi[n_hi] = val
                n_hi += 1
            # bin: first edge > val (0 underflow .. nb overflow); a guess from the even spacing,
            # then moved to the edges themselves so the count is searchsorted's exactly
            a = 0
            if width > 0.0:
                g = (val - e0) / width * (nb - 1)
                if g > 0.0:
                    a = int(min(g, nb - 1.0)) + 1
            while a > 0 and edges[j, a - 1] > val:
                a -= 1
            while a < nb and edges[j, a] <= val:
                a += 1
            hist[j, a] += 1
        s_lo = np.sort(cand_lo[:n_lo])
        for i in range(min(n_lo, tail)):
            low[j, i] = s_lo[i]
        s_hi = np.sort(cand_hi[:n_hi])
        for i in range(min(n_hi, tail)):
            high[j, i] = s_hi[n_hi - 1 - i]


@njit(cache=True)
def _merge_tails(low_a: np.ndarray, low_b: np.ndarray, high_a: np.ndarray,
                 high_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The ``tail`` smallest of two ascending tails and the largest of two descending ones, per
    row: a merge, the same values as sorting the concatenation and cutting it."""
    kk, tail = low_a.shape
    low = np.empty((kk, tail))
    high = np.empty((kk, tail))
    for j in range(kk):
        a = 0
        b = 0
        for i in range(tail):
            if low_a[j, a] <= low_b[j, b]:
                low[j, i] = low_a[j, a]
                a += 1
            else:
                low[j, i] = low_b[j, b]
                b += 1
        a = 0
        b = 0
        for i in range(tail):
            if high_a[j, a] >= high_b[j, b]:
                high[j, i] = high_a[j, a]
                a += 1
            else:
                high[j, i] = high_b[j, b]
                b += 1
    return low, high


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
        values, ok, _ = block_sample(plan, k)
        values, ok = values[a - lo:b - lo], ok[a - lo:b - lo]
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
        acc.low, acc.high = _merge_tails(acc.low, p.low, acc.high, p.high)
        acc.hist += p.hist
        _add_counts(acc.invalid, p.invalid)
        _add_counts(acc.failed, p.failed)
        if p.violations.shape != acc.violations.shape:
            raise ValueError(f"a partial counts {p.violations.shape[0]} requirements, the plan has "
                             f"{acc.violations.shape[0]}")
        acc.violations = acc.violations + p.violations
        acc.below_margin = acc.below_margin + p.below_margin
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
            "invalid": dict(p.invalid), "failed": dict(p.failed), "violations": array_to_json(p.violations),
            "below_margin": [int(x) for x in p.below_margin]}


def partial_from_json(d: dict[str, Any]) -> Partial:
    """The inverse of ``partial_to_json``."""
    moments = array_from_json(d["moments"])
    # a partial stored before requirements existed counts none (its run had none)
    violations = array_from_json(d["violations"]) if "violations" in d else np.zeros((0, 2), dtype=np.int64)
    below = np.array(d.get("below_margin", [0, 0]), dtype=np.int64)  # none before envelopes existed
    return Partial({int(k): moments[i] for i, k in enumerate(d["blocks"])}, array_from_json(d["low"]),
                   array_from_json(d["high"]), array_from_json(d["hist"]),
                   {str(k): int(v) for k, v in d["invalid"].items()}, {str(k): int(v) for k, v in d["failed"].items()},
                   violations, below)


def restore_plan(case: SeparationCase, samples: int, seed: int, sampling: str, edges: np.ndarray,
                 block_size: int = BLOCK_SIZE, invalid_samples: str = "reject",
                 requirements: Sequence[Requirement] = ()) -> MonteCarloPlan:
    """The plan ``plan_montecarlo`` made, rebuilt from its stored seed and histogram edges without
    the FOSM (the table and output names follow from the case alone), so every shard of a run
    samples and bins exactly as the process that planned it.  An omitted step is chosen again from
    the nominal case (``stepping.resolved``): the same step as the planning process's."""
    case = stepping.resolved(case)
    return MonteCarloPlan(case, tuple(dispersion.table(case)), tuple(output_names(case)), int(seed), int(samples),
                          sampling, int(block_size), np.asarray(edges, dtype=float), batch.pack(case),
                          invalid_samples, tuple(requirements))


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
    resample = plan.invalid_samples == "resample"
    draws = plan.samples + rejected if resample else plan.samples
    reasons = {k: v for k, v in sorted(part.invalid.items()) if k != "rejected"}
    return {
        "seed": plan.seed,
        "samples": plan.samples,
        "sampling": plan.sampling,
        "block_size": plan.block_size,
        "valid_samples": plan.samples if resample else plan.samples - rejected,
        "invalid_samples": rejected,
        "invalid_reasons": reasons,
        "rejected": {
            "count": rejected, "draws": draws, "fraction": rejected / draws if draws else 0.0,
            "reasons": reasons, "policy": plan.invalid_samples, "truncated": True,
            "note": (f"{rejected} of {draws} draws ({100 * rejected / max(draws, 1):.2f} %) described bodies no physics "
                     "admits and were " + ("replaced by new draws" if resample else "dropped") +
                     "; the statistics are of the parameter distribution truncated to physical bodies"),
        },
        "failed_samples": dict(sorted(part.failed.items())),
        "requirement_counts": [{"requirement": r.model_dump(mode="json"), "n": int(c[0]), "violations": int(c[1])}
                               for r, c in zip(plan.requirements, part.violations, strict=True)],
        "statistics": stats,
        **({"clearance_probability": clearance_probability(plan.case.clearance_margin_m, int(part.below_margin[0]),
                                                           int(part.below_margin[1]))}
           if CLEARANCE_OUTPUT in plan.names else {}),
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
