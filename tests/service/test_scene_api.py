"""GET /v1/runs/{id}/clearance/scene (issue 15 item 4): the 3-D scene at the minimum envelope
clearance through the router -> UiService -> export pool layering, the engine's own scene; a 404
problem for every run that has none; the run page carries the viewer only when there is one."""

from __future__ import annotations

import json

import pytest
from fastapi.testclient import TestClient

from app.db import Database
from app.middleware import UI_CSP, VIEWER_CSP
from app.settings import Settings
from sepengine.analysis import AnalysisSpec, run_analysis
from sepengine.examples import jeyakumar2006_envelopes
from sepengine.scene import clearance_scene

from .helpers import work_all


@pytest.fixture
def settings(db_url: str) -> Settings:
    # threads: the pool's code path without spawning a process per test (the browser test
    # tests/ui/test_scene_browser.py runs the real service with its process pool)
    return Settings(database_url=db_url, workers=0, export_pool="thread")


def test_scene_of_an_envelope_run(client: TestClient, database: Database, settings: Settings,
                                  cheap_case: dict) -> None:
    case = jeyakumar2006_envelopes()
    env_run = client.post("/v1/runs", json={"case": case.model_dump(mode="json"),
                                            "analysis": {"method": "nominal", "history": False}}).json()
    plain = client.post("/v1/runs", json={"case": cheap_case, "analysis": {"method": "nominal"}}).json()
    work_all(database, settings)
    queued = client.post("/v1/runs", json={"case_id": env_run["case_id"], "analysis": {"method": "nominal"}}).json()

    r = client.get(f"/v1/runs/{env_run['id']}/clearance/scene")
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "application/json"
    body = r.json()
    result = client.get(f"/v1/runs/{env_run['id']}").json()["result"]
    assert body == json.loads(clearance_scene(result, case).model_dump_json())  # the engine's scene
    assert body["frame"] == "CBI" and body["unit"] == "m"
    assert body["distance_m"] == result["metrics"]["envelope"]["min_clearance_m"]
    assert {w["shape"] for w in body["witness"].values()} == {"antenna", "adapter_cone"}
    assert [len(b["shapes"]) for b in body["bodies"]] == [2, 2]
    # the engine's run gives the same numbers as the service's
    assert body["distance_m"] == run_analysis(case, AnalysisSpec(history=False))["metrics"]["envelope"]["min_clearance_m"]
    assert client.get(f"/v1/runs/{env_run['id']}/clearance/scene").content == r.content  # cached, same bytes

    for run_id, why in ((plain["id"], "no clearance scene"), (queued["id"], "is queued"), ("no-such-run", "")):
        nf = client.get(f"/v1/runs/{run_id}/clearance/scene")
        assert nf.status_code == 404, (run_id, nf.text)
        assert nf.headers["content-type"].startswith("application/problem+json")
        assert why in nf.json()["detail"]

    resp = client.get(f"/ui/runs/{env_run['id']}")
    # the viewer's page may run this origin's scripts, no inline one; other pages none at all
    assert resp.headers["content-security-policy"] == VIEWER_CSP
    assert "script-src 'self';" in VIEWER_CSP and "unsafe" not in VIEWER_CSP
    page = resp.text
    assert f'data-scene-url="/v1/runs/{env_run["id"]}/clearance/scene"' in page
    assert '<script src="/ui/static/view3d.js" defer></script>' in page
    assert "minimum clearance 12.97 mm" in page  # the text the page shows without script
    for other in (plain["id"], queued["id"]):
        other_page = client.get(f"/ui/runs/{other}")
        assert "data-scene-url" not in other_page.text and "view3d.js" not in other_page.text
        assert other_page.headers["content-security-policy"] == UI_CSP


def test_the_viewer_script_is_served(client: TestClient) -> None:
    r = client.get("/ui/static/view3d.js")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/javascript")
    assert "getContext" in r.text and "://" not in r.text  # names no other host
