"""Shared test fixtures."""

from __future__ import annotations

import pytest

from sepengine.case import SeparationCase
from sepengine.examples import jeyakumar2006


@pytest.fixture(scope="session")
def paper_case() -> SeparationCase:
    """The paper's case (Tables 1-2)."""
    return jeyakumar2006()
