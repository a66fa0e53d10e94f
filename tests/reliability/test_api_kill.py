"""SIGKILL the API processes while clients are submitting runs with idempotency keys.

The invariant: a 202 means the run (and its case) was committed, and a request that got no answer
left either everything or nothing.  Each submission carries its own inline case (distinct names,
so distinct content hashes) so a half-made submission would show as a case with no run.

The service runs two API processes (``SEP_API_PROCESSES=2``) and both are SIGKILLed at once, so
every request in flight is cut off as when a single API process died.  The supervisor survives
and restarts them; the test checks the database behind the dead processes first, then, through the
restarted ones, retries every request whose outcome the client did not learn with the same key and
body: it must come back as a replay (200, the run existed) or be created now (202), and every key
ends with exactly one run.  Finally the whole service is stopped and started again on the same
database, and the answered requests are replayed there.
"""

from __future__ import annotations

import copy
import threading
import time
from collections import Counter
from pathlib import Path

import httpx
import pytest
from service.procs import alive, running_server, wait_until
from sqlalchemy import func, select, text

from app.db import Database
from app.models import Case, Run
from sepengine.examples import jeyakumar2006

from .support import audit, children, sigkill

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]

THREADS = 8
#: The kill comes once this many runs were accepted (bounded: each thread also stops after
#: MAX_PER_THREAD requests, and every loop after the first connection error).
KILL_AFTER = 120
MAX_PER_THREAD = 200


def _body(base: dict, key: str) -> dict:
    case = copy.deepcopy(base)
    case["name"] = f"crash {key}"
    case["integration"]["step"] = 0.1
    return {"case": case, "analysis": {"method": "nominal", "history": False}}


def test_api_sigkill_loses_no_accepted_run_and_leaves_nothing_half_made(db_url: str, db: Database,
                                                                        backend: str, tmp_path: Path) -> None:
    base = jeyakumar2006().model_dump(mode="json")
    accepted: dict[str, str] = {}  # key -> run id, from a 202
    unknown: set[str] = set()  # keys whose request got no answer (in flight at the kill)
    other: list[tuple[str, int]] = []
    lock = threading.Lock()
    stop = threading.Event()

    # workers=0: only the API processes, so nothing executes and the test sees exactly what the API
    # wrote; the workers' behaviour under crashes is the other tests' subject.
    with running_server(db_url, tmp_path, workers=0, extra_env={"SEP_API_PROCESSES": "2"}) as srv:
        api = children(srv.proc.pid, "--api-fd")
        assert len(api) == 2, api

        def client(n: int) -> None:
            with httpx.Client(base_url=srv.base_url, timeout=10.0) as c:
                for i in range(MAX_PER_THREAD):
                    if stop.is_set():
                        return
                    key = f"t{n}-{i}"
                    try:
                        r = c.post("/v1/runs", json=_body(base, key), headers={"Idempotency-Key": key})
                    except httpx.HTTPError:
                        with lock:
                            unknown.add(key)
                        return
                    with lock:
                        if r.status_code == 202:
                            accepted[key] = r.json()["id"]
                        else:
                            other.append((key, r.status_code))

        threads = [threading.Thread(target=client, args=(n,)) for n in range(THREADS)]
        for t in threads:
            t.start()
        wait_until(lambda: len(accepted) >= KILL_AFTER or not any(t.is_alive() for t in threads), 60,
                   interval=0.01, what=f"{KILL_AFTER} accepted runs")
        for pid in api:
            assert sigkill(pid)  # SIGKILL, mid-stream: no shutdown handler runs
        killed_at = time.monotonic()
        for t in threads:
            t.join(20)
        stop.set()
        assert not any(t.is_alive() for t in threads)
        # A SIGKILLed process is gone once the kernel has torn down its threads, which is not
        # instantaneous: the client threads can notice the reset connections first (seen once in
        # CI, on PostgreSQL).  Bounded, so a process that survives the kill still fails the test.
        wait_until(lambda: not any(alive(p) for p in api), 10, interval=0.05, what="the killed API processes to be gone")
        assert srv.proc.poll() is None, "the supervisor died with its API processes"

        assert other == [], f"non-202 answers before the kill: {other[:5]}"
        assert len(accepted) >= KILL_AFTER
        assert unknown, "no request was in flight at the kill; the test did not exercise a crash"
        check_stored(db, backend, accepted, unknown)

        # The supervisor replaces both; the interrupted requests are finished the way a client
        # would: retried with the same key.
        replaced = wait_until(lambda: len(p := children(srv.proc.pid, "--api-fd")) == 2 and not set(p) & set(api)
                              and p, 60, what="the supervisor to restart both API processes")
        with srv.client() as c:
            wait_until(lambda: c.get("/healthz").status_code == 200, 60, what="the restarted API to answer")
            codes: Counter[int] = Counter()
            runs = stored(db)[0]
            for key in sorted(unknown):
                r = c.post("/v1/runs", json=_body(base, key), headers={"Idempotency-Key": key})
                codes[r.status_code] += 1
                assert r.status_code in (200, 202), r.text
                if key in runs:
                    assert r.status_code == 200 and r.json()["id"] == runs[key]
                accepted[key] = r.json()["id"]
        retried_at = time.monotonic()
        log = srv.log.read_text()
        assert log.count("exited with -9; restarting") == 2, log[-3000:]  # "API process slot i: pid ..."

    # A whole new service on the same database: answered requests replay to the same runs.
    with running_server(db_url, tmp_path, workers=0) as srv2, srv2.client() as c:
        for key in sorted(accepted)[:20]:
            r = c.post("/v1/runs", json=_body(base, key), headers={"Idempotency-Key": key})
            assert r.status_code == 200 and r.json()["id"] == accepted[key]
    runs, n_cases, orphans, headless = stored(db)
    assert runs == accepted and n_cases == len(accepted) and orphans == headless == 0
    report = audit(db)
    assert report.statuses == {"queued": len(accepted)}
    assert [p for p in report.problems if "still queued" not in p] == []
    print(f"\n{backend}: accepted before kill {len(accepted) - len(unknown)}, in flight {len(unknown)} "
          f"(retried: {dict(codes)}); API processes {api} -> {replaced}, restart+retry took "
          f"{retried_at - killed_at:.1f} s")


def stored(db: Database) -> tuple[dict[str, str], int, int, int]:
    """(key -> run id, number of cases, cases without a run, runs without a case)."""
    with db.read() as s:
        runs = dict(s.execute(select(Run.idempotency_key, Run.id)).all())
        cases = s.scalar(select(func.count()).select_from(Case))
        orphans = s.scalar(select(func.count()).select_from(Case).where(
            ~select(Run.id).where(Run.case_id == Case.id).exists()))
        headless = s.scalar(select(func.count()).select_from(Run).where(
            ~select(Case.id).where(Case.id == Run.case_id).exists()))
    return runs, int(cases or 0), int(orphans or 0), int(headless or 0)


def check_stored(db: Database, backend: str, accepted: dict[str, str], unknown: set[str]) -> None:
    """Right after the kill: every 202 is stored with its id, nothing appeared for a key never sent,
    and no submission is half made."""
    if backend == "sqlite":
        with db.read() as s:
            assert s.execute(text("PRAGMA integrity_check")).scalar() == "ok"
    runs, n_cases, orphans, headless = stored(db)
    assert {k: runs.get(k) for k in accepted} == accepted, "an accepted run was lost or changed id"
    assert set(runs) <= set(accepted) | unknown, "a run appeared for a key never sent"
    assert orphans == 0 and headless == 0, f"half-made submissions: {orphans} case(s) without run, {headless} run(s) without case"
    assert n_cases == len(runs)
