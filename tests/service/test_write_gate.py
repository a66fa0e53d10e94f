"""The SQLite write gate (app.db.WriteGate): one writer per process, one process at a time, a
holder's death frees it, a wait has a deadline that ends as SQLite's own "database is locked"
(which the API answers 503), and nothing is gated on PostgreSQL."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from sqlalchemy.exc import OperationalError

from app.db import Database, WriteGate, upgrade_to_head, write_gate
from app.main import create_app
from app.settings import Settings

#: A process that takes the gate's file lock the way WriteGate does, says so, and keeps it.
HOLDER = """
import fcntl, os, sys, time
fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT, 0o644)
fcntl.flock(fd, fcntl.LOCK_EX)
print("held", flush=True)
time.sleep(float(sys.argv[2]))
"""


def _holder(path: Path, seconds: float) -> subprocess.Popen[str]:
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(path), str(seconds)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "held"
    return proc


def test_threads_of_one_process_take_turns(tmp_path: Path) -> None:
    gate = WriteGate(tmp_path / "x.db.write.lock", timeout_s=5.0)
    inside, overlaps = [0], []

    def write(k: int) -> None:
        for _ in range(20):
            with gate.hold():
                inside[0] += 1
                overlaps.append(inside[0])
                time.sleep(0.0005)
                inside[0] -= 1

    threads = [threading.Thread(target=write, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(overlaps) == 80 and max(overlaps) == 1
    gate.close()


def test_a_process_waits_for_another_and_gets_the_gate_when_it_lets_go(tmp_path: Path) -> None:
    path = tmp_path / "x.db.write.lock"
    holder = _holder(path, 0.6)
    gate = WriteGate(path, timeout_s=10.0)
    t0 = time.monotonic()
    with gate.hold():
        waited = time.monotonic() - t0
    holder.wait()
    # It waited for the holder (which kept the lock ~0.6 s after saying so), and got the gate
    # promptly once it was released: the poll's pause is at most a millisecond.
    assert 0.3 < waited < 5.0
    gate.close()


def test_a_killed_holder_frees_the_gate(tmp_path: Path) -> None:
    path = tmp_path / "x.db.write.lock"
    holder = _holder(path, 60.0)
    gate = WriteGate(path, timeout_s=10.0)
    threading.Timer(0.3, holder.send_signal, args=(signal.SIGKILL,)).start()
    t0 = time.monotonic()
    with gate.hold():
        waited = time.monotonic() - t0
    holder.wait()
    assert waited < 5.0  # the kernel dropped the dead process's flock
    gate.close()


def test_a_wait_past_the_timeout_is_sqlites_database_is_locked(tmp_path: Path) -> None:
    path = tmp_path / "x.db.write.lock"
    holder = _holder(path, 30.0)
    try:
        gate = WriteGate(path, timeout_s=0.2)
        t0 = time.monotonic()
        with pytest.raises(OperationalError, match="database is locked"), gate.hold():
            pass
        assert 0.15 < time.monotonic() - t0 < 3.0
        # The thread lock was given back: once the other process lets go, this one writes.
        holder.kill()
        holder.wait()
        with gate.hold():
            pass
        gate.close()
    finally:
        holder.kill()
        holder.wait()


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork()")
def test_a_forked_child_does_not_share_its_parents_hold(tmp_path: Path) -> None:
    """flock belongs to the open file description, which fork() shares: a child that reused its
    parent's descriptor would find the lock already its own."""
    gate = WriteGate(tmp_path / "x.db.write.lock", timeout_s=0.2)
    with gate.hold():
        pid = os.fork()
        if pid == 0:  # the child: the parent holds the gate, so this must time out
            gate._threads = threading.Lock()  # the parent's thread lock is held in the copied memory
            try:
                with gate.hold():
                    os._exit(1)
            except OperationalError:
                os._exit(0)
            os._exit(2)
        _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0
    gate.close()


def test_only_a_sqlite_file_has_a_gate(tmp_path: Path) -> None:
    assert write_gate("sqlite:///:memory:", 1.0) is None
    assert write_gate("postgresql+psycopg://postgres@127.0.0.1:5432/test", 1.0) is None
    gate = write_gate(f"sqlite:///{tmp_path / 'sub' / 'a.db'}", 1.5)
    assert gate is not None and gate.path == tmp_path / "sub" / "a.db.write.lock" and gate.timeout_s == 1.5


def test_the_api_answers_503_while_another_process_keeps_the_gate(tmp_path: Path, cheap_case: dict) -> None:
    from fastapi.testclient import TestClient

    url = f"sqlite:///{tmp_path / 'sep.db'}"
    upgrade_to_head(url)
    settings = Settings(database_url=url, workers=0, sqlite_busy_timeout_ms=300)
    db = Database.connect(url, sqlite_busy_timeout_ms=settings.sqlite_busy_timeout_ms)
    assert db.gate is not None
    holder = _holder(db.gate.path, 30.0)
    try:
        with TestClient(create_app(settings, db), raise_server_exceptions=False) as c:
            r = c.post("/v1/runs", json={"case": cheap_case, "analysis": {"method": "nominal"}})
            assert r.status_code == 503, r.text
            assert r.headers["content-type"].startswith("application/problem+json")
            assert "Retry-After" in r.headers
            assert "Traceback" not in r.text
            holder.kill()
            holder.wait()
            r = c.post("/v1/runs", json={"case": cheap_case, "analysis": {"method": "nominal"}})
            assert r.status_code == 202, r.text
    finally:
        holder.kill()
        holder.wait()
        db.dispose()
