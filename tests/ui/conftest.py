"""Fixtures for the UI, plot and report tests: one SQLite database per session holding a run of
every kind, produced in-process (no worker processes), so each test only reads.

Runs: two nominal runs of cases that differ in spring stiffness (for comparisons), a nominal run
without a time history, a FOSM run, a small Monte Carlo run and a run left queued."""

from __future__ import annotations

import copy
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from service.helpers import work_all

from app.db import Database, upgrade_to_head
from app.main import create_app
from app.settings import Settings
from sepengine.examples import jeyakumar2006


@dataclass(frozen=True)
class Seeded:
    url: str
    nominal: str
    nominal_stiff: str
    nominal_nohistory: str
    fosm: str
    montecarlo: str
    queued: str
    case_id: str


def _case(step: float = 0.1, stiffness_factor: float = 1.0, name: str | None = None) -> dict:
    case = jeyakumar2006().model_dump(mode="json")
    case["integration"] = {**case["integration"], "step": step}  # a coarse step: milliseconds per run
    case["springs"]["stiffness_n_per_m"]["nominal"] *= stiffness_factor
    if name:
        case["name"] = name
    return copy.deepcopy(case)


@pytest.fixture(scope="session")
def seeded(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Seeded]:
    url = f"sqlite:///{Path(tmp_path_factory.mktemp('ui')) / 'ui.db'}"
    upgrade_to_head(url)
    settings = Settings(database_url=url, workers=0)
    db = Database.connect(url)
    try:
        with TestClient(create_app(settings, db)) as c:
            case_id = c.post("/v1/cases", json=_case()).json()["id"]
            stiff_id = c.post("/v1/cases", json=_case(stiffness_factor=1.2, name="stiffer springs")).json()["id"]

            def submit(case: str, **analysis: object) -> str:
                r = c.post("/v1/runs", json={"case_id": case, "analysis": analysis})
                assert r.status_code == 202, r.text
                return str(r.json()["id"])

            ids = {"nominal": submit(case_id), "nominal_stiff": submit(stiff_id),
                   "nominal_nohistory": submit(case_id, history=False), "fosm": submit(case_id, method="fosm"),
                   "montecarlo": submit(case_id, method="montecarlo", samples=400, seed=7)}
            done = dict(work_all(db, settings))
            assert all(done[i] == "succeeded" for i in ids.values()), done
            queued = submit(case_id)  # submitted after the queue was drained: stays queued
        yield Seeded(url=url, queued=queued, case_id=case_id, **ids)
    finally:
        db.dispose()


@pytest.fixture(scope="module")
def client(seeded: Seeded) -> Iterator[TestClient]:
    db = Database.connect(seeded.url)
    with TestClient(create_app(Settings(database_url=seeded.url, workers=0), db),
                    raise_server_exceptions=False) as c:
        yield c
    db.dispose()
