"""Bounded HTTP load test of the service: N concurrent clients submit and poll runs for D seconds.

Starts ``python -m app.serve`` itself on 127.0.0.1 (a free port), on a fresh SQLite file in a
temporary directory unless ``--database-url`` is given (PostgreSQL: pass the URL of an empty
database; it is migrated at start).  Each client, independently, loops until the deadline:

    POST /v1/runs (a cheap nominal run, a fresh Idempotency-Key) -> 202
    GET  /v1/runs/{id} every --poll-interval s until the run is final (or the deadline)

and every request's latency and outcome is recorded.  Requests still in flight at the deadline are
awaited (bounded by the request timeout) and counted.  The report gives throughput, p50/p90/p99/max
latency of submits and polls, the submit-to-final turnaround, and errors (non-2xx answers,
transport errors, timeouts), plus any "database is locked" lines in the server's log.

    python bench/load.py                      # 50 clients, 60 s, SQLite, 1 worker, polls every 0.5 s
    python bench/load.py --clients 100 --duration 30 --workers 2 --api-processes 1
    python bench/load.py --database-url postgresql+psycopg://postgres@127.0.0.1:5432/sep_load

On PostgreSQL it also samples, every 50 ms, what the benchmark database's backends are doing
(``pg_stat_activity`` state and wait event, ``pg_locks`` not granted) and reports commits, WAL
flushes and new connections per second over the run (``PgSampler``).

``--check`` exits 1 unless there were no errors and p99 submit latency < ``--p99-submit-ms``
(default 100).  The load generator shares the machine with the server: on a 2-core machine its
own CPU use is part of what is measured.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

FINAL = ("succeeded", "failed", "cancelled")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def percentile(values: list[float], q: float) -> float:
    """Nearest-rank percentile (q in [0, 100]); nan for no values."""
    if not values:
        return float("nan")
    s = sorted(values)
    k = max(0, min(len(s) - 1, int(-(-q * len(s) // 100)) - 1))
    return s[k]


@dataclass
class Stats:
    submit_ms: list[float] = field(default_factory=list)
    poll_ms: list[float] = field(default_factory=list)
    turnaround_s: list[float] = field(default_factory=list)
    loop_lag_ms: list[float] = field(default_factory=list)
    errors: Counter[str] = field(default_factory=Counter)
    error_samples: list[str] = field(default_factory=list)
    submitted: int = 0
    finished: Counter[str] = field(default_factory=Counter)

    def error(self, kind: str, detail: str) -> None:
        self.errors[kind] += 1
        if len(self.error_samples) < 10:
            self.error_samples.append(f"{kind}: {detail[:200]}")


def run_body() -> dict:
    from sepengine.examples import jeyakumar2006

    case = jeyakumar2006().model_dump(mode="json")
    case["integration"]["step"] = 0.1
    return {"case": case, "analysis": {"method": "nominal", "history": False}}


async def one_client(c: httpx.AsyncClient, body: dict, deadline: float, poll_interval: float,
                     stats: Stats) -> None:
    async with c:
        while time.monotonic() < deadline:
            key = str(uuid.uuid4())
            t0 = time.monotonic()
            try:
                r = await c.post("/v1/runs", json=body, headers={"Idempotency-Key": key})
            except httpx.TimeoutException as e:
                stats.error("submit timeout", repr(e))
                continue
            except httpx.HTTPError as e:
                stats.error("submit transport", repr(e))
                await asyncio.sleep(poll_interval)
                continue
            stats.submit_ms.append((time.monotonic() - t0) * 1000.0)
            if r.status_code != 202:
                stats.error(f"submit HTTP {r.status_code}", r.text)
                continue
            stats.submitted += 1
            run_id = r.json()["id"]
            while time.monotonic() < deadline:
                await asyncio.sleep(poll_interval)
                t1 = time.monotonic()
                try:
                    g = await c.get(f"/v1/runs/{run_id}")
                except httpx.TimeoutException as e:
                    stats.error("poll timeout", repr(e))
                    continue
                except httpx.HTTPError as e:
                    stats.error("poll transport", repr(e))
                    continue
                stats.poll_ms.append((time.monotonic() - t1) * 1000.0)
                if g.status_code != 200:
                    stats.error(f"poll HTTP {g.status_code}", g.text)
                    continue
                status = g.json()["status"]
                if status in FINAL:
                    stats.finished[status] += 1
                    stats.turnaround_s.append(time.monotonic() - t0)
                    break


async def event_loop_lag(deadline: float, lag_ms: list[float], period_s: float = 0.01) -> None:
    """How late this generator's own event loop wakes up from a ``period_s`` sleep: a client's
    latency includes the time its answer waits for the loop, so this is the part of every figure
    that is the generator's, not the service's."""
    while time.monotonic() < deadline:
        t = time.monotonic()
        await asyncio.sleep(period_s)
        lag_ms.append((time.monotonic() - t - period_s) * 1000.0)


async def load(base_url: str, clients: int, duration: float, poll_interval: float, timeout: float) -> tuple[Stats, float]:
    stats = Stats()
    body = run_body()
    # The clients are made before the clock starts: each httpx client builds an SSL context
    # (~10-20 ms of CPU, even for http://), and making 50 of them inside the measured window blocked
    # this event loop for up to 0.8 s, which every submit of the first second then counted as the
    # service's latency (all of the 40 slowest submits of a 40 s run were in its first second).
    pool = [httpx.AsyncClient(base_url=base_url, timeout=timeout) for _ in range(clients)]
    t0 = time.monotonic()
    deadline = t0 + duration
    # Clients start spread over one poll interval, so the first second is not one burst of N POSTs.
    async def staggered(i: int) -> None:
        await asyncio.sleep(poll_interval * i / clients)
        await one_client(pool[i], body, deadline, poll_interval, stats)

    await asyncio.gather(event_loop_lag(deadline, stats.loop_lag_ms), *(staggered(i) for i in range(clients)))
    return stats, time.monotonic() - t0


def start_server(db_url: str, workers: int, api_processes: int | None, log: Path,
                 ready_timeout: float, extra_env: dict[str, str] | None = None) -> tuple[subprocess.Popen[bytes], str]:
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("SEP_")}
    env.update(SEP_DATABASE_URL=db_url, SEP_HOST="127.0.0.1", SEP_PORT=str(port), SEP_WORKERS=str(workers),
               SEP_READY_REQUIRES_WORKER="true" if workers else "false", SEP_POLL_INTERVAL_S="0.1")
    if api_processes is not None:
        env["SEP_API_PROCESSES"] = str(api_processes)
    env.update(extra_env or {})
    with log.open("wb") as out:
        proc = subprocess.Popen([sys.executable, "-m", "app.serve"], cwd=REPO, env=env, stdout=out,
                                stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + ready_timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise SystemExit(f"server exited with {proc.returncode}; log: {log}")
        try:
            if httpx.get(base + "/readyz", timeout=2).status_code == 200:
                return proc, base
        except httpx.HTTPError:
            pass
        time.sleep(0.3)
    stop_server(proc)
    raise SystemExit(f"server not ready after {ready_timeout:.0f} s; log: {log}")


def cpu_reference_s(repeats: int = 3) -> float:
    """Best-of-``repeats`` time of a fixed pure-Python loop, s: the speed of this machine's CPU at
    the moment.  This machine is shared, and the same loop took from 0.69 to 1.07 s (x1.5) within
    one hour here, with the load figures following it; the report gives it before and after the
    load, so that a run on a slow machine can be told from a slow service."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        total = 0
        for i in range(2_000_000):
            total += i
        best = min(best, time.perf_counter() - t0)
    return best


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of ``pid`` so far (from /proc), s; 0 if it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except FileNotFoundError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def child_pids(pid: int) -> dict[str, list[int]]:
    """The server's children by kind: API processes (``app.serve --api-fd``) and workers."""
    out: dict[str, list[int]] = {"api": [], "workers": []}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    cmdline = (entry / "cmdline").read_bytes()
                    out["api" if b"--api-fd" in cmdline else "workers"].append(int(entry.name))
            except (FileNotFoundError, IndexError, ValueError):
                pass
    return out


def machine_cpu() -> tuple[float, float]:
    """(busy, idle) CPU seconds of the whole machine since boot, from /proc/stat."""
    fields = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    idle = fields[3] + fields[4]  # idle + iowait
    return (sum(fields[:8]) - idle) / os.sysconf("SC_CLK_TCK"), idle / os.sysconf("SC_CLK_TCK")


def stop_server(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def summarise(stats: Stats, wall: float, args: argparse.Namespace, db_url: str, locked: int) -> dict:
    requests = len(stats.submit_ms) + len(stats.poll_ms)

    def dist(v: list[float]) -> dict:
        return {"n": len(v), "p50": percentile(v, 50), "p90": percentile(v, 90), "p99": percentile(v, 99),
                "max": max(v) if v else float("nan")}

    return {
        "database": db_url.split("://")[0], "clients": args.clients, "duration_s": args.duration,
        "workers": args.workers, "api_processes": args.api_processes, "settings": args.set, "poll_interval_s": args.poll_interval, "wall_s": wall,
        "requests": requests, "requests_per_s": requests / wall,
        "submits_accepted": stats.submitted, "submits_per_s": stats.submitted / wall,
        "runs_finished": dict(stats.finished), "submit_ms": dist(stats.submit_ms), "poll_ms": dist(stats.poll_ms),
        "turnaround_s": dist(stats.turnaround_s), "generator_loop_lag_ms": dist(stats.loop_lag_ms),
        "errors": dict(stats.errors),
        "error_samples": stats.error_samples, "log_database_is_locked": locked,
        "cpus": os.cpu_count(), "loadavg_at_end": os.getloadavg(),
    }


class PgSampler:
    """What PostgreSQL's backends of the benchmark database are doing, sampled every ``period_s``
    from ``pg_stat_activity`` on a connection of its own (state and wait event of each backend,
    and how many lock requests wait in ``pg_locks``), plus the database's commits and the WAL's
    flushes over the run (``pg_stat_database``, ``pg_stat_wal``): the evidence for where a
    PostgreSQL submit waits."""

    def __init__(self, url: str, period_s: float = 0.05) -> None:
        import psycopg  # only for a PostgreSQL run
        from sqlalchemy.engine import make_url

        u = make_url(url).set(drivername="postgresql")
        self.conn = psycopg.connect(u.render_as_string(hide_password=False), autocommit=True)
        self.period_s = period_s
        self.samples = 0
        self.states: Counter[str] = Counter()
        self.lock_waits: list[int] = []
        self.busy: list[int] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _counters(self) -> dict[str, float]:
        row = self.conn.execute(
            "SELECT xact_commit, xact_rollback, tup_inserted, tup_updated, sessions, "
            "(SELECT wal_records FROM pg_stat_wal), (SELECT wal_sync FROM pg_stat_wal), "
            "(SELECT wal_write FROM pg_stat_wal) "
            "FROM pg_stat_database WHERE datname = current_database()").fetchone()
        assert row is not None
        return dict(zip(("commits", "rollbacks", "inserted", "updated", "sessions", "wal_records", "wal_syncs",
                         "wal_writes"), map(float, row), strict=True))

    def start(self) -> None:
        self.conn.execute("SELECT pg_stat_clear_snapshot()")
        self.before = self._counters()
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            rows = self.conn.execute(
                "SELECT state, wait_event_type, wait_event FROM pg_stat_activity "
                "WHERE datname = current_database() AND pid <> pg_backend_pid()").fetchall()
            waiting = self.conn.execute("SELECT count(*) FROM pg_locks WHERE NOT granted").fetchone()
            self.samples += 1
            busy = 0
            for state, wtype, wevent in rows:
                self.states[f"{state}:{wtype or '-'}:{wevent or '-'}"] += 1
                busy += state not in ("idle", None)
            self.busy.append(busy)
            self.lock_waits.append(int(waiting[0]) if waiting else 0)

    def stop(self, wall_s: float, submits: int) -> dict:
        self._stop.set()
        self._thread.join()
        self.conn.execute("SELECT pg_stat_clear_snapshot()")
        delta = {k: v - self.before[k] for k, v in self._counters().items()}
        self.conn.close()
        n = max(self.samples, 1)
        return {
            "samples": self.samples,
            "per_s": {k: v / wall_s for k, v in delta.items()},
            "commits_per_submit": delta["commits"] / max(submits, 1),
            "backends_mean": {k: v / n for k, v in self.states.most_common(12)},
            "busy_backends": {"mean": sum(self.busy) / n, "p99": percentile([float(b) for b in self.busy], 99)},
            "lock_waits": {"mean": sum(self.lock_waits) / n, "max": max(self.lock_waits, default=0)},
        }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--duration", type=float, default=60.0, help="seconds of load (default 60)")
    p.add_argument("--clients", type=int, default=50, help="concurrent clients (default 50)")
    p.add_argument("--workers", type=int, default=1, help="worker processes of the server (default 1)")
    p.add_argument("--api-processes", type=int,
                   help="API processes of the server (default: the service's own, SEP_API_PROCESSES)")
    p.add_argument("--poll-interval", type=float, default=0.5, help="each client's pause between polls, s (default 0.5)")
    p.add_argument("--timeout", type=float, default=30.0, help="per-request timeout, s")
    p.add_argument("--database-url", help="SQLAlchemy URL (default: a fresh SQLite file in a temp dir)")
    p.add_argument("--ready-timeout", type=float, default=300.0, help="how long to wait for /readyz, s")
    p.add_argument("--set", action="append", default=[], metavar="SEP_NAME=VALUE",
                   help="a setting for the server (repeatable), e.g. --set SEP_WORKER_NICE=0")
    p.add_argument("--json", type=Path, help="also write the report here")
    p.add_argument("--check", action="store_true", help="exit 1 unless no errors and p99 submit < --p99-submit-ms")
    p.add_argument("--p99-submit-ms", type=float, default=100.0)
    args = p.parse_args(argv)
    if not (0 < args.duration <= 3600 and 0 < args.clients <= 1000):
        p.error("--duration must be in (0, 3600] s and --clients in (0, 1000]")
    extra_env = dict(item.split("=", 1) for item in args.set if "=" in item)
    if len(extra_env) != len(args.set) or not all(k.startswith("SEP_") for k in extra_env):
        p.error("--set takes SEP_NAME=VALUE")

    with tempfile.TemporaryDirectory(prefix="sep-load-") as tmp:
        db_url = args.database_url or f"sqlite:///{Path(tmp) / 'load.db'}"
        log = Path(tmp) / "serve.log"
        reference_before = cpu_reference_s()
        proc, base = start_server(db_url, args.workers, args.api_processes, log, args.ready_timeout, extra_env)
        # CPU actually obtained during the load, to tell a slow service from a starved one (this
        # machine may be shared): the API processes, the workers, the supervisor and this load
        # generator; and the machine's own busy and idle time, which shows what others took.
        kids = child_pids(proc.pid)
        api0 = {p: cpu_seconds(p) for p in kids["api"]}
        wk0, sup0, gen0 = sum(map(cpu_seconds, kids["workers"])), cpu_seconds(proc.pid), time.process_time()
        machine0 = machine_cpu()
        sampler = PgSampler(db_url) if db_url.startswith("postgresql") else None
        if sampler is not None:
            sampler.start()
        try:
            stats, wall = asyncio.run(load(base, args.clients, args.duration, args.poll_interval, args.timeout))
            pg = sampler.stop(wall, stats.submitted) if sampler is not None else None
            api = {p: cpu_seconds(p) - c for p, c in api0.items()}
            cpu = {"api": sum(api.values()), "workers": sum(map(cpu_seconds, kids["workers"])) - wk0,
                   "supervisor": cpu_seconds(proc.pid) - sup0, "load_generator": time.process_time() - gen0}
            busy, idle = (b - a for a, b in zip(machine0, machine_cpu(), strict=True))
        finally:
            stop_server(proc)
        reference_after = cpu_reference_s()
        text = log.read_text(errors="replace")
        locked = text.lower().count("database is locked")
        if "Traceback" in text:
            stats.error("server traceback", text[text.index("Traceback"):][:500])
    report = summarise(stats, wall, args, db_url, locked)
    report["cpu_reference_s"] = {"before": reference_before, "after": reference_after}
    report["cpu_s"] = cpu
    report["postgresql"] = pg
    report["cpu_s_per_api_process"] = sorted(api.values(), reverse=True)
    report["machine_cpu_s"] = {"busy": busy, "idle": idle,
                               "others": max(0.0, busy - sum(cpu.values()))}
    s, g, t = report["submit_ms"], report["poll_ms"], report["turnaround_s"]
    print(f"{report['database']}: {args.clients} clients x {wall:.1f} s, {len(api)} API process(es), "
          f"{args.workers} worker(s), "
          f"poll every {args.poll_interval} s, {report['cpus']} CPUs, load {report['loadavg_at_end'][0]:.1f}")
    print(f"  throughput: {report['requests_per_s']:.1f} req/s ({report['requests']} requests), "
          f"{report['submits_per_s']:.1f} runs submitted/s, finished {report['runs_finished']}")
    print(f"  submit ms : p50 {s['p50']:.1f}  p90 {s['p90']:.1f}  p99 {s['p99']:.1f}  max {s['max']:.1f}  (n={s['n']})")
    print(f"  poll ms   : p50 {g['p50']:.1f}  p90 {g['p90']:.1f}  p99 {g['p99']:.1f}  max {g['max']:.1f}  (n={g['n']})")
    print(f"  submit->final s: p50 {t['p50']:.2f}  p99 {t['p99']:.2f}")
    lag = report["generator_loop_lag_ms"]
    print(f"  generator event-loop lag ms: p50 {lag['p50']:.1f}  p99 {lag['p99']:.1f}  max {lag['max']:.1f} "
          "(part of every latency above)")
    print("  CPU used: " + ", ".join(f"{k} {v:.1f} s ({v / wall:.0%})" for k, v in cpu.items())
          + " (API processes: " + " / ".join(f"{v / wall:.0%}" for v in report["cpu_s_per_api_process"]) + ")")
    m = report["machine_cpu_s"]
    print(f"  machine: busy {m['busy'] / wall:.0%}, idle {m['idle'] / wall:.0%} of a core; other processes "
          f"{m['others'] / wall:.0%} of a core; load average {os.getloadavg()[0]:.1f} at the end")
    print(f"  CPU speed reference (a fixed Python loop, best of 3; larger = slower machine): "
          f"{reference_before:.3f} s before, {reference_after:.3f} s after")
    print(f"  errors: {report['errors'] or 'none'}; 'database is locked' in server log: {locked}")
    for e in report["error_samples"]:
        print("   ", e)
    if pg is not None:
        r = pg["per_s"]
        print(f"  PostgreSQL: {r['commits']:.0f} commits/s ({pg['commits_per_submit']:.2f} per submit), "
              f"{r['wal_syncs']:.0f} WAL flushes/s, {r['rollbacks']:.0f} rollbacks/s, {r['sessions']:.1f} new "
              f"connections/s; backends busy mean "
              f"{pg['busy_backends']['mean']:.1f} (p99 {pg['busy_backends']['p99']:.0f}); lock waits mean "
              f"{pg['lock_waits']['mean']:.2f} max {pg['lock_waits']['max']}")
        print("  backends (mean count per sample, state:wait type:event): " + ", ".join(
            f"{k} {v:.2f}" for k, v in pg["backends_mean"].items()))
    if args.json:
        args.json.write_text(json.dumps(report, indent=2))
    ok = not report["errors"] and locked == 0 and s["p99"] < args.p99_submit_ms
    print(f"  target (no errors, p99 submit < {args.p99_submit_ms:.0f} ms): {'met' if ok else 'NOT met'}")
    return 0 if ok or not args.check else 1


if __name__ == "__main__":
    sys.exit(main())
