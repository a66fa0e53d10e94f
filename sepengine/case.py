"""The separation case: one pydantic schema, the single truth for the CLI, the engine and the service.

Units are SI and carried in field names; angles at this edge are in degrees and named ``_deg``.
Every physical scalar that can be dispersed is a :class:`Quantity`: a nominal value plus an
optional tolerance.  A plain number is accepted wherever a ``Quantity`` is expected, so a case
without tolerances reads as a list of numbers.

Geometry convention (Jeyakumar & Nageswara Rao 2006, Fig. 2 and Sec. 2.3):
lateral coordinates ``x_m``, ``y_m`` are along the body yaw (X) and pitch (Y) axes, measured from
the vehicle's geometric (roll) axis; the axial coordinate is a *station* ``z_m`` measured aft from
the vehicle reference point (nose cone), as in the paper's Table 2 ("Z (mm)").  The body roll
axis +Z points forward, so a point at station ``s`` lies at body z = Z_CG - s (the paper's
Z_M = L_MCG - M_AXIAL).
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    field_validator,
    model_validator,
)

#: Largest spring count and critical-point count a case may carry: bounded so no request can
#: ask the engine for an unbounded amount of work per integration step.
MAX_SPRINGS = 64
MAX_CRITICAL_PAIRS = 32

Finite = Annotated[float, Field(allow_inf_nan=False)]

#: RK4 step (quarter periods) per spring model meeting 1e-8 relative accuracy on the reported
#: quantities (convergence study, docs/validation.md).  No longer the default of an omitted step
#: (``sepengine.stepping`` chooses it from ``Integration.accuracy_target``): the step an omitted
#: one falls back to when the error estimate fails, and the scale of the work bound
#: ``stepping.smallest_auto_step``.
DEFAULT_STEP = {"paper": 0.02, "contact": 0.0025, "plunger": 0.0025}


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_default=True, allow_inf_nan=False)


class Quantity(_Model):
    """A dispersible scalar: nominal value, tolerance and the distribution the tolerance describes.

    ``tolerance`` is a half-width: the paper's "1582.6 +- 16" is ``nominal=1582.6, tolerance=16``;
    "3734 +- 10%" is ``nominal=3734, tolerance=10, tolerance_kind="percent"``.  By default the
    tolerance is the 3-sigma value of a normal distribution (``sigma_level=3``): the paper's
    statistics read that way (docs/validation.md, "what a tolerance means").  ``uniform`` means
    the value is uniformly distributed on nominal +- tolerance; ``fixed`` means the tolerance is
    recorded but the value is not dispersed.
    """

    nominal: Finite
    tolerance: Finite = Field(0.0, ge=0.0, description="half-width, in the unit of the field or in percent")
    tolerance_kind: Literal["absolute", "percent"] = "absolute"
    distribution: Literal["normal", "uniform", "fixed"] = "normal"
    sigma_level: Finite = Field(3.0, gt=0.0, description="how many standard deviations the tolerance stands for (normal)")

    @property
    def tolerance_abs(self) -> float:
        """The tolerance half-width in the unit of the field."""
        if self.tolerance_kind == "percent":
            return abs(self.nominal) * self.tolerance / 100.0
        return self.tolerance

    @property
    def sigma(self) -> float:
        """Standard deviation of the distribution the tolerance stands for (0 if not dispersed)."""
        if self.distribution == "fixed":
            return 0.0
        if self.distribution == "uniform":
            return self.tolerance_abs / math.sqrt(3.0)
        return self.tolerance_abs / self.sigma_level

    @property
    def dispersed(self) -> bool:
        return self.sigma > 0.0


def _as_quantity(v: object) -> object:
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return {"nominal": float(v)}
    return v


class _QuantityFields(_Model):
    """Base for models whose ``Quantity`` fields may be given as plain numbers."""

    @model_validator(mode="before")
    @classmethod
    def _numbers_to_quantities(cls, data: object) -> object:
        if not isinstance(data, dict):
            return data
        out = dict(data)
        for name, field in cls.model_fields.items():
            if field.annotation in (Quantity, Quantity | None) and name in out:
                out[name] = _as_quantity(out[name])
        return out


def q(nominal: float, tolerance: float = 0.0, kind: Literal["absolute", "percent"] = "absolute") -> Quantity:
    """Shorthand constructor used by examples and tests."""
    return Quantity(nominal=nominal, tolerance=tolerance, tolerance_kind=kind)



# ----------------------------------------------------------------------------- envelopes (issue 15)
#
# A body's envelope is a list of shapes in its own frame, in the case's conventions: lateral x_m,
# y_m from the geometric axis, stations z aft from the vehicle reference (body z = Z_CG - station).
# ``sepengine.envelopes`` packs them into ``sepengine.geometry`` rows; shapes of one body never
# collide with each other (only pairs across the two bodies are measured).

#: Most shapes one body's envelope may carry, and most vertices / faces of one inline mesh (all
#: meshes of a case together): bounded so a request cannot ask for unbounded work per step.
MAX_SHAPES = 16
MAX_MESH_VERTICES = 20_000
MAX_MESH_FACES = 40_000

ShapeName = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.\-]+$")]
Vec3 = tuple[Finite, Finite, Finite]


class _Shape(_Model):
    name: ShapeName = Field(description="the shape's name, unique within its body (reports name the shapes that "
                            "come closest)")


def _axial_span(m: _Shape, centre: float | None, length: float | None, a: float | None,
                b: float | None) -> tuple[float, float]:
    """(centre station, length) from either a station range or a centre and a length."""
    if a is not None or b is not None:
        if a is None or b is None:
            raise ValueError("station_from_m: give both station_from_m and station_to_m")
        if centre is not None or length is not None:
            raise ValueError("station_m: give a station range or a centre station and a length, not both")
        if not b > a:
            raise ValueError("station_to_m: must lie aft of station_from_m (stations grow aft)")
        return 0.5 * (a + b), b - a
    if centre is None or length is None:
        raise ValueError("station_m: give station_from_m and station_to_m, or station_m and length_m")
    return centre, length


class _Axial(_Shape):
    x_m: Finite = Field(0.0, description="lateral offset of the axis along the yaw (X) axis from the geometric axis, m")
    y_m: Finite = Field(0.0, description="lateral offset of the axis along the pitch (Y) axis, m")
    station_from_m: Finite | None = Field(None, description="forward end's station, m (with station_to_m)")
    station_to_m: Finite | None = Field(None, description="aft end's station, m")
    station_m: Finite | None = Field(None, description="centre station, m (with length_m)")
    length_m: Finite | None = Field(None, gt=0.0, description="length along the axis, m (with station_m)")
    axis: Vec3 | None = Field(None, description="direction of the shape's axis in body axes (x yaw, y pitch, z roll "
                              "forward); default the roll axis. A tilted shape is given by station_m and length_m")

    @model_validator(mode="after")
    def _span(self) -> _Axial:
        _axial_span(self, self.station_m, self.length_m, self.station_from_m, self.station_to_m)
        if self.axis is not None:
            if math.sqrt(sum(c * c for c in self.axis)) < 1e-12:
                raise ValueError("axis: the axis cannot be the zero vector")
            if self.station_m is None:
                raise ValueError("axis: a tilted shape is placed by its centre: give station_m and length_m")
        return self

    def centre_and_length(self) -> tuple[float, float]:
        return _axial_span(self, self.station_m, self.length_m, self.station_from_m, self.station_to_m)


class CylinderShape(_Axial):
    """A solid circular cylinder (flat ends)."""

    kind: Literal["cylinder"]
    radius_m: Finite = Field(gt=0.0, description="radius, m")


class CapsuleShape(_Axial):
    """A segment swept by a sphere: the length is that of the segment (the caps add radius_m at each end)."""

    kind: Literal["capsule"]
    radius_m: Finite = Field(gt=0.0, description="radius, m")


class FrustumShape(_Shape):
    """A solid cone frustum along the roll axis (an adapter cone): radius_from_m at station_from_m,
    radius_to_m at station_to_m (either may be 0: a cone)."""

    kind: Literal["frustum"]
    x_m: Finite = Field(0.0, description="lateral offset of the axis along X, m")
    y_m: Finite = Field(0.0, description="lateral offset of the axis along Y, m")
    station_from_m: Finite = Field(description="forward end's station, m")
    station_to_m: Finite = Field(description="aft end's station, m")
    radius_from_m: Finite = Field(ge=0.0, description="radius at station_from_m, m")
    radius_to_m: Finite = Field(ge=0.0, description="radius at station_to_m, m")

    @model_validator(mode="after")
    def _order(self) -> FrustumShape:
        if not self.station_to_m > self.station_from_m:
            raise ValueError("station_to_m: must lie aft of station_from_m (stations grow aft)")
        if self.radius_from_m == 0.0 and self.radius_to_m == 0.0:
            raise ValueError("radius_from_m: a frustum needs a positive radius at one end at least")
        return self


class BoxShape(_Shape):
    """A rectangular box (an antenna, a stowed panel): centre, size, a rotation about the roll axis."""

    kind: Literal["box"]
    x_m: Finite = Field(0.0, description="centre's lateral offset along X, m")
    y_m: Finite = Field(0.0, description="centre's lateral offset along Y, m")
    station_m: Finite = Field(description="centre station, m")
    half_extents_m: Vec3 | None = Field(None, description="half-extents along the box's x, y and the roll axis, m")
    size_m: Vec3 | None = Field(None, description="full sizes along the box's x, y and the roll axis, m (or half_extents_m)")
    roll_deg: Finite = Field(0.0, description="rotation of the box about the roll axis, deg, positive from +X toward +Y")

    @model_validator(mode="after")
    def _size(self) -> BoxShape:
        if (self.half_extents_m is None) == (self.size_m is None):
            raise ValueError("size_m: give size_m or half_extents_m (one of them)")
        if min(self.half_extents()) <= 0.0:
            raise ValueError(("size_m" if self.size_m is not None else "half_extents_m") + ": must be positive")
        return self

    def half_extents(self) -> tuple[float, float, float]:
        if self.half_extents_m is not None:
            return self.half_extents_m
        assert self.size_m is not None
        return (0.5 * self.size_m[0], 0.5 * self.size_m[1], 0.5 * self.size_m[2])


class SphereShape(_Shape):
    kind: Literal["sphere"]
    x_m: Finite = Field(0.0, description="centre's lateral offset along X, m")
    y_m: Finite = Field(0.0, description="centre's lateral offset along Y, m")
    station_m: Finite = Field(description="centre station, m")
    radius_m: Finite = Field(gt=0.0, description="radius, m")


class MeshShape(_Shape):
    """A triangle mesh given inline: vertices as (x_m, y_m, station_m) in the case's conventions,
    faces as 0-based vertex index triples.  The kernel measures its convex hull unless ``exact``
    (then each triangle; ``docs/validation.md``, clearance).  Files (STL/OBJ) are read at the edges only: the CLI
    resolves ``{"kind": "mesh", "file": "x.stl"}`` relative to the case file; the service takes
    inline meshes only."""

    kind: Literal["mesh"]
    vertices_m: list[Vec3] = Field(min_length=4, max_length=MAX_MESH_VERTICES,
                                   description="vertices (x_m, y_m, station_m), m")
    faces: list[tuple[int, int, int]] = Field(min_length=4, max_length=MAX_MESH_FACES,
                                              description="triangles as 0-based vertex index triples")
    exact: bool = Field(False, description=(
        "measure the mesh itself, triangle by triangle (a concave mesh's true clearance), instead of "
        "its convex hull (the default: conservative, faster); honoured by every method, Monte Carlo too"))

    @model_validator(mode="after")
    def _mesh(self) -> MeshShape:
        n = len(self.vertices_m)
        for i, f in enumerate(self.faces):
            if min(f) < 0 or max(f) >= n:
                raise ValueError(f"faces: face {i} names a vertex outside 0..{n - 1}")
        problem = check_mesh(self)
        if problem is not None:
            raise ValueError(problem)
        return self



def check_mesh(m: MeshShape) -> str | None:
    """The first problem of an inline mesh as ``field: reason`` (validation_problems joins the
    field to the shape's location), None if it can be measured: ``geometry.mesh_checks``
    (finite coordinates, indices in range, degenerate faces, no volume, size limits; an open
    mesh is accepted, its hull and distance are still defined)."""
    from . import geometry

    v = np.asarray(m.vertices_m, dtype=float) * np.array([1.0, 1.0, -1.0])  # body axes (x, y, -station)
    problems = geometry.mesh_checks(v, np.asarray(m.faces, dtype=np.int64))
    if not problems:
        return None
    head, _, rest = str(problems[0]).partition(": ")
    name, _, index = head.partition("[")
    field = "vertices_m" if name == "vertices" else "faces"
    item = "vertex" if field == "vertices_m" else "face"
    more = f" ({len(problems) - 1} more problem(s))" if len(problems) > 1 else ""
    return f"{field}: " + (f"{item} {index.rstrip(']')}: " if index else "") + rest + more


Shape = Annotated[CylinderShape | CapsuleShape | FrustumShape | BoxShape | SphereShape | MeshShape,
                  Field(discriminator="kind")]


class Body(_QuantityFields):
    """A rigid body: mass, CG location and inertia tensor about the CG in body axes.

    Products of inertia follow the paper's eq (3): the tensor is
    [[Ixx, -Ixy, -Ixz], [-Ixy, Iyy, -Iyz], [-Ixz, -Iyz, Izz]] with I_ij = integral of x_i x_j dm,
    so a positive product of inertia enters the tensor with a minus sign.
    """

    mass_kg: Quantity = Field(description="mass, kg")
    cg_x_m: Quantity = Field(description="CG offset along the yaw (X) axis from the geometric axis, m")
    cg_y_m: Quantity = Field(description="CG offset along the pitch (Y) axis from the geometric axis, m")
    cg_z_m: Quantity = Field(description="CG station, measured aft from the vehicle reference (nose), m")
    ixx_kg_m2: Quantity = Field(description="moment of inertia about the yaw (X) axis, kg m^2")
    iyy_kg_m2: Quantity = Field(description="moment of inertia about the pitch (Y) axis, kg m^2")
    izz_kg_m2: Quantity = Field(description="moment of inertia about the roll (Z) axis, kg m^2")
    ixy_kg_m2: Quantity = Field(q(0.0), description="product of inertia xy (eq 3 sign convention), kg m^2")
    ixz_kg_m2: Quantity = Field(q(0.0), description="product of inertia xz (eq 3 sign convention), kg m^2")
    iyz_kg_m2: Quantity = Field(q(0.0), description="product of inertia yz (eq 3 sign convention), kg m^2")
    envelope: list[Shape] = Field(
        default_factory=list, max_length=MAX_SHAPES,
        description="the body's geometric envelope: shapes in the body's frame (case conventions: lateral x_m, y_m "
        "from the geometric axis, stations aft); with envelopes on both bodies the run reports the minimum "
        "distance between them over the stroke and the coast (min_clearance_m)")

    @model_validator(mode="after")
    def _physical(self) -> Body:
        names = [s.name for s in self.envelope]
        if len(names) != len(set(names)):
            raise ValueError("envelope: shape names must be unique within a body")
        if self.mass_kg.nominal <= 0.0:
            raise ValueError("mass_kg: the mass must be positive")
        check_inertia(
            self.ixx_kg_m2.nominal, self.iyy_kg_m2.nominal, self.izz_kg_m2.nominal,
            self.ixy_kg_m2.nominal, self.ixz_kg_m2.nominal, self.iyz_kg_m2.nominal,
        )
        return self

    def inertia_tensor_kg_m2(self) -> np.ndarray:
        """The 3x3 inertia tensor of eq (3), kg m^2."""
        return inertia_tensor(
            self.ixx_kg_m2.nominal, self.iyy_kg_m2.nominal, self.izz_kg_m2.nominal,
            self.ixy_kg_m2.nominal, self.ixz_kg_m2.nominal, self.iyz_kg_m2.nominal,
        )


def inertia_tensor(ixx: float, iyy: float, izz: float, ixy: float, ixz: float, iyz: float) -> np.ndarray:
    """Eq (3): the inertia tensor from moments and products of inertia (products enter negated)."""
    return np.array([[ixx, -ixy, -ixz], [-ixy, iyy, -iyz], [-ixz, -iyz, izz]], dtype=float)


def check_inertia(ixx: float, iyy: float, izz: float, ixy: float, ixz: float, iyz: float) -> None:
    """Refuse a tensor no rigid body can have: it must be positive definite and its principal
    moments must satisfy the triangle inequality (I1 + I2 >= I3 for every ordering)."""
    if min(ixx, iyy, izz) <= 0.0:
        raise ValueError("inertia: the moments of inertia must be positive")
    eig = np.linalg.eigvalsh(inertia_tensor(ixx, iyy, izz, ixy, ixz, iyz))
    if eig[0] <= 0.0:
        raise ValueError(f"inertia: the tensor is not positive definite (principal moments {eig.tolist()})")
    # Relative slack: a thin rod or flat plate sits exactly on the boundary.
    if eig[0] + eig[1] < eig[2] * (1.0 - 1e-9):
        raise ValueError(
            "inertia: the principal moments violate the triangle inequality "
            f"({eig[0]:.6g} + {eig[1]:.6g} < {eig[2]:.6g}); no rigid body has this tensor"
        )


#: Most points a force-compression table may have (bounds the per-spring arrays of a case).
MAX_CURVE_POINTS = 32

ForceCurve = list[tuple[Finite, Finite]]


def _check_curve_table(v: ForceCurve | None) -> ForceCurve | None:
    """A force-compression table the PCHIP interpolant can take and a spring can have."""
    if v is None:
        return v
    if len(v) < 2:
        raise ValueError(f"a force curve needs at least 2 (compression_m, force_n) points, got {len(v)}")
    if len(v) > MAX_CURVE_POINTS:
        raise ValueError(f"a force curve has at most {MAX_CURVE_POINTS} points, got {len(v)}")
    if v[0][0] != 0.0:
        raise ValueError("the first point must be at zero compression (its force is the preload, 0 for none)")
    for i in range(1, len(v)):
        if not v[i][0] > v[i - 1][0]:
            raise ValueError(f"the compression must increase strictly (point {i}: {v[i][0]} after {v[i - 1][0]})")
    for i, (_, f) in enumerate(v):
        if f < 0.0:
            raise ValueError(f"the force cannot be negative (point {i}: {f} N): a spring only pushes")
    return v


class SpringOverride(_Model):
    """Per-spring departures from the spring system's common values (0-based ``index``)."""

    index: int = Field(ge=0, lt=MAX_SPRINGS)
    enabled: bool = True
    stiffness_n_per_m: Finite | None = Field(None, gt=0.0)
    force_curve: ForceCurve | None = Field(
        None, description="this spring's own force-compression table (a spring system with a force_curve only)")
    force_curve_scale: Finite | None = Field(None, gt=0.0, description="this spring's own curve factor")
    housing: Literal["spent", "ongoing"] | None = Field(None, description="plunger model: the body holding "
                                                        "this spring's housing")
    pad_friction_coefficient: Finite | None = Field(None, ge=0.0, description="plunger model: this spring's "
                                                    "Coulomb coefficient at its pad")
    stroke_m: Finite | None = Field(None, gt=0.0)
    radius_m: Finite | None = Field(None, ge=0.0)
    azimuth_deg: Finite | None = None

    _curve = field_validator("force_curve")(_check_curve_table)


class SpringSystem(_QuantityFields):
    """n helical compression springs at radius r_s and azimuth delta (Sec. 2.3, eqs 14-15).

    Spring j sits at lateral position (r_s cos delta_j, -r_s sin delta_j) from the geometric axis
    (the paper's convention, delta anticlockwise from P+).  Its seat on the ongoing body is at
    station ``station_ongoing_m``, its seat on the spent body at ``station_spent_m``; the difference
    is the compressed length, and the free length is the compressed length plus the stroke.
    """

    count: int = Field(12, ge=1, le=MAX_SPRINGS, description="number of springs")
    model: Literal["paper", "contact", "plunger"] = Field(
        "paper",
        description="paper: prescribed force kappa*xi*cos(w t) along each body's roll axis until the "
        "quarter period (eqs 14-15); contact: push-only springs between the seats, force from "
        "each spring's own compression along its own line of action; plunger: guided plungers, the "
        "housing fixed in one body along its roll axis, the tip pushing the other body's flat pad along "
        "the housing axis with the force of its compression along that axis (optional Coulomb friction at the pad, "
        "pad_friction_coefficient)",
    )
    housing: Literal["spent", "ongoing"] = Field(
        "spent", description="plunger model: the body holding the springs' housings (the other holds the pads)")
    stiffness_n_per_m: Quantity | None = Field(
        None, description="stiffness of each spring, N/m (a linear spring; or give force_curve)")
    force_curve: ForceCurve | None = Field(
        None,
        description="tabulated force-compression curve of each spring (instead of stiffness_n_per_m; "
        "contact and plunger models): [(compression_m, force_n), ...], at least 2 points, compression strictly "
        "increasing from 0 (the force there is the preload, 0 for none), forces >= 0, the initial "
        "compression (stroke_m) within the table; interpolated by the monotone C1 PCHIP cubic",
    )
    force_curve_scale: Quantity = Field(
        q(1.0), description="factor on the whole force curve (nominal 1; a tolerance in percent disperses "
        "every spring's curve together, or each spring's with spring_tolerances independent)")
    pad_friction_coefficient: Quantity = Field(
        q(0.0), description="plunger model: Coulomb friction coefficient mu at each pad (default 0, none): a force "
        "mu N opposing the pad's slip across the plunger tip, smoothed below 0.01 m/s of slip "
        "(docs/validation.md, plunger friction); a tolerance may not reach below 0")
    stroke_m: Quantity = Field(description="stroke (initial compression) of each spring, m")
    radius_m: Quantity = Field(q(0.5), description="radial location of the springs from the geometric axis, m")
    azimuths_deg: list[Finite] | None = Field(
        None, description="azimuth of each spring, deg; default evenly spaced from first_azimuth_deg"
    )
    first_azimuth_deg: Finite = Field(0.0, description="azimuth of spring 0 when evenly spaced, deg")
    station_ongoing_m: Finite = Field(description="station of the spring seats on the ongoing body, m")
    station_spent_m: Finite = Field(description="station of the spring seats on the spent body, m")
    overrides: list[SpringOverride] = Field(default_factory=list)

    _curve = field_validator("force_curve")(_check_curve_table)

    @model_validator(mode="after")
    def _physical(self) -> SpringSystem:
        if self.stiffness_n_per_m is None and self.force_curve is None:
            raise ValueError("stiffness_n_per_m: give the springs a stiffness or a force_curve")
        if self.stiffness_n_per_m is not None and self.force_curve is not None:
            raise ValueError("force_curve: give the springs a stiffness or a force_curve, not both")
        if self.stiffness_n_per_m is not None and self.stiffness_n_per_m.nominal <= 0.0:
            raise ValueError("stiffness_n_per_m: the spring stiffness must be positive")
        self._check_curves()
        self._check_friction()
        if self.stroke_m.nominal <= 0.0:
            raise ValueError("stroke_m: the stroke must be positive")
        if self.radius_m.nominal < 0.0:
            raise ValueError("radius_m: the spring radius cannot be negative")
        if self.station_spent_m <= self.station_ongoing_m:
            raise ValueError(
                "station_spent_m: the spent body's seat must lie aft of the ongoing body's seat "
                "(the difference is the compressed spring length)"
            )
        if self.azimuths_deg is not None and len(self.azimuths_deg) != self.count:
            raise ValueError(f"azimuths_deg: {len(self.azimuths_deg)} azimuths given for {self.count} springs")
        seen = set()
        for o in self.overrides:
            if o.index >= self.count:
                raise ValueError(f"overrides: spring index {o.index} does not exist ({self.count} springs)")
            if o.index in seen:
                raise ValueError(f"overrides: spring {o.index} is overridden twice")
            seen.add(o.index)
        if not any(self.spring_enabled(j) for j in range(self.count)):
            raise ValueError("overrides: at least one spring must be enabled")
        return self

    def _check_curves(self) -> None:
        if self.force_curve is None:
            if any(o.force_curve is not None or o.force_curve_scale is not None for o in self.overrides):
                raise ValueError("overrides: a spring's force_curve or force_curve_scale needs a force_curve "
                                 "for the spring system (its springs are linear)")
            fs = self.force_curve_scale
            if fs.nominal != 1.0 or fs.tolerance != 0.0:
                raise ValueError("force_curve_scale: scales a force_curve; these springs are linear "
                                 "(disperse stiffness_n_per_m)")
            return
        if self.model == "paper":
            raise ValueError("force_curve: the paper model prescribes the force in time (eqs 14-15); a force "
                             "curve needs a compression-driven model (contact or plunger)")
        if any(o.stiffness_n_per_m is not None for o in self.overrides):
            raise ValueError("overrides: a spring's stiffness_n_per_m needs a stiffness for the spring system "
                             "(its springs have a force_curve: override force_curve)")
        if self.force_curve_scale.nominal <= 0.0:
            raise ValueError("force_curve_scale: the curve factor must be positive")
        for j in range(self.count):
            curve = self.spring_curve(j)
            assert curve is not None
            xi = self.spring_value(j, "stroke_m")
            own = self._override(j) is not None and self._override(j).force_curve is not None  # type: ignore[union-attr]
            name = "overrides" if own else "force_curve"
            if xi > curve[-1][0]:
                raise ValueError(f"{name}: spring {j}'s initial compression (stroke_m = {xi} m) lies beyond its "
                                 f"table, which ends at {curve[-1][0]} m")
            from .springs import curve_force_n, pchip_table

            if not float(curve_force_n(np.array(xi), *pchip_table(curve))) > 0.0:
                raise ValueError(f"{name}: spring {j} pushes with no force at its initial compression")

    def _check_friction(self) -> None:
        mu = self.pad_friction_coefficient
        own = [o for o in self.overrides if o.pad_friction_coefficient is not None]
        if self.model != "plunger":
            if mu.nominal != 0.0 or mu.tolerance != 0.0:
                raise ValueError("pad_friction_coefficient: pad friction acts at a plunger's pad (model plunger)")
            if any(o.pad_friction_coefficient != 0.0 for o in own):
                raise ValueError("overrides: a spring's pad_friction_coefficient needs the plunger model")
            return
        if mu.nominal < 0.0:
            raise ValueError("pad_friction_coefficient: a friction coefficient cannot be negative")
        if mu.dispersed and mu.tolerance_abs > mu.nominal:
            raise ValueError("pad_friction_coefficient: the tolerance reaches below 0 (negative friction would "
                             "feed energy in): give a tolerance no larger than the nominal")

    def spring_housing(self, j: int) -> str:
        """The body holding spring j's plunger housing (plunger model)."""
        o = self._override(j)
        return o.housing if o is not None and o.housing is not None else self.housing

    def spring_curve(self, j: int) -> ForceCurve | None:
        """Spring j's force-compression table (its override's or the system's), None if linear."""
        o = self._override(j)
        if o is not None and o.force_curve is not None:
            return o.force_curve
        return self.force_curve

    def _override(self, j: int) -> SpringOverride | None:
        for o in self.overrides:
            if o.index == j:
                return o
        return None

    def spring_enabled(self, j: int) -> bool:
        o = self._override(j)
        return True if o is None else o.enabled

    def azimuth_deg(self, j: int) -> float:
        o = self._override(j)
        if o is not None and o.azimuth_deg is not None:
            return o.azimuth_deg
        if self.azimuths_deg is not None:
            return self.azimuths_deg[j]
        return self.first_azimuth_deg + 360.0 * j / self.count

    def spring_value(self, j: int, name: str) -> float:
        """Nominal value of ``stiffness_n_per_m``, ``stroke_m``, ``radius_m``,
        ``force_curve_scale`` or ``pad_friction_coefficient`` for spring j."""
        o = self._override(j)
        if o is not None and getattr(o, name, None) is not None:
            return float(getattr(o, name))
        return getattr(self, name).nominal


class CriticalPoint(_Model):
    x_m: Finite = Field(description="lateral offset along the yaw axis from the geometric axis, m")
    y_m: Finite = Field(description="lateral offset along the pitch axis from the geometric axis, m")
    z_m: Finite = Field(description="station, measured aft from the vehicle reference, m")


class CriticalPair(_Model):
    """A point on each body whose distance is tracked over the run (eq 20 between points)."""

    name: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.\-]+$")
    ongoing: CriticalPoint
    spent: CriticalPoint


class LaunchSite(_Model):
    longitude_deg: Finite = Field(ge=-360.0, le=360.0, description="launch station longitude Theta, deg")
    geodetic_latitude_deg: Finite = Field(ge=-90.0, le=90.0, description="geodetic latitude Phi_GD, deg")
    azimuth_deg: Finite = Field(ge=-360.0, le=360.0, description="launch azimuth A_z, deg from north")


class Earth(_Model):
    """Earth model (Sec. 2.2); defaults are the paper's values."""

    mu_m3_s2: Finite = Field(3.9860253e14, gt=0.0, description="gravitational parameter, m^3/s^2")
    j2: Finite = 1.0827e-3
    j3: Finite = -2.3e-6
    j4: Finite = -1.8e-6
    equatorial_radius_m: Finite = Field(6378165.6, gt=0.0)
    polar_radius_m: Finite = Field(6356783.8, gt=0.0)
    rotation_rate_rad_s: Finite = 7.29211e-5

    @model_validator(mode="after")
    def _physical(self) -> Earth:
        if self.polar_radius_m > self.equatorial_radius_m:
            raise ValueError("polar_radius_m: the polar radius cannot exceed the equatorial radius")
        return self


class MissionState(_QuantityFields):
    """Trajectory state of the combined body at the separation instant (Table 1)."""

    time_since_launch_s: Finite = Field(0.0, ge=0.0, description="time of separation since launch, s")
    altitude_m: Finite | None = Field(None, description="altitude as quoted (informational; the engine derives it), m")
    position_eci_m: tuple[Finite, Finite, Finite] = Field(description="ECI position of the combined CG, m")
    velocity_eci_m_s: tuple[Finite, Finite, Finite] | None = Field(
        None,
        description="ECI velocity of the combined CG, m/s; used only to move the point where gravity is "
        "evaluated. The paper gives none: omitted, gravity is evaluated about the separation point",
    )
    r_deg_s: Quantity = Field(q(0.0), description="initial yaw body rate r, deg/s")
    q_deg_s: Quantity = Field(q(0.0), description="initial pitch body rate q, deg/s")
    p_deg_s: Quantity = Field(q(0.0), description="initial roll body rate p, deg/s")
    psi_deg: Quantity = Field(q(0.0), description="initial yaw attitude psi0 w.r.t. LPI, deg")
    theta_deg: Quantity = Field(q(0.0), description="initial pitch attitude theta0 w.r.t. LPI, deg")
    phi_deg: Quantity = Field(q(0.0), description="initial roll attitude phi0 w.r.t. LPI, deg")
    disturbance_rate_deg_s: Quantity = Field(
        q(0.0), description="body rate added to both bodies by the separation-system disturbance, deg/s"
    )
    disturbance_axis: tuple[Finite, Finite, Finite] = Field(
        (1.0, 0.0, 0.0), description="body axis along which the disturbance rate acts (normalised)"
    )

    @field_validator("position_eci_m")
    @classmethod
    def _above_ground(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if math.sqrt(sum(c * c for c in v)) < 6.0e6:
            raise ValueError("position_eci_m: the position lies inside the Earth")
        return v

    @field_validator("disturbance_axis")
    @classmethod
    def _unit_axis(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        n = math.sqrt(sum(c * c for c in v))
        if n == 0.0:
            raise ValueError("disturbance_axis: the axis cannot be the zero vector")
        return (v[0] / n, v[1] / n, v[2] / n)

    @model_validator(mode="after")
    def _not_gimbal_locked(self) -> MissionState:
        if abs(math.cos(math.radians(self.psi_deg.nominal))) < 1e-6:
            raise ValueError("psi_deg: yaw attitude of +-90 deg is the singularity of eq (6)")
        return self


class Integration(_Model):
    """How the equations are integrated (Sec. 4): fixed-step RK4 on time normalised by the
    spring quarter period."""

    step: Finite | None = Field(
        None, gt=1e-5, le=0.5,
        description="RK4 step in units of the spring quarter period (the paper uses 0.001). Omitted: chosen "
        "for the case from accuracy_target (sepengine.stepping: step doubling on the nominal case, a safety "
        "factor per spring model for the dispersed draws); the report's engine.step says which step was used",
    )
    accuracy_target: Finite = Field(
        1e-8, ge=1e-13, le=1e-2,
        description="the error an omitted step is chosen for: relative on the reported outputs (the 12 dof "
        "of both bodies, |omega|, v_R, d_R, gap), with absolute floors 0.01 m/s, 0.01 m, 0.1 deg/s, 0.01 deg "
        "(the convergence study's)",
    )
    coast_duration_s: Finite = Field(0.0, ge=0.0, le=600.0, description="coast after spring release (springs off, gravity on), s")
    output_every: int = Field(1, ge=1, le=100000, description="keep every n-th step in the time histories")
    gravity: bool = Field(True, description="apply J2-J4 gravity (eqs 7-8, 11-12)")
    gravity_moment: bool = Field(True, description="apply the gravity-gradient moment (eq 13, see docs)")


class Bodies(_Model):
    ongoing: Body = Field(description="the ongoing body (M, the satellite)")
    spent: Body = Field(description="the spent (separating) body (S)")


class SeparationCase(_Model):
    """Everything the engine needs for one separation analysis."""

    name: str = Field("case", min_length=1, max_length=200)
    description: str = Field("", max_length=10000)
    mission: MissionState
    launch_site: LaunchSite
    earth: Earth = Field(default_factory=Earth)
    bodies: Bodies
    springs: SpringSystem
    critical_pairs: list[CriticalPair] = Field(default_factory=list, max_length=MAX_CRITICAL_PAIRS)
    integration: Integration = Field(default_factory=Integration)
    clearance_margin_m: Finite = Field(
        0.0, ge=0.0, le=10.0,
        description="the envelopes' clearance margin, m: a minimum clearance at or below it is a recontact "
        "(flagged in the result; a Monte Carlo run gives the probability of it with its 95 % bound)")
    spring_tolerances: Literal["shared", "independent"] = Field(
        "shared",
        description="shared: one stiffness/stroke draw for all springs (the paper's reading); "
        "independent: each spring dispersed on its own",
    )

    @model_validator(mode="after")
    def _mesh_size(self) -> SeparationCase:
        meshes = [s for b in (self.bodies.ongoing, self.bodies.spent) for s in b.envelope if s.kind == "mesh"]
        nv = sum(len(m.vertices_m) for m in meshes)
        if nv > MAX_MESH_VERTICES:
            raise ValueError(f"bodies: the meshes of a case have at most {MAX_MESH_VERTICES} vertices together, got {nv}")
        return self

    @property
    def has_envelopes(self) -> bool:
        """Both bodies carry an envelope: the run measures the distance between them."""
        return bool(self.bodies.ongoing.envelope) and bool(self.bodies.spent.envelope)

    @model_validator(mode="after")
    def _unique_pairs(self) -> SeparationCase:
        names = [p.name for p in self.critical_pairs]
        if len(names) != len(set(names)):
            raise ValueError("critical_pairs: names must be unique")
        return self


def validation_problems(err: object) -> list[dict[str, str]]:
    """The problems of a pydantic ``ValidationError`` as ``{field, reason}`` with dotted field paths.

    Physics checks made by a model validator name their field at the start of the message
    ("mass_kg: the mass must be positive"); that name is joined to the model's location so every
    problem names the exact field (``bodies.ongoing.mass_kg``)."""
    out = []
    for e in err.errors():  # type: ignore[attr-defined]
        loc = [str(p) for p in e.get("loc", ()) if p != "__root__"]
        msg = str(e.get("msg", "invalid")).removeprefix("Value error, ")
        head, sep, rest = msg.partition(": ")
        if sep and head.replace("_", "").isalnum() and " " not in head:
            loc.append(head)
            msg = rest
        out.append({"field": ".".join(loc) or "case", "reason": msg})
    return out


#: Most Monte Carlo samples one analysis may ask for (the service may set a lower limit).
MAX_SAMPLES = 10_000_000


#: Most requirements one analysis may carry (each costs two integer counters per Monte Carlo block).
MAX_REQUIREMENTS = 64
#: Default probability a requirement must hold with: 3 sigma one-sided, Phi(3).
DEFAULT_REQUIREMENT_PROBABILITY = 0.9986501019683699


class Requirement(BaseModel):
    """A requirement on one output (``sepengine.requirements`` judges it): the output must lie in
    [min, max] (either bound may be omitted) with at least ``probability``, and the Monte Carlo
    verdict is stated at ``confidence``.  Which outputs exist depends on the case (its critical
    pairs), so ``requirements.check_outputs`` checks ``output`` where the case is known."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    output: str = Field(min_length=1, max_length=200, description="an output of the statistics, e.g. "
                        "body_rate_deg_s.ongoing, relative_velocity_m_s, gap_m, clearance.<pair>.min_m, ongoing.p_deg_s")
    min: Finite | None = Field(None, description="the output must be >= min (output unit)")
    max: Finite | None = Field(None, description="the output must be <= max (output unit)")
    probability: float = Field(DEFAULT_REQUIREMENT_PROBABILITY, gt=0.0, lt=1.0,
                               description="the probability the requirement must hold with (default 0.99865 = 3 sigma "
                               "one-sided)")
    confidence: float = Field(0.95, gt=0.5, lt=1.0, description="confidence of the Monte Carlo verdict (each "
                              "one-sided Clopper-Pearson bound); above 0.5 so the two bounds cannot cross")
    name: str | None = Field(None, max_length=100, description="a label for the requirement (default: output and bounds)")

    @model_validator(mode="after")
    def _bounds(self) -> Requirement:
        if self.min is None and self.max is None:
            raise ValueError("max: give min, max or both")
        if self.min is not None and self.max is not None and not self.min < self.max:
            raise ValueError("min: min must be below max")
        return self

    @property
    def label(self) -> str:
        if self.name:
            return self.name
        if self.min is not None and self.max is not None:
            return f"{self.output} in [{self.min:g}, {self.max:g}]"
        return f"{self.output} >= {self.min:g}" if self.min is not None else f"{self.output} <= {self.max:g}"


#: Most catalogue entries and spring counts a design may offer (bounds the discrete search).
MAX_CATALOGUE = 16
MAX_DESIGN_COUNTS = 8


class _DesignModel(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class ContinuousStiffness(_DesignModel):
    """Each free spring's stiffness anywhere within [lower, upper] (``sepengine.design``)."""

    mode: Literal["continuous"] = "continuous"
    lower_n_per_m: Finite | None = Field(None, gt=0.0, description="lowest stiffness a free spring may get, N/m "
                                         "(default: half of the smallest present stiffness)")
    upper_n_per_m: Finite | None = Field(None, gt=0.0, description="highest stiffness a free spring may get, N/m "
                                         "(default: 1.5 times the largest present stiffness)")
    keep_total: bool = Field(True, description="keep the sum of the stiffnesses (so the quarter period, eqs 14-15, "
                             "and the separation velocity stay as they are)")

    @model_validator(mode="after")
    def _order(self) -> ContinuousStiffness:
        if self.lower_n_per_m is not None and self.upper_n_per_m is not None and \
                not self.lower_n_per_m < self.upper_n_per_m:
            raise ValueError("lower_n_per_m: must be below upper_n_per_m")
        return self


class CatalogueSpring(_DesignModel):
    """A spring one can buy: a linear stiffness (linear spring systems) or a force curve (spring
    systems with a force_curve)."""

    name: str = Field(min_length=1, max_length=64)
    stiffness_n_per_m: Finite | None = Field(None, gt=0.0)
    force_curve: ForceCurve | None = Field(None, description="[(compression_m, force_n), ...] as "
                                           "SpringSystem.force_curve")

    _curve = field_validator("force_curve")(_check_curve_table)

    @model_validator(mode="after")
    def _one_law(self) -> CatalogueSpring:
        if (self.stiffness_n_per_m is None) == (self.force_curve is None):
            raise ValueError("stiffness_n_per_m: give a catalogue spring a stiffness or a force_curve")
        return self


class CatalogueStiffness(_DesignModel):
    """Each free spring is one of the catalogue's springs (a discrete search)."""

    mode: Literal["catalogue"]
    catalogue: list[CatalogueSpring] = Field(min_length=1, max_length=MAX_CATALOGUE)

    @model_validator(mode="after")
    def _names(self) -> CatalogueStiffness:
        names = [c.name for c in self.catalogue]
        if len(names) != len(set(names)):
            raise ValueError("catalogue: names must be unique")
        kinds = {c.force_curve is None for c in self.catalogue}
        if len(kinds) > 1:
            raise ValueError("catalogue: all linear springs or all force curves (a spring system is one or the other)")
        return self


class AzimuthFreedom(_DesignModel):
    """Spring azimuths: as they are, or each free spring moved within +-max_shift_deg."""

    mode: Literal["fixed", "free"] = "fixed"
    max_shift_deg: Finite = Field(15.0, gt=0.0, le=90.0, description="largest move of a spring's azimuth, deg")


class DesignVerification(_DesignModel):
    """How the designed case (and the original, for the before/after) is verified against the
    analysis's requirements; a Monte Carlo uses the analysis's samples, seed and sampling."""

    method: Literal["montecarlo", "fosm", "none"] = "montecarlo"
    original: bool = Field(True, description="verify the original case too (the before column)")


class DesignSpec(_DesignModel):
    """A spring-arrangement design (``analysis.method = "design"``, ``sepengine.design``): the
    free springs' stiffness (continuous or from a catalogue), optionally their azimuths and count,
    chosen to bring ``objective`` to zero (or to its minimum / maximum) with the analysis's
    requirements as constraints (their nominal values), then verified."""

    objective: str = Field("body_rate_deg_s.ongoing", min_length=1, max_length=200, description=(
        "an output (as in requirements), or body_rate_deg_s.both: the root sum of squares of both bodies' |omega|"))
    sense: Literal["zero", "minimize", "maximize"] = Field(
        "zero", description="zero: minimise the objective's square (smooth for a norm at zero); minimize; maximize")
    stiffness: ContinuousStiffness | CatalogueStiffness = Field(
        default_factory=ContinuousStiffness, discriminator="mode")
    azimuths: AzimuthFreedom = Field(default_factory=AzimuthFreedom)
    counts: list[Annotated[int, Field(ge=3, le=MAX_SPRINGS)]] | None = Field(
        None, max_length=MAX_DESIGN_COUNTS, description="spring counts to try (evenly spaced from first_azimuth_deg, "
        "continuous stiffness only); omitted: the case's count")
    free_springs: list[Annotated[int, Field(ge=0, lt=MAX_SPRINGS)]] | None = Field(
        None, max_length=MAX_SPRINGS, description="indices of the springs the design may change (default all enabled)")
    start: Literal["closed_form", "current"] = Field(
        "closed_form", description="continuous start: the differential stiffness that zeroes the CG-offset moment "
        "(docs/validation.md), or the present stiffnesses")
    constraints: Literal["nominal", "fosm"] = Field(
        "nominal", description="how the requirements constrain the search: their nominal values, or by FOSM under the "
        "case's tolerances (each bound held at the requirement's probability: mean -+ Phi^-1(P) std, a norm's "
        "P-quantile of its band's draws; 2p+1 more cases per candidate)")
    max_iterations: int = Field(60, ge=1, le=500, description="optimizer iterations (or discrete-search passes)")
    verify: DesignVerification = Field(default_factory=DesignVerification)

    @model_validator(mode="after")
    def _counts(self) -> DesignSpec:
        if self.counts is not None:
            if self.stiffness.mode != "continuous":
                raise ValueError("counts: a free spring count needs continuous stiffness")
            if self.free_springs is not None:
                raise ValueError("counts: a free spring count frees every spring (omit free_springs)")
        return self


class AnalysisSpec(BaseModel):
    """What to compute for a case (the ``analysis`` object of a run request)."""

    model_config = ConfigDict(extra="forbid")

    method: Literal["nominal", "fosm", "montecarlo", "design"] = "nominal"
    samples: int = Field(10_000, ge=2, le=MAX_SAMPLES, description="Monte Carlo sample count")
    seed: int | None = Field(None, ge=0, le=2**63 - 1, description="Monte Carlo seed; chosen and stored when omitted")
    sampling: Literal["random", "lhs"] = Field("random", description="Monte Carlo sampling: plain random or Latin hypercube")
    invalid_samples: Literal["reject", "resample"] = Field(
        "reject", description="Monte Carlo draws describing impossible bodies (e.g. an inertia tensor breaking the "
        "triangle inequality): dropped (reject: fewer valid samples) or replaced by new draws from the seed "
        "(resample: exactly `samples` valid samples); the statistics are of the truncated distribution either way")
    history: bool = Field(True, description="keep the nominal time history (nominal runs)")
    requirements: list[Requirement] = Field(
        default_factory=list, max_length=MAX_REQUIREMENTS,
        description="requirements on outputs, each judged in the result's `requirements` (met / not met / undecided: "
        "Monte Carlo by the Clopper-Pearson bounds of the violation probability, FOSM by the reliability index, a "
        "nominal run by its value; docs/statistics.md)")
    design: DesignSpec | None = Field(
        None, exclude_if=lambda v: v is None, description="method design: the spring-arrangement design (sepengine.design; docs/statistics.md, Design)")

    @model_validator(mode="after")
    def _design(self) -> AnalysisSpec:
        if self.method == "design" and self.design is None:
            self.design = DesignSpec()
        if self.method != "design" and self.design is not None:
            raise ValueError("design: only method design takes a design")
        return self
