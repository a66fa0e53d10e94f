"""Labels on cases and runs (stored, returned, filtered with keyset pagination) and completion
webhooks (an outbox row written by the transaction that ends a run, delivered signed to a real
loopback receiver, retried with backoff, every attempt recorded) - issue 16 item 4."""

from __future__ import annotations

import dataclasses
import datetime as dt
import hashlib
import hmac
import http.server
import json
import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select, update

from app.db import Database
from app.models import McShard, Run, WebhookOutbox
from app.run_queue import RunQueue
from app.services import RunService
from app.settings import Settings
from app.shard_service import ShardQueue
from app.webhooks import SIGNATURE_HEADER, TIMESTAMP_HEADER, WebhookSender
from app.worker import execute, execute_shard

from .helpers import work_all

SECRET = "test-webhook-secret"


@pytest.fixture
def settings(db_url: str) -> Settings:
    return Settings(database_url=db_url, workers=0, lease_seconds=5.0, max_attempts=2, poll_interval_s=0.05,
                    reap_interval_s=0.2, max_samples=50_000, max_body_bytes=256 * 1024,
                    webhook_secret=SECRET, webhook_backoff_s=0.05, webhook_max_attempts=3, webhook_timeout_s=2.0)


# -- a loopback receiver ---------------------------------------------------------------------------
@dataclasses.dataclass
class Receiver:
    url: str
    got: list[tuple[dict[str, str], bytes]]
    answers: list[int]  # status codes to answer in turn; 200 once they run out


@pytest.fixture
def receiver() -> Iterator[Receiver]:
    got: list[tuple[dict[str, str], bytes]] = []
    answers: list[int] = []

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_POST(self) -> None:
            body = self.rfile.read(int(self.headers["Content-Length"]))
            got.append(({k.lower(): v for k, v in self.headers.items()}, body))
            self.send_response(answers.pop(0) if answers else 200)
            self.send_header("Content-Length", "0")
            self.end_headers()

        def log_message(self, *args: Any) -> None:
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield Receiver(f"http://127.0.0.1:{server.server_address[1]}/hook", got, answers)
    finally:
        server.shutdown()
        server.server_close()


def _verify(headers: dict[str, str], body: bytes) -> dict[str, Any]:
    """The receiver's side: the signature is the HMAC-SHA256 of the exact body bytes."""
    expected = "sha256=" + hmac.new(SECRET.encode(), body, hashlib.sha256).hexdigest()
    assert hmac.compare_digest(headers[SIGNATURE_HEADER.lower()], expected)
    doc = json.loads(body)
    assert headers[TIMESTAMP_HEADER.lower()] == str(doc["timestamp"])
    return dict(doc)


def _drain(sender: WebhookSender) -> int:
    n = 0
    while sender.step():
        n += 1
    return n


# -- labels ----------------------------------------------------------------------------------------
def test_case_labels_are_stored_returned_and_filtered(client: TestClient, cheap_case: dict) -> None:
    a = client.post("/v1/cases", json={**cheap_case, "name": "a", "labels": {"mission": "x", "iteration": "7"}})
    assert a.status_code == 201, a.text
    assert a.json()["labels"] == {"mission": "x", "iteration": "7"}
    b = client.post("/v1/cases", json={**cheap_case, "name": "b", "labels": {"mission": "x", "iteration": "8"}})
    c = client.post("/v1/cases", json={**cheap_case, "name": "c"})
    assert c.json()["labels"] == {}
    # labels are the stored case's, not part of the case: the content hash ignores them
    assert a.json()["content_hash"] != c.json()["content_hash"]  # names differ
    assert "labels" not in a.json()["case"]
    assert client.get(f"/v1/cases/{a.json()['id']}").json()["labels"] == {"mission": "x", "iteration": "7"}

    def ids(*labels: str) -> list[str]:
        r = client.get("/v1/cases", params=[("label", lab) for lab in labels])
        assert r.status_code == 200, r.text
        return [i["id"] for i in r.json()["items"]]

    assert ids("mission:x") == [a.json()["id"], b.json()["id"]]
    assert ids("mission:x", "iteration:7") == [a.json()["id"]]
    assert ids("mission:y") == []
    assert len(ids()) == 3


@pytest.mark.parametrize(("labels", "field"), [
    ({"Mission": "x"}, "labels.Mission"),
    ({"mission": "x" * 201}, "labels.mission"),
    ({"mission": 7}, "labels.mission"),
    ({f"k{i}": "v" for i in range(21)}, "labels"),
])
def test_bad_labels_are_422_naming_the_label(client: TestClient, cheap_case: dict, labels: dict,
                                             field: str) -> None:
    for path, body in (("/v1/cases", {**cheap_case, "labels": labels}),
                       ("/v1/runs", {"case": cheap_case, "labels": labels})):
        r = client.post(path, json=body)
        assert r.status_code == 422, r.text
        assert any(e["field"].startswith(field) for e in r.json()["errors"]), r.json()


def test_bad_label_filter_is_422(client: TestClient) -> None:
    for path in ("/v1/runs", "/v1/cases"):
        r = client.get(path, params={"label": "no-colon"})
        assert r.status_code == 422, r.text
        assert "label" in r.json()["errors"][0]["field"]


def test_run_labels_filter_and_keyset_pagination(client: TestClient, cheap_case: dict) -> None:
    wanted = []
    for i in range(7):
        labels = {"mission": "x" if i % 2 == 0 else "y", "iteration": "7"}
        r = client.post("/v1/runs", json={"case": cheap_case, "analysis": {"method": "nominal"}, "labels": labels})
        assert r.status_code == 202, r.text
        assert r.json()["labels"] == labels
        if i % 2 == 0:
            wanted.append(r.json()["id"])
    assert client.get(f"/v1/runs/{wanted[0]}").json()["labels"] == {"mission": "x", "iteration": "7"}
    for sort in ("-created_at", "created_at"):
        seen: list[str] = []
        cursor = None
        while True:
            params: list[tuple[str, str | int]] = [("label", "mission:x"), ("label", "iteration:7"),
                                                   ("limit", 2), ("sort", sort)]
            if cursor:
                params.append(("cursor", cursor))
            page = client.get("/v1/runs", params=params).json()
            assert all(item["labels"]["mission"] == "x" for item in page["items"])
            seen += [item["id"] for item in page["items"]]
            cursor = page["next_cursor"]
            if cursor is None:
                break
        assert seen == (wanted[::-1] if sort.startswith("-") else wanted)
    assert client.get("/v1/runs", params=[("label", "mission:x"), ("label", "iteration:8")]).json()["items"] == []


# -- webhooks: validation --------------------------------------------------------------------------
@pytest.mark.parametrize("url", ["http://example.com/hook", "http://10.0.0.1/hook", "ftp://127.0.0.1/hook",
                                 "http://user:pw@127.0.0.1/hook", "not a url", "http://127.0.0.1:99999/"])
def test_callback_to_a_host_not_allowed_is_422(client: TestClient, cheap_case: dict, url: str) -> None:
    r = client.post("/v1/runs", json={"case": cheap_case, "callback_url": url})
    assert r.status_code == 422, r.text
    assert r.json()["errors"][0]["field"] == "callback_url"


def test_callback_without_a_secret_is_422(settings: Settings, database: Database, cheap_case: dict) -> None:
    from app.main import create_app

    bare = settings.model_copy(update={"webhook_secret": None})
    with TestClient(create_app(bare, database), raise_server_exceptions=False) as c:
        r = c.post("/v1/runs", json={"case": cheap_case, "callback_url": "http://127.0.0.1:9/hook"})
    assert r.status_code == 422
    assert r.json()["errors"][0]["field"] == "callback_url"
    assert "SEP_WEBHOOK_SECRET" in r.json()["errors"][0]["reason"]


def test_ipv6_loopback_and_localhost_are_allowed(client: TestClient, cheap_case: dict) -> None:
    for url in ("http://[::1]:9/hook", "https://localhost/hook"):
        r = client.post("/v1/runs", json={"case": cheap_case, "callback_url": url})
        assert r.status_code == 202, r.text
        assert r.json()["callback_url"] == url


# -- webhooks: delivery ----------------------------------------------------------------------------
def test_each_finished_run_gets_exactly_one_signed_delivery(client: TestClient, database: Database,
                                                            settings: Settings, cheap_case: dict,
                                                            receiver: Receiver) -> None:
    ids = []
    for i in range(3):
        r = client.post("/v1/runs", json={"case": cheap_case, "analysis": {"method": "nominal", "history": False},
                                          "labels": {"iteration": str(i)}, "callback_url": receiver.url})
        ids.append(r.json()["id"])
    plain = client.post("/v1/runs", json={"case": cheap_case, "analysis": {"method": "nominal"}}).json()["id"]
    assert client.get(f"/v1/runs/{ids[0]}/webhook").json()["state"] == "waiting"
    sender = WebhookSender(database, settings)
    assert _drain(sender) == 0  # nothing has ended: no intent yet
    assert len(work_all(database, settings)) == 4
    sender.start(0.02)  # the worker's thread, as run_worker starts it
    try:
        deadline = time.monotonic() + 20
        while len(receiver.got) < 3 and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.3)  # a duplicate would have arrived by now
    finally:
        sender.stop()
    docs = [_verify(h, b) for h, b in receiver.got]
    assert sorted(d["run_id"] for d in docs) == sorted(ids)  # exactly one each, none for the plain run
    for d in docs:
        assert d["status"] == "succeeded" and d["event"] == "run.finished" and d["attempt"] == 1
        assert d["links"]["run"] == f"/v1/runs/{d['run_id']}"
        assert d["labels"] == {"iteration": str(ids.index(d["run_id"]))}
    w = client.get(f"/v1/runs/{ids[0]}/webhook").json()
    assert w["state"] == "delivered" and [a["status_code"] for a in w["attempts"]] == [200]
    assert client.get(f"/v1/runs/{plain}/webhook").json() == {"callback_url": None, "state": "none", "attempts": []}
    with database.read() as s:
        assert s.scalar(select(func.count()).select_from(WebhookOutbox)) == 3


def test_a_failed_delivery_is_retried_with_backoff(client: TestClient, database: Database, settings: Settings,
                                                   cheap_case: dict, receiver: Receiver) -> None:
    receiver.answers.extend([500])
    rid = client.post("/v1/runs", json={"case": cheap_case, "analysis": {"method": "nominal", "history": False},
                                        "callback_url": receiver.url}).json()["id"]
    work_all(database, settings)
    settings = settings.model_copy(update={"webhook_backoff_s": 1.5})  # long enough to see "not yet due"
    sender = WebhookSender(database, settings)
    assert sender.step() is True  # answered 500
    w = client.get(f"/v1/runs/{rid}/webhook").json()
    assert w["state"] == "pending" and w["attempts"][0]["status_code"] == 500
    assert "500" in w["attempts"][0]["error"]
    assert sender.step() is False  # not due before its backoff
    (at,) = w["attempts"]
    time.sleep(settings.webhook_backoff_s + 0.1)
    assert sender.step() is True
    assert _drain(sender) == 0
    w = client.get(f"/v1/runs/{rid}/webhook").json()
    assert w["state"] == "delivered"
    assert [(a["attempt"], a["status_code"]) for a in w["attempts"]] == [(1, 500), (2, 200)]
    gap = dt.datetime.fromisoformat(w["attempts"][1]["attempted_at"]) - dt.datetime.fromisoformat(at["attempted_at"])
    assert gap.total_seconds() >= settings.webhook_backoff_s  # the backoff was waited
    bodies = [_verify(h, b) for h, b in receiver.got]
    assert [b["attempt"] for b in bodies] == [1, 2]
    assert len({h["x-sepengine-delivery"] for h, _ in receiver.got}) == 1  # one id to dedupe on


def test_delivery_gives_up_after_the_last_attempt(client: TestClient, database: Database, settings: Settings,
                                                  cheap_case: dict, receiver: Receiver) -> None:
    receiver.answers.extend([503] * 10)
    rid = client.post("/v1/runs", json={"case": cheap_case, "analysis": {"method": "nominal", "history": False},
                                        "callback_url": receiver.url}).json()["id"]
    work_all(database, settings)
    sender = WebhookSender(database, settings)
    deadline = time.monotonic() + 10
    while client.get(f"/v1/runs/{rid}/webhook").json()["state"] == "pending" and time.monotonic() < deadline:
        sender.step()
        time.sleep(0.05)
    w = client.get(f"/v1/runs/{rid}/webhook").json()
    assert w["state"] == "failed"
    assert [a["attempt"] for a in w["attempts"]] == [1, 2, 3] == list(range(1, settings.webhook_max_attempts + 1))
    assert len(receiver.got) == 3


def test_unreachable_receiver_is_recorded_as_an_error(client: TestClient, database: Database,
                                                      settings: Settings, cheap_case: dict) -> None:
    import socket

    with socket.socket() as sock:  # a port nothing listens on
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    rid = client.post("/v1/runs", json={"case": cheap_case, "analysis": {"method": "nominal", "history": False},
                                        "callback_url": f"http://127.0.0.1:{port}/"}).json()["id"]
    work_all(database, settings)
    assert WebhookSender(database, settings).step() is True
    a = client.get(f"/v1/runs/{rid}/webhook").json()["attempts"]
    assert a[0]["status_code"] is None and "Connect" in a[0]["error"]


def test_cancelled_queued_run_is_delivered_once(client: TestClient, database: Database, settings: Settings,
                                                cheap_case: dict, receiver: Receiver) -> None:
    rid = client.post("/v1/runs", json={"case": cheap_case, "callback_url": receiver.url}).json()["id"]
    assert client.post(f"/v1/runs/{rid}/cancel").json()["status"] == "cancelled"
    assert _drain(WebhookSender(database, settings)) == 1
    (doc,) = [_verify(h, b) for h, b in receiver.got]
    assert doc["run_id"] == rid and doc["status"] == "cancelled"


def test_run_failed_by_the_reaper_is_delivered(client: TestClient, database: Database, settings: Settings,
                                               cheap_case: dict, receiver: Receiver) -> None:
    rid = client.post("/v1/runs", json={"case": cheap_case, "callback_url": receiver.url}).json()["id"]
    queue = RunQueue(database, settings)
    for _ in range(settings.max_attempts):  # every claim lost: the last one fails the run
        assert queue.claim("vanishing-worker") is not None
        with database.write() as s:
            s.execute(update(Run).where(Run.id == rid)
                      .values(lease_expires_at=dt.datetime.now(dt.UTC) - dt.timedelta(seconds=1)))
        queue.reap()
    assert client.get(f"/v1/runs/{rid}").json()["status"] == "failed"
    assert _drain(WebhookSender(database, settings)) == 1
    (doc,) = [_verify(h, b) for h, b in receiver.got]
    assert doc["status"] == "failed"


def test_sharded_montecarlo_run_is_delivered_once_after_its_reduction(
        database: Database, settings: Settings, cheap_case: dict, receiver: Receiver) -> None:
    from app.schemas import RunCreate

    settings = settings.model_copy(update={"shard_samples": 4096})
    out, _ = RunService(database, settings).submit(RunCreate.model_validate({
        "case": cheap_case, "analysis": {"method": "montecarlo", "samples": 8192, "seed": 5},
        "callback_url": receiver.url}))
    queue, shards = RunQueue(database, settings), ShardQueue(database, settings)
    claim = queue.claim("planner")
    assert claim is not None and execute(queue, claim, settings, threading.Event()) == "sharded"
    sender = WebhookSender(database, settings)
    outcomes = []
    while (sc := shards.claim("w")) is not None:
        assert _drain(sender) == 0  # the run has not ended while a shard is left
        outcomes.append(execute_shard(shards, sc, settings, threading.Event()))
    with database.read() as s:
        assert s.scalar(select(func.count()).select_from(McShard).where(McShard.run_id == out.id)) == 2
    assert outcomes[-1] == "reduced"
    assert _drain(sender) == 1
    (doc,) = [_verify(h, b) for h, b in receiver.got]
    assert doc["run_id"] == out.id and doc["status"] == "succeeded"


def test_two_senders_never_deliver_one_webhook_twice(client: TestClient, database: Database, settings: Settings,
                                                     cheap_case: dict, receiver: Receiver) -> None:
    for _ in range(6):
        client.post("/v1/runs", json={"case": cheap_case, "analysis": {"method": "nominal", "history": False},
                                      "callback_url": receiver.url})
    work_all(database, settings)
    senders = [WebhookSender(database, settings) for _ in range(2)]
    threads = [threading.Thread(target=_drain, args=(s,)) for s in senders]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    ids = [_verify(h, b)["run_id"] for h, b in receiver.got]
    assert len(ids) == 6 == len(set(ids))


def test_a_sender_that_dies_mid_delivery_leaves_it_to_another(client: TestClient, database: Database,
                                                              settings: Settings, cheap_case: dict,
                                                              receiver: Receiver) -> None:
    """A claim is a lease: a sender killed after claiming (before recording) holds the row only
    until the lease runs out; then another sender delivers it, as attempt 2."""
    import secrets

    from app.ids import utcnow
    from app.webhook_repository import WebhookRepository

    rid = client.post("/v1/runs", json={"case": cheap_case, "analysis": {"method": "nominal", "history": False},
                                        "callback_url": receiver.url}).json()["id"]
    work_all(database, settings)
    now = utcnow()
    with database.write() as s:  # the dying sender's claim
        assert WebhookRepository(s).claim(secrets.token_hex(8), now, now + dt.timedelta(seconds=60)) is not None
    sender = WebhookSender(database, settings)
    assert sender.step() is False  # leased to the dead sender
    with database.write() as s:
        s.execute(update(WebhookOutbox).values(lease_expires_at=utcnow() - dt.timedelta(seconds=1)))
    assert sender.step() is True
    (doc,) = [_verify(h, b) for h, b in receiver.got]
    assert doc["run_id"] == rid and doc["attempt"] == 2
    assert client.get(f"/v1/runs/{rid}/webhook").json()["state"] == "delivered"


def test_the_intent_is_written_with_the_run_end_or_not_at_all(client: TestClient, database: Database,
                                                              settings: Settings, cheap_case: dict) -> None:
    """The outbox row belongs to the transaction that ends the run: rolled back with it, nothing
    is left to deliver and the run is still running; committed, both are there."""
    from app.ids import utcnow
    from app.repositories import RunRepository

    client.post("/v1/runs", json={"case": cheap_case, "callback_url": "http://127.0.0.1:9/hook"})
    claim = RunQueue(database, settings).claim("w")
    assert claim is not None

    class Crash(Exception):
        pass

    with pytest.raises(Crash), database.write() as s:
        assert RunRepository(s).finish(claim.run_id, claim.token, utcnow(), status="failed", values={})
        assert s.scalar(select(func.count()).select_from(WebhookOutbox)) == 1
        raise Crash
    with database.read() as s:
        assert s.scalar(select(func.count()).select_from(WebhookOutbox)) == 0
        assert s.scalar(select(Run.status).where(Run.id == claim.run_id)) == "running"
    with database.write() as s:
        assert RunRepository(s).finish(claim.run_id, claim.token, utcnow(), status="failed", values={})
    with database.read() as s:
        assert s.scalar(select(WebhookOutbox.state).where(WebhookOutbox.run_id == claim.run_id)) == "pending"
