"""Plots of a run for people (matplotlib, Agg, no pyplot state): an edge module like the CLI.

Run plots (``RUN_PLOTS``) take the JSON-ready report of ``run_nominal`` (with its ``timeseries``);
``sensitivity`` and ``histogram`` take a FOSM / Monte Carlo result of ``statistics.analyze`` and one
of ``MAIN_OUTPUTS``; ``COMPARE_PLOTS`` overlay the time histories of several runs.  Every function
returns a ``matplotlib.figure.Figure`` (never pyplot, so no global state is shared between threads
of a server); ``render`` turns one into PNG or SVG bytes.

What a reader sees is set here once: axis labels are the names and units of ``sepengine.labels``;
a title says what is plotted on its first line and the case and run on its second, each wrapped to
the figure's width; tick labels are plain numbers (no offset such as ``+1.4218e2``, no ``1e-3``
multiplier); the axis of a histogram covers its samples, and never goes below 0 for a magnitude.
"""

from __future__ import annotations

import io
import itertools
import textwrap
from collections.abc import Callable
from typing import Any

from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.ticker import ScalarFormatter

from . import labels

Report = dict[str, Any]

#: Average glyph width of the default sans-serif font as a fraction of its size: titles are wrapped
#: at the figure width divided by this (a slight over-estimate, so a wrapped line fits).
_GLYPH_EM = 0.62
_TITLE_SIZE = 10.0
_TIME = labels.text("t_s")


def _wrap(text: str, width_in: float, fontsize: float = _TITLE_SIZE) -> str:
    """``text`` wrapped (line by line) to what fits in ``width_in`` inches at ``fontsize`` points."""
    chars = max(20, int(0.94 * width_in * 72.0 / (_GLYPH_EM * fontsize)))
    return "\n".join(textwrap.fill(line, chars, break_on_hyphens=False) for line in text.split("\n"))


def _title(report: Report, what: str, run_label: str | None) -> str:
    run = f" - run {run_label}" if run_label else ""
    return f"{what}\n{report.get('case', 'case')}{run}"


def _set_title(fig: Figure, ax: Axes | None, title: str) -> None:
    """A title wrapped to the figure: the axes' title, or the figure's when ``ax`` is None."""
    text = _wrap(title, fig.get_figwidth())
    if ax is None:
        fig.suptitle(text, fontsize=_TITLE_SIZE)
    else:
        ax.set_title(text, fontsize=_TITLE_SIZE)


def _plain_ticks(fig: Figure) -> None:
    """Plain tick labels on every axis: an offset (``+1.4218e2``) or a ``1e-3`` multiplier is read
    past by most people, so a reader takes 0.0002 for the attitude instead of 142.1802."""
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            # only numeric axes: a FixedFormatter holds category names (the share bars' parameters)
            if axis.get_scale() != "linear" or not isinstance(axis.get_major_formatter(), ScalarFormatter):
                continue
            fmt = ScalarFormatter(useOffset=False)
            fmt.set_scientific(False)
            axis.set_major_formatter(fmt)


def _release_line(ax, report: Report) -> None:
    t_rel = report.get("metrics", {}).get("release_time_s")
    if t_rel is not None:
        ax.axvline(t_rel, color="0.5", linestyle=":", linewidth=1, label="spring release")


def _history(report: Report, values: list[float], label: str, ylabel: str, what: str,
             run_label: str | None) -> Figure:
    """One time history against time since separation, with the release instant marked."""
    fig = Figure(figsize=(7, 4.2), layout="constrained")
    ax = fig.add_subplot()
    ax.plot(report["timeseries"]["t_s"], values, label=label)
    _release_line(ax, report)
    ax.set_xlabel(_TIME)
    ax.set_ylabel(ylabel)
    _set_title(fig, ax, _title(report, what, run_label))
    ax.legend()
    ax.grid(alpha=0.3)
    _plain_ticks(fig)
    return fig


_DISTANCE_INCREASE = f"increase of the {labels.label('relative_distance_m').name.split(' (')[0]} since t = 0 (mm)"


def distance(report: Report, run_label: str | None = None) -> Figure:
    d = report["timeseries"]["relative_distance_m"]
    return _history(report, [1e3 * (x - d[0]) for x in d], "d_R - d_R(0) (eq 20)", _DISTANCE_INCREASE,
                    "relative distance of the CGs", run_label)


def velocity(report: Report, run_label: str | None = None) -> Figure:
    key = "relative_velocity_m_s"
    return _history(report, report["timeseries"][key], "v_R (eq 19)", labels.text(key), "relative velocity",
                    run_label)


def _per_body(report: Report, names: tuple[str, ...], what: str, run_label: str | None) -> Figure:
    ts = report["timeseries"]
    fig = Figure(figsize=(8, 6), layout="constrained")
    axes = fig.subplots(len(names), 2, sharex=True, squeeze=False)
    for col, body in enumerate(("ongoing", "spent")):
        for row, name in enumerate(names):
            ax = axes[row][col]
            ax.plot(ts["t_s"], ts[f"{body}.{name}"])
            _release_line(ax, report)
            ax.set_ylabel(labels.label(f"{body}.{name}").short)
            ax.grid(alpha=0.3)
            if row == 0:
                ax.set_title(f"{body} body", fontsize=_TITLE_SIZE)
        axes[-1][col].set_xlabel(_TIME)
    _set_title(fig, None, _title(report, what, run_label))
    _plain_ticks(fig)
    return fig


def body_rates(report: Report, run_label: str | None = None) -> Figure:
    return _per_body(report, ("r_deg_s", "q_deg_s", "p_deg_s"), "body rates about the yaw, pitch and roll axes",
                     run_label)


def attitude(report: Report, run_label: str | None = None) -> Figure:
    return _per_body(report, ("psi_deg", "theta_deg", "phi_deg"), "attitude (Euler angles w.r.t. LPI)", run_label)


_CLEARANCE_MM = "clearance between critical points (mm)"


def clearance(report: Report, run_label: str | None = None) -> Figure:
    ts = report["timeseries"]
    fig = Figure(figsize=(7, 4.2), layout="constrained")
    ax = fig.add_subplot()
    pairs = report.get("metrics", {}).get("critical_points", {})
    for name, cp in pairs.items():
        col = f"clearance.{name}_m"
        if col in ts:
            line, = ax.plot(ts["t_s"], [1e3 * v for v in ts[col]], label=name)
            if cp.get("min_m") is not None:
                ax.plot([cp["min_time_s"]], [1e3 * cp["min_m"]], "v", color=line.get_color())
    _release_line(ax, report)
    ax.set_xlabel(_TIME)
    ax.set_ylabel(_CLEARANCE_MM)
    _set_title(fig, ax, _title(report, "critical-point clearance (minimum marked)", run_label))
    if pairs:
        ax.legend()
    ax.grid(alpha=0.3)
    _plain_ticks(fig)
    return fig


RUN_PLOTS: dict[str, Callable[..., Figure]] = {
    "distance": distance,
    "velocity": velocity,
    "body_rates": body_rates,
    "attitude": attitude,
    "clearance": clearance,
}


def render(fig: Figure, fmt: str = "png") -> bytes:
    """PNG or SVG bytes of a figure."""
    if fmt not in ("png", "svg"):
        raise ValueError(f"format: {fmt!r} is not png or svg")
    buf = io.BytesIO()
    fig.savefig(buf, format=fmt, dpi=110)
    return buf.getvalue()


# -- statistics (FOSM and Monte Carlo results of ``sepengine.statistics.analyze``) -----------------

#: The outputs people read a dispersion study for (the paper's Table 5 quantities); plots of a
#: FOSM or Monte Carlo run are offered for these, not for all 24+ outputs the engine reports.
MAIN_OUTPUTS: tuple[str, ...] = (
    "relative_velocity_m_s",
    "relative_distance_m",
    "body_rate_deg_s.ongoing",
    "body_rate_deg_s.spent",
    "gap_m",
)

#: Parameters shown in a variance-share chart; the rest are summed into one bar so the shares still add up.
TORNADO_TOP = 12
TORNADO_MIN_SHARE = 0.001


def output_label(name: str) -> str:
    """Axis label (name and unit) of an output: ``sepengine.labels``."""
    return labels.text(name)


def sensitivity(result: Report, output: str, run_label: str | None = None) -> Figure:
    """Bars of the variance shares of ``output`` (the summands of eq 22 over Var), largest at the
    top (one-sided shares, not a tornado's low/high swings).  Raises KeyError when the result has
    no sensitivity for ``output``."""
    rows = result["sensitivity"][output]
    if not rows:
        raise KeyError(f"{output}: no sensitivity (zero or undefined variance)")
    # Bars below TORNADO_MIN_SHARE would be invisible; they join the "others" bar instead.
    top = [r for r in rows[:TORNADO_TOP] if (r["variance_share"] or 0.0) >= TORNADO_MIN_SHARE] or rows[:1]
    rest = sum((r["variance_share"] or 0.0) for r in rows[len(top):])
    names = [r["parameter"] for r in top] + ([f"{len(rows) - len(top)} others"] if len(rows) > len(top) else [])
    shares = [100.0 * (r["variance_share"] or 0.0) for r in top] + ([100.0 * rest] if len(rows) > len(top) else [])
    fig = Figure(figsize=(8, 0.45 * len(names) + 1.9), layout="constrained")
    ax = fig.add_subplot()
    y = list(range(len(names)))[::-1]  # largest share at the top
    ax.barh(y, shares, color="tab:blue")
    ax.set_yticks(y, names, fontsize=8)
    for yi, s in zip(y, shares, strict=True):
        ax.text(s, yi, f" {s:.1f}", va="center", fontsize=8)
    ax.set_xlim(0, max(shares) * 1.15 if max(shares) > 0 else 1)
    ax.set_xlabel(f"share of Var({labels.label(output).symbol or 'output'}), eq (22) (%)")
    _set_title(fig, ax, _title(result, f"variance shares of {output_label(output)}", run_label))
    ax.grid(axis="x", alpha=0.3)
    _plain_ticks(fig)
    return fig


def histogram(result: Report, output: str, run_label: str | None = None) -> Figure:
    """Monte Carlo histogram of ``output`` (bins fixed from the FOSM before sampling) with the
    FOSM mean and +-3 sigma band and the Monte Carlo 0.135 %/99.865 % points drawn over it, so a
    reader sees at once whether the cheap FOSM band holds.  Raises KeyError when absent."""
    h = result["histograms"][output]
    edges, counts = h["edges"], h["counts"]
    fig = Figure(figsize=(7.5, 4.4), layout="constrained")
    ax = fig.add_subplot()
    widths = [b - a for a, b in itertools.pairwise(edges)]
    ax.bar(edges[:-1], counts, width=widths, align="edge", color="0.75", edgecolor="0.45", linewidth=0.5,
           label=f"Monte Carlo ({result.get('valid_samples', sum(counts))} samples)")
    fosm = ((result.get("fosm") or {}).get("statistics") or {}).get(output) or {}
    if fosm.get("lower") is not None and fosm.get("upper") is not None:
        ax.axvspan(fosm["lower"], fosm["upper"], color="tab:orange", alpha=0.15, label="FOSM E +- 3 sigma")
        ax.axvline(fosm["lower"], color="tab:orange", linewidth=1.2)
        ax.axvline(fosm["upper"], color="tab:orange", linewidth=1.2)
    if fosm.get("mean") is not None:
        ax.axvline(fosm["mean"], color="tab:orange", linestyle="--", linewidth=1.2, label="FOSM mean (eq 21)")
    mc = (result.get("statistics") or {}).get(output) or {}
    for key, lab in (("lower", "MC 0.135 % / 99.865 % points"), ("upper", None)):
        if mc.get(key) is not None:
            ax.axvline(mc[key], color="tab:blue", linestyle=":", linewidth=1.5, label=lab)
    outside = h.get("underflow", 0) + h.get("overflow", 0)
    notes = [f"{outside} sample{'s' if outside != 1 else ''} outside the bins (not drawn)"] if outside else []
    lo, hi = _histogram_span(edges, counts, [mc.get("lower"), mc.get("upper"), fosm.get("mean")],
                             [fosm.get("lower"), fosm.get("upper")], labels.label(output).magnitude)
    ax.set_xlim(lo, hi)
    for key, side in (("lower", "below"), ("upper", "above")):
        end = fosm.get(key)
        if end is not None and not lo <= end <= hi:
            notes.append(f"FOSM band {key} end {end:.4g} lies {side} the axis")
    # headroom above the tallest bar for the legend and the notes, so neither hides a bar
    ax.set_ylim(0, 1.3 * max(max(counts, default=0), 1))
    if notes:
        ax.text(0.01, 0.97, "\n".join(notes), transform=ax.transAxes, va="top", fontsize=8,
                bbox={"facecolor": "white", "alpha": 0.85, "edgecolor": "none"})
    ax.set_xlabel(output_label(output))
    ax.set_ylabel("samples per bin")
    _set_title(fig, ax, _title(result, f"distribution of {output_label(output)}", run_label))
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(alpha=0.3)
    _plain_ticks(fig)
    return fig


def _histogram_span(edges: list[float], counts: list[int], marks: list[float | None],
                    band: list[float | None], magnitude: bool) -> tuple[float, float]:
    """The x range of a histogram: its non-empty bins and the Monte Carlo points and FOSM mean,
    widened to the FOSM band ends when they are near (within a quarter of that span), padded 4 %,
    and never below 0 for a magnitude.  The bins are laid out from the FOSM band before sampling,
    so without this a band that is too wide (or negative, for a norm) would set the axis."""
    filled = [i for i, c in enumerate(counts) if c > 0]
    xs = [edges[filled[0]], edges[filled[-1] + 1]] if filled else [edges[0], edges[-1]]
    xs += [x for x in marks if x is not None]
    lo, hi = min(xs), max(xs)
    reach = 0.25 * (hi - lo)
    for x in band:
        if x is not None and lo - reach <= x <= hi + reach:
            lo, hi = min(lo, x), max(hi, x)
    pad = 0.04 * (hi - lo) or 0.04 * max(abs(hi), 1e-12)
    lo, hi = lo - pad, hi + pad
    if magnitude:
        lo = max(lo, 0.0)
    return lo, hi


# -- several runs overlaid (a comparison) ---------------------------------------------------------

def _overlay_single(runs: list[tuple[str, Report]], column: str, scale: float, ylabel: str, what: str,
                    relative: bool = False) -> Figure:
    fig = Figure(figsize=(7.5, 4.4), layout="constrained")
    ax = fig.add_subplot()
    for label, ts in runs:
        ys = ts[column]
        y0 = ys[0] if relative else 0.0
        ax.plot(ts["t_s"], [scale * (v - y0) for v in ys], label=label)
    ax.set_xlabel(_TIME)
    ax.set_ylabel(ylabel)
    _set_title(fig, ax, f"comparison of {len(runs)} runs: {what}")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    _plain_ticks(fig)
    return fig


def compare_distance(runs: list[tuple[str, Report]]) -> Figure:
    return _overlay_single(runs, "relative_distance_m", 1e3, _DISTANCE_INCREASE, "relative distance of the CGs",
                           relative=True)


def compare_velocity(runs: list[tuple[str, Report]]) -> Figure:
    key = "relative_velocity_m_s"
    return _overlay_single(runs, key, 1.0, labels.text(key), "relative velocity")


def compare_body_rates(runs: list[tuple[str, Report]]) -> Figure:
    fig = Figure(figsize=(8, 5.5), layout="constrained")
    axes = fig.subplots(2, 1, sharex=True)
    for ax, body in zip(axes, ("ongoing", "spent"), strict=True):
        key = f"body_rate_deg_s.{body}"
        for label, ts in runs:
            ax.plot(ts["t_s"], ts[key], label=label)
        ax.set_ylabel(_wrap(labels.text(key), 2.5))
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel(_TIME)
    _set_title(fig, None, f"comparison of {len(runs)} runs: body rate magnitude |omega| (eq 18)")
    _plain_ticks(fig)
    return fig


def compare_clearance(runs: list[tuple[str, Report]]) -> Figure:
    """Each run's critical-point clearances, one line per (run, pair); pairs are whatever columns
    ``clearance.<pair>_m`` each run's history has (cases may define different pairs)."""
    fig = Figure(figsize=(7.5, 4.4), layout="constrained")
    ax = fig.add_subplot()
    for label, ts in runs:
        for col in ts:
            if col.startswith("clearance.") and col.endswith("_m"):
                ax.plot(ts["t_s"], [1e3 * v for v in ts[col]], label=f"{label}: {col[10:-2]}")
    ax.set_xlabel(_TIME)
    ax.set_ylabel(_CLEARANCE_MM)
    _set_title(fig, ax, f"comparison of {len(runs)} runs: critical-point clearance")
    if ax.lines:
        ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    _plain_ticks(fig)
    return fig


#: Overlay plots of a comparison; each takes ``[(label, timeseries), ...]``.
COMPARE_PLOTS: dict[str, Callable[[list[tuple[str, Report]]], Figure]] = {
    "distance": compare_distance,
    "velocity": compare_velocity,
    "body_rates": compare_body_rates,
    "clearance": compare_clearance,
}


# -- design studies (``sepengine.study``: a spec and its rows) -------------------------------------

#: Okabe-Ito colours (distinguishable with every common colour-vision deficiency), each verdict
#: also with its own marker shape so the map reads in grey too.
_VERDICT_STYLE: dict[str | None, tuple[str, str, str]] = {  # verdict -> (colour, marker, legend)
    "met": ("#009E73", "o", "met"),
    "not met": ("#D55E00", "X", "not met"),
    "undecided": ("#E69F00", "^", "undecided"),
    None: ("#999999", "s", "no verdict (did not run)"),
}


def _study_stat_words(spec: Any) -> str:
    """What a study's plotted numbers are, for a title."""
    a = spec.analysis
    if a.method == "nominal":
        return "nominal value at each point"
    if a.method == "fosm":
        return "FOSM at each point: mean (eq 21), bar = band E +- 3 sigma (eq 22; a norm's 0.135 %/99.865 % points)"
    return (f"Monte Carlo at each point ({a.samples} samples, seed {a.seed}): mean, bar = 0.135 %/99.865 % points")


def _study_title(spec: Any, rows: list[dict[str, Any]], what: str, case_name: str | None) -> str:
    ran = sum(1 for r in rows if r.get("status") == "ok")
    head = f"{case_name} - " if case_name else ""
    return (f"{what}\n{head}study {spec.name}: {spec.design} design, {ran} of {len(rows)} points ran; "
            f"{_study_stat_words(spec)}")


def _requirement_text(r: Any) -> str:
    """A requirement for people: its name, else the output's name with the bounds in its unit."""
    if r.name:
        return r.name
    lab = labels.label(r.output)
    u = f" {lab.unit}" if lab.unit else ""
    if r.min is not None and r.max is not None:
        return f"{lab.name} in [{r.min:g}, {r.max:g}]{u}"
    return f"{lab.name} >= {r.min:g}{u}" if r.min is not None else f"{lab.name} <= {r.max:g}{u}"


def _variable_label(path: str) -> str:
    from .study import variable_unit

    u = variable_unit(None, path)
    return f"{path} ({u})" if u else path


def study_response(spec: Any, rows: list[dict[str, Any]], output: str, case_name: str | None = None) -> Figure:
    """``output`` against each design variable (one panel each, the same y axis): the nominal, or
    the FOSM / Monte Carlo mean with the band as a bar; the bounds of every requirement on
    ``output`` as horizontal lines; each point's marker its verdict (all requirements), points
    that did not run counted in the panel.  ``spec`` is a ``study.StudySpec``, ``rows`` its rows."""
    method = spec.analysis.method
    centre = "nominal" if method == "nominal" else "mean"
    k = len(spec.variables)
    cols = min(k, 3)
    nrows = -(-k // cols)
    fig = Figure(figsize=(4.2 * cols + 0.6, 3.4 * nrows + 1.3), layout="constrained")
    axes = fig.subplots(nrows, cols, squeeze=False, sharey=True)
    reqs = [r for r in spec.analysis.requirements if r.output == output]
    lab = labels.label(output)
    for n, var in enumerate(spec.variables):
        ax = axes[n // cols][n % cols]
        ok = [r for r in rows if r.get("status") == "ok" and r.get(f"{output}.{centre}") is not None]
        for verdict, (colour, marker, name) in _VERDICT_STYLE.items():
            pts = [r for r in ok if r.get("verdict") == verdict]
            if not pts:
                continue
            xs = [r[var.path] for r in pts]
            ys = [r[f"{output}.{centre}"] for r in pts]
            if method != "nominal":
                lo = [y - (r.get(f"{output}.lower") if r.get(f"{output}.lower") is not None else y)
                      for y, r in zip(ys, pts)]
                hi = [(r.get(f"{output}.upper") if r.get(f"{output}.upper") is not None else y) - y
                      for y, r in zip(ys, pts)]
                ax.errorbar(xs, ys, yerr=[lo, hi], fmt="none", ecolor=colour, alpha=0.5, linewidth=1)
            legend = name if spec.analysis.requirements else centre
            ax.scatter(xs, ys, c=colour, marker=marker, s=30, label=legend, zorder=3,
                       edgecolors="black", linewidths=0.3)
        for r in reqs:
            for bound, word in ((r.min, "min"), (r.max, "max")):
                if bound is not None:
                    ax.axhline(bound, color="black", linestyle="--", linewidth=1,
                               label=f"requirement {word} {bound:g} {lab.unit} (P {r.probability:.5g})")
        missing = len(rows) - len(ok)
        if missing:
            ax.text(0.01, 0.97, f"{missing} point{'s' if missing != 1 else ''} without a value (not drawn)",
                    transform=ax.transAxes, va="top", fontsize=8,
                    bbox={"facecolor": "white", "alpha": 0.85, "edgecolor": "none"})
        ax.set_xlabel(_wrap(_variable_label(var.path), 4.0))
        if n % cols == 0:
            ax.set_ylabel(_wrap(lab.text, 3.0))
        if lab.magnitude:
            ax.set_ylim(bottom=0.0)
        ax.grid(alpha=0.3)
        if n == k - 1 and (ax.collections or ax.lines):
            ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    for n in range(k, nrows * cols):
        axes[n // cols][n % cols].set_visible(False)
    _set_title(fig, None, _study_title(spec, rows, f"response of {lab.text}", case_name))
    _plain_ticks(fig)
    return fig


def study_feasibility(spec: Any, rows: list[dict[str, Any]], x: str | None = None, y: str | None = None,
                      case_name: str | None = None) -> Figure:
    """The feasibility map of two design variables (default the first two): each point at its
    values, its marker (shape and colour-blind-safe colour) its verdict on all the requirements
    (met / not met / undecided; no verdict: the point did not run).  Raises ValueError without
    requirements or with fewer than two variables."""
    if not spec.analysis.requirements:
        raise ValueError("analysis.requirements: a feasibility map needs requirements")
    paths: list[str] = list(spec.paths)
    x = x or (paths[0] if paths else "")
    y = y or (paths[1] if len(paths) > 1 else "")
    if x not in paths or y not in paths or x == y:
        raise ValueError("variables: a feasibility map needs two different design variables")
    fig = Figure(figsize=(7.0, 5.6), layout="constrained")
    ax = fig.add_subplot()
    for verdict, (colour, marker, name) in _VERDICT_STYLE.items():
        pts = [r for r in rows if r.get("verdict") == verdict]
        if pts:
            ax.scatter([r[x] for r in pts], [r[y] for r in pts], c=colour, marker=marker, s=55,
                       edgecolors="black", linewidths=0.4, label=f"{name} ({len(pts)})", zorder=3)
    basis = {"nominal": "the nominal value against the bounds", "fosm": "FOSM reliability index",
             "montecarlo": f"Monte Carlo, Clopper-Pearson bounds ({spec.analysis.samples} samples each)"}
    reqs = "; ".join(f"{_requirement_text(r)} with P {r.probability:.5g}" for r in spec.analysis.requirements)
    ax.set_xlabel(_variable_label(x))
    ax.set_ylabel(_variable_label(y))
    ax.legend(fontsize=8, title="verdict (points)", title_fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    ax.grid(alpha=0.3)
    _set_title(fig, ax, f"feasibility: {reqs}\n{case_name + ' - ' if case_name else ''}study {spec.name}: "
               f"{spec.design} design, {len(rows)} points; verdict by {basis[spec.analysis.method]}")
    _plain_ticks(fig)
    return fig


def study_figures(spec: Any, rows: list[dict[str, Any]], case_name: str | None = None) -> dict[str, Figure]:
    """Every plot of a study by file name: a response plot per table output (requirement outputs
    first) and, with requirements and two or more variables, the feasibility map of the first two."""
    from .study import table_outputs

    outs = list(dict.fromkeys([r.output for r in spec.analysis.requirements] + table_outputs(spec)))
    figs = {f"response_{o}": study_response(spec, rows, o, case_name) for o in outs}
    if spec.analysis.requirements and len(spec.variables) >= 2:
        figs["feasibility"] = study_feasibility(spec, rows, case_name=case_name)
    return figs

# -- envelope clearance (issue 15) -----------------------------------------------------------------

_ENVELOPE_MM = "clearance between the envelopes (mm)"


def envelope_clearance(report: Report, run_label: str | None = None) -> Figure:
    """The distance between the two bodies' envelopes against time (the history's
    ``envelope_clearance_m``), the refined minimum marked and the margin drawn."""
    ts = report["timeseries"]
    env = report["metrics"]["envelope"]
    fig = Figure(figsize=(7, 4.2), layout="constrained")
    ax = fig.add_subplot()
    ax.plot(ts["t_s"], [1e3 * v if v is not None else float("nan") for v in ts["envelope_clearance_m"]],
            label="envelope clearance")
    if env.get("min_clearance_m") is not None:
        shapes = env.get("shapes") or {}
        ax.plot([env["min_clearance_time_s"]], [1e3 * env["min_clearance_m"]], "v", color="tab:red", markersize=8,
                label=f"minimum {1e3 * env['min_clearance_m']:.2f} mm at t = {env['min_clearance_time_s']:.4f} s "
                      f"({shapes.get('ongoing', '?')} / {shapes.get('spent', '?')})")
    if env.get("margin_m") is not None:
        ax.axhline(1e3 * env["margin_m"], color="tab:red", linestyle="--", linewidth=1,
                   label=f"margin {1e3 * env['margin_m']:g} mm")
    ax.axhline(0.0, color="0.3", linewidth=0.8)
    _release_line(ax, report)
    ax.set_xlabel(_TIME)
    ax.set_ylabel(_ENVELOPE_MM)
    _set_title(fig, ax, _title(report, "clearance between the envelopes (minimum marked)", run_label))
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    _plain_ticks(fig)
    return fig


def _shape_points(row, verts, n: int = 48):
    """Points (k, 3) in the shape's body frame (about the reference point) whose convex hull is the
    shape (curved ones sampled): its outline in any projection is the hull of their projection."""
    import numpy as np

    from . import geometry as g

    kind = int(row[0])
    a, b, c = row[13], row[14], row[15]
    th = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    ring = np.stack([np.cos(th), np.sin(th), np.zeros(n)], axis=1)
    if kind in (g.CYLINDER, g.FRUSTUM):
        top = c if kind == g.FRUSTUM else a
        local = np.concatenate([ring * a + [0.0, 0.0, -b], ring * top + [0.0, 0.0, b]])
    elif kind in (g.SPHERE, g.CAPSULE):
        u = np.linspace(0.0, np.pi, n // 2)
        sph = np.stack([np.outer(np.sin(u), np.cos(th)).ravel(), np.outer(np.sin(u), np.sin(th)).ravel(),
                        np.outer(np.cos(u), np.ones(n)).ravel()], axis=1) * a
        half = b if kind == g.CAPSULE else 0.0
        local = np.concatenate([sph + [0.0, 0.0, -half], sph + [0.0, 0.0, half]])
    elif kind == g.BOX:
        local = np.array([[sx * a, sy * b, sz * c] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    else:
        local = verts[int(a):int(a) + int(b)]
    rot = np.asarray(row[4:13]).reshape(3, 3)
    return local @ rot.T + np.asarray(row[1:4])


def _outline(ax, pts2, color, label=None) -> None:
    """The convex hull of projected points as a filled polygon."""
    from matplotlib.patches import Polygon
    from scipy.spatial import ConvexHull, QhullError

    try:
        hull = pts2[ConvexHull(pts2).vertices]
    except QhullError:  # a flat projection (a box seen edge-on along an axis is still 2-D; a disc is not)
        hull = pts2
    ax.add_patch(Polygon(hull, closed=True, facecolor=color, edgecolor=color, alpha=0.35, linewidth=1.2,
                         label=label))


def envelope_view(report: Report, case: Any, view: str = "side", run_label: str | None = None) -> Figure:
    """Both bodies' envelopes at the moment of minimum clearance, in the spent body's frame (case
    conventions: stations, lateral offsets from the geometric axis): ``side`` projects onto the
    plane of the roll axis and the witness points' lateral direction (station across, that lateral
    coordinate up); ``end`` looks along the roll axis (x across, y up).  Each shape is drawn as its
    projected outline (the hull of its projected rims / corners / vertices), the witness points
    joined and the distance labelled."""
    import numpy as np

    from . import layout as L
    from .scene import poses_at_minimum

    env = report["metrics"]["envelope"]
    poses = poses_at_minimum(report, case)  # the 3-D view's poses too (``scene``)
    ea = poses.envelopes
    rot, pos = poses.rot, poses.cg

    def spent_coords(x_cbi):  # (k, 3) CBI -> (x, y, station) in the spent frame
        v = (x_cbi - pos[L.SPENT]) @ rot[L.SPENT]
        arm = poses.arm(L.SPENT)  # (-cg_x, -cg_y, cg_z)
        return np.stack([v[:, 0] - arm[0], v[:, 1] - arm[1], arm[2] - v[:, 2]], axis=1)

    wit = {b: spent_coords(np.array([[env["witness_cbi_m"][b][k] for k in ("x_m", "y_m", "z_m")]]))[0]
           for b in ("ongoing", "spent")}
    mid = 0.5 * (wit["ongoing"][:2] + wit["spent"][:2])
    u = mid / np.linalg.norm(mid) if np.linalg.norm(mid) > 1e-9 else np.array([1.0, 0.0])

    def project(p3):
        if view == "side":
            return np.stack([p3[:, 2], p3[:, 0] * u[0] + p3[:, 1] * u[1]], axis=1)
        return p3[:, :2]

    fig = Figure(figsize=(7.5, 5.2) if view == "side" else (6.2, 6.0), layout="constrained")
    ax = fig.add_subplot()
    colors = {L.ONGOING: "tab:blue", L.SPENT: "tab:orange"}
    w2 = project(np.stack([wit["ongoing"], wit["spent"]]))
    d_mm = 1e3 * env["min_clearance_m"]

    def draw(axis, names: bool) -> None:
        for b, body in ((L.SPENT, "spent"), (L.ONGOING, "ongoing")):  # the satellite drawn over the stage
            for k, row in enumerate(ea.rows(b)):
                world = poses.place(b, _shape_points(row, ea.verts(b)))
                _outline(axis, project(spent_coords(world)), colors[b], f"{body} body" if k == 0 and names else None)
                if names:
                    c2 = project(spent_coords(poses.place(b, row[None, 1:4])))[0]
                    axis.annotate(ea.names(b)[k], c2, fontsize=7, ha="center", color=colors[b], annotation_clip=True)
        axis.plot(w2[:, 0], w2[:, 1], "o-", color="tab:red", markersize=4, linewidth=1.5,
                  label=f"closest points: {d_mm:.2f} mm" if names else None)

    draw(ax, True)
    ax.annotate(f"{d_mm:.2f} mm", w2.mean(axis=0), xytext=(12, 12), textcoords="offset points", color="tab:red",
                fontsize=9, arrowprops={"arrowstyle": "-", "color": "tab:red"})
    ax.set_aspect("equal")
    ax.autoscale_view()
    if view == "side":  # the region of the minimum: a metre or so about the closest points
        cx_, cy_ = w2.mean(axis=0)
        ax.set_xlim(cx_ - 1.5, cx_ + 1.5)
        ax.set_ylim(min(cy_ - 1.0, -0.2), max(cy_ + 1.0, 0.2))
    # a zoom on the closest points, so a gap of millimetres is seen
    half = max(5.0 * abs(env["min_clearance_m"]), 0.01)
    ins = ax.inset_axes((0.64, 0.04, 0.34, 0.34))
    draw(ins, False)
    c0 = w2.mean(axis=0)
    ins.set_xlim(c0[0] - half, c0[0] + half)
    ins.set_ylim(c0[1] - half, c0[1] + half)
    ins.set_aspect("equal")
    ins.set_xticks([])
    ins.set_yticks([])
    ins.set_title(f"zoom: {2e3 * half:.0f} mm across", fontsize=7)
    if view == "side":
        ins.invert_xaxis()
    if view == "side":
        ax.set_xlabel("station in the spent body's frame (m)")
        ax.set_ylabel(f"lateral offset toward azimuth {np.degrees(np.arctan2(u[1], u[0])):.1f} deg from +X (m)")
        ax.invert_xaxis()  # forward (smaller stations) to the right, the satellite ahead
    else:
        ax.set_xlabel("x (yaw axis) in the spent body's frame (m)")
        ax.set_ylabel("y (pitch axis) in the spent body's frame (m)")
    what = "side view" if view == "side" else "end view (along the roll axis)"
    _set_title(fig, ax, _title(report, f"envelopes at the minimum clearance, t = {env['min_clearance_time_s']:.4f} s: "
                               f"{what}", run_label))
    ax.legend(fontsize=8, loc="upper left")
    ax.grid(alpha=0.3)
    _plain_ticks(fig)
    return fig


def envelope_side(report: Report, case: Any, run_label: str | None = None) -> Figure:
    return envelope_view(report, case, "side", run_label)


def envelope_end(report: Report, case: Any, run_label: str | None = None) -> Figure:
    return envelope_view(report, case, "end", run_label)


#: Plots of a nominal run whose case has envelopes; each takes (report, case, run_label).
ENVELOPE_PLOTS: dict[str, Callable[..., Figure]] = {
    "envelope_clearance": lambda report, case, run_label=None: envelope_clearance(report, run_label),
    "envelope_side": envelope_side,
    "envelope_end": envelope_end,
}


def clearance_histogram(result: Report, run_label: str | None = None) -> Figure:
    """Monte Carlo histogram of the minimum envelope clearance (mm) with the margin drawn, the
    sample count and P(clearance <= margin) with its 95 % Clopper-Pearson upper bound stated."""
    h = result["histograms"]["min_clearance_m"]
    edges = [1e3 * e for e in h["edges"]]
    counts = h["counts"]
    cp = result.get("clearance_probability") or {}
    fig = Figure(figsize=(7.5, 4.4), layout="constrained")
    ax = fig.add_subplot()
    widths = [b - a for a, b in itertools.pairwise(edges)]
    n = cp.get("n", sum(counts))
    ax.bar(edges[:-1], counts, width=widths, align="edge", color="0.75", edgecolor="0.45", linewidth=0.5,
           label=f"Monte Carlo, n = {n} samples")
    if cp.get("margin_m") is not None:
        ax.axvline(1e3 * cp["margin_m"], color="tab:red", linestyle="--", linewidth=1.5,
                   label=f"margin {1e3 * cp['margin_m']:g} mm")
    ax.axvline(0.0, color="0.3", linewidth=0.8)
    notes = []
    if cp.get("probability") is not None:
        notes.append(f"P(clearance <= margin) = {cp['below']}/{cp['n']} = {cp['probability']:.3g}; "
                     f"95 % upper bound {cp['upper']:.3g} (Clopper-Pearson)")
    outside = h.get("underflow", 0) + h.get("overflow", 0)
    if outside:
        notes.append(f"{outside} sample{'s' if outside != 1 else ''} outside the bins (not drawn)")
    mc = (result.get("statistics") or {}).get("min_clearance_m") or {}
    marks = [1e3 * x for x in (mc.get("lower"), mc.get("upper")) if x is not None]
    if cp.get("margin_m") is not None:
        marks.append(1e3 * cp["margin_m"])
    lo, hi = _histogram_span(edges, counts, marks, [], False)
    ax.set_xlim(lo, hi)
    ax.set_ylim(0, 1.35 * max(max(counts, default=0), 1))
    if notes:
        ax.text(0.01, 0.97, "\n".join(notes), transform=ax.transAxes, va="top", fontsize=8,
                bbox={"facecolor": "white", "alpha": 0.85, "edgecolor": "none"})
    ax.set_xlabel("minimum clearance between the envelopes (mm)")
    ax.set_ylabel("samples per bin")
    _set_title(fig, ax, _title(result, "distribution of the minimum envelope clearance", run_label))
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(alpha=0.3)
    _plain_ticks(fig)
    return fig
