"""The ``sepengine`` command line: the package's edge (files, terminal, exit codes).

Exit codes a pipeline can act on: 0 success, 2 bad input (or a request the server refused),
3 the run failed (numerically, or it was cancelled), 4 the server is unreachable, 5 a design
(``sepengine design``) whose verification does not meet every requirement (the new case is still
written).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any, NoReturn

import yaml
from pydantic import ValidationError

from . import __version__
from .summary import _fmt, design_lines, requirement_lines, result_summary, run_summary  # noqa: F401 - re-exported

EXIT_OK, EXIT_BAD_INPUT, EXIT_RUN_FAILED, EXIT_UNREACHABLE = 0, 2, 3, 4
#: ``sepengine design``: the designed case's verification does not meet every requirement.
EXIT_NOT_MET = 5


class BadInput(Exception):
    """Input the CLI refuses; the message names the field."""


def format_validation_error(err: ValidationError) -> str:
    """One line naming each problem's field path and reason."""
    from .case import validation_problems

    return "; ".join(f"{p['field']}: {p['reason']}" for p in validation_problems(err))


def load_document(source: str) -> Any:
    """A JSON or YAML document from a path, or from stdin for ``-``."""
    try:
        text = sys.stdin.read() if source == "-" else Path(source).read_text(encoding="utf-8")
    except OSError as exc:
        raise BadInput(f"{source}: cannot read ({exc.strerror})") from exc
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        try:
            return yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise BadInput(f"{source}: neither valid JSON nor YAML ({str(exc).splitlines()[0]})") from exc


def read_mesh_file(path: Path) -> tuple[list[list[float]], list[list[int]]]:
    """(vertices, faces) of an STL (ASCII or binary) or OBJ file, vertices deduplicated.  The file's
    coordinates are the case's (x_m, y_m, station_m) in metres, like an inline mesh's."""
    import struct

    import numpy as np

    data = path.read_bytes()
    suffix = path.suffix.lower()
    tris: list[list[float]] = []
    if suffix == ".obj":
        verts, faces = [], []
        for line in data.decode("utf-8", "replace").splitlines():
            parts = line.split()
            if parts and parts[0] == "v":
                verts.append([float(x) for x in parts[1:4]])
            elif parts and parts[0] == "f":
                idx = [int(p.split("/")[0]) for p in parts[1:]]
                idx = [i - 1 if i > 0 else len(verts) + i for i in idx]
                faces += [[idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1)]  # fan
        return verts, faces
    if suffix != ".stl":
        raise BadInput(f"{path}: a mesh file must be .stl or .obj")
    if data[:5].lower() == b"solid" and b"facet" in data[:1024]:
        vs = [[float(x) for x in line.split()[1:4]] for line in data.decode("ascii", "replace").splitlines()
              if line.strip().startswith("vertex")]
        tris = vs
    else:
        (n,) = struct.unpack_from("<I", data, 80)
        if len(data) < 84 + 50 * n:
            raise BadInput(f"{path}: a truncated binary STL ({n} triangles announced)")
        for i in range(n):
            f = struct.unpack_from("<12f", data, 84 + 50 * i)
            tris += [list(f[3:6]), list(f[6:9]), list(f[9:12])]
    pts = np.asarray(tris, dtype=float).reshape(-1, 3)
    uniq, inverse = np.unique(pts, axis=0, return_inverse=True)
    return uniq.tolist(), inverse.reshape(-1, 3).tolist()


def _resolve_mesh_files(doc: dict, base: Path) -> None:
    """Meshes given as ``{"kind": "mesh", "file": "x.stl"}``: read here, relative to the case file
    (the engine and the service take inline meshes only)."""
    for body in ((doc.get("bodies") or {}).values() if isinstance(doc.get("bodies"), dict) else ()):
        for shape in (body.get("envelope") or []) if isinstance(body, dict) else []:
            if isinstance(shape, dict) and shape.get("kind") == "mesh" and "file" in shape:
                path = base / str(shape.pop("file"))
                try:
                    shape["vertices_m"], shape["faces"] = read_mesh_file(path)
                except (OSError, ValueError, IndexError) as exc:
                    raise BadInput(f"{path}: cannot read the mesh ({exc})") from exc


def load_case(source: str):  # -> SeparationCase
    from .case import SeparationCase

    doc = load_document(source)
    if not isinstance(doc, dict):
        raise BadInput(f"{source}: a case must be a JSON/YAML object")
    _resolve_mesh_files(doc, Path(source).parent if source != "-" else Path.cwd())
    try:
        return SeparationCase.model_validate(doc)
    except ValidationError as exc:
        raise BadInput(format_validation_error(exc)) from exc


def load_requirements(source: str | None) -> list[Any]:
    """``--requirements FILE``: a JSON/YAML list of requirement objects (``case.Requirement``), or
    an object holding one under ``requirements``; [] when not given."""
    if source is None:
        return []
    doc = load_document(source)
    if isinstance(doc, dict) and "requirements" in doc:
        doc = doc["requirements"]
    if not isinstance(doc, list):
        raise BadInput(f"{source}: requirements must be a JSON/YAML list of {{output, min?, max?, probability?, "
                       "confidence?, name?}} objects")
    return doc


def _json(obj: Any) -> str:
    return json.dumps(obj, indent=2, allow_nan=False)


def _print_run(report: dict[str, Any]) -> None:
    m = report["metrics"]
    print(f"case {report['case']}   status {report['status']}" + (f" ({report['reason']})" if report["reason"] else ""))
    eng = report["engine"]
    print(f"spring model {eng['spring_model']}, step {eng['step']} quarter periods, {eng['steps']} steps")
    rows = [
        ("quarter period", m["quarter_period_s"], "s"),
        ("release time", m["release_time_s"], "s"),
        ("relative velocity v_R (eq 19)", m["relative_velocity_m_s"], "m/s"),
        ("relative distance d_R (eq 20)", m["relative_distance_m"], "m"),
        ("initial CG distance", m["initial_distance_m"], "m"),
        ("gap at release", m["gap_m"], "m"),
        ("|omega| ongoing (eq 18)", m["body_rate_deg_s"]["ongoing"], "deg/s"),
        ("|omega| spent (eq 18)", m["body_rate_deg_s"]["spent"], "deg/s"),
    ]
    for label, val, unit in rows:
        print(f"  {label:32s} {_fmt(val):>14s} {unit}")
    for name, cp in m.get("critical_points", {}).items():
        print(f"  clearance {name:22s} min {_fmt(cp['min_m'])} m at {_fmt(cp['min_time_s'])} s")
    print(f"\n  {'dof':12s} {'ongoing':>14s} {'spent':>14s}   (CBI frame; rates body axes; angles w.r.t. LPI)")
    fs = report["final_state"]
    for k in fs["ongoing"]:
        print(f"  {k:12s} {_fmt(fs['ongoing'][k]):>14s} {_fmt(fs['spent'][k]):>14s}")


# ----------------------------------------------------------------------------- run summaries
#: The outputs a summary leads with (critical-pair clearances follow).
def _cmd_example(args: argparse.Namespace) -> int:
    from .examples import EXAMPLES

    if args.list:
        width = max(len(n) for n in EXAMPLES)
        for name in sorted(EXAMPLES):  # one line each (a docstring may wrap), names aligned
            print(f"{name:{width}s}  {' '.join((EXAMPLES[name].__doc__ or '').split())}")
        return EXIT_OK
    if args.name is None:
        raise BadInput(f"name: give an example name or --list (known: {', '.join(sorted(EXAMPLES))})")
    if args.name not in EXAMPLES:
        raise BadInput(f"name: unknown example {args.name!r} (known: {', '.join(sorted(EXAMPLES))})")
    print(_json(EXAMPLES[args.name]().model_dump(mode="json")))
    return EXIT_OK


def _write_timeseries(path: str, ts: dict[str, list[float]]) -> None:
    cols = list(ts)
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(",".join(cols) + "\n")
        for row in zip(*(ts[c] for c in cols)):
            fh.write(",".join(repr(v) for v in row) + "\n")


def _cmd_run(args: argparse.Namespace) -> int:
    from .nominal import run_nominal

    case = load_case(args.case)
    try:
        report = run_nominal(case, history=bool(args.timeseries or args.plots))
    except ValueError as exc:
        raise BadInput(str(exc)) from exc
    if args.plots and "timeseries" in report:
        from .plots import RUN_PLOTS, render

        out_dir = Path(args.plots)
        out_dir.mkdir(parents=True, exist_ok=True)
        for name, make in RUN_PLOTS.items():
            (out_dir / f"{name}.png").write_bytes(render(make(report), "png"))
        if "min_clearance_state" in report:
            from .plots import ENVELOPE_PLOTS

            for name, draw in ENVELOPE_PLOTS.items():
                (out_dir / f"{name}.png").write_bytes(render(draw(report, case), "png"))
    ts = report.pop("timeseries", None)
    if args.timeseries and ts is not None:
        _write_timeseries(args.timeseries, ts)
    if args.json:
        print(_json(report))
    else:
        _print_run(report)
    return EXIT_OK if report["status"] == "ok" else EXIT_RUN_FAILED


def _cmd_converge(args: argparse.Namespace) -> int:
    from . import layout as L
    from .convergence import convergence_study

    case = load_case(args.case)
    study = convergence_study(case, tuple(args.steps)) if args.steps else convergence_study(case)
    if args.json:
        print(_json(study))
        return EXIT_OK
    print(f"case {study['case']}   spring model {study['spring_model']}   reference step {study['reference_step']:g}")
    names = [f"ongoing.{d}" for d in L.DOF_NAMES]
    short = [d.rsplit("_", 2)[0] if d.endswith("_m_s") or d.endswith("_deg_s") else d.rsplit("_", 1)[0]
             for d in L.DOF_NAMES]
    print("ongoing body at release (the paper's Table 3)")
    print(f"{'step':>8s} {'steps':>6s} " + " ".join(f"{c:>10s}" for c in short) + f" {'max error':>10s}")
    for row in study["steps"]:
        q = row["quantities"]
        vals = " ".join(f"{_fmt(q.get(n), 6):>10s}" for n in names)
        print(f"{row['step']:>8g} {row['n_steps']:>6d} {vals} {_fmt(row.get('max_error'), 2):>10s}")
    print(f"observed order: {study.get('observed_order')}")
    print(f"largest step meeting {study['target']:g}: {study.get('largest_step_meeting_target')}")
    return EXIT_OK


class _Progress:
    """A one-line progress bar on stderr, drawn only when stderr is a terminal."""

    def __init__(self) -> None:
        self.enabled = sys.stderr.isatty()

    def __call__(self, fraction: float) -> None:
        if self.enabled:
            n = int(40 * max(0.0, min(1.0, fraction)))
            sys.stderr.write(f"\r[{'#' * n}{'.' * (40 - n)}] {100 * fraction:5.1f}%")
            sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


def _cmd_analyze(args: argparse.Namespace) -> int:
    from .analysis import AnalysisSpec, run_analysis

    case = load_case(args.case)
    try:
        spec = AnalysisSpec(method=args.method, samples=args.samples, seed=args.seed, sampling=args.sampling,
                            invalid_samples=args.invalid_samples, history=False,
                            requirements=load_requirements(args.requirements))
    except ValidationError as exc:
        raise BadInput(format_validation_error(exc)) from exc
    from .fosm import output_names
    from .requirements import check_outputs

    for i, reason in check_outputs(output_names(case), spec.requirements):
        raise BadInput(f"--requirements: requirements.{i}.output: {reason}")
    bar = _Progress()
    try:
        result = run_analysis(case, spec, progress=bar)
    finally:
        bar.close()
    if args.samples_csv:
        if spec.method != "montecarlo":
            raise BadInput("--samples-csv: only a Monte Carlo analysis has samples")
        _write_samples(args.samples_csv, case, result)
    if args.json:
        print(_json(result))
    else:
        print("\n".join(result_summary(result)))
        for name in ("body_rate_deg_s.ongoing", "body_rate_deg_s.spent", "relative_velocity_m_s"):
            ranked = result.get("sensitivity", {}).get(name)
            if ranked:
                top = ", ".join(f"{r['parameter']} {100 * r['variance_share']:.1f}%" for r in ranked[:3])
                print(f"  drivers of {name}: {top}")
    return EXIT_OK if result.get("status") == "ok" else EXIT_RUN_FAILED


def load_study(source: str):  # -> study.StudySpec
    """``STUDY.yaml``: a JSON/YAML study object (``study.StudySpec``)."""
    from .study import StudySpec

    doc = load_document(source)
    if not isinstance(doc, dict):
        raise BadInput(f"{source}: a study must be a JSON/YAML object")
    try:
        return StudySpec.model_validate(doc)
    except ValidationError as exc:
        raise BadInput(f"{source}: " + format_validation_error(exc)) from exc


def _print_study(result: Any, case: Any) -> None:
    from .study import objective_key, study_table

    spec, summary = result.spec, result.summary
    a = spec.analysis
    print(f"case {case.name}   study {spec.name}   {spec.design} design, {spec.size} points, seed {spec.seed}   "
          f"{a.method} at each point" + (f" ({a.samples} samples, seed {a.seed})" if a.method == "montecarlo" else ""))
    print("points: " + ", ".join(f"{n} {s}" for s, n in summary["status"].items())
          + ("   verdicts: " + ", ".join(f"{n} {v}" for v, n in summary["verdicts"].items()) if summary["verdicts"] else ""))
    key, sense = objective_key(spec)
    headers = {c.key: c.header for c in study_table(spec, result.rows, case)}
    head = ["point", *(headers.get(p, p) for p in spec.paths), headers.get(key, key), "verdict", "status"]
    widths = [max(len(h), 12) for h in head]
    print("  ".join(f"{h:>{w}s}" for h, w in zip(head, widths)))
    for r in result.rows:
        cells = [str(r["point"]), *(_fmt(r[p]) for p in spec.paths), _fmt(r.get(key)), str(r.get("verdict") or "-"),
                 r["status"] + (f" ({r['reason']})" if r["status"] != "ok" and r.get("reason") else "")]
        print("  ".join(f"{c:>{w}s}" for c, w in zip(cells, widths)))
    best = summary["best"]
    if best is None:
        print("best point: none (no point ran)")
    else:
        vals = ", ".join(f"{p} = {_fmt(v)}" for p, v in best["values"].items())
        print(f"best point ({sense} of {headers.get(key, key)}): {best['point']}: {vals}; {_fmt(best['value'])}, "
              f"verdict {best['verdict']}")


def _cmd_study(args: argparse.Namespace) -> int:
    """A design study run point by point in this process.  Exit 0 when it ran (points that do
    not meet a requirement, or that fail, are rows of the table), 3 when no point ran (every
    point failed, or the study was cancelled), 2 on bad input."""
    # --server URL (the service's study queue): a remote study submits the same StudySpec and
    # reads the same rows back, so the printing below is shared.
    from . import study as S

    case = load_case(args.case)
    spec = load_study(args.study)
    if args.server:
        return _remote(lambda a: _study_remote(a, case, spec))(args)
    try:
        S.check_study(case, spec)
    except S.StudyError as exc:
        raise BadInput(f"{args.study}: {exc}") from exc
    bar = _Progress()
    try:
        result = S.run_study(case, spec, progress=bar)
    finally:
        bar.close()
    if args.csv:
        Path(args.csv).write_text(S.table_csv(spec, result.rows, case), encoding="utf-8")
    if args.plots:
        from .plots import render, study_figures

        out_dir = Path(args.plots)
        out_dir.mkdir(parents=True, exist_ok=True)
        for name, fig in study_figures(spec, result.rows, case.name).items():
            (out_dir / f"{name}.png").write_bytes(render(fig, "png"))
    if args.json:
        print(_json(result.to_json()))
    else:
        _print_study(result, case)
    ran = result.summary["status"].get("ok", 0)
    return EXIT_OK if ran and not result.cancelled else EXIT_RUN_FAILED


def _study_remote(args: argparse.Namespace, case: Any, spec: Any) -> int:
    """``sepengine study CASE STUDY.yaml --server URL``: the points run as jobs of the server's
    queue; waits for the study, then prints (or writes) the server's table and plots exactly as
    the local mode does.  Exit codes as ``submit --wait``: 0 when some point ran and the study
    was not cancelled, 3 when none ran or it was cancelled, 2 for a study the server refused
    (422 naming the field), 4 when the server is unreachable."""
    import numpy as np

    from . import study as S

    with _client(args) as c:
        out = c.submit_study(spec, case=case, idempotency_key=args.idempotency_key, labels=dict(args.label or ()),
                             callback_url=args.callback_url, wait=not args.no_wait, progress=not args.no_wait)
        if args.no_wait:
            print(out["id"])
            return EXIT_OK
        table = c.study_table(out["id"])
        assert isinstance(table, dict)
        if args.csv:
            text = c.study_table(out["id"], "csv")
            Path(args.csv).write_text(str(text), encoding="utf-8")
        if args.plots:
            out_dir = Path(args.plots)
            out_dir.mkdir(parents=True, exist_ok=True)
            names = [n for n in ("feasibility",) if spec.analysis.requirements and len(spec.variables) >= 2]
            outs = dict.fromkeys([r.output for r in spec.analysis.requirements] + S.table_outputs(spec))
            names += [f"response.{o}" for o in outs]
            for name in names:  # the local mode's file names: feasibility.png, response_<output>.png
                data = c.study_plot(out["id"], name, "png")
                (out_dir / f"{name.replace('response.', 'response_', 1)}.png").write_bytes(data)
    served = S.StudySpec.model_validate(out["study"])
    values = np.array([[p["values"][k] for k in served.paths] for p in out["point_runs"]], dtype=float)
    result = S.StudyResult(spec=served, points=values, rows=table["rows"], summary=table["summary"],
                           cancelled=out["status"] == "cancelled")
    if args.json:
        print(_json({**result.to_json(), "id": out["id"], "status": out["status"],
                     "runs": [p["run_id"] for p in out["point_runs"]]}))
    else:
        print(f"study {out['id']} on {args.server}: {out['status']}")
        _print_study(result, case)
    ran = table["summary"]["status"].get("ok", 0)
    return EXIT_OK if ran and not result.cancelled else EXIT_RUN_FAILED


def _client(args: argparse.Namespace):
    from .client import Client

    return Client(args.server, api_key=args.api_key)


def _remote(fn):
    """Map the client's errors onto the CLI's exit codes."""

    def wrapped(args: argparse.Namespace) -> int:
        from .client import ApiError, RunTimeout, Unreachable

        try:
            return fn(args)
        except Unreachable as exc:
            print(f"sepengine: server unreachable: {exc}", file=sys.stderr)
            return EXIT_UNREACHABLE
        except ApiError as exc:
            print(f"sepengine: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT if 400 <= exc.status < 500 else EXIT_RUN_FAILED
        except RunTimeout as exc:
            print(f"sepengine: {exc}", file=sys.stderr)
            return EXIT_RUN_FAILED

    return wrapped


def _run_exit(run: dict[str, Any]) -> int:
    if run["status"] in ("failed", "cancelled"):
        return EXIT_RUN_FAILED
    result = run.get("result") or {}
    return EXIT_RUN_FAILED if result.get("status") not in (None, "ok") else EXIT_OK


@_remote
def _cmd_submit(args: argparse.Namespace) -> int:
    case = load_case(args.case)
    analysis: dict[str, Any] = {"method": args.method}
    if args.samples is not None:
        analysis["samples"] = args.samples
    if args.seed is not None:
        analysis["seed"] = args.seed
    if args.invalid_samples is not None:
        analysis["invalid_samples"] = args.invalid_samples
    if args.requirements is not None:
        analysis["requirements"] = load_requirements(args.requirements)
    with _client(args) as c:
        run = c.submit(case=case, analysis=analysis, idempotency_key=args.idempotency_key, wait=args.wait,
                       progress=args.wait, labels=dict(args.label or ()), callback_url=args.callback_url)
    if args.json:
        print(_json(run))
    elif args.wait:
        print("\n".join(run_summary(run, args.server)))
    else:
        print(run["id"])
    return _run_exit(run) if args.wait else EXIT_OK


@_remote
def _cmd_runs_list(args: argparse.Namespace) -> int:
    with _client(args) as c:
        page = c.list_runs(status=args.status, method=args.method, case_id=args.case_id, limit=args.limit,
                           labels=dict(args.label or ()))
    if args.json:
        print(_json(page))
        return EXIT_OK
    print(f"{'id':36s} {'method':10s} {'status':10s} {'progress':>8s} {'max rate':>10s} {'v_R':>10s}")
    for r in page["items"]:
        print(f"{r['id']:36s} {r['method']:10s} {r['status']:10s} {r['progress']:8.2f} "
              f"{_fmt(r.get('max_body_rate_deg_s')):>10s} {_fmt(r.get('relative_velocity_m_s')):>10s}")
    return EXIT_OK


@_remote
def _cmd_runs_show(args: argparse.Namespace) -> int:
    with _client(args) as c:
        run = c.get_run(args.id)
    print(_json(run) if args.json else "\n".join(run_summary(run, args.server)))
    return _run_exit(run) if run["status"] in ("failed", "cancelled", "succeeded") else EXIT_OK


@_remote
def _cmd_compare(args: argparse.Namespace) -> int:
    with _client(args) as c:
        cmp = c.compare(args.ids)
    if args.json:
        print(_json(cmp))
        return EXIT_OK
    print("case differences:")
    for d in cmp["case_differences"]:
        print(f"  {d['path']:50s} " + "  ".join(_fmt(v) for v in d["values"]))
    print("results (value, then relative difference to the first run):")
    for m in cmp["metrics"]:
        if any(v not in (None, 0.0) for v in m["abs_diff"][1:]):
            rel = "  ".join("-" if r is None else f"{100 * r:+.2f}%" for r in m["rel_diff"][1:])
            print(f"  {m['path']:50s} {_fmt(m['values'][0]):>12s}  {rel}")
    return EXIT_OK


@_remote
def _cmd_cases_push(args: argparse.Namespace) -> int:
    case = load_case(args.case)
    with _client(args) as c:
        out = c.push_case(case, parent_id=args.parent, labels=dict(args.label or ()))
    print(out["id"])
    return EXIT_OK


def _label(text: str) -> tuple[str, str]:
    """``--label key=value``: the key ends at the first ``=`` (the server checks the rest)."""
    key, eq, value = text.partition("=")
    if not eq or not key:
        raise argparse.ArgumentTypeError(f"{text!r} is not key=value")
    return key, value


def _add_label(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--label", action="append", type=_label, metavar="KEY=VALUE", help=what + " (repeatable)")


def _add_remote(p: argparse.ArgumentParser) -> None:
    import os

    p.add_argument("--server", default=os.environ.get("SEP_SERVER", "http://127.0.0.1:8000"),
                   help="service base URL (default $SEP_SERVER or http://127.0.0.1:8000)")
    p.add_argument("--api-key", default=os.environ.get("SEP_API_KEY"), help="API key (default $SEP_API_KEY)")


def _write_samples(path: str, case: Any, result: dict[str, Any]) -> None:
    """Every sample of a Monte Carlo result, regenerated block by block from its seed (bounded
    memory), as CSV."""
    import csv

    from . import statistics

    plan = statistics.plan_montecarlo(case, int(result["samples"]), int(result["seed"]), result["sampling"],
                                      invalid_samples=(result.get("rejected") or {}).get("policy", "reject"))
    with open(path, "w", encoding="utf-8", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        for k in range(plan.blocks):
            lo, hi = plan.block_range(k)
            cols = statistics.sample_table(plan, lo, hi - lo)
            if k == 0:
                w.writerow(list(cols))
            w.writerows(zip(*cols.values()))


# ----------------------------------------------------------------------------- design

#: Keys of a DESIGN.yaml that belong to the analysis (the rest is the ``analysis.design`` object).
_DESIGN_ANALYSIS_KEYS = ("requirements", "samples", "seed", "sampling", "invalid_samples")


def load_design(source: str) -> dict[str, Any]:
    """A DESIGN.yaml: the ``DesignSpec`` fields (objective, stiffness, azimuths, counts,
    free_springs, start, max_iterations, verify) and the analysis's requirements, samples, seed,
    sampling, invalid_samples at the top level (or the design under ``design``); returns the
    ``analysis`` object of a design run."""
    doc = load_document(source)
    if doc is None:
        doc = {}
    if not isinstance(doc, dict):
        raise BadInput(f"{source}: a design must be a JSON/YAML object")
    analysis: dict[str, Any] = {"method": "design", "history": False}
    analysis.update({k: doc[k] for k in _DESIGN_ANALYSIS_KEYS if k in doc})
    rest = {k: v for k, v in doc.items() if k not in _DESIGN_ANALYSIS_KEYS}
    analysis["design"] = rest.pop("design") if "design" in rest and len(rest) == 1 else rest
    from .analysis import AnalysisSpec

    try:
        AnalysisSpec.model_validate(analysis)
    except ValidationError as exc:
        raise BadInput(format_validation_error(exc)) from exc
    return analysis


def _write_case(path: str, case: dict[str, Any]) -> None:
    text = _json(case) + "\n" if path.endswith(".json") else yaml.safe_dump(case, sort_keys=False)
    Path(path).write_text(text, encoding="utf-8")


def _design_exit(result: dict[str, Any]) -> int:
    if result.get("status") != "ok":
        return EXIT_RUN_FAILED
    return EXIT_NOT_MET if result.get("met") is False else EXIT_OK


def _cmd_design(args: argparse.Namespace) -> int:
    import os

    args.api_key = args.api_key or os.environ.get("SEP_API_KEY")
    case = load_case(args.case)
    analysis = load_design(args.design)
    if args.server:
        args.design_case, args.design_analysis = case, analysis
        return int(_design_remote(args))
    from .analysis import AnalysisSpec, run_analysis
    from .design import check_design

    spec = AnalysisSpec.model_validate(analysis)
    for field, reason in check_design(case, spec):
        raise BadInput(f"{args.design}: design.{field}: {reason}")
    from .fosm import output_names
    from .requirements import check_outputs

    for i, reason in check_outputs(output_names(case), spec.requirements):
        raise BadInput(f"{args.design}: requirements.{i}.output: {reason}")
    bar = _Progress()
    try:
        result = run_analysis(case, spec, progress=bar)
    finally:
        bar.close()
    return _design_done(args, result, result.get("designed_case"))


@_remote
def _design_remote(args: argparse.Namespace) -> int:
    case, analysis = args.design_case, args.design_analysis
    with _client(args) as c:
        run = c.submit(case=case, analysis=analysis, wait=True, progress=not args.json)
        if run["status"] != "succeeded":
            if args.json:
                print(_json(run))
            else:
                print("\n".join(run_summary(run, args.server)))
            return EXIT_RUN_FAILED
        child = c.get_case(run["designed_case_id"])["case"] if run.get("designed_case_id") else None
    return _design_done(args, run["result"] or {}, child, run)


def _design_done(args: argparse.Namespace, result: dict[str, Any], designed: dict[str, Any] | None,
                 run: dict[str, Any] | None = None) -> int:
    if args.out and designed is not None:
        _write_case(args.out, designed)
    if args.json:
        print(_json(run if run is not None else result))
    else:
        print("\n".join(design_lines(result)))
        if args.out and designed is not None:
            print(f"designed case written to {args.out}")
    return _design_exit(result)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: {message}\n")


def _cmd_warm_up(args: argparse.Namespace) -> int:
    """The same warm-up a worker runs first (``app.warmup``, which needs only the engine): after
    it, the first run of a process loads the kernels instead of compiling them."""
    import logging

    from app.warmup import main

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s", stream=sys.stderr)
    return main(args.jobs)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="sepengine", description="Separation dynamics of spring-driven separation (Jeyakumar & Nageswara Rao 2006).")
    p.add_argument("--version", action="version", version=f"sepengine {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    s = sub.add_parser("example", help="print a built-in case as JSON")
    s.add_argument("name", nargs="?", help="example name, e.g. jeyakumar2006")
    s.add_argument("--list", action="store_true", help="list the built-in examples")
    s.set_defaults(func=_cmd_example)

    s = sub.add_parser("run", help="run the nominal case")
    s.add_argument("case", help="case file (JSON or YAML), or - for stdin")
    s.add_argument("--json", action="store_true", help="print the result as JSON")
    s.add_argument("--timeseries", metavar="CSV", help="write the decimated time history to this CSV file")
    s.add_argument("--plots", metavar="DIR", help="write PNG plots of the time histories into DIR")
    s.set_defaults(func=_cmd_run)

    s = sub.add_parser("converge", help="step-size convergence study (the paper's Table 3)")
    s.add_argument("case")
    s.add_argument("--json", action="store_true")
    s.add_argument("--steps", type=float, nargs="+", help="steps in quarter periods (default 0.1 0.01 0.001 ...)")
    s.set_defaults(func=_cmd_converge)

    s = sub.add_parser("analyze", help="tolerance analysis: FOSM (eqs 21-22) or Monte Carlo")
    s.add_argument("case")
    s.add_argument("--method", choices=("fosm", "montecarlo"), default="fosm")
    s.add_argument("--samples", type=int, default=10_000)
    s.add_argument("--seed", type=int, default=None)
    s.add_argument("--sampling", choices=("random", "lhs"), default="random")
    s.add_argument("--invalid-samples", choices=("reject", "resample"), default="reject",
                   help="Monte Carlo draws of impossible bodies: drop them or draw replacements")
    s.add_argument("--samples-csv", metavar="CSV", help="write every Monte Carlo sample (inputs and outputs) to CSV")
    s.add_argument("--requirements", metavar="FILE", help="JSON/YAML list of requirements {output, min, max, "
                   "probability, confidence, name} to judge (docs/statistics.md, Requirements)")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=_cmd_analyze)

    s = sub.add_parser("study", help="design study: the case analysed at the points of a grid, Latin hypercube or "
                       "Sobol design (docs/statistics.md, Design studies)")
    s.add_argument("case", help="case file (JSON or YAML)")
    s.add_argument("study", help="study file (JSON or YAML): variables, design, points/levels, seed, analysis")
    s.add_argument("--json", action="store_true", help="print the study, its points, rows and summary as JSON")
    s.add_argument("--csv", metavar="CSV", help="write the table (a row per point) to this CSV file")
    s.add_argument("--plots", metavar="DIR", help="write PNG response plots and the feasibility map into DIR")
    s.add_argument("--server", default=None, metavar="URL",
                   help="run the study on this service (its points are jobs of the server's queue) instead of here")
    s.add_argument("--api-key", default=os.environ.get("SEP_API_KEY"), help="API key (default $SEP_API_KEY)")
    s.add_argument("--idempotency-key", help="--server: retry-safe key (default: a fresh one)")
    _add_label(s, "--server: a label of the study")
    s.add_argument("--callback-url", help="--server: completion webhook, POSTed (signed) once the study ends")
    s.add_argument("--no-wait", action="store_true", help="--server: print the study id and return at once")
    s.set_defaults(func=_cmd_study)

    s = sub.add_parser("design", help="design the spring arrangement (stiffness, azimuths, count) against the "
                       "tip-off and the requirements, verified by Monte Carlo or FOSM")
    s.add_argument("case", help="case file (JSON or YAML)")
    s.add_argument("design", help="design file (JSON or YAML): objective, stiffness, azimuths, counts, free_springs, "
                   "verify, and the requirements, samples, seed (docs/statistics.md, Design)")
    s.add_argument("--out", metavar="NEW_CASE", help="write the designed case here (YAML, or JSON for .json)")
    s.add_argument("--json", action="store_true", help="print the result (with --server: the run) as JSON")
    s.add_argument("--server", default=None, help="run the design on this server (a design run; the new case "
                   "version is stored there) instead of here")
    s.add_argument("--api-key", default=None, help="API key (default $SEP_API_KEY)")
    s.set_defaults(func=_cmd_design)

    s = sub.add_parser("submit", help="submit a run to a server")
    s.add_argument("case")
    s.add_argument("--method", choices=("nominal", "fosm", "montecarlo"), default="nominal")
    s.add_argument("--samples", type=int)
    s.add_argument("--seed", type=int)
    s.add_argument("--idempotency-key", help="retry-safe key (default: a fresh one)")
    s.add_argument("--invalid-samples", choices=("reject", "resample"))
    s.add_argument("--requirements", metavar="FILE", help="JSON/YAML list of requirements to judge")
    _add_label(s, "a label of the run")
    s.add_argument("--callback-url", help="completion webhook: POSTed (signed) once the run ends")
    s.add_argument("--wait", action="store_true", help="wait for the run and print a summary")
    s.add_argument("--json", action="store_true", help="print the whole run document as JSON")
    _add_remote(s)
    s.set_defaults(func=_cmd_submit)

    runs = sub.add_parser("runs", help="list or show runs on a server")
    rs = runs.add_subparsers(dest="runs_command", required=True, parser_class=_Parser)
    s = rs.add_parser("list")
    s.add_argument("--status")
    s.add_argument("--method")
    s.add_argument("--case-id")
    _add_label(s, "only runs with this label; every given one must match")
    s.add_argument("--limit", type=int, default=50)
    s.add_argument("--json", action="store_true")
    _add_remote(s)
    s.set_defaults(func=_cmd_runs_list)
    s = rs.add_parser("show")
    s.add_argument("id")
    s.add_argument("--json", action="store_true", help="print the whole run document as JSON")
    _add_remote(s)
    s.set_defaults(func=_cmd_runs_show)

    s = sub.add_parser("compare", help="compare two or more runs on a server")
    s.add_argument("ids", nargs="+")
    s.add_argument("--json", action="store_true")
    _add_remote(s)
    s.set_defaults(func=_cmd_compare)

    cases = sub.add_parser("cases", help="store cases on a server")
    cs = cases.add_subparsers(dest="cases_command", required=True, parser_class=_Parser)
    s = cs.add_parser("push")
    s.add_argument("case")
    s.add_argument("--parent", help="id of the case this one is a new version of")
    _add_label(s, "a label of the case")
    _add_remote(s)
    s.set_defaults(func=_cmd_cases_push)

    s = sub.add_parser("warm-up", help="compile the engine's kernels into numba's cache (once per installation; "
                       "in one process per core, at most one per kernel)")
    s.add_argument("--jobs", type=int, help="processes to compile in (default: one per core)")
    s.set_defaults(func=_cmd_warm_up)

    try:
        from app.cli import register  # the service's commands: serve, worker, ...
    except ImportError:
        pass
    else:
        register(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except BadInput as exc:
        print(f"sepengine: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except BrokenPipeError:
        return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
