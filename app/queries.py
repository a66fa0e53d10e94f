"""Query models of the list endpoints, neutral between the HTTP edge and the service layer:
routers and pages validate a query with them, the services turn it into a filter (``RunFilter``,
a plain value the repository reads), so no router or page reaches a repository.

The page-size limits live here too: a router's ``Query(le=MAX_PAGE)`` and the service agree.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass
from typing import Annotated, Literal

from pydantic import AfterValidator, BaseModel, BeforeValidator, ConfigDict, Field, StringConstraints

from .params import FiniteFloat
from .schemas import MAX_LABEL_VALUE, MAX_LABELS, Method, RunStatus, StudyStatus

MAX_PAGE = 100
MAX_COMPARE = 20

#: The keys a run list may be sorted by (the repository maps each to its column).
RUN_SORT_KEYS = ("created_at", "max_body_rate_deg_s", "relative_velocity_m_s", "relative_distance_m", "gap_m")
#: The result columns a run list may be filtered on, ``<name>_gt`` / ``<name>_lt``.
RUN_THRESHOLDS = RUN_SORT_KEYS[1:]


#: One ``label`` filter, ``key:value`` (the key as ``schemas.LABEL_KEY_PATTERN``, the value as stored).
LABEL_FILTER = r"^[a-z][a-z0-9_.-]{0,62}:.{0,MAX}$".replace("MAX", str(MAX_LABEL_VALUE))
LabelFilter = Annotated[str, StringConstraints(pattern=LABEL_FILTER)]
LABEL_FILTER_DOC = "only items with this label, key:value (repeat for several: every one must match)"


def label_pairs(filters: list[str] | None) -> tuple[tuple[str, str], ...]:
    """``["mission:x", ...]`` -> ``(("mission", "x"), ...)``: the key ends at the first colon (keys
    have none), so a value may hold colons."""
    return tuple((k, v) for k, _, v in (f.partition(":") for f in filters or ()))


@dataclass(frozen=True)
class RunFilter:
    case_id: str | None = None
    status: str | None = None
    method: str | None = None
    created_after: dt.datetime | None = None
    created_before: dt.datetime | None = None
    #: (column name, ">" or "<", value) thresholds on the denormalised result columns.
    thresholds: tuple[tuple[str, str, float], ...] = ()
    #: Only runs of this owner (a non-admin key); None: every owner's.
    only_owner: str | None = None
    #: (key, value) labels every listed run must carry.
    labels: tuple[tuple[str, str], ...] = ()


def _iso_instant(value: object) -> object:
    """Only ISO 8601 text is an instant here (pydantic would also read ``0.5`` as a Unix time)."""
    if isinstance(value, (int, float)) or (isinstance(value, str) and _is_number(value)):
        raise ValueError("expected an ISO 8601 date-time, e.g. 2026-12-14T10:00:00Z")
    return value


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _utc(value: dt.datetime) -> dt.datetime:
    """An instant without an offset is read as UTC, the service's only time zone."""
    return value.replace(tzinfo=dt.UTC) if value.tzinfo is None else value


Instant = Annotated[dt.datetime, BeforeValidator(_iso_instant), AfterValidator(_utc)]


class RunListQuery(BaseModel):
    """Filters, order and page of ``GET /v1/runs``."""

    model_config = ConfigDict(extra="forbid")

    case_id: str | None = None
    status: RunStatus | None = None
    method: Method | None = None
    created_after: Instant | None = Field(
        None, description="only runs created after this instant (ISO 8601; UTC if no offset)")
    created_before: Instant | None = Field(
        None, description="only runs created before this instant (ISO 8601; UTC if no offset)")
    max_body_rate_deg_s_gt: FiniteFloat | None = Field(None, description="larger final body rate above this, deg/s")
    max_body_rate_deg_s_lt: FiniteFloat | None = Field(None, description="larger final body rate below this, deg/s")
    relative_velocity_m_s_gt: FiniteFloat | None = Field(None, description="final relative velocity above this, m/s")
    relative_velocity_m_s_lt: FiniteFloat | None = Field(None, description="final relative velocity below this, m/s")
    relative_distance_m_gt: FiniteFloat | None = Field(None, description="final relative distance above this, m")
    relative_distance_m_lt: FiniteFloat | None = Field(None, description="final relative distance below this, m")
    gap_m_gt: FiniteFloat | None = Field(None, description="gap at spring release above this, m")
    gap_m_lt: FiniteFloat | None = Field(None, description="gap at spring release below this, m")
    label: list[LabelFilter] = Field(default_factory=list, max_length=MAX_LABELS, description=LABEL_FILTER_DOC)
    sort: str = Field("-created_at", description=(
        "created_at, max_body_rate_deg_s, relative_velocity_m_s, relative_distance_m or gap_m; prefix - "
        "for descending.  Sorting by a result column lists only runs that have that value"))
    limit: int = Field(50, ge=1, le=MAX_PAGE, description="page size")
    cursor: str | None = Field(None, description="next_cursor of the previous page (same filters and sort)")

    def to_filter(self) -> RunFilter:
        thresholds = []
        for col in RUN_THRESHOLDS:
            for suffix, op in (("_gt", ">"), ("_lt", "<")):
                v = getattr(self, col + suffix)
                if v is not None:
                    thresholds.append((col, op, v))
        return RunFilter(case_id=self.case_id, status=self.status, method=self.method,
                         created_after=self.created_after, created_before=self.created_before,
                         thresholds=tuple(thresholds), labels=label_pairs(self.label))


class StudyListQuery(BaseModel):
    """Filters, order and page of ``GET /v1/studies``."""

    model_config = ConfigDict(extra="forbid")

    case_id: str | None = Field(None, description="only studies of this case")
    status: StudyStatus | None = Field(None, description="only studies with this stored status (queued covers "
                                       "studies none of whose points has ended yet)")
    label: list[LabelFilter] = Field(default_factory=list, max_length=MAX_LABELS, description=LABEL_FILTER_DOC)
    sort: Literal["created_at", "-created_at"] = Field("-created_at", description="created_at or -created_at")
    limit: int = Field(50, ge=1, le=MAX_PAGE, description="page size")
    cursor: str | None = Field(None, description="next_cursor of the previous page (same filters and sort)")
