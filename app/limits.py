"""Work limits checked when a run is submitted, so one request cannot occupy a worker (or fill
the database) without bound.  Each refusal is a 422 problem naming the field to change.

The step count is the engine's own bound for one trajectory: release lies within three spring
quarter periods ``t_q`` for any case the engine accepts, then the coast adds ``coast/t_q`` of
normalised time, integrated at ``integration.step`` (a fraction of ``t_q``).  The history length
is the engine's ``history_capacity`` for the same case, i.e. what the worker would allocate.
"""

from __future__ import annotations

import math

from sepengine import layout as L
from sepengine.analysis import AnalysisSpec
from sepengine.batch import pack
from sepengine.case import SeparationCase
from sepengine.design import check_design
from sepengine.fosm import output_names
from sepengine.requirements import check_outputs
from sepengine.separation import history_capacity
from sepengine.springs import quarter_period_s, reduced_mass_kg
from sepengine.stepping import smallest_auto_step

from .problems import FieldError, InvalidRequest
from .settings import Settings


def coast_over_tq(case: SeparationCase) -> float:
    """The coast in units of the nominal spring quarter period (the engine's normalised time)."""
    arrays = pack(case)
    tq = float(quarter_period_s(arrays.springs[:, :, L.S_K], arrays.springs[:, :, L.S_ENABLED],
                                reduced_mass_kg(arrays.params[:, L.B_MASS],
                                                arrays.params[:, L.N_BODY_PARAMS + L.B_MASS]))[0])
    return case.integration.coast_duration_s / tq


def integration_steps(case: SeparationCase) -> int:
    """Upper bound of the RK4 steps of one trajectory of ``case`` (an omitted step: the smallest
    its accuracy target can choose, without integrating)."""
    step = smallest_auto_step(case)
    return math.ceil(3.0 / step) + math.ceil(coast_over_tq(case) / step) + 2


def _refuse(field: str, reason: str) -> InvalidRequest:
    return InvalidRequest(f"{field}: {reason}", errors=[FieldError(field=field, reason=reason)])


def check_run(case: SeparationCase, spec: AnalysisSpec, settings: Settings, case_field: str) -> None:
    """Refuse a run over the configured limits.  ``case_field`` is where the case came from in the
    request (``case`` inline, ``case_id`` for a stored one), so the error names what to change."""
    for i, reason in check_outputs(output_names(case), spec.requirements):
        raise _refuse(f"analysis.requirements.{i}.output", reason)
    for field, reason in check_design(case, spec):
        raise _refuse(f"analysis.design.{field}", reason)
    mc = spec.method == "montecarlo" or (spec.method == "design" and spec.design is not None
                                         and spec.design.verify.method == "montecarlo")
    if mc and spec.samples > settings.max_samples:
        raise _refuse("analysis.samples", f"at most {settings.max_samples} samples per run")
    where = "case." if case_field == "case" else "the stored case's "
    steps = integration_steps(case)
    if steps > settings.max_steps:
        raise _refuse(f"{case_field}.integration.step" if case_field == "case" else case_field,
                      f"{where}integration needs about {steps} steps per trajectory (limit "
                      f"{settings.max_steps}): raise integration.step or shorten integration.coast_duration_s")
    if spec.method == "nominal" and spec.history:
        step = smallest_auto_step(case)
        rows = history_capacity(step, coast_over_tq(case), case.integration.output_every, case.springs.count)
        if rows > settings.max_history_rows:
            raise _refuse(f"{case_field}.integration.output_every" if case_field == "case" else case_field,
                          f"{where}time history would hold {rows} rows (limit {settings.max_history_rows}): "
                          "raise integration.output_every, shorten the coast, or set analysis.history to false")
