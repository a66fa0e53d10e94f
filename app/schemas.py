"""API schemas (pydantic), separate from the ORM models.  The case and analysis schemas are the
engine's own (``SeparationCase``, ``AnalysisSpec``), reused so the API cannot drift from the engine."""

from __future__ import annotations

import datetime as dt
from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, StringConstraints, computed_field, model_validator

from sepengine.analysis import MAX_SAMPLES, AnalysisSpec
from sepengine.case import DesignSpec, Requirement, SeparationCase
from sepengine.report import ReportDocument
from sepengine.study import StudySpec

from .settings import Settings

#: The samples a run may ask for with the default ``SEP_MAX_SAMPLES`` (``Settings.max_samples``):
#: the document advertises the server's limit, not the engine's own (larger) bound, which still
#: validates (a server configured higher accepts up to it; ``limits.check_run`` refuses above
#: the configured limit with a 422 naming analysis.samples).
SERVICE_MAX_SAMPLES: int = Settings.model_fields["max_samples"].default


class RunAnalysis(AnalysisSpec):
    """What to compute: the engine's ``AnalysisSpec`` with the service's sample limit."""

    samples: int = Field(10_000, ge=2, le=MAX_SAMPLES, json_schema_extra={"maximum": SERVICE_MAX_SAMPLES},
                         description="Monte Carlo sample count; the server refuses more than its SEP_MAX_SAMPLES "
                         f"(default {SERVICE_MAX_SAMPLES}) with a 422 naming analysis.samples")

    @model_validator(mode="before")
    @classmethod
    def _from_engine_spec(cls, data: Any) -> Any:
        # an engine AnalysisSpec (what the CLI and tests build) is accepted as it is
        return data.model_dump() if isinstance(data, AnalysisSpec) and not isinstance(data, cls) else data

# -- labels (pipelines) ------------------------------------------------------------------------------
#: Limits of a subject's labels; ``queries.LABEL_FILTER`` uses the same key pattern.
MAX_LABELS = 20
LABEL_KEY_PATTERN = r"^[a-z][a-z0-9_.-]{0,62}$"
MAX_LABEL_VALUE = 200
LabelKey = Annotated[str, StringConstraints(pattern=LABEL_KEY_PATTERN)]
LabelValue = Annotated[str, StringConstraints(max_length=MAX_LABEL_VALUE)]
#: A subject's labels, as a request gives them (a bad one is a 422 naming ``labels.<key>``).
Labels = Annotated[dict[LabelKey, LabelValue], Field(
    max_length=MAX_LABELS, description=(
        f"free-form labels for pipelines, at most {MAX_LABELS}: keys match {LABEL_KEY_PATTERN}, values are strings "
        f"of up to {MAX_LABEL_VALUE} characters; lists filter on them with label=key:value"),
    examples=[{"mission": "x", "iteration": "7"}])]


def _no_labels(value: Any) -> Any:
    return {} if value is None else value


#: Labels as stored (NULL for a row made before labels existed: none).
StoredLabels = Annotated[dict[str, str], BeforeValidator(_no_labels)]


class CaseCreate(SeparationCase):
    """The body of ``POST /v1/cases``: a separation case, and optionally its labels (which are the
    stored case's, not part of the case: they do not change its content hash)."""

    labels: Labels = Field(default_factory=dict, exclude_if=lambda v: not v)

    def case_only(self) -> SeparationCase:
        return SeparationCase.model_validate(self.model_dump(exclude={"labels"}))


RunStatus = Literal["queued", "running", "succeeded", "failed", "cancelled"]
Method = Literal["nominal", "fosm", "montecarlo", "design"]


class _Out(BaseModel):
    model_config = ConfigDict(from_attributes=True)


class CaseSummary(_Out):
    id: str = Field(description="case id")
    name: str = Field(description="the case's name")
    parent_id: str | None = Field(description="the case this one is a new version of")
    content_hash: str = Field(description="SHA-256 of the case's canonical JSON")
    created_at: dt.datetime
    labels: StoredLabels = Field(default_factory=dict, description="the case's labels")


class CaseOut(CaseSummary):
    case: SeparationCase = Field(description="the stored case, with every default filled in")


class CasePage(BaseModel):
    items: list[CaseSummary]
    next_cursor: str | None = Field(description="pass as `cursor` for the next page; null on the last page")


class RunCreate(BaseModel):
    """A run request: a stored case by id or an inline case (stored as a new case), plus what to compute."""

    model_config = ConfigDict(extra="forbid")

    case_id: str | None = Field(None, description="id of a stored case")
    case: SeparationCase | None = Field(None, description="an inline case (stored, then run)")
    analysis: RunAnalysis = Field(default_factory=RunAnalysis, description="what to compute")
    # Left out of model_dump when not given, so the request hash of a request without them is
    # what earlier versions stored (a retried Idempotency-Key still matches after an upgrade).
    labels: Labels = Field(default_factory=dict, exclude_if=lambda v: not v)
    callback_url: str | None = Field(
        None, max_length=2000, exclude_if=lambda v: v is None, examples=["http://127.0.0.1:9000/hooks/sepengine"],
        description="POSTed once when the run ends (succeeded, failed or cancelled), signed with HMAC-SHA256 in "
        "X-Sepengine-Signature; http(s) to a host of the server's SEP_CALLBACK_ALLOWED_HOSTS (default loopback "
        "only), and only when the server has a SEP_WEBHOOK_SECRET (422 naming callback_url otherwise)")

    @model_validator(mode="after")
    def _one_case(self) -> RunCreate:
        if (self.case_id is None) == (self.case is None):
            raise ValueError("case_id: give exactly one of case_id and case")
        return self


class DesignCreate(BaseModel):
    """``POST /v1/designs``: the same run as ``POST /v1/runs`` with ``analysis.method = "design"``
    (the analysis's fields at the top level)."""

    model_config = ConfigDict(extra="forbid")

    case_id: str | None = Field(None, description="id of a stored case")
    case: SeparationCase | None = Field(None, description="an inline case (stored, then designed)")
    design: DesignSpec = Field(default_factory=DesignSpec, description="the design freedom, objective and verification")
    requirements: list[Requirement] = Field(default_factory=list, description="as analysis.requirements: the "
                                            "optimizer's constraints (nominal) and the verification's verdicts")
    samples: int = Field(10_000, ge=2, le=MAX_SAMPLES, json_schema_extra={"maximum": SERVICE_MAX_SAMPLES},
                         description="Monte Carlo samples of the verification")
    seed: int | None = Field(None, ge=0, le=2**63 - 1, description="Monte Carlo seed of the verification; chosen "
                             "and stored when omitted")
    sampling: Literal["random", "lhs"] = "random"
    labels: Labels = Field(default_factory=dict)
    callback_url: str | None = Field(None, max_length=2000, description="as for POST /v1/runs")

    @model_validator(mode="after")
    def _one_case(self) -> DesignCreate:
        if (self.case_id is None) == (self.case is None):
            raise ValueError("case_id: give exactly one of case_id and case")
        return self

    def run_request(self) -> RunCreate:
        analysis = {"method": "design", "design": self.design.model_dump(mode="json"), "samples": self.samples,
                    "seed": self.seed, "sampling": self.sampling, "history": False,
                    "requirements": [r.model_dump(mode="json") for r in self.requirements]}
        return RunCreate.model_validate({"case_id": self.case_id, "case": self.case, "analysis": analysis,
                                         "labels": self.labels, "callback_url": self.callback_url})


class RunError(BaseModel):
    code: str = Field(description="stable error code, e.g. engine_error, numerical_failure (the result says "
                      "how far it got), time_limit, invalid_case, method_unavailable, lease_expired")
    message: str = Field(description="what went wrong, for a human")


class RunSummary(_Out):
    id: str
    case_id: str
    method: Method
    status: RunStatus
    progress: float = Field(ge=0.0, le=1.0, description="fraction of the analysis done, 0..1")
    attempts: int = Field(description="how many times a worker claimed the run")
    cancel_requested: bool
    created_at: dt.datetime
    started_at: dt.datetime | None
    finished_at: dt.datetime | None
    max_body_rate_deg_s: float | None = Field(description="larger final body rate of the two bodies, deg/s")
    relative_velocity_m_s: float | None = Field(description="final relative velocity of the CGs, m/s")
    relative_distance_m: float | None = Field(description="final relative distance of the CGs, m")
    gap_m: float | None = Field(description="increase of the CG distance at spring release, m")
    labels: StoredLabels = Field(default_factory=dict, description="the run's labels")
    study_id: str | None = Field(None, description="the study this run is a point of (/v1/studies/{id}); null: none")
    point_index: int | None = Field(None, description="which point of its study (0-based); null: not a study's point")


class RunOut(RunSummary):
    analysis: RunAnalysis = Field(description="the analysis as run (a Monte Carlo seed is chosen when omitted)")
    error: RunError | None = Field(description="why the run failed (status failed)")
    callback_url: str | None = Field(None, description="the completion webhook's target (GET "
                                     "/v1/runs/{id}/webhook shows its deliveries); null: none")
    result: ReportDocument | None = Field(
        description="the engine's result (``sepengine.report``; by ``method``: metrics, final_state, release_state, "
        "statistics with their bands and flags, sensitivity, rejected samples, engine) without the time history, "
        "which is at /v1/runs/{id}/timeseries; units are in the key names")

    @computed_field(  # type: ignore[prop-decorator]
        description="a succeeded design run: the id of the case version it stored (GET /v1/cases/{id}; its "
        "parent_id is this run's case_id); null otherwise")
    @property
    def designed_case_id(self) -> str | None:
        r = self.result
        if isinstance(r, dict) and r.get("method") == "design" and isinstance(r.get("designed_case_id"), str):
            return r["designed_case_id"]
        return None


class WebhookAttempt(_Out):
    attempt: int = Field(description="1 for the first delivery, then one more per retry")
    attempted_at: dt.datetime
    status_code: int | None = Field(description="what the receiver answered (2xx: delivered); null: no answer")
    error: str | None = Field(description="why the delivery failed, when it did")
    duration_ms: float = Field(description="how long the attempt took, ms")


class WebhookStatus(BaseModel):
    """The completion webhook of one run: whether it is still to be delivered, and every attempt."""

    callback_url: str | None = Field(description="where it is POSTed; null: the run has no webhook")
    state: Literal["none", "waiting", "pending", "delivered", "failed"] = Field(description=(
        "none: no callback_url; waiting: the run has not ended; pending: being delivered or retried; "
        "delivered: a 2xx answer; failed: SEP_WEBHOOK_MAX_ATTEMPTS attempts failed"))
    attempts: list[WebhookAttempt]


class RunPage(BaseModel):
    items: list[RunSummary]
    next_cursor: str | None = Field(description="pass as `cursor` for the next page; null on the last page")


class CompareRun(BaseModel):
    id: str
    case_id: str
    method: Method
    status: RunStatus


class MetricComparison(BaseModel):
    path: str = Field(description="dotted path in the result, e.g. metrics.gap_m")
    values: list[float | None] = Field(description="the value in each run, in request order")
    abs_diff: list[float | None] = Field(description="value minus the first run's value")
    rel_diff: list[float | None] = Field(description="abs_diff divided by |first run's value| (null when it is 0)")


class ParameterDifference(BaseModel):
    path: str = Field(description="dotted path in the case, e.g. bodies.spent.mass_kg.nominal")
    values: list[Any] = Field(description="the parameter in each run's case, in request order (null: absent)")


class Comparison(BaseModel):
    runs: list[CompareRun]
    metrics: list[MetricComparison] = Field(description="every numeric leaf of the results, compared to the first run")
    case_differences: list[ParameterDifference] = Field(description="case parameters that differ between the runs")


class Health(BaseModel):
    status: Literal["ok"]


class Readiness(BaseModel):
    status: Literal["ready", "not ready"]
    checks: dict[str, str] = Field(description="each check's outcome: ok or why it failed")


# -- parameter studies (issue 16 items 2 and 5) ----------------------------------------------------
StudyStatus = Literal["queued", "running", "succeeded", "failed", "partial", "cancelled"]


class StudyIn(StudySpec):
    """A study as the service takes it: the engine's ``StudySpec`` with the service's analysis
    (``RunAnalysis``: the server's sample limit), so no schema advertises the engine's own bound."""

    analysis: RunAnalysis = Field(default_factory=RunAnalysis, description="what each point runs, with its "
                                  "requirements")


class StudyCreate(BaseModel):
    """A study request: a stored case by id or an inline case (stored as a new case), the study
    (design variables, design, analysis of each point with its requirements), labels and a
    completion webhook.  Each design point becomes a child case version and a queued run."""

    model_config = ConfigDict(extra="forbid")

    case_id: str | None = Field(None, description="id of a stored case")
    case: SeparationCase | None = Field(None, description="an inline case (stored, then studied)")
    study: StudyIn = Field(description="the study: variables, design, points, analysis (sepengine.study)")
    labels: Labels = Field(default_factory=dict, exclude_if=lambda v: not v)
    callback_url: str | None = Field(
        None, max_length=2000, exclude_if=lambda v: v is None, examples=["http://127.0.0.1:9000/hooks/sepengine"],
        description="POSTed once when the study's last point ends (event study.finished), signed as a run's "
        "webhook; the same rules as a run's callback_url")

    @model_validator(mode="after")
    def _one_case(self) -> StudyCreate:
        if (self.case_id is None) == (self.case is None):
            raise ValueError("case_id: give exactly one of case_id and case")
        return self


class StudyPoint(BaseModel):
    """One design point: its values and the run that analyses it."""

    index: int = Field(description="the point's index in the design (0-based)")
    values: dict[str, float] = Field(description="each design variable's value at this point, by path")
    run_id: str = Field(description="the point's run (/v1/runs/{id}): status, result, report, comparisons")
    case_id: str = Field(description="the point's case version (a child of the study's case)")
    status: RunStatus
    error: RunError | None = Field(None, description="why the point's run failed")
    verdict: Literal["met", "not met", "undecided"] | None = Field(
        None, description="all requirements at this point (null: no requirements, or the point did not succeed)")
    verdicts: list[str | None] = Field(default_factory=list,
                                       description="each requirement's verdict at this point, in order")


class StudySummary(_Out):
    id: str
    name: str
    case_id: str = Field(description="the case the study varies (each point's case is a child version of it)")
    status: StudyStatus = Field(description="queued, running, then succeeded (every point), failed (none), "
                                "partial (some) or cancelled")
    points: int = Field(description="number of design points")
    finished_points: int = Field(description="points whose run has ended")
    progress: float = Field(ge=0.0, le=1.0, description="finished_points / points")
    cancel_requested: bool
    created_at: dt.datetime
    finished_at: dt.datetime | None
    labels: StoredLabels = Field(default_factory=dict, description="the study's labels")


class StudyOut(StudySummary):
    study: StudyIn = Field(description="the study as run (its seed chosen when omitted)")
    counts: dict[str, int] = Field(description="the points' runs per status")
    callback_url: str | None = Field(None, description="the completion webhook's target; null: none")
    point_runs: list[StudyPoint] = Field(description="every point, in design order")


class StudyPage(BaseModel):
    items: list[StudySummary]
    next_cursor: str | None = Field(description="pass as `cursor` for the next page; null on the last page")


class StudyColumn(BaseModel):
    key: str = Field(description="the row key (sepengine.study.point_row)")
    header: str = Field(description="the column's heading, with its unit")
    unit: str


class StudyTable(BaseModel):
    """The study's table: one row per point (``sepengine.study.point_row``), its columns and the
    best point by the study's objective."""

    columns: list[StudyColumn]
    rows: list[dict[str, Any]]
    best: dict[str, Any] | None = Field(description="the best point (feasible first), or null")
    summary: dict[str, Any] = Field(description="points per status and per verdict")
