"""API keys, when authentication is on, ownership of cases and runs, and that no key leaks."""

from __future__ import annotations

import hashlib
import logging
import os
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.routing import APIRoute
from fastapi.testclient import TestClient
from sqlalchemy import select
from starlette.routing import Route
from starlette.types import Receive, Scope, Send

from app.auth import KeyService, is_loopback
from app.db import Database, upgrade_to_head
from app.main import create_app
from app.models import ApiKey, Case, Run
from app.settings import Settings

from .helpers import work_all

ROOT = Path(__file__).resolve().parents[2]


def routes(app: Any, prefix: str = "") -> Iterator[tuple[str, set[str]]]:
    """(path, methods) of every HTTP route, through included routers (FastAPI nests them)."""
    for r in app.routes:
        if isinstance(r, APIRoute | Route):
            yield prefix + r.path, set(r.methods or ())
        elif hasattr(r, "original_router"):
            yield from routes(r.original_router, prefix + r.include_context.prefix)


def bearer(key: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {key}"}


def _nominal(case: dict) -> dict:
    return {"case": case, "analysis": {"method": "nominal"}}


# -- keys ------------------------------------------------------------------------------------------
def test_keys_are_stored_as_hashes_and_revocation_is_immediate(database: Database) -> None:
    keys = KeyService(database)
    info, key = keys.create("alice")
    assert key.startswith("sep_") and len(key) >= 40
    with database.read() as s:
        row = s.scalars(select(ApiKey)).one()
        assert row.key_hash == hashlib.sha256(key.encode()).hexdigest()
        assert key not in repr([getattr(row, c.key) for c in ApiKey.__table__.columns])
    assert keys.viewer(key) is not None and keys.viewer(key).key_id == info.id  # type: ignore[union-attr]
    assert keys.viewer(key + "x") is None
    assert keys.any_active()
    assert keys.revoke(info.id).revoked_at is not None
    assert keys.viewer(key) is None and not keys.any_active()
    assert [k.revoked_at is not None for k in keys.list()] == [True]


def test_is_loopback() -> None:
    assert all(is_loopback(h) for h in ("127.0.0.1", "127.9.9.9", "::1", "[::1]", "localhost"))
    assert not any(is_loopback(h) for h in ("0.0.0.0", "::", "10.0.0.1", "example.org", ""))


# -- when authentication is on ---------------------------------------------------------------------
def test_loopback_without_keys_is_open_but_a_wrong_key_is_refused(client: TestClient) -> None:
    assert client.get("/v1/runs").status_code == 200
    r = client.get("/v1/runs", headers=bearer("sep_not-a-key"))
    assert r.status_code == 401 and r.headers["www-authenticate"].startswith("Bearer")


def test_a_key_switches_authentication_on(client: TestClient, database: Database) -> None:
    info, key = KeyService(database).create("alice")
    for headers in ({}, bearer("sep_wrong"), {"Authorization": f"Basic {key}"}, {"Authorization": "Bearer"}):
        r = client.get("/v1/runs", headers=headers)
        assert r.status_code == 401, headers
        assert r.headers["content-type"] == "application/problem+json"
        assert r.headers["www-authenticate"] == 'Bearer realm="sepengine"'
        assert r.json()["type"].endswith("/unauthorized")
    assert client.get("/v1/runs", headers=bearer(key)).status_code == 200
    assert client.get("/healthz").status_code == 200
    assert client.get("/readyz").status_code in (200, 503)  # open probe: no 401
    assert client.get("/ui/runs").status_code == 401  # the UI follows the same rule
    assert client.get("/ui/runs", params={"api_key": key}).status_code == 401  # no keys in URLs
    assert client.get("/ui/runs", headers=bearer(key)).status_code == 200
    KeyService(database).revoke(info.id)
    assert client.get("/v1/runs", headers=bearer(key)).status_code == 401
    assert client.get("/v1/runs").status_code == 401  # revoking the last key does not reopen it


OPEN_PATHS = {"/healthz", "/readyz", "/openapi.json", "/docs", "/docs/oauth2-redirect", "/redoc"}


def _walk_keyless(client: TestClient, headers: dict[str, str] | None = None) -> dict[tuple[str, str], int]:
    """The status of a request to every route but the probes and the documentation."""
    seen = {}
    for path, methods in routes(client.app):
        if path in OPEN_PATHS or path.startswith("/static"):
            continue
        url = path.replace("{name}.{fmt}", "distance.png")
        for param in ("run_id", "case_id", "name", "fmt"):
            url = url.replace("{" + param + "}", "x")
        for method in methods - {"HEAD"}:
            seen[(method, url)] = client.request(method, url, headers=headers).status_code
    return seen


def test_revoking_every_key_keeps_every_route_closed(client: TestClient, database: Database) -> None:
    """Issue 17.1: the revoked last key used to switch authentication off."""
    keys = KeyService(database)
    for info in (keys.create("alice")[0], keys.create("root", admin=True)[0]):
        keys.revoke(info.id)
    assert not keys.any_active() and keys.any_ever()
    seen = _walk_keyless(client)
    assert len(seen) >= 15 and set(seen.values()) == {401}, seen
    for path in ("/healthz", "/openapi.json", "/docs"):  # documented as open
        assert client.get(path).status_code == 200, path
    assert client.get("/readyz").status_code in (200, 503)


def test_only_the_explicit_setting_reopens_keyless_access(settings: Settings, database: Database,
                                                          caplog: pytest.LogCaptureFixture) -> None:
    keys = KeyService(database)
    info, key = keys.create("alice")
    with caplog.at_level(logging.WARNING, logger="app.auth"):
        app = create_app(settings.model_copy(update={"allow_keyless": True}), database)
    assert "SEP_ALLOW_KEYLESS" in caplog.text  # the operator's choice is on record
    with TestClient(app) as c:
        assert c.get("/v1/runs").status_code == 401  # an active key still closes it
        keys.revoke(info.id)
        assert c.get("/v1/runs").status_code == 200
        assert c.get("/v1/runs", headers=bearer(key)).status_code == 401  # the revoked key stays refused
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="app.auth"):
        closed = create_app(settings, database)
    assert "SEP_ALLOW_KEYLESS" not in caplog.text
    with TestClient(closed) as c:
        assert c.get("/v1/runs").status_code == 401


def test_a_non_loopback_listener_requires_a_key_even_without_keys(settings: Settings, database: Database) -> None:
    exposed = settings.model_copy(update={"host": "0.0.0.0"})
    with TestClient(create_app(exposed, database)) as c:
        assert c.get("/v1/runs").status_code == 401
        assert c.get("/healthz").status_code == 200


def test_a_connection_arriving_on_a_public_address_is_not_local(settings: Settings, database: Database) -> None:
    """``uvicorn app.main:app --host 0.0.0.0`` leaves SEP_HOST at 127.0.0.1: the socket decides."""
    app = create_app(settings, database)

    async def via_public_socket(scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http":
            scope = {**scope, "server": ("192.0.2.10", 8000)}
        await app(scope, receive, send)

    with TestClient(via_public_socket) as public:
        assert public.get("/v1/runs").status_code == 401
    with TestClient(app) as local:
        assert local.get("/v1/runs").status_code == 200


def test_every_route_but_the_probes_requires_a_key(client: TestClient, database: Database) -> None:
    KeyService(database).create("alice")
    seen = _walk_keyless(client)
    assert len(seen) >= 15 and set(seen.values()) == {401}, seen


# -- ownership -------------------------------------------------------------------------------------
@pytest.fixture
def owners(client: TestClient, database: Database, settings: Settings, cheap_case: dict) -> Iterator[dict]:
    """A run made while authentication was off, then keys alice, bob and an admin, and one
    finished nominal run of alice's."""
    legacy = client.post("/v1/runs", json=_nominal({**cheap_case, "name": "legacy"})).json()
    keys = KeyService(database)
    alice, bob, admin = keys.create("alice")[1], keys.create("bob")[1], keys.create("root", admin=True)[1]
    r = client.post("/v1/runs", json=_nominal(cheap_case), headers=bearer(alice))
    assert r.status_code == 202
    work_all(database, settings)
    yield {"alice": alice, "bob": bob, "admin": admin, "run": r.json(), "legacy": legacy}


def test_another_keys_run_and_case_are_not_found(client: TestClient, owners: dict) -> None:
    run, alice, bob = owners["run"], bearer(owners["alice"]), bearer(owners["bob"])
    rid, cid = run["id"], run["case_id"]
    assert client.get(f"/v1/runs/{rid}", headers=alice).json()["status"] == "succeeded"
    for url in (f"/v1/runs/{rid}", f"/v1/runs/{rid}/timeseries", f"/v1/cases/{cid}", f"/v1/runs/{rid}/report",
                f"/v1/runs/{rid}/plots/distance.png", f"/ui/runs/{rid}", f"/ui/cases/{cid}"):
        assert client.get(url, headers=alice).status_code == 200, url
        r = client.get(url, headers=bob)
        assert r.status_code == 404, url
        assert rid not in r.text or "no run" in r.text  # only the id bob gave is echoed
    assert client.post(f"/v1/runs/{rid}/cancel", headers=bob).status_code == 404
    assert client.get("/v1/runs", headers=bob).json()["items"] == []
    assert client.get("/v1/cases", headers=bob).json()["items"] == []
    assert [i["id"] for i in client.get("/v1/runs", headers=alice).json()["items"]] == [rid]
    # bob cannot run alice's case by id, nor compare (or plot) her run with his own
    r = client.post("/v1/runs", json={"case_id": cid}, headers=bob)
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "case_id"
    case_body = client.get(f"/v1/cases/{cid}", headers=alice).json()["case"]
    r = client.post("/v1/cases", params={"parent_id": cid}, json=case_body, headers=bob)
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "parent_id"
    bobs_case = client.post("/v1/cases", json=case_body, headers=bob).json()["id"]
    own = client.post("/v1/runs", json={"case_id": bobs_case}, headers=bob).json()["id"]
    assert client.get("/v1/compare", params={"run_id": [own, rid]}, headers=bob).status_code == 404
    assert client.get("/v1/compare/plots/distance.png", params={"run_id": [own, rid]},
                      headers=bob).status_code == 404
    assert client.get("/ui/compare", params={"run_id": [own, rid]}, headers=bob).status_code == 404


def test_every_run_route_hides_another_keys_run(client: TestClient, owners: dict) -> None:
    """Each GET route taking a run id, including ones added later, answers bob with no 2xx."""
    rid, bob = owners["run"]["id"], bearer(owners["bob"])
    checked = 0
    for path, methods in routes(client.app):
        if "{run_id}" not in path or "GET" not in methods:
            continue
        url = path.replace("{run_id}", rid).replace("{name}.{fmt}", "distance.png")
        r = client.get(url, headers=bob)
        assert r.status_code == 404, (url, r.status_code)
        checked += 1
    assert checked >= 5


def test_the_same_inline_case_is_stored_once_per_owner(client: TestClient, owners: dict, cheap_case: dict) -> None:
    r = client.post("/v1/runs", json=_nominal(cheap_case), headers=bearer(owners["bob"]))
    assert r.status_code == 202 and r.json()["case_id"] != owners["run"]["case_id"]
    again = client.post("/v1/runs", json=_nominal(cheap_case), headers=bearer(owners["alice"]))
    assert again.json()["case_id"] == owners["run"]["case_id"]


def test_an_admin_key_sees_every_owner(client: TestClient, owners: dict) -> None:
    admin = bearer(owners["admin"])
    ids = {i["id"] for i in client.get("/v1/runs", headers=admin).json()["items"]}
    assert ids == {owners["run"]["id"], owners["legacy"]["id"]}  # the keyless run too
    assert client.get(f"/v1/runs/{owners['run']['id']}/timeseries", headers=admin).status_code == 200
    assert client.get("/v1/compare", params={"run_id": [owners["run"]["id"], owners["legacy"]["id"]]},
                      headers=admin).status_code == 200
    # a keyless run belongs to nobody: a plain key does not see it
    assert client.get(f"/v1/runs/{owners['legacy']['id']}", headers=bearer(owners["alice"])).status_code == 404


def test_idempotency_keys_are_scoped_by_owner(client: TestClient, owners: dict, cheap_case: dict,
                                              database: Database) -> None:
    alice, bob = bearer(owners["alice"]), bearer(owners["bob"])
    a_body = _nominal({**cheap_case, "name": "a"})
    b_body = _nominal({**cheap_case, "name": "b"})
    a = client.post("/v1/runs", json=a_body, headers={**alice, "Idempotency-Key": "nightly-1"})
    b = client.post("/v1/runs", json=b_body, headers={**bob, "Idempotency-Key": "nightly-1"})
    assert (a.status_code, b.status_code) == (202, 202) and a.json()["id"] != b.json()["id"]
    replay = client.post("/v1/runs", json=a_body, headers={**alice, "Idempotency-Key": "nightly-1"})
    assert (replay.status_code, replay.json()["id"]) == (200, a.json()["id"])
    clash = client.post("/v1/runs", json=b_body, headers={**alice, "Idempotency-Key": "nightly-1"})
    assert clash.status_code == 422 and clash.json()["type"].endswith("/idempotency-key-reused")
    with database.read() as s:
        owners_of = {r.id: r.owner_id for r in s.scalars(select(Run))}
        assert owners_of[a.json()["id"]] != owners_of[b.json()["id"]]
        assert s.get(Case, owners["legacy"]["case_id"]).owner_id is None  # type: ignore[union-attr]


# -- secrets ---------------------------------------------------------------------------------------
def test_no_key_in_logs_or_responses(client: TestClient, database: Database, settings: Settings,
                                     cheap_case: dict, caplog: pytest.LogCaptureFixture) -> None:
    _, key = KeyService(database).create("alice")
    caplog.set_level(logging.DEBUG)
    bodies = []
    with caplog.at_level(logging.DEBUG, logger=""):
        for r in (client.post("/v1/runs", json=_nominal(cheap_case), headers=bearer(key)),
                  client.get("/v1/runs", headers=bearer(key)),
                  client.get("/v1/runs", headers=bearer(key + "x")),
                  client.get("/v1/runs/nope", headers=bearer(key)),
                  client.post("/v1/runs", content=b"{not json", headers={**bearer(key), "Content-Type":
                                                                           "application/json"})):
            bodies.append(r.text + repr(dict(r.headers)))
        work_all(database, settings)
    assert caplog.records, "the test must capture something to be meaningful"
    text = caplog.text + "".join(repr(rec.__dict__) for rec in caplog.records)
    assert key not in text and key[4:] not in text
    assert not any(key[4:] in b for b in bodies)


# -- serve -----------------------------------------------------------------------------------------
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_serve_refuses_a_public_address_without_keys(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'serve.db'}"
    port = _free_port()
    env = {**os.environ, "SEP_DATABASE_URL": url, "SEP_HOST": "0.0.0.0", "SEP_PORT": str(port), "SEP_WORKERS": "0"}
    p = subprocess.run([sys.executable, "-m", "app.serve"], check=False, env=env, cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 2, p.stderr
    assert "refusing to listen on 0.0.0.0" in p.stderr and "sepengine keys create" in p.stderr
    assert "Uvicorn running" not in p.stderr
    with socket.socket() as s:  # nothing was left listening on the port
        assert s.connect_ex(("127.0.0.1", port)) != 0
    upgrade_to_head(url)  # the refusal happened after migrating: keys can now be created


def test_keys_cli_creates_lists_and_revokes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from sepengine.cli import main

    url = f"sqlite:///{tmp_path / 'cli.db'}"
    assert main(["keys", "create", "--name", "ci", "--admin", "--database-url", url]) == 0
    key = capsys.readouterr().out.strip()
    assert key.startswith("sep_")
    assert main(["keys", "list", "--database-url", url]) == 0
    listed = capsys.readouterr().out
    key_id, name, scope, _created, state = listed.strip().split("\t")
    assert (name, scope, state) == ("ci", "admin", "active") and key not in listed
    assert main(["keys", "revoke", key_id, "--database-url", url]) == 0
    assert main(["keys", "revoke", "no-such-id", "--database-url", url]) == 1
    capsys.readouterr()
    assert main(["keys", "list", "--database-url", url]) == 0
    assert capsys.readouterr().out.strip().endswith("revoked " + KeyService(Database.connect(url)).list()[0]
                                                     .revoked_at.isoformat())  # type: ignore[union-attr]


def test_a_restarted_server_keeps_requiring_a_key_after_revocation(tmp_path: Path, cheap_case: dict) -> None:
    """Real ``python -m app.serve`` processes: the first one's log (uvicorn's access log, the
    app's and alembic's lines, captured whole) never shows the key; revoke the only key while
    serving, restart, and only SEP_ALLOW_KEYLESS=1 (logged) lets a keyless caller in again.  (The
    log check had a server start of its own until 2026-12-18: the same server, so merged here.)"""
    from .procs import running_server

    url = f"sqlite:///{tmp_path / 'revoked.db'}"
    upgrade_to_head(url)
    keys = KeyService(Database.connect(url))
    info, key = keys.create("alice")
    closed = ("/v1/runs", "/v1/cases", "/ui/runs")
    with running_server(url, tmp_path, workers=0) as server, server.client() as c:
        assert c.get("/v1/runs").status_code == 401
        assert c.post("/v1/runs", json=_nominal(cheap_case), headers=bearer(key)).status_code == 202
        assert c.get("/v1/runs", headers=bearer(key + "x")).status_code == 401
        assert c.get("/v1/runs/nope", headers=bearer(key)).status_code == 404
        assert c.get("/v1/runs", headers=bearer(key)).status_code == 200
        keys.revoke(info.id)
        assert [c.get(p).status_code for p in closed] == [401] * len(closed)
    log = server.log.read_text()
    assert "POST /v1/runs" in log  # the access log was captured
    assert key not in log and key[4:] not in log
    with running_server(url, tmp_path, workers=0) as server, server.client() as c:
        assert [c.get(p).status_code for p in closed] == [401] * len(closed)
        assert c.post("/v1/runs", json={"case_id": "x"}).status_code == 401
        assert [c.get(p).status_code for p in ("/healthz", "/openapi.json", "/docs")] == [200] * 3
    assert "SEP_ALLOW_KEYLESS" not in server.log.read_text()
    with running_server(url, tmp_path, workers=0, extra_env={"SEP_ALLOW_KEYLESS": "1"}) as server, \
            server.client() as c:
        assert c.get("/v1/runs").status_code == 200
    assert "SEP_ALLOW_KEYLESS is set" in server.log.read_text()
