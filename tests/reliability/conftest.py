"""Fixtures for the crash-safety tests: the service tests' backend parametrisation (sqlite, and
postgresql which skips with the reason when no server answers, or fails if SEP_REQUIRE_POSTGRES=1)
is reused, not copied, so both suites run against the same databases the same way."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from service.conftest import backend, db_url  # noqa: F401 - fixtures re-exported for this directory

from app.db import Database
from sepengine.analysis import AnalysisSpec, run_analysis
from sepengine.examples import jeyakumar2006


@pytest.fixture(scope="session", autouse=True)
def warm_engine() -> None:
    """Compile (or load) the engine's Numba kernels once in this process, which fills the on-disk
    cache: every worker process the tests start then warms up in seconds instead of compiling for
    ~20 s each, which would otherwise dominate (and, on 2 cores, distort) every timing below."""
    case = jeyakumar2006().model_copy(deep=True)
    case.integration.step = 0.5
    run_analysis(case, AnalysisSpec(history=False))
    run_analysis(case, AnalysisSpec(method="montecarlo", samples=100, seed=1))


@pytest.fixture
def db(db_url: str) -> Iterator[Database]:  # noqa: F811 - db_url is the imported fixture
    """Direct access to the service's database, to check what was stored behind the API."""
    database = Database.connect(db_url)
    yield database
    database.dispose()
