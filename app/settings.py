"""Service configuration, read from ``SEP_*`` environment variables (pydantic-settings).

One object is passed explicitly to every component (API, workers, supervisor) instead of being read
from a global, so tests can run several differently configured services in one process.
"""

from __future__ import annotations

import ipaddress
import os
from typing import Literal

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from sepengine.nominal import MAX_HISTORY_ROWS


def _cores() -> int:
    return os.cpu_count() or 1


def _api_processes() -> int:
    """Two where there are two cores or more: one Python process serves one request at a time, so
    a second one halves the queue a burst of requests meets (measured, docs/reliability.md "Load");
    more than two buy little before SQLite's single write lock, which every submit takes, is the
    limit, and each costs memory and start-up time, while the workers want the same cores."""
    return min(2, _cores())


class Settings(BaseSettings):
    """Everything the service reads from its environment."""

    model_config = SettingsConfigDict(env_prefix="SEP_", extra="ignore")

    database_url: str = Field("sqlite:///./var/sepengine.db", description="SQLAlchemy URL of the database")
    host: str = Field("127.0.0.1", description="address the API listens on (an IPv6 address with or without "
                      "brackets: `::1` or `[::1]`)")
    port: int = Field(8000, ge=0, le=65535, description="TCP port the API listens on")
    workers: int = Field(default_factory=_cores, ge=0, le=256,
                         description="worker processes started by `serve` (0 = API only)")
    api_processes: int = Field(default_factory=_api_processes, ge=1, le=64,
                               description="HTTP API processes started by `serve`, sharing its port")

    max_body_bytes: int = Field(1_048_576, ge=1024, description="largest request body accepted, bytes")
    max_samples: int = Field(1_000_000, ge=2, description="most Monte Carlo samples one run may ask for")
    max_study_points: int = Field(256, ge=1, le=1024, description=(
        "most design points one study may have (each is a case version and a run; the engine's own bound is 1024)"))
    shard_samples: int = Field(65_536, ge=1, description="Monte Carlo samples per shard job, rounded up to "
                               "whole 4096-sample blocks; a run of more than one shard is split across workers")
    max_steps: int = Field(10_000_000, ge=1000,
                           description="most RK4 steps one trajectory of a run may need (step and coast set it)")
    max_history_rows: int = Field(MAX_HISTORY_ROWS, ge=100, le=MAX_HISTORY_ROWS,
                                  description="most rows a nominal run's time history may hold")
    max_run_seconds: float = Field(3600.0, gt=0.0,
                                   description="a running run is failed at its next checkpoint after this long, s")
    lease_seconds: float = Field(30.0, gt=0.0, description="how long a claim stays valid without a heartbeat, s")
    max_attempts: int = Field(3, ge=1, description="claims of one run before a lost run is failed")
    poll_interval_s: float = Field(0.5, gt=0.0, description="idle worker's pause between claim attempts, s")
    reap_interval_s: float = Field(5.0, gt=0.0, description="how often each worker looks for expired leases, s")
    ready_heartbeat_s: float = Field(30.0, gt=0.0,
                                     description="/readyz wants a worker heartbeat at most this old, s")
    ready_requires_worker: bool = Field(True, description="whether /readyz needs a live worker at all")
    sqlite_busy_timeout_ms: int = Field(30_000, ge=0, description="SQLite busy_timeout, ms")
    worker_nice: int = Field(10, ge=0, le=19, description=(
        "niceness added to each worker process: a worker's computing yields the CPU to the API processes, "
        "so a machine busy with runs still answers requests at once (0: the same priority)"))

    # -- connection limits of each API process (app/httpserver.py) --
    header_timeout_s: float = Field(10.0, gt=0.0, description=(
        "a connection must send a whole request head (request line and headers) within this long of "
        "opening, or of its first byte after a keep-alive pause; otherwise it is answered 408 and closed, s"))
    body_timeout_s: float = Field(30.0, gt=0.0, description=(
        "a request's whole body must arrive within this long of its head; otherwise 408 and closed, s"))
    keep_alive_timeout_s: float = Field(5.0, gt=0.0, description=(
        "an idle keep-alive connection is closed after this long without a new request, s"))
    max_connections: int = Field(500, ge=1, description=(
        "open connections one API process serves at once; a request beyond that is answered 503"))

    @field_validator("host")
    @classmethod
    def _unbracket(cls, v: str) -> str:
        """``[::1]`` is how a URL writes an IPv6 address; the socket wants ``::1``.  A bracketed
        value must be an IPv6 address alone (a port belongs in SEP_PORT)."""
        v = v.strip()
        if v.startswith("[") or v.endswith("]"):
            inner = v[1:-1] if v.startswith("[") and v.endswith("]") else ""
            try:
                ipaddress.IPv6Address(inner)
            except ValueError:
                raise ValueError(f"{v!r} is not a bracketed IPv6 address such as [::1] (give the port "
                                 "in SEP_PORT)") from None
            return inner
        return v

    # -- security (issue 17) ---------------------------------------------------------------------
    allow_keyless: bool = Field(False, description=(
        "let loopback callers without a key in again once every key is revoked (the state before the "
        "first key); off, a service that ever had a key requires one for good. Logged at start-up"))
    export_pool: Literal["process", "thread"] = Field("process", description=(
        "where exports are computed: a pool of processes (default), or threads of the API process "
        "(measurably worse: they hold the GIL; kept for bench/exports.py's comparison)"))
    export_processes: int = Field(1, ge=1, le=16, description=(
        "processes that compute samples.csv exports, off the API process (each API process starts "
        "its own on the first export)"))
    export_threads: int = Field(1, ge=1, le=256, description=(
        "kernel threads of each export process (1: an export leaves the other cores to the API)"))
    max_exports: int = Field(4, ge=1, le=64, description=(
        "exports one API process streams at a time; further ones get 503 with Retry-After"))

    # -- PostgreSQL connection pool (pgload; app/db.py PoolOptions, docs/performance.md) -------
    # Every process keeps up to db_pool_size connections open, and may open db_pool_overflow more
    # for a burst: budget max_connections for (API processes + workers) x their sum at worst,
    # though a process only opens what it uses at once (a worker: 1-3).
    db_pool_size: int = Field(20, ge=1, le=1000, description="PostgreSQL connections each process keeps open")
    db_pool_overflow: int = Field(20, ge=0, le=1000,
                                  description="PostgreSQL connections each process may open beyond db_pool_size")
    db_ping_idle_s: float = Field(10.0, ge=0.0, description=(
        "a pooled PostgreSQL connection idle longer than this is pinged before use, s (0: ping every use)"))
    db_read_autocommit: bool = Field(True, description=(
        "PostgreSQL read transactions run in autocommit (no BEGIN/COMMIT round trips)"))

    @property
    def heartbeat_interval_s(self) -> float:
        """A lease is renewed three times per lease period, so one late beat never loses it."""
        return self.lease_seconds / 3.0

    # -- pipelines: completion webhooks (app/webhooks.py) --
    webhook_secret: str | None = Field(None, description=(
        "HMAC-SHA256 key of the completion webhooks' X-Sepengine-Signature; unset: a run's callback_url "
        "is refused (422), since an unsigned callback could be forged by anyone who can reach the receiver"))
    callback_allowed_hosts: str = Field("127.0.0.1,::1,localhost", description=(
        "comma-separated host names or addresses a callback_url may name (exact match, no wildcards); "
        "the default allows loopback only"))
    webhook_max_attempts: int = Field(6, ge=1, le=50, description="deliveries tried per finished run before giving up")
    webhook_backoff_s: float = Field(2.0, gt=0.0, description=(
        "pause before the first retry of a failed delivery, doubling on each further retry (capped at 1 h), s"))
    webhook_timeout_s: float = Field(5.0, gt=0.0, le=60.0, description="one delivery's HTTP timeout, s")

    @property
    def callback_hosts(self) -> frozenset[str]:
        """SEP_CALLBACK_ALLOWED_HOSTS as a set of lower-case names (IPv6 without brackets)."""
        return frozenset(h.strip().strip("[]").lower() for h in self.callback_allowed_hosts.split(",") if h.strip())
