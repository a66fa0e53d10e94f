"""The queue under concurrency: 4 worker processes drain 200 cheap runs, each executed exactly once."""

from __future__ import annotations

import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
from sqlalchemy import func, select

from app.db import Database
from app.models import Run
from app.repositories import RunRepository
from app.schemas import RunCreate
from app.services import RunService
from app.settings import Settings
from sepengine.analysis import AnalysisSpec, run_analysis
from sepengine.case import SeparationCase

from .procs import REPO, service_env, stop_processes, wait_until

pytestmark = pytest.mark.slow

RUNS = 200
WORKERS = 4


def test_four_workers_execute_each_of_200_runs_exactly_once(database: Database, settings: Settings,
                                                            cheap_case: dict, tmp_path: Path) -> None:
    svc = RunService(database, settings)
    case = SeparationCase.model_validate(cheap_case)
    # Compile (or load) the engine here first, once: four processes compiling at the same time on
    # a loaded 2-core machine can take minutes; with the on-disk cache filled they start at once.
    run_analysis(case, AnalysisSpec(history=False))
    ids = {svc.submit(RunCreate(case=case, analysis=AnalysisSpec(history=False)))[0].id for _ in range(RUNS)}
    assert len(ids) == RUNS

    env = service_env(settings.database_url, SEP_POLL_INTERVAL_S="0.1")
    logs = [(tmp_path / f"worker{i}.log").open("wb") for i in range(WORKERS)]
    procs = [subprocess.Popen([sys.executable, "-m", "app.worker"], cwd=REPO, env=env, stdout=f,
                              stderr=subprocess.STDOUT) for f in logs]

    def done() -> bool:
        with database.read() as s:
            return s.scalar(select(func.count()).select_from(Run).where(Run.status == "queued")) == 0 and \
                s.scalar(select(func.count()).select_from(Run).where(Run.status == "running")) == 0

    try:
        wait_until(done, 300, interval=0.5, what="the queue to drain")
    finally:
        stop_processes(procs)
        for f in logs:
            f.close()
    assert [p.returncode for p in procs] == [0] * WORKERS

    with database.read() as s:
        runs = list(s.scalars(select(Run)))
        executions = RunRepository(s).executions()
    assert {r.id for r in runs} == ids
    assert Counter(r.status for r in runs) == {"succeeded": RUNS}
    assert all(r.attempts == 1 and r.result is not None and r.lease_token is None for r in runs)
    per_run = Counter(e.run_id for e in executions)
    assert set(per_run) == ids and set(per_run.values()) == {1}, "a run was claimed more than once"
    assert all(e.outcome == "succeeded" for e in executions)
    assert len({e.token for e in executions}) == RUNS
    busy = Counter(e.worker_id for e in executions)
    assert len(busy) >= 2, f"the work was not shared between processes: {busy}"
    for f in logs:
        assert "Traceback" not in Path(f.name).read_text()


@pytest.mark.parametrize("nice", ["7", "0"])
def test_a_worker_process_runs_at_the_configured_niceness(tmp_path: Path, nice: str) -> None:
    """SEP_WORKER_NICE is added to the worker's niceness, for all its threads, also those that
    importing numpy started before the worker's code ran (checked on each thread's /proc entry:
    Linux keeps niceness per thread)."""
    import os

    url = f"sqlite:///{tmp_path / 'w.db'}"
    log = tmp_path / "worker.log"
    base = os.getpriority(os.PRIO_PROCESS, 0)
    with log.open("wb") as out:
        proc = subprocess.Popen([sys.executable, "-m", "app.worker"], cwd=REPO, stdout=out, stderr=subprocess.STDOUT,
                                env=service_env(url, SEP_WORKER_NICE=nice))
    try:
        # Once it has started, the worker has all its threads: numpy's, numba's (the warm-up ran
        # the parallel kernel) and its own.
        wait_until(lambda: "started on" in log.read_text(), timeout=300, what="the worker to start")
        tasks = Path(f"/proc/{proc.pid}/task")
        # field 19 of stat, the 17th after the parenthesised name, is the niceness
        nices = [int((t / "stat").read_text().rsplit(")", 1)[1].split()[16]) for t in tasks.iterdir()]
        assert len(nices) >= 2 and set(nices) == {min(19, base + int(nice))}, nices
    finally:
        stop_processes([proc])
