"""The Table 4 / Sec. 4 numbers the engine's FOSM reproduces (docs/statistics.md, section 5): the
ones whose spread is set by a single, unambiguous tolerance.  The others differ for reasons
documented there (definition of the positions, nominal tip-off sign and gravity)."""

from __future__ import annotations

import pytest

from sepengine import statistics as S


@pytest.fixture(scope="module")
def fosm(paper_case):
    f = S.engine_fosm(paper_case)
    return {n: f.stats(k) for k, n in enumerate(f.names)}


def test_relative_distance_band(fosm) -> None:
    # paper: E 6.54609, band 6.39599..6.69618 m (std 0.05003, set by the spent CG station +-150 mm)
    d = fosm["relative_distance_m"]
    assert d["mean"] == pytest.approx(6.54609, rel=1e-3)
    assert d["std"] == pytest.approx((6.69618 - 6.39599) / 6, rel=0.01)


def test_spent_yaw_rate_spread(fosm) -> None:
    # paper: std(r) 0.66693 deg/s: the 2 deg/s disturbance read as 3 sigma on the yaw rate
    assert fosm["spent.r_deg_s"]["std"] == pytest.approx(0.66693, rel=0.01)
