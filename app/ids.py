"""Identity of stored things: ids, the clock, canonical JSON and content hashes.

A content hash is the SHA-256 of the canonical JSON (sorted keys, no spaces, no NaN), so two
equal documents hash alike whatever their key order."""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import uuid
from typing import Any


def utcnow() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


def canonical_json(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


def sha256(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def new_id() -> str:
    return str(uuid.uuid4())
