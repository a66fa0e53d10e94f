"""Design studies: a case analysed at the points of a design over a few of its parameters.

A study names 1..8 *design variables* (settable paths of the case: every dispersible scalar of
``batch.parameters(case, dispersed_only=False)``, plus per-spring stiffness, stroke, radius, curve
factor and azimuth as ``springs.<field>[j]``), a design (a full grid, a Latin hypercube or a
scrambled Sobol sequence, ``scipy.stats.qmc``) and the analysis run at each point (nominal, FOSM
eqs 21-22 or Monte Carlo, with its requirements, ``sepengine.requirements``).  At each point the
case's NOMINAL of every variable is set to the point's value and its tolerance is kept, so a FOSM
or Monte Carlo point disperses about the new nominal (``point_case``).  Each point's report becomes
one flat row (``point_row``); the rows make the study's table (``study_table``, ``table_csv``).

Pure: no I/O, no service.  ``run_study`` runs the points one after the other in this process (the
CLI's local mode); the service runs the same points as jobs of its queue and builds the same rows.
``docs/statistics.md`` ("Design studies") states the designs and what a row holds.
"""

from __future__ import annotations

import csv
import io
import itertools
import math
import re
import secrets
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator
from scipy.stats import norm, qmc

from . import batch, labels
from .case import MAX_SAMPLES, AnalysisSpec, Requirement, SeparationCase, validation_problems
from .fosm import BAND_NORM, TAIL_P, output_names
from .requirements import MET, NOT_MET, UNDECIDED, check_outputs, nominal_value

#: Most points one study may have (a grid counts the product of its levels).
MAX_STUDY_POINTS = 1024
#: Most design variables of one study.
MAX_STUDY_VARIABLES = 8
#: Most Monte Carlo samples of a whole study (points x analysis.samples): one study may not ask
#: for more integration than one maximal Monte Carlo run.
MAX_STUDY_SAMPLES = MAX_SAMPLES
#: Grid levels per variable when neither the variable's ``levels`` nor the study's ``levels`` say.
DEFAULT_GRID_LEVELS = 5

#: Per-spring values a study may set (as ``springs.<field>[j]``, an override of spring j).
SPRING_FIELDS = ("stiffness_n_per_m", "stroke_m", "radius_m", "force_curve_scale", "azimuth_deg")

#: The outputs a row carries when the study does not list its own (plus every requirement's
#: output and every critical pair's minimum clearance).
DEFAULT_OUTPUTS = ("body_rate_deg_s.ongoing", "body_rate_deg_s.spent", "relative_velocity_m_s",
                   "relative_distance_m", "gap_m")

_SPRING_PATH = re.compile(r"^springs\.(?P<field>[a-z_]+)\[(?P<j>\d+)\]$")


class StudyError(ValueError):
    """A study the case cannot take: ``field`` names the study's field (``variables.1.path``)."""

    def __init__(self, field: str, reason: str) -> None:
        super().__init__(f"{field}: {reason}")
        self.field = field
        self.reason = reason


class PointError(ValueError):
    """A design point that makes an impossible case (a body no physics admits, a negative
    stiffness, ...): that point's failure, recorded in its row; the study goes on.
    ``problems`` are the case's ``{field, reason}`` (``case.validation_problems``)."""

    def __init__(self, index: int | None, problems: list[dict[str, str]]) -> None:
        text = "; ".join(f"{p['field']}: {p['reason']}" for p in problems)
        super().__init__(f"point {index}: {text}" if index is not None else text)
        self.index = index
        self.problems = problems


# ----------------------------------------------------------------------------- the schema


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class DesignVariable(_Model):
    """One design variable: a settable path of the case and the range the design covers, in the
    path's own unit (degrees for ``_deg``, as the case writes it)."""

    path: str = Field(min_length=1, max_length=200, description="a settable path of the case, e.g. "
                      "bodies.ongoing.cg_y_m, springs.stiffness_n_per_m, springs.stiffness_n_per_m[3], "
                      "springs.azimuth_deg[2]")
    lower: float | None = Field(None, description="lowest value (the path's unit)")
    upper: float | None = Field(None, description="highest value (the path's unit)")
    levels: list[float] | None = Field(None, min_length=1, max_length=MAX_STUDY_POINTS,
                                       description="grid design only: the explicit values of this variable "
                                       "(instead of levels evenly spaced from lower to upper)")

    @model_validator(mode="after")
    def _range(self) -> DesignVariable:
        if self.levels is not None:
            if len(set(self.levels)) != len(self.levels):
                raise ValueError("levels: the explicit levels must be distinct")
            if (self.lower is not None and min(self.levels) < self.lower) or \
                    (self.upper is not None and max(self.levels) > self.upper):
                raise ValueError(f"levels: an explicit level lies outside [{self.lower}, {self.upper}]")
            return self
        if self.lower is None:
            raise ValueError("lower: give lower and upper (or explicit levels for a grid)")
        if self.upper is None:
            raise ValueError("upper: give lower and upper (or explicit levels for a grid)")
        if not self.lower < self.upper:
            raise ValueError(f"upper: must be above lower ({self.upper} <= {self.lower})")
        return self

    def span(self) -> tuple[float, float]:
        """(lowest, highest) value this variable takes."""
        if self.levels is not None:
            return (min(self.levels) if self.lower is None else self.lower,
                    max(self.levels) if self.upper is None else self.upper)
        assert self.lower is not None and self.upper is not None
        return self.lower, self.upper


class Objective(_Model):
    """What "best point" means.  ``margin``: the largest margin of requirement ``requirement``
    (``point_row``'s ``requirements.<i>.margin``, output units); ``output``: the smallest
    (``sense="min"``) or largest value of ``output``'s ``statistic`` column."""

    kind: Literal["margin", "output"] = "output"
    requirement: int = Field(0, ge=0, description="margin: the requirement's index in analysis.requirements")
    output: str = Field("body_rate_deg_s.ongoing", description="output: the output (its row columns)")
    statistic: Literal["nominal", "mean", "std", "lower", "upper"] | None = Field(
        None, description="output: which column (default nominal for a nominal study, else upper: the FOSM band's "
        "or the Monte Carlo 99.865 % point)")
    sense: Literal["min", "max"] = "min"


class StudySpec(_Model):
    """A design study (docs/statistics.md, "Design studies")."""

    name: str = Field("study", min_length=1, max_length=200)
    description: str = Field("", max_length=10000)
    variables: list[DesignVariable] = Field(min_length=1, max_length=MAX_STUDY_VARIABLES)
    design: Literal["grid", "lhs", "sobol"] = Field(description="grid: every combination of the levels; lhs: a "
                                                    "Latin hypercube of `points`; sobol: the first `points` (a power "
                                                    "of two) of a scrambled Sobol sequence")
    points: int | None = Field(None, ge=1, le=MAX_STUDY_POINTS, description="lhs and sobol: the number of points "
                               "(sobol: a power of two, the sizes at which its balance properties hold)")
    levels: int | list[int] | None = Field(None, description="grid: levels per variable, one count for all or one "
                                           f"per variable (default {DEFAULT_GRID_LEVELS}; a variable's explicit "
                                           "levels win)")
    seed: int | None = Field(None, ge=0, le=2**63 - 1, description="seed of the lhs/sobol scrambling and of the "
                             "points' Monte Carlo (when analysis.seed is omitted); chosen and stored when omitted")
    analysis: AnalysisSpec = Field(default_factory=AnalysisSpec, description="what each point runs, with its "
                                   "requirements")
    outputs: list[str] | None = Field(None, max_length=64, description="outputs the table carries (default: "
                                      "tip-off rates, v_R, d_R, gap, each critical pair's minimum clearance and "
                                      "every requirement's output)")
    objective: Objective | None = Field(None, description="what the best point maximises or minimises (default: "
                                        "the first requirement's margin; without requirements the smallest "
                                        "ongoing body rate)")

    @field_validator("levels")
    @classmethod
    def _levels(cls, v: int | list[int] | None) -> int | list[int] | None:
        for n in [v] if isinstance(v, int) else (v or []):
            if not 2 <= n <= MAX_STUDY_POINTS:
                raise ValueError(f"a grid needs 2 to {MAX_STUDY_POINTS} levels per variable, got {n}")
        return v

    @model_validator(mode="after")
    def _consistent(self) -> StudySpec:
        paths = [v.path for v in self.variables]
        for i, p in enumerate(paths):
            if p in paths[:i]:
                raise ValueError(f"variables: {p!r} is variable {paths.index(p)} and variable {i}; each path once")
        if self.design == "grid":
            if self.points is not None:
                raise ValueError("points: a grid has the product of its levels as points; give levels, not points")
            if isinstance(self.levels, list) and len(self.levels) != len(self.variables):
                raise ValueError(f"levels: {len(self.levels)} level counts for {len(self.variables)} variables")
        else:
            if self.points is None:
                raise ValueError(f"points: a {self.design} design needs its number of points")
            if self.levels is not None:
                raise ValueError(f"levels: levels are for a grid; a {self.design} design takes points")
            for v in self.variables:
                if v.levels is not None or v.lower is None or v.upper is None:
                    raise ValueError(f"variables: {v.path}: a {self.design} design needs lower and upper, not levels")
            if self.design == "sobol" and self.points & (self.points - 1):
                lo = 1 << (self.points.bit_length() - 1)
                raise ValueError(f"points: a Sobol design needs a power of two (its balance holds at 2^m points); "
                                 f"{self.points} is not: use {lo} or {2 * lo}, or an lhs design")
        n = self.size
        if n > MAX_STUDY_POINTS:
            raise ValueError(f"levels: the grid has {n} points (limit {MAX_STUDY_POINTS})")
        if self.analysis.method == "montecarlo" and n * self.analysis.samples > MAX_STUDY_SAMPLES:
            raise ValueError(f"analysis: {n} points x {self.analysis.samples} samples exceed the study's "
                             f"{MAX_STUDY_SAMPLES} samples")
        if self.objective is not None and self.objective.kind == "margin" \
                and self.objective.requirement >= len(self.analysis.requirements):
            raise ValueError(f"objective: requirement {self.objective.requirement} does not exist "
                             f"({len(self.analysis.requirements)} requirements)")
        if self.seed is None:
            # chosen once and kept: the study (and each point's Monte Carlo) can be repeated
            self.seed = secrets.randbits(63)
        if self.analysis.method == "montecarlo" and self.analysis.seed is None:
            # every point draws the same samples (common random numbers): differences between
            # points are the design's, not the sampling's
            self.analysis = self.analysis.model_copy(update={"seed": int(self.seed) ^ 0x5EED})
        return self

    def grid_levels(self) -> list[list[float]]:
        """The levels of each variable of a grid design."""
        counts = self.levels if isinstance(self.levels, list) else [self.levels or DEFAULT_GRID_LEVELS] * len(self.variables)
        out = []
        for v, n in zip(self.variables, counts):
            if v.levels is not None:
                out.append(sorted(float(x) for x in v.levels))
            else:
                assert v.lower is not None and v.upper is not None
                out.append([float(x) for x in np.linspace(v.lower, v.upper, n)])
        return out

    @property
    def size(self) -> int:
        """The number of design points."""
        if self.design != "grid":
            assert self.points is not None
            return self.points
        return math.prod(len(lv) for lv in self.grid_levels())

    @property
    def paths(self) -> list[str]:
        return [v.path for v in self.variables]

    def objective_or_default(self) -> Objective:
        if self.objective is not None:
            return self.objective
        if self.analysis.requirements:
            return Objective(kind="margin", requirement=0)
        return Objective(kind="output", output="body_rate_deg_s.ongoing", sense="min")


# ----------------------------------------------------------------------------- the design


def design_points(spec: StudySpec) -> np.ndarray:
    """The (n, k) design points in the variables' units, row i = point i, column j = variable j.

    grid: every combination of the levels, the first variable varying slowest (itertools.product);
    lhs: ``qmc.LatinHypercube`` (one point in each of the n strata of every variable); sobol:
    ``qmc.Sobol`` scrambled, its first n = 2^m points (every variable's n strata hold one point
    each, and so do the 2^m boxes of the elementary intervals).  lhs and sobol are the same for
    the same seed: the scrambling is drawn from ``spec.seed``."""
    k = len(spec.variables)
    if spec.design == "grid":
        return np.array(list(itertools.product(*spec.grid_levels())), dtype=float).reshape(-1, k)
    assert spec.points is not None and spec.seed is not None
    rng = np.random.default_rng(int(spec.seed))
    if spec.design == "lhs":
        unit = qmc.LatinHypercube(d=k, rng=rng).random(spec.points)
    else:
        unit = qmc.Sobol(d=k, scramble=True, rng=rng).random_base2(int(spec.points).bit_length() - 1)
    lo = np.array([v.span()[0] for v in spec.variables])
    hi = np.array([v.span()[1] for v in spec.variables])
    return np.asarray(qmc.scale(unit, lo, hi), dtype=float)


# ----------------------------------------------------------------------------- paths


@dataclass(frozen=True)
class Settable:
    """A path a study may set: its current nominal and unit (the case's units)."""

    path: str
    nominal: float
    unit: str


def settable_paths(case: SeparationCase) -> dict[str, Settable]:
    """Every path ``point_case`` can set, in a fixed order: the dispersible scalars of
    ``batch.parameters(case, dispersed_only=False)`` and, per enabled spring j, its own
    ``springs.<field>[j]`` for each per-spring value the case's springs have (stiffness for linear
    springs, curve factor for tabulated ones, stroke, radius and azimuth always)."""
    out = {p.path: Settable(p.path, p.nominal, p.unit) for p in batch.parameters(case, dispersed_only=False)}
    sp = case.springs
    for j in range(sp.count):
        if not sp.spring_enabled(j):
            continue
        for name in SPRING_FIELDS:
            if name == "stiffness_n_per_m" and sp.stiffness_n_per_m is None:
                continue
            if name == "force_curve_scale" and sp.force_curve is None:
                continue
            path = f"springs.{name}[{j}]"
            if path in out:
                continue
            value = sp.azimuth_deg(j) if name == "azimuth_deg" else sp.spring_value(j, name)
            out[path] = Settable(path, float(value), labels.label(name).unit)
    return out


def variable_unit(case: SeparationCase | None, path: str) -> str:
    """The unit of a variable path (from its field name's suffix when no case is given)."""
    if case is not None:
        s = settable_paths(case).get(path)
        if s is not None:
            return s.unit
    return labels.label(path.rsplit(".", 1)[-1].split("[")[0]).unit


def check_study(case: SeparationCase, spec: StudySpec) -> None:
    """Refuse a study the case cannot take, naming the field (``StudyError``): a variable path the
    case does not have, a requirement or table output the case does not produce, an objective on
    an output it does not produce."""
    have = settable_paths(case)
    for i, v in enumerate(spec.variables):
        if v.path not in have:
            m = _SPRING_PATH.match(v.path)
            if m and m["field"] in SPRING_FIELDS and int(m["j"]) >= case.springs.count:
                hint = f"the case has {case.springs.count} springs (0 to {case.springs.count - 1})"
            elif m and m["field"] in SPRING_FIELDS:
                hint = f"spring {m['j']} is disabled, or these springs have no {m['field']}"
            else:
                hint = ("settable paths are bodies.<ongoing|spent>.<field>, mission.<field>, springs.<field> and "
                        "springs.<field>[j]; e.g. " + ", ".join(list(have)[:3]))
            raise StudyError(f"variables.{i}.path", f"the case has no settable {v.path!r}: {hint}")
    names = output_names(case)
    for i, reason in check_outputs(names, spec.analysis.requirements):
        raise StudyError(f"analysis.requirements.{i}.output", reason)
    for i, out in enumerate(spec.outputs or ()):
        if out not in names:
            raise StudyError(f"outputs.{i}", f"no output {out!r} for this case")
    obj = spec.objective
    if obj is not None and obj.kind == "output" and obj.output not in names:
        raise StudyError("objective.output", f"no output {obj.output!r} for this case")


def _set_nominal(doc: dict[str, Any], keys: Sequence[str], value: float) -> None:
    node: Any = doc
    for k in keys[:-1]:
        node = node[k]
    q = node[keys[-1]]
    if isinstance(q, dict):
        q["nominal"] = value  # tolerance, its kind and distribution kept
    else:
        node[keys[-1]] = value


def _set_spring(doc: dict[str, Any], j: int, name: str, value: float) -> None:
    overrides = doc["springs"].setdefault("overrides", [])
    for o in overrides:
        if o["index"] == j:
            o[name] = value
            return
    overrides.append({"index": j, name: value})


def point_case(case: SeparationCase, spec: StudySpec, values: Sequence[float], index: int | None = None) -> SeparationCase:
    """A copy of ``case`` with each variable's nominal set to its value in ``values`` (case units).

    Tolerances are kept as given (a percent tolerance stays a percent of the new nominal), so a
    FOSM or Monte Carlo point disperses about the point.  ``springs.<field>`` sets the spring
    system's common value (a spring with its own override keeps it); ``springs.<field>[j]`` is
    written as spring j's override (with shared spring tolerances the common draw still scales
    it; with independent ones its spread scales with its nominal, ``batch.parameters``).  The copy
    is validated again: an impossible case raises ``PointError`` (that point's failure)."""
    if len(values) != len(spec.variables):
        raise ValueError(f"{len(values)} values for {len(spec.variables)} variables")
    doc = case.model_dump(mode="python")
    for v, x in zip(spec.variables, values):
        x = float(x)
        m = _SPRING_PATH.match(v.path)
        parts = v.path.split(".")
        if m:
            _set_spring(doc, int(m["j"]), m["field"], x)
        elif parts[0] == "bodies" and len(parts) == 3:
            _set_nominal(doc, ["bodies", parts[1], parts[2]], x)
        elif parts[0] in ("mission", "springs") and len(parts) == 2:
            _set_nominal(doc, parts, x)
        else:
            raise StudyError("variables", f"the case has no settable {v.path!r}")
    doc["name"] = f"{case.name} [{spec.name} point {index}]" if index is not None else case.name
    doc["name"] = doc["name"][:200]
    try:
        return SeparationCase.model_validate(doc)
    except ValidationError as exc:
        raise PointError(index, validation_problems(exc)) from exc


# ----------------------------------------------------------------------------- rows


def table_outputs(spec: StudySpec, report: dict[str, Any] | None = None) -> list[str]:
    """The outputs of the table: ``spec.outputs``, else the defaults, each requirement's output
    and (from a report) each critical pair's minimum clearance; each once, in that order."""
    out = list(spec.outputs) if spec.outputs is not None else list(DEFAULT_OUTPUTS)
    if spec.outputs is None and report is not None:
        nom = report.get("nominal") or {}
        pairs = ((report.get("metrics") or {}).get("critical_points") or {})
        out += [k for k in nom if k.startswith("clearance.") and k.endswith(".min_m")]
        out += [f"clearance.{p}.min_m" for p in pairs]
    out += [r.output for r in spec.analysis.requirements]
    return list(dict.fromkeys(out))


def _num(x: Any) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _default_p(p: float) -> bool:
    return abs(p - (1.0 - TAIL_P)) < 1e-9


def _histogram_quantile(h: dict[str, Any] | None, p: float) -> float | None:
    """The p-quantile of a Monte Carlo histogram, linear within its bin (None outside its edges)."""
    if not h:
        return None
    edges = np.asarray(h["edges"], dtype=float)
    counts = np.asarray(h["counts"], dtype=float)
    under, over = float(h.get("underflow") or 0), float(h.get("overflow") or 0)
    n = under + counts.sum() + over
    if n <= 0:
        return None
    target = p * n
    cum = under + np.concatenate([[0.0], np.cumsum(counts)])
    if target <= cum[0] or target > cum[-1]:
        return None  # in the under/overflow: beyond what the histogram resolves
    i = int(np.searchsorted(cum, target) - 1)
    i = min(max(i, 0), len(counts) - 1)
    frac = (target - cum[i]) / counts[i] if counts[i] else 0.0
    return float(edges[i] + frac * (edges[i + 1] - edges[i]))


def requirement_value(report: dict[str, Any], r: Requirement) -> tuple[float | None, float | None, float | None]:
    """(value at the lower bound's side, value at the upper bound's side, margin) of requirement
    ``r`` in ``report``: the output's value the requirement's probability asks for on each bounded
    side, and the smaller distance from it to its bound (output units; negative: violated).

    nominal: the nominal value on both sides.  FOSM: mean -+ Phi^-1(P) std (eqs 21-22), a norm's
    band edge (the 0.135 %/99.865 % point of the norm of its components' Gaussian) when P is the
    default.  Monte Carlo: the (1 - P)- and P-quantiles: the exact tails' lower/upper for the
    default P, else read off the histogram (None where its edges do not reach)."""
    method = report.get("method")
    lo_v = hi_v = None
    if method == "nominal":
        lo_v = hi_v = _num(nominal_value(report, r.output))
    else:
        row = (report.get("statistics") or {}).get(r.output) or {}
        if method == "fosm":
            mean, std = _num(row.get("mean")), _num(row.get("std"))
            if row.get("band_method") == BAND_NORM and _default_p(r.probability):
                lo_v, hi_v = _num(row.get("lower")), _num(row.get("upper"))
            elif mean is not None and std is not None:
                z = float(norm.isf(1.0 - r.probability))
                lo_v, hi_v = mean - z * std, mean + z * std
        else:
            if _default_p(r.probability):
                lo_v, hi_v = _num(row.get("lower")), _num(row.get("upper"))
            else:
                h = (report.get("histograms") or {}).get(r.output)
                lo_v, hi_v = _histogram_quantile(h, 1.0 - r.probability), _histogram_quantile(h, r.probability)
    margins = []
    if r.min is not None:
        margins.append(None if lo_v is None else lo_v - r.min)
    if r.max is not None:
        margins.append(None if hi_v is None else r.max - hi_v)
    margin = None if any(m is None for m in margins) else min(m for m in margins if m is not None)
    return (lo_v if r.min is not None else None), (hi_v if r.max is not None else None), margin


def overall_verdict(verdicts: Sequence[str | None]) -> str | None:
    """All met: met; any not met: not met; else undecided (None without requirements)."""
    if not verdicts:
        return None
    if any(v == NOT_MET for v in verdicts):
        return NOT_MET
    if all(v == MET for v in verdicts):
        return MET
    return UNDECIDED


def output_columns(method: str) -> tuple[str, ...]:
    """The statistics a row carries per output: the nominal, and for FOSM / Monte Carlo the mean,
    std and band (FOSM: E -+ 3 sigma or a norm's band; Monte Carlo: the 0.135 %/99.865 % points)."""
    return ("nominal",) if method == "nominal" else ("nominal", "mean", "std", "lower", "upper")


def point_row(spec: StudySpec, index: int, values: Sequence[float], report: dict[str, Any] | None,
              status: str, reason: str | None = None) -> dict[str, Any]:
    """One flat row of the study's table.  Keys (``study_table`` gives each its header):

    ``point``, ``status`` (ok, a numerical failure of the report, invalid, failed, cancelled, ...),
    ``reason``; each variable's value under its path; per output ``<output>.<statistic>``
    (``output_columns``); per requirement i ``requirements.<i>.verdict``, ``.value`` (the output at
    the requirement's probability, ``requirement_value``; a two-sided requirement: the governing
    side's), ``.margin``, ``.beta`` (FOSM reliability index) and ``.violation_upper`` (Monte Carlo:
    the Clopper-Pearson upper bound of the violation probability); ``verdict`` (all of them).
    Cells with no value (a failed point) are None."""
    row: dict[str, Any] = {"point": int(index), "status": status,
                           "reason": reason if reason is not None else (report or {}).get("reason")}
    for var, x in zip(spec.variables, values):
        row[var.path] = float(x)
    method = spec.analysis.method
    rep = report or {}
    ok = report is not None and rep.get("status", "ok") == "ok"
    stats = rep.get("statistics") or {}
    for out in table_outputs(spec, report):
        srow = stats.get(out) or {}
        for col in output_columns(method):
            if not ok:
                row[f"{out}.{col}"] = None
            elif col == "nominal":
                row[f"{out}.{col}"] = _num(nominal_value(rep, out))
            else:
                row[f"{out}.{col}"] = _num(srow.get(col))
    verdicts = rep.get("requirements") or []
    overall = []
    for i, r in enumerate(spec.analysis.requirements):
        v: dict[str, Any] = (verdicts[i] if ok and i < len(verdicts) else None) or {}
        lo_v, hi_v, margin = requirement_value(rep, r) if ok else (None, None, None)
        value: float | None
        if lo_v is not None and hi_v is not None and r.min is not None and r.max is not None:
            value = lo_v if lo_v - r.min < r.max - hi_v else hi_v
        else:
            value = lo_v if r.min is not None and r.max is None else hi_v
        fosm = v.get("fosm") or {}
        mc = v.get("montecarlo") or {}
        interval = mc.get("interval")
        row[f"requirements.{i}.verdict"] = v.get("verdict")
        row[f"requirements.{i}.value"] = value
        row[f"requirements.{i}.margin"] = margin
        row[f"requirements.{i}.beta"] = _num(fosm.get("beta")) if fosm else None
        row[f"requirements.{i}.violation_upper"] = _num(interval[1]) if interval else None
        overall.append(row[f"requirements.{i}.verdict"])
    row["verdict"] = overall_verdict(overall) if ok else None
    return row


# ----------------------------------------------------------------------------- the table


@dataclass(frozen=True)
class Column:
    """One column of the study's table: its row key, the header people read (with the unit) and
    its values."""

    key: str
    header: str
    unit: str
    values: list[Any]


_STAT_WORDS = {"nominal": "nominal", "mean": "mean", "std": "std", "lower": "band lower", "upper": "band upper"}


def _header(spec: StudySpec, key: str, units: dict[str, str]) -> tuple[str, str]:
    if key in ("point", "status", "reason", "verdict"):
        return ({"point": "point", "status": "status", "reason": "reason",
                 "verdict": "verdict (all requirements)"}[key], "")
    if key in units:
        u = units[key]
        return (f"{key} ({u})" if u else key), u
    if key.startswith("requirements."):
        _, i, what = key.split(".", 2)
        r = spec.analysis.requirements[int(i)]
        u = labels.label(r.output).unit
        p = f"P = {r.probability:.6g}"
        text = {"verdict": f"{r.label}: verdict", "value": f"{r.label}: value at {p}",
                "margin": f"{r.label}: margin at {p}", "beta": f"{r.label}: FOSM beta",
                "violation_upper": f"{r.label}: Monte Carlo upper bound of P(violation) at "
                                   f"{100 * r.confidence:g} % confidence"}[what]
        unit = u if what in ("value", "margin") else ""
        return (f"{text} ({unit})" if unit else text), unit
    out, _, stat = key.rpartition(".")
    lab = labels.label(out)
    what = _STAT_WORDS.get(stat, stat)
    if spec.analysis.method == "montecarlo" and stat in ("lower", "upper"):
        what = "0.135 % point" if stat == "lower" else "99.865 % point"
    elif spec.analysis.method == "fosm" and stat in ("lower", "upper"):
        what = f"FOSM band {stat}"
    elif stat in ("mean", "std"):
        what = f"{'FOSM' if spec.analysis.method == 'fosm' else 'Monte Carlo'} {stat}"
    return f"{lab.name}, {what} ({lab.unit})" if lab.unit else f"{lab.name}, {what}", lab.unit


def study_table(spec: StudySpec, rows: Sequence[dict[str, Any]], case: SeparationCase | None = None) -> list[Column]:
    """The rows as columns, in row-key order (the union of every row's keys: a failed first point
    still gives the later points' output columns), each with its header and unit."""
    seen: dict[str, None] = dict.fromkeys(["point", "status", "reason", *spec.paths])
    for r in rows:
        seen.update(dict.fromkeys(r))

    def rank(key: str) -> int:  # head, variables, outputs, requirements, overall verdict
        return (0 if key in ("point", "status", "reason") else 1 if key in spec.paths else
                3 if key.startswith("requirements.") else 4 if key == "verdict" else 2)

    keys = sorted(seen, key=rank)  # stable: first-seen order within each group
    units = {p: variable_unit(case, p) for p in spec.paths}
    cols = []
    for k in keys:
        header, unit = _header(spec, k, units)
        cols.append(Column(k, header, unit, [r.get(k) for r in rows]))
    return cols


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)
    return str(v)


def table_csv(spec: StudySpec, rows: Sequence[dict[str, Any]], case: SeparationCase | None = None) -> str:
    """The table as CSV text: headers ``name (unit) [key]`` (the key kept so a pipeline finds its
    column, as in ``labels.csv_header``), one line per point, empty cells for no value."""
    cols = study_table(spec, rows, case)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([f"{c.header} [{c.key}]" for c in cols])
    for i in range(len(rows)):
        w.writerow([_cell(c.values[i]) for c in cols])
    return buf.getvalue()


# ----------------------------------------------------------------------------- best point and run


def objective_key(spec: StudySpec) -> tuple[str, str]:
    """(row key, sense) of the study's objective."""
    obj = spec.objective_or_default()
    if obj.kind == "margin":
        return f"requirements.{obj.requirement}.margin", "max"
    stat = obj.statistic or ("nominal" if spec.analysis.method == "nominal" else "upper")
    return f"{obj.output}.{stat}", obj.sense


def best_point(spec: StudySpec, rows: Sequence[dict[str, Any]]) -> dict[str, Any] | None:
    """The best row by the objective among the points that ran (feasible points first: a point
    meeting every requirement beats one that does not), or None."""
    key, sense = objective_key(spec)
    rank = {MET: 0, UNDECIDED: 1, NOT_MET: 2, None: 1}
    cand = [r for r in rows if r.get("status") == "ok" and r.get(key) is not None]
    if not cand:
        return None
    sign = 1.0 if sense == "min" else -1.0
    best = min(cand, key=lambda r: (rank.get(r.get("verdict"), 1), sign * float(r[key]), r["point"]))
    return {"point": best["point"], "objective": key, "sense": sense, "value": best[key],
            "values": {p: best[p] for p in spec.paths}, "verdict": best.get("verdict")}


def summarize(spec: StudySpec, rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Counts by status and by verdict, and the best point."""
    status: dict[str, int] = {}
    verdict: dict[str, int] = {}
    for r in rows:
        status[r["status"]] = status.get(r["status"], 0) + 1
        if r.get("verdict") is not None:
            verdict[r["verdict"]] = verdict.get(r["verdict"], 0) + 1
    return {"points": spec.size, "done": len(rows), "status": status, "verdicts": verdict,
            "best": best_point(spec, rows)}


@dataclass
class StudyResult:
    """A study run locally: the resolved spec (its seed), the design points, a row per point
    (``point_row``), the summary (``summarize``) and, if kept, each point's report."""

    spec: StudySpec
    points: np.ndarray
    rows: list[dict[str, Any]]
    summary: dict[str, Any]
    reports: list[dict[str, Any] | None] = field(default_factory=list)
    cancelled: bool = False

    def to_json(self) -> dict[str, Any]:
        return {"study": self.spec.model_dump(mode="json"), "points": self.points.tolist(), "rows": self.rows,
                "summary": self.summary, "cancelled": self.cancelled}


def run_point(case: SeparationCase, spec: StudySpec, index: int, values: Sequence[float],
              should_cancel: Callable[[], bool] | None = None,
              progress: Callable[[float], None] | None = None) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """(row, report) of one design point: its case, its analysis (``analysis.run_analysis``), its
    row.  An impossible case is status ``invalid``, an exception of the analysis ``failed``; a
    numerical failure keeps the report's own status."""
    from .analysis import Cancelled, run_analysis

    spec_a = spec.analysis.model_copy(update={"history": False})
    try:
        pc = point_case(case, spec, values, index)
    except PointError as exc:
        return point_row(spec, index, values, None, "invalid", str(exc)), None
    try:
        report = run_analysis(pc, spec_a, progress=progress, should_cancel=should_cancel)
    except Cancelled:
        return point_row(spec, index, values, None, "cancelled", "cancelled"), None
    except Exception as exc:  # noqa: BLE001 - one point's failure is its row, never the study's end
        return point_row(spec, index, values, None, "failed", f"{type(exc).__name__}: {exc}"), None
    report.pop("timeseries", None)
    return point_row(spec, index, values, report, str(report.get("status", "ok"))), report


def run_study(case: SeparationCase, spec: StudySpec, *, progress: Callable[[float], None] | None = None,
              should_cancel: Callable[[], bool] | None = None, keep_reports: bool = False) -> StudyResult:
    """Every point of the study analysed in turn in this process (the CLI's local mode).
    ``progress`` gets the fraction of points done; ``should_cancel`` is asked between points (and
    inside a Monte Carlo point): the points not run are rows of status ``cancelled``."""
    check_study(case, spec)
    pts = design_points(spec)
    rows: list[dict[str, Any]] = []
    reports: list[dict[str, Any] | None] = []
    cancelled = False
    for i, x in enumerate(pts):
        if cancelled or (should_cancel is not None and should_cancel()):
            cancelled = True
            rows.append(point_row(spec, i, x, None, "cancelled", "cancelled"))
            continue
        within = None if progress is None else (lambda f, i=i: progress((i + f) / len(pts)))
        row, report = run_point(case, spec, i, x, should_cancel, within)
        cancelled = row["status"] == "cancelled"
        rows.append(row)
        if keep_reports:
            reports.append(report)
        if progress is not None:
            progress((i + 1) / len(pts))
    return StudyResult(spec, pts, rows, summarize(spec, rows), reports, cancelled)
