"""Do heavy exports stall other requests?  (issue 17.4)

Starts ``python -m app.serve`` itself (127.0.0.1, a free port, one API process, no workers) on a
fresh SQLite file holding one succeeded Monte Carlo run of the paper's case (computed first by a
``serve`` with one worker), then, for each export pool kind asked for (``SEP_EXPORT_POOL``):

1. idle: ``GET /v1/runs/{id}`` every ``--interval`` s, ``--reads`` times before the exports and
   as many after them: the baseline;
2. loaded: the same reads while ``--exports`` concurrent ``samples.csv?limit=--limit`` (or the
   time-history CSV with ``--kind timeseries``) stream;

and prints the read latency (p50/p95/max) idle and loaded, the loaded/idle ratio of each, the
extra delay (loaded minus idle), the API process's CPU seconds and peak RSS over the exports, and
the exports' wall time.  Timing lives here, never in the tests; the machine is shared, so the
ratio against the idle baseline of the same run is the figure to compare.

    .venv/bin/python bench/exports.py                     # process pool (the default) vs threads
    .venv/bin/python bench/exports.py --pools process --samples 100000 --limit 100000
"""

from __future__ import annotations

import argparse
import asyncio
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.load import free_port, percentile


@contextmanager
def serve(url: str, tmp: Path, **env: str) -> Iterator[tuple[str, subprocess.Popen[bytes]]]:
    port = free_port()
    full = {k: v for k, v in os.environ.items() if not k.startswith("SEP_")}
    full.update({"SEP_DATABASE_URL": url, "SEP_HOST": "127.0.0.1", "SEP_PORT": str(port),
                 "SEP_API_PROCESSES": "1", "SEP_READY_REQUIRES_WORKER": "false", **env})
    log = (tmp / f"serve-{port}.log").open("wb")
    proc = subprocess.Popen([sys.executable, "-m", "app.serve"], cwd=REPO, env=full, stdout=log,
                            stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline:
            if proc.poll() is not None:
                raise SystemExit(f"serve exited {proc.returncode}; log in {log.name}")
            try:
                if httpx.get(base + "/healthz", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            time.sleep(0.3)
        yield base, proc
    finally:
        proc.terminate()
        proc.wait(60)
        log.close()


def descendants(pid: int) -> list[int]:
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        for task in Path(f"/proc/{p}/task").glob("*"):
            try:
                kids = [int(x) for x in (task / "children").read_text().split()]
            except (FileNotFoundError, ValueError):
                kids = []
            out += kids
            todo += kids
    return out


def api_pid(serve_pid: int) -> int:
    """The API process: the serve's child running uvicorn (not a spawned pool process)."""
    for pid in descendants(serve_pid):
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ")
        if b"multiprocessing" not in cmd:
            return pid
    raise SystemExit("no API process found")


def cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def rss_mb(pid: int, field: str = "VmHWM") -> float:
    """The process's peak (VmHWM) or current (VmRSS) resident set, MB."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024
    return float("nan")


async def reads(c: httpx.AsyncClient, run_id: str, n: int | None, interval: float,
                until: asyncio.Event | None = None) -> list[float]:
    lat: list[float] = []
    while (n is None or len(lat) < n) and not (until is not None and until.is_set()):
        t = time.perf_counter()
        r = await c.get(f"/v1/runs/{run_id}")
        lat.append((time.perf_counter() - t) * 1000)
        assert r.status_code == 200, r.text
        await asyncio.sleep(interval)
    return lat


async def measure(base: str, pid: int, run_id: str, args: argparse.Namespace) -> dict[str, float]:
    url = (f"/v1/runs/{run_id}/samples.csv?limit={args.limit}" if args.kind == "samples"
           else f"/v1/runs/{run_id}/timeseries?format=csv")
    async with httpx.AsyncClient(base_url=base, timeout=600) as c:
        warm = await c.get(url.replace(f"limit={args.limit}", "limit=10"))  # starts the pool, loads numba
        assert warm.status_code == 200, warm.text
        idle = await reads(c, run_id, args.reads, args.interval)
        rss_before = rss_mb(pid, "VmRSS")
        done = asyncio.Event()
        cpu0, t0 = cpu_s(pid), time.perf_counter()
        sizes: list[int] = []

        async def export() -> None:
            async with c.stream("GET", url) as r:
                assert r.status_code == 200
                n = 0
                async for piece in r.aiter_bytes():
                    n += len(piece)
                sizes.append(n)

        async def exports() -> None:
            await asyncio.gather(*(export() for _ in range(args.exports)))
            done.set()

        _, loaded = await asyncio.gather(exports(), reads(c, run_id, None, args.interval, done))
        wall, cpu = time.perf_counter() - t0, cpu_s(pid) - cpu0
        # a second idle stretch after the exports: the machine is shared, and a baseline taken on
        # both sides of the loaded stretch is less at the mercy of what else ran meanwhile
        idle += await reads(c, run_id, args.reads, args.interval)
    out = {"wall_s": wall, "api_cpu_s": cpu, "api_rss_before_mb": rss_before, "api_peak_rss_mb": rss_mb(pid), "export_mb": sizes[0] / 1e6,
           "reads_loaded": len(loaded)}
    for name, q in (("p50", 50), ("p95", 95), ("max", 100)):
        i, lo = percentile(idle, q), percentile(loaded, q)
        out.update({f"idle_{name}_ms": i, f"loaded_{name}_ms": lo, f"ratio_{name}": lo / i,
                    f"delay_{name}_ms": lo - i})
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pools", default="process,thread", help="export pool kinds to measure, in order")
    ap.add_argument("--kind", choices=("samples", "timeseries"), default="samples")
    ap.add_argument("--samples", type=int, default=100_000, help="Monte Carlo samples of the run")
    ap.add_argument("--limit", type=int, default=100_000, help="samples per export")
    ap.add_argument("--exports", type=int, default=4, help="concurrent exports")
    ap.add_argument("--reads", type=int, default=40, help="idle baseline reads")
    ap.add_argument("--interval", type=float, default=0.05, help="pause between reads, s")
    args = ap.parse_args()

    from app.db import upgrade_to_head
    from sepengine.examples import jeyakumar2006

    with tempfile.TemporaryDirectory(prefix="sep-bench-exports-") as d:
        tmp = Path(d)
        url = f"sqlite:///{tmp / 'bench.db'}"
        upgrade_to_head(url)
        case = jeyakumar2006().model_dump(mode="json")
        analysis = ({"method": "montecarlo", "samples": args.samples, "seed": 7} if args.kind == "samples"
                    else {"method": "nominal"})
        print(f"computing the run ({analysis}) ...", flush=True)
        with serve(url, tmp, SEP_WORKERS="1") as (base, _):
            run_id = httpx.post(base + "/v1/runs", json={"case": case, "analysis": analysis}).json()["id"]
            while (st := httpx.get(f"{base}/v1/runs/{run_id}").json()["status"]) in ("queued", "running"):
                time.sleep(1)
            assert st == "succeeded", st
        for kind in args.pools.split(","):
            print(f"\nload average before the {kind} pool: {os.getloadavg()}", flush=True)
            with serve(url, tmp, SEP_WORKERS="0", SEP_EXPORT_POOL=kind,
                       SEP_MAX_EXPORTS=str(max(4, args.exports))) as (base, proc):
                r = asyncio.run(measure(base, api_pid(proc.pid), run_id, args))
            print(f"== pool: {kind} ({args.exports} x {args.kind} {r['export_mb']:.1f} MB, "
                  f"{r['wall_s']:.1f} s; API process CPU {r['api_cpu_s']:.2f} s, "
                  f"RSS {r['api_rss_before_mb']:.0f} MB before, peak {r['api_peak_rss_mb']:.0f} MB)")
            print("GET /v1/runs/{id}      p50       p95       max")
            print(f"  idle ms      {r['idle_p50_ms']:9.1f} {r['idle_p95_ms']:9.1f} {r['idle_max_ms']:9.1f}")
            print(f"  loaded ms    {r['loaded_p50_ms']:9.1f} {r['loaded_p95_ms']:9.1f} {r['loaded_max_ms']:9.1f}"
                  f"   ({r['reads_loaded']} reads)")
            print(f"  ratio        {r['ratio_p50']:9.2f} {r['ratio_p95']:9.2f} {r['ratio_max']:9.2f}")
            print(f"  delay ms     {r['delay_p50_ms']:9.1f} {r['delay_p95_ms']:9.1f} {r['delay_max_ms']:9.1f}")
        print(f"load average at end: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
