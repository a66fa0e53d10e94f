"""The service's subcommands for the project CLI: ``sepengine serve`` and ``sepengine worker``.

``sepengine.cli`` calls :func:`register` with its subparsers; handlers are ``args.func(args)``
returning an exit code.  Imports of the web stack happen inside the handlers so the engine's own
commands do not pay for them.
"""

from __future__ import annotations

import argparse
from typing import Any

from .settings import Settings


def add_overrides(parser: argparse.ArgumentParser, *, workers: bool) -> None:
    parser.add_argument("--database-url", help="SQLAlchemy database URL (overrides SEP_DATABASE_URL)")
    if workers:
        parser.add_argument("--host", help="listen address (overrides SEP_HOST)")
        parser.add_argument("--port", type=int, help="listen port (overrides SEP_PORT)")
        parser.add_argument("--workers", type=int, help="worker processes, 0 = API only (overrides SEP_WORKERS)")


def settings_from_args(args: argparse.Namespace) -> Settings:
    overrides: dict[str, Any] = {k: getattr(args, k) for k in ("database_url", "host", "port", "workers")
                                 if getattr(args, k, None) is not None}
    return Settings(**overrides)


def _cmd_serve(args: argparse.Namespace) -> int:
    from .serve import configure_logging, serve

    configure_logging()
    return serve(settings_from_args(args))


def _cmd_worker(args: argparse.Namespace) -> int:
    from .worker import main

    return main(["--database-url", args.database_url] if args.database_url else [])


def register(subparsers: Any) -> None:
    """Add ``serve`` and ``worker`` to an argparse subparsers object."""
    s = subparsers.add_parser("serve", help="run the HTTP API and its worker processes")
    add_overrides(s, workers=True)
    s.set_defaults(func=_cmd_serve)
    w = subparsers.add_parser("worker", help="run one queue worker (no HTTP)")
    add_overrides(w, workers=False)
    w.set_defaults(func=_cmd_worker)
