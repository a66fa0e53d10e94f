"""The committed OpenAPI document is what the app serves."""

from __future__ import annotations

import json
from pathlib import Path

from fastapi.testclient import TestClient

from app.openapi_export import render

COMMITTED = Path(__file__).resolve().parents[2] / "openapi" / "openapi.json"


def test_committed_openapi_is_current() -> None:
    assert COMMITTED.read_text() == render(), (
        "openapi/openapi.json is stale: run `python -m app.openapi_export openapi/openapi.json` and commit it")


def test_served_openapi_matches_committed(client: TestClient) -> None:
    assert client.get("/openapi.json").json() == json.loads(COMMITTED.read_text())


def test_field_descriptions_carry_units() -> None:
    doc = json.loads(COMMITTED.read_text())
    body = doc["components"]["schemas"]["Body"]["properties"]
    assert "kg" in body["mass_kg"]["description"]
    run = doc["components"]["schemas"]["RunSummary"]["properties"]
    assert "deg/s" in run["max_body_rate_deg_s"]["description"]
