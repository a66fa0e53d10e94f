"""One ``sepengine serve`` per port (issue 12 item 1) and bracketed IPv6 hosts (issue 17 item 7).

A second serve on a port in use - by another sepengine or by any other program - exits 2 with one
line naming the port and the holder; a SIGKILLed supervisor does not block the next start.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
from reliability.support import children, sigkill

from app import portguard
from app.routers.health import PROCESS_HEADER
from app.settings import Settings

from .procs import REPO, alive, free_port, running_server, service_env, stop_processes, wait_until


def _serve(env: dict[str, str], timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "app.serve"], cwd=REPO, env=env, capture_output=True, text=True,
                          timeout=timeout)


def _error_lines(out: str) -> list[str]:
    return [line for line in out.splitlines() if " ERROR " in line or line.startswith("sepengine:")]


# -- units -------------------------------------------------------------------------------------------
def test_bracketed_ipv6_hosts_are_unbracketed_and_malformed_ones_refused() -> None:
    assert Settings(host="[::1]").host == "::1"
    assert Settings(host="::1").host == "::1"
    assert Settings(host=" 127.0.0.1 ").host == "127.0.0.1"
    for bad in ("[::1]:8000", "[127.0.0.1]", "[::1", "::1]", "[]"):
        with pytest.raises(ValueError, match="bracketed IPv6"):
            Settings(host=bad)


def test_a_port_can_be_claimed_once_and_again_after_release() -> None:
    port = free_port()
    first = portguard.claim(port)
    try:
        with pytest.raises(portguard.PortBusy, match=rf"port {port} is in use by .*pid {os.getpid()}"):
            portguard.claim(port)
    finally:
        first.release()
    portguard.claim(port).release()


def test_listeners_and_their_owner_are_read_from_proc() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        found = portguard.listeners(port)
        assert [str(li.address) for li in found] == ["127.0.0.1"]
        assert portguard.socket_owners({found[0].inode}) == {found[0].inode: os.getpid()}
        with pytest.raises(portguard.PortBusy, match=rf"port {port} is in use by another program \(pid {os.getpid()}"):
            portguard.check_free("127.0.0.1", port, wait_s=0)
        with pytest.raises(portguard.PortBusy):
            portguard.check_free("0.0.0.0", port, wait_s=0)  # the wildcard takes 127.0.0.1's connections too
        portguard.check_free("127.0.0.2", port, wait_s=0)  # another address: no conflict
    assert portguard.listeners(port) == []


# -- processes ---------------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.timeout(240)
def test_a_second_serve_on_the_same_port_exits_2_naming_the_first(tmp_path: Path) -> None:
    with running_server(f"sqlite:///{tmp_path / 'one.db'}", tmp_path, workers=0) as srv:
        port = int(srv.base_url.rsplit(":", 1)[1])
        other = tmp_path / "other.db"
        env = service_env(f"sqlite:///{other}", SEP_PORT=str(port), SEP_WORKERS="0")
        r = _serve(env)
        assert r.returncode == 2, r.stdout + r.stderr
        errors = _error_lines(r.stdout + r.stderr)
        assert len(errors) == 1, errors
        assert f"port {port} is in use by another sepengine serve (pid {srv.proc.pid}:" in errors[0]
        assert not other.exists(), "the refused serve must not have migrated its database"
        # Every request still reaches the first server's database.
        for _ in range(20):
            assert httpx.get(srv.base_url + "/healthz", timeout=30).status_code == 200


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_a_port_held_by_a_plain_socket_exits_2_naming_its_process(tmp_path: Path) -> None:
    holder = subprocess.Popen([sys.executable, "-c", "import socket, sys, time\n"
                               "s = socket.socket(); s.bind(('127.0.0.1', 0)); s.listen()\n"
                               "print(s.getsockname()[1], flush=True); time.sleep(120)"],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None
        port = int(holder.stdout.readline())
        r = _serve(service_env(f"sqlite:///{tmp_path / 'sep.db'}", SEP_PORT=str(port), SEP_WORKERS="0"))
        assert r.returncode == 2, r.stdout + r.stderr
        errors = _error_lines(r.stdout + r.stderr)
        assert len(errors) == 1 and f"port {port} is in use by another program (pid {holder.pid}:" in errors[0], errors
        assert "Traceback" not in r.stdout + r.stderr
    finally:
        holder.kill()
        holder.wait()


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_a_sigkilled_supervisor_does_not_block_the_next_start(tmp_path: Path) -> None:
    """The claim dies with the supervisor; its API processes are waited for while they exit.
    Prints the time from the new start to the first answer (issue 17 item 6)."""
    url = f"sqlite:///{tmp_path / 'sep.db'}"
    survivors: list[int] = []
    try:
        with running_server(url, tmp_path, workers=0, extra_env={"SEP_API_PROCESSES": "2"}) as srv:
            port = int(srv.base_url.rsplit(":", 1)[1])
            survivors = children(srv.proc.pid, "--api-fd")
            assert sigkill(srv.proc.pid)
            srv.proc.wait(10)
        env = service_env(url, SEP_PORT=str(port), SEP_WORKERS="0", SEP_API_PROCESSES="2",
                          SEP_READY_REQUIRES_WORKER="false")
        log = tmp_path / "second.log"
        t0 = time.monotonic()
        with log.open("wb") as out:
            proc = subprocess.Popen([sys.executable, "-m", "app.serve"], cwd=REPO, env=env, stdout=out,
                                    stderr=subprocess.STDOUT)
        try:
            def answers() -> bool:
                """Ready, and answered by the new serve: the orphaned API processes of the killed
                one also answer /readyz (same database) until they have exited, so the answering
                process is checked too (in CI the new serve was still importing when an orphan
                answered, and the orphan then exited: connection refused)."""
                assert proc.poll() is None, log.read_text()
                try:
                    ready = httpx.get(f"http://127.0.0.1:{port}/readyz", timeout=2).status_code == 200
                    who = httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=2).headers[PROCESS_HEADER]
                except httpx.HTTPError:
                    return False
                return ready and int(who) in children(proc.pid, "--api-fd")

            wait_until(answers, 120, interval=0.05, what="the new serve to answer")
            took = time.monotonic() - t0
            # The old API processes exit (SIGTERM from their dead parent, SIGKILL from the new serve
            # after portguard.ORPHAN_GRACE_S) and take no connections, and the new serve runs on.
            wait_until(lambda: not any(alive(p) for p in survivors), 30, what="the old API processes to exit")
            assert proc.poll() is None, log.read_text()
            answered = {int(httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=10).headers[PROCESS_HEADER])
                        for _ in range(20)}
            assert not answered & set(survivors) and answered <= set(children(proc.pid, "--api-fd"))
            wait_until(lambda: not any(alive(p) for p in survivors), 30, what="the old API processes to exit")
        finally:
            stop_processes([proc])
        assert proc.returncode == 0, log.read_text()
        print(f"\nRESTART AFTER SIGKILL: answered /readyz {took:.1f} s after the new serve started")
    finally:
        for pid in survivors:
            if alive(pid):
                sigkill(pid)


def _ipv6_loopback() -> bool:
    try:
        with socket.socket(socket.AF_INET6) as s:
            s.bind(("::1", 0))
        return True
    except OSError:
        return False


@pytest.mark.slow
@pytest.mark.timeout(120)
@pytest.mark.skipif(not _ipv6_loopback(), reason="no IPv6 loopback here")
def test_serve_listens_on_a_bracketed_ipv6_loopback(tmp_path: Path) -> None:
    port = free_port()
    env = service_env(f"sqlite:///{tmp_path / 'sep.db'}", SEP_HOST="[::1]", SEP_PORT=str(port), SEP_WORKERS="0",
                      SEP_READY_REQUIRES_WORKER="false")
    log = tmp_path / "serve.log"
    with log.open("wb") as out:
        proc = subprocess.Popen([sys.executable, "-m", "app.serve"], cwd=REPO, env=env, stdout=out,
                                stderr=subprocess.STDOUT)
    try:
        def answers() -> bool:
            assert proc.poll() is None, log.read_text()
            try:
                return httpx.get(f"http://[::1]:{port}/readyz", timeout=2).status_code == 200
            except httpx.HTTPError:
                return False

        wait_until(answers, 90, what="/readyz on [::1]")
        assert f"listening on http://[::1]:{port}" in log.read_text()
    finally:
        stop_processes([proc])
    assert proc.returncode == 0


def test_a_malformed_bracketed_host_exits_2_with_one_line(tmp_path: Path) -> None:
    r = _serve(service_env(f"sqlite:///{tmp_path / 'sep.db'}", SEP_HOST="[::1]:8000", SEP_WORKERS="0"), timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines()[-1].startswith("sepengine: invalid setting: SEP_HOST:")
    assert "Traceback" not in r.stderr
