"""Command-line overrides of the settings, shared by ``sepengine serve`` (``app.cli``) and
``python -m app.serve``: kept apart from both so that neither entry point imports the other."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from .settings import Settings


def add_overrides(parser: argparse.ArgumentParser, *, workers: bool) -> None:
    parser.add_argument("--database-url", help="SQLAlchemy database URL (overrides SEP_DATABASE_URL)")
    if workers:
        parser.add_argument("--host", help="listen address (overrides SEP_HOST)")
        parser.add_argument("--port", type=int, help="listen port (overrides SEP_PORT)")
        parser.add_argument("--workers", type=int, help="worker processes, 0 = API only (overrides SEP_WORKERS)")
        parser.add_argument("--api-processes", type=int,
                            help="HTTP API processes sharing the port (overrides SEP_API_PROCESSES)")


def settings_from_args(args: argparse.Namespace) -> Settings:
    """The settings from SEP_* and the command line's overrides; a bad value exits 2 with one line
    naming the setting (not a traceback)."""
    from pydantic import ValidationError

    overrides: dict[str, Any] = {k: getattr(args, k) for k in ("database_url", "host", "port", "workers",
                                                                "api_processes")
                                 if getattr(args, k, None) is not None}
    try:
        return Settings(**overrides)
    except ValidationError as e:
        problems = "; ".join(f"SEP_{'_'.join(str(p) for p in err['loc']).upper()}: {err['msg']}"
                             for err in e.errors())
        print(f"sepengine: invalid setting: {problems}", file=sys.stderr)
        raise SystemExit(2) from None
