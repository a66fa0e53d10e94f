"""Spring-arrangement design: the springs' stiffness (continuous or from a catalogue), optionally
their azimuths and count, chosen so that the separation's tip-off (or a named objective) vanishes,
with the analysis's requirements as constraints, then verified by FOSM or Monte Carlo.

The paper's conclusion (Jeyakumar & Nageswara Rao 2006, Sec. 5) is that the springs can be
arranged - differential stiffness - to cancel the tip-off a lateral CG offset causes.  With the
paper spring model (eqs 14-15) spring j pushes each body along its roll axis with
F_j = kappa_j xi_j cos(w t), w = sqrt(sum_j kappa_j / m*) common to all springs, so the moment
about the ongoing body's CG is cos(w t) sum_j kappa_j xi_j (a_j x e_z), a_j the seat arm of
eq (15): it vanishes at every instant when the springs' force centroid lies on the CG,

    sum_j kappa_j xi_j (x_j - X_cg) = 0,   sum_j kappa_j xi_j (y_j - Y_cg) = 0,

and keeping sum_j kappa_j keeps w, the quarter period and the separation velocity.
``closed_form_stiffness`` is the smallest change of the free springs' stiffness meeting these
three linear conditions (for n >= 3 evenly spaced springs of one stroke at radius R it is
kappa_j = kappa (1 + 2 (X x_j + Y y_j) / R^2)); docs/validation.md derives it and checks it on
the engine.  It is the optimizer's start.

The optimizer works on the engine directly: every objective and constraint evaluation is one
batched ``separation.simulate`` call holding the point and its central-difference neighbours
(the finite-difference gradient is one batch of 2v+1 cases for v variables).  Continuous
stiffness and azimuths: ``scipy.optimize.minimize(method="SLSQP")`` with the requirements'
nominal values (or their FOSM margins) as inequality constraints and the total stiffness as an
equality.  Catalogue
choices: exhaustive enumeration when the catalogue offers at most ``ENUMERATE_LIMIT``
assignments (c^m for c entries and m free springs, in batches of ``BATCH``), otherwise a greedy
best-single-swap descent from the closed form rounded to the catalogue, m (c - 1) cases per pass,
at most ``max_iterations`` passes, trying the m (m - 1) / 2 (c - 1)^2 pair swaps when no single
swap improves (a local optimum; documented in docs/statistics.md).

Pure: no I/O; the result is the JSON-ready ``report.DesignReport``.  SI inside, degrees at the edges.
"""

from __future__ import annotations

import itertools
import math
import secrets
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import minimize
from scipy.special import ndtri

from . import __version__, dispersion, statistics
from . import layout as L
from .batch import CaseArrays, Parameter, pack, set_parameter, tile
from .case import (
    AnalysisSpec,
    CatalogueStiffness,
    ContinuousStiffness,
    DesignSpec,
    Requirement,
    SeparationCase,
)
from .fosm import NORM_OUTPUTS, component_gaussian, fosm_design, fosm_from_evaluations, output_names
from .montecarlo import Cancelled, Progress, ShouldCancel
from .nominal import run_nominal
from .norm_band import NormDistribution
from .requirements import check_outputs, verdicts
from .results import outputs
from .separation import simulate
from .stepping import choose_step, step_for

__all__ = ["DesignSpec", "OBJECTIVE_BOTH", "check_design", "closed_form_stiffness", "run_design"]

#: The objective "both bodies' tip-off": the root sum of squares of |omega| of the two bodies.
OBJECTIVE_BOTH = "body_rate_deg_s.both"
#: Catalogue searches enumerate every assignment up to this many (c^m), else search greedily.
ENUMERATE_LIMIT = 20_000
#: Most candidate cases one engine call integrates in the discrete search.
BATCH = 4096
#: Central-difference step of the finite-difference gradient, in scaled variables (stiffness /
#: mean stiffness; azimuth shift / max shift): truncation O(h^2) ~ 1e-10, round-off ~ 1e-16 / h.
FD_STEP = 1e-5
#: FOSM constraints hold each bound with violation probability FOSM_SAFETY * (1 - probability),
#: so that the optimizer's constraint tolerance does not leave the verification, which judges the
#: same FOSM, exactly on its boundary (beta 3.03 instead of 3 for the default probability).
FOSM_SAFETY = 0.9
#: A point is feasible when every scaled constraint is above -FEASIBLE_TOL (SLSQP's own accuracy).
FEASIBLE_TOL = 1e-7
_DEG = 180.0 / math.pi


def _f(x: Any) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


# ----------------------------------------------------------------------------- checks


def check_design(case: SeparationCase, spec: AnalysisSpec) -> list[tuple[str, str]]:
    """Problems of ``spec.design`` for ``case`` as (field under ``analysis.design``, reason):
    what the service answers with a 422 and the engine refuses with a ValueError."""
    d = spec.design
    if d is None:
        return []
    out: list[tuple[str, str]] = []
    names = set(output_names(case))
    if d.objective not in names and d.objective != OBJECTIVE_BOTH:
        out.append(("objective", f"unknown output {d.objective!r} (an output of the statistics, or {OBJECTIVE_BOTH})"))
    sp = case.springs
    curve_system = sp.force_curve is not None
    for i, j in enumerate(d.free_springs or []):
        if j >= sp.count:
            out.append((f"free_springs.{i}", f"the case has {sp.count} springs (indices 0 to {sp.count - 1})"))
        elif not sp.spring_enabled(j):
            out.append((f"free_springs.{i}", f"spring {j} is disabled"))
    st = d.stiffness
    if isinstance(st, ContinuousStiffness):
        if curve_system:
            out.append(("stiffness.mode", "these springs have a force_curve: give a catalogue of force curves"))
    else:
        linear = st.catalogue[0].force_curve is None
        if linear and curve_system:
            out.append(("stiffness.catalogue", "these springs have a force_curve: the catalogue must hold force curves"))
        if not linear and not curve_system:
            out.append(("stiffness.catalogue", "these springs are linear: the catalogue must hold stiffnesses"
                        + (" (the paper model prescribes the force in time)" if sp.model == "paper" else "")))
    if d.counts is not None:
        for o in sp.overrides:
            extra = {k for k, v in o.model_dump(exclude_none=True).items()
                     if k not in ("index", "stiffness_n_per_m", "azimuth_deg") and not (k == "enabled" and v)}
            if extra:
                out.append(("counts", f"spring {o.index} overrides {', '.join(sorted(extra))}: a free count rebuilds "
                            "the springs evenly spaced and would drop it"))
                break
    if not any(sp.spring_enabled(j) for j in _free(case, d)) and not out:
        out.append(("free_springs", "no enabled spring is free"))
    return out


def _free(case: SeparationCase, d: DesignSpec) -> list[int]:
    sp = case.springs
    if d.free_springs is None:
        return [j for j in range(sp.count) if sp.spring_enabled(j)]
    return sorted({j for j in d.free_springs if j < sp.count and sp.spring_enabled(j)})


# ----------------------------------------------------------------------------- closed form


def seat_positions_m(case: SeparationCase) -> tuple[np.ndarray, np.ndarray]:
    """Lateral seat positions (x_j, y_j) = (r_j cos delta_j, -r_j sin delta_j) (Sec. 2.3), m."""
    sp = case.springs
    az = np.radians([sp.azimuth_deg(j) for j in range(sp.count)])
    r = np.array([sp.spring_value(j, "radius_m") for j in range(sp.count)])
    return r * np.cos(az), -r * np.sin(az)


def closed_form_stiffness(case: SeparationCase, free: Sequence[int] | None = None,
                          keep_total: bool = True) -> np.ndarray:
    """The stiffnesses (n,) that zero the spring moment about the ongoing body's CG (eq 15 with
    the paper model's common time law, module doc): the least-squares smallest change of the free
    springs' stiffness with sum_j kappa_j xi_j (x_j - X) = 0, sum_j kappa_j xi_j (y_j - Y) = 0 and,
    with ``keep_total``, sum_j kappa_j unchanged.  Other springs keep theirs."""
    sp = case.springs
    n = sp.count
    enabled = np.array([sp.spring_enabled(j) for j in range(n)], float)
    k = np.array([sp.spring_value(j, "stiffness_n_per_m") if sp.stiffness_n_per_m is not None else 0.0
                  for j in range(n)]) * enabled
    xi = np.array([sp.spring_value(j, "stroke_m") for j in range(n)])
    x, y = seat_positions_m(case)
    body = case.bodies.ongoing
    ax = xi * (x - body.cg_x_m.nominal)
    ay = xi * (y - body.cg_y_m.nominal)
    cols = list(range(n)) if free is None else [j for j in free if enabled[j]]
    rows = [ax[cols], ay[cols]]
    rhs = [-float(np.sum(k * ax)), -float(np.sum(k * ay))]
    if keep_total:
        rows.insert(0, np.ones(len(cols)))
        rhs.insert(0, 0.0)
    a = np.array(rows)
    dk, *_ = np.linalg.lstsq(a, np.array(rhs), rcond=None)  # minimum-norm solution of the conditions
    out = k.copy()
    out[cols] += dk
    return out


# ----------------------------------------------------------------------------- evaluation


@dataclass
class _Frame:
    """One design problem: the case (for one spring count), its packed arrays and the free springs."""

    case: SeparationCase
    base: CaseArrays
    free: list[int]
    names: list[str]
    pairs: list[str]
    step: float
    k0: np.ndarray  # (n,) present stiffness (linear systems)
    az0: np.ndarray  # (n,) present azimuths, rad
    params: list[Parameter] = field(default_factory=list)  # the dispersed parameters (FOSM constraints)
    cases: int = 0
    batches: int = 0

    def run(self, arrays: CaseArrays) -> tuple[dict[str, np.ndarray], np.ndarray]:
        res = simulate(arrays.params, arrays.springs, arrays.points, self.step)
        self.cases += arrays.size
        self.batches += 1
        return outputs(arrays.params, res, self.pairs), res.status

    def arrays(self, k: np.ndarray | None, az: np.ndarray | None) -> CaseArrays:
        """The base case with stiffness rows k (B, n) and azimuth rows az (B, n, rad) written in."""
        b = (k if k is not None else az).shape[0]  # type: ignore[union-attr]
        arr = tile(self.base, b)
        if k is not None:
            arr.springs[:, :, L.S_K] = k
        if az is not None:
            arr.springs[:, :, L.S_AZ] = az
        return arr


def _frame(case: SeparationCase, free: list[int]) -> _Frame:
    base = pack(case)
    # an omitted step is the one the case's accuracy target chooses (sepengine.stepping), as for
    # every other analysis of the case
    return _Frame(case, base, free, output_names(case), [p.name for p in case.critical_pairs],
                  step_for(case), base.springs[0, :, L.S_K].copy(), base.springs[0, :, L.S_AZ].copy(),
                  dispersion.table(case))


def objective_values(out: dict[str, np.ndarray], objective: str) -> np.ndarray:
    """The objective output (B,) from ``results.outputs``."""
    if objective == OBJECTIVE_BOTH:
        return np.hypot(out["body_rate_deg_s.ongoing"], out["body_rate_deg_s.spent"])
    return out[objective]


def _score(v: np.ndarray, sense: str) -> np.ndarray:
    return v * v if sense == "zero" else (v if sense == "minimize" else -v)


def _margins(out: dict[str, np.ndarray], reqs: Sequence[Requirement]) -> np.ndarray:
    """Nominal constraint values (B, c) >= 0 when every requirement's bound holds, each scaled by
    1 + |bound| so that SLSQP sees comparable magnitudes."""
    cols = []
    for r in reqs:
        v = out[r.output]
        if r.max is not None:
            cols.append((r.max - v) / (1.0 + abs(r.max)))
        if r.min is not None:
            cols.append((v - r.min) / (1.0 + abs(r.min)))
    b = next(iter(out.values())).shape[0]
    return np.stack(cols, axis=1) if cols else np.zeros((b, 0))


def _fosm_margins(fr: _Frame, cand: CaseArrays, reqs: Sequence[Requirement]) -> np.ndarray:
    """Constraint values (B, c) >= 0 when every requirement holds at its probability under the
    case's tolerances by FOSM (eqs 21-22 about each candidate, h_i = sigma_i): an ordinary output's
    mean -+ Phi^-1(probability) std within the bounds, a norm's probability-quantile of the draws
    of its components' Gaussian (``norm_band.NormDistribution``, by quadrature as its FOSM band) within
    them; scaled as ``_margins``.  All 2p+1 points of all B candidates are one engine call."""
    params = fr.params
    p = len(params)
    n_pts = 2 * p + 1
    b = cand.size
    big = CaseArrays(np.repeat(cand.params, n_pts, axis=0), np.repeat(cand.springs, n_pts, axis=0),
                     np.repeat(cand.points, n_pts, axis=0))
    x = np.empty((b, n_pts, p))
    hs = np.empty((b, p))
    for c in range(b):
        x0 = np.array([q.nominal for q in params])
        h = np.array([q.sigma for q in params])
        for i, q in enumerate(params):
            if q.path.startswith("springs.stiffness_n_per_m["):  # per spring: about the candidate's own value
                j = int(q.path.split("[")[1].rstrip("]"))
                ratio = cand.springs[c, j, L.S_K] / q.nominal
                x0[i], h[i] = cand.springs[c, j, L.S_K], q.sigma * ratio
        x[c] = fosm_design(x0, h)
        hs[c] = h
    flat = x.reshape(b * n_pts, p)
    for i, q in enumerate(params):
        set_parameter(big, q.path, flat[:, i], q.nominal)
    out, _ = fr.run(big)
    names = fr.names
    idx = {n: k for k, n in enumerate(names)}
    psi = np.stack([out[n] for n in names], axis=1).reshape(b, n_pts, len(names))
    cols = np.zeros((b, sum((r.max is not None) + (r.min is not None) for r in reqs)))
    for c in range(b):
        f = fosm_from_evaluations(psi[c], hs[c] ** 2, hs[c])
        dists: dict[str, NormDistribution] = {}
        k = 0
        for r in reqs:
            comps = NORM_OUTPUTS.get(r.output)
            prob = 1.0 - FOSM_SAFETY * (1.0 - r.probability)
            if comps is not None:
                if r.output not in dists:
                    mu, cov, _ = component_gaussian(f, idx, comps, hs[c] ** 2)
                    dists[r.output] = NormDistribution(mu, cov)
                hi_v, lo_v = dists[r.output].quantiles(np.array([prob, 1.0 - prob]))
            else:
                beta = float(ndtri(prob))
                m, sd = f.mean[idx[r.output]], f.std[idx[r.output]]
                hi_v, lo_v = m + beta * sd, m - beta * sd
            if r.max is not None:
                cols[c, k] = (r.max - hi_v) / (1.0 + abs(r.max))
                k += 1
            if r.min is not None:
                cols[c, k] = (lo_v - r.min) / (1.0 + abs(r.min))
                k += 1
    return cols


def _constraints(fr: _Frame, d: DesignSpec, arrays: CaseArrays, out: dict[str, np.ndarray],
                 reqs: Sequence[Requirement]) -> np.ndarray:
    if d.constraints == "fosm" and reqs:
        return _fosm_margins(fr, arrays, reqs)
    return _margins(out, reqs)


@dataclass
class _Record:
    method: str
    iterations: int = 0
    converged: bool = False
    message: str = ""
    history: list[float] = field(default_factory=list)


# ----------------------------------------------------------------------------- continuous


def _continuous(fr: _Frame, d: DesignSpec, reqs: Sequence[Requirement], check: Callable[[float], None],
                ) -> tuple[np.ndarray, np.ndarray, _Record, np.ndarray]:
    """SLSQP over the free springs' stiffness (and azimuth shifts); returns (k, az, record, start k)."""
    st = d.stiffness
    assert isinstance(st, ContinuousStiffness)
    free = np.array(fr.free)
    m = len(free)
    kscale = float(np.mean(fr.k0[free]))
    lower = st.lower_n_per_m if st.lower_n_per_m is not None else 0.5 * float(np.min(fr.k0[free]))
    upper = st.upper_n_per_m if st.upper_n_per_m is not None else 1.5 * float(np.max(fr.k0[free]))
    if not lower < upper:
        raise ValueError("analysis.design.stiffness.lower_n_per_m: must be below upper_n_per_m")
    k_start = closed_form_stiffness(fr.case, fr.free, st.keep_total) if d.start == "closed_form" else fr.k0.copy()
    k_start[free] = np.clip(k_start[free], lower, upper)
    free_az = d.azimuths.mode == "free"
    shift = math.radians(d.azimuths.max_shift_deg)
    nv = m * (2 if free_az else 1)
    x0 = np.concatenate([k_start[free] / kscale, np.zeros(m if free_az else 0)])
    bounds = [(lower / kscale, upper / kscale)] * m + [(-1.0, 1.0)] * (m if free_az else 0)
    total = float(np.sum(fr.k0[free])) / kscale

    def unpack(xs: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        k = np.repeat(fr.k0[None, :], xs.shape[0], axis=0)
        k[:, free] = xs[:, :m] * kscale
        if not free_az:
            return k, None
        az = np.repeat(fr.az0[None, :], xs.shape[0], axis=0)
        az[:, free] += xs[:, m:] * shift
        return k, az

    cache: dict[bytes, tuple[float, np.ndarray, np.ndarray, np.ndarray]] = {}
    scale = [1.0]

    def evaluate(xv: np.ndarray) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        key = xv.tobytes()
        if key not in cache:
            pts = np.repeat(xv[None, :], 2 * nv + 1, axis=0)
            idx = np.arange(nv)
            pts[1 + idx, idx] += FD_STEP
            pts[1 + nv + idx, idx] -= FD_STEP
            k, az = unpack(pts)
            arrays = fr.arrays(k, az)
            out, status = fr.run(arrays)
            f = _score(objective_values(out, d.objective), d.sense) / scale[0]
            g = _constraints(fr, d, arrays, out, reqs)
            if not np.all(np.isfinite(f)) or not np.all(np.isfinite(g)):
                bad = L.STATUS_NAMES[int(np.max(status))]
                raise ValueError(f"analysis.design: a candidate arrangement could not be integrated ({bad})")
            df = (f[1:1 + nv] - f[1 + nv:]) / (2.0 * FD_STEP)
            dg = (g[1:1 + nv] - g[1 + nv:]).T / (2.0 * FD_STEP)
            cache.clear()  # SLSQP asks for the objective and constraints at the same point only
            cache[key] = (float(f[0]), df, g[0], dg)
        return cache[key]

    # the score is scaled by its value at the present arrangement (not at the start, which is
    # nearly zero from the closed form of a pure offset, and would make the gradients huge)
    x_now = np.concatenate([fr.k0[free] / kscale, np.zeros(m if free_az else 0)])
    f_ref = max(abs(evaluate(x_now)[0]), abs(evaluate(x0)[0]))
    scale[0] = max(f_ref, 1e-30) if d.sense == "zero" else max(f_ref, 1.0)
    cache.clear()
    rec = _Record("SLSQP")
    def feasible(xv: np.ndarray, gv: np.ndarray) -> bool:
        return bool((gv.size == 0 or np.min(gv) >= -FEASIBLE_TOL) and
                    (not st.keep_total or abs(np.sum(xv[:m]) - total) <= 1e-9 * total))

    # the best feasible iterate, kept in case SLSQP's last point is worse or infeasible
    f0, _, g0, _ = evaluate(x0)
    best_x, best_f = [x0.copy()], [f0 if feasible(x0, g0) else math.inf]
    rec.history.append(f0 * scale[0])

    def callback(xk: np.ndarray) -> None:
        rec.iterations += 1
        fv, _, gv, _ = evaluate(xk)
        rec.history.append(fv * scale[0])
        if fv < best_f[0] and feasible(xk, gv):
            best_x[0], best_f[0] = xk.copy(), fv
        check(min(rec.iterations / d.max_iterations, 1.0))

    cons: list[dict[str, Any]] = []
    if reqs:
        cons.append({"type": "ineq", "fun": lambda xv: evaluate(xv)[2], "jac": lambda xv: evaluate(xv)[3]})
    if st.keep_total:
        ones = np.concatenate([np.ones(m), np.zeros(nv - m)])
        cons.append({"type": "eq", "fun": lambda xv: np.array([np.sum(xv[:m]) - total]),
                     "jac": lambda xv: ones[None, :]})
    res = minimize(lambda xv: evaluate(xv)[0], x0, jac=lambda xv: evaluate(xv)[1], method="SLSQP",
                   bounds=bounds, constraints=cons, callback=callback,
                   options={"maxiter": d.max_iterations, "ftol": 1e-14})
    rec.converged = bool(res.success)
    rec.message = str(res.message)
    x = np.clip(res.x, [b[0] for b in bounds], [b[1] for b in bounds])
    fv, _, gv, _ = evaluate(x)
    if (not feasible(x, gv) or fv > best_f[0]) and math.isfinite(best_f[0]):
        x = best_x[0]
    k, az = unpack(x[None, :])
    return k[0], (az[0] if az is not None else fr.az0.copy()), rec, k_start


# ----------------------------------------------------------------------------- catalogue


def _catalogue(fr: _Frame, d: DesignSpec, reqs: Sequence[Requirement], check: Callable[[float], None],
               ) -> tuple[np.ndarray, _Record, np.ndarray]:
    """The catalogue entry index per spring (n,; -1 for a spring that is not free), the search's
    record and the closed form it started from (linear catalogues)."""
    st = d.stiffness
    assert isinstance(st, CatalogueStiffness)
    m, c = len(fr.free), len(st.catalogue)
    linear = st.catalogue[0].stiffness_n_per_m is not None
    kc = np.array([e.stiffness_n_per_m or 0.0 for e in st.catalogue])
    closed = closed_form_stiffness(fr.case, fr.free, keep_total=True) if linear else fr.k0.copy()

    def score(assign: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(score, feasible) of assignment rows (B, m) of entry indices."""
        fs, ok = [], []
        for a in range(0, assign.shape[0], BATCH):
            part = assign[a:a + BATCH]
            arr = _assigned_arrays(fr, st, part, kc) if linear else _curve_arrays(fr, st, part)
            out, _ = fr.run(arr)
            f = _score(objective_values(out, d.objective), d.sense)
            g = _constraints(fr, d, arr, out, reqs)
            fs.append(np.where(np.isfinite(f), f, np.inf))
            ok.append(np.all(g >= 0.0, axis=1) & np.isfinite(f))
        return np.concatenate(fs), np.concatenate(ok)

    total = c ** m
    if total <= ENUMERATE_LIMIT:
        rec = _Record(f"enumerate ({c}^{m} = {total} assignments)")
        grid = np.array(list(itertools.product(range(c), repeat=m)), dtype=np.int64)
        f, ok = score(grid)
        rec.iterations = 1
        if not ok.any():
            rec.message = "no assignment of the catalogue meets the requirements' nominal values; the best is kept"
            ok = np.isfinite(f)
        else:
            rec.message = "every assignment evaluated: the optimum of the catalogue"
            rec.converged = True
        i = int(np.argmin(np.where(ok, f, np.inf)))
        best = grid[i]
        rec.history.append(float(f[i]))
        check(1.0)
    else:
        rec = _Record(f"greedy swaps ({m} springs x {c - 1} alternatives; pairs when no single swap improves)")
        if linear:
            best = np.array([int(np.argmin(np.abs(kc - closed[j]))) for j in fr.free])
        else:
            best = np.zeros(m, dtype=np.int64)
        f0, ok0 = score(best[None, :])
        cur, cur_ok = float(f0[0]), bool(ok0[0])
        rec.history.append(cur)

        def singles(at: np.ndarray) -> np.ndarray:
            rows = []
            for p in range(m):
                for e in range(c):
                    if e != at[p]:
                        row = at.copy()
                        row[p] = e
                        rows.append(row)
            return np.array(rows)

        def pairs(at: np.ndarray) -> np.ndarray:
            rows = []
            for p, q in itertools.combinations(range(m), 2):
                for e, g in itertools.product(range(c), repeat=2):
                    if e != at[p] and g != at[q]:
                        row = at.copy()
                        row[p], row[q] = e, g
                        rows.append(row)
            return np.array(rows)

        for it in range(d.max_iterations):
            rec.iterations = it + 1
            moved = False
            for neighbours in (singles, pairs):  # pairs only when no single swap improves
                cand = neighbours(best)
                if not cand.size:
                    continue
                f, ok = score(cand)
                # feasibility first, then the objective
                key = np.where(ok, f, np.inf) if (ok.any() or cur_ok) else f
                i = int(np.argmin(key))
                if (ok[i] and not cur_ok) or (ok[i] == cur_ok and f[i] < cur * (1.0 - 1e-12)):
                    best, cur, cur_ok = cand[i], float(f[i]), bool(ok[i])
                    rec.history.append(cur)
                    moved = True
                    break
            if not moved:
                rec.converged = True
                rec.message = "no single or pair swap improves: a local optimum of the catalogue"
                break
            check(min((it + 1) / d.max_iterations, 1.0))
        else:
            rec.message = f"stopped after {d.max_iterations} passes"
        if not cur_ok:
            rec.message += "; the requirements' nominal values are not all met"
    choice = np.full(fr.case.springs.count, -1, dtype=np.int64)
    choice[fr.free] = best
    return choice, rec, closed


def _assigned_arrays(fr: _Frame, st: CatalogueStiffness, assign: np.ndarray, kc: np.ndarray) -> CaseArrays:
    k = np.repeat(fr.k0[None, :], assign.shape[0], axis=0)
    k[:, fr.free] = kc[assign]
    return fr.arrays(k, None)


def _curve_arrays(fr: _Frame, st: CatalogueStiffness, assign: np.ndarray) -> CaseArrays:
    """Force-curve catalogues: each candidate packed as a case (the curve blocks differ)."""
    packed = []
    for row in assign:
        choice = np.full(fr.case.springs.count, -1, dtype=np.int64)
        choice[fr.free] = row
        packed.append(pack(_designed_case(fr.case, None, None, choice, st, rename=False)))
    width = max(p.springs.shape[2] for p in packed)
    springs = np.zeros((len(packed), packed[0].springs.shape[1], width))
    for i, p in enumerate(packed):
        springs[i, :, :p.springs.shape[2]] = p.springs[0]
    return CaseArrays(np.concatenate([p.params for p in packed]), springs,
                      np.concatenate([p.points for p in packed]))


# ----------------------------------------------------------------------------- cases


def _for_count(case: SeparationCase, count: int) -> SeparationCase:
    """The case with ``count`` springs evenly spaced from first_azimuth_deg, sharing the present
    total stiffness equally (a spring's tolerance, in percent, unchanged)."""
    sp = case.springs
    if count == sp.count and sp.azimuths_deg is None and not sp.overrides:
        return case
    k_total = sum(sp.spring_value(j, "stiffness_n_per_m") for j in range(sp.count) if sp.spring_enabled(j))
    body = case.model_dump(mode="json")
    s = body["springs"]
    s.update(count=count, azimuths_deg=None, overrides=[])
    k = s["stiffness_n_per_m"]
    old = k["nominal"]
    k["nominal"] = k_total / count
    if k.get("tolerance_kind", "absolute") == "absolute":
        k["tolerance"] = k["tolerance"] * k["nominal"] / old
    return SeparationCase.model_validate(body)


def _designed_case(case: SeparationCase, k: np.ndarray | None, az: np.ndarray | None, choice: np.ndarray | None,
                   cat: CatalogueStiffness | None, rename: bool = True, note: str = "") -> SeparationCase:
    """``case`` with per-spring overrides: stiffness k (N/m) or catalogue ``choice`` (entry per
    spring, -1 unchanged), azimuths az (rad) when given; other override fields kept."""
    sp = case.springs
    body = case.model_dump(mode="json")
    prior = {o["index"]: o for o in body["springs"]["overrides"]}
    overrides = []
    for j in range(sp.count):
        o = {key: v for key, v in prior.get(j, {"index": j}).items() if v is not None}
        o["index"] = j
        # only what the design changed: a spring it left alone keeps its case's value
        if k is not None and sp.spring_enabled(j) and float(k[j]) != sp.spring_value(j, "stiffness_n_per_m"):
            o["stiffness_n_per_m"] = float(k[j])
        if choice is not None and cat is not None and choice[j] >= 0:
            e = cat.catalogue[int(choice[j])]
            if e.stiffness_n_per_m is not None:
                o["stiffness_n_per_m"] = float(e.stiffness_n_per_m)
            else:
                o["force_curve"] = [list(p) for p in e.force_curve or []]
        if az is not None and float(az[j] * _DEG) != sp.azimuth_deg(j):
            o["azimuth_deg"] = float(az[j] * _DEG)
        if len(o) > 1:
            overrides.append(o)
    body["springs"]["overrides"] = overrides
    if rename:
        body["name"] = (case.name + " (design)")[:200]
        body["description"] = (case.description + ("\n\n" if case.description else "") + note)[:10000]
    return SeparationCase.model_validate(body)


# ----------------------------------------------------------------------------- verification


def _verify(case: SeparationCase, spec: AnalysisSpec, method: str, seed: int | None,
            keep: Sequence[str], progress: Progress | None, should_cancel: ShouldCancel | None,
            ) -> dict[str, Any]:
    """The designed (or original) case analysed by ``method`` against the requirements, trimmed
    to the verdicts and the statistics of the outputs the design is about."""
    if method == "none":
        nom = run_nominal(case, history=False)
        return {"method": "nominal", "status": nom["status"], "reason": nom["reason"],
                "requirements": verdicts(nom, spec.requirements) if spec.requirements else []}
    sub = AnalysisSpec(method=method, samples=spec.samples, seed=seed, sampling=spec.sampling,  # type: ignore[arg-type]
                       invalid_samples=spec.invalid_samples, history=False, requirements=spec.requirements)
    res = statistics.analyze(case, sub, progress=progress, should_cancel=should_cancel)
    stats = res.get("statistics") or {}
    out: dict[str, Any] = {"method": method, "status": res["status"], "reason": res.get("reason"),
                           "requirements": res.get("requirements") or [],
                           "statistics": {n: stats[n] for n in keep if n in stats}}
    for key in ("seed", "samples", "valid_samples", "invalid_samples"):
        if key in res:
            out[key] = res[key]
    return out


def _span(progress: Progress | None, a: float, b: float) -> Progress | None:
    if progress is None:
        return None
    return lambda f: progress(a + (b - a) * min(max(f, 0.0), 1.0))


# ----------------------------------------------------------------------------- entry point


def _nominal(fr_case: SeparationCase, names: Sequence[str]) -> dict[str, float | None]:
    fr = _frame(fr_case, [])
    out, _ = fr.run(fr.base)
    return {n: _f(out[n][0]) for n in names if n in out}


def run_design(case: SeparationCase, spec: AnalysisSpec, *, progress: Progress | None = None,
               should_cancel: ShouldCancel | None = None) -> dict[str, Any]:
    """The design of ``spec.design`` for ``case``: the JSON-ready ``report.DesignReport``."""
    d = spec.design or DesignSpec()
    bad = check_design(case, spec)
    if bad:
        raise ValueError(f"analysis.design.{bad[0][0]}: {bad[0][1]}")
    bad_r = check_outputs(output_names(case), spec.requirements)
    if bad_r:
        raise ValueError(f"analysis.requirements.{bad_r[0][0]}.output: {bad_r[0][1]}")

    def check(frac: float, a: float = 0.0, b: float = 0.6) -> None:
        if should_cancel is not None and should_cancel():
            raise Cancelled("cancelled")
        if progress is not None:
            progress(a + (b - a) * frac)

    names = output_names(case)
    keep = list(dict.fromkeys(([] if d.objective == OBJECTIVE_BOTH else [d.objective]) +
                              ["body_rate_deg_s.ongoing", "body_rate_deg_s.spent", "relative_velocity_m_s"] +
                              [r.output for r in spec.requirements]))
    check(0.0)
    before = _nominal(case, names)
    obj_before = _objective_nominal(before, d.objective)
    counts = d.counts or [case.springs.count]
    trials = []
    total_cases = total_batches = 0
    for ci, count in enumerate(counts):
        base = _for_count(case, count) if d.counts is not None else case
        fr = _frame(base, _free(base, d))
        span = (0.6 * ci / len(counts), 0.6 * (ci + 1) / len(counts))

        def step_check(f: float, s: tuple[float, float] = span) -> None:
            check(f, *s)

        if isinstance(d.stiffness, ContinuousStiffness):
            k, az, rec, start = _continuous(fr, d, spec.requirements, step_check)
            designed = _designed_case(base, k, az if d.azimuths.mode == "free" else None, None, None,
                                      note=_note(case, d))
            choice = None
        else:
            choice, rec, start = _catalogue(fr, d, spec.requirements, step_check)
            designed = _designed_case(base, None, None, choice, d.stiffness, note=_note(case, d))
        total_cases += fr.cases
        total_batches += fr.batches
        after = _nominal(designed, names)
        trials.append((count, base, designed, rec, start, choice, after))

    def rank(t: Any) -> tuple[int, float]:
        after = t[6]
        ok = all(_nominal_ok(after, r) for r in spec.requirements)
        v = _objective_nominal(after, d.objective)
        return (0 if ok else 1, _score(np.array(v if v is not None else math.inf), d.sense).item())

    count, base, designed, rec, start, choice, after = min(trials, key=rank)
    closed = closed_form_stiffness(base, _free(base, d)) if base.springs.stiffness_n_per_m is not None else None
    closed_obj = None
    if closed is not None:  # exact for the paper model, a first-order start for the others
        cf = _designed_case(base, closed, None, None, None, rename=False)
        closed_obj = _objective_nominal(_nominal(cf, names), d.objective)

    seed = spec.seed
    if d.verify.method == "montecarlo" and seed is None:
        seed = secrets.randbelow(2**63)  # one seed for both, so before and after see the same draws
    v_before = None
    if d.verify.original and d.verify.method != "none":
        check(0.0, 0.6, 0.6)
        v_before = _verify(case, spec, d.verify.method, seed, keep, _span(progress, 0.6, 0.8), should_cancel)
    check(0.0, 0.8, 0.8)
    v_after = _verify(designed, spec, d.verify.method, seed, keep, _span(progress, 0.8, 1.0), should_cancel)
    if progress is not None:
        progress(1.0)

    nom = run_nominal(designed, history=False)
    verdict_list = v_after.get("requirements") or []
    met = all(v["verdict"] == "met" for v in verdict_list) if verdict_list else None
    status, reason = "ok", None
    if nom["status"] != "ok":
        status, reason = nom["status"], f"the designed case: {nom['reason']}"
    elif v_after["status"] != "ok":
        status, reason = "failed", f"verification of the designed case: {v_after.get('reason')}"
    sp0, sp1 = case.springs, designed.springs
    springs = []
    for j in range(sp1.count):
        row: dict[str, Any] = {
            "index": j,
            "free": j in _free(base, d),
            "enabled": sp1.spring_enabled(j),
            "azimuth_deg": sp1.azimuth_deg(j),
            "azimuth_deg_before": sp0.azimuth_deg(j) if j < sp0.count else None,
            "stiffness_n_per_m": sp1.spring_value(j, "stiffness_n_per_m") if sp1.stiffness_n_per_m is not None else None,
            "stiffness_n_per_m_before": (sp0.spring_value(j, "stiffness_n_per_m")
                                         if sp0.stiffness_n_per_m is not None and j < sp0.count else None),
            "catalogue": (d.stiffness.catalogue[int(choice[j])].name
                          if choice is not None and isinstance(d.stiffness, CatalogueStiffness) and choice[j] >= 0
                          else None),
        }
        if closed is not None:
            row["closed_form_n_per_m"] = float(closed[j])
        springs.append(row)
    out: dict[str, Any] = {
        "case": case.name,
        "method": "design",
        "status": status,
        "reason": reason,
        "engine": {"version": __version__, "spring_model": case.springs.model, **choose_step(case).engine_fields()},
        "metrics": nom["metrics"],
        "final_state": nom["final_state"],
        "release_state": nom["release_state"],
        "requirements": verdict_list,
        "met": met,
        "objective": {"output": d.objective, "sense": d.sense, "before": obj_before,
                      "closed_form": closed_obj, "after": _objective_nominal(after, d.objective)},
        "freedom": {
            "stiffness": d.stiffness.model_dump(mode="json"),
            "azimuths": d.azimuths.model_dump(mode="json"),
            "counts": d.counts,
            "free_springs": _free(base, d),
            "constraints": ("none" if not spec.requirements else
                            "the requirements at their probability by FOSM" if d.constraints == "fosm"
                            else "the requirements' nominal values"),
        },
        "arrangement": {"count_before": sp0.count, "count": sp1.count, "springs": springs},
        "nominal_before": {n: before.get(n) for n in keep},
        "nominal_after": {n: after.get(n) for n in keep},
        "verification": {"method": d.verify.method, "seed": seed if d.verify.method == "montecarlo" else None,
                         "before": v_before, "after": v_after},
        "optimizer": {"method": rec.method, "iterations": rec.iterations, "evaluations": total_cases,
                      "batches": total_batches, "converged": rec.converged, "message": rec.message,
                      "history": [_f(h) for h in rec.history],
                      "start": _start_label(d, rec),
                      "counts_tried": [t[0] for t in trials]},
        "designed_case": designed.model_dump(mode="json"),
    }
    return out


def _start_label(d: DesignSpec, rec: _Record) -> str:
    if isinstance(d.stiffness, ContinuousStiffness):
        return d.start
    if rec.method.startswith("enumerate"):
        return "none (every assignment)"
    linear = d.stiffness.catalogue[0].stiffness_n_per_m is not None
    return "closed form rounded to the catalogue" if linear else "the first catalogue entry"


def _note(case: SeparationCase, d: DesignSpec) -> str:
    return (f"Spring arrangement designed by sepengine {__version__} (analysis.method design) from case "
            f"'{case.name}': objective {d.objective} ({d.sense}), stiffness {d.stiffness.mode}, "
            f"azimuths {d.azimuths.mode}.")


def _objective_nominal(values: dict[str, float | None], objective: str) -> float | None:
    if objective == OBJECTIVE_BOTH:
        a, b = values.get("body_rate_deg_s.ongoing"), values.get("body_rate_deg_s.spent")
        return None if a is None or b is None else math.hypot(a, b)
    return values.get(objective)


def _nominal_ok(values: dict[str, float | None], r: Requirement) -> bool:
    v = values.get(r.output)
    if v is None:
        return False
    return (r.min is None or v >= r.min) and (r.max is None or v <= r.max)
