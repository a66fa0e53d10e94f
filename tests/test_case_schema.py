"""The case schema: tolerances, physical validation and round trips (hypothesis where inputs vary)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from sepengine.case import Body, Quantity, SeparationCase, validation_problems


def test_tolerance_kinds_and_sigma_levels() -> None:
    assert Quantity(nominal=3734.0, tolerance=10.0, tolerance_kind="percent").sigma == pytest.approx(373.4 / 3)
    assert Quantity(nominal=1.0, tolerance=0.3).sigma == pytest.approx(0.1)
    assert Quantity(nominal=1.0, tolerance=0.3, sigma_level=1.0).sigma == pytest.approx(0.3)
    assert Quantity(nominal=1.0, tolerance=math.sqrt(3.0), distribution="uniform").sigma == pytest.approx(1.0)
    assert Quantity(nominal=1.0, tolerance=5.0, distribution="fixed").sigma == 0.0
    with pytest.raises(ValidationError):
        Quantity(nominal=1.0, tolerance=-1.0)
    with pytest.raises(ValidationError):
        Quantity(nominal=float("nan"))


def test_plain_numbers_become_quantities(paper_case: SeparationCase) -> None:
    doc = paper_case.model_dump(mode="json")
    doc["bodies"]["ongoing"]["mass_kg"] = 1500.0
    case = SeparationCase.model_validate(doc)
    assert case.bodies.ongoing.mass_kg == Quantity(nominal=1500.0)


def test_round_trip(paper_case: SeparationCase) -> None:
    again = SeparationCase.model_validate_json(paper_case.model_dump_json())
    assert again == paper_case


def test_unknown_fields_are_refused(paper_case: SeparationCase) -> None:
    doc = paper_case.model_dump(mode="json")
    doc["bodies"]["ongoing"]["mass_lb"] = 3.0
    with pytest.raises(ValidationError) as exc:
        SeparationCase.model_validate(doc)
    assert validation_problems(exc.value)[0]["field"] == "bodies.ongoing.mass_lb"


def _body(ixx: float, iyy: float, izz: float, ixy: float, ixz: float, iyz: float) -> dict:
    return {"mass_kg": 10.0, "cg_x_m": 0.0, "cg_y_m": 0.0, "cg_z_m": 1.0, "ixx_kg_m2": ixx, "iyy_kg_m2": iyy,
            "izz_kg_m2": izz, "ixy_kg_m2": ixy, "ixz_kg_m2": ixz, "iyz_kg_m2": iyz}


moments = st.floats(min_value=1e-3, max_value=1e5)
products = st.floats(min_value=-1e5, max_value=1e5)


@settings(max_examples=300, deadline=None, derandomize=True)
@given(moments, moments, moments, products, products, products)
def test_an_accepted_tensor_is_a_rigid_body_and_a_refused_one_is_not(ixx, iyy, izz, ixy, ixz, iyz) -> None:
    tensor = np.array([[ixx, -ixy, -ixz], [-ixy, iyy, -iyz], [-ixz, -iyz, izz]])
    eig = np.linalg.eigvalsh(tensor)
    rigid = eig[0] > 0 and eig[0] + eig[1] >= eig[2] * (1 - 1e-9)
    try:
        Body.model_validate(_body(ixx, iyy, izz, ixy, ixz, iyz))
    except ValidationError as exc:
        assert not rigid or abs(eig[0] + eig[1] - eig[2]) < 1e-6 * eig[2] or eig[0] < 1e-9 * eig[2]
        assert "inertia" in validation_problems(exc)[0]["reason"] or "inertia" in validation_problems(exc)[0]["field"]
    else:
        assert rigid


def test_a_physically_impossible_case_names_its_field(paper_case: SeparationCase) -> None:
    doc = paper_case.model_dump(mode="json")
    doc["springs"]["station_spent_m"] = doc["springs"]["station_ongoing_m"]
    with pytest.raises(ValidationError) as exc:
        SeparationCase.model_validate(doc)
    assert validation_problems(exc.value) == [{
        "field": "springs.station_spent_m",
        "reason": "the spent body's seat must lie aft of the ongoing body's seat (the difference is the "
                  "compressed spring length)"}]
