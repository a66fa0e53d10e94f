"""Heavy exports computed off the API process (issue 17.4): ``samples.csv`` and the time-history
CSV, streamed with bounded memory.

Why a process pool and not threads: regenerating samples is an engine integration plus the
formatting of every value, and ``csv.writer.writerows`` holds the GIL for its whole call (3.5 s
for 41k samples here), so a thread stalls every request of its process; measured with
``bench/exports.py`` (``--pool thread`` against the default ``process``), figures in
docs/reliability.md "Security".  The pool's processes start on the first export of each API
process (spawned, not forked: the API process has threads), run at the workers' niceness and
with one kernel thread (``SEP_EXPORT_THREADS``) so the API process keeps a core, and read what they need from the database by id - the API process
only checks that the caller may see the run (and gets the 404/409 right) before handing the id
over.  ``SEP_EXPORT_PROCESSES`` sizes the pool; ``SEP_MAX_EXPORTS`` bounds the exports one API
process streams at once (further ones get a 503 with Retry-After).

Memory: a samples export is computed and sent :data:`CHUNK_ROWS` rows at a time, with at most
one chunk computed ahead of the one being sent, so a 100,000-sample export holds about two
chunks (~1 MB) in the API process whatever its size; a slow reader simply pauses the chunks.
The time-history CSV (at most ``SEP_MAX_HISTORY_ROWS`` rows) is written by the pool into a
temporary file that the API process streams and deletes.

Plots: a plot not yet in the API process's cache (``app.ui_service.PlotCache``) is drawn here
too - matplotlib and the PNG/SVG encoding, plus reading a nominal run's time history - by
:func:`plot_bytes` / :func:`compare_plot_bytes`, which rebuild a ``UiService`` on this process's
database and draw in it; the API process keeps the checks (visibility, plot name) and the cache.
Plots take no export slot: each is one short task, queued in the pool behind the others.  The
3-D clearance scene (``sepengine.scene``: packing the case, posing and tessellating its envelopes)
is built here the same way, by :func:`scene_bytes`.
"""

from __future__ import annotations

import asyncio
import concurrent.futures as cf
import csv
import functools
import io
import multiprocessing
import os
import tempfile
import threading
import time
from collections import OrderedDict
from collections.abc import AsyncIterator, Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, TypeVar

from starlette.responses import StreamingResponse
from starlette.types import Receive, Scope, Send

from sepengine import statistics

from .db import Database
from .problems import FieldError, InvalidRequest, NotFound, Problem
from .services import CaseService, RunService
from .settings import Settings

if TYPE_CHECKING:
    from .ui_service import Format, UiService

#: Samples per pool task: small enough to keep ~0.5 MB per chunk in flight and to interleave
#: concurrent exports fairly, large enough that a task's overhead (~1 ms) is noise.
CHUNK_ROWS = 1024
#: Bytes per read of a time-history file being streamed.
FILE_CHUNK_BYTES = 256 * 1024
#: Seconds a refused export is told to wait.
RETRY_AFTER_S = 5

T = TypeVar("T")


class ExportsBusy(Problem):
    status, type_name, title = 503, "exports-busy", "Too many exports in progress"

    def __init__(self, limit: int) -> None:
        super().__init__(f"this API process is already streaming {limit} exports; retry in a few seconds",
                         headers={"Retry-After": str(RETRY_AFTER_S)})


# -- what runs in the pool's processes -----------------------------------------------------------
_child: dict[str, Any] = {}


def _exit_with_parent(parent_pid: int, interval_s: float = 1.0) -> None:
    """A pool process whose API process died (SIGKILL, OOM) would live on idle with the engine
    loaded (about 340 MB each: seen after a CI run, left by the tests that kill API processes), so
    it leaves within ``interval_s`` of being orphaned.  A polling thread rather than
    ``PR_SET_PDEATHSIG``: that signal follows the parent *thread*, and the pool's processes are
    started from a request thread that may end long before the API process does."""

    def watch() -> None:
        while True:
            time.sleep(interval_s)
            if os.getppid() != parent_pid:
                os._exit(0)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def _init_child(nice: int, threads: int) -> None:
    """Pool process start-up: lower its priority below the API process's and give the kernel
    ``threads`` threads (1 by default: an export then leaves the other cores to the API
    processes; samples are integrated independently, so the values do not depend on it)."""
    if nice:
        os.nice(nice)
    _exit_with_parent(os.getppid())
    import numba

    numba.set_num_threads(min(threads, numba.get_num_threads()))  # at most the configured count


def _database(settings: Settings) -> Database:
    """One engine per database URL per process (several apps share a process in tests and with
    the thread pool)."""
    dbs: dict[str, Database] = _child.setdefault("dbs", {})
    db = dbs.get(settings.database_url)
    if db is None:
        db = dbs[settings.database_url] = Database.connect(
            settings.database_url, sqlite_busy_timeout_ms=settings.sqlite_busy_timeout_ms)
    return db


def _plan(settings: Settings, run_id: str) -> statistics.MonteCarloPlan:
    """The Monte Carlo plan of a succeeded run (which never changes): a chunk of the same export
    finds it built.  Read as the local operator: the API process checked the caller's right."""
    plans: OrderedDict[tuple[str, str], statistics.MonteCarloPlan] = _child.setdefault("plans", OrderedDict())
    key = (settings.database_url, run_id)
    with _plans_lock:
        if key in plans:
            plans.move_to_end(key)
            return plans[key]
    plan = _build_plan(settings, run_id)
    with _plans_lock:
        plans[key] = plan
        while len(plans) > 8:
            plans.popitem(last=False)
    return plan


_plans_lock = threading.Lock()


def _build_plan(settings: Settings, run_id: str) -> statistics.MonteCarloPlan:
    db = _database(settings)
    run = RunService(db, settings).get(run_id)
    assert run.result is not None
    case = CaseService(db).get(run.case_id).case
    samples = int(run.result.get("samples") or run.analysis.samples)
    # the run's own invalid-sample policy: with "resample" the exported rows are the redrawn ones
    return statistics.plan_montecarlo(case, samples, int(run.result["seed"]), run.analysis.sampling,
                                      invalid_samples=run.analysis.invalid_samples)


def samples_chunk(settings: Settings, run_id: str, start: int, count: int, header: bool) -> bytes:
    """CSV of samples [start, start + count) of a run, with the header row if ``header``."""
    cols = statistics.sample_table(_plan(settings, run_id), start, count)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    if header:
        w.writerow(list(cols))
    w.writerows(zip(*cols.values()))
    return buf.getvalue().encode()


def timeseries_file(settings: Settings, run_id: str, directory: str | None) -> str:
    """Write the time history of a run as CSV into a new temporary file; returns its path.
    ``RunService.timeseries`` raises the 404/409 of a run without one."""
    cols = RunService(_database(settings), settings).timeseries(run_id)
    names = list(cols)
    fd, path = tempfile.mkstemp(prefix="sep-timeseries-", suffix=".csv", dir=directory)
    try:
        with os.fdopen(fd, "w", newline="") as f:
            w = csv.writer(f, lineterminator="\n")
            w.writerow(names)
            rows = zip(*(cols[n] for n in names), strict=True)
            while chunk := list(_take(rows, 4096)):  # bounded pieces: the file is the buffer
                w.writerows(chunk)
    except BaseException:
        os.unlink(path)
        raise
    return path


def _plot_service(settings: Settings) -> UiService:
    """A UiService on this process's database, read as the local operator (the API process
    checked the caller's right); it draws in-process and keeps no cache (the API process does).
    Imported here so a pool that only streams CSV does not load matplotlib."""
    from .ui_service import UiService

    db = _database(settings)
    return UiService(RunService(db, settings), CaseService(db), cache=None)


def plot_bytes(settings: Settings, run_id: str, name: str, fmt: Format) -> bytes:
    """PNG/SVG bytes of one plot of a run, as ``UiService.run_plot`` draws it in-process."""
    ui = _plot_service(settings)
    return ui.draw_run_plot(ui.runs.get(run_id), name, fmt)


def compare_plot_bytes(settings: Settings, run_ids: list[str], name: str, fmt: Format) -> bytes:
    """PNG/SVG bytes of a comparison plot of nominal runs (``UiService.compare_plot``)."""
    ui = _plot_service(settings)
    return ui.draw_compare_plot([ui.runs.get(i) for i in run_ids], name, fmt)


def scene_bytes(settings: Settings, run_id: str) -> bytes:
    """The JSON bytes of a run's clearance scene (``UiService.run_scene``), built here."""
    ui = _plot_service(settings)
    return ui.draw_scene(ui.runs.get(run_id))


def _take(it: Iterator[T], n: int) -> Iterator[T]:
    for _, x in zip(range(n), it):
        yield x


# -- the API process's side ----------------------------------------------------------------------
@dataclass(frozen=True)
class SamplesExport:
    run_id: str
    offset: int
    count: int


class ExportPool:
    """The pool of one API process, started on first use.  ``kind`` "thread" runs the same tasks
    in threads of the API process instead (for measuring the difference, ``bench/exports.py``)."""

    def __init__(self, settings: Settings, kind: str = "process") -> None:
        self.settings = settings
        self.kind = kind
        self._executor: cf.Executor | None = None
        self._lock = threading.Lock()
        self._slots = threading.BoundedSemaphore(settings.max_exports)

    def _pool(self) -> cf.Executor:
        with self._lock:
            if self._executor is None:
                if self.kind == "thread":
                    self._executor = cf.ThreadPoolExecutor(self.settings.export_processes,
                                                           thread_name_prefix="sep-export")
                else:
                    self._executor = cf.ProcessPoolExecutor(
                        self.settings.export_processes, mp_context=multiprocessing.get_context("spawn"),
                        initializer=_init_child,
                        initargs=(self.settings.worker_nice, self.settings.export_threads))
            return self._executor

    def submit(self, fn: Callable[..., T], *args: Any) -> cf.Future[T]:
        pool = self._pool()
        try:
            return pool.submit(fn, *args)
        except cf.process.BrokenProcessPool:
            # A pool process died (killed, out of memory): the exports it was serving fail, and
            # the next one gets a fresh pool instead of a pool that refuses work for good.
            with self._lock:
                if self._executor is pool:
                    self._executor = None
            return self._pool().submit(fn, *args)

    def call(self, fn: Callable[..., T], *args: Any) -> T:
        """Run ``fn`` in the pool and wait (from a thread of the API process's thread pool)."""
        return self.submit(fn, *args).result()

    def shutdown(self) -> None:
        with self._lock:
            if self._executor is not None:
                self._executor.shutdown(wait=False, cancel_futures=True)
                self._executor = None

    # slots ---------------------------------------------------------------------------------------
    def take_slot(self) -> None:
        if not self._slots.acquire(blocking=False):
            raise ExportsBusy(self.settings.max_exports)

    def release_slot(self) -> None:
        self._slots.release()

    # samples -------------------------------------------------------------------------------------
    def check_samples(self, runs: RunService, run_id: str, offset: int, limit: int) -> SamplesExport:
        """What a samples export will send, or the 404/422 of one that cannot be made (before the
        response starts).  ``runs`` acts for the caller."""
        run = runs.get(run_id)  # NotFound for an unknown run or another key's
        if run.status != "succeeded" or not run.result:
            raise NotFound(f"run {run_id} is {run.status}; samples exist only for a succeeded run")
        if run.method != "montecarlo":
            raise NotFound(f"run {run_id} is a {run.method} run; only Monte Carlo runs have samples")
        samples = int(run.result.get("samples") or run.analysis.samples)
        if offset >= samples:
            raise InvalidRequest(f"offset: the run has {samples} samples",
                                 errors=[FieldError(field="offset", reason=f"must be below {samples}")])
        return SamplesExport(run_id, offset, min(limit, samples - offset))

    async def stream_samples(self, export: SamplesExport) -> AsyncIterator[bytes]:
        """The CSV in chunks, one computed ahead of the one being sent."""
        starts = range(export.offset, export.offset + export.count, CHUNK_ROWS)
        end = export.offset + export.count

        def task(s: int) -> asyncio.Future[bytes]:
            return asyncio.wrap_future(self.submit(samples_chunk, self.settings, export.run_id, s,
                                                   min(CHUNK_ROWS, end - s), s == export.offset))

        pending = task(starts[0])
        for nxt in starts[1:]:
            ahead = task(nxt)
            try:
                yield await pending
            except BaseException:
                ahead.cancel()
                raise
            pending = ahead
        yield await pending

    def samples_response(self, runs: RunService, run_id: str, offset: int, limit: int,
                         headers: dict[str, str]) -> StreamingResponse:
        export = self.check_samples(runs, run_id, offset, limit)
        self.take_slot()
        return ExportResponse(self.stream_samples(export), on_close=[self.release_slot],
                              media_type="text/csv", headers=headers)

    # plots (``app.ui_service.PlotRenderer``) ----------------------------------------------------
    def run_plot(self, run_id: str, name: str, fmt: Format) -> bytes:
        return self.call(plot_bytes, self.settings, run_id, name, fmt)

    def compare_plot(self, run_ids: Sequence[str], name: str, fmt: Format) -> bytes:
        return self.call(compare_plot_bytes, self.settings, list(run_ids), name, fmt)

    def run_scene(self, run_id: str) -> bytes:
        return self.call(scene_bytes, self.settings, run_id)

    # time history --------------------------------------------------------------------------------
    def timeseries_response(self, runs: RunService, run_id: str, headers: dict[str, str]) -> StreamingResponse:
        """The time history as CSV; ``runs`` (acting for the caller) answers the 404 of a run the
        caller may not see before the pool is asked, the pool's ``RunService.timeseries`` the
        404/409 of a run without a history."""
        runs.get(run_id)
        self.take_slot()
        try:
            path = self.call(timeseries_file, self.settings, run_id, None)
        except BaseException:
            self.release_slot()
            raise
        return ExportResponse(_read_file(path), on_close=[functools.partial(_unlink, path), self.release_slot],
                              media_type="text/csv", headers=headers)


def _read_file(path: str) -> Iterator[bytes]:
    with open(path, "rb") as f:
        while piece := f.read(FILE_CHUNK_BYTES):
            yield piece


def _unlink(path: str) -> None:
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass


class ExportResponse(StreamingResponse):
    """A streamed export that gives back what it holds (its slot, its file) however it ends:
    sent, failed or dropped by the client.  Done here and not in the body's generator, whose
    ``finally`` never runs if the response is dropped before the first chunk."""

    def __init__(self, content: Any, *, on_close: list[Callable[[], None]], **kwargs: Any) -> None:
        super().__init__(content, **kwargs)
        self._on_close = on_close

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        try:
            await super().__call__(scope, receive, send)
        finally:
            for fn in self._on_close:
                fn()


_build_lock = threading.Lock()


def export_pool(state: Any, settings: Settings) -> ExportPool:
    """The app's pool (``app.state.exports``), made on first use like ``ui_service``."""
    pool: ExportPool | None = getattr(state, "exports", None)
    if pool is None:
        with _build_lock:
            pool = getattr(state, "exports", None)
            if pool is None:
                pool = state.exports = ExportPool(settings, settings.export_pool)
    return pool
