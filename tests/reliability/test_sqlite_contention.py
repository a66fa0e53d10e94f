"""SQLite under write contention: the API and 4 worker processes writing at once.

Every submission, claim, heartbeat, progress write and publication is a write transaction on one
file.  The service relies on WAL + ``busy_timeout`` + ``BEGIN IMMEDIATE`` (app/db.py) so a writer
waits for the lock instead of failing; with pysqlite's default deferred BEGIN a read-then-write
transaction gets "database is locked" at once, whatever the timeout.  Here 8 client threads submit
and poll 320 cheap runs while 4 workers drain them (~1 ms of compute each, so the workers spend
their time in claim/publish transactions: the most writes per second this service produces).  No
"database is locked" (nor any other OperationalError) may reach a client as a 5xx or appear in
the API's or a worker's log, and every run must succeed exactly once.
"""

from __future__ import annotations

import threading
from collections import Counter
from pathlib import Path

import httpx
import pytest
from service.procs import running_server, wait_until

from app.db import Database
from app.repositories import RunRepository
from sepengine.examples import jeyakumar2006

from .support import audit, scan_log

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]

THREADS = 8
PER_THREAD = 40
WORKERS = 4


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)
def test_api_and_four_workers_never_see_database_is_locked(db_url: str, db: Database, tmp_path: Path) -> None:
    case = jeyakumar2006().model_dump(mode="json")
    case["integration"]["step"] = 0.1
    body = {"case": case, "analysis": {"method": "nominal", "history": False}}
    codes: Counter[int] = Counter()
    failures: list[str] = []
    ids: list[str] = []
    lock = threading.Lock()

    with running_server(db_url, tmp_path, workers=WORKERS, extra_env={"SEP_POLL_INTERVAL_S": "0.05"}) as srv:
        def client(n: int) -> None:
            with httpx.Client(base_url=srv.base_url, timeout=60.0) as c:
                mine = []
                for i in range(PER_THREAD):
                    r = c.post("/v1/runs", json=body, headers={"Idempotency-Key": f"c{n}-{i}"})
                    with lock:
                        codes[r.status_code] += 1
                    if r.status_code != 202:
                        failures.append(f"POST {r.status_code}: {r.text[:300]}")
                        continue
                    mine.append(r.json()["id"])
                    # Poll the oldest unfinished run of this thread: reads interleaved with writes.
                    g = c.get(f"/v1/runs/{mine[0]}")
                    with lock:
                        codes[g.status_code] += 1
                    if g.status_code != 200:
                        failures.append(f"GET {g.status_code}: {g.text[:300]}")
                    elif g.json()["status"] in ("succeeded", "failed", "cancelled"):
                        mine.pop(0)
                with lock:
                    ids.extend(mine)

        threads = [threading.Thread(target=client, args=(n,)) for n in range(THREADS)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(120)
        assert not any(t.is_alive() for t in threads)

        def drained() -> bool:
            st = audit(db).statuses
            return st.get("queued", 0) == 0 and st.get("running", 0) == 0

        wait_until(drained, 120, interval=0.5, what="the workers to drain the queue")
        live = len({line.split("]")[0] for line in scan_log(srv.log, ("engine warm-up took",))})

    assert failures == [], failures[:5]
    assert set(codes) <= {200, 202}, codes
    report = audit(db)
    assert report.problems == [], report.problems[:5]
    assert report.statuses == {"succeeded": THREADS * PER_THREAD}
    assert live >= WORKERS, f"only {live} workers warmed up: the contention was not real"
    with db.read() as s:
        busy = Counter(e.worker_id for e in RunRepository(s).executions())
    assert len(busy) >= 3, f"the runs were not spread over the workers: {busy}"
    locked = scan_log(srv.log, ("database is locked", "OperationalError", "Traceback"))
    assert locked == [], locked[:5]
    print(f"\ncontention: {sum(codes.values())} requests {dict(codes)}, {report.runs} runs by "
          f"{live} workers {sorted(busy.values())}, 0 lock errors")
