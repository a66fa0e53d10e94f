"""Run the whole service: migrations, ``SEP_API_PROCESSES`` HTTP API processes on one port, and
``SEP_WORKERS`` worker processes (``python -m app.worker``), under a supervisor (this process)
that restarts any of them that dies.

Process layout::

    python -m app.serve                     supervisor: migrates, binds the port, supervises
      ├─ python -m app.serve --api-fd N     API process: uvicorn on its slot's socket  x SEP_API_PROCESSES
      └─ python -m app.worker               queue worker                               x SEP_WORKERS

One Python process serves one request at a time (the GIL), so with a single API process a burst of
submits queues behind it however many cores are idle; several processes serve a burst in
parallel.  The supervisor binds and listens itself - one socket per API slot, all on
``SEP_HOST:SEP_PORT`` with ``SO_REUSEPORT`` (see ``bind``) - and hands each slot's process its
socket (``pass_fds``).  A dead API process is replaced like a dead worker; its siblings keep
serving meanwhile, and the connections the kernel gives its slot wait in the slot's backlog (the
supervisor keeps the socket open) until the replacement accepts them: late, but not refused.

Start: the port is claimed (``app.portguard``: one ``serve`` per port), the migrations applied,
the sockets bound; the API processes start first and the workers once those are ready to accept
(``Supervisor.start``), so that after a restart the API answers before the workers' kernel
loading, or compiling (``app.warmup``), takes the cores.

Shutdown: SIGTERM or SIGINT makes the supervisor SIGTERM every child - an API process finishes
its requests in flight (uvicorn's graceful shutdown), a worker stops at its next checkpoint and
hands an unfinished run back to the queue - and SIGKILL what is left after a grace period.
Children are started with ``--parent-pid`` and ask the kernel for SIGTERM when the supervisor dies
(``prctl(PR_SET_PDEATHSIG)``, ``app.worker.exit_with_parent``), so a SIGKILLed supervisor leaves no
orphan either.
"""

from __future__ import annotations

import errno
import json
import logging
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from types import FrameType
from typing import Any

import uvicorn

from . import portguard
from .auth import KeyService, is_loopback
from .db import Database, upgrade_to_head
from .httpserver import uvicorn_config
from .settings import Settings

log = logging.getLogger("app.serve")

#: How long a child may take to stop after SIGTERM before it is killed, s.
STOP_GRACE_S = 15.0
#: Least time between two restarts of the same slot, s (a crash loop must not spin).
RESTART_BACKOFF_S = 2.0
#: Pending connections the shared socket queues while every API process is busy (uvicorn's default).
BACKLOG = 2048
#: Longest wait for the API processes to be ready before the workers are started anyway, s.
API_READY_WAIT_S = 30.0
#: How often an API process checks that its supervisor is still its parent (where prctl is missing), s.
PARENT_CHECK_S = 1.0


def settings_env(settings: Settings) -> dict[str, str]:
    """This process's environment plus every setting as SEP_*, so children see CLI overrides too."""
    env = dict(os.environ)
    for name, value in settings.model_dump().items():
        env[f"SEP_{name.upper()}"] = json.dumps(value) if isinstance(value, bool) else str(value)
    return env


@dataclass
class Slot:
    """One supervised child: an API process or a worker, restarted in place when it exits."""

    kind: str  # "API process" or "worker"
    index: int
    cmd: list[str]
    pass_fds: tuple[int, ...] = ()
    proc: subprocess.Popen[bytes] | None = None
    started_at: float = 0.0

    @property
    def name(self) -> str:
        return f"{self.kind} slot {self.index}"


class Supervisor:
    """Keeps one API process per listening socket given (``listen_fds``, one per slot: a
    restarted process takes its slot's socket) and ``settings.workers`` worker processes alive
    until ``stop``."""

    def __init__(self, settings: Settings, listen_fds: list[int] | None = None) -> None:
        self.settings = settings
        self.env = settings_env(settings)
        parent = ["--parent-pid", str(os.getpid())]
        self.slots: list[Slot] = []
        self.slots += [Slot("API process", i, [sys.executable, "-m", "app.serve", "--api-fd", str(fd), *parent],
                            pass_fds=(fd,)) for i, fd in enumerate(listen_fds or [])]
        self.slots += [Slot("worker", i, [sys.executable, "-m", "app.worker", *parent])
                       for i in range(settings.workers)]
        self._stopping = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._watch, name="supervisor", daemon=True)

    def _spawn(self, slot: Slot, ready_fd: int | None = None) -> None:
        cmd, fds = slot.cmd, slot.pass_fds
        if ready_fd is not None:
            cmd, fds = [*cmd, "--ready-fd", str(ready_fd)], (*fds, ready_fd)
        slot.proc = subprocess.Popen(cmd, env=self.env, pass_fds=fds)
        slot.started_at = time.monotonic()
        log.info("%s: started pid %d", slot.name, slot.proc.pid)

    def start(self) -> None:
        """Start the API processes, then - once they are ready to accept, or after
        ``API_READY_WAIT_S`` - the workers.  Started together, the workers' imports and kernel
        loading (or compiling) took the cores the API processes' imports wanted: after a restart
        of the whole service under load the API answered only after 15-23 s.  A restarted child
        later is started at once."""
        api = [s for s in self.slots if s.kind == "API process"]
        with self._lock:
            pipes = []
            for slot in api:
                r, w = os.pipe()
                self._spawn(slot, ready_fd=w)
                os.close(w)
                pipes.append(r)
        t0 = time.monotonic()
        waiting, ready = set(pipes), 0
        while waiting and not self._stopping.is_set() and time.monotonic() - t0 < API_READY_WAIT_S:
            readable, _, _ = select.select(list(waiting), [], [], 0.2)
            for r in readable:  # a byte (ready) or end of file (the process died: its restart is the watcher's)
                ready += os.read(r, 1) == b"r"
                waiting.discard(r)
        for r in pipes:
            os.close(r)
        if api:
            log.info("%d of %d API process(es) ready after %.1f s; starting %d worker(s)", ready, len(api),
                     time.monotonic() - t0, self.settings.workers)
        with self._lock:
            if not self._stopping.is_set():
                for slot in self.slots:
                    if slot.kind != "API process":
                        self._spawn(slot)
        self._thread.start()

    def _watch(self) -> None:
        while not self._stopping.wait(0.5):
            with self._lock:
                if self._stopping.is_set():
                    return
                for slot in self.slots:
                    proc = slot.proc
                    if proc is None or proc.poll() is None:
                        continue
                    if time.monotonic() - slot.started_at < RESTART_BACKOFF_S:
                        continue
                    log.warning("%s: pid %d exited with %s; restarting", slot.name, proc.pid, proc.returncode)
                    self._spawn(slot)

    def pids(self, kind: str | None = None) -> list[int]:
        """Pids of the live children (of one kind: "API process" or "worker")."""
        with self._lock:
            return [s.proc.pid for s in self.slots if s.proc is not None and s.proc.poll() is None
                    and (kind is None or s.kind == kind)]

    def request_stop(self) -> None:
        """Stop restarting children (safe from a signal handler: it only sets an event)."""
        self._stopping.set()

    def stop(self) -> None:
        """SIGTERM every child, wait for them all, SIGKILL whatever is left after the grace period."""
        self._stopping.set()
        with self._lock:
            live = [s.proc for s in self.slots if s.proc is not None and s.proc.poll() is None]
            for p in live:
                p.send_signal(signal.SIGTERM)
            deadline = time.monotonic() + STOP_GRACE_S
            for p in live:
                try:
                    p.wait(timeout=max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    log.warning("pid %d did not stop in %.0f s; killing it", p.pid, STOP_GRACE_S)
                    p.kill()
                    p.wait()
        if self._thread.is_alive():
            self._thread.join()


def exposed_without_keys(settings: Settings) -> bool:
    """Whether the API would listen beyond loopback while no API key exists: authentication would
    be required and nobody could pass it, or (worse, were the rule different) it would be open."""
    db = Database.for_settings(settings)
    try:
        return not is_loopback(settings.host) and not KeyService(db).any_active()
    finally:
        db.dispose()


def bind(settings: Settings) -> list[socket.socket]:
    """One listening socket per API process, all on ``SEP_HOST:SEP_PORT`` with ``SO_REUSEPORT``,
    so the kernel spreads new connections evenly over them (by a hash of the connection's
    addresses).  One socket shared by every process would not: each connection goes to whichever
    process wakes first, and with idle processes that is nearly always the same one - a test
    with 50 keep-alive clients saw 784 submits on one process and 91 on the other.  The
    supervisor keeps every socket open and listening, so connections that arrive while a slot's
    process starts or restarts wait in that socket's backlog instead of being refused.

    ``SO_REUSEPORT`` would let a second ``serve`` of the same user join the port silently, so the
    caller claims the port first (``app.portguard``) and this checks that nobody else listens on
    it.  Raises ``PortBusy`` if the port is taken (exit 2); exits with status 3 if the address
    cannot be bound for another reason (as uvicorn does)."""
    family = socket.AF_INET6 if ":" in settings.host else socket.AF_INET
    socks: list[socket.socket] = []
    port = settings.port
    if port:
        portguard.check_free(settings.host, port, log=log)
    try:
        for _ in range(settings.api_processes):
            sock = socket.socket(family, socket.SOCK_STREAM)
            socks.append(sock)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            if settings.api_processes > 1:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            sock.bind((settings.host, port))
            port = sock.getsockname()[1]  # with SEP_PORT=0 the first socket picks, the others follow
            sock.listen(BACKLOG)
            sock.set_inheritable(True)
    except OSError as e:
        for sock in socks:
            sock.close()
        if e.errno == errno.EADDRINUSE:
            raise portguard.PortBusy(f"port {port} is in use by {portguard.holder_of(settings.host, port)}; "
                                     "stop it or choose another port (SEP_PORT or --port)") from e
        log.error("cannot listen on %s: %s", url_host(settings.host, port), e)
        sys.exit(3)
    return socks


def url_host(host: str, port: int) -> str:
    """``host:port`` as a URL writes it (an IPv6 address in brackets)."""
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


def serve(settings: Settings) -> int:
    """Apply migrations, bind the socket, start the API processes and the workers; return when
    stopped by a signal.  Refuses (exit 2, before binding anything) to listen on a non-loopback
    address while no key exists, and (exit 2, before migrating anything) to start on a port in use."""
    try:
        claim = portguard.claim(settings.port) if settings.port else None
    except portguard.PortBusy as e:
        log.error("%s", e)
        return 2
    upgrade_to_head(settings.database_url)
    if exposed_without_keys(settings):
        log.error("refusing to listen on %s: it is not a loopback address and no API key exists; create one "
                  "with `sepengine keys create --name NAME` or listen on 127.0.0.1", settings.host)
        if claim is not None:
            claim.release()
        return 2
    stopping = threading.Event()
    try:
        socks = bind(settings)
    except portguard.PortBusy as e:
        log.error("%s", e)
        if claim is not None:
            claim.release()
        return 2
    if claim is None:  # SEP_PORT=0: the kernel chose a free port; claim it for the record
        claim = portguard.claim(socks[0].getsockname()[1])
    supervisor = Supervisor(settings, listen_fds=[s.fileno() for s in socks])

    def _on_signal(signum: int, _frame: FrameType | None) -> None:
        supervisor.request_stop()  # first, so no child that exits on the same signal is restarted
        stopping.set()

    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    log.info("supervisor pid %d: listening on http://%s for %d API process(es); %d worker(s)", os.getpid(),
             url_host(settings.host, socks[0].getsockname()[1]), settings.api_processes, settings.workers)
    supervisor.start()
    try:
        while not stopping.wait(3600):
            pass
    finally:
        log.info("stopping %d API process(es) and %d worker(s)", len(supervisor.pids("API process")),
                 len(supervisor.pids("worker")))
        supervisor.stop()
        for sock in socks:
            sock.close()
        claim.release()
    return 0


#: Requests an API process answers itself, in-process, before it accepts connections; none
#: writes anything (an unknown run, an empty list page, an invalid submission).
#: The submission names both a case and a case id, so it is refused (422) after the case itself
#: was validated.
WARM_UP = (("GET", "/healthz", None), ("GET", "/readyz", None), ("GET", "/v1/runs?limit=1", None),
           ("GET", "/v1/runs/warm-up", None), ("GET", "/v1/cases?limit=1", None), ("POST", "/v1/runs", "case"))


def warm_up(app: Any) -> None:
    """Serve a few requests in-process before accepting connections.  A fresh process builds
    FastAPI's routes, pydantic's validators, SQLAlchemy's compiled statements and its first
    database connection on its first requests (a first submit took 175 ms here, the next 8 ms);
    with 50 clients arriving at once, that cold start made the first seconds after a (re)start the
    slowest of all.  Failures are logged, never fatal: the process then just starts cold."""
    import asyncio

    import httpx

    from sepengine.examples import jeyakumar2006

    async def requests() -> None:
        transport = httpx.ASGITransport(app=app, client=("127.0.0.1", 0))
        async with httpx.AsyncClient(transport=transport, base_url="http://127.0.0.1") as client:
            for method, path, body in WARM_UP:
                payload: Any = body
                if body == "case":
                    payload = {"case_id": "warm-up", "case": jeyakumar2006().model_dump(mode="json")}
                await client.request(method, path, json=payload)

    t0 = time.monotonic()
    quiet = logging.getLogger("httpx")  # it logs every request at INFO
    level = quiet.level
    quiet.setLevel(logging.WARNING)
    try:
        asyncio.run(requests())
    except Exception as e:  # noqa: BLE001 - a warm-up that fails must not keep the API down
        log.warning("API process: warm-up failed (%s: %s); starting cold", type(e).__name__, e)
        return
    finally:
        quiet.setLevel(level)
    log.info("API process: warmed up in %.0f ms", (time.monotonic() - t0) * 1000)


def serve_api(settings: Settings, fd: int, parent_pid: int | None, ready_fd: int | None = None) -> int:
    """One API process: uvicorn serving the app on the inherited listening socket ``fd``; a byte
    on ``ready_fd`` tells the supervisor it is imported and warmed up."""
    from .main import create_app
    from .worker import exit_with_parent

    if parent_pid is not None and not exit_with_parent(parent_pid):
        log.warning("API process: supervisor %d is already gone, not starting", parent_pid)
        return 1
    sock = socket.socket(fileno=fd)  # family and type read from the descriptor (AF_INET or AF_INET6)
    app = create_app(settings)
    warm_up(app)
    server = uvicorn.Server(uvicorn_config(app, settings, BACKLOG))
    if ready_fd is not None:
        try:
            os.write(ready_fd, b"r")
        except OSError:  # the supervisor stopped waiting; nothing to tell
            pass
        os.close(ready_fd)
    if parent_pid is not None:
        def watch_parent() -> None:  # prctl covers Linux; this covers the rest, within a second
            while not server.should_exit:
                if os.getppid() != parent_pid:
                    log.warning("API process: supervisor %d is gone, stopping", parent_pid)
                    server.should_exit = True
                time.sleep(PARENT_CHECK_S)

        threading.Thread(target=watch_parent, name="parent-watch", daemon=True).start()
    server.run(sockets=[sock])
    return 0


def main(argv: list[str] | None = None) -> int:
    import argparse

    from .cli_args import add_overrides, settings_from_args

    parser = argparse.ArgumentParser(prog="python -m app.serve", description="Run the sepengine service.")
    add_overrides(parser, workers=True)
    parser.add_argument("--api-fd", type=int, help=argparse.SUPPRESS)  # internal: run one API process
    parser.add_argument("--parent-pid", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--ready-fd", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    configure_logging()
    settings = settings_from_args(args)
    if args.api_fd is not None:
        return serve_api(settings, args.api_fd, args.parent_pid, args.ready_fd)
    return serve(settings)


def configure_logging() -> None:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s[%(process)d] %(message)s")


if __name__ == "__main__":
    sys.exit(main())
