"""Starting real service processes for end-to-end tests (127.0.0.1 only)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[2]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def alive(pid: int) -> bool:
    """True while ``pid`` exists and is not a zombie."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError, IndexError):  # ESRCH: the pid vanished mid-read
        return False
    return state != "Z"


def service_env(db_url: str, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("SEP_")}
    env.update({"SEP_DATABASE_URL": db_url, "SEP_POLL_INTERVAL_S": "0.2", "SEP_REAP_INTERVAL_S": "2",
                "SEP_HOST": "127.0.0.1"}, **extra)
    return env


@dataclass
class Server:
    proc: subprocess.Popen[bytes]
    base_url: str
    log: Path

    def client(self) -> httpx.Client:
        return httpx.Client(base_url=self.base_url, timeout=30.0)


def wait_until(predicate, timeout: float, interval: float = 0.2, what: str = "condition"):  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


@contextmanager
def running_server(db_url: str, tmp: Path, workers: int, ready_timeout: float = 300.0,
                   extra_env: dict[str, str] | None = None) -> Iterator[Server]:
    """``python -m app.serve`` on a free port; waits for /readyz (or /healthz with no workers)."""
    port = free_port()
    log = tmp / f"serve-{port}.log"
    env = service_env(db_url, SEP_PORT=str(port), SEP_WORKERS=str(workers),
                      SEP_READY_REQUIRES_WORKER="true" if workers else "false", **(extra_env or {}))
    with log.open("wb") as out:
        proc = subprocess.Popen([sys.executable, "-m", "app.serve"], cwd=REPO, env=env, stdout=out,
                                stderr=subprocess.STDOUT)
    server = Server(proc, f"http://127.0.0.1:{port}", log)
    try:
        def ready() -> bool:
            if proc.poll() is not None:
                raise AssertionError(f"server exited with {proc.returncode}:\n{log.read_text()}")
            try:
                return httpx.get(server.base_url + "/readyz", timeout=2).status_code == 200
            except httpx.HTTPError:
                return False

        wait_until(ready, ready_timeout, what="/readyz")
        yield server
    finally:
        stop_processes([proc])


def stop_processes(procs: list[subprocess.Popen[bytes]], grace_s: float = 30.0) -> None:
    """SIGTERM each process, wait up to ``grace_s`` in total, SIGKILL the rest: a test never leaves
    a worker behind, even when it fails."""
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + grace_s
    for p in procs:
        try:
            p.wait(max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
