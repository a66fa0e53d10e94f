"""Run the whole service: migrations, the API (uvicorn, in this process) and ``SEP_WORKERS``
worker processes (``python -m app.worker``) under a supervisor that restarts one that dies.

Shutdown: SIGTERM or SIGINT stops uvicorn gracefully, then every worker gets SIGTERM (it stops at
its next checkpoint and hands an unfinished run back to the queue), then SIGKILL after a grace
period.  Workers are started with ``--parent-pid`` and exit by themselves if this process dies
without cleaning up (e.g. SIGKILL), so no orphan keeps running.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from types import FrameType

import uvicorn

from .auth import KeyService, is_loopback
from .db import Database, upgrade_to_head
from .main import create_app
from .settings import Settings

log = logging.getLogger("app.serve")

#: How long a worker may take to stop after SIGTERM before it is killed, s.
STOP_GRACE_S = 15.0
#: Least time between two restarts of the same worker slot, s (a crash loop must not spin).
RESTART_BACKOFF_S = 2.0


def settings_env(settings: Settings) -> dict[str, str]:
    """This process's environment plus every setting as SEP_*, so workers see CLI overrides too."""
    env = dict(os.environ)
    for name, value in settings.model_dump().items():
        env[f"SEP_{name.upper()}"] = json.dumps(value) if isinstance(value, bool) else str(value)
    return env


class Supervisor:
    """Keeps ``settings.workers`` worker processes alive until ``stop``."""

    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.env = settings_env(settings)
        self.procs: list[subprocess.Popen[bytes] | None] = [None] * settings.workers
        self.started_at: list[float] = [0.0] * settings.workers
        self._stopping = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._watch, name="supervisor", daemon=True)

    def _spawn(self, slot: int) -> None:
        cmd = [sys.executable, "-m", "app.worker", "--parent-pid", str(os.getpid())]
        self.procs[slot] = subprocess.Popen(cmd, env=self.env)
        self.started_at[slot] = time.monotonic()
        log.info("worker slot %d: started pid %d", slot, self.procs[slot].pid)  # type: ignore[union-attr]

    def start(self) -> None:
        with self._lock:
            for slot in range(len(self.procs)):
                self._spawn(slot)
        self._thread.start()

    def _watch(self) -> None:
        while not self._stopping.wait(0.5):
            with self._lock:
                if self._stopping.is_set():
                    return
                for slot, proc in enumerate(self.procs):
                    if proc is None or proc.poll() is None:
                        continue
                    if time.monotonic() - self.started_at[slot] < RESTART_BACKOFF_S:
                        continue
                    log.warning("worker slot %d: pid %d exited with %s; restarting", slot, proc.pid, proc.returncode)
                    self._spawn(slot)

    def pids(self) -> list[int]:
        with self._lock:
            return [p.pid for p in self.procs if p is not None and p.poll() is None]

    def stop(self) -> None:
        """SIGTERM every worker, wait for them, SIGKILL whatever is left."""
        self._stopping.set()
        with self._lock:
            live = [p for p in self.procs if p is not None and p.poll() is None]
            for p in live:
                p.send_signal(signal.SIGTERM)
            deadline = time.monotonic() + STOP_GRACE_S
            for p in live:
                try:
                    p.wait(timeout=max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    log.warning("worker pid %d did not stop in %.0f s; killing it", p.pid, STOP_GRACE_S)
                    p.kill()
                    p.wait()
        if self._thread.is_alive():
            self._thread.join()


def exposed_without_keys(settings: Settings) -> bool:
    """Whether the API would listen beyond loopback while no API key exists: authentication would
    be required and nobody could pass it, or (worse, were the rule different) it would be open."""
    db = Database.connect(settings.database_url, sqlite_busy_timeout_ms=settings.sqlite_busy_timeout_ms)
    try:
        return not is_loopback(settings.host) and not KeyService(db).any_active()
    finally:
        db.dispose()


def serve(settings: Settings) -> int:
    """Apply migrations, start the workers and the API; return when stopped by a signal.  Refuses
    (exit 2, before binding anything) to listen on a non-loopback address while no key exists."""
    upgrade_to_head(settings.database_url)
    if exposed_without_keys(settings):
        log.error("refusing to listen on %s: it is not a loopback address and no API key exists; create one "
                  "with `sepengine keys create --name NAME` or listen on 127.0.0.1", settings.host)
        return 2
    stopping = threading.Event()

    def _on_signal(signum: int, _frame: FrameType | None) -> None:
        # uvicorn handles the signal while it runs and re-raises it after its graceful shutdown;
        # this handler then only records it, so the workers are stopped below instead of the
        # process dying with them still running.
        stopping.set()

    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    supervisor = Supervisor(settings)
    supervisor.start()
    try:
        config = uvicorn.Config(create_app(settings), host=settings.host, port=settings.port,
                                log_level="info", lifespan="on")
        uvicorn.Server(config).run()
    finally:
        log.info("stopping %d worker(s)", len(supervisor.pids()))
        supervisor.stop()
    return 0


def main(argv: list[str] | None = None) -> int:
    import argparse

    from .cli import add_overrides, settings_from_args

    parser = argparse.ArgumentParser(prog="python -m app.serve", description="Run the sepengine service.")
    add_overrides(parser, workers=True)
    args = parser.parse_args(argv)
    configure_logging()
    return serve(settings_from_args(args))


def configure_logging() -> None:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s[%(process)d] %(message)s")


if __name__ == "__main__":
    sys.exit(main())
