"""Types of numeric request parameters shared by the routes (issue 17.5).

A query parameter that is a number must be finite: pydantic reads ``NaN``, ``inf`` and ``-inf``
as floats, and a NaN threshold then means different things to each backend (PostgreSQL orders
NaN above every number, SQLite stores it as NULL), so it is refused with a 422 naming the
parameter, as the report's limits always were.  Routes annotate their float parameters with
:data:`FiniteFloat` (or a model field with it); ``tests/service/test_params.py`` walks every
route and fails on a float parameter that accepts a non-finite value.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import AllowInfNan

#: A float query parameter (or query-model field) that refuses NaN and +-inf.
FiniteFloat = Annotated[float, AllowInfNan(False)]
