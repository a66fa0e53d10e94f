"""A tabulated-curve plunger case (with pad friction) over HTTP returns the CLI's numbers (issue
13, done-when): the app and an in-process worker against ``sepengine.cli.main(["run", ...])``, on
both backends.

(A second, real-process copy of this check - ``python -m app.serve`` with a worker process against
``python -m sepengine.cli run --json`` - was removed on 2026-12-18: it was the same comparison at
the cost of a server start, a worker warm-up and a CLI process, ~1.5 min on the loaded machine,
SQLite only.  Real processes returning the engine's numbers bit for bit over HTTP are checked by
tests/service/test_end_to_end.py, tests/service/test_clearance_api.py and tests/reliability; the
``-m`` entry point of the CLI by tests/test_cli.py.  Its one extra assertion, that the stored case
keeps the friction as given, is below.)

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
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from app.db import Database
from app.settings import Settings
from sepengine import cli
from sepengine.examples import smallsat_ring

from .helpers import work_one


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
    # the stored case keeps the friction as given (the nominal and the per-spring override)
    springs = client.get(f"/v1/cases/{stored.json()['id']}").json()["case"]["springs"]
    assert springs["pad_friction_coefficient"]["nominal"] == 0.15, springs
    assert [o["pad_friction_coefficient"] for o in springs["overrides"]] == [0.3], springs
