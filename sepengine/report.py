"""The typed result of an analysis: pydantic models of the JSON ``run_analysis`` returns, the
service stores and the API serves as a run's ``result`` (one schema for the engine, the service,
the OpenAPI document and the client).

``AnalysisReport`` is a union discriminated by ``method``: ``NominalReport`` (eqs 18-20 of
Jeyakumar & Nageswara Rao 2006 for the nominal case), ``FosmReport`` (eqs 21-22) and
``MonteCarloReport``.  Units are in the key names, as everywhere in the engine.

Compatibility.  Results are stored as JSON and read back years later, so every model accepts
keys it does not declare (``extra="allow"``: a newer engine's field survives an older reader) and
declares almost every field optional (a stored result from before a field existed still
validates).  Serialisation writes only the keys the document had (``_Part``), so
``parse_report(d).model_dump(mode="json") == d`` for every result the engine produces: the typed
result and the stored JSON cannot drift (tests/statistics/test_report.py).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    GetCoreSchemaHandler,
    SerializerFunctionWrapHandler,
    TypeAdapter,
    model_serializer,
)
from pydantic_core import core_schema


class _Part(BaseModel):
    model_config = ConfigDict(extra="allow")

    @model_serializer(mode="wrap")
    def _only_given(self, handler: SerializerFunctionWrapHandler):  # no return type: the JSON schema stays the model's
        # a default the document did not carry is not written back (same keys out as in)
        data = handler(self)
        keep = self.model_fields_set | set(self.model_extra or {})
        return {k: v for k, v in data.items() if k in keep}


Num = float | None


# ----------------------------------------------------------------------------- nominal parts


class BodyState(_Part):
    """The 12 dof of a body: CG velocity and position in CBI axes, body rates r, q, p and Euler
    angles with respect to LPI."""

    v_x_m_s: Num = None
    v_y_m_s: Num = None
    v_z_m_s: Num = None
    x_m: Num = None
    y_m: Num = None
    z_m: Num = None
    r_deg_s: Num = None
    q_deg_s: Num = None
    p_deg_s: Num = None
    psi_deg: Num = None
    theta_deg: Num = None
    phi_deg: Num = None


class BodyStates(_Part):
    ongoing: BodyState | None = None
    spent: BodyState | None = None


class BodyRates(_Part):
    """|omega| per body (eq 18), deg/s."""

    ongoing: Num = None
    spent: Num = None


class AtRelease(_Part):
    relative_velocity_m_s: Num = None
    relative_distance_m: Num = None
    body_rate_deg_s: BodyRates | None = None


class PairClearance(_Part):
    initial_m: Num = None
    release_m: Num = None
    min_m: Num = None
    min_time_s: Num = None
    min_after_release_m: Num = None
    min_after_release_time_s: Num = None


class SeparationPoint(_Part):
    altitude_m: Num = None
    geodetic_latitude_deg: Num = None
    earth_longitude_deg: Num = None


class SpentFramePoint(_Part):
    """A point in the spent body's frame, case conventions (lateral from the geometric axis, station aft)."""

    x_m: Num = None
    y_m: Num = None
    station_m: Num = None


class EnvelopeClearance(_Part):
    """The minimum distance between the two bodies' envelopes over the stroke and the coast
    (issue 15; docs/validation.md, clearance)."""

    min_clearance_m: Num = Field(None, description="smallest signed distance between the envelopes (negative: "
                                 "interpenetration), refined between steps")
    min_clearance_time_s: Num = None
    initial_clearance_m: Num = None
    margin_m: Num = Field(None, description="the case's clearance_margin_m")
    recontact: bool | None = Field(None, description="the minimum is at or below the margin")
    evaluations: int | None = Field(None, description="envelope distance evaluations made")
    shapes: dict[str, str] | None = Field(None, description="the shape of each body that comes closest")
    witness_cbi_m: dict[str, dict[str, Num]] | None = Field(None, description="closest points on each body, CBI "
                                                            "(x_m, y_m, z_m)")
    witness_spent_frame_m: dict[str, SpentFramePoint] | None = Field(
        None, description="the same points in the spent body's frame (x_m, y_m, station_m)")


class ClearanceProbability(_Part):
    """P(min_clearance_m <= margin) of a Monte Carlo run with its one-sided Clopper-Pearson bounds."""

    margin_m: Num = None
    n: int | None = None
    below: int | None = None
    probability: Num = None
    lower: Num = None
    upper: Num = Field(None, description="upper bound at `confidence`: the probability is at most this")
    confidence: Num = None


class Metrics(_Part):
    """The nominal case's separation metrics (eqs 18-20 and the clearance of critical pairs)."""

    relative_velocity_m_s: Num = Field(None, description="v_R, eq 19")
    relative_distance_m: Num = Field(None, description="d_R, eq 20")
    initial_distance_m: Num = None
    gap_m: Num = Field(None, description="d_R at spring release minus d_R at t = 0")
    interface_opening_m: Num = None
    quarter_period_s: Num = None
    release_time_s: Num = None
    end_time_s: Num = None
    body_rate_deg_s: BodyRates | None = None
    at_release: AtRelease | None = None
    recontact: bool | None = None
    critical_points: dict[str, PairClearance] | None = None
    separation_point: SeparationPoint | None = None
    envelope: EnvelopeClearance | None = None


class EngineInfo(_Part):
    version: str | None = None
    spring_model: str | None = None
    step: Num = Field(None, description="RK4 step used, spring quarter periods")
    step_source: Literal["explicit", "accuracy_target", "default_fallback"] | None = Field(
        None, description="explicit: integration.step; accuracy_target: chosen for integration.accuracy_target "
        "(sepengine.stepping); default_fallback: the error estimate failed, the spring model's default step")
    accuracy_target: Num = Field(None, description="integration.accuracy_target (relative, with the convergence "
                                 "study's absolute floors)")
    safety_factor: Num = Field(None, description="the chosen step's estimated error times this meets the target "
                               "(covers the dispersed draws; per spring model)")
    estimated_error: Num = Field(None, description="the nominal case's error at the step used, by step doubling "
                                 "(Richardson, order 4): largest over the reported outputs, relative with floors")
    error_quantity: str | None = Field(None, description="the output with the largest estimated error")
    observed_order: Num = Field(None, description="the order observed between the probe steps 1/20, 1/40, 1/80")
    step_note: str | None = Field(None, description="why the target is not met or the step fell back, if so")
    steps: int | None = Field(None, description="steps taken (nominal runs)")
    events: int | None = Field(None, description="located events (nominal runs)")


# ----------------------------------------------------------------------------- requirements

Verdict = Literal["met", "not met", "undecided"]


class FosmVerdict(_Part):
    """A requirement under FOSM (``requirements.gaussian_verdict``): the output as a Gaussian
    with the FOSM row's mean and std, the reliability index beta = margin / sigma."""

    verdict: Verdict
    beta: Num = Field(None, description="margin / sigma of the governing bound; for a norm Phi^-1(1 - violation "
                      "probability of its draws) (None: infinite or beyond the draws)")
    required_beta: Num = Field(None, description="Phi^-1(probability): the beta a one-sided requirement needs")
    beta_moments: Num = Field(None, description="norm outputs: margin / sigma of the norm's FOSM mean and std")
    draws: int | None = Field(None, description="norm outputs: draws of the components' FOSM Gaussian counted")
    probability: Num = Field(None, description="Phi(beta_max) - Phi(-beta_min): the implied probability of holding")
    violation_probability: Num = None
    mean: Num = None
    std: Num = None
    gaussian: str | None = Field(None, description="which Gaussian: eqs 21-22, or a norm's components' FOSM")
    fosm_reliable: bool | None = Field(None, description="the output row's flag (false: FOSM does not represent it well)")
    fosm_caveat: str | None = None
    note: str | None = None


class MonteCarloVerdict(_Part):
    """A requirement under Monte Carlo (``requirements.binomial_verdict``): violations among the
    finite samples and the one-sided Clopper-Pearson bounds of the violation probability."""

    verdict: Verdict
    n: int = Field(description="samples whose output is finite")
    violations: int
    violation_probability: Num = Field(None, description="violations / n")
    interval: list[float] | None = Field(None, description="[lower, upper]: one-sided Clopper-Pearson bounds at the "
                                         "confidence each")
    allowed_violation_probability: Num = Field(None, description="1 - probability")
    failed: int | None = Field(None, description="valid samples whose output is not finite (not counted)")
    zero_failure_samples: int | None = Field(None, description="samples with no violation that would demonstrate "
                                             "the probability at the confidence")
    truncated: bool | None = Field(None, description="samples were rejected: the samples are of the truncated "
                                   "distribution")


class RequirementVerdict(_Part):
    """One requirement of ``analysis.requirements`` judged (docs/statistics.md, Requirements)."""

    name: str
    output: str
    min: Num = None
    max: Num = None
    probability: Num = None
    confidence: Num = None
    nominal: Num = Field(None, description="the output at the nominal case")
    verdict: Verdict = Field(description="the run's verdict: Monte Carlo's in a Monte Carlo run, else FOSM's or the "
                             "nominal value's")
    basis: Literal["nominal", "fosm", "montecarlo"]
    fosm: FosmVerdict | None = None
    montecarlo: MonteCarloVerdict | None = None
    disagree: bool | None = Field(None, description="Monte Carlo decided and FOSM says the other")
    note: str | None = None


class _ReportBase(_Part):
    case: str | None = Field(None, description="the case's name")
    status: str = Field(description="ok, or the numerical failure (diverged, gimbal_lock, no_release, event_failure, "
                        "failed)")
    reason: str | None = None
    engine: EngineInfo | None = None
    metrics: Metrics | None = None
    final_state: BodyStates | None = None
    release_state: BodyStates | None = None
    requirements: list[RequirementVerdict] | None = Field(None, description="a verdict per requirement of "
                                                          "analysis.requirements")


class NominalReport(_ReportBase):
    """A nominal run (``sepengine run --json``; the service keeps the time history apart)."""

    method: Literal["nominal"]
    min_clearance_state: BodyStates | None = Field(None, description="both bodies' states at the minimum envelope "
                                                   "clearance (cases with envelopes)")


# ----------------------------------------------------------------------------- statistical parts


class Band(_Part):
    mean: Num = None
    std: Num = None
    lower: Num = None
    upper: Num = None


class FosmStatistics(Band):
    """One output under FOSM: ``lower``/``upper`` = E -+ 3 sigma (eqs 21-22), or for a norm the
    0.135 %/99.865 % points of the norm of the components' Gaussian (``band_method``)."""

    nominal: Num = None
    band_method: Literal["mean_pm_3sigma", "norm_of_gaussian_components"] | None = None
    direct: Band | None = Field(None, description="norm outputs: eqs 21-22 applied to the norm itself")
    second_order_ratio: Num = Field(None, description="spread of the second-order terms / first-order spread")
    fosm_reliable: bool | None = Field(None, description="false where FOSM does not represent the output well")
    fosm_caveat: str | None = Field(None, description="why fosm_reliable is false")


class MonteCarloStatistics(Band):
    """One output under Monte Carlo: ``lower``/``upper`` = the 0.135 %/99.865 % points."""

    min: Num = None
    max: Num = None
    n: int | None = Field(None, description="valid samples of this output")
    mean_se: Num = None
    std_se: Num = None
    lower_se: Num = None
    upper_se: Num = None


class SensitivityRow(_Part):
    parameter: str
    variance_share: Num = None


class ParameterRow(_Part):
    path: str
    nominal: Num = None
    sigma: Num = None
    distribution: str | None = None
    tolerance: Num = None
    unit: str | None = None


class _StatisticalBase(_ReportBase):
    parameters: list[ParameterRow] | None = None
    nominal: dict[str, Num] | None = Field(None, description="every output at the nominal case")
    fosm_step: str | None = None
    derived_default: str | None = None
    sensitivity: dict[str, list[SensitivityRow]] | None = None


class FosmReport(_StatisticalBase):
    method: Literal["fosm"]
    statistics: dict[str, FosmStatistics] | None = None
    statistics_postprocessed: dict[str, Band] | None = Field(None, description="the paper's route for norms")
    comparison: None = None


class FosmPart(_Part):
    statistics: dict[str, FosmStatistics] | None = None
    statistics_postprocessed: dict[str, Band] | None = None


class Histogram(_Part):
    edges: list[float]
    counts: list[int]
    underflow: int | None = None
    overflow: int | None = None


class ComparisonRow(_Part):
    fosm: Band | None = None
    montecarlo: Band | None = None
    mean_z: Num = None
    std_ratio: Num = None
    lower_diff: Num = None
    upper_diff: Num = None
    flag: bool | None = Field(None, description="the FOSM band is materially off the Monte Carlo band")


class RejectedSamples(_Part):
    """Draws that described bodies no physics admits (``dispersion.validity``)."""

    count: int = Field(description="draws rejected")
    draws: int | None = Field(None, description="draws made (samples, plus the replacements when resampling)")
    fraction: Num = Field(None, description="count / draws")
    reasons: dict[str, int] | None = Field(None, description="draws failing each test (a draw can fail several)")
    policy: Literal["reject", "resample"] | None = None
    truncated: bool | None = Field(None, description="the statistics are of the truncated distribution")
    note: str | None = None


class MonteCarloReport(_StatisticalBase):
    method: Literal["montecarlo"]
    seed: int | None = None
    samples: int | None = None
    sampling: str | None = None
    block_size: int | None = None
    valid_samples: int | None = None
    invalid_samples: int | None = Field(None, description="draws rejected (see rejected)")
    invalid_reasons: dict[str, int] | None = None
    rejected: RejectedSamples | None = None
    failed_samples: dict[str, int] | None = None
    histograms: dict[str, Histogram] | None = None
    clearance_probability: ClearanceProbability | None = None
    statistics: dict[str, MonteCarloStatistics] | None = None
    fosm: FosmPart | None = None
    comparison: dict[str, ComparisonRow] | None = None
    comparison_postprocessed: dict[str, ComparisonRow] | None = None


# ----------------------------------------------------------------------------- design


class DesignObjective(_Part):
    """The design's objective at the nominal case: before, with the closed form, after."""

    output: str
    sense: Literal["zero", "minimize", "maximize"] | None = None
    before: Num = Field(None, description="the original case's value")
    closed_form: Num = Field(None, description="with the closed-form differential stiffness (paper model)")
    after: Num = Field(None, description="the designed case's value")


class DesignFreedom(_Part):
    """What the design could change (``analysis.design`` as applied)."""

    stiffness: dict[str, Any] | None = None
    azimuths: dict[str, Any] | None = None
    counts: list[int] | None = None
    free_springs: list[int] | None = None
    constraints: str | None = Field(None, description="how the requirements constrained the optimizer")


class DesignSpring(_Part):
    """One spring of the designed arrangement beside the original."""

    index: int
    free: bool | None = None
    enabled: bool | None = None
    azimuth_deg: Num = None
    azimuth_deg_before: Num = None
    stiffness_n_per_m: Num = None
    stiffness_n_per_m_before: Num = None
    closed_form_n_per_m: Num = Field(None, description="the stiffness that zeroes the CG-offset moment (eq 15)")
    catalogue: str | None = Field(None, description="the catalogue spring chosen")


class DesignArrangement(_Part):
    count_before: int | None = None
    count: int | None = None
    springs: list[DesignSpring] | None = None


class DesignCheck(_Part):
    """A verification analysis of the original (before) or designed (after) case, trimmed to its
    requirement verdicts and the statistics of the outputs the design is about."""

    method: str | None = None
    status: str | None = None
    reason: str | None = None
    seed: int | None = None
    samples: int | None = None
    valid_samples: int | None = None
    invalid_samples: int | None = None
    requirements: list[RequirementVerdict] | None = None
    statistics: dict[str, dict[str, Any]] | None = None


class DesignVerificationReport(_Part):
    method: str | None = None
    seed: int | None = Field(None, description="the Monte Carlo seed of both analyses (the same draws)")
    before: DesignCheck | None = None
    after: DesignCheck | None = None


class DesignOptimizer(_Part):
    """The search's record."""

    method: str | None = Field(None, description="SLSQP, enumerate or greedy single swaps")
    iterations: int | None = None
    evaluations: int | None = Field(None, description="cases integrated by the search")
    batches: int | None = Field(None, description="batched engine calls")
    converged: bool | None = None
    message: str | None = None
    history: list[Num] | None = Field(None, description="the score (objective squared for sense zero) per iteration")
    start: str | None = None
    counts_tried: list[int] | None = None


class DesignReport(_ReportBase):
    """A spring-arrangement design (``analysis.method = "design"``, ``sepengine.design``):
    ``metrics``/``final_state`` are the designed case's nominal run, ``requirements`` the
    verdicts of its verification; ``designed_case`` is the new case version, whose stored id the
    service adds as ``designed_case_id``."""

    method: Literal["design"]
    met: bool | None = Field(None, description="every requirement met by the designed case's verification")
    objective: DesignObjective | None = None
    freedom: DesignFreedom | None = None
    arrangement: DesignArrangement | None = None
    nominal_before: dict[str, Num] | None = None
    nominal_after: dict[str, Num] | None = None
    verification: DesignVerificationReport | None = None
    optimizer: DesignOptimizer | None = None
    designed_case: dict[str, Any] | None = Field(None, description="the designed case (a SeparationCase)")
    designed_case_id: str | None = Field(None, description="the stored case version (service; its parent_id is "
                                         "the run's case)")


Report = NominalReport | FosmReport | MonteCarloReport | DesignReport
AnalysisReport = Annotated[Report, Field(discriminator="method")]
_ADAPTER: TypeAdapter[Report] = TypeAdapter(AnalysisReport)


def parse_report(data: dict[str, Any]) -> Report:
    """The typed report of a result document (``run_analysis``'s output or a stored result)."""
    return _ADAPTER.validate_python(data)


def report_json(report: BaseModel) -> dict[str, Any]:
    """The JSON document of a report: the keys it was built from, nothing added."""
    return report.model_dump(mode="json")


class _AsReport:
    """Pydantic marker for ``ReportDocument``: validated as ``AnalysisReport`` (so the JSON schema
    is the report's, field by field), kept as the document itself (same keys, same order, no copy)."""

    @classmethod
    def __get_pydantic_core_schema__(cls, source: Any, handler: GetCoreSchemaHandler) -> core_schema.CoreSchema:
        def check(value: Any, validate: core_schema.ValidatorFunctionWrapHandler) -> Any:
            validate(value)
            return value

        return core_schema.no_info_wrap_validator_function(
            check, handler.generate_schema(AnalysisReport),
            serialization=core_schema.plain_serializer_function_ser_schema(lambda v: v))


#: A result document as a plain dict (what the service stores and its consumers read by key),
#: checked against and described by ``AnalysisReport``: the type of the API's ``RunOut.result``.
ReportDocument = Annotated[dict[str, Any], _AsReport]
