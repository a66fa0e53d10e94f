"""``sepengine design CASE DESIGN.yaml``: the before/after table, the designed case written, and the
exit codes (0 met, 5 not met, 2 bad input)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from sepengine.case import SeparationCase
from sepengine.cli import EXIT_BAD_INPUT, EXIT_NOT_MET, EXIT_OK, main
from sepengine.examples import jeyakumar2006
from sepengine.nominal import run_nominal
from sepengine.summary import result_summary


@pytest.fixture
def offset_case(tmp_path: Path) -> Path:
    d = jeyakumar2006().model_dump(mode="json")
    d["bodies"]["ongoing"]["cg_y_m"]["nominal"] += 0.020
    p = tmp_path / "case.json"
    p.write_text(json.dumps(d))
    return p


def _design_file(tmp_path: Path, doc: dict) -> Path:
    p = tmp_path / "design.yaml"
    p.write_text(yaml.safe_dump(doc))
    return p


def test_design_writes_the_new_case_and_prints_before_after(tmp_path: Path, offset_case: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    design = _design_file(tmp_path, {"requirements": [{"output": "body_rate_deg_s.ongoing", "max": 2.5}],
                                     "verify": {"method": "fosm"}})
    out = tmp_path / "new.yaml"
    assert main(["design", str(offset_case), str(design), "--out", str(out)]) == EXIT_OK
    text = capsys.readouterr().out
    assert "objective body_rate_deg_s.ongoing" in text and "closed form" in text and "MET" in text
    assert text.count(" yes ") >= 12  # the arrangement table: every spring free
    new = SeparationCase.model_validate(yaml.safe_load(out.read_text()))
    assert new.name == "jeyakumar2006 (design)"
    assert run_nominal(new, history=False)["metrics"]["body_rate_deg_s"]["ongoing"] < 0.05


def test_unmet_requirements_exit_5_and_json(tmp_path: Path, offset_case: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    # 2 deg/s at 99.865 %: the 0 +- 2 deg/s disturbance alone breaks it, whatever the springs
    design = _design_file(tmp_path, {"design": {"verify": {"method": "fosm"}},
                                     "requirements": [{"output": "body_rate_deg_s.ongoing", "max": 2.0}]})
    out = tmp_path / "new.json"
    assert main(["design", str(offset_case), str(design), "--json", "--out", str(out)]) == EXIT_NOT_MET
    res = json.loads(capsys.readouterr().out)
    assert res["method"] == "design" and res["met"] is False and res["requirements"][0]["verdict"] == "not met"
    assert json.loads(out.read_text()) == res["designed_case"]
    # the summary `runs show` and `submit --wait` print for a design run is the same table
    assert "arrangement: 12 springs before, 12 after" in "\n".join(result_summary(res))


@pytest.mark.parametrize(("doc", "where"), [({"free_springs": [30]}, "design.free_springs.0"),
                                            ({"stiffness": {"mode": "nope"}}, "stiffness"),
                                            ({"requirements": [{"output": "nope", "max": 1}]}, "requirements.0.output")])
def test_bad_design_files_exit_2_naming_the_field(tmp_path: Path, offset_case: Path, doc: dict, where: str,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["design", str(offset_case), str(_design_file(tmp_path, doc))]) == EXIT_BAD_INPUT
    assert where in capsys.readouterr().err
