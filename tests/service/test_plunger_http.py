"""A tabulated-curve plunger case (with pad friction) over HTTP returns the CLI's numbers (issue
13, done-when): the app and an in-process worker against ``sepengine.cli.main(["run", ...])``
(fast, in ``make test``); and, marked slow (a server start, ~1.5 min on the loaded machine),
``python -m app.serve`` with a worker process against ``python -m sepengine.cli run --json`` on
the same case file, all real processes.

Bit for bit, not to a tolerance: both call ``sepengine.nominal.run_nominal`` on the same validated
case, so the same arrays go to the same kernel (a plunger case runs on the scalar kernel whether or
not a history is kept, and so does a friction case whatever the lane kernel takes:
``springs.has_pad_friction``); the worker's JSON and the CLI's write every float as its shortest
round-trip repr, so the numbers cross the database and HTTP unchanged.  A kernel choice that
depended on the history (a lane kernel for the CLI's history-less run, the scalar one for the
worker's) would break this by ulps: then compare to 1e-12.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from app.db import Database
from app.settings import Settings
from sepengine import cli
from sepengine.examples import smallsat_ring

from .helpers import work_one
from .procs import REPO, running_server, service_env, wait_until


def _case() -> dict:
    d = smallsat_ring().model_dump(mode="json")
    d["springs"]["pad_friction_coefficient"] = 0.15
    d["springs"]["overrides"] = [{"index": 2, "pad_friction_coefficient": 0.3}]
    assert d["springs"]["model"] == "plunger" and d["springs"]["force_curve"]
    return d


def test_a_tabulated_plunger_run_over_the_api_equals_the_cli(tmp_path: Path, client: TestClient, database: Database,
                                                             settings: Settings,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    case = _case()
    path = tmp_path / "case.json"
    path.write_text(json.dumps(case))
    assert cli.main(["run", str(path), "--json"]) == 0
    expected = json.loads(capsys.readouterr().out)
    stored = client.post("/v1/cases", json=case)
    assert stored.status_code == 201, stored.text
    r = client.post("/v1/runs", json={"case_id": stored.json()["id"], "analysis": {"method": "nominal"}})
    assert r.status_code == 202, r.text
    assert work_one(database, settings) == (r.json()["id"], "succeeded")
    run = client.get(f"/v1/runs/{r.json()['id']}").json()
    assert run["status"] == "succeeded", run
    assert run["result"] == expected  # every number, bit for bit (module doc)
    assert run["result"]["engine"]["spring_model"] == "plunger" and run["result"]["engine"]["events"] >= 6
    assert run["result"]["metrics"]["relative_velocity_m_s"] > 0.5


@pytest.mark.slow
def test_a_tabulated_plunger_run_over_http_equals_the_cli(tmp_path: Path) -> None:
    case = _case()
    path = tmp_path / "case.json"
    path.write_text(json.dumps(case))
    db = f"sqlite:///{tmp_path / 'plunger.db'}"
    cli = subprocess.run([sys.executable, "-m", "sepengine.cli", "run", str(path), "--json"], cwd=REPO,
                         env=service_env(db), capture_output=True, text=True, timeout=600)
    assert cli.returncode == 0, cli.stderr
    expected = json.loads(cli.stdout)
    assert expected["status"] == "ok"
    with running_server(db, tmp_path, workers=1) as server, server.client() as c:
        stored = c.post("/v1/cases", json=case)
        assert stored.status_code == 201, stored.text
        r = c.post("/v1/runs", json={"case_id": stored.json()["id"], "analysis": {"method": "nominal"}})
        assert r.status_code == 202, r.text

        def final() -> dict | None:
            run = c.get(f"/v1/runs/{r.json()['id']}").json()
            return run if run["status"] in ("succeeded", "failed", "cancelled") else None

        run = wait_until(final, 300.0, what="the run to finish")
        assert run["status"] == "succeeded", run
        result = run["result"]
        assert result == expected  # every number, bit for bit (module doc)
        assert result["metrics"]["relative_velocity_m_s"] > 0.5
        # the stored case keeps the friction as given
        assert c.get(f"/v1/cases/{stored.json()['id']}").json()["case"]["springs"]["pad_friction_coefficient"][
            "nominal"] == 0.15
