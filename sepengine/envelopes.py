"""A case's body envelopes (``Body.envelope``) packed into ``sepengine.geometry`` rows (issue 15).

Each shape becomes one row of ``geometry.ROW_COLS`` floats (kind, origin, rotation shape -> body,
dimensions, bounding radius; GEOMETRY_INTERFACE.md).  The rows of a body are written **about the
vehicle reference point** (on the geometric axis at station 0) in body axes: a point (x, y,
station) of the case sits at (x, y, -station) there.  About the body's CG it sits at (x - cg_x,
y - cg_y, cg_z - station) (the case's convention, Jeyakumar & Nageswara Rao 2006 Fig. 2: body
z = Z_CG - station), i.e. the reference-point rows plus the arm (-cg_x, -cg_y, cg_z).  The CG is
dispersible, so instead of one set of rows per case the kernel places each body's reference point
at ``CG + T^T arm`` for that case's CG (``kernel/scalar_run``) and measures the same rows: the
same distances as rows packed per case about its CG (``rows_about_cg`` gives those for pictures and
tests), with one copy of the rows for a whole Monte Carlo batch.

Meshes enter the kernel as their convex hull by default (a HULL row and its vertices in the shape
frame, origin at the hull's vertex centroid): a conservative envelope (never a larger clearance
than the mesh itself).  A mesh with ``exact: true`` becomes a MESH row instead: the same hull
vertices (its support function, bounds and pictures) followed in the body's vertex array by its
triangle block (``geometry.MESH``: the triangle soup, per-triangle bounding spheres, the bounding
box; 5 nt + 2 rows) and its bounding-volume hierarchy (``geometry.mesh_bvh``: 6 (nt - 1) rows, the
row's column 19 pointing at it), all in the same arrays the kernel already takes; the kernel then
measures the triangles the hierarchy cannot rule out (``geometry._mesh_pair``).
docs/validation.md (clearance) says so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import layout as L
from .case import (
    BoxShape,
    CapsuleShape,
    CylinderShape,
    FrustumShape,
    MeshShape,
    SeparationCase,
    SphereShape,
)

#: Exact meshes are packed with their bounding-volume hierarchy (``geometry.mesh_bvh``, the MESH
#: row's column 19).  False packs them without it, so the kernel scans every triangle: the method
#: before the hierarchy, kept as bench/clearance_mesh.py's baseline and the tests' reference.
MESH_BVH = True


@dataclass(frozen=True)
class EnvelopeArrays:
    """The two bodies' rows (about their reference points, module doc) and hull vertices, with the
    shape names in row order; shared by every case of a batch (shapes are not dispersed)."""

    rows_ongoing: np.ndarray  # (na, ROW_COLS)
    verts_ongoing: np.ndarray  # (nva, 3)
    rows_spent: np.ndarray  # (nb, ROW_COLS)
    verts_spent: np.ndarray  # (nvb, 3)
    names_ongoing: tuple[str, ...]
    names_spent: tuple[str, ...]

    def rows(self, body: int) -> np.ndarray:
        return self.rows_ongoing if body == L.ONGOING else self.rows_spent

    def verts(self, body: int) -> np.ndarray:
        return self.verts_ongoing if body == L.ONGOING else self.verts_spent

    def names(self, body: int) -> tuple[str, ...]:
        return self.names_ongoing if body == L.ONGOING else self.names_spent


def _frame_for_axis(u: tuple[float, float, float] | None) -> np.ndarray:
    """Rotation shape -> body whose third column is the unit axis u (default the roll axis)."""
    if u is None:
        return np.eye(3)
    z = np.asarray(u, dtype=float)
    z = z / np.linalg.norm(z)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def _row(kind: int, origin: tuple[float, float, float], rot: np.ndarray, dims: tuple[float, ...]) -> np.ndarray:
    from .geometry import ROW_COLS

    r = np.zeros(ROW_COLS)
    r[0] = kind
    r[1:4] = origin
    r[4:13] = np.asarray(rot, dtype=float).reshape(9)
    r[13:13 + len(dims)] = dims
    return r


def mesh_body_vertices(m: MeshShape) -> np.ndarray:
    """A mesh's vertices in body axes about the reference point: (x, y, -station)."""
    v = np.asarray(m.vertices_m, dtype=float)
    return np.stack([v[:, 0], v[:, 1], -v[:, 2]], axis=1)


def _hull(points: np.ndarray) -> np.ndarray:
    """The convex hull's vertices of a point set (``geometry.mesh_hull_vertices``: scipy's Qhull)."""
    from .geometry import mesh_hull_vertices

    return mesh_hull_vertices(points)


def shape_rows(shapes: list, verts: list[np.ndarray], start: int) -> list[np.ndarray]:
    """Rows (about the reference point) of one body's shapes; hull vertices appended to ``verts``
    (``start`` = vertices already there)."""
    from . import geometry as g

    rows = []
    nv = start
    for s in shapes:
        if isinstance(s, (CylinderShape, CapsuleShape)):
            c, length = s.centre_and_length()
            rot = _frame_for_axis(s.axis)
            kind = g.CYLINDER if isinstance(s, CylinderShape) else g.CAPSULE
            rows.append(_row(kind, (s.x_m, s.y_m, -c), rot, (s.radius_m, 0.5 * length)))
        elif isinstance(s, FrustumShape):
            c = 0.5 * (s.station_from_m + s.station_to_m)
            hb = 0.5 * (s.station_to_m - s.station_from_m)
            # shape z is the body's forward roll axis: z = -b is the aft end (station_to_m)
            rows.append(_row(g.FRUSTUM, (s.x_m, s.y_m, -c), np.eye(3), (s.radius_to_m, hb, s.radius_from_m)))
        elif isinstance(s, BoxShape):
            a = math.radians(s.roll_deg)
            ca, sa = math.cos(a), math.sin(a)
            rot = np.array([[ca, -sa, 0.0], [sa, ca, 0.0], [0.0, 0.0, 1.0]])
            rows.append(_row(g.BOX, (s.x_m, s.y_m, -s.station_m), rot, s.half_extents()))
        elif isinstance(s, SphereShape):
            rows.append(_row(g.SPHERE, (s.x_m, s.y_m, -s.station_m), np.eye(3), (s.radius_m,)))
        elif isinstance(s, MeshShape):
            bv = mesh_body_vertices(s)
            hv = _hull(bv)
            centre = hv.mean(axis=0)
            verts.append(hv - centre)
            origin = (float(centre[0]), float(centre[1]), float(centre[2]))
            if s.exact:
                nt = len(s.faces)
                block = g.mesh_block(bv, np.asarray(s.faces, dtype=np.int64), centre)
                verts.append(block)
                r = _row(g.MESH, origin, np.eye(3), (float(nv), float(hv.shape[0]), float(nv + hv.shape[0]),
                                                     float(nt)))
                r[18] = 1.0 if g.mesh_topology(np.asarray(s.faces))["closed"] else 0.0
                nv += hv.shape[0] + block.shape[0]
                if MESH_BVH and nt >= 2:
                    tree = g.mesh_bvh(block, nt)
                    verts.append(tree)
                    r[19] = float(nv)
                    nv += tree.shape[0]
                rows.append(r)
            else:
                rows.append(_row(g.HULL, origin, np.eye(3), (float(nv), float(hv.shape[0]))))
                nv += hv.shape[0]
        else:  # pragma: no cover - the schema's union is closed
            raise TypeError(f"unknown shape {type(s).__name__}")
    return rows


def pack(case: SeparationCase) -> EnvelopeArrays | None:
    """The case's envelope arrays, None unless both bodies carry an envelope."""
    if not case.has_envelopes:
        return None
    from . import geometry as g

    out = []
    for body in (case.bodies.ongoing, case.bodies.spent):
        verts: list[np.ndarray] = []
        rows = np.array(shape_rows(list(body.envelope), verts, 0), dtype=float).reshape(-1, g.ROW_COLS)
        v = np.concatenate(verts, axis=0) if verts else np.zeros((0, 3))
        v = np.ascontiguousarray(v, dtype=float)
        g.finish_rows(rows, v)
        out.append((np.ascontiguousarray(rows), v, tuple(s.name for s in body.envelope)))
    (ra, va, na), (rb, vb, nb) = out
    return EnvelopeArrays(ra, va, rb, vb, na, nb)


def reference_arm(params_row: np.ndarray, body: int) -> np.ndarray:
    """Body-axis arm from a body's CG to its reference point: (-cg_x, -cg_y, cg_z) (module doc)."""
    o = L.BODY0 + body * L.N_BODY_PARAMS
    return np.array([-params_row[o + L.B_CGX], -params_row[o + L.B_CGY], params_row[o + L.B_CGZ]])


def rows_about_cg(env: EnvelopeArrays, params_row: np.ndarray, body: int) -> np.ndarray:
    """One case's rows of a body with their origins about that case's CG (the interface's own
    convention; what the kernel measures, module doc)."""
    rows = env.rows(body).copy()
    rows[:, 1:4] += reference_arm(params_row, body)
    return rows
