"""The scene at the moment of minimum envelope clearance (issue 15 item 4): both bodies' envelope
shapes as triangle meshes posed in one frame, the witness points and the distance, for the run
page's interactive 3-D view and any other consumer.  Pure: no I/O, no plotting.

Frame: the CBI frame (the inertial frame the equations of motion are integrated in, reached from
ECI by eq 9; each body's attitude w.r.t. it by eq 10 via ``frames.t_cbi_to_body``), metres - the
frame the kernel measures the clearance in, so the witness points are the result's own
``metrics.envelope.witness_cbi_m``.

Pose: :func:`poses_at_minimum` rebuilds each body's rotation (body -> CBI) and CG position from the
result's ``min_clearance_state`` (``results.body_poses``) and places a shape's points, given about
the body's reference point (``envelopes`` module doc), at ``CG + R (p + arm)`` with the arm from
the CG to the reference point (``envelopes.reference_arm``) - what the kernel does.  The side and
end views (``plots.envelope_view``) use the same function.

Tessellation: cylinders, cone frusta, spheres and capsules are surfaces of revolution, revolved
from their (radius, axial) profile with as many segments as keep the chordal error below
``tolerance_m`` (:func:`segments_for`); each shape reports its own bound
(``tessellation_tolerance_m``: no point of the true surface is farther than that from the
triangles; 0 for boxes and meshes).  Boxes are their 12 triangles; a mesh is its vertices and faces
as given in the case (the kernel measures its convex hull unless ``exact``: ``measured_as`` says
which, so a witness point on a non-exact mesh lies on that hull).  Every tessellated primitive is
closed with outward-facing triangles (counter-clockwise seen from outside).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from . import layout as L
from .case import MeshShape, SeparationCase
from .envelopes import EnvelopeArrays, mesh_body_vertices, reference_arm

#: Default largest chordal error of a tessellated curved surface, m: a tenth of the 10 mm margins
#: the clearance is judged against, with a few thousand triangles for a launcher-sized envelope.
TOLERANCE_M = 1e-3
#: Segments around a surface of revolution: at least this many (a small radius still looks round),
#: at most this many (a 2-D canvas repaints a few thousand triangles per drag event).
MIN_SEGMENTS, MAX_SEGMENTS = 24, 128

Vec3 = tuple[float, float, float]


# -- the JSON document (GET /v1/runs/{id}/clearance/scene) ---------------------------------------
class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class SceneShape(_Model):
    name: str = Field(description="the shape's name in the case")
    kind: str = Field(description="cylinder, frustum, box, sphere, capsule or mesh")
    measured_as: Literal["primitive", "convex_hull", "mesh"] = Field(
        description="what the kernel measures: the primitive itself, a mesh's convex hull (the default) or the "
        "mesh's triangles (exact: true)")
    vertices_m: list[Vec3] = Field(description="vertices in the scene's frame (CBI), m")
    faces: list[tuple[int, int, int]] = Field(description="triangles: indices into vertices_m")
    tessellation_tolerance_m: float = Field(
        description="no point of the true surface is farther than this from the triangles, m (0: exact)")


class SceneBody(_Model):
    body: Literal["ongoing", "spent"]
    cg_m: Vec3 = Field(description="the body's CG in CBI at the minimum, m")
    rotation_body_to_cbi: tuple[Vec3, Vec3, Vec3] = Field(
        description="rows of the rotation matrix from the body's axes to CBI (its third column is the body's "
        "roll axis z in CBI)")
    shapes: list[SceneShape]


class SceneWitness(_Model):
    shape: str = Field(description="the name of the shape this body's witness point lies on")
    point_m: Vec3 = Field(description="the witness point in CBI, m")


class ClearanceScene(_Model):
    """Both bodies' envelopes posed at the moment of minimum clearance, in one frame."""

    case: str
    frame: Literal["CBI"] = Field("CBI", description="the frame of every coordinate: CBI (eqs 9-10), m")
    unit: Literal["m"] = "m"
    time_s: float = Field(description="time since separation of the minimum clearance, s")
    distance_m: float = Field(description="the minimum clearance (signed: negative = penetration), m")
    margin_m: float = Field(description="the case's clearance margin, m")
    recontact: bool = Field(description="the minimum is at or below the margin")
    bodies: list[SceneBody] = Field(description="ongoing, then spent")
    witness: dict[Literal["ongoing", "spent"], SceneWitness] = Field(
        description="the closest points of the two envelopes (their segment's length is |distance_m|)")


# -- poses ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Poses:
    """Both bodies' poses at one instant: ``rot[b]`` body -> CBI, ``cg[b]`` the CG in CBI (m),
    with the case's parameter row and envelope arrays they were built from."""

    rot: np.ndarray  # (2, 3, 3)
    cg: np.ndarray  # (2, 3)
    params: np.ndarray  # (P,) the case's parameter row
    envelopes: EnvelopeArrays

    def arm(self, body: int) -> np.ndarray:
        """Body-axis arm from the CG to the reference point (``envelopes.reference_arm``)."""
        return reference_arm(self.params, body)

    def place(self, body: int, points_ref: np.ndarray) -> np.ndarray:
        """Points (k, 3) given in body axes about the reference point, in CBI (m)."""
        return (np.asarray(points_ref, dtype=float) + self.arm(body)) @ self.rot[body].T + self.cg[body]


def poses_at_minimum(report: dict[str, Any], case: SeparationCase) -> Poses:
    """The poses at the minimum envelope clearance of a nominal report (its ``min_clearance_state``:
    positions and attitudes in output units), through ``results.body_poses``."""
    from . import batch
    from .results import body_poses

    if "min_clearance_state" not in report:
        raise ValueError("the report has no min_clearance_state (a nominal run of a case with envelopes that "
                         "ended ok has one)")
    arrays = batch.pack(case)
    if arrays.envelopes is None:
        raise ValueError("the case has no envelopes on both bodies")
    y = np.zeros((1, L.N_STATE))  # only the pose part of the state is used
    for b, body in enumerate(L.BODY_NAMES):
        st = report["min_clearance_state"][body]
        for i, k in ((L.X, "x_m"), (L.Y, "y_m"), (L.Z, "z_m")):
            y[0, 12 * b + i] = st[k]
        for i, k in ((L.PSI, "psi_deg"), (L.THETA, "theta_deg"), (L.PHI, "phi_deg")):
            y[0, 12 * b + i] = np.radians(st[k])
    rot, pos = body_poses(y, arrays.params)
    return Poses(rot=rot[0], cg=pos[0], params=arrays.params[0], envelopes=arrays.envelopes)


# -- tessellation --------------------------------------------------------------------------------
def segments_for(radius_m: float, tolerance_m: float = TOLERANCE_M) -> int:
    """Segments around a circle of this radius so that its chordal error r (1 - cos(pi / n)) is at
    most ``tolerance_m`` (clamped to [MIN_SEGMENTS, MAX_SEGMENTS])."""
    if radius_m <= tolerance_m:
        return MIN_SEGMENTS
    n = math.ceil(math.pi / math.acos(1.0 - tolerance_m / radius_m))
    return max(MIN_SEGMENTS, min(MAX_SEGMENTS, n))


def revolve(profile: list[tuple[float, float]], n: int) -> tuple[np.ndarray, np.ndarray]:
    """A closed surface of revolution about z from a profile of (radius, z) points running from the
    bottom (a point on the axis, radius 0) over the outside to the top (radius 0): vertices (k, 3)
    and outward triangles (m, 3).  A profile point on the axis is one vertex (a pole or an apex)."""
    th = 2.0 * np.pi * np.arange(n) / n
    cs, sn = np.cos(th), np.sin(th)
    verts: list[np.ndarray] = []
    rings: list[np.ndarray] = []  # vertex indices of each profile point: (1,) on the axis, (n,) else
    count = 0
    for r, z in profile:
        if r == 0.0:
            verts.append(np.array([[0.0, 0.0, z]]))
            rings.append(np.array([count]))
            count += 1
        else:
            verts.append(np.stack([r * cs, r * sn, np.full(n, z)], axis=1))
            rings.append(count + np.arange(n))
            count += n
    faces: list[np.ndarray] = []
    nxt = (np.arange(n) + 1) % n
    for j in range(len(profile) - 1):
        a, b = rings[j], rings[j + 1]
        if profile[j] == profile[j + 1] or (len(a) == 1 and len(b) == 1):
            continue
        if len(a) == 1:  # from a pole out to a ring
            faces.append(np.stack([np.full(n, a[0]), b[nxt], b], axis=1))
        elif len(b) == 1:  # from a ring in to a pole
            faces.append(np.stack([a, a[nxt], np.full(n, b[0])], axis=1))
        else:
            faces.append(np.stack([a, a[nxt], b[nxt]], axis=1))
            faces.append(np.stack([a, b[nxt], b], axis=1))
    return np.concatenate(verts), np.concatenate(faces).astype(np.int64)


def _arc(radius: float, z0: float, phi0: float, phi1: float, m: int) -> list[tuple[float, float]]:
    """(radius, z) points of a meridian arc of a sphere centred at z0: phi from the bottom pole."""
    phis = np.linspace(phi0, phi1, m + 1)
    return [(0.0 if abs(math.sin(p)) < 1e-15 else radius * math.sin(p), z0 - radius * math.cos(p)) for p in phis]


def _box(a: float, b: float, c: float) -> tuple[np.ndarray, np.ndarray]:
    v = np.array([[sx * a, sy * b, sz * c] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
    # corners indexed 4 ix + 2 iy + iz; two outward triangles per face
    faces = [(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5),  # -x, +x
             (0, 4, 5), (0, 5, 1), (2, 3, 7), (2, 7, 6),  # -y, +y
             (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3)]  # -z, +z
    return v, np.array(faces, dtype=np.int64)


def row_mesh(row: np.ndarray, tolerance_m: float = TOLERANCE_M) -> tuple[np.ndarray, np.ndarray, float]:
    """A primitive envelope row (``geometry`` kinds SPHERE, CAPSULE, CYLINDER, FRUSTUM, BOX) as a
    triangle mesh in the body's axes about its reference point: (vertices, faces, the chordal bound)."""
    from . import geometry as g

    kind = int(row[0])
    a, b, c = float(row[13]), float(row[14]), float(row[15])
    if kind == g.BOX:
        local, faces = _box(a, b, c)
        tol = 0.0
    elif kind in (g.CYLINDER, g.FRUSTUM):
        top = c if kind == g.FRUSTUM else a  # radius a at z = -b, the other at z = +b
        n = segments_for(max(a, top), tolerance_m)
        local, faces = revolve([(0.0, -b), (a, -b), (top, b), (0.0, b)], n)
        tol = max(a, top) * (1.0 - math.cos(math.pi / n))
    elif kind in (g.SPHERE, g.CAPSULE):
        half = b if kind == g.CAPSULE else 0.0
        # a cell's error is about r (1 - cos(pi / n) cos(pi / 4m)), twice a circle's: half the tolerance
        n = segments_for(a, 0.5 * tolerance_m)
        m = max(2, math.ceil(n / 4))  # meridian steps per hemisphere: about the segments' angle
        profile = (_arc(a, -half, 0.0, 0.5 * math.pi, m) + _arc(a, half, 0.5 * math.pi, math.pi, m)
                   if half > 0.0 else _arc(a, 0.0, 0.0, math.pi, 2 * m))
        local, faces = revolve(profile, n)
        # Exact bound: each cell of the sphere projects radially onto its (planar) faces, so no
        # point of the surface is farther from them than a minus the face planes' distance from
        # the core (the centre, or the capsule's segment: its nearer end for a cap's face).
        p0, p1, p2 = local[faces[:, 0]], local[faces[:, 1]], local[faces[:, 2]]
        nrm = np.cross(p1 - p0, p2 - p0)
        nrm /= np.linalg.norm(nrm, axis=1)[:, None]
        ends = np.array([[0.0, 0.0, -half], [0.0, 0.0, half]])
        gap = np.abs(np.einsum("fk,efk->ef", nrm, ends[:, None, :] - p0[None, :, :])).min(axis=0)
        tol = float(a - gap.min())
    else:
        raise ValueError(f"row kind {kind} is not a primitive")
    rot = np.asarray(row[4:13], dtype=float).reshape(3, 3)
    return local @ rot.T + np.asarray(row[1:4], dtype=float), faces, tol


def _points(a: np.ndarray) -> list[Vec3]:
    return [(float(x), float(y), float(z)) for x, y, z in a]


def body_shapes(case: SeparationCase, poses: Poses, body: int,
                tolerance_m: float = TOLERANCE_M) -> list[SceneShape]:
    """One body's envelope shapes posed in CBI (row order = the case's order)."""
    from . import geometry as g

    shapes = (case.bodies.ongoing if body == L.ONGOING else case.bodies.spent).envelope
    out = []
    for s, row in zip(shapes, poses.envelopes.rows(body)):
        if isinstance(s, MeshShape):
            local, faces, tol = mesh_body_vertices(s), np.asarray(s.faces, dtype=np.int64), 0.0
            measured = "mesh" if int(row[0]) == g.MESH else "convex_hull"
        else:
            local, faces, tol = row_mesh(row, tolerance_m)
            measured = "primitive"
        out.append(SceneShape(name=s.name, kind=s.kind, measured_as=measured,  # type: ignore[arg-type]
                              vertices_m=_points(poses.place(body, local)),
                              faces=[(int(i), int(j), int(k)) for i, j, k in faces],
                              tessellation_tolerance_m=tol))
    return out


def clearance_scene(report: dict[str, Any], case: SeparationCase,
                    tolerance_m: float = TOLERANCE_M) -> ClearanceScene:
    """The scene at the minimum envelope clearance of a nominal report of ``case`` (its
    ``metrics.envelope`` and ``min_clearance_state``); ValueError for a report without them."""
    env = (report.get("metrics") or {}).get("envelope") or {}
    if env.get("min_clearance_m") is None or not env.get("witness_cbi_m"):
        raise ValueError("the report has no minimum envelope clearance")
    poses = poses_at_minimum(report, case)
    bodies = []
    for b, name in enumerate(L.BODY_NAMES):
        r = poses.rot[b]
        bodies.append(SceneBody(body=name, cg_m=_points(poses.cg[b][None, :])[0],  # type: ignore[arg-type]
                                rotation_body_to_cbi=tuple(_points(r)),  # type: ignore[arg-type]
                                shapes=body_shapes(case, poses, b, tolerance_m)))
    wit = env["witness_cbi_m"]
    witness = {b: SceneWitness(shape=env["shapes"][b], point_m=(wit[b]["x_m"], wit[b]["y_m"], wit[b]["z_m"]))
               for b in ("ongoing", "spent")}
    return ClearanceScene(case=report.get("case") or case.name, time_s=env["min_clearance_time_s"],
                          distance_m=env["min_clearance_m"], margin_m=env["margin_m"],
                          recontact=bool(env["recontact"]), bodies=bodies,
                          witness=witness)  # type: ignore[arg-type]
