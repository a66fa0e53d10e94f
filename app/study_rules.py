"""The rules of a study's status, as pure functions (no database): shared, because the statement
that ends a study's last point (``app.study_repository.point_ended``, called from every
run-ending statement of the repositories) applies them in its own transaction, and the
repositories may not import the queue core (``app.queue.rules``) above them.

A study is ``queued`` until a point starts, ``running`` while a point is left, and then:
``cancelled`` if its cancel was requested, ``succeeded`` if every point succeeded, ``failed`` if
none did, ``partial`` otherwise (some points failed or were cancelled one by one).
"""

from __future__ import annotations

from collections.abc import Mapping

#: Point (run) statuses that end a point.
POINT_TERMINAL = ("succeeded", "failed", "cancelled")


def finished_points(counts: Mapping[str, int]) -> int:
    """Points whose run has ended, from the study's per-status counts of its runs."""
    return sum(int(counts.get(s, 0)) for s in POINT_TERMINAL)


def study_outcome(counts: Mapping[str, int], points: int, *, cancel_requested: bool) -> str | None:
    """The study's terminal status once every one of its ``points`` runs has ended, else None."""
    if finished_points(counts) < points:
        return None
    if cancel_requested:
        return "cancelled"
    ok = int(counts.get("succeeded", 0))
    if ok == points:
        return "succeeded"
    if ok == 0:
        return "cancelled" if int(counts.get("cancelled", 0)) == points else "failed"
    return "partial"


def live_status(stored: str, counts: Mapping[str, int]) -> str:
    """The status to show: a terminal stored status as it is; otherwise ``running`` as soon as a
    point has been claimed or has ended (the claim, the queue's hot path, does not write the
    study), else ``queued``."""
    if stored not in ("queued", "running"):
        return stored
    started = finished_points(counts) + int(counts.get("running", 0))
    return "running" if started else "queued"
