"""Numeric query parameters must be finite (issue 17.5): NaN and +-inf are a 422 naming the
parameter on every route, walked from the OpenAPI document so that a route added later is
checked too (the /ui pages, outside the document, reuse the API's query model)."""

from __future__ import annotations

from typing import Any

import pytest
from fastapi.testclient import TestClient

NON_FINITE = ("NaN", "nan", "inf", "-inf", "Infinity", "-Infinity")


def _numeric(schema: dict[str, Any]) -> bool:
    kinds = [schema.get("type"), *(s.get("type") for s in schema.get("anyOf", []))]
    return "number" in kinds or "integer" in kinds


def numeric_query_parameters(openapi: dict[str, Any]) -> list[tuple[str, str, str]]:
    """(method, path, parameter) of every numeric query parameter in the document."""
    out = []
    for path, item in openapi["paths"].items():
        for method, op in item.items():
            for p in op.get("parameters", []):
                if p["in"] == "query" and _numeric(p.get("schema", {})):
                    out.append((method.upper(), path, p["name"]))
    return out


def _url(path: str) -> str:
    url = path.replace("{name}.{fmt}", "distance.png")
    for param in ("run_id", "case_id", "name", "fmt"):
        url = url.replace("{" + param + "}", "x")
    return url


def test_every_numeric_query_parameter_refuses_non_finite_values(client: TestClient) -> None:
    params = numeric_query_parameters(client.app.openapi())  # type: ignore[attr-defined]
    names = {name for _, _, name in params}
    # the walk must reach the list thresholds, the report limits and the export window
    assert {"gap_m_lt", "max_body_rate_deg_s_gt", "min_clearance_m", "offset", "limit"} <= names, names
    for method, path, name in params:
        for value in NON_FINITE:
            r = client.request(method, _url(path), params={name: value})
            assert r.status_code == 422, (method, path, name, value, r.status_code)
            assert r.headers["content-type"] == "application/problem+json"
            fields = [e["field"] for e in r.json()["errors"]]
            assert any(f == name or f.endswith("." + name) for f in fields), (path, name, fields)


@pytest.mark.parametrize("value", ["1.5", "-2", "0", "1e-3"])
def test_finite_thresholds_are_still_accepted(client: TestClient, value: str) -> None:
    assert client.get("/v1/runs", params={"gap_m_lt": value, "relative_velocity_m_s_gt": value}).status_code == 200


def test_the_runs_page_names_a_non_finite_threshold(client: TestClient) -> None:
    r = client.get("/ui/runs", params={"gap_m_lt": "NaN"})
    assert "gap_m_lt" in r.text and ("finite" in r.text.lower())
