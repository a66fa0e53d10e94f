"""The HTTP/1.1 protocol of an API process: uvicorn's h11 protocol with read timeouts.

uvicorn bounds an idle keep-alive connection (``timeout_keep_alive``, armed only once a response
has been sent) and, with ``limit_concurrency``, answers 503 beyond a number of connections; it has
no bound on how long a client may take to *send* a request.  A client trickling its headers a byte
a second held a connection (and its slot of the process's connections) for as long as it liked,
and so did one that connected and sent nothing.  ``TimedH11Protocol`` adds two deadlines, kept per
connection with one event-loop timer each:

* **request head** (``SEP_HEADER_TIMEOUT_S``): from the connection's opening, or from the first
  byte of the next request on a kept-alive connection, to the end of the headers;
* **request body** (``SEP_BODY_TIMEOUT_S``): from the end of the headers to the end of the body.

A connection past either deadline is answered ``408 Request Timeout`` (unless a response has
started) and closed; the request's handler, if one is waiting for the body, sees a disconnect.
The state that says which deadline applies is h11's own (``their_state``: IDLE while the head is
incomplete, SEND_BODY while the body is), read after each batch of received bytes.
"""

from __future__ import annotations

import asyncio
import logging
from typing import Any

import h11
import uvicorn
from uvicorn.protocols.http.h11_impl import H11Protocol

from .settings import Settings

log = logging.getLogger("app.httpserver")

TIMEOUT_RESPONSE = (b"HTTP/1.1 408 Request Timeout\r\ncontent-type: text/plain; charset=utf-8\r\n"
                    b"content-length: 16\r\nconnection: close\r\n\r\nRequest Timeout\n")


class TimedH11Protocol(H11Protocol):
    """uvicorn's h11 protocol plus the request-head and request-body deadlines (module docstring)."""

    header_timeout_s: float = 10.0
    body_timeout_s: float = 30.0

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._read_timer: asyncio.TimerHandle | None = None
        self._reading: str | None = None  # "head" or "body": which deadline the timer is for

    def _arm(self, what: str, after_s: float) -> None:
        self._disarm()
        self._reading = what
        self._read_timer = self.loop.call_later(after_s, self._read_timed_out)

    def _disarm(self) -> None:
        if self._read_timer is not None:
            self._read_timer.cancel()
        self._read_timer, self._reading = None, None

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._arm("head", self.header_timeout_s)

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm()
        super().connection_lost(exc)

    def data_received(self, data: bytes) -> None:
        # The first byte of a request on a kept-alive connection starts its head's deadline
        # (uvicorn's keep-alive timer, which covered the pause, is cancelled by super()).
        if self._reading is None and self.conn.their_state is h11.IDLE:
            self._arm("head", self.header_timeout_s)
        super().data_received(data)

    def handle_events(self) -> None:
        super().handle_events()
        state = self.conn.their_state
        if state is h11.IDLE and self._reading is None and self.conn.trailing_data[0]:
            self._arm("head", self.header_timeout_s)  # a pipelined request, already partly received
        elif state is h11.SEND_BODY:
            if self._reading != "body":
                self._arm("body", self.body_timeout_s)
        elif state is not h11.IDLE:  # DONE, MUST_CLOSE, CLOSED, ERROR: nothing more to read in time
            self._disarm()

    def on_response_complete(self) -> None:
        # A response sent before the request was read to its end (an early 413, say) ends the wait.
        if self.conn.their_state is not h11.SEND_BODY:
            self._disarm()
        super().on_response_complete()

    def _read_timed_out(self) -> None:
        what, limit = self._reading, (self.header_timeout_s if self._reading == "head" else self.body_timeout_s)
        self._read_timer, self._reading = None, None
        if self.transport.is_closing():
            return
        peer = f"{self.client[0]}:{self.client[1]}" if self.client else "?"
        log.info("closing connection from %s: request %s not received within %.0f s", peer, what, limit)
        if self.cycle is None or self.cycle.response_complete or not self.cycle.response_started:
            self.transport.write(TIMEOUT_RESPONSE)
        if self.cycle is not None and not self.cycle.response_complete:
            self.cycle.disconnected = True
            self.cycle.message_event.set()
        self.transport.close()


def protocol_class(settings: Settings) -> type[TimedH11Protocol]:
    """A protocol class carrying this service's timeouts (uvicorn builds one per connection)."""
    return type("SepH11Protocol", (TimedH11Protocol,), {"header_timeout_s": settings.header_timeout_s,
                                                        "body_timeout_s": settings.body_timeout_s})


def uvicorn_config(app: Any, settings: Settings, backlog: int) -> uvicorn.Config:
    """uvicorn's configuration for one API process with the SEP_* connection limits."""
    return uvicorn.Config(app, log_level="info", lifespan="on", backlog=backlog, http=protocol_class(settings),
                          timeout_keep_alive=settings.keep_alive_timeout_s,  # type: ignore[arg-type]
                          limit_concurrency=settings.max_connections)
