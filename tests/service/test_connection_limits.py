"""Connection limits of an API process (issue 17 item 3, app/httpserver.py): a client trickling its
request head, or its body, or sending nothing, is cut off after the timeout while other clients
are answered as usual; an idle keep-alive connection is closed; beyond SEP_MAX_CONNECTIONS a
request is answered 503.

uvicorn runs in a thread of the test process on a loopback socket with the protocol and settings
``serve`` gives its API processes (``uvicorn_config``) and a one-route ASGI app, so the test takes
a few seconds.  Bounds are loose (a shared machine): "cut off" means between the timeout and the
timeout plus ``SLACK_S``.
"""

from __future__ import annotations

import asyncio
import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import httpx
import pytest
import uvicorn

from app.httpserver import TimedH11Protocol, uvicorn_config
from app.settings import Settings

HEADER_S, BODY_S, IDLE_S = 1.5, 1.5, 1.0
SLACK_S = 2.5


async def _app(scope: dict[str, Any], receive: Any, send: Any) -> None:
    """Answers every request with the length of its body."""
    if scope["type"] == "lifespan":
        while True:
            event = (await receive())["type"]
            await send({"type": event + ".complete"})
            if event == "lifespan.shutdown":
                return
    size, more = 0, True
    while more:
        msg = await receive()
        if msg["type"] == "http.disconnect":
            return
        size += len(msg.get("body", b""))
        more = msg.get("more_body", False)
    body = str(size).encode()
    await send({"type": "http.response.start", "status": 200,
                "headers": [(b"content-type", b"text/plain"), (b"content-length", str(len(body)).encode())]})
    await send({"type": "http.response.body", "body": body})


@contextmanager
def _server(**limits: Any) -> Iterator[int]:
    settings = Settings(database_url="sqlite://", header_timeout_s=HEADER_S, body_timeout_s=BODY_S,
                        keep_alive_timeout_s=IDLE_S, **limits)
    config = uvicorn_config(_app, settings, backlog=64)
    config.log_level = "warning"
    server = uvicorn.Server(config)
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    sock.listen(64)
    port = sock.getsockname()[1]
    thread = threading.Thread(target=lambda: asyncio.run(server.serve(sockets=[sock])), daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started:
        assert time.monotonic() < deadline and thread.is_alive(), "the server did not start"
        time.sleep(0.02)
    try:
        yield port
    finally:
        server.should_exit = True
        thread.join(10)
        sock.close()


def _read_until_closed(s: socket.socket, limit_s: float) -> bytes:
    s.settimeout(limit_s)
    data = b""
    while chunk := s.recv(4096):
        data += chunk
    return data


def _response(s: socket.socket, timeout_s: float = 5) -> bytes:
    """One whole response (its head, then content-length bytes of body)."""
    s.settimeout(timeout_s)
    data = b""
    while b"\r\n\r\n" not in data and (chunk := s.recv(4096)):
        data += chunk
    head, _, body = data.partition(b"\r\n\r\n")
    length = next(int(line.split(b":")[1]) for line in head.split(b"\r\n") if line.lower().startswith(b"content-length"))
    while len(body) < length and (chunk := s.recv(4096)):
        body += chunk
    return head + b"\r\n\r\n" + body


def test_the_settings_reach_uvicorn() -> None:
    settings = Settings(database_url="sqlite://", header_timeout_s=3, body_timeout_s=4, keep_alive_timeout_s=6,
                        max_connections=7)
    config = uvicorn_config(_app, settings, backlog=8)
    assert issubclass(config.http, TimedH11Protocol)  # type: ignore[arg-type]
    assert (config.http.header_timeout_s, config.http.body_timeout_s) == (3, 4)  # type: ignore[union-attr]
    assert (config.timeout_keep_alive, config.limit_concurrency, config.backlog) == (6, 7, 8)


@pytest.mark.timeout(60)
def test_a_trickled_header_is_cut_off_while_other_clients_are_answered() -> None:
    with _server() as port:
        slow = socket.create_connection(("127.0.0.1", port))
        head = b"GET /slow HTTP/1.1\r\nHost: x\r\nX-Padding: " + b"a" * 40 + b"\r\n\r\n"
        t0 = time.monotonic()
        sent, cut_at, latencies = 0, None, []
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=5) as fast:
            while time.monotonic() - t0 < HEADER_S + SLACK_S and cut_at is None:
                try:
                    slow.sendall(head[sent:sent + 1])  # a byte every 0.25 s (the probe: 1/s)
                    sent += 1
                except OSError:
                    cut_at = time.monotonic() - t0
                    break
                slow.settimeout(0.001)
                try:
                    if slow.recv(4096)[:12] in (b"", b"HTTP/1.1 408"):
                        cut_at = time.monotonic() - t0
                except (BlockingIOError, TimeoutError):
                    pass
                except OSError:
                    cut_at = time.monotonic() - t0
                t = time.monotonic()
                r = fast.get("/fast")  # a keep-alive client beside it, and a new connection each time
                assert r.status_code == 200 and r.text == "0"
                assert httpx.get(f"http://127.0.0.1:{port}/new", timeout=5).status_code == 200
                latencies.append(time.monotonic() - t)
                time.sleep(0.25)
        slow.close()
        assert cut_at is not None, f"the trickling client was still connected after {HEADER_S + SLACK_S} s"
        assert HEADER_S - 0.1 <= cut_at <= HEADER_S + SLACK_S, cut_at
        assert sent < len(head)
        assert max(latencies) < 1.0, latencies


@pytest.mark.timeout(60)
def test_a_silent_connection_gets_408_and_is_closed() -> None:
    with _server() as port, socket.create_connection(("127.0.0.1", port)) as s:
        t0 = time.monotonic()
        data = _read_until_closed(s, HEADER_S + SLACK_S)
        took = time.monotonic() - t0
    assert data.startswith(b"HTTP/1.1 408 "), data
    assert HEADER_S - 0.1 <= took <= HEADER_S + SLACK_S


@pytest.mark.timeout(60)
def test_a_trickled_body_is_cut_off_and_a_whole_one_is_read() -> None:
    with _server() as port:
        with socket.create_connection(("127.0.0.1", port)) as s:
            s.sendall(b"POST /b HTTP/1.1\r\nHost: x\r\nContent-Length: 100\r\n\r\n" + b"x" * 10)
            t0 = time.monotonic()
            data = _read_until_closed(s, BODY_S + SLACK_S)
            took = time.monotonic() - t0
        assert data.startswith(b"HTTP/1.1 408 "), data
        assert BODY_S - 0.1 <= took <= BODY_S + SLACK_S
        # A body sent in pieces within the deadline is read whole, and the head's deadline does
        # not cut a kept-alive connection that sends its next request within the keep-alive time.
        with socket.create_connection(("127.0.0.1", port)) as s:
            for _ in range(2):
                s.sendall(b"POST /b HTTP/1.1\r\nHost: x\r\nContent-Length: 6\r\n\r\nabc")
                time.sleep(0.3)
                s.sendall(b"def")
                reply = _response(s)
                assert reply.startswith(b"HTTP/1.1 200 ") and reply.endswith(b"\r\n\r\n6"), reply
                time.sleep(IDLE_S / 2)


@pytest.mark.timeout(60)
def test_an_idle_keep_alive_connection_is_closed() -> None:
    with _server() as port, socket.create_connection(("127.0.0.1", port)) as s:
        s.sendall(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n")
        assert _response(s).startswith(b"HTTP/1.1 200 ")
        t0 = time.monotonic()
        assert _read_until_closed(s, IDLE_S + SLACK_S) == b""
        assert IDLE_S - 0.1 <= time.monotonic() - t0 <= IDLE_S + SLACK_S


@pytest.mark.timeout(60)
def test_requests_beyond_the_connection_limit_are_answered_503() -> None:
    with _server(max_connections=4) as port:
        idle = [socket.create_connection(("127.0.0.1", port)) for _ in range(4)]
        try:
            time.sleep(0.2)
            assert httpx.get(f"http://127.0.0.1:{port}/", timeout=5).status_code == 503
        finally:
            for s in idle:
                s.close()
        time.sleep(0.2)
        assert httpx.get(f"http://127.0.0.1:{port}/", timeout=5).status_code == 200
