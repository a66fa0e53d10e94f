"""Plots of a run for people (matplotlib, Agg, no pyplot state): an edge module like the CLI.

Each function takes the JSON-ready report of ``run_nominal`` (with its ``timeseries``) and returns a
``matplotlib.figure.Figure``; ``render`` turns one into PNG or SVG bytes.  Axis labels carry units;
titles name the case.
"""

from __future__ import annotations

import io
from collections.abc import Callable
from typing import Any

from matplotlib.figure import Figure

Report = dict[str, Any]


def _title(report: Report, what: str, run_label: str | None) -> str:
    label = f" - run {run_label}" if run_label else ""
    return f"{report.get('case', 'case')}{label}: {what}"


def _release_line(ax, report: Report) -> None:
    t_rel = report.get("metrics", {}).get("release_time_s")
    if t_rel is not None:
        ax.axvline(t_rel, color="0.5", linestyle=":", linewidth=1, label="spring release")


def distance(report: Report, run_label: str | None = None) -> Figure:
    ts = report["timeseries"]
    fig = Figure(figsize=(7, 4.2), layout="constrained")
    ax = fig.add_subplot()
    d0 = ts["relative_distance_m"][0]
    ax.plot(ts["t_s"], [1e3 * (d - d0) for d in ts["relative_distance_m"]], label="d_R - d_R(0) (eq 20)")
    _release_line(ax, report)
    ax.set_xlabel("time since separation (s)")
    ax.set_ylabel("CG distance increase (mm)")
    ax.set_title(_title(report, "relative distance", run_label))
    ax.legend()
    ax.grid(alpha=0.3)
    return fig


def velocity(report: Report, run_label: str | None = None) -> Figure:
    ts = report["timeseries"]
    fig = Figure(figsize=(7, 4.2), layout="constrained")
    ax = fig.add_subplot()
    ax.plot(ts["t_s"], ts["relative_velocity_m_s"], label="v_R (eq 19)")
    _release_line(ax, report)
    ax.set_xlabel("time since separation (s)")
    ax.set_ylabel("relative velocity (m/s)")
    ax.set_title(_title(report, "relative velocity", run_label))
    ax.legend()
    ax.grid(alpha=0.3)
    return fig


def _per_body(report: Report, names: tuple[str, ...], unit: str, what: str, run_label: str | None) -> Figure:
    ts = report["timeseries"]
    fig = Figure(figsize=(8, 6), layout="constrained")
    axes = fig.subplots(len(names), 2, sharex=True, squeeze=False)
    for col, body in enumerate(("ongoing", "spent")):
        for row, name in enumerate(names):
            ax = axes[row][col]
            ax.plot(ts["t_s"], ts[f"{body}.{name}"])
            _release_line(ax, report)
            ax.set_ylabel(f"{name.split('_')[0]} ({unit})")
            ax.grid(alpha=0.3)
            if row == 0:
                ax.set_title(body)
        axes[-1][col].set_xlabel("time since separation (s)")
    fig.suptitle(_title(report, what, run_label))
    return fig


def body_rates(report: Report, run_label: str | None = None) -> Figure:
    return _per_body(report, ("r_deg_s", "q_deg_s", "p_deg_s"), "deg/s", "body rates (body axes)", run_label)


def attitude(report: Report, run_label: str | None = None) -> Figure:
    return _per_body(report, ("psi_deg", "theta_deg", "phi_deg"), "deg", "attitude w.r.t. LPI", run_label)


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
    ax.set_xlabel("time since separation (s)")
    ax.set_ylabel("distance between critical points (mm)")
    ax.set_title(_title(report, "critical-point clearance (minimum marked)", run_label))
    if pairs:
        ax.legend()
    ax.grid(alpha=0.3)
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
