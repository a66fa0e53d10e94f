"""The illustrative small-satellite ring example (issue 13 item 6) and ``sepengine example --list``."""

from __future__ import annotations

import numpy as np
import pytest

from sepengine import batch, cli
from sepengine import layout as L
from sepengine.examples import EXAMPLES, SMALLSAT_RING_CURVE, smallsat_ring
from sepengine.results import outputs
from sepengine.separation import simulate
from sepengine.stepping import step_for


def test_the_ring_example_is_a_plunger_case_with_a_curve_that_runs():
    case = smallsat_ring()
    sp = case.springs
    assert sp.model == "plunger" and sp.force_curve == SMALLSAT_RING_CURVE and 4 <= sp.count <= 8
    assert 50.0 <= case.bodies.ongoing.mass_kg.nominal <= 150.0 <= 500.0 <= case.bodies.spent.mass_kg.nominal <= 1500.0
    assert "illustrative" in case.description.lower()
    paths = {p.path for p in batch.parameters(case)}
    assert {f"springs.force_curve_scale[{j}]" for j in range(sp.count)} <= paths
    a = batch.pack(case)
    res = simulate(a.params, a.springs, a.points, step_for(case))
    assert res.status[0] == L.STATUS_OK and res.events[0] == sp.count
    v_r = outputs(a.params, res)["relative_velocity_m_s"][0]
    assert 0.5 < v_r < 1.5 and np.isfinite(v_r)


def test_example_list_names_every_example(capsys: pytest.CaptureFixture[str]) -> None:
    # In-process (the output is the subject; the ``-m sepengine.cli`` entry point is tests/test_cli.py's):
    # a subprocess here cost an interpreter and engine import, 34 s of the suite at load 19.
    assert cli.main(["example", "--list"]) == 0
    out = capsys.readouterr().out
    assert [line.split()[0] for line in out.splitlines()] == sorted(EXAMPLES)
