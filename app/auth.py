"""API keys and who is asking: ``Authorization: Bearer <key>``.

A key is ``sep_`` + 43 URL-safe characters (32 bytes from ``secrets``), shown once by
``sepengine keys create``; the database keeps only its SHA-256.  A slow password hash (scrypt,
PBKDF2) protects *low-entropy* secrets against guessing; a 256-bit random key cannot be guessed
from its hash, and a fast hash lets every request find its key with one indexed equality lookup.

Authentication is off only while the service listens on a loopback address (``SEP_HOST``, and the
socket the request came in on when there is one) *and* no key has ever been created: the local,
single-user set-up needs no ceremony, and the first key created switches authentication on for
good.  Revoking keys never switches it off again (issue 17: revoking the last key used to reopen
the service to every keyless local caller, as the admin); only the operator's explicit
``SEP_ALLOW_KEYLESS=1``, logged at start-up, restores keyless access while no *active* key exists.
Off, the caller is :data:`LOCAL`, who sees everything.  ``app.serve`` refuses to listen beyond
loopback while no active key exists, so an exposed service is never open.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import ipaddress
import logging
import secrets
import uuid
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from .db import Database
from .models import ApiKey
from .problems import NotFound, Unauthorized
from .repositories import ApiKeyRepository, KeyLookupRepository

KEY_PREFIX = "sep_"

log = logging.getLogger("app.auth")


@dataclass(frozen=True)
class Viewer:
    """Who a service call acts for: the key's id (None while authentication is off) and whether
    the key may see every owner's cases and runs."""

    key_id: str | None
    admin: bool

    @property
    def only_owner(self) -> str | None:
        """The owner id rows must have to be visible; None: no restriction (admin, or auth off)."""
        return None if self.admin else self.key_id


#: The caller while authentication is off, and in-process callers (CLI, tests) acting as operator.
LOCAL = Viewer(key_id=None, admin=True)


def new_key() -> str:
    return KEY_PREFIX + secrets.token_urlsafe(32)


def hash_key(key: str) -> str:
    return hashlib.sha256(key.encode()).hexdigest()


def is_loopback(host: str) -> bool:
    """Whether ``host`` (an address or ``localhost``) only reaches this machine.  ``0.0.0.0`` and
    ``::`` are every interface, not loopback."""
    if host.strip().lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True)
class KeyInfo:
    """A key as listed: never its secret, which is not stored."""

    id: str
    name: str
    admin: bool
    created_at: dt.datetime
    revoked_at: dt.datetime | None


def _info(row: ApiKey) -> KeyInfo:
    return KeyInfo(id=row.id, name=row.name, admin=row.is_admin, created_at=row.created_at,
                   revoked_at=row.revoked_at)


class KeyService:
    """Create, list, revoke and check API keys (SQL in ``ApiKeyRepository``).

    ``allow_keyless`` is ``Settings.allow_keyless``: whether revoking every key lets keyless
    loopback callers in again (off by default: once a key existed, one is always required)."""

    def __init__(self, db: Database, allow_keyless: bool = False) -> None:
        self.db = db
        self.allow_keyless = allow_keyless
        # Keys are revoked, never deleted, so "a key has existed" never turns false again: once
        # seen, the per-request lookup is skipped for the life of the process.
        self._keys_seen = False

    def create(self, name: str, admin: bool = False) -> tuple[KeyInfo, str]:
        """A new key: its record and the secret, which exists nowhere else once returned."""
        key = new_key()
        row = ApiKey(id=str(uuid.uuid4()), name=name, key_hash=hash_key(key), is_admin=admin,
                     created_at=dt.datetime.now(dt.UTC))
        with self.db.write() as s:
            ApiKeyRepository(s).add(row)
            return _info(row), key

    def list(self) -> list[KeyInfo]:
        with self.db.read() as s:
            return [_info(r) for r in ApiKeyRepository(s).all()]

    def revoke(self, key_id: str) -> KeyInfo:
        with self.db.write() as s:
            repo = ApiKeyRepository(s)
            repo.revoke(key_id, dt.datetime.now(dt.UTC))
            row = repo.get(key_id)
            if row is None:
                raise NotFound(f"no API key {key_id}")
            return _info(row)

    def any_active(self) -> bool:
        with self.db.read_connection() as conn:
            return KeyLookupRepository(conn).any_active()

    def any_ever(self) -> bool:
        """Whether a key, revoked or not, has ever been created."""
        if not self._keys_seen:
            with self.db.read_connection() as conn:
                self._keys_seen = KeyLookupRepository(conn).any_ever()
        return self._keys_seen

    def keyless_open(self) -> bool:
        """Whether a request without a key may act as :data:`LOCAL` (the listener permitting):
        only before the first key, or with ``allow_keyless`` while no key is active."""
        return not self.any_active() if self.allow_keyless else not self.any_ever()

    def viewer(self, key: str) -> Viewer | None:
        """The viewer a presented key stands for; None for an unknown or revoked key."""
        with self.db.read_connection() as conn:
            found = KeyLookupRepository(conn).active_by_hash(hash_key(key))
            return None if found is None else Viewer(key_id=found[0], admin=found[1])


_bearer = HTTPBearer(auto_error=False, description="an API key from `sepengine keys create`")


def _local_socket_is_loopback(request: Request) -> bool:
    """The local address the connection arrived on, when the server reports an IP (uvicorn does);
    in-process test clients and Unix sockets report no IP and leave the decision to SEP_HOST."""
    server = request.scope.get("server")
    if not server or not isinstance(server[0], str):
        return True
    try:
        return ipaddress.ip_address(server[0]).is_loopback
    except ValueError:
        return True


def authenticate(request: Request,
                 credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]) -> Viewer:
    """FastAPI dependency: the caller, or 401.  A presented key is always checked (a wrong key is
    refused even while authentication is off, so a client's mistake does not go unnoticed)."""
    keys: KeyService = request.app.state.services.keys
    if credentials is not None:
        viewer = keys.viewer(credentials.credentials)
        if viewer is None:
            raise Unauthorized("the API key is not valid (unknown or revoked)")
        return viewer
    if request.headers.get("authorization"):
        raise Unauthorized("the Authorization header must be 'Bearer <API key>'")
    settings = request.app.state.services.settings
    if is_loopback(settings.host) and _local_socket_is_loopback(request) and keys.keyless_open():
        return LOCAL
    raise Unauthorized("this service requires an API key: send 'Authorization: Bearer <key>'")


def log_keyless_setting(allow_keyless: bool) -> None:
    """Say at start-up that the operator chose keyless access after revocation: the one setting
    that can reopen a keyed service must never be on silently."""
    if allow_keyless:
        log.warning("SEP_ALLOW_KEYLESS is set: once every API key is revoked, keyless callers on loopback "
                    "act as the local admin again; unset it to require a key for good")


#: A route parameter giving the authenticated caller.
Caller = Annotated[Viewer, Depends(authenticate)]
