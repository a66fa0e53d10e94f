"""The typed client's study methods and ``sepengine study CASE STUDY.yaml --server URL`` against a
live server (``python -m app.serve`` with a worker, real HTTP on 127.0.0.1): the remote study
prints and writes the same table as the local mode, with the exit codes of ``submit --wait``
(0 ran, 2 refused naming the field, 3 no point ran, 4 unreachable)."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml

from sepengine import cli
from sepengine.client import ApiError, Client
from sepengine.examples import jeyakumar2006
from sepengine.study import StudySpec

from .procs import free_port, running_server

pytestmark = pytest.mark.slow

GRID = {"name": "cg", "design": "grid", "levels": 3, "seed": 7,
        "variables": [{"path": "bodies.ongoing.cg_y_m", "lower": 0.0, "upper": 0.02}],
        "analysis": {"method": "nominal", "requirements": [{"output": "body_rate_deg_s.ongoing", "max": 2.0}]}}


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    tmp = tmp_path_factory.mktemp("studies-cli")
    with running_server(f"sqlite:///{tmp / 'sep.db'}", tmp, workers=1) as srv:
        yield srv.base_url


@pytest.fixture
def files(tmp_path: Path) -> tuple[Path, Path]:
    case = jeyakumar2006().model_dump(mode="json")
    case["integration"]["step"] = 0.1
    (tmp_path / "case.json").write_text(json.dumps(case))
    (tmp_path / "study.yaml").write_text(yaml.safe_dump(GRID))
    return tmp_path / "case.json", tmp_path / "study.yaml"


def test_client_study_methods(server: str, files: tuple[Path, Path]) -> None:
    case = json.loads(files[0].read_text())
    with Client(server) as c:
        spec = StudySpec.model_validate(GRID)  # its seed chosen here, so a retry sends the same body
        s = c.submit_study(spec, case=case, labels={"mission": "cli"}, idempotency_key="c-1", wait=True,
                           timeout_s=240)
        assert s["status"] == "succeeded" and len(s["point_runs"]) == 3 and s["study"]["seed"] == spec.seed
        assert c.submit_study(spec, case=case, labels={"mission": "cli"}, idempotency_key="c-1")["id"] == s["id"]
        assert c.get_study(s["id"])["finished_points"] == 3
        table = c.study_table(s["id"])
        assert isinstance(table, dict) and [r["point"] for r in table["rows"]] == [0, 1, 2]
        csv = c.study_table(s["id"], "csv")
        assert isinstance(csv, str) and len(csv.splitlines()) == 4
        assert [i["id"] for i in c.list_studies(labels={"mission": "cli"})["items"]] == [s["id"]]
        assert c.study_plot(s["id"], "response", "png").startswith(b"\x89PNG")
        queued = c.submit_study({**GRID, "levels": 40}, case=case)
        out = c.cancel_study(queued["id"])
        assert out["cancel_requested"] is True
        assert c.wait_study(queued["id"], timeout_s=120)["status"] == "cancelled"
        with pytest.raises(ApiError) as exc:
            c.submit_study({**GRID, "variables": [{"path": "nope", "lower": 0, "upper": 1}]}, case=case)
        assert exc.value.status == 422


def test_cli_study_server_matches_the_local_table(server: str, files: tuple[Path, Path], tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    case, study = files
    remote_csv, local_csv = tmp_path / "remote.csv", tmp_path / "local.csv"
    assert cli.main(["study", str(case), str(study), "--server", server, "--csv", str(remote_csv),
                     "--label", "mission=x"]) == 0
    remote_out = capsys.readouterr().out
    assert "succeeded" in remote_out and "best point" in remote_out
    assert cli.main(["study", str(case), str(study), "--csv", str(local_csv)]) == 0
    local_out = capsys.readouterr().out
    # the same rows: the server's points run the same engine on the same point cases
    assert remote_csv.read_text() == local_csv.read_text()
    assert remote_out.splitlines()[1:] == local_out.splitlines()

    plots = tmp_path / "plots"
    assert cli.main(["study", str(case), str(study), "--server", server, "--plots", str(plots), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["status"] == "succeeded" and len(doc["rows"]) == 3 and len(doc["runs"]) == 3
    assert (plots / "response_body_rate_deg_s.ongoing.png").read_bytes().startswith(b"\x89PNG")


def test_cli_study_server_exit_codes(server: str, files: tuple[Path, Path], tmp_path: Path,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    case, _ = files
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({**GRID, "variables": [{"path": "bodies.ongoing.nope_m", "lower": 0, "upper": 1}]}))
    assert cli.main(["study", str(case), str(bad), "--server", server]) == cli.EXIT_BAD_INPUT
    assert "study.variables.0.path" in capsys.readouterr().err
    impossible = tmp_path / "impossible.yaml"
    impossible.write_text(yaml.safe_dump({**GRID, "levels": None, "variables": [
        {"path": "bodies.ongoing.izz_kg_m2", "levels": [2000.0, 3000.0]}]}))
    assert cli.main(["study", str(case), str(impossible), "--server", server]) == cli.EXIT_RUN_FAILED
    capsys.readouterr()
    nowhere = f"http://127.0.0.1:{free_port()}"
    assert cli.main(["study", str(case), str(files[1]), "--server", nowhere]) == cli.EXIT_UNREACHABLE
