"""The command line: the paper's case end to end, JSON shapes, and exit codes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from sepengine import layout as L
from sepengine.cli import main
from sepengine.nominal import run_nominal


def _cli(*args: str, stdin: str | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "sepengine.cli", *args], input=stdin, capture_output=True,
                          text=True, timeout=300)


@pytest.fixture(scope="module")
def case_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = _cli("example", "jeyakumar2006")
    assert out.returncode == 0, out.stderr
    p = tmp_path_factory.mktemp("cli") / "case.json"
    p.write_text(out.stdout)
    return p


def test_example_is_the_papers_case(case_file: Path) -> None:
    doc = json.loads(case_file.read_text())
    assert doc["springs"]["count"] == 12
    assert doc["springs"]["stiffness_n_per_m"]["nominal"] == 9360.0
    assert doc["springs"]["stroke_m"]["nominal"] == pytest.approx(0.0938)
    assert doc["bodies"]["spent"]["izz_kg_m2"] == {
        "nominal": 3734.0, "tolerance": 10.0, "tolerance_kind": "percent", "distribution": "normal", "sigma_level": 3.0}
    assert "not given by the paper" in doc["description"].lower()


def test_run_json_has_the_documented_keys_and_matches_the_library(case_file: Path, paper_case) -> None:
    out = _cli("run", str(case_file), "--json")
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    m = doc["metrics"]
    for key in ("relative_velocity_m_s", "relative_distance_m", "initial_distance_m", "gap_m", "quarter_period_s"):
        assert isinstance(m[key], float)
    assert set(m["body_rate_deg_s"]) == {"ongoing", "spent"}
    for body in ("ongoing", "spent"):
        assert list(doc["final_state"][body]) == list(L.DOF_NAMES)
    lib = run_nominal(paper_case, history=False)
    assert doc["metrics"] == json.loads(json.dumps(lib["metrics"]))
    assert doc["final_state"] == json.loads(json.dumps(lib["final_state"]))


def test_run_reads_yaml_from_stdin_and_prints_a_table(case_file: Path) -> None:
    import yaml

    text = yaml.safe_dump(json.loads(case_file.read_text()))
    out = _cli("run", "-", stdin=text)
    assert out.returncode == 0, out.stderr
    assert "relative velocity v_R" in out.stdout and "m/s" in out.stdout


def test_timeseries_csv(case_file: Path, tmp_path: Path) -> None:
    csv = tmp_path / "ts.csv"
    assert main(["run", str(case_file), "--timeseries", str(csv)]) == 0
    lines = csv.read_text().splitlines()
    header = lines[0].split(",")
    assert header[0] == "t_s" and "relative_distance_m" in header
    assert len(lines) > 10
    assert float(lines[1].split(",")[0]) == 0.0


@pytest.mark.parametrize(
    ("mutate", "field"),
    [
        (lambda c: c["bodies"]["ongoing"]["mass_kg"].update(nominal=-1.0), "bodies.ongoing.mass_kg"),
        (lambda c: c["springs"].update(count=0), "springs.count"),
        (lambda c: c["bodies"]["spent"]["ixx_kg_m2"].update(nominal=1e6), "bodies.spent.inertia"),
        (lambda c: c["springs"].update(overrides=[{"index": i, "enabled": False} for i in range(12)]),
         "springs.overrides"),
        (lambda c: c["mission"].update(position_eci_m=[1.0, 2.0, 3.0]), "mission.position_eci_m"),
    ],
)
def test_bad_input_exits_2_naming_the_field(case_file: Path, tmp_path: Path, mutate, field: str) -> None:
    doc = json.loads(case_file.read_text())
    mutate(doc)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc))
    out = _cli("run", str(bad))
    assert out.returncode == 2
    assert len(out.stderr.strip().splitlines()) == 1
    assert field in out.stderr


def test_unreadable_and_malformed_files_exit_2(tmp_path: Path) -> None:
    assert _cli("run", str(tmp_path / "missing.json")).returncode == 2
    junk = tmp_path / "junk.json"
    junk.write_text("[1, 2")
    out = _cli("run", str(junk))
    assert out.returncode == 2 and "junk.json" in out.stderr
    assert _cli("example", "nope").returncode == 2
    assert _cli("frobnicate").returncode == 2


def test_plots_are_written_as_png(case_file: Path, tmp_path: Path) -> None:
    out_dir = tmp_path / "plots"
    assert main(["run", str(case_file), "--plots", str(out_dir)]) == 0
    names = sorted(p.name for p in out_dir.iterdir())
    assert names == ["attitude.png", "body_rates.png", "clearance.png", "distance.png", "velocity.png"]
    for p in out_dir.iterdir():
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert p.stat().st_size > 10_000  # a drawn figure, not an empty canvas


def test_svg_render_names_the_case(paper_case) -> None:
    from sepengine.plots import RUN_PLOTS, render

    report = run_nominal(paper_case)
    svg = render(RUN_PLOTS["clearance"](report), "svg").decode()
    assert "jeyakumar2006" in svg and "mm" in svg


@pytest.mark.parametrize("method", ["fosm", "montecarlo"])
def test_analyze_json_has_the_documented_shape(case_file: Path, method: str) -> None:
    args = ["analyze", str(case_file), "--method", method, "--json"]
    if method == "montecarlo":
        args += ["--samples", "2000", "--seed", "11"]
    out = _cli(*args)
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    names = ["relative_velocity_m_s", "relative_distance_m", "gap_m", "body_rate_deg_s.ongoing",
             "body_rate_deg_s.spent"] + [f"{b}.{d}" for b in L.BODY_NAMES for d in L.DOF_NAMES]
    for name in names:
        s = doc["statistics"][name]
        assert set(s) >= {"mean", "std", "lower", "upper"}, name
        assert s["lower"] <= s["mean"] <= s["upper"], name
    ranked = doc["sensitivity"]["relative_velocity_m_s"]
    shares = [r["variance_share"] for r in ranked]
    assert shares == sorted(shares, reverse=True) and ranked[0]["parameter"] == "springs.stroke_m"
    # every analysis also answers with the nominal run's metrics, as `run --json` does
    assert doc["metrics"]["relative_velocity_m_s"] == pytest.approx(0.96601, rel=1e-4)
    assert list(doc["final_state"]) == ["ongoing", "spent"]
    if method == "montecarlo":
        assert doc["seed"] == 11 and doc["samples"] == 2000


def test_samples_csv_holds_the_samples_the_statistics_came_from(case_file: Path, tmp_path: Path) -> None:
    import csv
    import math

    path = tmp_path / "samples.csv"
    out = _cli("analyze", str(case_file), "--method", "montecarlo", "--samples", "5000", "--seed", "3",
               "--samples-csv", str(path), "--json")
    assert out.returncode == 0, out.stderr
    stats = json.loads(out.stdout)["statistics"]["relative_distance_m"]
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 5000  # two blocks of the plan, one header
    d = [float(r["relative_distance_m"]) for r in rows if r["status"] == "ok"]
    assert math.fsum(d) / len(d) == pytest.approx(stats["mean"], rel=1e-12)
    assert _cli("analyze", str(case_file), "--method", "fosm", "--samples-csv", str(path)).returncode == 2


def test_analyze_prints_a_summary_without_json(case_file: Path) -> None:
    out = _cli("analyze", str(case_file), "--method", "montecarlo", "--samples", "3000", "--seed", "2",
               "--invalid-samples", "resample")
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert len(lines) < 30
    assert lines[1].startswith("samples 3000 (random, seed 2): 3000 valid,") and "policy resample" in lines[1]
    assert "truncated to physical bodies" in out.stdout
    fosm = _cli("analyze", str(case_file), "--method", "fosm")
    rows = {line.split()[0]: line for line in fosm.stdout.splitlines()[2:] if line.startswith("  ")}
    assert "norm of Gaussian components" in rows["body_rate_deg_s.spent"] and "deg/s" in rows["body_rate_deg_s.spent"]
    assert "E +- 3 sigma" in rows["gap_m"]
