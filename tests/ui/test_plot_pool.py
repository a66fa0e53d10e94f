"""Plots drawn in the export pool (issue 17.4): the routes hand a plot that is not cached to
``app.exports.ExportPool`` (a spawned process by default), which draws the same bytes the API
process drew before; the API process still checks the run and the name, and keeps the cache.

SVG: matplotlib writes the time of drawing (``dc:date``) and random element ids into every SVG
(``svg.hashsalt`` unset), so two in-process renders already differ; SVGs are compared with those
two normalised, PNGs byte for byte."""

from __future__ import annotations

import re
from collections.abc import Iterator, Sequence

import pytest
from fastapi.testclient import TestClient

from app import exports
from app.db import Database
from app.main import create_app
from app.services import CaseService, RunService
from app.settings import Settings
from app.ui_service import Format, UiService

from .conftest import Seeded


def _svg(data: bytes) -> str:
    s = re.sub(r"<dc:date>[^<]*</dc:date>", "", data.decode())
    return re.sub(r'(id="|#)([a-z])[0-9a-f]{10}\b', r"\1\2ID", s)


def _same(a: bytes, b: bytes, fmt: str) -> bool:
    return a == b if fmt == "png" else _svg(a) == _svg(b)


@pytest.fixture(scope="module")
def local(seeded: Seeded) -> Iterator[UiService]:
    """The in-process drawing (no renderer), as before the pool."""
    db = Database.connect(seeded.url)
    settings = Settings(database_url=seeded.url, workers=0)
    yield UiService(RunService(db, settings), CaseService(db))
    db.dispose()


@pytest.fixture(scope="module")
def pool(seeded: Seeded) -> Iterator[exports.ExportPool]:
    p = exports.ExportPool(Settings(database_url=seeded.url, workers=0))
    yield p
    p.shutdown()


def test_normaliser_sees_a_real_difference(local: UiService, seeded: Seeded) -> None:
    """The SVG comparison can fail: a different plot of the same run is not 'the same'."""
    a = local.run_plot(seeded.nominal, "distance", "svg")
    b = local.run_plot(seeded.nominal, "velocity", "svg")
    assert not _same(a, b, "svg")


@pytest.mark.parametrize("fmt", ["png", "svg"])
def test_pool_draws_the_same_bytes_for_every_kind_of_run(
        local: UiService, pool: exports.ExportPool, seeded: Seeded, fmt: Format) -> None:
    checked = 0
    for run_id in (seeded.nominal, seeded.fosm, seeded.montecarlo):
        names = local.plot_names(local.runs.get(run_id))
        assert names, run_id
        for name in names:
            here = local.draw_run_plot(local.runs.get(run_id), name, fmt)
            there = pool.run_plot(run_id, name, fmt)
            assert _same(here, there, fmt), (run_id, name, fmt)
            checked += 1
    assert isinstance(pool._executor, exports.cf.ProcessPoolExecutor)
    assert checked >= 5 + 5 + 10  # nominal plots, FOSM tornados, MC tornados and histograms


def test_pool_draws_the_same_comparison(local: UiService, pool: exports.ExportPool, seeded: Seeded) -> None:
    ids = [seeded.nominal, seeded.nominal_stiff]
    here = local.draw_compare_plot([local.runs.get(i) for i in ids], "velocity", "png")
    assert here == pool.compare_plot(ids, "velocity", "png")


class _Refuse(Exception):
    pass


def test_routes_draw_in_the_pool_not_in_the_api_process(seeded: Seeded, local: UiService,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    """With drawing refused in this (the API) process, the plot routes, the comparison and the
    report still answer - from the spawned pool - with the same PNG as the in-process drawing."""
    expected = {(seeded.nominal, "attitude"): local.draw_run_plot(local.runs.get(seeded.nominal), "attitude", "png"),
                (seeded.montecarlo, "histogram.gap_m"):
                    local.draw_run_plot(local.runs.get(seeded.montecarlo), "histogram.gap_m", "png")}

    def refuse(*_: object) -> bytes:
        raise _Refuse("drawn in the API process")

    monkeypatch.setattr(UiService, "draw_run_plot", refuse)
    monkeypatch.setattr(UiService, "draw_compare_plot", refuse)
    db = Database.connect(seeded.url)
    try:
        with TestClient(create_app(Settings(database_url=seeded.url, workers=0), db),
                        raise_server_exceptions=False) as c:
            for (run_id, name), png in expected.items():
                r = c.get(f"/v1/runs/{run_id}/plots/{name}.png")
                assert r.status_code == 200 and r.content == png, (run_id, name, r.text[:200])
            r = c.get("/v1/compare/plots/distance.png", params={"run_id": [seeded.nominal, seeded.nominal_stiff]})
            assert r.status_code == 200 and r.content.startswith(b"\x89PNG")
            assert c.get(f"/v1/runs/{seeded.fosm}/report").status_code == 200
            assert isinstance(c.app.state.exports._executor, exports.cf.ProcessPoolExecutor)  # type: ignore[attr-defined]
    finally:
        db.dispose()


class _Counting:
    def __init__(self) -> None:
        self.calls: list[tuple[object, ...]] = []

    def run_plot(self, run_id: str, name: str, fmt: Format) -> bytes:
        self.calls.append((run_id, name, fmt))
        return b"drawn"

    def compare_plot(self, run_ids: Sequence[str], name: str, fmt: Format) -> bytes:
        self.calls.append((tuple(run_ids), name, fmt))
        return b"compared"


def test_renderer_is_asked_once_and_only_for_a_checked_plot(local: UiService, seeded: Seeded) -> None:
    """The API process answers the 404s itself and caches what the renderer drew."""
    from app.problems import NotFound

    r = _Counting()
    ui = UiService(local.runs, local.cases, renderer=r)
    for bad in ((seeded.nominal, "histogram.gap_m"), (seeded.queued, "distance"), ("no-such-run", "distance"),
                (seeded.nominal_nohistory, "distance")):
        with pytest.raises(NotFound):
            ui.run_plot(*bad, "png")
    with pytest.raises(NotFound):
        ui.compare_plot([seeded.nominal, seeded.fosm], "velocity", "png")
    assert r.calls == []
    assert ui.run_plot(seeded.fosm, "sensitivity.gap_m", "svg") == b"drawn"
    assert ui.run_plot(seeded.fosm, "sensitivity.gap_m", "svg") == b"drawn"
    assert ui.compare_plot([seeded.nominal, seeded.nominal_stiff], "velocity", "png") == b"compared"
    assert r.calls == [(seeded.fosm, "sensitivity.gap_m", "svg"),
                       ((seeded.nominal, seeded.nominal_stiff), "velocity", "png")]


def test_thread_setting_draws_in_a_thread(seeded: Seeded, local: UiService) -> None:
    db = Database.connect(seeded.url)
    try:
        s = Settings(database_url=seeded.url, workers=0, export_pool="thread")
        with TestClient(create_app(s, db)) as c:
            r = c.get(f"/v1/runs/{seeded.fosm}/plots/sensitivity.gap_m.png")
            assert r.status_code == 200
            assert r.content == local.draw_run_plot(local.runs.get(seeded.fosm), "sensitivity.gap_m", "png")
            assert isinstance(c.app.state.exports._executor, exports.cf.ThreadPoolExecutor)  # type: ignore[attr-defined]
    finally:
        db.dispose()
