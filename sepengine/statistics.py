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

Derived outputs (|omega| per body, eq 18; v_R, eq 19; d_R, eq 20) are norms, given three ways:

* the norm band (the default, reported under ``statistics`` with ``band_method:
  "norm_of_gaussian_components"``): the 0.135 % / 99.865 % points, mean and std of |X| for the
  component vector X ~ N(mu, Sigma) of the FOSM - mu the eq (21) means of the components, Sigma
  their covariance from the first differences (eq 22 with its cross terms), so the correlations
  of r, q, p (and of the two bodies) are kept.  Never negative, and it contains the nominal where
  eqs (21)-(22) on the norm itself do not (``fosm.norm_of_gaussian``);
* ``direct`` (kept in each norm row under ``direct``): eqs (21)-(22) applied to the derived
  output as a function of the parameters, E +- 3 sigma.  Wrong where the norm is near zero
  compared with its spread (a negative lower end for the ongoing |omega| of the paper's case);
* ``postprocessed`` (reported under ``statistics_postprocessed``): the paper's route (Sec. 4,
  "utilizing the statistical data of Table 4"), eqs (21)-(22) applied to sqrt(sum w_k^2) with the
  components w_k taken as independent random variables with the component means and variances
  (for v_R and d_R the components are the ongoing-minus-spent differences, variances added).
  It reproduces the paper's |omega|, v_R and d_R numbers from its own Table 4 (tests), but it
  ignores the correlations and is poor when the norm is near zero, where |omega| is far from
  linear in its components (the spent body).

Every FOSM row carries ``fosm_reliable`` and ``fosm_caveat`` (``fosm.reliability``): a large
second-order term, a band excluding the nominal, failed difference cases, and - in a Monte Carlo
run - a FOSM band materially off the Monte Carlo band (``compare``) make it False with the reason.

Monte Carlo (``montecarlo``).  N samples in fixed blocks of ``BLOCK_SIZE``; block k draws its scores from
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

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import __version__, dispersion, requirements, stepping
from . import layout as L
from .case import AnalysisSpec, Requirement, SeparationCase
from .fosm import (  # noqa: F401  (re-exported: the statistics API is one namespace)
    BAND_DIRECT,
    BAND_NORM,
    NORM_OUTPUTS,
    TAIL_P,
    EngineFosm,
    Fosm,
    _f,
    engine_fosm,
    engine_outputs,
    fosm,
    fosm_design,
    fosm_from_evaluations,
    norm_of_gaussian,
    norm_postprocess,
    output_names,
    postprocessed,
    reliability,
    sensitivity,
)
from .montecarlo import (  # noqa: F401
    BLOCK_SIZE,
    HIST_BINS,
    SAMPLE_OUTPUTS,
    Cancelled,
    MonteCarloPlan,
    Partial,
    Progress,
    ShouldCancel,
    array_from_json,
    array_to_json,
    block_sample,
    block_values,
    empty_partial,
    finalize,
    merge,
    partial_from_json,
    partial_to_json,
    plan_montecarlo,
    reduce_block,
    restore_plan,
    run_blocks,
    run_montecarlo,
    sample_table,
    tail_size,
)
from .nominal import run_nominal

#: Comparison flag: a band end may differ from the Monte Carlo's by this fraction of the Monte
#: Carlo band width (upper - lower), plus 3 standard errors of that quantile.
BAND_MARGIN = 0.10
#: Where a Monte Carlo head keeps the norm requirements' FOSM violation probabilities (not part of the
#: result; a head stored with the former draw counts, "requirement_norm_counts", falls back to the
#: moments' Gaussian).
_NORM_VIOLATIONS = "requirement_norm_violations"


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


def flag_from_comparison(fosm_stats: dict[str, dict[str, Any]], comparison: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The FOSM rows with the Monte Carlo's verdict added: a row whose band ``compare`` flags is
    not reliable, whatever its own indicators said (copies; the input is not changed)."""
    out = {}
    for name, row in fosm_stats.items():
        row = dict(row)
        if (comparison.get(name) or {}).get("flag"):
            why = (f"the band differs from the Monte Carlo band by more than {100 * BAND_MARGIN:.0f} % of its "
                   "width (plus 3 standard errors)")
            row["fosm_reliable"] = False
            row["fosm_caveat"] = "; ".join(c for c in (row.get("fosm_caveat"), why) if c)
        out[name] = row
    return out


# ----------------------------------------------------------------------------- entry point


def _fosm_report(f: EngineFosm) -> dict[str, Any]:
    r = f.result
    idx = {n: k for k, n in enumerate(f.names)}
    stats = reliability(f)
    pp = postprocessed({n: float(r.mean[k]) for n, k in idx.items()},
                       {n: float(r.variance[k]) for n, k in idx.items()})
    post = {}
    for n, (e, v) in pp.items():
        s = math.sqrt(v) if v >= 0.0 else math.nan
        post[n] = {"mean": _f(e), "std": _f(s), "lower": _f(e - 3.0 * s), "upper": _f(e + 3.0 * s)}
    sens = {n: sensitivity(r.terms[k], float(r.variance[k]), f.params) for n, k in idx.items()}
    return {"statistics": stats, "statistics_postprocessed": post, "sensitivity": sens}


def _analysis_head(case: SeparationCase, spec: AnalysisSpec,
                   choice: stepping.StepChoice) -> tuple[dict[str, Any], EngineFosm, dict[str, Any]]:
    """FOSM, the nominal run and the part of the result both methods share; (head, FOSM, report).
    ``case`` carries the step of ``choice`` (``stepping.choose_step``)."""
    f = engine_fosm(case)
    rep = _fosm_report(f)
    out: dict[str, Any] = {
        "case": case.name,
        "method": spec.method,
        "status": "ok",
        "reason": None,
        "engine": {"version": __version__, "spring_model": case.springs.model, **choice.engine_fields()},
        "parameters": dispersion.table_json(f.params),
        "nominal": {n: _f(f.result.nominal[k]) for k, n in enumerate(f.names)},
        "fosm_step": "h_i = sigma_i (central differences, 2n+1 cases in one batch)",
        "derived_default": BAND_NORM,
        "sensitivity": rep["sensitivity"],
    }
    # The nominal run's report, so that every analysis answers with the same metrics/final_state
    # as ``sepengine run --json`` (one more case: negligible beside the 2n+1).
    nominal_run = run_nominal(case, history=False, step_choice=choice)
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
    """The FOSM part of a Monte Carlo analysis and its plan (``spec.seed`` None draws one).  The
    plan's case carries the step ``stepping.choose_step`` chose from the nominal case (a shard's
    ``restore_plan`` chooses the same one)."""
    choice = stepping.choose_step(case)
    case = choice.case
    head, f, rep = _analysis_head(case, spec, choice)
    head["fosm"] = {"statistics": rep["statistics"], "statistics_postprocessed": rep["statistics_postprocessed"]}
    if spec.requirements:  # the FOSM of norm requirements needs the component Gaussians: kept with the head
        head["fosm"][_NORM_VIOLATIONS] = requirements.norm_violations(f, spec.requirements)
    return MonteCarloSetup(head, f.ok, plan_montecarlo(case, spec.samples, spec.seed, spec.sampling, f,
                                                       invalid_samples=spec.invalid_samples,
                                                       requirements=spec.requirements))


def montecarlo_result(head: dict[str, Any], fosm_ok: bool, mc: dict[str, Any]) -> dict[str, Any]:
    """The Monte Carlo analysis result from its ``head`` (``MonteCarloSetup``) and ``finalize``'s
    output ``mc``: sampling statistics, histograms and the FOSM-vs-Monte-Carlo comparisons."""
    fosm_part = {k: v for k, v in head["fosm"].items() if k != _NORM_VIOLATIONS}
    out = {k: v for k, v in head.items() if k != "fosm"}
    out.update({k: mc[k] for k in ("seed", "samples", "sampling", "block_size", "valid_samples", "invalid_samples",
                                   "invalid_reasons", "rejected", "failed_samples", "histograms")})
    if "clearance_probability" in mc:
        out["clearance_probability"] = mc["clearance_probability"]
    out["statistics"] = mc["statistics"]
    out["comparison"] = compare(fosm_part["statistics"], mc["statistics"]) if fosm_ok else None
    out["fosm"] = {**fosm_part, "statistics": flag_from_comparison(fosm_part["statistics"], out["comparison"] or {})}
    # the paper's route for |omega|, v_R, d_R against the same Monte Carlo
    out["comparison_postprocessed"] = compare(
        fosm_part["statistics_postprocessed"],
        {n: mc["statistics"][n] for n in fosm_part["statistics_postprocessed"]},
    ) if fosm_ok else None
    if mc["valid_samples"] == 0 or all(s["n"] == 0 for s in mc["statistics"].values()):
        out.update(status="failed", reason="Monte Carlo: no sample could be integrated")
    counted = mc.get("requirement_counts") or []
    if counted:
        out["requirements"] = requirements.verdicts(out, [Requirement.model_validate(c["requirement"]) for c in counted],
                                                    [(c["n"], c["violations"]) for c in counted],
                                                    head["fosm"].get(_NORM_VIOLATIONS))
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
        choice = stepping.choose_step(case)
        out, f, rep = _analysis_head(choice.case, spec, choice)
        if progress is not None:
            progress(1.0)
        out["statistics"] = rep["statistics"]
        out["statistics_postprocessed"] = rep["statistics_postprocessed"]
        out["comparison"] = None
        if spec.requirements:
            out["requirements"] = requirements.verdicts(out, spec.requirements,
                                                        norms=requirements.norm_violations(f, spec.requirements))
        return out
    setup = prepare_montecarlo(case, spec)
    if progress is not None:
        progress(0.02)
    mc = run_montecarlo(setup.plan, progress=progress, should_cancel=should_cancel, progress_span=(0.02, 1.0))
    return montecarlo_result(setup.head, setup.fosm_ok, mc)
