"""Short, readable summaries of results and runs for people at a terminal (``sepengine submit
--wait``, ``runs show``, ``analyze`` without ``--json``): status, method, samples and rejected draws,
the headline outputs with their bands, units and how each band was computed, the FOSM flags, the
requirement verdicts and the links.  Pure text from the result's JSON; the CLI prints it.
"""

from __future__ import annotations

import math
from typing import Any

from . import labels


def _fmt(x: Any, digits: int = 6) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:.{digits}g}" if math.isfinite(x) else str(x)
    return str(x)


HEADLINE = ("relative_velocity_m_s", "relative_distance_m", "gap_m", "body_rate_deg_s.ongoing",
            "body_rate_deg_s.spent")


def _unit(name: str) -> str:
    """The unit of an output key, from the one label table (``labels``)."""
    return labels.label(name).unit


def _headline(names: Any) -> list[str]:
    names = list(names)
    return [n for n in HEADLINE if n in names] + [n for n in names if n.startswith("clearance.") and n.endswith(".min_m")]


def result_summary(result: dict[str, Any]) -> list[str]:
    """A short human summary of an analysis result (``report``'s document): method and status,
    samples and rejected draws, the headline outputs with their bands, units and how the band was
    computed, and the FOSM flags.  What ``--json`` prints in full."""
    lines = [f"case {result.get('case')}   method {result.get('method')}   status {result.get('status')}"
             + (f" ({result['reason']})" if result.get("reason") else "")]
    method = result.get("method")
    if method == "design":
        return design_lines(result)
    if method == "nominal":
        m = result.get("metrics") or {}
        rates = m.get("body_rate_deg_s") or {}
        rows = [("relative_velocity_m_s", m.get("relative_velocity_m_s")), ("relative_distance_m", m.get("relative_distance_m")),
                ("gap_m", m.get("gap_m")), ("body_rate_deg_s.ongoing", rates.get("ongoing")),
                ("body_rate_deg_s.spent", rates.get("spent"))]
        rows += [(f"clearance.{n}.min_m", cp.get("min_m")) for n, cp in (m.get("critical_points") or {}).items()]
        for name, v in rows:
            lines.append(f"  {name:40s} {_fmt(v):>12s} {_unit(name)}")
        return lines + requirement_lines(result)
    stats = result.get("statistics") or {}
    fosm_rows = stats if method == "fosm" else ((result.get("fosm") or {}).get("statistics") or {})
    nominal = result.get("nominal") or {}
    if method == "montecarlo":
        rej = result.get("rejected") or {}
        count = rej.get("count", result.get("invalid_samples", 0)) or 0
        lines.append(f"samples {result.get('samples')} ({result.get('sampling')}, seed {result.get('seed')}): "
                     f"{result.get('valid_samples')} valid, {count} rejected"
                     + (f" ({100 * (rej.get('fraction') or 0.0):.2f} % of {rej.get('draws')} draws, policy "
                        f"{rej.get('policy')}: " + ", ".join(f"{k} {v}" for k, v in (rej.get('reasons') or {}).items())
                        + ")" if count else ""))
        if count:
            lines.append("  the statistics are of the parameter distribution truncated to physical bodies")
        failed = result.get("failed_samples") or {}
        if failed:
            lines.append("  failed to integrate: " + ", ".join(f"{k} {v}" for k, v in failed.items()))
    how = "Monte Carlo 0.135 %/99.865 % points" if method == "montecarlo" else "FOSM"
    lines.append(f"  {'output':40s} {'nominal':>11s} {'mean':>11s} {'lower':>11s} {'upper':>11s} unit    band ({how})")
    for name in _headline(stats):
        st = stats[name]
        band = "quantiles" if method == "montecarlo" else (
            "norm of Gaussian components" if st.get("band_method") == "norm_of_gaussian_components" else "E +- 3 sigma")
        if method == "fosm" and st.get("fosm_reliable") is False:
            band += "  [FOSM unreliable]"
        lines.append(f"  {name:40s} {_fmt(nominal.get(name), 5):>11s} {_fmt(st.get('mean'), 5):>11s} "
                     f"{_fmt(st.get('lower'), 5):>11s} {_fmt(st.get('upper'), 5):>11s} {_unit(name):7s} {band}")
    flagged = {n: r.get("fosm_caveat") for n, r in fosm_rows.items() if r.get("fosm_reliable") is False}
    if flagged:
        lines.append(f"FOSM flags ({len(flagged)} output{'s' if len(flagged) > 1 else ''}):")
        lines += [f"  {n}: {why}" for n, why in list(flagged.items())[:10]]
        if len(flagged) > 10:
            lines.append(f"  ... and {len(flagged) - 10} more (--json)")
    elif fosm_rows:
        lines.append("FOSM flags: none (every output passes the FOSM reliability checks)")
    return lines + requirement_lines(result)


def requirement_lines(result: dict[str, Any]) -> list[str]:
    """The verdicts of ``analysis.requirements`` (``sepengine.requirements``), one line each plus its note."""
    rows = result.get("requirements") or []
    if not rows:
        return []
    lines = [f"requirements ({len(rows)}):"]
    for v in rows:
        how = f"nominal {_fmt(v.get('nominal'), 5)}"
        f = v.get("fosm") or {}
        if f:
            b = _fmt(f.get("beta"), 4) if f.get("beta") is not None or f.get("beta_moments") is None else (
                f"beyond the draws (moments {_fmt(f.get('beta_moments'), 4)})")
            how = f"FOSM beta {b} (P {_fmt(f.get('probability'), 6)}: {f.get('verdict')})"
        mc = v.get("montecarlo") or {}
        if mc:
            ci = mc.get("interval") or [None, None]
            how += (f"; MC {mc.get('violations')}/{mc.get('n')} violate, p_viol in [{_fmt(ci[0], 3)}, {_fmt(ci[1], 3)}] "
                    f"vs {_fmt(mc.get('allowed_violation_probability'), 3)} at {100 * float(v.get('confidence') or 0):g} %")
        lines.append(f"  {str(v.get('verdict')).upper():9s} {v.get('name')}: {how}")
        if v.get("note"):
            lines.append(f"            {v['note']}")
    return lines


def design_lines(result: dict[str, Any]) -> list[str]:
    """The before/after table of a design result (``report.DesignReport``)."""
    obj = result.get("objective") or {}
    opt = result.get("optimizer") or {}
    lines = [f"design of case {result.get('case')}   status {result.get('status')}"
             + (f" ({result['reason']})" if result.get("reason") else ""),
             f"optimizer {opt.get('method')}: {opt.get('iterations')} iterations, {opt.get('evaluations')} cases, "
             f"{'converged' if opt.get('converged') else 'not converged'} ({opt.get('message')})",
             f"\n  {'':40s} {'before':>14s} {'closed form':>14s} {'after':>14s}",
             f"  {'objective ' + str(obj.get('output')):40s} {_fmt(obj.get('before')):>14s} "
             f"{_fmt(obj.get('closed_form')):>14s} {_fmt(obj.get('after')):>14s}"]
    nb, na = result.get("nominal_before") or {}, result.get("nominal_after") or {}
    for k in na:
        lines.append(f"  {'nominal ' + k:40s} {_fmt(nb.get(k)):>14s} {'':>14s} {_fmt(na.get(k)):>14s}")
    ver = result.get("verification") or {}
    before, after = ver.get("before") or {}, ver.get("after") or {}
    for k, row in (after.get("statistics") or {}).items():
        b = ((before.get("statistics") or {}).get(k) or {}).get("upper")
        lines.append(f"  {str(ver.get('method')) + ' upper ' + k:40s} {_fmt(b):>14s} {'':>14s} {_fmt(row.get('upper')):>14s}")
    old = {v.get("name"): v.get("verdict") for v in before.get("requirements") or []}
    for v in after.get("requirements") or []:
        lines.append(f"  {'requirement ' + str(v.get('name')):40s} {str(old.get(v.get('name'), '-')):>14s} {'':>14s} "
                     f"{str(v.get('verdict')):>14s}")
    arr = result.get("arrangement") or {}
    lines.append(f"\n  arrangement: {arr.get('count_before')} springs before, {arr.get('count')} after")
    lines.append(f"  {'spring':>6s} {'free':>5s} {'az before':>10s} {'az':>10s} {'k before':>12s} {'closed form':>12s} "
                 f"{'k':>12s}  catalogue")
    for sp in arr.get("springs") or []:
        lines.append(f"  {sp.get('index'):6d} {'yes' if sp.get('free') else 'no':>5s} {_fmt(sp.get('azimuth_deg_before'), 5):>10s} "
                     f"{_fmt(sp.get('azimuth_deg'), 5):>10s} {_fmt(sp.get('stiffness_n_per_m_before'), 6):>12s} "
                     f"{_fmt(sp.get('closed_form_n_per_m'), 6):>12s} {_fmt(sp.get('stiffness_n_per_m'), 6):>12s}  "
                     f"{sp.get('catalogue') or '-'}")
    lines += [""] + requirement_lines(result)
    if result.get("designed_case_id"):
        lines.append(f"designed case stored as {result['designed_case_id']}")
    return lines


def run_summary(run: dict[str, Any], server: str | None = None) -> list[str]:
    """A short summary of a run resource: id, status, progress or error, its result's summary
    and the links to the whole document, the report and the page."""
    lines = [f"run {run.get('id')}   {run.get('status')}   method {run.get('method')}   progress "
             f"{100 * float(run.get('progress') or 0.0):.0f} %"]
    err = run.get("error")
    if err:
        lines.append(f"error {err.get('code')}: {err.get('message')}")
    if run.get("result"):
        lines += result_summary(run["result"])
    base = (server or "").rstrip("/")
    rid = run.get("id")
    lines.append(f"links: {base}/v1/runs/{rid} (the whole document: --json)  {base}/v1/runs/{rid}/report  "
                 f"{base}/ui/runs/{rid}")
    return lines
