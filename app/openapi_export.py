"""Write the app's OpenAPI document: ``python -m app.openapi_export openapi/openapi.json``.

The committed file is the API contract; tests fail when it differs from what the app serves, so
any API change shows up in review as a diff of this file.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any


def openapi_document() -> dict[str, Any]:
    from .main import create_app
    from .settings import Settings

    # A throwaway in-memory database: generating the schema must not touch a real one.
    return create_app(Settings(database_url="sqlite://")).openapi()


def render() -> str:
    return json.dumps(openapi_document(), indent=2, sort_keys=True) + "\n"


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m app.openapi_export OUTPUT.json", file=sys.stderr)
        return 2
    Path(args[0]).write_text(render())
    return 0


if __name__ == "__main__":
    sys.exit(main())
