"""The RK4 step chosen from an accuracy target (Jeyakumar & Nageswara Rao 2006, Sec. 4: fixed-step
RK4 on time normalised by the spring quarter period t_q; issue 14 item 2).

A case that omits ``integration.step`` is integrated at the largest step 1/N (N whole steps per
quarter period) whose estimated error, times the spring model's safety factor ``SAFETY``, meets
``integration.accuracy_target`` (default 1e-8).  The error of a quantity q is the convergence
study's (``convergence``): |x_q(h) - x_q(exact)| / max(|x_q|, floor_q), the absolute floors 0.01
m/s, 0.01 m, 0.1 deg/s, 0.01 deg; the quantities are the statistics' outputs (``quantity_names``:
the 12 dof of both bodies, |omega| of each, v_R, d_R and the gap, eqs 18-20), the clearance minima
excepted (they are minima over the step points, whose accuracy is the clearance search's, not
the RK4 truncation's).

Estimate (on the nominal case alone, so that every shard and process of a run chooses the same
step, and nothing is cached across requests):

1. three probe runs at 1/20, 1/40, 1/80: step doubling gives the error of the 1/40 run,
   e(1/40) = |x(1/40) - x(1/80)| * 2^4 / (2^4 - 1) (Richardson, RK4's order 4), and the observed
   order log2(|x(1/20) - x(1/40)| / |x(1/40) - x(1/80)|) (reported, not used);
2. with e(h) = C h^4 per quantity, N = ceil(40 (SAFETY * e(1/40) / target)^(1/4)), kept within
   [MIN_STEPS_PER_TQ, ``max_steps_per_tq``];
3. the chosen step is checked by step doubling on itself (runs at 1/N and 1/2N); if
   SAFETY * e(1/N) still exceeds the target, N grows by the fourth root of the excess (at most
   ``REFINE_ROUNDS`` times).

The reported ``estimated_error`` is that step-doubling estimate at the step used (for an explicit
``integration.step`` too: the same two runs).  A probe that fails (a kernel status other than ok,
a non-finite output) makes the step fall back to the model's ``case.DEFAULT_STEP`` and says so
(``step_source = "default_fallback"``, ``step_note``).

Safety factors (dispersed draws / nominal, measured at steps 0.1-0.01 on 200 draws of the paper's
case, docs/performance.md): the worst draw's error was 3.4-3.6x the nominal's for the paper
model (``ongoing.r_deg_s``), 1.6-2.0x for the plunger model and 68-71x for the contact model
(``ongoing.psi_deg``); ``SAFETY`` is about twice each.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import layout as L
from .batch import CaseArrays, pack
from .case import DEFAULT_STEP, SeparationCase
from .convergence import DEFAULT_FLOORS
from .results import outputs
from .separation import simulate

#: Error factor covering the dispersed draws of a case, per spring model (module doc).
SAFETY = {"paper": 8.0, "contact": 128.0, "plunger": 8.0}
#: The order of the classical RK4 step.
ORDER = 4
#: The probe steps, in steps per quarter period: the middle one is the error estimate's.
PROBE_STEPS_PER_TQ = (20, 40, 80)
#: The largest step the choice may take (0.1 t_q: the paper's coarsest; its asymptotic regime).
MIN_STEPS_PER_TQ = 10
#: The choice never takes more than this many times the steps of ``a_priori_step`` (so that the
#: service's work limit, computed from ``smallest_auto_step`` before any integration, bounds it).
MAX_STEP_RATIO = 4.0
#: Absolute bound on the steps per quarter period (step 5e-5 t_q; the schema allows > 1e-5).
MAX_STEPS_PER_TQ = 20_000
#: Rounds of the check-and-refine loop (step 3 of the module doc).
REFINE_ROUNDS = 3
#: The target the per-model defaults (``case.DEFAULT_STEP``) were set for.
DEFAULT_TARGET = 1e-8

_RICHARDSON = 2.0**ORDER / (2.0**ORDER - 1.0)


def quantity_names(case: SeparationCase) -> list[str]:
    """The quantities the accuracy target applies to: ``fosm.output_names`` without the clearance
    minima (module doc), in the same order."""
    names = [f"{b}.{d}" for b in L.BODY_NAMES for d in L.DOF_NAMES]
    names += [f"body_rate_deg_s.{b}" for b in L.BODY_NAMES]
    return names + ["relative_velocity_m_s", "relative_distance_m", "gap_m"]


def floor_of(name: str) -> float:
    """The absolute error floor of a quantity (``convergence.DEFAULT_FLOORS`` by unit)."""
    if name.startswith("body_rate_deg_s."):
        return DEFAULT_FLOORS["_deg_s"]
    for suffix in ("_m_s", "_deg_s", "_deg", "_m"):  # longest suffixes first
        if name.endswith(suffix):
            return DEFAULT_FLOORS[suffix]
    return 0.0


def a_priori_step(case: SeparationCase) -> float:
    """The model's default step scaled to the case's target by RK4's order, before any
    integration: DEFAULT_STEP * (target / 1e-8)^(1/4)."""
    target = case.integration.accuracy_target
    return DEFAULT_STEP[case.springs.model] * (target / DEFAULT_TARGET) ** (1.0 / ORDER)


def max_steps_per_tq(case: SeparationCase) -> int:
    """The most steps per quarter period the choice may take for ``case`` (``MAX_STEP_RATIO``)."""
    return int(min(MAX_STEPS_PER_TQ, max(PROBE_STEPS_PER_TQ[-1], math.ceil(MAX_STEP_RATIO / a_priori_step(case)))))


def smallest_auto_step(case: SeparationCase) -> float:
    """The smallest step an omitted ``integration.step`` can resolve to (a work bound, no
    integration); an explicit step is returned as it is."""
    if case.integration.step is not None:
        return float(case.integration.step)
    return 1.0 / max_steps_per_tq(case)


@dataclass(frozen=True)
class StepChoice:
    """The step a case is integrated at and how it was chosen (``engine_fields`` is what the
    report says).  ``case`` is the case with ``integration.step`` set to ``step``."""

    step: float
    source: str  # explicit | accuracy_target | default_fallback
    target: float
    safety: float
    estimated_error: float | None
    error_quantity: str | None
    observed_order: float | None
    integrations: int
    note: str | None
    case: SeparationCase = field(repr=False, compare=False)

    def engine_fields(self) -> dict[str, Any]:
        """The report's ``engine`` fields of the step (report.EngineInfo)."""
        return {
            "step": self.step,
            "step_source": self.source,
            "accuracy_target": self.target,
            "safety_factor": self.safety,
            "estimated_error": self.estimated_error,
            "error_quantity": self.error_quantity,
            "observed_order": self.observed_order,
            "step_note": self.note,
        }


class _EstimateFailed(Exception):
    pass


def _quantities(base: CaseArrays, names: list[str], h: float) -> np.ndarray:
    # the scalar kernel: one case costs it one case (the lane kernel pays for a group of 16)
    res = simulate(base.params, base.springs, base.points, h, kernel="scalar")
    if int(res.status[0]) != L.STATUS_OK:
        raise _EstimateFailed(f"the nominal case at step {h:g}: {L.STATUS_MESSAGES[int(res.status[0])]}")
    out = outputs(base.params, res)
    x = np.array([float(out[n][0]) for n in names])
    if not np.all(np.isfinite(x)):
        raise _EstimateFailed(f"the nominal case at step {h:g} gave non-finite outputs")
    return x


def _errors(coarse: np.ndarray, fine: np.ndarray, floors: np.ndarray) -> np.ndarray:
    """Step-doubling error estimate of the coarse run, per quantity (relative with floors)."""
    return _RICHARDSON * np.abs(coarse - fine) / np.maximum(np.abs(fine), floors)


def _with_step(case: SeparationCase, step: float) -> SeparationCase:
    if case.integration.step == step:
        return case
    return case.model_copy(update={"integration": case.integration.model_copy(update={"step": step})})


def choose_step(case: SeparationCase) -> StepChoice:
    """The step for ``case`` (module doc): its explicit ``integration.step`` with that step's
    estimated error, or the step its ``accuracy_target`` chooses.  A pure function of the case."""
    integ = case.integration
    model = case.springs.model
    target = float(integ.accuracy_target)
    safety = SAFETY[model]
    names = quantity_names(case)
    floors = np.array([floor_of(n) for n in names])
    base = pack(case)
    runs: dict[int, np.ndarray] = {}
    count = [0]

    def at(n: int) -> np.ndarray:  # quantities at step 1/n (whole steps per quarter period)
        if n not in runs:
            count[0] += 1
            runs[n] = _quantities(base, names, 1.0 / n)
        return runs[n]

    def doubling(h: float) -> tuple[float, str]:
        count[0] += 2
        e = _errors(_quantities(base, names, h), _quantities(base, names, 0.5 * h), floors)
        k = int(np.argmax(e))
        return float(e[k]), names[k]

    if integ.step is not None:
        h = float(integ.step)
        try:
            err, worst = doubling(h)
            note = None
        except _EstimateFailed as exc:
            err, worst, note = None, None, f"no error estimate: {exc}"
        return StepChoice(h, "explicit", target, safety, err, worst, None, count[0], note, case)
    n_max = max_steps_per_tq(case)
    try:
        n1, n2, n3 = PROBE_STEPS_PER_TQ
        d12 = np.abs(at(n1) - at(n2))
        e2 = _errors(at(n2), at(n3), floors)
        k = int(np.argmax(e2))
        order = math.log2(d12[k] / np.abs(at(n2)[k] - at(n3)[k])) if abs(at(n2)[k] - at(n3)[k]) > 0.0 else None
        if order is not None and not math.isfinite(order):
            order = None
        n = n2 * (safety * float(e2[k]) / target) ** (1.0 / ORDER)
        n_steps = int(min(max(math.ceil(n), MIN_STEPS_PER_TQ), n_max))
        note = None
        for _ in range(REFINE_ROUNDS + 1):
            e_h, worst = doubling(1.0 / n_steps)
            if safety * e_h <= target or n_steps >= n_max:
                break
            n_steps = int(min(math.ceil(n_steps * 1.02 * (safety * e_h / target) ** (1.0 / ORDER)), n_max))
        if safety * e_h > target:
            note = (f"the target is not met at the smallest step allowed ({1.0 / n_steps:g} t_q, "
                    f"{MAX_STEP_RATIO:g}x the steps of the model's default scaled to the target): estimated "
                    f"error {e_h:.2e} x safety {safety:g}")
        h = 1.0 / n_steps
        return StepChoice(h, "accuracy_target", target, safety, e_h, worst, order, count[0], note, _with_step(case, h))
    except _EstimateFailed as exc:
        h = DEFAULT_STEP[model]
        return StepChoice(h, "default_fallback", target, safety, None, None, None, count[0],
                          f"the error estimate failed ({exc}); integrated at the {model} model's default step {h:g}",
                          _with_step(case, h))


def resolved(case: SeparationCase) -> SeparationCase:
    """``case`` with its step set (``choose_step``); a case with an explicit step is returned as it is."""
    return case if case.integration.step is not None else choose_step(case).case


def step_for(case: SeparationCase) -> float:
    """The step ``case`` is integrated at: its explicit step, or ``choose_step``'s."""
    return float(case.integration.step) if case.integration.step is not None else choose_step(case).step
