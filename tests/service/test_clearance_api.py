"""Issue 15's done-when over real HTTP with worker processes: the paper's case with a cylinder-cone
adapter envelope on the stage and a cylinder with a protruding antenna box on the satellite
(``examples.jeyakumar2006_envelopes``) reports its minimum clearance, time and witness shapes,
shows the side view on its run page and in its report, and its Monte Carlo gives the probability
of a clearance below the 10 mm margin with its bound."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from sepengine.analysis import AnalysisSpec, run_analysis
from sepengine.examples import jeyakumar2006_envelopes

from .procs import Server, running_server, wait_until

pytestmark = pytest.mark.timeout(1200)


@pytest.fixture(scope="module")
def expected() -> dict:
    """The engine's own nominal result, first: it also fills Numba's cache for the workers (with a
    small Monte Carlo, the parallel batch entry point too), so they load compiled kernels."""
    run_analysis(jeyakumar2006_envelopes(), AnalysisSpec(method="montecarlo", samples=64, seed=1))
    return run_analysis(jeyakumar2006_envelopes(), AnalysisSpec())


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory, expected: dict) -> Iterator[Server]:
    tmp = tmp_path_factory.mktemp("clearance")
    with running_server(f"sqlite:///{tmp / 'clearance.db'}", tmp, workers=1, ready_timeout=900.0) as s:
        yield s


def _wait(c: httpx.Client, run_id: str, timeout: float = 600.0) -> dict:
    def final() -> dict | None:
        run = c.get(f"/v1/runs/{run_id}").json()
        return run if run["status"] in ("succeeded", "failed", "cancelled") else None

    return wait_until(final, timeout, what=f"run {run_id} to finish")


def test_envelope_case_over_http(server: Server, expected: dict) -> None:
    case = jeyakumar2006_envelopes().model_dump(mode="json")
    # the first plot starts the export pool's process (imports matplotlib and the engine): on a
    # loaded machine that alone can pass the fixtures' 30 s client timeout
    with httpx.Client(base_url=server.base_url, timeout=300.0) as c:
        stored = c.post("/v1/cases", json=case)
        assert stored.status_code == 201, stored.text
        case_id = stored.json()["id"]
        r = c.post("/v1/runs", json={"case_id": case_id, "analysis": {"method": "nominal"}})
        assert r.status_code == 202, r.text
        run = _wait(c, r.json()["id"])
        assert run["status"] == "succeeded", run
        env = run["result"]["metrics"]["envelope"]
        assert env == expected["metrics"]["envelope"]
        assert env["shapes"] == {"ongoing": "antenna", "spent": "adapter_cone"}
        assert 0.0 < env["min_clearance_m"] <= env["initial_clearance_m"] < 0.02
        assert env["min_clearance_time_s"] is not None and env["margin_m"] == 0.010
        assert set(env["witness_spent_frame_m"]) == {"ongoing", "spent"}
        assert "envelope_clearance_m" in c.get(f"/v1/runs/{run['id']}/timeseries").json()

        side = c.get(f"/v1/runs/{run['id']}/plots/envelope_side.png")
        assert side.status_code == 200 and side.headers["content-type"] == "image/png"
        assert side.content.startswith(b"\x89PNG")
        assert c.get(f"/v1/runs/{run['id']}/plots/envelope_end.svg").status_code == 200
        assert c.get(f"/v1/runs/{run['id']}/plots/envelope_clearance.png").status_code == 200
        page = c.get(f"/ui/runs/{run['id']}")
        assert page.status_code == 200
        assert f"/v1/runs/{run['id']}/plots/envelope_side.png" in page.text
        assert "minimum envelope clearance" in page.text
        report = c.get(f"/v1/runs/{run['id']}/report")
        assert report.status_code == 200
        assert "side view of the envelopes at the minimum clearance" in report.text
        assert report.text.count("data:image/png;base64,") >= 8

        mc = c.post("/v1/runs", json={"case_id": case_id,
                                       "analysis": {"method": "montecarlo", "samples": 400, "seed": 7}})
        assert mc.status_code == 202, mc.text
        mrun = _wait(c, mc.json()["id"])
        assert mrun["status"] == "succeeded", mrun
        cp = mrun["result"]["clearance_probability"]
        assert cp["margin_m"] == 0.010 and cp["confidence"] == 0.95
        assert cp["n"] == mrun["result"]["statistics"]["min_clearance_m"]["n"] > 0
        assert cp["lower"] <= cp["probability"] <= cp["upper"] < 1.0
        hist = c.get(f"/v1/runs/{mrun['id']}/plots/clearance_histogram.png")
        assert hist.status_code == 200 and hist.content.startswith(b"\x89PNG")
        mpage = c.get(f"/ui/runs/{mrun['id']}")
        assert "clearance_histogram.png" in mpage.text


def test_envelope_mesh_file_is_refused_by_the_service(server: Server) -> None:
    """The service takes inline meshes only: a ``file`` is a 422 naming the field."""
    case = jeyakumar2006_envelopes().model_dump(mode="json")
    case["bodies"]["spent"]["envelope"].append({"kind": "mesh", "name": "nozzle", "file": "nozzle.stl"})
    with server.client() as c:
        r = c.post("/v1/cases", json=case)
        assert r.status_code == 422
        fields = [e["field"] for e in r.json().get("errors", [])]
        assert any(f.startswith("bodies.spent.envelope.2") for f in fields), r.json()


def test_cli_reads_a_mesh_file_relative_to_the_case(tmp_path: Path) -> None:
    """``sepengine`` resolves ``{"kind": "mesh", "file": ...}`` relative to the case file."""
    import json
    import struct

    from sepengine.cli import load_case

    tri = [((0.0, 0.0, 7.5), (0.1, 0.0, 7.7), (0.0, 0.1, 7.7)), ((0.0, 0.0, 7.5), (0.0, 0.1, 7.7), (-0.1, 0.0, 7.7)),
           ((0.0, 0.0, 7.5), (-0.1, 0.0, 7.7), (0.1, 0.0, 7.7)), ((0.1, 0.0, 7.7), (-0.1, 0.0, 7.7), (0.0, 0.1, 7.7))]
    data = b"\0" * 80 + struct.pack("<I", len(tri))
    for t in tri:
        data += struct.pack("<12f", 0, 0, 0, *t[0], *t[1], *t[2]) + b"\0\0"
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "probe.stl").write_bytes(data)
    case = jeyakumar2006_envelopes().model_dump(mode="json")
    case["bodies"]["spent"]["envelope"].append({"kind": "mesh", "name": "probe", "file": "meshes/probe.stl"})
    path = tmp_path / "case.json"
    path.write_text(json.dumps(case))
    loaded = load_case(str(path))
    mesh = loaded.bodies.spent.envelope[-1]
    assert mesh.kind == "mesh" and len(mesh.vertices_m) == 4 and len(mesh.faces) == 4
