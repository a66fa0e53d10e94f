"""Service layer of the human-facing side (issue 6): plots, the /ui pages and the HTML report.

It only *reads*, through the existing ``RunService``/``CaseService`` (so the same rules - what a
404 or a 409 is, what a comparison is - hold for the JSON API and for people), and turns their
answers into figures and table rows.  The drawing itself is ``sepengine.plots`` (no app imports).

Plots are rendered on demand and cached in-process by (run ids, plot name, format): a succeeded
run's result and time history never change, so a cached figure never goes stale, and only
succeeded runs have plots.  The cache is per process (each uvicorn worker keeps its own), bounded
by entries and bytes; nothing is written to the database, so the models stay untouched.
"""

from __future__ import annotations

import base64
import csv
import io
import threading
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

from fastapi import Request
from matplotlib.figure import Figure

from sepengine import batch, dispersion, labels, plots, scene, statistics
from sepengine.case import SeparationCase

from .compare import finite_number as _number
from .compare import flatten
from .problems import FieldError, InvalidRequest, NotFound
from .schemas import CaseOut, Comparison, RunOut, StudyColumn, StudyOut, StudyTable
from .services import MAX_COMPARE, CaseService, RunService

Format = Literal["png", "svg"]

#: Plot-name prefixes of statistical runs: ``sensitivity.<output>`` (FOSM and Monte Carlo, whose
#: result carries the FOSM sensitivity too) and ``histogram.<output>`` (Monte Carlo only).
SENSITIVITY, HISTOGRAM = "sensitivity.", "histogram."
CLEARANCE_HISTOGRAM = "clearance_histogram"


class PlotRenderer(Protocol):
    """Who draws a plot that is not cached: ``app.exports.ExportPool`` (off the API process) for
    the routes.  It gets ids only and reads the run itself; the caller's right to see the runs
    and the plot's name were checked before it is asked."""

    def run_plot(self, run_id: str, name: str, fmt: Format) -> bytes: ...

    def compare_plot(self, run_ids: Sequence[str], name: str, fmt: Format) -> bytes: ...

    def run_scene(self, run_id: str) -> bytes: ...


class PlotCache:
    """A thread-safe LRU of rendered plot bytes.  Bounded in entries and in bytes because an SVG of
    a long history can be a few MB; the oldest entries are dropped first."""

    def __init__(self, max_entries: int = 256, max_bytes: int = 64 * 1024 * 1024) -> None:
        self.max_entries, self.max_bytes = max_entries, max_bytes
        self._data: OrderedDict[tuple[Any, ...], bytes] = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()
        self.hits = self.misses = 0

    def get_or_render(self, key: tuple[Any, ...], render: Callable[[], bytes]) -> bytes:
        with self._lock:
            if key in self._data:
                self._data.move_to_end(key)
                self.hits += 1
                return self._data[key]
            self.misses += 1
        # Render outside the lock: two threads may render the same plot once each, which is
        # cheaper than serialising every render in the process behind one lock.
        data = render()
        with self._lock:
            if key not in self._data:
                self._data[key] = data
                self._bytes += len(data)
            while self._data and (len(self._data) > self.max_entries or self._bytes > self.max_bytes):
                _, old = self._data.popitem(last=False)
                self._bytes -= len(old)
        return data

    def __len__(self) -> int:
        return len(self._data)


def run_label(run: RunOut) -> str:
    """How a run is named in titles and legends: its short id and method."""
    return f"{run.id[:8]} ({run.method})"


def _render(fig: Figure, fmt: Format) -> bytes:
    if fmt not in ("png", "svg"):
        raise NotFound(f"no plot format {fmt!r}: png or svg")
    return plots.render(fig, fmt)


# -- view models -----------------------------------------------------------------------------------
@dataclass
class StatRow:
    output: str
    nominal: float | None
    mean: float | None
    std: float | None
    lower: float | None
    upper: float | None
    fosm_lower: float | None = None  # Monte Carlo runs: the FOSM band beside the MC one
    fosm_upper: float | None = None
    flag: bool | None = None  # statistics.compare's flag: the FOSM band end is materially off
    band_method: str | None = None  # how the row's band was computed (FOSM rows)
    fosm_reliable: bool | None = None  # the FOSM row's own verdict (``fosm.reliability``)
    fosm_caveat: str | None = None

    @property
    def band_label(self) -> str:
        return {"norm_of_gaussian_components": "norm of Gaussian components",
                "mean_pm_3sigma": "E \u00b1 3\u03c3"}.get(self.band_method or "", "")


@dataclass
class Verdict:
    name: str  # the query parameter that set the limit
    quantity: str  # what was compared, for a person
    limit: float
    value: float | None
    passed: bool | None  # None: the run has no such value (e.g. no critical pairs)
    caveat: str | None = None  # the FOSM band the value came from is flagged unreliable

    @property
    def word(self) -> str:
        return "N/A" if self.passed is None else ("PASS" if self.passed else "FAIL")


@dataclass
class Limits:
    """Design limits for the report's verdicts (query parameters of /v1/runs/{id}/report)."""

    max_body_rate_deg_s: float | None = None
    min_clearance_m: float | None = None
    min_relative_velocity_m_s: float | None = None


@dataclass
class MetricRow:
    key: str  # the engine's key (``body_rate_deg_s.ongoing``), shown small beside the name
    label: labels.Label
    value: Any


#: Groups of rows: (group name of ``sepengine.labels``, rows), groups in the table's order.
Grouped = list[tuple[str, list[MetricRow]]]


@dataclass
class RunView:
    run: RunOut
    case: CaseOut
    plots: list[str]
    metrics: Grouped = field(default_factory=list)
    statistics: list[StatRow] = field(default_factory=list)
    sensitivity: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    parameters: list[dict[str, Any]] = field(default_factory=list)
    rejected: dict[str, Any] | None = None  # Monte Carlo: the draws rejected (``UiService.rejected``)
    requirements: list[dict[str, Any]] = field(default_factory=list)  # ``UiService.requirement_rows``
    design: dict[str, Any] | None = None  # a design run: ``UiService.design_view``
    scene: bool = False  # the run has the 3-D clearance scene (``UiService.has_scene``)

    @property
    def title(self) -> str:
        return f"{self.case.name} - run {run_label(self.run)}"


def metric_groups(res: dict[str, Any]) -> Grouped:
    """A nominal result's metrics and final states as named rows, grouped (separation, ongoing
    body, spent body, critical points, at spring release, timing, separation point)."""
    values = flatten(res.get("metrics") or {})
    values.update(flatten(res.get("final_state") or {}))
    values.update({"at_release." + k: v for k, v in flatten(res.get("release_state") or {}).items()
                   if "at_release." + k not in values})
    return [(group, [MetricRow(k, labels.label(k), values[k]) for k in keys])
            for group, keys in labels.grouped(list(values))]


def plot_caption(name: str) -> str:
    """What a plot shows, for a caption: ``histogram.gap_m`` -> "histogram of gap at spring release (m)"."""
    if name.startswith(SENSITIVITY):
        return f"variance shares of {labels.text(name[len(SENSITIVITY):])}"
    if name.startswith(HISTOGRAM):
        return f"histogram of {labels.text(name[len(HISTOGRAM):])}"
    return RUN_PLOT_CAPTIONS.get(name, name)


RUN_PLOT_CAPTIONS = {
    "distance": "relative distance of the CGs",
    "velocity": "relative velocity",
    "body_rates": "body rates r, q, p",
    "attitude": "attitude (Euler angles w.r.t. LPI)",
    "clearance": "critical-point clearance",
    "envelope_clearance": "clearance between the envelopes against time (minimum marked)",
    "envelope_side": "side view of the envelopes at the minimum clearance",
    "envelope_end": "end view of the envelopes at the minimum clearance",
    "clearance_histogram": "histogram of the minimum envelope clearance with the margin",
}


def case_parameters(case: SeparationCase, dispersed_only: bool) -> list[dict[str, Any]]:
    """The case's parameter table (nominal, tolerance, distribution, unit), the engine's own rows."""
    return dispersion.table_json(batch.parameters(case, dispersed_only=dispersed_only))


# -- the service -----------------------------------------------------------------------------------
class UiService:
    """``renderer`` None draws plots in this process (tests, scripts, the pool's own processes);
    the routes get one that draws them in the export pool (``app.dependencies.caller_ui``)."""

    def __init__(self, runs: RunService, cases: CaseService, cache: PlotCache | None = None,
                 renderer: PlotRenderer | None = None) -> None:
        self.runs, self.cases = runs, cases
        self.cache = cache or PlotCache()
        self.renderer = renderer

    # plots ---------------------------------------------------------------------------------------
    @staticmethod
    def plot_names(run: RunOut) -> list[str]:
        """The plots a run has, from its method and result (empty unless it succeeded)."""
        res = run.result
        if run.status != "succeeded" or not res or res.get("status") != "ok":
            return []
        if run.method == "nominal":
            # the run plots need the time history, kept unless analysis.history was false
            if not run.analysis.history:
                return []
            envelope = "min_clearance_state" in res
            return list(plots.RUN_PLOTS) + (list(plots.ENVELOPE_PLOTS) if envelope else [])
        outs = plots.MAIN_OUTPUTS + (("min_clearance_m",) if "min_clearance_m" in (res.get("statistics") or {}) else ())
        names = [SENSITIVITY + o for o in outs if (res.get("sensitivity") or {}).get(o)]
        if run.method == "montecarlo":
            names += [HISTOGRAM + o for o in plots.MAIN_OUTPUTS if o in (res.get("histograms") or {})]
            if "min_clearance_m" in (res.get("histograms") or {}):
                names.append(CLEARANCE_HISTOGRAM)
        return names

    def _succeeded(self, run_id: str) -> RunOut:
        run = self.runs.get(run_id)  # NotFound for an unknown id
        if run.status != "succeeded" or not run.result:
            raise NotFound(f"run {run_id} is {run.status}; plots exist only for a succeeded run")
        return run

    def _check_plot(self, run: RunOut, name: str) -> None:
        if name not in self.plot_names(run):
            avail = ", ".join(self.plot_names(run)) or "none"
            raise NotFound(f"run {run.id} ({run.method}) has no plot {name!r}; it has: {avail}")

    def _figure(self, run: RunOut, name: str) -> Figure:
        self._check_plot(run, name)
        assert run.result is not None
        label = run_label(run)
        if run.method == "nominal":
            report = {**run.result, "timeseries": self.runs.timeseries(run.id)}
            if name in plots.ENVELOPE_PLOTS:  # the envelopes are drawn from the run's case
                return plots.ENVELOPE_PLOTS[name](report, self.cases.get(run.case_id).case, label)
            return plots.RUN_PLOTS[name](report, label)
        if name == CLEARANCE_HISTOGRAM:
            return plots.clearance_histogram(run.result, label)
        if name.startswith(SENSITIVITY):
            return plots.sensitivity(run.result, name[len(SENSITIVITY):], label)
        return plots.histogram(run.result, name[len(HISTOGRAM):], label)

    def run_plot(self, run_id: str, name: str, fmt: Format) -> bytes:
        """PNG/SVG bytes of one plot of a run; NotFound for an unknown run, a run that has not
        succeeded, or a name the run does not have.  Checked here, before the cache and the
        renderer: a cached or pool-drawn plot is only handed out for a run the caller may see."""
        run = self._succeeded(run_id)
        if fmt not in ("png", "svg"):
            raise NotFound(f"no plot format {fmt!r}: png or svg")
        self._check_plot(run, name)
        renderer = self.renderer
        if renderer is None:
            return self.cache.get_or_render(("run", run_id, name, fmt), lambda: self.draw_run_plot(run, name, fmt))
        return self.cache.get_or_render(("run", run_id, name, fmt), lambda: renderer.run_plot(run_id, name, fmt))

    def draw_run_plot(self, run: RunOut, name: str, fmt: Format) -> bytes:
        """The drawing itself (matplotlib and the PNG/SVG bytes), here, without the cache."""
        return _render(self._figure(run, name), fmt)

    def compare_plot(self, run_ids: Sequence[str], name: str, fmt: Format) -> bytes:
        """The time histories of several nominal runs overlaid (legend: case and run)."""
        if name not in plots.COMPARE_PLOTS:
            raise NotFound(f"no comparison plot {name!r}; there are: {', '.join(plots.COMPARE_PLOTS)}")
        if not 2 <= len(run_ids) <= MAX_COMPARE:
            raise InvalidRequest(f"run_id: give between 2 and {MAX_COMPARE} run ids",
                                 errors=[FieldError(field="run_id", reason=f"2 to {MAX_COMPARE} values")])
        if fmt not in ("png", "svg"):
            raise NotFound(f"no plot format {fmt!r}: png or svg")
        runs = [self._succeeded(i) for i in run_ids]
        for run in runs:
            if run.method != "nominal":
                raise NotFound(f"run {run.id} is a {run.method} run; only nominal runs have time histories")
        renderer = self.renderer
        key = ("compare", tuple(run_ids), name, fmt)
        if renderer is None:
            return self.cache.get_or_render(key, lambda: self.draw_compare_plot(runs, name, fmt))
        return self.cache.get_or_render(key, lambda: renderer.compare_plot(list(run_ids), name, fmt))

    def draw_compare_plot(self, runs: Sequence[RunOut], name: str, fmt: Format) -> bytes:
        """The drawing of a comparison plot of checked, succeeded nominal runs, here."""
        series = [(f"{run.result.get('case', 'case') if run.result else 'case'} / {run_label(run)}",
                   self.runs.timeseries(run.id)) for run in runs]
        return _render(plots.COMPARE_PLOTS[name](series), fmt)

    # the 3-D scene at the minimum clearance (issue 15 item 4) ----------------------------------
    @staticmethod
    def has_scene(run: RunOut) -> bool:
        """A succeeded nominal run whose case has envelopes (its result has the state at the
        minimum clearance) has a scene; no other run does."""
        res = run.result or {}
        return (run.status == "succeeded" and run.method == "nominal" and res.get("status") == "ok"
                and "min_clearance_state" in res)

    def run_scene(self, run_id: str) -> bytes:
        """The JSON bytes of ``sepengine.scene.ClearanceScene`` of a run; NotFound for an unknown
        run, one that has not succeeded, or one without envelopes.  Checked here, cached like the
        plots (a succeeded run never changes), built by the renderer (the export pool) if given."""
        run = self._succeeded(run_id)
        if not self.has_scene(run):
            raise NotFound(f"run {run_id} ({run.method}) has no clearance scene: only a succeeded nominal run of a "
                           "case with envelopes on both bodies has one")
        renderer = self.renderer
        if renderer is None:
            return self.cache.get_or_render(("scene", run_id), lambda: self.draw_scene(run))
        return self.cache.get_or_render(("scene", run_id), lambda: renderer.run_scene(run_id))

    def draw_scene(self, run: RunOut) -> bytes:
        """The scene itself (tessellation and posing, ``sepengine.scene``), here, without the cache."""
        assert run.result is not None
        return scene.clearance_scene(run.result, self.cases.get(run.case_id).case).model_dump_json().encode()

    # Monte Carlo samples ----------------------------------------------------------------------
    def samples_csv(self, run_id: str, offset: int, limit: int) -> str:
        """Samples [offset, offset + limit) of a succeeded Monte Carlo run as CSV, regenerated
        from the stored case and seed (the engine's block streams make every sample reproducible,
        so the service stores none)."""
        run = self._succeeded(run_id)
        if run.method != "montecarlo":
            raise NotFound(f"run {run_id} is a {run.method} run; only Monte Carlo runs have samples")
        assert run.result is not None
        samples = int(run.result.get("samples") or run.analysis.samples)
        if offset >= samples:
            raise InvalidRequest(f"offset: the run has {samples} samples",
                                 errors=[FieldError(field="offset", reason=f"must be below {samples}")])
        case = self.cases.get(run.case_id).case
        plan = statistics.plan_montecarlo(case, samples, int(run.result["seed"]), run.analysis.sampling,
                                          invalid_samples=run.analysis.invalid_samples)
        cols = statistics.sample_table(plan, offset, min(limit, samples - offset))
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(list(cols))
        w.writerows(zip(*cols.values()))
        return buf.getvalue()

    def embedded_plots(self, run: RunOut) -> list[tuple[str, str]]:
        """(name, data: URI of the PNG) of every plot of a run, for a self-contained report."""
        out = []
        for name in self.plot_names(run):
            png = self.run_plot(run.id, name, "png")
            out.append((name, "data:image/png;base64," + base64.b64encode(png).decode()))
        return out

    # pages ---------------------------------------------------------------------------------------
    def run_view(self, run_id: str) -> RunView:
        run = self.runs.get(run_id)
        case = self.cases.get(run.case_id)
        view = RunView(run=run, case=case, plots=self.plot_names(run), scene=self.has_scene(run))
        res = run.result or {}
        view.requirements = self.requirement_rows(res)
        if run.method in ("nominal", "design"):
            view.metrics = metric_groups(res)  # a design's: the designed case's nominal run
            view.parameters = case_parameters(case.case, dispersed_only=True)
            view.design = self.design_view(res)
        else:
            # by group (separation, ongoing body, ...); sorted() is stable, so the main outputs
            # stay first within their group
            view.statistics = sorted(self.stat_rows(res), key=lambda r: labels.group_index(r.output))
            view.rejected = self.rejected(res)
            view.sensitivity = {o: rows for o, rows in (res.get("sensitivity") or {}).items()
                                if o in plots.MAIN_OUTPUTS}
            view.parameters = res.get("parameters") or case_parameters(case.case, dispersed_only=True)
        return view

    @staticmethod
    def stat_rows(res: dict[str, Any]) -> list[StatRow]:
        """One row per output of a FOSM/MC result, the main outputs first, with the FOSM row's
        band method and reliability flag (a Monte Carlo run: those of its FOSM beside it)."""
        stats = res.get("statistics") or {}
        nominal = res.get("nominal") or {}
        mc = res.get("method") == "montecarlo"
        fosm = (res.get("fosm") or {}).get("statistics") or {} if mc else stats
        comparison = res.get("comparison") or {}
        order = [o for o in plots.MAIN_OUTPUTS if o in stats] + [o for o in stats if o not in plots.MAIN_OUTPUTS]
        rows = []
        for o in order:
            s = stats[o]
            f = fosm.get(o) or {}
            rows.append(StatRow(output=o, nominal=nominal.get(o), mean=s.get("mean"), std=s.get("std"),
                                lower=s.get("lower"), upper=s.get("upper"),
                                fosm_lower=f.get("lower") if mc else None, fosm_upper=f.get("upper") if mc else None,
                                flag=(comparison.get(o) or {}).get("flag"), band_method=f.get("band_method"),
                                fosm_reliable=f.get("fosm_reliable"), fosm_caveat=f.get("fosm_caveat")))
        return rows

    @staticmethod
    def requirement_rows(res: dict[str, Any]) -> list[dict[str, Any]]:
        """The result's requirement verdicts (``sepengine.requirements``) as table rows: the
        stored verdict plus its bounds as text and a CSS-safe verdict class."""
        rows = []
        for v in res.get("requirements") or []:
            lo, hi = v.get("min"), v.get("max")
            bounds = (f"[{lo:g}, {hi:g}]" if lo is not None and hi is not None
                      else f">= {lo:g}" if lo is not None else f"<= {hi:g}" if hi is not None else "-")
            rows.append({**v, "bounds": bounds, "css": str(v.get("verdict", "undecided")).replace(" ", "-")})
        return rows

    @staticmethod
    def design_view(res: dict[str, Any]) -> dict[str, Any] | None:
        """A design result (``sepengine.design``) for the page: the before/after rows (objective,
        nominal outputs, the verification's 99.865 % points), the arrangement, the optimizer, the
        original's verdicts beside the design's; None for any other result."""
        if res.get("method") != "design":
            return None
        obj = res.get("objective") or {}
        ver = res.get("verification") or {}
        before, after = ver.get("before") or {}, ver.get("after") or {}
        rows = [{"what": f"objective ({obj.get('sense', 'zero')})", "key": obj.get("output"), "before": obj.get("before"),
                 "closed_form": obj.get("closed_form"), "after": obj.get("after")}]
        nb, na = res.get("nominal_before") or {}, res.get("nominal_after") or {}
        rows += [{"what": "nominal", "key": k, "before": nb.get(k), "closed_form": None, "after": na.get(k)} for k in na]
        sb, sa = before.get("statistics") or {}, after.get("statistics") or {}
        rows += [{"what": f"{ver.get('method')} upper (99.865 %)", "key": k, "before": (sb.get(k) or {}).get("upper"),
                  "closed_form": None, "after": (sa.get(k) or {}).get("upper")} for k in sa]
        old = {v.get("name"): v.get("verdict") for v in before.get("requirements") or []}
        verdicts = [{"name": v.get("name"), "before": old.get(v.get("name"), "-"), "after": v.get("verdict")}
                    for v in after.get("requirements") or []]
        method = ver.get("method")
        return {"rows": rows, "springs": (res.get("arrangement") or {}).get("springs") or [],
                "arrangement": res.get("arrangement") or {}, "optimizer": res.get("optimizer") or {},
                "designed_case_id": res.get("designed_case_id"), "met": res.get("met"), "verdicts": verdicts,
                "verify_method": method, "requirements_method": "nominal" if method == "none" else method,
                "freedom": res.get("freedom") or {}}

    @staticmethod
    def rejected(res: dict[str, Any]) -> dict[str, Any] | None:
        """A Monte Carlo result's rejected draws (``rejected``; rebuilt from ``invalid_samples`` for
        a result stored before that block existed); None for other methods."""
        if res.get("method") != "montecarlo":
            return None
        if res.get("rejected"):
            return dict(res["rejected"])
        count, draws = int(res.get("invalid_samples") or 0), int(res.get("samples") or 0)
        return {"count": count, "draws": draws, "fraction": count / draws if draws else 0.0,
                "reasons": res.get("invalid_reasons") or {}, "policy": "reject", "truncated": True}

    def compare_view(self, run_ids: Sequence[str]) -> tuple[Comparison, list[RunOut]]:
        """The API's own comparison (``RunService.compare``) plus the runs, for the compare page."""
        comparison = self.runs.compare(run_ids)
        return comparison, [self.runs.get(i) for i in run_ids]

    # report --------------------------------------------------------------------------------------
    @staticmethod
    def verdicts(run: RunOut, limits: Limits) -> list[Verdict]:
        """Each user-set limit against the run.  A nominal run is judged on its values; a FOSM or
        Monte Carlo run on the unfavourable end of its band (upper for a maximum, lower for a
        minimum), because a design limit must hold over the dispersion, not only at the mean."""
        res = run.result or {}
        nominal = run.method == "nominal"
        out: list[Verdict] = []
        if nominal:
            m = res.get("metrics") or {}
            rates = [_number(v) for v in (m.get("body_rate_deg_s") or {}).values()]
            clear = [_number(cp.get("min_m")) for cp in (m.get("critical_points") or {}).values()]
            vel = _number(m.get("relative_velocity_m_s"))
            where = {"max": "nominal run", "min": "nominal run", "clear": "minimum over the run"}
        else:
            st = res.get("statistics") or {}
            rates = [_number((st.get(f"body_rate_deg_s.{b}") or {}).get("upper")) for b in ("ongoing", "spent")]
            clear = [_number(s.get("lower")) for k, s in st.items()
                     if k.startswith("clearance.") and k.endswith(".min_m")]
            vel = _number((st.get("relative_velocity_m_s") or {}).get("lower"))
            where = {"max": "upper band end", "min": "lower band end", "clear": "lower band end"}
        # a verdict read off a FOSM band that FOSM flags carries the flag (Monte Carlo bands do not)
        flagged = {k: s.get("fosm_caveat") or "FOSM band flagged" for k, s in (res.get("statistics") or {}).items()
                   if run.method == "fosm" and s.get("fosm_reliable") is False}
        used = {"max_body_rate_deg_s": [f"body_rate_deg_s.{b}" for b in ("ongoing", "spent")],
                "min_clearance_m": [k for k in flagged if k.startswith("clearance.") and k.endswith(".min_m")],
                "min_relative_velocity_m_s": ["relative_velocity_m_s"]}

        def worst(values: list[float | None], fn: Callable[[list[float]], float]) -> float | None:
            ok = [v for v in values if v is not None]
            return fn(ok) if ok else None

        checks: list[tuple[str, str, float | None, float | None, bool]] = [
            ("max_body_rate_deg_s", f"larger final body rate |omega| ({where['max']}), deg/s",
             limits.max_body_rate_deg_s, worst(rates, max), True),
            ("min_clearance_m", f"smallest critical-point clearance ({where['clear']}), m",
             limits.min_clearance_m, worst(clear, min), False),
            ("min_relative_velocity_m_s", f"final relative velocity v_R ({where['min']}), m/s",
             limits.min_relative_velocity_m_s, vel, False),
        ]
        for name, quantity, limit, value, is_max in checks:
            if limit is None:
                continue
            passed = None if value is None else (value <= limit if is_max else value >= limit)
            caveats = [f"{k}: {flagged[k]}" for k in used[name] if k in flagged]
            out.append(Verdict(name=name, quantity=quantity, limit=limit, value=value, passed=passed,
                               caveat="FOSM not reliable here (" + "; ".join(caveats) + ")" if caveats else None))
        return out


_build_lock = threading.Lock()


def ui_service(request: Request) -> UiService:
    """FastAPI dependency: one UiService (and so one plot cache) per app, built on first use from
    the app's own services, so ``create_app`` needs no change to carry it."""
    state = request.app.state
    svc: UiService | None = getattr(state, "ui_service", None)
    if svc is None:
        with _build_lock:
            svc = getattr(state, "ui_service", None)
            if svc is None:
                base = state.services
                svc = UiService(base.runs, base.cases)
                state.ui_service = svc
    return svc


# -- studies (issue 16 item 5) -----------------------------------------------------------------------
@dataclass
class StudyView:
    """The study page: the study, the compact columns of its table (point, variables, each
    requirement's value, margin and verdict, the objective, the overall verdict, status), its
    rows with their point's run id, its plots and its best point."""

    study: StudyOut
    columns: list[StudyColumn]
    rows: list[dict[str, Any]]
    plots: list[str]
    best: dict[str, Any] | None
    objective: str | None
    more_plots: list[str] = field(default_factory=list)

    @property
    def live(self) -> bool:
        return self.study.status in ("queued", "running")


def study_view(study: StudyOut, table: StudyTable, plots_: list[str]) -> StudyView:
    """The page's view of a study and its table (``StudyService.table``, computed in the pool)."""
    spec = study.study
    keys = ["point", *spec.paths]
    for i, _ in enumerate(spec.analysis.requirements):
        keys += [f"requirements.{i}.value", f"requirements.{i}.margin", f"requirements.{i}.verdict"]
    best = table.best
    objective = best["objective"] if best else None
    if objective and objective not in keys:
        keys.append(objective)
    keys += ["verdict", "status"]
    by_key = {c.key: c for c in table.columns}
    columns = [by_key[k] for k in keys if k in by_key]
    runs = {p.index: p.run_id for p in study.point_runs}
    rows = [{**r, "run_id": runs.get(int(r["point"]))} for r in table.rows]
    # Drawn on the page: the feasibility map and the response of each requirement's output (of
    # the smallest ongoing body rate without requirements); the other outputs' responses are
    # links.  Each image is drawn in the export pool on every view (a study changes until it
    # ends), so the page asks for few, and for none before a point has finished.
    wanted = {"feasibility", *(f"response.{r.output}" for r in spec.analysis.requirements)}
    if not spec.analysis.requirements:
        wanted.add("response.body_rate_deg_s.ongoing")
    shown = [n for n in plots_ if n in wanted] if study.finished_points else []
    more = [n for n in plots_ if n not in shown] if study.finished_points else []
    return StudyView(study=study, columns=columns, rows=rows, plots=shown, best=best, objective=objective,
                     more_plots=more)
