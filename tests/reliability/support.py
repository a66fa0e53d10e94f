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
from app.models import TERMINAL_STATUSES, Case, McPlan, McShard, Run, RunExecution, RunTimeseries, Worker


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


def shard_holders(db: Database) -> dict[tuple[str, int], int]:
    """(run id, shard index) -> pid of the worker holding that shard's lease, for every running shard."""
    with db.read() as s:
        rows = s.execute(select(McShard.run_id, McShard.index, Worker.pid).join(Worker, Worker.id == McShard.worker_id)
                         .where(McShard.status == "running"))
        return {(run_id, index): pid for run_id, index, pid in rows}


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
    retries: int = 0  # claims beyond the first, summed over runs (and over shards: ``shard_retries``)
    sharded_runs: int = 0
    shard_retries: int = 0
    problems: list[str] = field(default_factory=list)


def audit(db: Database, expected_ids: set[str] | None = None) -> Audit:
    """Check the queue's invariants; every violation goes to ``problems`` (empty = all hold).

    "Two results" is measured on the execution log (``run_executions``): one row per claim, and
    the row's outcome is set to ``succeeded`` in the same transaction as the conditional UPDATE
    that publishes the result, or to ``stale`` when that UPDATE matched nothing because the token
    was no longer current.  So the number of ``succeeded`` rows of a run is the number of results
    that were ever published for it, and it must be exactly 1 for a succeeded run and 0 otherwise.

    A sharded Monte Carlo run (one with an ``mc_plans`` row) is published through its shards
    instead: its own claims end ``sharded`` exactly once (the planning claim; earlier ones may be
    ``lost``), and every shard is a small queue item of its own with the same rules (see
    ``_audit_shards``).  Its result is written by the transaction that recorded the last partial.
    """
    a = Audit()
    with db.read() as s:
        runs = list(s.scalars(select(Run)))
        execs = list(s.scalars(select(RunExecution).order_by(RunExecution.id)))
        case_ids = set(s.scalars(select(Case.id)))
        ts_counts = dict(s.execute(select(RunTimeseries.run_id, func.count()).group_by(RunTimeseries.run_id)).all())
        plans = {p.run_id: p for p in s.scalars(select(McPlan))}
        shard_rows: dict[str, list[McShard]] = defaultdict(list)
        for sh in s.scalars(select(McShard).order_by(McShard.run_id, McShard.index)):
            shard_rows[sh.run_id].append(sh)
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
    if len({e.token for e in execs}) != len(execs):
        a.problems.append("a lease token was issued twice")
    for r in runs:
        ex = by_run.get(r.id, [])
        if r.id in plans or any(e.shard is not None or e.outcome == "sharded" for e in ex):
            a.sharded_runs += 1
            _audit_sharded(a, r, ex, plans.get(r.id), shard_rows.get(r.id, []), case_ids)
            continue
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


def _audit_sharded(a: Audit, r: Run, ex: list[RunExecution], plan: McPlan | None, shards: list[McShard],
                   case_ids: set[str]) -> None:
    """The invariants of one sharded run (see ``audit``)."""
    own = [e for e in ex if e.shard is None]
    claims = [e for e in own if e.outcome != "released"]
    a.retries += max(0, len(claims) - 1)
    if r.case_id not in case_ids:
        a.problems.append(f"run {r.id}: its case {r.case_id} does not exist")
    if plan is None:
        a.problems.append(f"run {r.id}: shard executions but no plan")
        return
    if [e.outcome for e in own].count("sharded") != 1:
        a.problems.append(f"run {r.id}: split {[e.outcome for e in own].count('sharded')} times")
    if bad := [e.outcome for e in own if e.outcome not in ("sharded", "lost", "released", "stale", "cancelled")]:
        a.problems.append(f"run {r.id}: sharded run's own claims ended {bad}")
    if r.attempts != len(claims) or [e.attempt for e in claims] != list(range(1, len(claims) + 1)):
        a.problems.append(f"run {r.id}: attempts={r.attempts} but own claims {[e.attempt for e in claims]}")
    if len(shards) != plan.shards or [sh.index for sh in shards] != list(range(plan.shards)):
        a.problems.append(f"run {r.id}: {len(shards)} shard rows for a plan of {plan.shards}")
    if r.status not in TERMINAL_STATUSES:
        a.problems.append(f"run {r.id}: still {r.status}")
        return
    if r.lease_token is not None or r.lease_expires_at is not None:
        a.problems.append(f"run {r.id}: {r.status} but still holds a lease")
    numerical = r.status == "failed" and (r.error or {}).get("code") == "numerical_failure"
    if r.status == "succeeded" and r.result is None:
        a.problems.append(f"run {r.id}: succeeded without a result")
    if r.status != "succeeded" and r.result is not None and not numerical:
        a.problems.append(f"run {r.id}: {r.status} with a result")
    by_shard: dict[int, list[RunExecution]] = defaultdict(list)
    for e in ex:
        if e.shard is not None:
            by_shard[e.shard].append(e)
    for sh in shards:
        sx = by_shard.get(sh.index, [])
        sclaims = [e for e in sx if e.outcome != "released"]
        a.shard_retries += max(0, len(sclaims) - 1)
        published = sum(e.outcome == "succeeded" for e in sx)
        outcomes = sum(e.outcome in ("succeeded", "failed", "cancelled") for e in sx)
        name = f"run {r.id} shard {sh.index}"
        if outcomes > 1:
            a.problems.append(f"{name}: {outcomes} outcomes published by workers")
        if sh.status in ("queued", "running") or sh.lease_token is not None:
            a.problems.append(f"{name}: {sh.status} (lease {sh.lease_token is not None}) under a {r.status} run")
        if (sh.status == "succeeded") != (published == 1) or published > 1:
            a.problems.append(f"{name}: {sh.status} with {published} partial(s) published")
        if (sh.status == "succeeded") != (sh.partial is not None):
            a.problems.append(f"{name}: {sh.status} {'with' if sh.partial is not None else 'without'} a partial")
        if r.status == "succeeded" and sh.status != "succeeded":
            a.problems.append(f"{name}: {sh.status} under a succeeded run")
        if sh.attempts != len(sclaims) or [e.attempt for e in sclaims] != list(range(1, len(sclaims) + 1)):
            a.problems.append(f"{name}: attempts={sh.attempts} but claims {[e.attempt for e in sclaims]}")
        if open_ := [e.attempt for e in sx if e.outcome is None]:
            a.problems.append(f"{name}: execution(s) {open_} never closed")
    if stray := sorted(set(by_shard) - {sh.index for sh in shards}):
        a.problems.append(f"run {r.id}: executions of shards {stray} that do not exist")


def scan_log(path: Path, needles: tuple[str, ...]) -> list[str]:
    """Lines of ``path`` containing any of ``needles`` (case-insensitive)."""
    low = tuple(n.lower() for n in needles)
    return [line for line in path.read_text(errors="replace").splitlines() if any(n in line.lower() for n in low)]


__all__ = ["Audit", "alive", "audit", "children", "holders", "scan_log", "shard_holders", "sigkill"]
