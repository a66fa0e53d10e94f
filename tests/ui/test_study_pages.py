"""The study pages of /ui over HTTP (issue 16 item 5): the list with its filters, a study page
with its facts, best point, plots and a row per point linking to the point's run, the reload of a
live study, and the cancel form (same-origin, through ``StudyService.cancel``).  In a real
browser: tests/ui/test_study_browser.py."""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from service.helpers import work_all

from app.db import Database, upgrade_to_head
from app.main import create_app
from app.settings import Settings

from .conftest import _case

SOBOL = {"name": "cg and stiffness", "design": "sobol", "points": 8, "seed": 2006,
         "variables": [{"path": "bodies.ongoing.cg_y_m", "lower": -0.02, "upper": 0.03},
                       {"path": "springs.stiffness_n_per_m[3]", "lower": 8000.0, "upper": 11000.0}],
         "analysis": {"method": "fosm", "requirements": [{"output": "body_rate_deg_s.ongoing", "max": 3.5}]}}


@dataclass(frozen=True)
class Studies:
    url: str
    done: str  # a finished 8-point FOSM study
    queued: str  # a study submitted after the queue was drained


def seed_studies(url: str) -> Studies:
    upgrade_to_head(url)
    settings = Settings(database_url=url, workers=0, export_pool="thread")
    db = Database.connect(url)
    try:
        with TestClient(create_app(settings, db)) as c:
            r = c.post("/v1/studies", json={"case": _case(), "study": SOBOL, "labels": {"mission": "x"}})
            assert r.status_code == 202, r.text
            done = r.json()["id"]
            assert all(o == "succeeded" for _, o in work_all(db, settings))
            q = c.post("/v1/studies", json={"case": _case(), "study": {**SOBOL, "name": "later", "points": 2}})
            queued = q.json()["id"]
    finally:
        db.dispose()
    return Studies(url=url, done=done, queued=queued)


@pytest.fixture(scope="module")
def studies(tmp_path_factory: pytest.TempPathFactory) -> Studies:
    return seed_studies(f"sqlite:///{Path(tmp_path_factory.mktemp('studies')) / 's.db'}")


@pytest.fixture(scope="module")
def client(studies: Studies) -> Iterator[TestClient]:
    db = Database.connect(studies.url)
    with TestClient(create_app(Settings(database_url=studies.url, workers=0, export_pool="thread"), db),
                    raise_server_exceptions=False) as c:
        yield c
    db.dispose()


def test_the_studies_list_and_its_filters(client: TestClient, studies: Studies) -> None:
    page = client.get("/ui/studies")
    assert page.status_code == 200
    assert f'href="/ui/studies/{studies.done}"' in page.text and f'href="/ui/studies/{studies.queued}"' in page.text
    assert "mission:x" in page.text
    only = client.get("/ui/studies", params={"status": "succeeded"}).text
    assert studies.done in only and studies.queued not in only
    labelled = client.get("/ui/studies", params={"label": "mission:x"}).text
    assert studies.done in labelled and studies.queued not in labelled
    bad = client.get("/ui/studies", params={"label": "no-colon"})
    assert bad.status_code == 422 and 'role="alert"' in bad.text
    assert 'href="/ui/studies"' in client.get("/ui/runs").text  # the header links to the list


def test_a_study_page_shows_points_best_point_and_plots(client: TestClient, studies: Studies) -> None:
    s = client.get(f"/v1/studies/{studies.done}").json()
    table = client.get(f"/v1/studies/{studies.done}/table").json()
    r = client.get(f"/ui/studies/{studies.done}")
    assert r.status_code == 200
    html = r.text
    assert 'http-equiv="refresh"' not in html and "cancel-button" not in html  # finished
    assert "succeeded, 8 of 8 points finished (100 %)" in html
    # a row per point, each linking to its run, with its verdict
    body = html.split('id="points"', 1)[1]
    for p in s["point_runs"]:
        assert f'href="/ui/runs/{p["run_id"]}"' in body
    assert len(re.findall(r'<tr class="verdict-', body)) == 8
    assert body.count("verdict-not-met") == sum(p["verdict"] == "not met" for p in s["point_runs"]) > 0
    assert "ongoing body rate |omega| &lt;= 3.5 deg/s: margin" in body or "margin at P" in body
    # the best point is the table's
    best = table["best"]
    best_html = html.split('id="best-point"', 1)[1].split("</p>", 1)[0]
    assert f'/ui/runs/{s["point_runs"][best["point"]]["run_id"]}' in best_html and "met" in best_html
    # its plots, served by the API: the feasibility map and the requirement's response drawn, the
    # other outputs' responses linked
    assert html.count("<img ") == 2
    for name in ("feasibility", "response.body_rate_deg_s.ongoing"):
        assert f'src="/v1/studies/{studies.done}/plots/{name}.png"' in html
        assert client.get(f"/v1/studies/{studies.done}/plots/{name}.png").status_code == 200
    more = html.split('id="more-plots"', 1)[1].split("</p>", 1)[0]
    assert f'href="/v1/studies/{studies.done}/plots/response.gap_m.svg"' in more
    assert f'href="/v1/studies/{studies.done}/table.csv"' in html
    # and each point's run page links back to its study
    p3 = s["point_runs"][3]
    run = client.get(f"/v1/runs/{p3['run_id']}").json()
    assert (run["study_id"], run["point_index"]) == (studies.done, 3)
    assert f'href="/ui/studies/{studies.done}">point 3 of study' in client.get(f"/ui/runs/{p3['run_id']}").text


def test_a_live_study_reloads_and_offers_cancel(client: TestClient, studies: Studies) -> None:
    html = client.get(f"/ui/studies/{studies.queued}").text
    assert 'http-equiv="refresh"' in html and "cancel-button" in html and "queued, 0 of 2" in html
    assert "<img " not in html and "Plots appear once a point has finished" in html
    assert client.get("/ui/studies/00000000-0000-0000-0000-000000000000").status_code == 404


def test_the_cancel_form_is_same_origin_only(tmp_path: Path) -> None:
    s = seed_studies(f"sqlite:///{tmp_path / 'c.db'}")
    db = Database.connect(s.url)
    with TestClient(create_app(Settings(database_url=s.url, workers=0, export_pool="thread"), db)) as c:
        refused = c.post(f"/ui/studies/{s.queued}/cancel", headers={"Origin": "http://evil.example"})
        assert refused.status_code == 403
        assert c.get(f"/v1/studies/{s.queued}").json()["status"] == "queued"
        r = c.post(f"/ui/studies/{s.queued}/cancel", headers={"Origin": "http://testserver"}, follow_redirects=False)
        assert r.status_code == 303 and r.headers["location"] == f"/ui/studies/{s.queued}"
        assert c.get(f"/v1/studies/{s.queued}").json()["status"] == "cancelled"
        again = c.post(f"/ui/studies/{s.done}/cancel", headers={"Origin": "http://testserver"})
        assert again.status_code == 409 and 'role="alert"' in again.text
    db.dispose()
