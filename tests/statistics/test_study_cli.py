"""The ``sepengine study`` command end to end (local mode) and the study plots."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg

from sepengine import plots
from sepengine import study as S
from sepengine.case import SeparationCase
from sepengine.cli import main

STUDY = """\
name: cg and stiffness
design: sobol
points: 8
seed: 2006
variables:
  - {path: bodies.ongoing.cg_y_m, lower: -0.02, upper: 0.03}
  - {path: "springs.stiffness_n_per_m[3]", lower: 8000, upper: 11000}
analysis:
  method: fosm
  requirements:
    - {output: body_rate_deg_s.ongoing, max: 3.5}
"""


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "sepengine.cli", *args], capture_output=True, text=True,
                          timeout=600, cwd=cwd)


@pytest.fixture(scope="module")
def workdir(tmp_path_factory: pytest.TempPathFactory, paper_case: SeparationCase) -> Path:
    d = tmp_path_factory.mktemp("study")
    (d / "case.json").write_text(json.dumps(paper_case.model_dump(mode="json")))
    (d / "study.yaml").write_text(STUDY)
    return d


def test_study_command_writes_the_table_plots_and_json(workdir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = _cli("study", "case.json", "study.yaml", "--json", "--csv", "table.csv", "--plots", "plots", cwd=workdir)
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    assert doc["study"]["seed"] == 2006 and len(doc["rows"]) == 8 and len(doc["points"]) == 8
    assert doc["summary"]["status"] == {"ok": 8}
    assert set(doc["summary"]["verdicts"]) == {"met", "not met"}
    with open(workdir / "table.csv", newline="") as fh:
        table = list(csv.reader(fh))
    assert len(table) == 9
    head = table[0]
    assert "bodies.ongoing.cg_y_m (m) [bodies.ongoing.cg_y_m]" in head
    verdict = head.index("body_rate_deg_s.ongoing <= 3.5: verdict [requirements.0.verdict]")
    assert [row[verdict] for row in table[1:]] == [r["requirements.0.verdict"] for r in doc["rows"]]
    pngs = sorted(p.name for p in (workdir / "plots").iterdir())
    assert "feasibility.png" in pngs and "response_body_rate_deg_s.ongoing.png" in pngs
    assert all((workdir / "plots" / p).read_bytes()[:4] == b"\x89PNG" for p in pngs)

    # the same seed, the same study: the table repeats (in this process: the kernels load once)
    d = str(workdir)
    assert main(["study", f"{d}/case.json", f"{d}/study.yaml", "--csv", f"{d}/again.csv"]) == 0
    assert (workdir / "again.csv").read_text() == (workdir / "table.csv").read_text()
    text = capsys.readouterr().out
    assert "best point (max of body_rate_deg_s.ongoing <= 3.5: margin at P = 0.99865 (deg/s))" in text
    assert "points: 8 ok" in text


def test_study_command_exit_codes(workdir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = str(workdir)
    (workdir / "bad_path.yaml").write_text(STUDY.replace("springs.stiffness_n_per_m[3]", "springs.stiffness[3]"))
    assert main(["study", f"{d}/case.json", f"{d}/bad_path.yaml"]) == 2
    assert "variables.1.path" in capsys.readouterr().err
    (workdir / "bad_points.yaml").write_text(STUDY.replace("points: 8", "points: 10"))
    assert main(["study", f"{d}/case.json", f"{d}/bad_points.yaml"]) == 2
    err = capsys.readouterr().err
    assert "points" in err and "power of two" in err
    # every point impossible: the study ran no point
    (workdir / "impossible.yaml").write_text(
        "name: bad\ndesign: grid\nvariables:\n  - {path: bodies.ongoing.izz_kg_m2, levels: [2000, 3000]}\n")
    assert main(["study", f"{d}/case.json", f"{d}/impossible.yaml"]) == 3
    assert "invalid" in capsys.readouterr().out


def _texts_inside(fig) -> None:
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    renderer = canvas.get_renderer()
    box = fig.bbox
    texts = [fig._suptitle] if fig._suptitle is not None else []
    for ax in fig.axes:
        texts += [ax.title, ax.xaxis.label, ax.yaxis.label]
    for t in texts:
        if t.get_text():
            ext = t.get_window_extent(renderer)
            assert box.x0 - 0.5 <= ext.x0 and ext.x1 <= box.x1 + 0.5, t.get_text()
            assert box.y0 - 0.5 <= ext.y0 and ext.y1 <= box.y1 + 0.5, t.get_text()


def test_study_plots_say_what_they_show(paper_case: SeparationCase) -> None:
    spec = S.StudySpec.model_validate({
        "name": "cg", "design": "lhs", "points": 6, "seed": 3,
        "variables": [{"path": "bodies.ongoing.cg_y_m", "lower": 0.0, "upper": 0.03},
                      {"path": "bodies.ongoing.izz_kg_m2", "lower": 700.0, "upper": 1600.0}],
        "analysis": {"method": "nominal", "requirements": [{"output": "body_rate_deg_s.ongoing", "max": 1.5}]}})
    rows = S.run_study(paper_case, spec).rows
    assert any(r["status"] == "invalid" for r in rows) and any(r["status"] == "ok" for r in rows)
    figs = plots.study_figures(spec, rows, paper_case.name)
    resp = figs["response_body_rate_deg_s.ongoing"]
    _texts_inside(resp)
    title = resp._suptitle.get_text()
    assert "nominal value at each point" in title and f"of {len(rows)} points ran" in title
    ax = resp.axes[0]
    assert ax.get_xlabel() == "bodies.ongoing.cg_y_m (m)" and "(deg/s)" in ax.get_ylabel()
    assert [line.get_ydata()[0] for line in ax.lines] == [1.5]  # the requirement's bound
    assert any("without a value" in t.get_text() for t in ax.texts)  # the invalid points are counted
    feas = figs["feasibility"]
    _texts_inside(feas)
    fax = feas.axes[0]
    legend = [t.get_text() for t in fax.get_legend().get_texts()]
    n_met = sum(r["verdict"] == "met" for r in rows)
    assert f"met ({n_met})" in legend and any(t.startswith("no verdict") for t in legend)
    assert "ongoing body rate |omega| <= 1.5 deg/s" in fax.get_title()
    with pytest.raises(ValueError, match="requirements"):
        plots.study_feasibility(spec.model_copy(update={"analysis": spec.analysis.model_copy(
            update={"requirements": []})}), rows)
