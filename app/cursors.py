"""Keyset-pagination cursors: ``base64url(JSON [sort, value, last id])``.

A cursor comes back from the client, so it is untrusted input.  It is *validated strictly*
rather than signed: a signature needs a secret shared by every API process and kept across
restarts (or every cursor dies with a restart), and it would buy nothing here - a cursor only
positions a keyset query whose values are bound parameters, and the owner filter is applied
independently of it, so a crafted cursor can at most start a caller's own list at another place.
What must not happen is a crafted cursor reaching the database as a value it cannot compare
(a naive date-time, an integer past int64, a boolean, NaN, a NUL byte), which answered 500
(issue 17).  So every cursor is checked here, and anything but exactly what ``encode_cursor``
issues for this sort order is a 422 naming ``cursor``, with a reason of our own words (never a
Python decoder's message).
"""

from __future__ import annotations

import base64
import binascii
import datetime as dt
import json
import math
import uuid
from typing import Any

from .problems import FieldError, InvalidRequest

#: Longer than any cursor ``encode_cursor`` issues (about 110 characters), far shorter than a
#: decoder could be made to work hard on.
MAX_CURSOR_CHARS = 512
#: Integers a numeric cursor may carry (the columns are floats; an int64 converts exactly
#: enough, and nothing larger is ever issued).
INT64 = 2**63


def encode_cursor(sort: str, value: Any, last_id: str) -> str:
    if isinstance(value, dt.datetime):
        value = value.isoformat()
    raw = json.dumps([sort, value, last_id], separators=(",", ":")).encode()
    return base64.urlsafe_b64encode(raw).decode().rstrip("=")


class _Bad(ValueError):
    """A reason, in our words, why a cursor is refused."""


def _refuse_constant(name: str) -> Any:
    raise _Bad("the cursor holds a non-finite number")


def _json(cursor: str) -> Any:
    if len(cursor) > MAX_CURSOR_CHARS:
        raise _Bad("the cursor is too long")
    try:
        raw = base64.b64decode(cursor + "=" * (-len(cursor) % 4), altchars=b"-_", validate=True)
        text = raw.decode("utf-8")
        return json.loads(text, parse_constant=_refuse_constant)
    except _Bad:
        raise
    except (binascii.Error, UnicodeDecodeError, ValueError, RecursionError) as e:
        raise _Bad("the cursor is not base64url-encoded JSON") from e


def _instant(value: Any) -> dt.datetime:
    if not isinstance(value, str):
        raise _Bad("the cursor's position is not a date-time")
    try:
        t = dt.datetime.fromisoformat(value)
    except ValueError as e:
        raise _Bad("the cursor's position is not an ISO 8601 date-time") from e
    if t.tzinfo is None or t.utcoffset() is None:
        raise _Bad("the cursor's date-time has no time zone")
    try:
        return t.astimezone(dt.UTC)  # the columns store UTC; an offset may push it out of range
    except OverflowError as e:
        raise _Bad("the cursor's date-time is out of range") from e


def _number(value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _Bad("the cursor's position is not a number")
    if isinstance(value, int) and not -INT64 <= value < INT64:
        raise _Bad("the cursor's position is out of range")
    v = float(value)
    if not math.isfinite(v):
        raise _Bad("the cursor holds a non-finite number")
    return v


def _id(value: Any) -> str:
    """Ids are ``str(uuid4())``: anything else cannot be a row this list returned."""
    if not isinstance(value, str):
        raise _Bad("the cursor's id is not a string")
    try:
        ok = str(uuid.UUID(value)) == value
    except ValueError:
        ok = False
    if not ok:
        raise _Bad("the cursor's id is not an id")
    return value


def decode_cursor(cursor: str, sort: str) -> tuple[Any, str]:
    """The (sort value, id) a page continues after; 422 naming ``cursor`` for anything that is
    not a cursor this list issued for this sort order."""
    try:
        data = _json(cursor)
        if not isinstance(data, list) or len(data) != 3:
            raise _Bad("the cursor does not have three members")
        key, value, last_id = data
        if key != sort:
            raise _Bad("the cursor was issued for another sort order")
        position = _instant(value) if sort.lstrip("-") == "created_at" else _number(value)
        return position, _id(last_id)
    except _Bad as e:
        raise InvalidRequest(f"cursor: not a cursor returned by this list with this sort order ({e})",
                             errors=[FieldError(field="cursor", reason=str(e))]) from None
