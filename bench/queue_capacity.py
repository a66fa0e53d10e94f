"""The job queue's capacity on PostgreSQL: claim + heartbeat + publish cycles/s on trivial jobs.

Loopback PostgreSQL only, bounded in time.  It creates a throwaway database (``--database``,
default ``sep_queue_capacity``; dropped at the end unless ``--keep``), migrates it, and for each
``--connections`` level queues ``--jobs`` nominal runs of the paper's case, then starts
``--processes`` worker processes with ``connections / processes`` threads each, every thread on
its own pooled connection, doing what ``app.queue.execution`` does for a job, minus the work:

    RunQueue.claim      (a read: anything queued?  then the claim's write transaction)
    RunQueue.heartbeat  (one lease renewal: a write transaction)
    RunQueue.succeed    (the publication, with a real nominal result computed once: a write)

so a cycle is 3 write transactions + 1 read.  It reports cycles/s and transactions/s, each
call's p50/p99 latency, and the CPU the PostgreSQL backends, the worker processes and the rest of
the machine took (from /proc), with load averages before and after; a shard cycle of a sharded
Monte Carlo run has the same transactions (its publication also locks the run's row and stores
the shard's partial), see docs/performance.md for what it means for worker hosts.

    python bench/queue_capacity.py                          # 32 and 64 connections, 20 s each
    python bench/queue_capacity.py --connections 16 32 64 --duration 30 --processes 4
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import multiprocessing as mp
import os
import sys
import threading
import time
import uuid
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

LOOPBACK = ("127.0.0.1", "localhost", "::1")


def percentile(values: list[float], q: float) -> float:
    if not values:
        return float("nan")
    s = sorted(values)
    return s[max(0, min(len(s) - 1, int(-(-q * len(s) // 100)) - 1))]


def cpu_seconds(pid: int) -> float:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (FileNotFoundError, ProcessLookupError):
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def machine_busy_s() -> float:
    f = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    return (sum(f[:8]) - f[3] - f[4]) / os.sysconf("SC_CLK_TCK")


def admin(url: str, sql: str) -> None:
    import psycopg
    from sqlalchemy.engine import make_url

    u = make_url(url).set(drivername="postgresql", database="postgres")
    with psycopg.connect(u.render_as_string(hide_password=False), autocommit=True) as conn:
        conn.execute(sql)


def nominal_result() -> tuple[dict, dict, dict]:
    """The paper's case, a nominal analysis of it and that analysis's real result (computed once:
    every publication stores this payload, as a nominal run's would be)."""
    from sepengine.analysis import AnalysisSpec, run_analysis
    from sepengine.examples import jeyakumar2006

    case = jeyakumar2006()
    case = case.model_copy(update={"integration": case.integration.model_copy(update={"step": 0.1})})
    spec = AnalysisSpec.model_validate({"method": "nominal", "history": False})
    result = run_analysis(case, spec)
    return case.model_dump(mode="json"), spec.model_dump(mode="json"), result


def shard_cost(shard_samples: int) -> dict:
    """One default-size shard of the paper's case, computed here as a worker would (``run_blocks``
    over the shard's blocks, after a warm-up call): its wall time, the CPU time of this process
    (all threads, i.e. core-seconds) and the size of the partial the publication stores."""
    from app.settings import Settings
    from app.shard_service import shard_blocks
    from sepengine import statistics
    from sepengine.case import AnalysisSpec
    from sepengine.examples import jeyakumar2006

    blocks = shard_blocks(Settings(shard_samples=shard_samples))
    case = jeyakumar2006()
    spec = AnalysisSpec.model_validate({"method": "montecarlo", "samples": 2 * shard_samples, "seed": 1})
    plan = statistics.prepare_montecarlo(case, spec).plan
    statistics.run_blocks(plan, 0, 1)  # compiled code loaded (or compiled) before the clock starts
    w0, c0 = time.perf_counter(), time.process_time()
    part = statistics.run_blocks(plan, 0, blocks)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    samples = blocks * plan.block_size
    return {"samples": samples, "blocks": blocks, "wall_s": wall, "cpu_s": cpu, "cases_per_cpu_s": samples / cpu,
            "partial_json_bytes": len(json.dumps(statistics.partial_to_json(part))),
            "loadavg": os.getloadavg(), "threads": os.environ.get("NUMBA_NUM_THREADS", "default")}


def queue_jobs(url: str, n: int, case: dict, analysis: dict) -> None:
    from sqlalchemy import insert

    from app.db import Database
    from app.ids import canonical_json, new_id, sha256, utcnow
    from app.models import Case, Run

    db = Database.connect(url)
    try:
        with db.write() as s:
            case_id = new_id()
            s.execute(insert(Case).values(id=case_id, name="capacity", parent_id=None, body=case,
                                          content_hash=sha256(canonical_json(case)), created_at=utcnow()))
            now = utcnow()
            # Distinct submission times, as real submits have: the claim orders by (created_at, id)
            # and its index gives created_at, so one shared timestamp would make every claim sort
            # the whole queue (measured: 16.9 ms of PostgreSQL CPU per cycle at 30,000 queued).
            rows = [dict(id=new_id(), case_id=case_id, method="nominal", analysis=analysis, status="queued",
                         progress=0.0, cancel_requested=False, attempts=0,
                         created_at=now + dt.timedelta(microseconds=i), idempotency_scope="") for i in range(n)]
            for i in range(0, n, 5000):
                s.execute(insert(Run), rows[i:i + 5000])
    finally:
        db.dispose()


def worker_process(url: str, threads: int, duration: float, result: dict, ready: Any, out: mp.Queue) -> None:
    """``threads`` queue workers in this process for ``duration`` s from the moment every process
    has opened its connections (``ready``, a barrier); puts their latencies."""
    from app.db import Database, PoolOptions
    from app.run_queue import RunQueue
    from app.settings import Settings

    settings = Settings(database_url=url)
    db = Database.connect(url, pool=PoolOptions(size=threads + 1, overflow=4))
    queue = RunQueue(db, settings)
    lat: dict[str, list[float]] = {"claim": [], "heartbeat": [], "publish": []}
    lock = threading.Lock()
    cycles = [0]
    empty = [0]

    def loop(worker_id: str) -> None:
        mine: dict[str, list[float]] = {k: [] for k in lat}
        done = idle = 0
        while time.time() < deadline:
            t0 = time.perf_counter()
            claim = queue.claim(worker_id)
            t1 = time.perf_counter()
            if claim is None:
                idle += 1
                time.sleep(0.05)
                continue
            queue.heartbeat(claim, None)
            t2 = time.perf_counter()
            if not queue.succeed(claim, result):
                raise RuntimeError(f"lost the lease of {claim.run_id}")
            t3 = time.perf_counter()
            mine["claim"].append((t1 - t0) * 1e3)
            mine["heartbeat"].append((t2 - t1) * 1e3)
            mine["publish"].append((t3 - t2) * 1e3)
            done += 1
        with lock:
            for k, v in mine.items():
                lat[k].extend(v)
            cycles[0] += done
            empty[0] += idle

    held = [db.engine.connect() for _ in range(threads)]  # every thread's connection, opened now
    for c in held:
        c.close()
    ready.wait()
    deadline = time.time() + duration
    pool = [threading.Thread(target=loop, args=(f"cap-{os.getpid()}-{i}",)) for i in range(threads)]
    for t in pool:
        t.start()
    for t in pool:
        t.join()
    db.dispose()
    out.put({"lat": lat, "cycles": cycles[0], "empty_claims": empty[0]})


def backend_pids(url: str, database: str) -> list[int]:
    import psycopg
    from sqlalchemy.engine import make_url

    u = make_url(url).set(drivername="postgresql")
    with psycopg.connect(u.render_as_string(hide_password=False), autocommit=True) as conn:
        rows = conn.execute("SELECT pid FROM pg_stat_activity WHERE datname = %s AND pid <> pg_backend_pid()",
                            (database,)).fetchall()
    return [int(r[0]) for r in rows]


def one_level(url: str, database: str, connections: int, processes: int, duration: float, jobs: int,
              case: dict, analysis: dict, result: dict) -> dict:
    queue_jobs(url, jobs, case, analysis)
    per = [connections // processes + (1 if i < connections % processes else 0) for i in range(processes)]
    ctx = mp.get_context("spawn")
    out: mp.Queue = ctx.Queue()
    procs = [n for n in per if n]
    ready = ctx.Barrier(len(procs) + 1)
    workers = [ctx.Process(target=worker_process, args=(url, n, duration, result, ready, out)) for n in procs]
    for p in workers:
        p.start()
    ready.wait(timeout=300)  # every process has imported the app and opened its connections
    t0 = time.time()
    load0 = os.getloadavg()
    pg = backend_pids(url, database)
    pg0 = {p: cpu_seconds(p) for p in pg}
    wk0 = {p.pid: cpu_seconds(p.pid) for p in workers if p.pid}
    busy0 = machine_busy_s()
    time.sleep(max(0.0, t0 + duration - time.time() - 0.5))
    pg_cpu = sum(cpu_seconds(p) - c for p, c in pg0.items())
    wk_cpu = sum(cpu_seconds(p) - c for p, c in wk0.items())
    busy, window = machine_busy_s() - busy0, time.time() - t0
    parts = [out.get(timeout=duration + 120) for _ in workers]
    for p in workers:
        p.join()
    lat: dict[str, list[float]] = {"claim": [], "heartbeat": [], "publish": []}
    for part in parts:
        for k, v in part["lat"].items():
            lat[k].extend(v)
    cycles = sum(part["cycles"] for part in parts)
    return {
        "connections": connections, "processes": len(workers), "backends_seen": len(pg), "duration_s": duration, "cycles": cycles,
        "cycles_per_s": cycles / duration, "write_transactions_per_s": 3 * cycles / duration,
        "transactions_per_s": 4 * cycles / duration,
        "empty_claims": sum(part["empty_claims"] for part in parts), "jobs_queued": jobs,
        "latency_ms": {k: {"p50": percentile(v, 50), "p99": percentile(v, 99)} for k, v in lat.items()},
        "cpu_cores": {"postgresql_backends": pg_cpu / window, "workers": wk_cpu / window,
                      "others": max(0.0, busy - pg_cpu - wk_cpu) / window},
        "pg_cpu_ms_per_cycle": 1e3 * pg_cpu / max(1.0, cycles * window / duration),
        "worker_cpu_ms_per_cycle": 1e3 * wk_cpu / max(1.0, cycles * window / duration),
        "loadavg_before": load0, "loadavg_after": os.getloadavg(),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--server", default="postgresql+psycopg://postgres@127.0.0.1:5432",
                   help="SQLAlchemy URL of a loopback PostgreSQL server, without a database")
    p.add_argument("--database", default="sep_queue_capacity", help="the throwaway database (created, dropped)")
    p.add_argument("--connections", type=int, nargs="+", default=[32, 64])
    p.add_argument("--processes", type=int, default=4, help="worker processes sharing the connections")
    p.add_argument("--duration", type=float, default=20.0, help="seconds of load per level (at most 300)")
    p.add_argument("--jobs", type=int, default=30_000, help="runs queued before each level")
    p.add_argument("--keep", action="store_true", help="do not drop the database at the end")
    p.add_argument("--shard", action="store_true",
                   help="also compute one shard of SEP_SHARD_SAMPLES (default 65,536) samples: its CPU cost")
    p.add_argument("--shard-samples", type=int, default=65_536)
    p.add_argument("--json", type=Path)
    args = p.parse_args(argv)
    from sqlalchemy.engine import make_url

    if make_url(args.server).host not in LOOPBACK:
        p.error("loopback PostgreSQL only (this benchmark creates and drops a database)")
    if not (0 < args.duration <= 300 and all(0 < c <= 200 for c in args.connections)):
        p.error("--duration in (0, 300] s, --connections in (0, 200]")
    url = make_url(args.server).set(database=args.database).render_as_string(hide_password=False)
    from app.db import upgrade_to_head

    admin(url, f'DROP DATABASE IF EXISTS "{args.database}" WITH (FORCE)')
    admin(url, f'CREATE DATABASE "{args.database}"')
    levels = []
    try:
        upgrade_to_head(url)
        case, analysis, result = nominal_result()
        print(f"queue capacity on {make_url(url).render_as_string(hide_password=True)}; result payload "
              f"{len(json.dumps(result))} bytes of JSON; run {uuid.uuid4().hex[:6]}")
        for n in args.connections:
            r = one_level(url, args.database, n, min(args.processes, n), args.duration, args.jobs,
                          case, analysis, result)
            levels.append(r)
            lat, cpu = r["latency_ms"], r["cpu_cores"]
            print(f"{n:3d} connections ({r['processes']} processes): {r['cycles_per_s']:.0f} cycles/s = "
                  f"{r['write_transactions_per_s']:.0f} write + {r['cycles_per_s']:.0f} read transactions/s; "
                  f"claim p50/p99 {lat['claim']['p50']:.1f}/{lat['claim']['p99']:.1f} ms, heartbeat "
                  f"{lat['heartbeat']['p50']:.1f}/{lat['heartbeat']['p99']:.1f}, publish "
                  f"{lat['publish']['p50']:.1f}/{lat['publish']['p99']:.1f}; empty claims {r['empty_claims']}")
            print(f"     CPU, cores: PostgreSQL backends {cpu['postgresql_backends']:.2f}, workers "
                  f"{cpu['workers']:.2f}, others {cpu['others']:.2f}; PostgreSQL {r['pg_cpu_ms_per_cycle']:.2f} ms "
                  f"and workers {r['worker_cpu_ms_per_cycle']:.2f} ms of CPU per cycle; load average "
                  f"{r['loadavg_before'][0]:.1f} -> {r['loadavg_after'][0]:.1f}")
    finally:
        if not args.keep:
            admin(url, f'DROP DATABASE IF EXISTS "{args.database}" WITH (FORCE)')
    shard = None
    if args.shard:
        shard = shard_cost(args.shard_samples)
        print(f"one shard of {shard['samples']} samples ({shard['blocks']} blocks, paper case): {shard['wall_s']:.2f} s "
              f"wall, {shard['cpu_s']:.2f} s CPU ({shard['cases_per_cpu_s']:.0f} cases per CPU-s), partial "
              f"{shard['partial_json_bytes']} bytes of JSON; load average {shard['loadavg'][0]:.1f}")
    if args.json:
        args.json.write_text(json.dumps({"levels": levels, "shard": shard}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
