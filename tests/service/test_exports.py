"""Exports off the API process (issue 17.4): samples.csv and the time-history CSV are streamed in
bounded pieces, computed by the export pool (a process by default), and send the same bytes as
the in-process code they replaced; the slots bound concurrent exports.  Timing is not asserted
here (the machine is shared): ``bench/exports.py`` measures the delay to other requests."""

from __future__ import annotations

import asyncio
import csv
import io
from collections.abc import Iterator
from typing import Any

import httpx
import pytest
from fastapi.testclient import TestClient

from app import exports
from app.db import Database
from app.main import create_app
from app.settings import Settings
from sepengine import statistics
from sepengine.case import SeparationCase

from .helpers import work_all

SAMPLES = 2600  # three chunks of CHUNK_ROWS, the last one partial


def _samples_before(case: dict, samples: int, seed: int, offset: int, count: int,
                    invalid_samples: str = "reject") -> bytes:
    """What samples.csv answered before the pool: one table, one csv.writer, in-process."""
    plan = statistics.plan_montecarlo(SeparationCase.model_validate(case), samples, seed, "random",
                                      invalid_samples=invalid_samples)
    cols = statistics.sample_table(plan, offset, count)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(list(cols))
    w.writerows(zip(*cols.values()))
    return buf.getvalue().encode()


def _timeseries_before(cols: dict[str, list[Any]]) -> bytes:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    names = list(cols)
    w.writerow(names)
    w.writerows(zip(*(cols[n] for n in names), strict=True))
    return buf.getvalue().encode()


@pytest.fixture
def runs(client: TestClient, database: Database, settings: Settings, cheap_case: dict) -> Iterator[dict[str, Any]]:
    mc = client.post("/v1/runs", json={"case": cheap_case, "analysis": {
        "method": "montecarlo", "samples": SAMPLES, "seed": 11}}).json()
    nominal = client.post("/v1/runs", json={"case": cheap_case, "analysis": {"method": "nominal"}}).json()
    flat = client.post("/v1/runs", json={"case": cheap_case, "analysis": {"method": "nominal",
                                                                          "history": False}}).json()
    work_all(database, settings)
    yield {"mc": mc["id"], "nominal": nominal["id"], "flat": flat["id"], "case": cheap_case}


@pytest.fixture
def thread_client(settings: Settings, database: Database) -> Iterator[TestClient]:
    s = settings.model_copy(update={"export_pool": "thread", "max_exports": 2})
    with TestClient(create_app(s, database), raise_server_exceptions=False) as c:
        yield c


def test_samples_are_the_same_bytes_from_the_process_pool(client: TestClient, runs: dict[str, Any]) -> None:
    """The default pool: spawned processes reading the run by id."""
    for offset, limit in ((0, SAMPLES), (1000, 1500), (2599, 10)):
        r = client.get(f"/v1/runs/{runs['mc']}/samples.csv", params={"offset": offset, "limit": limit})
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
        count = min(limit, SAMPLES - offset)
        assert r.content == _samples_before(runs["case"], SAMPLES, 11, offset, count), (offset, limit)
    pool = client.app.state.exports  # type: ignore[attr-defined]
    assert isinstance(pool._executor, exports.cf.ProcessPoolExecutor)


def test_samples_of_a_resampled_run_are_the_redrawn_ones(client: TestClient, database: Database,
                                                       settings: Settings, cheap_case: dict) -> None:
    """The pool rebuilds the plan with the run's own invalid-sample policy: a "resample" run
    exports its redrawn samples (all valid), not the rejecting plan's."""
    case = cheap_case  # the paper's tolerances reject about 1.8 % of the draws
    run = client.post("/v1/runs", json={"case": case, "analysis": {
        "method": "montecarlo", "samples": SAMPLES, "seed": 5, "invalid_samples": "resample"}}).json()
    work_all(database, settings)
    r = client.get(f"/v1/runs/{run['id']}/samples.csv", params={"limit": SAMPLES})
    assert r.status_code == 200
    assert r.content == _samples_before(case, SAMPLES, 5, 0, SAMPLES, "resample")
    rows = list(csv.DictReader(io.StringIO(r.text)))
    result = client.get(f"/v1/runs/{run['id']}").json()["result"]
    assert result["rejected"]["count"] > 0 and result["rejected"]["policy"] == "resample"
    assert r.content != _samples_before(case, SAMPLES, 5, 0, SAMPLES, "reject")
    assert all(row["valid"] in ("True", "true", "1") for row in rows)


def test_the_time_history_csv_is_the_same_bytes(client: TestClient, runs: dict[str, Any]) -> None:
    cols = client.get(f"/v1/runs/{runs['nominal']}/timeseries").json()
    r = client.get(f"/v1/runs/{runs['nominal']}/timeseries", params={"format": "csv"})
    assert r.status_code == 200 and r.content == _timeseries_before(cols)
    assert r.headers["content-disposition"] == f'attachment; filename="{runs["nominal"]}.csv"'
    # the errors come from the pool's RunService.timeseries, before the response starts
    r = client.get(f"/v1/runs/{runs['flat']}/timeseries", params={"format": "csv"})
    assert r.status_code == 404 and "kept no time history" in r.json()["detail"]
    assert client.get("/v1/runs/nope/timeseries", params={"format": "csv"}).status_code == 404


def test_export_errors_come_before_the_stream(thread_client: TestClient, runs: dict[str, Any]) -> None:
    c = thread_client
    assert c.get("/v1/runs/nope/samples.csv").status_code == 404
    assert c.get(f"/v1/runs/{runs['nominal']}/samples.csv").status_code == 404
    r = c.get(f"/v1/runs/{runs['mc']}/samples.csv", params={"offset": SAMPLES})
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "offset"


async def _asgi_get(app: Any, url: str, send: Any = None, disconnect: bool = False) -> list[dict[str, Any]]:
    """The ASGI messages the app sends for one GET: what a server would put on the wire, and
    when.  ``send`` may pause (a slow reader); ``disconnect`` makes the client leave at once."""
    path, _, query = url.partition("?")
    scope = {"type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1", "method": "GET",
             "scheme": "http", "path": path, "raw_path": path.encode(), "query_string": query.encode(),
             "headers": [(b"host", b"testserver")], "client": ("127.0.0.1", 1), "server": ("127.0.0.1", 80)}
    sent: list[dict[str, Any]] = []
    requests = [{"type": "http.request", "body": b"", "more_body": False}]

    async def receive() -> dict[str, Any]:
        if requests:
            return requests.pop()
        if not disconnect:
            await asyncio.sleep(3600)  # the client stays
        return {"type": "http.disconnect"}

    async def record(message: dict[str, Any]) -> None:
        sent.append(message)
        if send is not None:
            await send(message)

    await app(scope, receive, record)
    return sent


def _status(sent: list[dict[str, Any]]) -> int:
    return int(sent[0]["status"])


def test_samples_are_streamed_in_bounded_chunks(settings: Settings, database: Database,
                                                runs: dict[str, Any]) -> None:
    """The response starts before the export is complete and no piece exceeds one chunk."""
    app = create_app(settings.model_copy(update={"export_pool": "thread"}), database)
    sent = asyncio.run(_asgi_get(app, f"/v1/runs/{runs['mc']}/samples.csv?limit={SAMPLES}"))
    assert sent[0]["type"] == "http.response.start" and sent[0]["status"] == 200
    bodies = [m for m in sent[1:] if m.get("body")]
    assert len(bodies) == 3 and all(m["more_body"] for m in bodies)  # three pieces before the end
    whole = b"".join(m["body"] for m in bodies)
    assert whole == _samples_before(runs["case"], SAMPLES, 11, 0, SAMPLES)
    assert max(len(m["body"]) for m in bodies) < len(whole) / 2
    assert whole.count(b"\n") == SAMPLES + 1


def test_concurrent_exports_are_bounded_and_give_their_slots_back(settings: Settings, database: Database,
                                                                     runs: dict[str, Any]) -> None:
    """Two slots: two exports held open by slow readers stream, a third is told to retry, a run can
    be read meanwhile, and the slots come back when the streams end - or are dropped."""
    app = create_app(settings.model_copy(update={"export_pool": "thread", "max_exports": 2}), database)
    url, run_url = f"/v1/runs/{runs['mc']}/samples.csv?limit={SAMPLES}", f"/v1/runs/{runs['mc']}"

    async def scenario() -> None:
        gate, reading = asyncio.Event(), []

        async def slow_reader(message: dict[str, Any]) -> None:
            if message["type"] == "http.response.body" and message.get("more_body"):
                reading.append(1)
                await gate.wait()

        held = [asyncio.create_task(_asgi_get(app, url, send=slow_reader)) for _ in range(2)]
        while len(reading) < 2:
            await asyncio.sleep(0.01)
        busy = await _asgi_get(app, url)
        assert _status(busy) == 503 and (b"retry-after", b"5") in busy[0]["headers"]
        assert b"exports-busy" in b"".join(m.get("body", b"") for m in busy[1:])
        assert _status(await _asgi_get(app, run_url)) == 200  # reads go on meanwhile
        gate.set()
        assert [_status(m) for m in await asyncio.gather(*held)] == [200, 200]
        for _ in range(3):  # clients that leave at once give their slot back as well
            await _asgi_get(app, url, disconnect=True)
        both = await asyncio.gather(*(_asgi_get(app, url) for _ in range(2)))
        assert [_status(m) for m in both] == [200, 200]

    asyncio.run(scenario())


def test_four_large_exports_and_reads_over_a_real_socket(settings: Settings, runs: dict[str, Any],
                                                         tmp_path: Any) -> None:
    """Four concurrent exports through a real ``app.serve`` and reads of the run meanwhile: every
    read answers and every export is complete and identical (the delay is bench/exports.py's)."""
    from .procs import running_server

    expected = _samples_before(runs["case"], SAMPLES, 11, 0, SAMPLES)
    with running_server(settings.database_url, tmp_path, workers=0,
                        extra_env={"SEP_API_PROCESSES": "1"}) as server:
        async def main() -> tuple[list[bytes], list[int]]:
            async with httpx.AsyncClient(base_url=server.base_url, timeout=120) as ac:
                async def export() -> bytes:
                    r = await ac.get(f"/v1/runs/{runs['mc']}/samples.csv", params={"limit": SAMPLES})
                    assert r.status_code == 200
                    return r.content

                async def reads() -> list[int]:
                    codes = []
                    for _ in range(10):
                        codes.append((await ac.get(f"/v1/runs/{runs['mc']}")).status_code)
                        await asyncio.sleep(0.05)
                    return codes

                results = await asyncio.gather(*(export() for _ in range(4)), reads())
                return list(results[:4]), results[4]  # type: ignore[return-value]

        bodies, codes = asyncio.run(main())
    assert all(b == expected for b in bodies) and codes == [200] * 10


def test_a_killed_pool_process_is_replaced(client: TestClient, runs: dict[str, Any]) -> None:
    import os
    import signal

    url = f"/v1/runs/{runs['mc']}/samples.csv"
    assert client.get(url, params={"limit": 5}).status_code == 200
    pool = client.app.state.exports  # type: ignore[attr-defined]
    for pid in list(pool._executor._processes):
        os.kill(pid, signal.SIGKILL)
    try:  # the export in flight when the pool breaks may fail; the service must not stay broken
        client.get(url, params={"limit": 5})
    except Exception:  # a failed stream surfaces as an error of the test client
        pass
    r = client.get(url, params={"limit": 5})
    assert r.status_code == 200 and r.content.count(b"\n") == 6


def test_a_pool_process_leaves_when_its_api_process_dies(tmp_path) -> None:
    """The export process watches its parent: killed with its API process (SIGKILL), it exits
    within about a second instead of living on idle with the engine loaded."""
    import os
    import signal
    import subprocess
    import sys
    import time

    code = (
        "import concurrent.futures as cf, multiprocessing as mp, os, sys, time\n"
        "from app import exports\n"
        "pool = cf.ProcessPoolExecutor(1, mp_context=mp.get_context('spawn'), initializer=exports._init_child,\n"
        "                              initargs=(0, 1))\n"
        "print(pool.submit(os.getpid).result(), flush=True)\n"
        "time.sleep(120)\n")
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        child = int(parent.stdout.readline())
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(10)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            try:
                os.kill(child, 0)
            except ProcessLookupError:
                break
            time.sleep(0.2)
        else:
            os.kill(child, signal.SIGKILL)
            raise AssertionError("the export process outlived its parent by 30 s")
    finally:
        if parent.poll() is None:
            parent.kill()

