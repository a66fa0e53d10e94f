"""Helpers shared by the crash tests: finding worker processes through /proc, killing them, and
the invariants every run and every execution must satisfy after any sequence of crashes."""

from __future__ import annotations

import os
import signal
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path

from service.procs import alive
from sqlalchemy import func, select

from app.db import Database
from app.models import TERMINAL_STATUSES, Case, Run, RunExecution, RunTimeseries, Worker


def children(pid: int, needle: str = "app.worker") -> list[int]:
    """Live child processes of ``pid`` whose command line contains ``needle`` (read from /proc,
    so no psutil).  The supervisor's workers are its direct children."""
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except (FileNotFoundError, ProcessLookupError, PermissionError):
            continue
        fields = stat.rsplit(")", 1)[1].split()
        state, ppid = fields[0], int(fields[1])
        if ppid == pid and state != "Z" and needle in cmdline:
            out.append(int(entry.name))
    return sorted(out)


def holders(db: Database) -> dict[str, int]:
    """run id -> pid of the worker process holding its lease, for every running run."""
    with db.read() as s:
        rows = s.execute(select(Run.id, Worker.pid).join(Worker, Worker.id == Run.worker_id)
                         .where(Run.status == "running"))
        return {run_id: pid for run_id, pid in rows}


def sigkill(pid: int) -> bool:
    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        return False
    return True


@dataclass
class Audit:
    """What the database says after the fact (see ``audit``)."""

    runs: int = 0
    statuses: Counter[str] = field(default_factory=Counter)
    executions: int = 0
    outcomes: Counter[str] = field(default_factory=Counter)
    retries: int = 0  # claims beyond the first, summed over runs
    problems: list[str] = field(default_factory=list)


def audit(db: Database, expected_ids: set[str] | None = None) -> Audit:
    """Check the queue's invariants; every violation goes to ``problems`` (empty = all hold).

    "Two results" is measured on the execution log (``run_executions``): one row per claim, and
    the row's outcome is set to ``succeeded`` in the same transaction as the conditional UPDATE
    that publishes the result, or to ``stale`` when that UPDATE matched nothing because the token
    was no longer current.  So the number of ``succeeded`` rows of a run is the number of results
    that were ever published for it, and it must be exactly 1 for a succeeded run and 0 otherwise.
    """
    a = Audit()
    with db.read() as s:
        runs = list(s.scalars(select(Run)))
        execs = list(s.scalars(select(RunExecution).order_by(RunExecution.id)))
        case_ids = set(s.scalars(select(Case.id)))
        ts_counts = dict(s.execute(select(RunTimeseries.run_id, func.count()).group_by(RunTimeseries.run_id)).all())
    a.runs, a.executions = len(runs), len(execs)
    a.statuses = Counter(r.status for r in runs)
    a.outcomes = Counter(e.outcome for e in execs)
    by_run: dict[str, list[RunExecution]] = defaultdict(list)
    for e in execs:
        by_run[e.run_id].append(e)
    ids = {r.id for r in runs}
    if expected_ids is not None:
        if missing := expected_ids - ids:
            a.problems.append(f"{len(missing)} accepted run(s) missing, e.g. {sorted(missing)[:3]}")
        if extra := ids - expected_ids:
            a.problems.append(f"{len(extra)} run(s) nobody submitted, e.g. {sorted(extra)[:3]}")
    # Sharded Monte Carlo (runs of more than SEP_SHARD_SAMPLES samples) publishes through shard
    # executions, which these invariants do not describe; the crash tests keep every run below
    # that size, and this check makes the audit fail loudly rather than pass vacuously if a run
    # is ever split.
    if sharded := [e for e in execs if getattr(e, "shard", None) is not None or e.outcome == "sharded"]:
        a.problems.append(f"{len(sharded)} shard execution(s): the audit covers unsharded runs only")
    if len({e.token for e in execs}) != len(execs):
        a.problems.append("a lease token was issued twice")
    for r in runs:
        ex = by_run.get(r.id, [])
        published = sum(e.outcome == "succeeded" for e in ex)
        # Any outcome a worker publishes (a result, a failure, a cancellation) goes through the
        # same token-conditional UPDATE, so a run can have at most one such execution.
        outcomes = sum(e.outcome in ("succeeded", "failed", "cancelled") for e in ex)
        if outcomes > 1:
            a.problems.append(f"run {r.id}: {outcomes} outcomes published by workers")
        claims = [e for e in ex if e.outcome != "released"]
        a.retries += max(0, len(claims) - 1)
        if r.case_id not in case_ids:
            a.problems.append(f"run {r.id}: its case {r.case_id} does not exist")
        if r.status not in TERMINAL_STATUSES:
            a.problems.append(f"run {r.id}: still {r.status}")
            continue
        if r.lease_token is not None or r.lease_expires_at is not None:
            a.problems.append(f"run {r.id}: {r.status} but still holds a lease")
        if r.status == "succeeded":
            if published != 1:
                a.problems.append(f"run {r.id}: {published} results published")
            if r.result is None:
                a.problems.append(f"run {r.id}: succeeded without a result")
        elif published:
            a.problems.append(f"run {r.id}: {r.status} but {published} result(s) published")
        # A numerical failure (diverged, no release...) keeps its result to explain itself.
        numerical = r.status == "failed" and (r.error or {}).get("code") == "numerical_failure"
        if r.status != "succeeded" and r.result is not None and not numerical:
            a.problems.append(f"run {r.id}: {r.status} with a result")
        if ts_counts.get(r.id, 0) > 1:
            a.problems.append(f"run {r.id}: {ts_counts[r.id]} time histories")
        if r.attempts != len(claims):
            a.problems.append(f"run {r.id}: attempts={r.attempts} but {len(claims)} claims logged")
        if open_ := [e.attempt for e in ex if e.outcome is None]:
            a.problems.append(f"run {r.id}: terminal but execution(s) {open_} never closed")
        if [e.attempt for e in claims] != list(range(1, len(claims) + 1)):
            a.problems.append(f"run {r.id}: attempt numbers {[e.attempt for e in claims]}")
    return a


def scan_log(path: Path, needles: tuple[str, ...]) -> list[str]:
    """Lines of ``path`` containing any of ``needles`` (case-insensitive)."""
    low = tuple(n.lower() for n in needles)
    return [line for line in path.read_text(errors="replace").splitlines() if any(n in line.lower() for n in low)]


__all__ = ["Audit", "alive", "audit", "children", "holders", "scan_log", "sigkill"]
