"""/v1/cases and the problem+json error contract."""

from __future__ import annotations

import copy

from fastapi.testclient import TestClient

PROBLEM = "application/problem+json"


def _assert_problem(r, status: int) -> dict:
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith(PROBLEM)
    body = r.json()
    assert {"type", "title", "status", "detail"} <= set(body)
    assert body["status"] == status
    assert "Traceback" not in r.text
    return body


def test_store_and_read_case(client: TestClient, paper_case: dict) -> None:
    r = client.post("/v1/cases", json=paper_case)
    assert r.status_code == 201, r.text
    out = r.json()
    assert r.headers["location"] == f"/v1/cases/{out['id']}"
    assert out["name"] == "jeyakumar2006" and out["parent_id"] is None
    assert out["case"] == paper_case
    got = client.get(r.headers["location"])
    assert got.status_code == 200 and got.json() == out


def test_new_version_names_its_parent(client: TestClient, paper_case: dict) -> None:
    parent = client.post("/v1/cases", json=paper_case).json()
    v2 = copy.deepcopy(paper_case)
    v2["bodies"]["spent"]["mass_kg"]["nominal"] = 3300.0
    child = client.post("/v1/cases", params={"parent_id": parent["id"]}, json=v2)
    assert child.status_code == 201 and child.json()["parent_id"] == parent["id"]
    assert child.json()["content_hash"] != parent["content_hash"]
    body = _assert_problem(client.post("/v1/cases", params={"parent_id": "nope"}, json=v2), 422)
    assert body["errors"][0]["field"] == "parent_id"


def test_cases_are_immutable(client: TestClient, paper_case: dict) -> None:
    cid = client.post("/v1/cases", json=paper_case).json()["id"]
    for method in ("put", "patch", "delete"):
        _assert_problem(client.request(method, f"/v1/cases/{cid}", json=paper_case), 405)


def test_list_cases_keyset_pagination(client: TestClient, paper_case: dict) -> None:
    ids = []
    for i in range(5):
        c = {**paper_case, "name": f"case{i}"}
        ids.append(client.post("/v1/cases", json=c).json()["id"])
    seen, cursor = [], None
    while True:
        params = {"limit": 2, **({"cursor": cursor} if cursor else {})}
        page = client.get("/v1/cases", params=params).json()
        seen += [c["id"] for c in page["items"]]
        cursor = page["next_cursor"]
        if cursor is None:
            break
    assert seen == ids
    _assert_problem(client.get("/v1/cases", params={"limit": 101}), 422)
    _assert_problem(client.get("/v1/cases", params={"cursor": "garbage"}), 422)


def test_physically_impossible_case_names_the_field(client: TestClient, paper_case: dict) -> None:
    bad = copy.deepcopy(paper_case)
    bad["bodies"]["ongoing"]["mass_kg"]["nominal"] = -5.0
    body = _assert_problem(client.post("/v1/cases", json=bad), 422)
    assert body["errors"] == [{"field": "bodies.ongoing.mass_kg", "reason": "the mass must be positive"}]

    bad = copy.deepcopy(paper_case)
    bad["bodies"]["spent"]["ixx_kg_m2"]["nominal"] = 1.0  # no rigid body has this tensor
    body = _assert_problem(client.post("/v1/cases", json=bad), 422)
    assert body["errors"][0]["field"] == "bodies.spent.inertia"
    assert "positive definite" in body["errors"][0]["reason"]

    bad = copy.deepcopy(paper_case)
    bad["springs"]["station_spent_m"] = 6.0
    body = _assert_problem(client.post("/v1/cases", json=bad), 422)
    assert body["errors"][0]["field"] == "springs.station_spent_m"


def test_schema_errors_name_the_field(client: TestClient, paper_case: dict) -> None:
    bad = copy.deepcopy(paper_case)
    del bad["mission"]["position_eci_m"]
    bad["springs"]["count"] = 0
    bad["extra"] = 1
    body = _assert_problem(client.post("/v1/cases", json=bad), 422)
    fields = {e["field"] for e in body["errors"]}
    assert {"mission.position_eci_m", "springs.count", "extra"} <= fields


def test_invalid_json_and_oversized_body(client: TestClient) -> None:
    r = client.post("/v1/cases", content=b"{not json", headers={"content-type": "application/json"})
    body = _assert_problem(r, 422)
    assert "JSON" in body["detail"]
    big = b'{"name": "' + b"x" * (300 * 1024) + b'"}'
    _assert_problem(client.post("/v1/cases", content=big, headers={"content-type": "application/json"}), 413)


def test_unknown_case_and_route(client: TestClient) -> None:
    _assert_problem(client.get("/v1/cases/does-not-exist"), 404)
    _assert_problem(client.get("/v1/nothing-here"), 404)


def test_idempotency_key_on_cases(client: TestClient, paper_case: dict) -> None:
    """The same key with the same body is the same case (201, then 200 replays, one row); with a
    different body (or parent) it is refused as the runs endpoint refuses it (422)."""
    first = client.post("/v1/cases", json=paper_case, headers={"Idempotency-Key": "c1"})
    assert first.status_code == 201, first.text
    again = client.post("/v1/cases", json=paper_case, headers={"Idempotency-Key": "c1"})
    assert again.status_code == 200 and again.json() == first.json()
    assert again.headers["location"] == f"/v1/cases/{first.json()['id']}"
    other = copy.deepcopy(paper_case)
    other["name"] = "another case"
    body = _assert_problem(client.post("/v1/cases", json=other, headers={"Idempotency-Key": "c1"}), 422)
    assert "idempotency-key" in body["type"]
    reparented = client.post("/v1/cases", json=paper_case, params={"parent_id": first.json()["id"]},
                             headers={"Idempotency-Key": "c1"})
    _assert_problem(reparented, 422)
    # without a key, or with a new one, the same body is stored again (cases are versions, not sets)
    assert client.post("/v1/cases", json=paper_case).status_code == 201
    assert client.post("/v1/cases", json=paper_case, headers={"Idempotency-Key": "c2"}).status_code == 201
    assert len(client.get("/v1/cases").json()["items"]) == 3


def test_concurrent_posts_with_one_key_store_one_case(client: TestClient, paper_case: dict) -> None:
    import threading

    codes: list[int] = []
    ids: set[str] = set()

    def post() -> None:
        r = client.post("/v1/cases", json=paper_case, headers={"Idempotency-Key": "race"})
        codes.append(r.status_code)
        ids.add(r.json()["id"])

    threads = [threading.Thread(target=post) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(codes) == [200, 200, 200, 201] and len(ids) == 1
    assert len(client.get("/v1/cases").json()["items"]) == 1


def test_readyz_logs_no_migration_lines(client: TestClient, caplog) -> None:
    """Probes call /readyz every few seconds: it must not log (Alembic's MigrationContext logged
    two lines per call), and it still reads the database's revision each time."""
    import logging

    client.get("/readyz")
    caplog.clear()
    with caplog.at_level(logging.DEBUG):
        for _ in range(3):
            assert client.get("/readyz").json()["checks"]["migrations"] == "ok"
    assert [r.getMessage() for r in caplog.records if r.name.startswith("alembic")] == []
    assert [r.getMessage() for r in caplog.records if r.levelno >= logging.INFO and r.name != "httpx"] == []
