"""Several HTTP API processes behind one port (``SEP_API_PROCESSES``, app/serve.py), and the
request-path invariants kept while the per-request cost was cut (issue 5, docs/reliability.md
"Load").

The process tests start the real service and tell its API processes apart by the ``X-Process-Id``
header of /healthz; every request opens a new connection, so each is given to an API process by
the kernel afresh.  None of them asserts on timing: waits are bounded only so a broken service
fails instead of hanging.
"""

from __future__ import annotations

import os
import signal
from pathlib import Path
from typing import Annotated

import httpx
import pytest
from fastapi import APIRouter, Depends
from reliability.support import children, sigkill

from app.main import _refuse_unscoped, create_app
from app.routers.health import PROCESS_HEADER
from app.schemas import RunCreate
from app.services import _request_json, canonical_json
from app.settings import Settings
from app.ui_service import UiService, ui_service

from .procs import alive, running_server, wait_until

#: Fresh connections tried before concluding that an API process is not being given any.
MAX_TRIES = 400


def _pid(base_url: str, timeout: float = 30.0) -> int:
    """The API process that answers /healthz on a new connection."""
    r = httpx.get(base_url + "/healthz", timeout=timeout)
    assert r.status_code == 200, r.text
    return int(r.headers[PROCESS_HEADER])


def _answering(base_url: str, want: set[int]) -> set[int]:
    """New connections until every process of ``want`` has answered one (at most MAX_TRIES)."""
    seen: set[int] = set()
    for _ in range(MAX_TRIES):
        seen.add(_pid(base_url))
        if want <= seen:
            break
    return seen


def _api(srv_pid: int) -> list[int]:
    """The supervisor's API processes (``python -m app.serve --api-fd N``)."""
    return children(srv_pid, "--api-fd")


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_two_api_processes_share_the_port_and_a_killed_one_is_replaced(db_url: str, tmp_path: Path,
                                                                       cheap_case: dict) -> None:
    with running_server(db_url, tmp_path, workers=1, extra_env={"SEP_API_PROCESSES": "2"}) as srv:
        api = _api(srv.proc.pid)
        workers = children(srv.proc.pid, "app.worker")
        assert len(api) == 2 and len(workers) == 1, (api, workers)
        assert _answering(srv.base_url, set(api)) == set(api), "one API process was never given a connection"

        # One database behind both: a run submitted through one process is read through either.
        with srv.client() as c:
            run_id = c.post("/v1/runs", json={"case": cheap_case, "analysis": {"method": "nominal"}}).json()["id"]
        readers: set[int] = set()
        for _ in range(MAX_TRIES):
            r = httpx.get(f"{srv.base_url}/v1/runs/{run_id}", timeout=30)
            assert r.status_code == 200 and r.json()["id"] == run_id
            readers.add(_pid(srv.base_url))
            if len(readers) == 2:
                break

        # SIGKILL one API process: every request still gets its answer - from the survivor, or,
        # for connections the kernel gives the dead process's slot, from its replacement, once
        # the supervisor has started it on the slot's socket (they wait in its backlog).
        victim, survivor = api
        assert sigkill(victim)
        wait_until(lambda: not alive(victim), 10, what="the killed API process to die")
        answered = [_pid(srv.base_url) for _ in range(20)]
        assert victim not in answered
        replaced = wait_until(lambda: len(p := _api(srv.proc.pid)) == 2 and victim not in p and p, 60,
                              what="the supervisor to restart the API process")
        assert survivor in replaced
        assert _answering(srv.base_url, set(replaced)) == set(replaced)
        assert set(answered) <= set(replaced)
        with srv.client() as c:
            assert c.get(f"/v1/runs/{run_id}").status_code == 200
        log = srv.log.read_text()
        assert f"pid {victim} exited with -9; restarting" in log

        # SIGTERM: the supervisor stops every child and exits 0; nothing outlives it.
        everyone = replaced + workers
        srv.proc.send_signal(signal.SIGTERM)
        assert srv.proc.wait(60) == 0
        wait_until(lambda: not any(alive(p) for p in everyone), 10, what="every child to exit")
        assert "Traceback" not in srv.log.read_text()


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_a_killed_supervisor_leaves_no_api_process(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'sep.db'}"
    survivors: list[int] = []
    try:
        with running_server(url, tmp_path, workers=0, extra_env={"SEP_API_PROCESSES": "2"}) as srv:
            survivors = _api(srv.proc.pid)
            assert len(survivors) == 2
            assert sigkill(srv.proc.pid)
            srv.proc.wait(10)
            # prctl(PR_SET_PDEATHSIG) sends each SIGTERM; uvicorn shuts down gracefully.
            wait_until(lambda: not any(alive(p) for p in survivors), 15,
                       what=f"the API processes {survivors} to exit after their supervisor was SIGKILLed")
    finally:
        for pid in survivors:  # never leave an orphan behind, even when the test fails
            if alive(pid):
                sigkill(pid)


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_one_api_process_is_a_child_too_and_cli_flag_overrides(tmp_path: Path) -> None:
    """``--api-processes`` on the command line wins over SEP_API_PROCESSES, as the other flags do."""
    import subprocess
    import sys

    from .procs import REPO, free_port, service_env, stop_processes

    port = free_port()
    env = service_env(f"sqlite:///{tmp_path / 'sep.db'}", SEP_PORT=str(port), SEP_WORKERS="0",
                      SEP_API_PROCESSES="2", SEP_READY_REQUIRES_WORKER="false")
    log = tmp_path / "serve.log"
    with log.open("wb") as out:
        proc = subprocess.Popen([sys.executable, "-m", "app.serve", "--api-processes", "1"], cwd=REPO, env=env,
                                stdout=out, stderr=subprocess.STDOUT)
    try:
        pid = wait_until(lambda: _try_pid(f"http://127.0.0.1:{port}"), 120, what="/healthz")
        assert _api(proc.pid) == [pid]
    finally:
        stop_processes([proc])
    assert proc.returncode == 0


def _try_pid(base_url: str) -> int | None:
    try:
        return _pid(base_url, timeout=2)
    except httpx.HTTPError:
        return None


def test_default_api_processes_is_two_where_there_are_two_cores() -> None:
    assert Settings(database_url="sqlite://").api_processes == min(2, os.cpu_count() or 1)
    assert Settings(database_url="sqlite://", api_processes=3).api_processes == 3


# -- request path ------------------------------------------------------------------------------------
def test_request_hash_of_an_inline_case_is_the_canonical_json_of_the_whole_request(cheap_case: dict) -> None:
    """The submit path serialises the case once and splices it into the request's canonical JSON;
    the result must stay byte for byte what earlier versions hashed and stored
    (``runs.request_hash``), or a retried Idempotency-Key would be refused after an upgrade."""
    for analysis in ({"method": "nominal", "history": False}, {"method": "montecarlo", "samples": 100, "seed": 3},
                     {}, {"method": "fosm"}):
        req = RunCreate.model_validate({"case": cheap_case, "analysis": analysis})
        assert req.case is not None
        spliced = _request_json(req, canonical_json(req.case.model_dump(mode="json")))
        assert spliced == canonical_json(req.model_dump(mode="json"))


def test_an_app_with_a_route_on_the_unscoped_ui_service_is_refused(settings: Settings) -> None:
    """Routes get the UI service through ``caller_ui`` (bound to the caller); one that asked for
    the plain ``ui_service`` would show every owner's runs, so the app refuses to be built."""
    router = APIRouter()

    @router.get("/leaky")
    def leaky(ui: Annotated[UiService, Depends(ui_service)]) -> None:  # pragma: no cover - never served
        return None

    with pytest.raises(RuntimeError, match="unscoped"):
        _refuse_unscoped((router,))
    app = create_app(settings)
    assert not app.dependency_overrides, "an override makes FastAPI rebuild every request's dependencies"
