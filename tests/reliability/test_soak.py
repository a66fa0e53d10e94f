"""Soak: 200 runs through the real service while random workers are SIGKILLed mid-run.

``python -m app.serve`` runs 3 workers; a killer thread repeatedly picks a random running run,
looks up the pid of the worker holding it (the ``workers`` table), checks through /proc that the
pid is a live worker child of the supervisor, and SIGKILLs it; this goes on until 20 kills have
hit a worker still holding its run (checked once the process is dead; at most 30 kills, since a
short run can finish between choice and kill).  The supervisor restarts the slot;
the reaper requeues the run when its 2 s lease expires.  At the end every run must be terminal
and succeeded, none lost, none with two published results (see ``support.audit`` for how that is
read off the execution log), and every retried run's result must equal the engine's own result for
its seed.  The figures are printed (run with ``-s``) and recorded in docs/reliability.md.
"""

from __future__ import annotations

import random
import threading
import time
from pathlib import Path

import pytest
from service.procs import alive, running_server, wait_until

from app.db import Database
from app.repositories import RunRepository
from sepengine.analysis import AnalysisSpec, run_analysis
from sepengine.case import SeparationCase
from sepengine.examples import jeyakumar2006

from .support import audit, children, holders, scan_log, sigkill

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]

RUNS = 200
LANDED = 20  # kills that must hit a worker while it holds a run
MAX_KILLS = 30  # a kill can miss (the run finished between choosing and killing); each costs a restart
WORKERS = 3
# ~0.2 s per run here (more on a loaded machine): long enough that a kill often lands
# mid-computation, short enough that 200 runs plus ~25 worker restarts (each ~2 s of CPU for
# imports and the engine warm-up) stay around a minute per backend on 2 cores.  (2,000 samples
# took 0.2 s on the scalar kernel; on the lane kernel they take 25 ms, the queue drained after 14
# to 16 landed kills, and the test failed its own 20-kill requirement: 16,000 take ~0.18 s.)
SAMPLES = 16_000
ENV = {"SEP_LEASE_SECONDS": "2", "SEP_REAP_INTERVAL_S": "0.5", "SEP_POLL_INTERVAL_S": "0.1",
       # 25 kills over 200 runs can hit one run 3 times; 6 claims keep "every run succeeds" a
       # property of the queue rather than of luck (the lease_expired limit is tested elsewhere).
       "SEP_MAX_ATTEMPTS": "6"}

_expected: dict[int, dict] = {}


def _case() -> SeparationCase:
    case = jeyakumar2006().model_copy(deep=True)
    case.integration.step = 0.1
    return case


def _spec(seed: int) -> dict:
    return {"method": "montecarlo", "samples": SAMPLES, "seed": seed}


def _engine_result(seed: int) -> dict:
    """The engine's result for ``seed``, computed here once (shared by both backends)."""
    if seed not in _expected:
        res = run_analysis(_case(), AnalysisSpec.model_validate(_spec(seed)))
        res.pop("timeseries", None)
        _expected[seed] = res
    return _expected[seed]


def test_soak_random_worker_kills(db_url: str, db: Database, backend: str, tmp_path: Path) -> None:
    rng = random.Random(20261214)
    case = _case().model_dump(mode="json")
    t0 = time.monotonic()
    kills: list[tuple[int, str]] = []  # (pid, run id it held when chosen)
    landed: list[tuple[int, str]] = []  # kills whose worker died holding a run (pid, that run)
    with running_server(db_url, tmp_path, workers=WORKERS, extra_env=ENV) as srv, srv.client() as c:
        ids = {}
        for seed in range(RUNS):
            r = c.post("/v1/runs", json={"case": case, "analysis": _spec(seed)})
            assert r.status_code == 202, r.text
            ids[r.json()["id"]] = seed
        stop = threading.Event()
        errors: list[BaseException] = []

        def killer() -> None:
            try:
                while not stop.is_set() and len(landed) < LANDED and len(kills) < MAX_KILLS:
                    held = holders(db)
                    live = set(children(srv.proc.pid))
                    targets = sorted((rid, pid) for rid, pid in held.items() if pid in live)
                    # Only workers holding a run are killed; with none holding one (all
                    # restarting) the killer just waits.
                    if targets:
                        rid, pid = rng.choice(targets)
                        if sigkill(pid):
                            kills.append((pid, rid))
                            # Once the process is dead its rows cannot change except by the
                            # reaper: a run still running under its worker id = it died holding
                            # it (not always the one chosen: it may have finished that and claimed
                            # the next in between).
                            wait_until(lambda p=pid: not alive(p), 10, interval=0.02, what=f"{pid} to die")
                            held_now = [r for r, p in holders(db).items() if p == pid]
                            if held_now:
                                landed.append((pid, held_now[0]))
                    stop.wait(rng.uniform(0.3, 0.9))
            except BaseException as e:
                errors.append(e)

        kt = threading.Thread(target=killer, name="killer")
        kt.start()
        try:
            def drained() -> bool:
                done = c.get("/v1/runs", params={"status": "succeeded", "limit": 1})  # keeps the API busy too
                assert done.status_code == 200
                st = audit(db).statuses
                return st.get("queued", 0) == 0 and st.get("running", 0) == 0

            wait_until(drained, 240, interval=1.0, what="all runs to finish after the kills")
        finally:
            stop.set()
            kt.join(10)
        assert not errors, errors
        wall = time.monotonic() - t0
        log = srv.log

    report = audit(db, set(ids))
    assert report.problems == [], report.problems[:10]
    assert report.statuses == {"succeeded": RUNS}, report.statuses
    assert len(landed) >= LANDED, f"only {len(landed)} of {len(kills)} kills hit a held run (queue drained first?)"
    # Every landed kill loses its claim; more "lost" is possible (a heartbeat late by a whole lease
    # on a loaded machine) and harmless, since the audit shows no second publication.
    assert report.outcomes["lost"] >= len(landed), (report.outcomes, len(landed))
    restarts = len(scan_log(log, ("; restarting",)))
    assert restarts >= len(kills), f"{restarts} restarts for {len(kills)} kills"
    bad = scan_log(log, ("Traceback", "database is locked", "deadlock"))
    assert bad == [], bad[:5]

    with db.read() as s:
        repo = RunRepository(s)
        retried = {r.id: r.result for r in repo.get_many(list(ids)).values() if r.attempts > 1}
    for run_id, result in retried.items():
        assert result == _engine_result(ids[run_id]), f"retried run {run_id} published a different result"
    print(f"\nSOAK {backend}: runs {report.runs}, kills {len(kills)} (holding a run: {len(landed)}), "
          f"lost claims {report.outcomes['lost']}, retries {report.retries}, retried runs {len(retried)}, "
          f"executions {dict(report.outcomes)}, restarts {restarts}, wall {wall:.1f} s, "
          f"failures {report.statuses.get('failed', 0)}, problems {len(report.problems)}")
