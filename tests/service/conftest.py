"""Fixtures for the service tests.

``db_url`` is parametrised by backend: ``sqlite`` (a file in tmp_path) and ``postgresql`` (a fresh
database created on the server at SEP_TEST_DATABASE_URL, default postgresql+psycopg://postgres@
127.0.0.1:5432/test, and dropped afterwards).  The PostgreSQL parameter skips with the reason when
no server answers, and fails instead when SEP_REQUIRE_POSTGRES=1.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from app.db import Database, upgrade_to_head
from app.main import create_app
from app.settings import Settings
from sepengine.examples import jeyakumar2006

from .helpers import postgres_database


@pytest.fixture(params=["sqlite", pytest.param("postgresql", marks=pytest.mark.postgres)])
def backend(request: pytest.FixtureRequest) -> str:
    return str(request.param)


@pytest.fixture
def db_url(backend: str, tmp_path: Path) -> Iterator[str]:
    """A migrated, empty database of the parametrised backend."""
    if backend == "sqlite":
        url = f"sqlite:///{tmp_path / 'sep.db'}"
        upgrade_to_head(url)
        yield url
    else:
        gen = postgres_database()
        url = next(gen)
        upgrade_to_head(url)
        yield url
        gen.close()


@pytest.fixture
def settings(db_url: str) -> Settings:
    return Settings(database_url=db_url, workers=0, lease_seconds=5.0, max_attempts=2, poll_interval_s=0.05,
                    reap_interval_s=0.2, max_samples=50_000, max_body_bytes=256 * 1024)


@pytest.fixture
def database(settings: Settings) -> Iterator[Database]:
    db = Database.connect(settings.database_url)
    yield db
    db.dispose()


@pytest.fixture
def client(settings: Settings, database: Database) -> Iterator[TestClient]:
    with TestClient(create_app(settings, database), raise_server_exceptions=False) as c:
        yield c


@pytest.fixture
def paper_case() -> dict:
    return jeyakumar2006().model_dump(mode="json")


@pytest.fixture
def cheap_case(paper_case: dict) -> dict:
    """The paper's case with a coarse step: a nominal run in about a millisecond."""
    case = dict(paper_case)
    case["integration"] = {**case["integration"], "step": 0.1}
    return case
