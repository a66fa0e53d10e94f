"""Cursors are untrusted input: any malformed or crafted one is a 422 problem naming ``cursor``,
never a 500 with a traceback (issue 17 item 2), on /v1/runs and /v1/cases, on both backends."""

from __future__ import annotations

import base64
import json
import logging
from typing import Any

import pytest
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given
from hypothesis import settings as hsettings
from hypothesis import strategies as st

from .test_api_cases import _assert_problem

UUID = "3f2b8a1e-6c1d-4a57-9a55-0a7c3e1d2b40"
SORTS = ["-created_at", "created_at", "gap_m", "-gap_m", "max_body_rate_deg_s"]


def _cursor(data: Any) -> str:
    return base64.urlsafe_b64encode(json.dumps(data).encode()).decode().rstrip("=")


def _refused(r: Any) -> None:
    body = _assert_problem(r, 422)
    assert [e["field"] for e in body["errors"]] == ["cursor"], body
    reason = body["errors"][0]["reason"]
    # our words, not a decoder's ("Expecting value: line 1 column 1", "Invalid isoformat string")
    assert "line 1" not in reason and "isoformat" not in reason and "Incorrect padding" not in reason, reason


@pytest.fixture
def stocked(client: TestClient, cheap_case: dict) -> TestClient:
    """A case and a run (queued, no result columns) so every list has rows to page over."""
    cid = client.post("/v1/cases", json=cheap_case).json()["id"]
    assert client.post("/v1/runs", json={"case_id": cid}).status_code == 202
    return client


def _no_tracebacks(caplog: pytest.LogCaptureFixture) -> None:
    bad = [r for r in caplog.records if r.levelno >= logging.ERROR or r.exc_info]
    assert not bad, [r.getMessage() for r in bad]


@pytest.mark.parametrize(("path", "params"), [
    # the three crafted cursors of issue 17, verbatim
    ("/v1/runs", {"cursor": "WyItY3JlYXRlZF9hdCIsIjIwMjYtMDEtMDFUMDA6MDA6MDAiLCJ4Il0"}),
    ("/v1/cases", {"cursor": "WyItY3JlYXRlZF9hdCIsIjIwMjYtMDEtMDFUMDA6MDA6MDAiLCJ4Il0"}),
    ("/v1/runs", {"sort": "gap_m", "cursor": "WyJnYXBfbSIsOTIyMzM3MjAzNjg1NDc3NTgwOCwieCJd"}),
    ("/v1/runs", {"sort": "gap_m", "cursor": "WyJnYXBfbSIsdHJ1ZSwieCJd"}),
    # each rule on its own, with a well-formed id so the id check is not what refuses them
    ("/v1/runs", {"cursor": _cursor(["-created_at", "2026-01-01T00:00:00", UUID])}),          # naive
    ("/v1/cases", {"cursor": _cursor(["created_at", "2026-01-01T00:00:00", UUID])}),          # naive
    ("/v1/cases", {"cursor": _cursor(["created_at", "0001-01-01T00:00:00+01:00", UUID])}),    # before year 1 in UTC
    ("/v1/cases", {"cursor": _cursor(["created_at", 17, UUID])}),
    ("/v1/runs", {"sort": "gap_m", "cursor": _cursor(["gap_m", 2**63, UUID])}),
    ("/v1/runs", {"sort": "gap_m", "cursor": _cursor(["gap_m", -(2**63) - 1, UUID])}),
    ("/v1/runs", {"sort": "gap_m", "cursor": _cursor(["gap_m", 10**400, UUID])}),
    ("/v1/runs", {"sort": "gap_m", "cursor": _cursor(["gap_m", True, UUID])}),
    ("/v1/runs", {"sort": "gap_m", "cursor": _cursor(["gap_m", "1.5", UUID])}),
    ("/v1/runs", {"sort": "gap_m", "cursor": _cursor(["gap_m", None, UUID])}),
    ("/v1/runs", {"sort": "gap_m", "cursor": base64.urlsafe_b64encode(
        b'["gap_m",NaN,"' + UUID.encode() + b'"]').decode()}),
    ("/v1/runs", {"sort": "gap_m", "cursor": _cursor(["-gap_m", 1.0, UUID])}),               # another sort
    ("/v1/runs", {"sort": "gap_m", "cursor": _cursor(["gap_m", 1.0, "x\u0000y"])}),          # NUL in the id
    ("/v1/runs", {"sort": "gap_m", "cursor": _cursor(["gap_m", 1.0, UUID.upper()])}),
    ("/v1/runs", {"sort": "gap_m", "cursor": _cursor(["gap_m", 1.0, 5])}),
    ("/v1/runs", {"sort": "gap_m", "cursor": _cursor(["gap_m", 1.0])}),
    ("/v1/runs", {"sort": "gap_m", "cursor": _cursor({"gap_m": 1.0})}),
    ("/v1/runs", {"cursor": "garbage"}),
    ("/v1/runs", {"cursor": "!!!!"}),
    ("/v1/runs", {"cursor": "/w"}),                                                           # not url-safe
    ("/v1/runs", {"cursor": base64.urlsafe_b64encode(b"\xff\xfe").decode()}),                 # not UTF-8
    ("/v1/runs", {"cursor": base64.urlsafe_b64encode(b"[" * 5000).decode()[:500]}),
    ("/v1/runs", {"cursor": "A" * 5000}),
])
def test_crafted_cursors_are_a_422_naming_cursor(stocked: TestClient, caplog: pytest.LogCaptureFixture,
                                                 path: str, params: dict) -> None:
    _refused(stocked.get(path, params=params))
    _no_tracebacks(caplog)


def test_a_cursor_this_list_issued_still_pages(stocked: TestClient, cheap_case: dict) -> None:
    stocked.post("/v1/cases", json={**cheap_case, "name": "second"})
    first = stocked.get("/v1/cases", params={"limit": 1}).json()
    assert first["next_cursor"] is not None
    second = stocked.get("/v1/cases", params={"limit": 1, "cursor": first["next_cursor"]})
    assert second.status_code == 200 and second.json()["items"][0]["name"] == "second"
    # an aware date-time in another zone means the same instant
    _, at, last_id = json.loads(base64.urlsafe_b64decode(first["next_cursor"] + "=="))
    import datetime as dt

    shifted = dt.datetime.fromisoformat(at).astimezone(dt.timezone(dt.timedelta(hours=5))).isoformat()
    again = stocked.get("/v1/cases", params={"limit": 1, "cursor": _cursor(["created_at", shifted, last_id])})
    assert again.json()["items"] == second.json()["items"]


_json = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=30),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=12)
_positions = (st.integers() | st.floats() | st.booleans() | st.none() | st.text(max_size=40)
              | st.datetimes().map(lambda d: d.isoformat())
              | st.datetimes(timezones=st.timezones()).map(lambda d: d.isoformat()))
_ids = st.just(UUID) | st.uuids().map(str) | st.text(max_size=40) | _json
_shaped = st.tuples(st.sampled_from(SORTS) | st.text(max_size=12), _positions, _ids).map(list)
_cursors = (st.one_of(_json, _shaped).map(lambda d: _cursor(d) if not isinstance(d, float) or d == d else "x")
            | st.text(max_size=80)
            | st.binary(max_size=60).map(lambda b: base64.urlsafe_b64encode(b).decode().rstrip("=")))


@hsettings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cursor=_cursors, sort=st.sampled_from(SORTS))
def test_no_cursor_is_a_server_error(stocked: TestClient, caplog: pytest.LogCaptureFixture,
                                     cursor: str, sort: str) -> None:
    for path, params in (("/v1/runs", {"sort": sort, "cursor": cursor}), ("/v1/cases", {"cursor": cursor})):
        r = stocked.get(path, params=params)
        assert r.status_code in (200, 422), (path, params, r.status_code, r.text)
        if r.status_code == 422:
            _refused(r)
    _no_tracebacks(caplog)
    caplog.clear()
