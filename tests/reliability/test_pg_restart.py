"""The PostgreSQL server crashes and restarts while the service is under load.

The machine's own PostgreSQL is shared, so the test starts a private throwaway cluster (initdb into
a temporary directory, ``pg_ctl start`` on a free port, as the ``postgres`` user when run as root),
runs the service (API + 2 workers) on it, and has 4 client threads submit runs (each with its own
Idempotency-Key) and read them back.  After 20 runs are accepted, the server is stopped with
``pg_ctl stop -m immediate`` (the postmaster and its backends quit at once, no checkpoint: a
crash), left down for 3 s, and started again (crash recovery).  Then:

* the API and the workers recover by themselves: the load goes on and 20 more runs are accepted,
  and no worker process was restarted (the pool's pre-ping replaces the dead connections; the
  worker loop retries with backoff instead of exiting);
* during the outage the clients see only ``503`` problem+json (never a traceback, never a 500);
* every request that got no 2xx is retried with its key: each is answered 200 (it had been
  committed) or 202 (it is created now);
* every run that got a 202 (or a 200 on retry) finishes ``succeeded``, exactly once (``audit``).

Skips with the reason when initdb/pg_ctl are not installed, and fails instead when
``SEP_REQUIRE_POSTGRES=1``.
"""

from __future__ import annotations

import glob
import json
import os
import pwd
import shutil
import subprocess
import tempfile
import threading
import time
import uuid
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest
from service.procs import free_port, running_server, wait_until

from app.db import Database, upgrade_to_head
from sepengine.examples import jeyakumar2006

from .support import audit, children, scan_log

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]

CLIENTS = 4
BEFORE = 20  # runs accepted before the crash
AFTER = 20  # runs accepted after the restart (the API recovered)
DOWN_S = 3.0
ENV = {"SEP_LEASE_SECONDS": "3", "SEP_REAP_INTERVAL_S": "0.5", "SEP_POLL_INTERVAL_S": "0.1",
       "SEP_MAX_ATTEMPTS": "6"}


def _pg_bin() -> Path | None:
    for d in sorted(glob.glob("/usr/lib/postgresql/*/bin"), key=lambda p: int(Path(p).parent.name), reverse=True):
        if Path(d, "initdb").exists() and Path(d, "pg_ctl").exists():
            return Path(d)
    found = shutil.which("pg_ctl")
    return Path(found).parent if found and shutil.which("initdb") else None


@dataclass
class Cluster:
    url: str
    bin: Path
    data: Path
    log: Path
    port: int
    socket_dir: Path
    as_user: list[str]

    def _ctl(self, *args: str) -> None:
        subprocess.run([*self.as_user, str(self.bin / "pg_ctl"), "-D", str(self.data), *args], check=True,
                       capture_output=True, timeout=120)

    def start(self) -> None:
        self._ctl("-l", str(self.log), "-w", "-t", "60", "-o",
                  f"-p {self.port} -k {self.socket_dir} -c listen_addresses=127.0.0.1 -c fsync=off", "start")

    def crash(self) -> None:
        self._ctl("-m", "immediate", "-w", "stop")


@pytest.fixture
def cluster() -> Iterator[Cluster]:
    bin_dir = _pg_bin()
    if bin_dir is None:
        msg = "initdb/pg_ctl not installed (apt-get install postgresql): no private cluster to restart"
        if os.environ.get("SEP_REQUIRE_POSTGRES") == "1":
            pytest.fail(msg)
        pytest.skip(msg)
    base = Path(tempfile.mkdtemp(prefix="sep-pgrestart-"))
    as_user: list[str] = []
    if os.geteuid() == 0:  # initdb refuses to run as root
        pw = pwd.getpwnam("postgres")
        os.chown(base, pw.pw_uid, pw.pw_gid)
        as_user = ["runuser", "-u", "postgres", "--"]
    c = Cluster(url="", bin=bin_dir, data=base / "data", log=base / "postgres.log", port=free_port(),
                socket_dir=base, as_user=as_user)
    c.url = f"postgresql+psycopg://postgres@127.0.0.1:{c.port}/postgres"
    try:
        subprocess.run([*as_user, str(bin_dir / "initdb"), "-D", str(c.data), "-U", "postgres", "-A", "trust",
                        "-E", "UTF8", "--no-sync", "--no-instructions"], check=True, capture_output=True, timeout=120)
        c.start()
        yield c
    finally:
        try:
            c.crash()
        except subprocess.CalledProcessError:
            pass  # never started, or already down
        shutil.rmtree(base, ignore_errors=True)


def _body(body: dict, seed: int) -> dict:
    return {**body, "analysis": {**body["analysis"], "seed": seed}}


@dataclass
class Answer:
    key: str  # "" for a read
    seed: int
    status: int | None  # None: no HTTP answer (transport error)
    content_type: str
    text: str
    at: float


def test_pg_crash_and_restart_under_load(cluster: Cluster, tmp_path: Path) -> None:
    upgrade_to_head(cluster.url)
    db = Database.connect(cluster.url)
    case = jeyakumar2006().model_copy(deep=True)
    case.integration.step = 0.1
    body = {"case": case.model_dump(mode="json"), "analysis": {"method": "montecarlo", "samples": 2000, "seed": 1}}
    answers: list[Answer] = []
    reads: Counter[int | None] = Counter()
    lock = threading.Lock()
    stop = threading.Event()
    try:
        with running_server(cluster.url, tmp_path, workers=2, extra_env=ENV) as srv:
            workers_before = children(srv.proc.pid)

            def client(i: int) -> None:
                with httpx.Client(base_url=srv.base_url, timeout=30.0) as c:
                    last: str | None = None
                    while not stop.is_set():
                        key, seed = str(uuid.uuid4()), len(answers)
                        try:
                            r = c.post("/v1/runs", json=_body(body, seed), headers={"Idempotency-Key": key})
                            a = Answer(key, seed, r.status_code, r.headers.get("content-type", ""), r.text,
                                       time.monotonic())
                            if r.status_code == 202:
                                last = r.json()["id"]
                        except httpx.HTTPError as e:
                            a = Answer(key, seed, None, "", repr(e), time.monotonic())
                        with lock:
                            answers.append(a)
                        if last is not None:
                            try:
                                g = c.get(f"/v1/runs/{last}")
                                code: int | None = g.status_code
                                if g.status_code >= 500:
                                    with lock:
                                        answers.append(Answer("", -1, g.status_code, g.headers.get("content-type", ""),
                                                              g.text, time.monotonic()))
                            except httpx.HTTPError:
                                code = None
                            with lock:
                                reads[code] += 1
                        stop.wait(0.05)

            threads = [threading.Thread(target=client, args=(i,), name=f"client-{i}") for i in range(CLIENTS)]
            for t in threads:
                t.start()
            try:
                def accepted() -> int:
                    with lock:
                        return sum(a.status == 202 for a in answers)

                wait_until(lambda: accepted() >= BEFORE, 120, what=f"{BEFORE} runs accepted before the crash")
                t_crash = time.monotonic()
                cluster.crash()
                time.sleep(DOWN_S)
                cluster.start()
                t_up = time.monotonic()
                n_up = accepted()
                wait_until(lambda: accepted() >= n_up + AFTER, 120,
                           what=f"{AFTER} more runs accepted after the restart (the API recovered)")
            finally:
                stop.set()
                for t in threads:
                    t.join(60)
            first_ok_after = min((a.at for a in answers if a.status == 202 and a.at > t_up), default=float("nan"))

            # Retry every request that got no 2xx with its key: committed (200) or created now (202).
            retried: Counter[int] = Counter()
            with httpx.Client(base_url=srv.base_url, timeout=30.0) as c:
                ids = set()
                for a in list(answers):
                    if not a.key or a.status == 202:
                        continue
                    r = c.post("/v1/runs", json=_body(body, a.seed), headers={"Idempotency-Key": a.key})
                    retried[r.status_code] += 1
                    assert r.status_code in (200, 202), r.text
                    ids.add(r.json()["id"])
                for a in answers:
                    if a.status == 202:
                        ids.add(json.loads(a.text)["id"])

                def drained() -> bool:
                    st = audit(db).statuses
                    return st.get("queued", 0) == 0 and st.get("running", 0) == 0

                wait_until(drained, 180, interval=0.5, what="every accepted run to finish")
            workers_after = children(srv.proc.pid)
            log = srv.log
        report = audit(db, ids)
    finally:
        db.dispose()

    codes = Counter(a.status for a in answers)
    db_warnings = len([line for line in scan_log(log, ("database unavailable",)) if "app.worker" in line])
    api_warnings = len([line for line in scan_log(log, ("database unavailable on",)) if "app.problems" in line])
    print(f"\nPG RESTART: answers {dict(codes)}, reads {dict(reads)}, outage {t_up - t_crash:.1f} s, "
          f"first 202 {first_ok_after - t_up:.2f} s after the restart, retried {dict(retried)}, runs {len(ids)} "
          f"(statuses {dict(report.statuses)}), executions {dict(report.outcomes)}, retries {report.retries}, "
          f"worker 'database unavailable' lines {db_warnings}, API ones {api_warnings}, "
          f"tracebacks in the log {len(scan_log(log, ('Traceback',)))}")
    bad = [a for a in answers if a.status is not None and a.status >= 400
           and not (a.status == 503 and a.content_type.startswith("application/problem+json"))]
    assert bad == [], [(a.status, a.content_type, a.text[:300]) for a in bad[:5]]
    assert not any("Traceback" in a.text for a in answers)
    assert codes[None] == 0, [a.text for a in answers if a.status is None][:3]  # the API itself never went away
    assert report.problems == [], report.problems[:10]
    assert report.statuses == {"succeeded": len(ids)}, report.statuses
    assert workers_after == workers_before, "a worker was restarted: it did not survive the outage by itself"
    assert scan_log(log, ("; restarting",)) == []
    assert scan_log(log, ("Traceback",)) == []  # the outage is logged as one line per event

