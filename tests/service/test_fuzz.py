"""Property-based API tests (schemathesis): requests generated from the committed OpenAPI
document never get a 5xx, and every response conforms to the documented schema and statuses."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
import schemathesis
from fastapi import FastAPI
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error, positive_data_acceptance

from app.db import Database, upgrade_to_head
from app.main import create_app
from app.settings import Settings

from .test_openapi import COMMITTED

pytestmark = pytest.mark.slow

schema = schemathesis.openapi.from_path(str(COMMITTED))


@pytest.fixture(scope="module")
def fuzz_app(tmp_path_factory: pytest.TempPathFactory) -> Iterator[FastAPI]:
    url = f"sqlite:///{Path(tmp_path_factory.mktemp('fuzz')) / 'fuzz.db'}"
    upgrade_to_head(url)
    db = Database.connect(url)
    yield create_app(Settings(database_url=url, workers=0), db)
    db.dispose()


@schema.parametrize()
@settings(max_examples=30, deadline=None, suppress_health_check=list(HealthCheck))
def test_api_conforms_to_its_schema(case: schemathesis.Case, fuzz_app: FastAPI) -> None:
    # A schema-valid case can still be physically impossible (the engine's validators refuse it
    # with 422), so "valid data must be accepted" does not hold for this API by design.
    excluded = [positive_data_acceptance]
    if case.operation.path == "/readyz":
        excluded.append(not_a_server_error)  # no worker runs here: the documented 503 is right
    case.call_and_validate(app=fuzz_app, excluded_checks=excluded)
