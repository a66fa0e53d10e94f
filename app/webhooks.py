"""Completion webhooks: a run with a ``callback_url`` is POSTed to once it ends.

The intent is an outbox row (``webhook_outbox``) written by the very transaction that ends the
run (``webhook_repository.enqueue_callback``, called by every statement that gives a run its
terminal state: a worker's publication, a sharded run's reduction, a cancel, the reaper), so a
crash can neither lose it nor write it twice.  A sender thread in every worker
(``WebhookSender``) claims due rows under a lease, POSTs, records the attempt
(``webhook_deliveries``) and either marks the row delivered (a 2xx answer), schedules a retry
with exponential backoff, or gives up after ``SEP_WEBHOOK_MAX_ATTEMPTS``.

Why not a third ``app.queue`` job kind: a worker executes one job at a time, so a delivery queued
behind an hour-long Monte Carlo run would wait an hour; the job kinds' machinery (lease thread,
progress, cancel, the stop ladder) serves computations, while a delivery is one bounded HTTP
call (``SEP_WEBHOOK_TIMEOUT_S``, far shorter than the lease).  A thread beside the jobs, with a
plain leased claim in its repository, delivers while the worker computes and never takes a job
slot.  Delivery is at least once: a sender killed between the receiver's answer and its record
lets the lease expire and another sender deliver again, so receivers dedupe on
``X-Sepengine-Delivery`` (the same for every attempt of one run's webhook).

The body is small and built at delivery from the run's row (its status is final by then)::

    {"event": "run.finished", "run_id": ..., "status": "succeeded", "finished_at": ...,
     "labels": {...}, "links": {"run": "/v1/runs/<id>", ...}, "attempt": 1, "timestamp": 1766000000}

A study's webhook (its ``callback_url``) is written by the transaction that ends its last point
and has ``"event": "study.finished"``, ``study_id`` and the study's links instead.

``X-Sepengine-Signature: sha256=<hex HMAC-SHA256(SEP_WEBHOOK_SECRET, body)>`` over the exact
bytes sent; ``X-Sepengine-Timestamp`` repeats the body's ``timestamp`` (signed, so a receiver can
refuse old replays).  Links are paths: the worker does not know the URL clients reach the API at.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import hmac
import ipaddress
import json
import logging
import secrets
import threading
import time
from urllib.parse import urlsplit

import httpx
from sqlalchemy.exc import DBAPIError
from sqlalchemy.orm import Session

from .db import Database
from .ids import utcnow
from .problems import FieldError, InvalidRequest, NotFound
from .repositories import RunRepository
from .schemas import WebhookAttempt, WebhookStatus
from .settings import Settings
from .webhook_repository import DeliveryClaim, WebhookRepository

log = logging.getLogger("app.webhooks")

SIGNATURE_HEADER = "X-Sepengine-Signature"
TIMESTAMP_HEADER = "X-Sepengine-Timestamp"
DELIVERY_HEADER = "X-Sepengine-Delivery"
#: Longest pause between two attempts, however many there were, s.
MAX_BACKOFF_S = 3600.0


def _refuse(reason: str) -> InvalidRequest:
    return InvalidRequest(f"callback_url: {reason}", errors=[FieldError(field="callback_url", reason=reason)])


def check_callback_url(url: str, settings: Settings) -> None:
    """A callback_url the server will POST to, or a 422 naming ``callback_url``: http(s), no
    credentials, a host of SEP_CALLBACK_ALLOWED_HOSTS, and a secret to sign with.  The host is
    matched as written (no DNS lookup here), so an allowed name is trusted to resolve where its
    operator means; redirects are never followed (``deliver``), so the check cannot be bypassed
    through one."""
    if not settings.webhook_secret:
        raise _refuse("this server signs no webhooks (SEP_WEBHOOK_SECRET is not set), so it accepts no callback_url")
    try:
        parts = urlsplit(url)
        host = (parts.hostname or "").lower()
        _ = parts.port  # a malformed port raises here
    except ValueError:
        raise _refuse("not a URL") from None
    if parts.scheme not in ("http", "https"):
        raise _refuse("must be an http:// or https:// URL")
    if parts.username is not None or parts.password is not None:
        raise _refuse("must not carry credentials")
    if not host:
        raise _refuse("has no host")
    if _canonical(host) not in {_canonical(h) for h in settings.callback_hosts}:
        raise _refuse(f"host {host!r} is not one of the server's SEP_CALLBACK_ALLOWED_HOSTS")


def _canonical(host: str) -> str:
    """One spelling per address (``::1`` and ``0:0::1`` are one host)."""
    try:
        return str(ipaddress.ip_address(host))
    except ValueError:
        return host


def signature(secret: str, body: bytes) -> str:
    """The ``X-Sepengine-Signature`` value of ``body``: ``sha256=<hex>``."""
    return "sha256=" + hmac.new(secret.encode(), body, hashlib.sha256).hexdigest()


def payload(claim: DeliveryClaim, timestamp: int) -> bytes:
    if claim.study_id is not None:
        return _study_payload(claim, claim.study_id, timestamp)
    rid = claim.run_id
    doc = {"event": "run.finished", "run_id": rid, "status": claim.status,
           "finished_at": claim.finished_at.isoformat() if claim.finished_at else None, "labels": claim.labels,
           "links": {"run": f"/v1/runs/{rid}", "report": f"/v1/runs/{rid}/report", "ui": f"/ui/runs/{rid}",
                     "webhook": f"/v1/runs/{rid}/webhook"},
           "attempt": claim.attempt, "timestamp": timestamp}
    return json.dumps(doc, separators=(",", ":"), sort_keys=True).encode()


def _study_payload(claim: DeliveryClaim, sid: str, timestamp: int) -> bytes:
    """A study's webhook: ``study.finished``, its terminal status (succeeded, failed, partial,
    cancelled) and links to the study, its table and its page."""
    doc = {"event": "study.finished", "study_id": sid, "status": claim.status,
           "finished_at": claim.finished_at.isoformat() if claim.finished_at else None, "labels": claim.labels,
           "links": {"study": f"/v1/studies/{sid}", "table": f"/v1/studies/{sid}/table.csv",
                     "ui": f"/ui/studies/{sid}", "webhook": f"/v1/studies/{sid}/webhook"},
           "attempt": claim.attempt, "timestamp": timestamp}
    return json.dumps(doc, separators=(",", ":"), sort_keys=True).encode()


def backoff_s(attempt: int, settings: Settings) -> float:
    """The pause after failed attempt ``attempt`` (1-based): SEP_WEBHOOK_BACKOFF_S doubling."""
    return min(settings.webhook_backoff_s * 2.0 ** (attempt - 1), MAX_BACKOFF_S)


class WebhookSender:
    """Delivers due webhooks: ``step`` makes at most one attempt; ``start`` runs steps in a
    daemon thread until ``stop``."""

    def __init__(self, db: Database, settings: Settings, http: httpx.Client | None = None) -> None:
        self.db, self.settings = db, settings
        self.http = http or httpx.Client(timeout=settings.webhook_timeout_s, follow_redirects=False,
                                          trust_env=False)  # no proxy between us and an allowed host
        self.done = threading.Event()
        self.thread: threading.Thread | None = None

    def _lease_s(self) -> float:
        # longer than one attempt can take, so a live sender never loses the row it is delivering
        return max(self.settings.lease_seconds, 3 * self.settings.webhook_timeout_s)

    def step(self) -> bool:
        """One delivery attempt of the longest-due webhook; False when none was due."""
        if not self.settings.webhook_secret:
            return False  # rows wait (callback_url is refused without a secret; a secret removed later)
        now = utcnow()
        with self.db.write() as s:
            claim = WebhookRepository(s).claim(secrets.token_hex(16), now,
                                               now + dt.timedelta(seconds=self._lease_s()))
        if claim is None:
            return False
        self._attempt(claim)
        return True

    def _attempt(self, claim: DeliveryClaim) -> None:
        timestamp = int(time.time())
        body = payload(claim, timestamp)
        headers = {"Content-Type": "application/json", "User-Agent": "sepengine-webhook",
                   SIGNATURE_HEADER: signature(self.settings.webhook_secret or "", body),
                   TIMESTAMP_HEADER: str(timestamp), DELIVERY_HEADER: str(claim.outbox_id)}
        t0 = time.perf_counter()
        code: int | None = None
        error: str | None = None
        try:
            code = self.http.post(claim.url, content=body, headers=headers).status_code
            if not 200 <= code < 300:
                error = f"the receiver answered {code}"
        except httpx.HTTPError as e:
            error = f"{type(e).__name__}: {e}"[:500]
        duration_ms = (time.perf_counter() - t0) * 1000.0
        now = utcnow()
        if error is None:
            state, nxt = "delivered", None
        elif claim.attempt >= self.settings.webhook_max_attempts:
            state, nxt = "failed", None
        else:
            state, nxt = "pending", now + dt.timedelta(seconds=backoff_s(claim.attempt, self.settings))
        with self.db.write() as s:
            WebhookRepository(s).record(claim, now, status_code=code, error=error, duration_ms=duration_ms,
                                        state=state, next_attempt_at=nxt)
        subject = f"study {claim.study_id}" if claim.study_id is not None else f"run {claim.run_id}"
        log.info("webhook of %s attempt %d: %s", subject, claim.attempt, error or f"delivered ({code})")

    def run(self, poll_s: float) -> None:
        while not self.done.is_set():
            try:
                busy = self.step()
            except DBAPIError as e:  # the database is away: try again at the next poll
                log.warning("webhook sender: database unavailable (%s)", type(e.orig or e).__name__)
                busy = False
            if not busy:
                self.done.wait(poll_s)

    def start(self, poll_s: float) -> None:
        self.thread = threading.Thread(target=self.run, args=(poll_s,), name="webhook-sender", daemon=True)
        self.thread.start()

    def stop(self) -> None:
        self.done.set()
        if self.thread is not None:
            self.thread.join()
        self.http.close()


def webhook_status(db: Database, run_id: str, only_owner: str | None) -> WebhookStatus:
    """The run's webhook and its attempts (``GET /v1/runs/{id}/webhook``)."""
    with db.read() as s:
        run = RunRepository(s).get(run_id, only_owner)
        if run is None:
            raise NotFound(f"no run {run_id}")
        repo = WebhookRepository(s)
        out = repo.outbox(run_id)
        if run.callback_url is None:
            state = "none"
        elif out is None:
            state = "waiting"
        else:
            state = out.state
        return WebhookStatus(callback_url=run.callback_url, state=state,  # type: ignore[arg-type]
                             attempts=[WebhookAttempt.model_validate(d) for d in repo.deliveries(run_id)])


def study_webhook_status(s: Session, callback_url: str | None, study_id: str) -> WebhookStatus:
    """A study's webhook and its attempts, read in the caller's session (the study's visibility
    already checked by ``app.study_service``)."""
    repo = WebhookRepository(s)
    out = repo.study_outbox(study_id)
    state = "none" if callback_url is None else "waiting" if out is None else out.state
    return WebhookStatus(callback_url=callback_url, state=state,  # type: ignore[arg-type]
                         attempts=[WebhookAttempt.model_validate(d) for d in repo.study_deliveries(study_id)])
