"""The engine warm-up (issue 12 item 2, app/warmup.py): every kernel specialisation compiled once,
never twice at once, two processes compiling two specialisations in parallel, and /readyz saying
"compiling" meanwhile.

The lock logic is tested with a stand-in for the engine that records when each specialisation is
"compiled" (0.4 s each), in threads (an flock conflicts between two open files of one process as
between two processes); the files live in a temporary directory.
"""

from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from app import warmup
from app.main import create_app
from app.settings import Settings

COMPILE_S = 0.4
#: The specialisations the engine compiles, keyed by what selects them (the case - with envelopes
#: or not - the method and, for a nominal run, the history): the warm-up must ask for each of them.  The fake engine
#: refuses anything else, and the tests check that every one of them was compiled, so a step
#: missing from ``warmup.STEPS`` fails them.
SPECIALISATIONS = {
    ("plain", "nominal", False): "lone",
    ("plain", "nominal", True): "history",
    ("plain", "montecarlo", False): "montecarlo",
    ("envelopes", "nominal", True): "envelopes",
    ("envelopes", "montecarlo", False): "envelopes_montecarlo",
    ("envelopes", "fosm", False): "envelopes_fosm",
}
#: Stand-ins for the warm-up's cases (``warmup.warm_up_cases``): the fake engine only reads which.
CASES = {name: name for name in warmup.CASES}


class FakeEngine:
    """Sleeps COMPILE_S the first time a specialisation is asked for in ``d`` and records the
    interval, like numba compiling and then caching; later calls load at once."""

    def __init__(self) -> None:
        self.compiled: dict[str, tuple[float, float, str]] = {}
        self.lock = threading.Lock()
        self.calls: list[tuple[str, str]] = []
        self.twice: list[str] = []  # a specialisation asked for while it was being compiled

    def __call__(self, case: Any, spec: Any) -> None:
        # A real case (``warm_up``'s own) is told apart by its envelopes.
        which = case if isinstance(case, str) else "envelopes" if case.has_envelopes else "plain"
        # only a nominal run keeps a history (``analysis.run_analysis``)
        name = SPECIALISATIONS[(which, spec.method, spec.method == "nominal" and spec.history)]
        who = threading.current_thread().name
        with self.lock:
            self.calls.append((name, who))
            first = name not in self.compiled
            if not first and self.compiled[name][1] == float("inf"):
                self.twice.append(name)
            if first:
                self.compiled[name] = (time.monotonic(), float("inf"), who)
        if first:
            time.sleep(COMPILE_S)
            with self.lock:
                self.compiled[name] = (self.compiled[name][0], time.monotonic(), who)


def _run(engine: FakeEngine, d: Path, key: str, workers: int) -> float:
    errors: list[BaseException] = []

    def one() -> None:
        try:
            warmup.warm_up_steps(engine, CASES, d, key)
        except BaseException as e:
            errors.append(e)

    threads = [threading.Thread(target=one, name=f"w{i}") for i in range(workers)]
    t0 = time.monotonic()
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    assert not errors, errors
    return time.monotonic() - t0


def test_two_processes_compile_each_specialisation_once_and_in_parallel(tmp_path: Path) -> None:
    engine = FakeEngine()
    took = _run(engine, tmp_path, "k1", workers=2)
    names = [s.name for s in warmup.STEPS]
    assert sorted(engine.compiled) == sorted(SPECIALISATIONS.values()) == sorted(names)
    assert engine.twice == []
    # Each process ran every step (it must be able to compute), each step was compiled once.
    assert sorted(engine.calls) == sorted((n, w) for n in names for w in ("w0", "w1"))
    # Two specialisations were compiled at the same time by the two processes ...
    lone, hist = engine.compiled["lone"], engine.compiled["history"]
    assert lone[2] != hist[2] and max(lone[0], hist[0]) < min(lone[1], hist[1])
    # ... and the one sharing the lane kernel only after it (not beside it).
    assert engine.compiled["montecarlo"][0] >= engine.compiled["lone"][1]
    # The envelope steps share the scalar kernel (its clearance code) with the history step, and each other's callees.
    for step, first in (("envelopes", "history"), ("envelopes_montecarlo", "envelopes"),
                        ("envelopes_fosm", "envelopes_montecarlo")):
        assert engine.compiled[step][0] >= engine.compiled[first][1], step
    assert took < len(names) * COMPILE_S, took
    for step in warmup.STEPS:
        state = json.loads((tmp_path / f"sepengine-warmup-{step.name}.json").read_text())
        assert state["state"] == "compiled" and state["key"] == "k1" and state["compile_s"] >= COMPILE_S - 0.05


def test_compiled_steps_are_loaded_without_locks_and_a_new_key_compiles_again(tmp_path: Path) -> None:
    first = FakeEngine()
    _run(first, tmp_path, "k1", workers=1)
    for step in warmup.STEPS:  # a lock held elsewhere does not matter to a compiled step
        (tmp_path / f"sepengine-warmup-{step.name}.lock").touch()
    with warmup._lock(tmp_path, warmup.STEPS[0], wait=True):
        t0 = time.monotonic()
        again = FakeEngine()
        warmup.warm_up_steps(again.__call__, CASES, tmp_path, "k1")
        assert time.monotonic() - t0 < 5
    changed = FakeEngine()
    _run(changed, tmp_path, "k2", workers=1)
    assert sorted(changed.compiled) == sorted(SPECIALISATIONS.values())
    # the measured time is what the next compilation announces
    assert warmup.expected_s(tmp_path, warmup.STEPS[0]) >= COMPILE_S - 0.05


def test_compile_status_names_what_a_live_process_compiles(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    assert warmup.compile_status() is None
    step = warmup.STEPS[1]
    state = {"state": "compiling", "pid": os.getpid(), "since": time.time() - 12, "expected_s": 30}
    (tmp_path / f"sepengine-warmup-{step.name}.json").write_text(json.dumps(state))
    status = warmup.compile_status()
    assert status is not None and status.startswith("compiling engine kernels (") and "12 s of about 30 s" in status
    # A compiler that died (SIGKILL) leaves its file saying "compiling": its pid is not alive.
    (tmp_path / f"sepengine-warmup-{step.name}.json").write_text(json.dumps({**state, "pid": 2**22 + 12345}))
    assert warmup.compile_status() is None


def test_readyz_says_compiling_while_a_worker_compiles(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from app.db import upgrade_to_head

    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    url = f"sqlite:///{tmp_path / 'sep.db'}"
    upgrade_to_head(url)
    with TestClient(create_app(Settings(database_url=url, ready_requires_worker=True))) as c:
        r = c.get("/readyz")
        assert r.status_code == 503 and r.json()["checks"]["worker"] == "no worker has reported"
        state = {"state": "compiling", "pid": os.getpid(), "since": time.time(), "expected_s": 55}
        (tmp_path / "sepengine-warmup-lone.json").write_text(json.dumps(state))
        r = c.get("/readyz")
        assert r.status_code == 503
        assert r.json()["checks"]["worker"].startswith("compiling engine kernels (lone case")
        assert "compiling engine kernels" in r.json()["detail"]


def test_a_stand_in_engine_records_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Workers under test pass their own ``analyze``: it compiles nothing, so nothing is marked."""
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    engine = FakeEngine()
    warmup.warm_up(engine)  # with the warm-up's real cases
    assert sorted(n for n, _ in engine.calls) == sorted(SPECIALISATIONS.values())
    assert not list(tmp_path.glob("sepengine-warmup-*"))


def test_the_kernel_key_follows_the_engine_sources() -> None:
    assert warmup.kernel_key() == warmup.kernel_key()
    assert len(warmup.kernel_key()) == 32


def test_warm_up_is_a_subcommand_of_the_engine_cli() -> None:
    from sepengine.cli import _cmd_warm_up, build_parser

    args = build_parser().parse_args(["warm-up", "--jobs", "2"])
    assert args.func is _cmd_warm_up and args.jobs == 2
