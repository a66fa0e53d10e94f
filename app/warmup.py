"""The engine warm-up: compile (or load from numba's cache) every kernel specialisation a run may
use, once per installation, never twice at once, saying what it does and for how long.

The first engine call in a process loads the numba kernels from the on-disk cache, or - after an
install or an engine change - compiles them, which took 93-101 s on a quiet 2-core machine and
several minutes under load, all in one specialisation after another.  Before, every worker
compiled every specialisation at the same time as the others, and said nothing until the end.
Now the warm-up is a list of steps (``STEPS``), one per specialisation, and each step whose
compiled kernel the cache does not hold yet is run under a file lock of its own:

* a process finding a step's lock taken moves on to the next step, and comes back to it later,
  when it waits for the lock and then only loads what the other process compiled - so two workers
  compile two specialisations in parallel (one per core), and no specialisation is compiled twice;
* the lock is an ``flock``, released by the kernel when its holder dies, however it dies;
* beside each lock a small JSON file says who compiles the step since when, or how long the last
  compilation of the current sources took; ``compile_status`` reads them (for /readyz, which says
  "compiling" while a compilation runs), and the log line at the start of a compilation gives the
  time to expect from them.

The files live in numba's cache directory for the package (``NUMBA_CACHE_DIR`` or
``sepengine/__pycache__``), so "once per installation" means what numba's cache means.  A step is
known compiled when its file names the current *kernel key*: a hash of every engine source that
uses numba, of numba's version and of the Python version, so an engine edit or an upgrade
compiles again (``sepengine._jitcache`` independently drops stale cached kernels).

``sepengine warm-up`` runs this in up to one process per core before the service starts (the
Dockerfile's and CI's way); ``serve``'s workers run it in any case, as their first thing.

This module imports only the engine and the standard library: the engine's CLI runs it without
the service's dependencies.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import logging
import os
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import IO, Any

log = logging.getLogger("app.warmup")

Analyze = Callable[..., Any]


@dataclass(frozen=True)
class Step:
    """One kernel specialisation and the tiny analysis that makes the engine compile it."""

    name: str
    what: str
    spec: dict[str, Any]
    #: A step whose kernels this one compiles too: it is not started while that one is compiled
    #: elsewhere (it would compile the shared kernel a second time), but after it.
    after: str | None
    #: Seconds its compilation took on a quiet 2-core machine, for the first log line (before a
    #: compilation here has been measured): a cold `sepengine warm-up` on the idle 2-core machine on
    #: 2026-12-18 (two processes side by side, 8.5 min in all).
    typical_s: float
    #: Which of ``CASES`` it runs: the kernels a case compiles depend on it (envelopes).
    case: str = "plain"


#: The specialisations a run may use: a lone case without a history (the lane kernel on the
#: calling thread), with one (the scalar kernel), and a small Monte Carlo run (the lane kernel on
#: numba's threads, which FOSM and Monte Carlo use).  typical_s: compiled one after another in one
#: process here they took 50 s of CPU in all, 45 / 43 / 10 % each (208 s of wall time, the machine
#: loaded: load average 8.6 on 2 cores); two processes compiling them side by side spend some 20 %
#: more CPU (the callees they share are compiled by both) but finish in about half the time on an
#: idle machine.
#:
#: A case with envelopes (issue 15): its nominal run keeps a history and runs on the scalar
#: kernel (``_run_batch_serial``, the "history" step's kernel, plus the envelope packing and
#: distance code it calls); its FOSM and Monte Carlo batches of the paper model run on the lane
#: kernel with the clearance pass of ``kernel/lanes_clearance`` (since 2026-12-18): a batch of one
#: group on the calling thread (``run_lanes_env_serial``: the 16-sample Monte Carlo step) and a
#: larger one on numba's threads (``run_lanes_env``: the FOSM step's 2n+1 cases).  Both reuse the
#: lane kernel's ``_run_group`` (compiled by "lone") and the scalar clearance bookkeeping (compiled
#: by "envelopes"); ``after`` names the second, so a second process may compile ``_run_group``
#: again, which costs CPU, not a wrong result.  Their ``case`` is "envelopes"
#: (``examples.jeyakumar2006_envelopes``).
STEPS = (
    Step("lone", "lone case (lane kernel)", {"history": False}, None, 455.0),
    Step("history", "case with a time history (scalar kernel)", {"history": True}, None, 283.0),
    Step("montecarlo", "Monte Carlo (lane kernel on threads)", {"method": "montecarlo", "samples": 40, "seed": 0},
         "lone", 41.0),
    Step("envelopes", "case with envelopes and a history (scalar kernel)", {"history": True}, "history", 1.0,
         case="envelopes"),
    Step("envelopes_montecarlo", "Monte Carlo with envelopes (lane kernel, one group)",
         {"method": "montecarlo", "samples": 16, "seed": 0}, "envelopes", 130.0, case="envelopes"),
    Step("envelopes_fosm", "FOSM with envelopes (lane kernel on threads)", {"method": "fosm"},
         "envelopes_montecarlo", 1.0, case="envelopes"),
)

#: The cases the steps run (``Step.case``), made cheap by a coarse step (the kernels compiled do
#: not depend on it).
CASES = ("plain", "envelopes")


def warm_up_cases() -> dict[str, Any]:
    """``Step.case`` -> the case a step runs (``CASES``)."""
    from sepengine import examples

    out = {}
    for name, make in (("plain", examples.jeyakumar2006), ("envelopes", examples.jeyakumar2006_envelopes)):
        case = make().model_copy(deep=True)
        case.integration.step = 0.5
        out[name] = case
    return out


class Interrupted(BaseException):
    """Raised by a worker's stop-signal handler to abandon the warm-up: compiling the kernels can
    take minutes on a loaded machine and cannot check a flag, and no run is held yet."""


#: Set while this process warms up (a worker's signal handler then raises ``Interrupted``).
warming = threading.Event()


def cache_dir() -> Path:
    """Where numba caches the engine's kernels, which is where the warm-up keeps its files: numba's
    own rule (``NUMBA_CACHE_DIR``, else the package's ``__pycache__`` if writable), with a
    per-user temporary directory for a read-only installation without NUMBA_CACHE_DIR."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        d = Path(os.environ["NUMBA_CACHE_DIR"])
    else:
        import sepengine

        d = Path(sepengine.__file__).resolve().parent / "__pycache__"
    try:
        d.mkdir(parents=True, exist_ok=True)
        if os.access(d, os.W_OK):
            return d
    except OSError:
        pass
    d = Path(tempfile.gettempdir()) / f"sepengine-warmup-{os.getuid()}"
    d.mkdir(parents=True, exist_ok=True)
    return d


def kernel_key() -> str:
    """Hash of every engine source that uses numba (whatever the modules are called), of numba's
    version and of Python's: a compiled step of another key is compiled again."""
    import sepengine

    digest = hashlib.sha256()
    root = Path(sepengine.__file__).resolve().parent
    for f in sorted(root.rglob("*.py")):
        text = f.read_bytes()
        if b"numba" in text:  # the path too: numba caches each installation's kernels apart
            digest.update(str(f).encode() + b"\0" + text)
    try:
        digest.update(metadata.version("numba").encode())
    except metadata.PackageNotFoundError:
        pass
    digest.update(sys.version.encode())
    return digest.hexdigest()[:32]


def _state_file(d: Path, step: Step) -> Path:
    return d / f"sepengine-warmup-{step.name}.json"


def _read_state(d: Path, step: Step) -> dict[str, Any]:
    try:
        value = json.loads(_state_file(d, step).read_text())
        return value if isinstance(value, dict) else {}
    except (OSError, ValueError):
        return {}


def _write_state(d: Path, step: Step, state: dict[str, Any]) -> None:
    """Atomically (a reader sees the old file or the new one), and never fatal."""
    target = _state_file(d, step)
    try:
        tmp = target.with_name(f"{target.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(state))
        tmp.replace(target)
    except OSError as e:
        log.debug("could not write %s: %s", target, e)


def _alive(pid: Any) -> bool:
    if not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def expected_s(d: Path, step: Step) -> float:
    """The last measured compilation of this step (of any key) here, else its typical time."""
    last = _read_state(d, step).get("compile_s")
    return float(last) if isinstance(last, int | float) and last > 0 else step.typical_s


def compiled(d: Path, step: Step, key: str) -> bool:
    s = _read_state(d, step)
    return s.get("key") == key and s.get("state") == "compiled"


@contextlib.contextmanager
def _lock(d: Path, step: Step, *, wait: bool) -> Iterator[bool]:
    """The step's compile lock: yields True when held, False when ``wait`` is off and it is taken."""
    f: IO[bytes] = (d / f"sepengine-warmup-{step.name}.lock").open("ab")
    try:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except BlockingIOError:
            yield False
            return
        yield True
    finally:
        f.close()  # releases the lock


def _run_step(d: Path, step: Step, key: str, analyze: Analyze, cases: dict[str, Any]) -> None:
    """Run ``step`` holding its lock; a compilation is announced, timed and recorded."""
    from sepengine.analysis import AnalysisSpec

    before = _read_state(d, step)
    will_compile = not (before.get("key") == key and before.get("state") == "compiled")
    if will_compile:
        expect = expected_s(d, step)
        log.info("engine warm-up: compiling the %s kernels (once per installation; expect about %.0f s on a "
                 "quiet 2-core machine, longer under load)", step.what, expect)
        _write_state(d, step, {**before, "state": "compiling", "pid": os.getpid(), "since": time.time(),
                               "expected_s": expect})
    t0 = time.monotonic()
    try:
        analyze(cases[step.case], AnalysisSpec(**step.spec))
    except BaseException:
        if will_compile:
            _write_state(d, step, before)
        raise
    took = time.monotonic() - t0
    if will_compile:
        log.info("engine warm-up: %s compiled in %.1f s", step.what, took)
        _write_state(d, step, {"state": "compiled", "key": key, "compile_s": round(took, 1), "at": time.time()})


def _startable(d: Path, step: Step, key: str, done: set[str]) -> bool:
    return step.after is None or step.after in done or compiled(d, next(s for s in STEPS if s.name == step.after), key)


def warm_up(analyze: Analyze | None = None) -> dict[str, float]:
    """Run a tiny case through every specialisation (``STEPS``), before a worker reports alive:
    /readyz only counts a worker once it can compute, and no user's run pays for compilation.
    Steps not compiled yet are taken one at a time under their lock, a taken one skipped for now
    (module docstring).  Returns the seconds each step took in this process.  With an ``analyze``
    other than the engine's (a test's stand-in) the steps just run in order: nothing is locked or
    recorded, since nothing is compiled."""
    from sepengine.analysis import AnalysisSpec, run_analysis

    real = analyze is None or analyze is run_analysis
    analyze = analyze or run_analysis
    cases = warm_up_cases()
    took: dict[str, float] = {}
    t0 = time.monotonic()
    warming.set()
    try:
        if not real:
            for step in STEPS:
                analyze(cases[step.case], AnalysisSpec(**step.spec))
        else:
            took = warm_up_steps(analyze, cases, cache_dir(), kernel_key())
    finally:
        warming.clear()
    log.info("engine warm-up took %.1f s", time.monotonic() - t0)
    return took


def warm_up_steps(analyze: Analyze, cases: dict[str, Any], d: Path, key: str) -> dict[str, float]:
    """``warm_up``'s loop over the steps, with their files in ``d``, compiled ones known by ``key``;
    ``cases`` maps each ``Step.case`` to the case it runs (``warm_up_cases``)."""
    took: dict[str, float] = {}
    pending = list(STEPS)
    announced_wait = False
    while pending:
        t = time.monotonic()
        for step in pending:
            if compiled(d, step, key):  # in the cache: load it, no lock needed
                _run_step(d, step, key, analyze, cases)
                break
            if not _startable(d, step, key, set(took)):
                continue
            with _lock(d, step, wait=False) as held:
                if held:
                    _run_step(d, step, key, analyze, cases)
                    break
        else:  # every remaining step is being compiled by another process: wait for the first
            step = pending[0]
            if not announced_wait:
                log.info("engine warm-up: waiting for process %s, which compiles the %s kernels",
                         _read_state(d, step).get("pid", "?"), step.what)
                announced_wait = True
            t = time.monotonic()
            with _lock(d, step, wait=True):
                _run_step(d, step, key, analyze, cases)
        took[step.name] = time.monotonic() - t
        pending.remove(step)
    return took


def compile_status() -> str | None:
    """What /readyz says while a live process compiles kernels, e.g. "compiling engine kernels
    (lone case (lane kernel)): 40 s of about 55 s"; None when nothing compiles (here: the files
    are on this host, so an API process sees the compilations of workers on its own machine)."""
    try:
        d = cache_dir()
    except OSError:
        return None
    now = time.time()
    busy = []
    for step in STEPS:
        s = _read_state(d, step)
        if s.get("state") == "compiling" and _alive(s.get("pid")):
            busy.append(f"{step.what}: {now - float(s.get('since', now)):.0f} s of about "
                        f"{float(s.get('expected_s', step.typical_s)):.0f} s")
    return f"compiling engine kernels ({'; '.join(busy)})" if busy else None


def main(jobs: int | None = None) -> int:
    """``sepengine warm-up``: the warm-up in ``jobs`` processes (default: one per core, at most
    one per step), so a 2-core machine compiles two specialisations at once."""
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(STEPS)))
    t0 = time.monotonic()
    if jobs == 1:
        warm_up()
    else:
        import subprocess

        helpers = [subprocess.Popen([sys.executable, "-c", "import logging, app.warmup as w; logging.basicConfig("
                                     "level=logging.INFO, format='%(message)s'); w.warm_up()"])
                   for _ in range(jobs - 1)]
        try:
            warm_up()
        finally:
            codes = [p.wait() for p in helpers]
        if any(codes):
            log.error("engine warm-up: a helper process failed (exit codes %s)", codes)
            return 1
    log.info("engine kernels ready in %.1f s (cache: %s)", time.monotonic() - t0, cache_dir())
    return 0
