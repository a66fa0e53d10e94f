"""The compression-driven spring models against an independent second engine (issue 13 item 5):
validation/springs_solve_ivp.py integrates the same cases from the equations (CBI-frame Newton,
rotation matrices, scipy's PCHIP object, solve_ivp DOP853 at rtol 1e-12 with every detachment an
event) and shares no code with the kernel.  On 3-D cases (off-axis CGs, products of inertia,
initial rates, springs leaving one by one, a coast) every reported output at release and at the
end of the coast, and the release time, agree to 1e-6 relative (floors for quantities ~0), and
both engines locate the same number of detachments.  Measured: plunger 6.6e-12, plunger with pad
friction 0.3 6.6e-8, contact with a force curve 3.6e-9 (docs/validation.md Sec. 4.2).  About 10 s
of CPU (the solve_ivp runs).
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

from sepengine import springs

_PATH = Path(__file__).resolve().parents[2] / "validation" / "springs_solve_ivp.py"
_spec = importlib.util.spec_from_file_location("springs_solve_ivp", _PATH)
assert _spec is not None and _spec.loader is not None
second = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = second  # its dataclass looks itself up there
_spec.loader.exec_module(second)

CASES = second.validation_cases()


def test_the_second_engine_smooths_friction_as_the_engine_does():
    assert second.V_EPS == springs.PAD_SLIP_SMOOTHING_M_S


@pytest.mark.parametrize("name", list(CASES))
def test_engine_agrees_with_the_second_engine(name):
    rows = second.compare(CASES[name])
    assert len(rows) > 50
    bad = [(r["quantity"], r["second_engine"], r["engine"], r["rel_diff"]) for r in rows if not r["rel_diff"] < 1e-6]
    assert not bad, bad
    events = next(r for r in rows if r["quantity"] == "detachments located")
    assert events["engine"] == events["second_engine"] == 8.0  # eight springs, each left at its own instant
