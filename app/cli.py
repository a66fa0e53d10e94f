"""The service's subcommands for the project CLI: ``sepengine serve``, ``sepengine worker`` and
``sepengine keys create|list|revoke``.

``sepengine.cli`` calls :func:`register` with its subparsers; handlers are ``args.func(args)``
returning an exit code.  Imports of the web stack happen inside the handlers so the engine's own
commands do not pay for them.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from .cli_args import add_overrides, settings_from_args


def _cmd_serve(args: argparse.Namespace) -> int:
    from .serve import configure_logging, serve

    configure_logging()
    return serve(settings_from_args(args))


def _cmd_worker(args: argparse.Namespace) -> int:
    from .worker import main

    return main(["--database-url", args.database_url] if args.database_url else [])


def _key_service(args: argparse.Namespace) -> Any:
    """The key store of the configured database, migrated first so keys can be made before the
    first ``serve``."""
    from .auth import KeyService
    from .db import Database, upgrade_to_head

    url = settings_from_args(args).database_url
    upgrade_to_head(url)
    return KeyService(Database.connect(url))


def _cmd_keys_create(args: argparse.Namespace) -> int:
    info, key = _key_service(args).create(args.name, admin=args.admin)
    print(key)
    print(f"created key {info.id} ({info.name}{', admin' if info.admin else ''}); it is shown only once",
          file=sys.stderr)
    return 0


def _cmd_keys_list(args: argparse.Namespace) -> int:
    for k in _key_service(args).list():
        state = f"revoked {k.revoked_at.isoformat()}" if k.revoked_at else "active"
        print(f"{k.id}\t{k.name}\t{'admin' if k.admin else 'user'}\t{k.created_at.isoformat()}\t{state}")
    return 0


def _cmd_keys_revoke(args: argparse.Namespace) -> int:
    from .problems import NotFound

    try:
        info = _key_service(args).revoke(args.id)
    except NotFound as e:
        print(f"error: {e.detail}", file=sys.stderr)
        return 1
    print(f"revoked key {info.id} ({info.name}) at {info.revoked_at.isoformat() if info.revoked_at else '?'}")
    return 0


def register(subparsers: Any) -> None:
    """Add ``serve``, ``worker`` and ``keys`` to an argparse subparsers object."""
    s = subparsers.add_parser("serve", help="run the HTTP API and its worker processes")
    add_overrides(s, workers=True)
    s.set_defaults(func=_cmd_serve)
    w = subparsers.add_parser("worker", help="run one queue worker (no HTTP)")
    add_overrides(w, workers=False)
    w.set_defaults(func=_cmd_worker)
    k = subparsers.add_parser("keys", help="manage API keys (the first key switches authentication on)")
    ks = k.add_subparsers(dest="keys_command", required=True)
    c = ks.add_parser("create", help="create a key and print it (once; only its hash is stored)")
    c.add_argument("--name", required=True, help="who or what the key is for")
    c.add_argument("--admin", action="store_true", help="the key sees every owner's cases and runs")
    add_overrides(c, workers=False)
    c.set_defaults(func=_cmd_keys_create)
    ls = ks.add_parser("list", help="list keys (never their secrets)")
    add_overrides(ls, workers=False)
    ls.set_defaults(func=_cmd_keys_list)
    r = ks.add_parser("revoke", help="revoke a key by id; requests with it are refused at once")
    r.add_argument("id", help="the key's id (from `keys list`)")
    add_overrides(r, workers=False)
    r.set_defaults(func=_cmd_keys_revoke)
