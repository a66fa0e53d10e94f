"""Work limits (each refusal a 422 naming the field), the run-duration limit, re-validation of
stored cases, numerical failures as failed runs, and the default-order cursor."""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import update

from app.db import Database
from app.main import create_app
from app.models import Case
from app.settings import Settings

from .helpers import work_all, work_one


@pytest.fixture
def tight(settings: Settings) -> Settings:
    return settings.model_copy(update={"max_steps": 20_000, "max_history_rows": 2_000, "max_samples": 1_000})


@pytest.fixture
def tight_client(tight: Settings, database: Database) -> Iterator[TestClient]:
    with TestClient(create_app(tight, database), raise_server_exceptions=False) as c:
        yield c


def _integration(case: dict, **values: Any) -> dict:
    return {**case, "integration": {**case["integration"], **values}}


def _refused_field(r: Any) -> str:
    assert r.status_code == 422, r.text
    assert r.headers["content-type"] == "application/problem+json"
    errors = r.json()["errors"]
    assert len(errors) == 1
    assert errors[0]["field"] in r.json()["detail"]
    return str(errors[0]["field"])


def test_body_size_limit_is_a_problem(client: TestClient, settings: Settings) -> None:
    r = client.post("/v1/cases", content=b" " * (settings.max_body_bytes + 1),
                    headers={"Content-Type": "application/json"})
    assert r.status_code == 413 and r.json()["type"].endswith("/payload-too-large")
    assert str(settings.max_body_bytes) in r.json()["detail"]


def test_samples_limit_names_the_field(tight_client: TestClient, cheap_case: dict) -> None:
    r = tight_client.post("/v1/runs", json={"case": cheap_case, "analysis": {"method": "montecarlo",
                                                                          "samples": 1_001}})
    assert _refused_field(r) == "analysis.samples"
    ok = tight_client.post("/v1/runs", json={"case": cheap_case, "analysis": {"method": "montecarlo",
                                                                           "samples": 1_000}})
    assert ok.status_code == 202


def test_step_limit_names_the_field_inline_and_stored(tight_client: TestClient, cheap_case: dict) -> None:
    fine = _integration(cheap_case, step=1e-4)  # ~30 000 steps over the three spring quarter periods
    r = tight_client.post("/v1/runs", json={"case": fine, "analysis": {"history": False}})
    assert _refused_field(r) == "case.integration.step"
    assert "integration.step" in r.json()["errors"][0]["reason"]
    stored = tight_client.post("/v1/cases", json=fine).json()["id"]  # storing a case is not running it
    r = tight_client.post("/v1/runs", json={"case_id": stored, "analysis": {"history": False}})
    assert _refused_field(r) == "case_id"
    # the coast counts as well: a coarse step with a long coast is refused too
    r = tight_client.post("/v1/runs", json={"case": _integration(cheap_case, coast_duration_s=600.0),
                                            "analysis": {"history": False}})
    assert _refused_field(r) == "case.integration.step"


def test_history_limit_names_the_field(tight_client: TestClient, cheap_case: dict) -> None:
    case = _integration(cheap_case, step=0.001)  # ~3 000 rows kept at output_every 1
    r = tight_client.post("/v1/runs", json={"case": case})
    assert _refused_field(r) == "case.integration.output_every"
    assert tight_client.post("/v1/runs", json={"case": _integration(case, output_every=10)}).status_code == 202
    assert tight_client.post("/v1/runs", json={"case": case, "analysis": {"history": False}}).status_code == 202


def test_a_run_over_its_time_limit_fails_at_its_next_checkpoint(database: Database, settings: Settings,
                                                                client: TestClient, cheap_case: dict) -> None:
    rid = client.post("/v1/runs", json={"case": cheap_case, "analysis": {"method": "fosm"}}).json()["id"]
    checkpoints: list[float] = []

    def slow(*_a: Any, progress: Any, **_k: Any) -> dict:
        for i in range(1, 50):
            time.sleep(0.02)
            checkpoints.append(i / 50)
            progress(i / 50)
        return {"status": "ok"}

    limited = settings.model_copy(update={"max_run_seconds": 0.1})
    assert work_one(database, limited, slow) == (rid, "failed")
    assert len(checkpoints) < 20  # stopped early, not after the whole analysis
    run = client.get(f"/v1/runs/{rid}").json()
    assert run["status"] == "failed" and run["error"]["code"] == "time_limit"
    assert "SEP_MAX_RUN_SECONDS" in run["error"]["message"]


def test_a_stored_case_is_validated_again_when_run(database: Database, settings: Settings, client: TestClient,
                                                   cheap_case: dict) -> None:
    """A case stored under older, looser rules: refused at submission, and failed by the worker if
    it was already queued."""
    cid = client.post("/v1/cases", json=cheap_case).json()["id"]
    queued = client.post("/v1/runs", json={"case_id": cid}).json()["id"]
    broken = {**cheap_case, "bodies": {**cheap_case["bodies"], "spent": {
        **cheap_case["bodies"]["spent"], "mass_kg": {**cheap_case["bodies"]["spent"]["mass_kg"], "nominal": -5.0}}}}
    with database.write() as s:
        s.execute(update(Case).where(Case.id == cid).values(body=broken))
    r = client.post("/v1/runs", json={"case_id": cid})
    assert r.status_code == 422
    assert r.json()["errors"][0]["field"].startswith("case.bodies.spent.mass_kg")
    assert work_one(database, settings) == (queued, "failed")
    err = client.get(f"/v1/runs/{queued}").json()["error"]
    assert err["code"] == "invalid_case" and "mass_kg" in err["message"]


def test_a_diverging_case_is_a_failed_run_with_its_result(database: Database, settings: Settings,
                                                          client: TestClient, cheap_case: dict) -> None:
    """A real engine failure (an absurd 1e6 deg/s initial pitch rate at a coarse step).  The first
    step carries psi across +-90 deg, which the kernel reports as gimbal_lock (it used to
    integrate on through the singularity of eq (6) until the state overflowed: "diverged")."""
    case = _integration(cheap_case, step=0.5)
    case["mission"] = {**case["mission"], "q_deg_s": {**case["mission"]["q_deg_s"], "nominal": 1e6}}
    rid = client.post("/v1/runs", json={"case": case}).json()["id"]
    assert work_all(database, settings) == [(rid, "failed")]
    run = client.get(f"/v1/runs/{rid}").json()
    assert run["status"] == "failed"
    assert run["error"] == {"code": "numerical_failure", "message": run["result"]["reason"]}
    assert run["result"]["status"] == "gimbal_lock" and "90 deg" in run["result"]["reason"]
    assert client.get(f"/v1/runs/{rid}/timeseries").status_code == 409


def test_the_default_order_paginates_with_its_own_cursors(client: TestClient, cheap_case: dict) -> None:
    """Regression: decode_cursor parsed a date-time only for sort=created_at, so the cursors of
    the default -created_at were refused with 422."""
    ids = [client.post("/v1/runs", json={"case": {**cheap_case, "name": f"c{i}"}}).json()["id"] for i in range(5)]
    seen: list[str] = []
    url: str | None = "/v1/runs?limit=2"
    while url:
        page = client.get(url)
        assert page.status_code == 200, page.text
        seen += [i["id"] for i in page.json()["items"]]
        nxt = page.json()["next_cursor"]
        url = f"/v1/runs?limit=2&cursor={nxt}" if nxt else None
    assert seen == ids[::-1]
