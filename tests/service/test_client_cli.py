"""The pipeline client (sepengine.client) and the CLI's remote commands against a live server:
real `python -m app.serve` with worker processes, over real HTTP on 127.0.0.1."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from sepengine.client import ApiError, Client, Unreachable
from sepengine.examples import jeyakumar2006

from .procs import free_port, running_server

pytestmark = pytest.mark.slow
WEBHOOK_SECRET = "client-test-secret"


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    tmp = tmp_path_factory.mktemp("client")
    with running_server(f"sqlite:///{tmp / 'sep.db'}", tmp, workers=2,
                        extra_env={"SEP_WEBHOOK_SECRET": WEBHOOK_SECRET}) as srv:
        yield srv.base_url


def _fast_case(name: str = "fast", spent_mass_kg: float = 3200.0) -> dict:
    doc = jeyakumar2006().model_dump(mode="json")
    doc["name"] = name
    doc["integration"]["step"] = 0.1
    doc["bodies"]["spent"]["mass_kg"]["nominal"] = spent_mass_kg
    return doc


def _cli(*args: str, server: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "sepengine.cli", *args, "--server", server],
                          capture_output=True, text=True, timeout=300)


def test_submit_wait_returns_the_result_and_retries_are_idempotent(server: str) -> None:
    with Client(server) as c:
        run = c.submit(case=_fast_case(), analysis={"method": "fosm"}, idempotency_key="k-1", wait=True)
        assert run["status"] == "succeeded"
        stats = run["result"]["statistics"]
        assert stats["relative_velocity_m_s"]["std"] > 0.0
        again = c.submit(case=_fast_case(), analysis={"method": "fosm"}, idempotency_key="k-1")
        assert again["id"] == run["id"]
        assert run["id"] in {r["id"] for r in c.iter_runs(method="fosm", limit=1)}
        ts = c.timeseries(c.submit(case=_fast_case(), wait=True)["id"])
        assert ts["t_s"][0] == 0.0 and len(ts["t_s"]) == len(ts["relative_distance_m"])


def test_refusals_carry_the_field(server: str) -> None:
    bad = _fast_case()
    bad["bodies"]["ongoing"]["mass_kg"]["nominal"] = -5.0
    with Client(server) as c, pytest.raises(ApiError) as exc:
        c.push_case(bad)
    assert exc.value.status == 422
    assert "bodies.ongoing.mass_kg" in str(exc.value)


def test_unreachable_server() -> None:
    with Client(f"http://127.0.0.1:{free_port()}", timeout_s=2) as c, pytest.raises(Unreachable):
        c.health()


def test_cli_pipeline_commands_and_exit_codes(server: str, tmp_path: Path) -> None:
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps(_fast_case("a")))
    b.write_text(json.dumps(_fast_case("b", spent_mass_kg=3400.0)))
    pushed = _cli("cases", "push", str(a), server=server)
    assert pushed.returncode == 0, pushed.stderr
    case_id = pushed.stdout.strip()
    with Client(server) as c:
        assert c.get_case(case_id)["case"]["name"] == "a"
    ids = []
    for f in (a, b):
        out = _cli("submit", str(f), "--wait", "--json", server=server)
        assert out.returncode == 0, out.stderr
        ids.append(json.loads(out.stdout)["id"])
    cmp = _cli("compare", *ids, server=server)
    assert cmp.returncode == 0, cmp.stderr
    assert "bodies.spent.mass_kg.nominal" in cmp.stdout and "metrics.relative_velocity_m_s" in cmp.stdout
    listed = _cli("runs", "list", "--json", server=server)
    assert listed.returncode == 0 and set(ids) <= {r["id"] for r in json.loads(listed.stdout)["items"]}
    shown = _cli("runs", "show", ids[0], "--json", server=server)
    assert shown.returncode == 0 and json.loads(shown.stdout)["status"] == "succeeded"
    summary = _cli("runs", "show", ids[0], server=server)  # people get a summary, not the document
    assert summary.returncode == 0 and summary.stdout.startswith(f"run {ids[0]}   succeeded   method nominal")
    assert "relative_velocity_m_s" in summary.stdout and f"{server}/v1/runs/{ids[0]}/report" in summary.stdout
    assert _cli("runs", "show", "no-such-run", server=server).returncode == 2
    bad = tmp_path / "bad.json"
    doc = _fast_case()
    doc["springs"]["count"] = 0
    bad.write_text(json.dumps(doc))
    assert _cli("submit", str(bad), server=server).returncode == 2
    assert _cli("runs", "list", server=f"http://127.0.0.1:{free_port()}").returncode == 4


def test_submit_wait_prints_a_short_summary_with_bands_flags_and_rejected(server: str, tmp_path: Path) -> None:
    f = tmp_path / "mc.json"
    f.write_text(json.dumps(_fast_case("mc")))
    out = _cli("submit", str(f), "--method", "montecarlo", "--samples", "3000", "--seed", "5", "--wait",
               server=server)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert len(lines) < 30, out.stdout  # the whole document is thousands of lines: --json
    assert lines[0].split()[2:4] == ["succeeded", "method"] or "succeeded" in lines[0]
    assert any(line.startswith("samples 3000") and "rejected" in line for line in lines)
    assert "truncated to physical bodies" in out.stdout
    row = next(line for line in lines if line.strip().startswith("body_rate_deg_s.spent"))
    assert "deg/s" in row and "quantiles" in row
    assert "FOSM flags" in out.stdout and "/v1/runs/" in lines[-1]
    run_id = lines[0].split()[1]
    fosm = _cli("submit", str(f), "--method", "fosm", "--wait", server=server)
    assert fosm.returncode == 0 and "norm of Gaussian components" in fosm.stdout, fosm.stdout
    with Client(server) as c:
        doc = c.get_run(run_id)
    full = _cli("runs", "show", run_id, "--json", server=server)
    assert json.loads(full.stdout) == doc


def test_labels_and_a_webhook_from_worker_processes(server: str, tmp_path: Path) -> None:
    """Labels through the client and the CLI; a completion webhook sent by a real worker process's
    sender thread to a loopback receiver, once, signed."""
    import hashlib
    import hmac
    import http.server
    import threading
    import time

    got: list[tuple[str, bytes]] = []

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_POST(self) -> None:
            got.append((self.headers["X-Sepengine-Signature"], self.rfile.read(int(self.headers["Content-Length"]))))
            self.send_response(204)
            self.end_headers()

        def log_message(self, *args: object) -> None:
            pass

    rx = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=rx.serve_forever, daemon=True).start()
    try:
        with Client(server) as c:
            case = c.create_case(_fast_case("labelled"), labels={"mission": "m1"})
            assert case["labels"] == {"mission": "m1"}
            assert [x["id"] for x in c.list_cases(labels={"mission": "m1"})["items"]] == [case["id"]]
            run = c.submit(case_id=case["id"], labels={"mission": "m1", "iteration": "1"}, wait=True,
                           callback_url=f"http://127.0.0.1:{rx.server_address[1]}/hook")
            assert run["status"] == "succeeded" and run["labels"] == {"mission": "m1", "iteration": "1"}
            deadline = time.monotonic() + 30
            while c.webhook(run["id"])["state"] != "delivered" and time.monotonic() < deadline:
                time.sleep(0.2)
            assert [a["status_code"] for a in c.webhook(run["id"])["attempts"]] == [204]
            assert [r["id"] for r in c.list_runs(labels={"mission": "m1", "iteration": "1"})["items"]] == [run["id"]]
        ((sig, body),) = got
        assert sig == "sha256=" + hmac.new(WEBHOOK_SECRET.encode(), body, hashlib.sha256).hexdigest()
        assert json.loads(body)["run_id"] == run["id"]
    finally:
        rx.shutdown()
        rx.server_close()
    f = tmp_path / "c.json"
    f.write_text(json.dumps(_fast_case("cli-labelled")))
    out = _cli("submit", str(f), "--label", "mission=cli", "--label", "iteration=2", "--json", server=server)
    assert out.returncode == 0, out.stderr
    rid = json.loads(out.stdout)["id"]
    listed = _cli("runs", "list", "--label", "mission=cli", "--json", server=server)
    assert listed.returncode == 0 and [r["id"] for r in json.loads(listed.stdout)["items"]] == [rid]
    assert _cli("runs", "list", "--label", "no-equals", server=server).returncode == 2
    assert _cli("submit", str(f), "--label", "Bad=x", server=server).returncode == 2  # the server's 422
    assert _cli("submit", str(f), "--callback-url", "http://example.com/", server=server).returncode == 2
    pushed = _cli("cases", "push", str(f), "--label", "mission=cli", server=server)
    assert pushed.returncode == 0, pushed.stderr
