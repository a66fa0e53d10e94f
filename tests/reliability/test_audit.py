"""The audit used by the crash tests must itself catch violations, or a clean audit means nothing:
forge a second publication, a lost run and a drifted attempt count, and expect each reported."""

from __future__ import annotations

import datetime as dt

import pytest
from sqlalchemy import update

from app.db import Database
from app.models import Run, RunExecution
from app.schemas import RunCreate
from app.services import QueueService, RunService
from app.settings import Settings
from sepengine.analysis import AnalysisSpec
from sepengine.examples import jeyakumar2006

from .support import audit


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)
def test_audit_reports_forged_violations(db_url: str, db: Database) -> None:
    settings = Settings(database_url=db_url, workers=0)
    case = jeyakumar2006().model_copy(deep=True)
    case.integration.step = 0.1
    runs = RunService(db, settings)
    queue = QueueService(db, settings)
    done = runs.submit(RunCreate(case=case, analysis=AnalysisSpec(history=False)))[0].id
    waiting = runs.submit(RunCreate(case=case, analysis=AnalysisSpec(history=False)))[0].id
    claim = queue.claim("w1")
    assert claim is not None and claim.run_id == done
    assert queue.succeed(claim, {"status": "ok", "metrics": {}})
    clean = audit(db, {done, waiting})
    assert clean.problems == [f"run {waiting}: still queued"]

    with db.write() as s:
        s.add(RunExecution(run_id=done, attempt=2, token="forged", worker_id="w2",
                           claimed_at=dt.datetime.now(dt.UTC), outcome="succeeded"))
        s.execute(update(Run).where(Run.id == waiting).values(status="cancelled"))
    problems = " | ".join(audit(db, {done, waiting, "never-stored"}).problems)
    assert f"run {done}: 2 results published" in problems
    assert f"run {done}: 2 outcomes published by workers" in problems
    assert f"run {done}: attempts=1 but 2 claims logged" in problems
    assert "1 accepted run(s) missing" in problems
