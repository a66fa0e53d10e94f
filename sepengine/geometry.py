"""Signed distance between the bodies' geometric envelopes (issue 15).

Pure numpy + numba, no I/O.  Each body's envelope is a list of convex shapes packed as float64
rows of ``ROW_COLS`` columns (layout below, shared with ``sepengine.envelopes`` which builds them
from the case).  ``envelope_distance`` is called by the kernel at every integration step of every
case, so its inner loops allocate nothing.

Row layout (one shape)::

    0        kind (SPHERE, CAPSULE, CYLINDER, FRUSTUM, BOX, HULL)
    1..3     origin of the shape frame, in the BODY frame about the body's CG (m)
    4..12    rotation, shape frame -> body frame, row-major (its columns are the shape axes in body axes)
    13..16   dimensions a, b, c, d:
               SPHERE   a = radius
               CAPSULE  a = radius, b = half-length of the segment along shape z
               CYLINDER a = radius, b = half-length along shape z
               FRUSTUM  a = radius at shape z = -b, b = half-length along shape z, c = radius at z = +b
                        (one of a, c may be 0: a cone)
               BOX      a, b, c = half-extents along shape x, y, z
               HULL     a = first vertex index into the hull vertex array, b = vertex count
                        (vertices in the shape frame)
               MESH     a, b as HULL (the mesh's convex hull: its support function, bound and
                        pictures), c = first row of its triangle block in the same vertex array,
                        d = triangle count (block layout at ``MESH``)
    17       bounding-sphere radius about the origin (culling), filled by ``finish_rows``
    18       MESH: 1 if the mesh is closed (inside/outside defined), else 0; other kinds 0
    19       MESH: first row of its bounding-volume hierarchy in the vertex array (``BVH_NODE_ROWS``;
             0: none, the triangles are scanned); other kinds 0

Method.  Every shape is a convex *core* dilated by a *margin*: a sphere is a point dilated by its
radius, a capsule a segment dilated by its radius, every other kind has margin 0.  The distance of
two shapes is that of their cores minus the two margins, which is exact for the signed distance
too as long as the cores are apart (the Minkowski difference of the shapes is the Minkowski
difference of the cores dilated by a ball of radius ``ma + mb``).  The distance of the cores is
found by GJK (Gilbert, Johnson, Keerthi 1988; van den Bergen 1999's termination) on their support
functions, with the sub-simplex closest point found by Voronoi-region tests (Ericson, Real-Time
Collision Detection, 5.1).  When the cores overlap, the penetration depth (negative distance) and
its witness points come from EPA (van den Bergen 2001) started from GJK's last simplex.

Tolerances.  GJK stops when the gap between its upper bound ``|v|`` and its lower bound
``v.w/|v|`` on the core distance is below ``GJK_TOL_M`` (1e-12 m), or when ``|v|`` stops
decreasing (round-off), or after ``GJK_MAX_ITER`` iterations.  For polytopes and the point/segment
cores the result is exact to round-off; for the curved kinds (cylinder, frustum) GJK converges
linearly and reaches the tolerance in ~20-40 iterations.  EPA stops when the support point in the
nearest face's normal is within ``EPA_TOL_M`` of that face (exact for boxes and hulls); on curved
kinds it is limited by ``EPA_MAX_VERTS`` polytope vertices (a few 1e-7 m on metre-sized shapes,
see docs/validation.md); a penetration is reported as such either way.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# -- the interface (GEOMETRY_INTERFACE.md) ---------------------------------------------------
SPHERE, CAPSULE, CYLINDER, FRUSTUM, BOX, HULL = 0, 1, 2, 3, 4, 5
#: A triangle mesh measured exactly (per triangle, ``_mesh_pair``).  Its rows in the vertex array,
#: from dims c (nt = dims d triangles), all in the shape frame:
#:   c + 3t .. c + 3t + 2   triangle t's three corners (a triangle soup: each triangle is a
#:                          3-vertex HULL over these rows, no copy)
#:   c + 3 nt + t           triangle t's bounding-sphere centre
#:   c + 4 nt + t           (triangle t's bounding-sphere radius, 0, 0)
#:   c + 5 nt, c + 5 nt + 1 the mesh's bounding box (min corner, max corner)
#: i.e. 5 nt + 2 rows (``mesh_block``); dims a, b point at its hull vertices (packed before).
MESH = 6
#: An exact mesh's triangle is skipped when a bound proves it no closer than the best so far less
#: this (m): triangles that tie with the minimum (a flat wall beside a body) are not each measured.
MESH_TIE_M = 1e-12
#: An exact mesh's bounding-volume hierarchy (``mesh_bvh``, built once when the case is packed):
#: nt - 1 internal nodes of a binary tree whose nt leaves are the triangles, node k at rows
#: b0 + BVH_NODE_ROWS k of the vertex array (b0 = the row's column 19), in the shape frame:
#:   +0       the centre of the node's oriented box
#:   +1..+3   the box's unit axes: the triangles' vertex spread's principal axes, largest first
#:            (+3 the thinnest: a flat patch's normal)
#:   +4       the box's half-extents along them (grown by 1e-14 (1 + |v|) m against round-off)
#:   +5       (bounding-sphere radius about the centre, child 0, child 1); a child k >= 0 is
#:            internal node k, k < 0 is triangle -k - 1
#: The node's triangles are split in two halves at the median of their centres along the first
#: axis, so the tree's depth is at most ceil(log2 nt) and the traversal's stack is bounded.
BVH_NODE_ROWS = 6
#: The traversal's stack (entries; the workspace holds codes and bounds): depth <= log2 nt + 1.
BVH_STACK = 64
KIND_NAMES = ("sphere", "capsule", "cylinder", "frustum", "box", "hull", "mesh")
ROW_COLS = 20
COL_KIND = 0
COL_ORIGIN = 1
COL_ROT = 4
COL_DIMS = 13
COL_BOUND = 17

# -- tolerances -------------------------------------------------------------------------------
#: GJK stops when its upper and lower bounds on the core distance are this close (m).
GJK_TOL_M = 1e-12
#: ... or this fraction of the distance, whichever is larger (1e-10: 3e-10 m at 3 m apart).
GJK_REL_TOL = 1e-10
#: Iteration cap of GJK (curved kinds need ~20-40 to reach GJK_TOL_M; polytopes a few).
GJK_MAX_ITER = 200
#: Below this core distance (m) the cores are taken as touching and EPA decides the depth.
GJK_ZERO_M = 1e-14
#: EPA stops when the new support point is this close to the nearest face (m).
EPA_TOL_M = 1e-12
#: EPA's polytope size cap (vertices); its face buffer is EPA_FACE_FACTOR times that.
EPA_MAX_VERTS = 160
EPA_FACE_FACTOR = 4
#: Starts of the depth's polish when EPA's buffers fill: its nearest faces (``_pair``).
EPA_POLISH_STARTS = 8


# -- rows ---------------------------------------------------------------------------------------

def make_row(kind: int, origin_m=(0.0, 0.0, 0.0), rotation=None, dims=(0.0, 0.0, 0.0, 0.0)) -> np.ndarray:
    """One packed row (bounding radius not yet filled: call ``finish_rows``)."""
    row = np.zeros(ROW_COLS)
    row[COL_KIND] = kind
    row[COL_ORIGIN:COL_ORIGIN + 3] = origin_m
    rot = np.eye(3) if rotation is None else np.asarray(rotation, dtype=float)
    row[COL_ROT:COL_ROT + 9] = rot.reshape(9)
    d = list(dims) + [0.0] * (4 - len(dims))
    row[COL_DIMS:COL_DIMS + 4] = d
    return row


def bounding_radius(row: np.ndarray, hull_vertices: np.ndarray) -> float:
    """Radius of a sphere about the shape origin that holds the shape."""
    kind = int(row[COL_KIND])
    a, b, c = row[COL_DIMS], row[COL_DIMS + 1], row[COL_DIMS + 2]
    if kind == SPHERE:
        return float(a)
    if kind == CAPSULE:
        return float(a + b)
    if kind == CYLINDER:
        return float(math.hypot(a, b))
    if kind == FRUSTUM:
        return float(math.hypot(max(a, c), b))
    if kind == BOX:
        return float(math.sqrt(a * a + b * b + c * c))
    if kind == HULL or kind == MESH:
        # a MESH's farthest point from its origin is a vertex of its hull
        i0, n = int(a), int(b)
        v = np.asarray(hull_vertices, dtype=float)[i0:i0 + n]
        return float(np.sqrt((v * v).sum(axis=1)).max()) if n else 0.0
    raise ValueError(f"unknown shape kind {kind}")


def finish_rows(rows: np.ndarray, hull_vertices: np.ndarray | None = None) -> np.ndarray:
    """Fill the bounding-sphere column of every row (in place) and return the rows.

    ``hull_vertices`` is the body's (N, 3) hull vertex array (shape frames), or None if the body
    has no HULL row.  Raises ValueError on rows that fail ``check_rows``.
    """
    rows = np.asarray(rows, dtype=np.float64)
    verts = np.zeros((0, 3)) if hull_vertices is None else np.asarray(hull_vertices, dtype=np.float64)
    problems = check_rows(rows, verts)
    if problems:
        raise ValueError("; ".join(problems))
    for i in range(rows.shape[0]):
        rows[i, COL_BOUND] = bounding_radius(rows[i], verts)
    return rows


def check_rows(rows: np.ndarray, hull_vertices: np.ndarray | None = None) -> list[str]:
    """Problems with packed rows (empty list: fine): kinds, finite positive dimensions, rotations."""
    rows = np.asarray(rows, dtype=np.float64)
    verts = np.zeros((0, 3)) if hull_vertices is None else np.asarray(hull_vertices, dtype=np.float64)
    out: list[str] = []
    if rows.ndim != 2 or rows.shape[1] != ROW_COLS:
        return [f"rows must have shape (n, {ROW_COLS}), got {rows.shape}"]
    for i, row in enumerate(rows):
        if not np.all(np.isfinite(row)):
            out.append(f"row {i}: non-finite value")
            continue
        kind = int(row[COL_KIND])
        if kind != row[COL_KIND] or kind not in range(7):
            out.append(f"row {i}: unknown kind {row[COL_KIND]}")
            continue
        rot = row[COL_ROT:COL_ROT + 9].reshape(3, 3)
        if np.abs(rot @ rot.T - np.eye(3)).max() > 1e-9 or np.linalg.det(rot) < 0:
            out.append(f"row {i}: rotation is not a proper orthonormal matrix")
        a, b, c = row[COL_DIMS:COL_DIMS + 3]
        name = KIND_NAMES[kind]
        if kind == SPHERE and not a > 0:
            out.append(f"row {i} ({name}): radius must be > 0")
        elif kind in (CAPSULE, CYLINDER) and not (a > 0 and (b > 0 or kind == CAPSULE) and b >= 0):
            out.append(f"row {i} ({name}): radius and half-length must be > 0")
        elif kind == FRUSTUM and not (b > 0 and a >= 0 and c >= 0 and max(a, c) > 0):
            out.append(f"row {i} ({name}): half-length > 0, radii >= 0, one radius > 0")
        elif kind == BOX and not (a > 0 and b > 0 and c > 0):
            out.append(f"row {i} ({name}): half-extents must be > 0")
        elif kind in (HULL, MESH):
            i0, n = int(a), int(b)
            if i0 != a or n != b or i0 < 0 or n < 4 or i0 + n > verts.shape[0]:
                out.append(f"row {i} ({name}): vertex range [{a}, {a}+{b}) not within {verts.shape[0]} vertices"
                           " (at least 4)")
            if kind == MESH:
                d = row[COL_DIMS + 3]
                t0, nt = int(c), int(d)
                if t0 != c or nt != d or t0 < 0 or nt < 1 or t0 + 5 * nt + 2 > verts.shape[0]:
                    out.append(f"row {i} ({name}): triangle block of {d} triangles from row {c} not within"
                               f" {verts.shape[0]} vertices")
                b0 = row[19]
                if b0 != 0 and (b0 != int(b0) or b0 < t0 + 5 * nt + 2 or nt < 2
                                or int(b0) + BVH_NODE_ROWS * (nt - 1) > verts.shape[0]):
                    out.append(f"row {i} ({name}): bounding-volume hierarchy from row {b0} not within"
                               f" {verts.shape[0]} vertices after the triangle block")
    return out


# -- support functions ----------------------------------------------------------------------------

@njit(cache=True, inline='always')
def _margin(row):
    k = int(row[0])
    if k == SPHERE or k == CAPSULE:
        return row[13]
    return 0.0


@njit(cache=True, inline='always')
def _support_local(row, verts, x, y, z):
    """Support point of the shape's CORE (margins excluded) in direction (x, y, z), shape frame."""
    k = int(row[0])
    a = row[13]
    b = row[14]
    if k == SPHERE:
        return 0.0, 0.0, 0.0
    if k == CAPSULE:
        return 0.0, 0.0, (b if z >= 0.0 else -b)
    if k == CYLINDER:
        rxy = math.sqrt(x * x + y * y)
        zz = b if z >= 0.0 else -b
        if rxy > 0.0:
            s = a / rxy
            return x * s, y * s, zz
        return 0.0, 0.0, zz
    if k == FRUSTUM:
        c = row[15]
        rxy = math.sqrt(x * x + y * y)
        ux = 0.0
        uy = 0.0
        if rxy > 0.0:
            ux = x / rxy
            uy = y / rxy
        # the frustum is the hull of its two end discs: the better of the two disc supports
        if b * z + c * rxy >= -b * z + a * rxy:
            return c * ux, c * uy, b
        return a * ux, a * uy, -b
    if k == BOX:
        c = row[15]
        return (a if x >= 0.0 else -a), (b if y >= 0.0 else -b), (c if z >= 0.0 else -c)
    # HULL: linear scan (hulls of a few hundred vertices at most on the fast path)
    i0 = int(a)
    n = int(b)
    best = -np.inf
    bi = i0
    for i in range(i0, i0 + n):
        dd = verts[i, 0] * x + verts[i, 1] * y + verts[i, 2] * z
        if dd > best:
            best = dd
            bi = i
    return verts[bi, 0], verts[bi, 1], verts[bi, 2]


@njit(cache=True, error_model='numpy', fastmath=False)
def _shape_frame(row, r, p, f):
    """f[0:9] = r @ R_shape (shape -> common, row-major), f[9:12] = r @ origin + p."""
    for i in range(3):
        for j in range(3):
            f[3 * i + j] = r[i, 0] * row[4 + j] + r[i, 1] * row[7 + j] + r[i, 2] * row[10 + j]
        f[9 + i] = r[i, 0] * row[1] + r[i, 1] * row[2] + r[i, 2] * row[3] + p[i]


@njit(cache=True, inline='always')
def _support_world(row, verts, f, dx, dy, dz):
    lx = f[0] * dx + f[3] * dy + f[6] * dz
    ly = f[1] * dx + f[4] * dy + f[7] * dz
    lz = f[2] * dx + f[5] * dy + f[8] * dz
    sx, sy, sz = _support_local(row, verts, lx, ly, lz)
    return (f[0] * sx + f[1] * sy + f[2] * sz + f[9],
            f[3] * sx + f[4] * sy + f[5] * sz + f[10],
            f[6] * sx + f[7] * sy + f[8] * sz + f[11])


@njit(cache=True, inline='always')
def _support_pair(row_a, verts_a, fa, row_b, verts_b, fb, dx, dy, dz, S, k):
    """S[k] = (w, a, b): a = s_A(d), b = s_B(-d), w = a - b = s_{A-B}(d)."""
    ax, ay, az = _support_world(row_a, verts_a, fa, dx, dy, dz)
    bx, by, bz = _support_world(row_b, verts_b, fb, -dx, -dy, -dz)
    S[k, 0] = ax - bx
    S[k, 1] = ay - by
    S[k, 2] = az - bz
    S[k, 3] = ax
    S[k, 4] = ay
    S[k, 5] = az
    S[k, 6] = bx
    S[k, 7] = by
    S[k, 8] = bz


# -- closest point of a simplex to the origin -------------------------------------------------------

@njit(cache=True, inline='always')
def _seg(ax, ay, az, bx, by, bz):
    """Barycentric (la, lb) of the point of segment ab closest to the origin."""
    ex = bx - ax
    ey = by - ay
    ez = bz - az
    ee = ex * ex + ey * ey + ez * ez
    if ee <= 0.0:
        return 1.0, 0.0
    t = -(ax * ex + ay * ey + az * ez) / ee
    if t <= 0.0:
        return 1.0, 0.0
    if t >= 1.0:
        return 0.0, 1.0
    return 1.0 - t, t


@njit(cache=True, error_model='numpy', fastmath=False)
def _tri_edges(ax, ay, az, bx, by, bz, cx, cy, cz, skip_a, skip_b, skip_c):
    """The best of the triangle's edges (those opposite a vertex flagged skip_* are left out)."""
    best = np.inf
    r0 = 1.0
    r1 = 0.0
    r2 = 0.0
    if not skip_c:
        l0, l1 = _seg(ax, ay, az, bx, by, bz)
        px = l0 * ax + l1 * bx
        py = l0 * ay + l1 * by
        pz = l0 * az + l1 * bz
        dd = px * px + py * py + pz * pz
        if dd < best:
            best = dd
            r0, r1, r2 = l0, l1, 0.0
    if not skip_b:
        l0, l1 = _seg(ax, ay, az, cx, cy, cz)
        px = l0 * ax + l1 * cx
        py = l0 * ay + l1 * cy
        pz = l0 * az + l1 * cz
        dd = px * px + py * py + pz * pz
        if dd < best:
            best = dd
            r0, r1, r2 = l0, 0.0, l1
    if not skip_a:
        l0, l1 = _seg(bx, by, bz, cx, cy, cz)
        px = l0 * bx + l1 * cx
        py = l0 * by + l1 * cy
        pz = l0 * bz + l1 * cz
        dd = px * px + py * py + pz * pz
        if dd < best:
            r0, r1, r2 = 0.0, l0, l1
    return r0, r1, r2


@njit(cache=True, error_model='numpy', fastmath=False)
def _tri(ax, ay, az, bx, by, bz, cx, cy, cz):
    """Barycentric (la, lb, lc) of the point of triangle abc closest to the origin.

    Signed areas in the coordinate plane of largest projected area (Montanari, Petrinic, Barbieri
    2017, "S2D"), with the plane's normal taken from the two shortest edges: GJK on curved shapes
    builds slivers (one far vertex, two nearly coincident ones) on which the textbook
    dot-product formulas lose the few 1e-7 m that decide whether a new support point helps."""
    lab = (bx - ax) ** 2 + (by - ay) ** 2 + (bz - az) ** 2
    lbc = (cx - bx) ** 2 + (cy - by) ** 2 + (cz - bz) ** 2
    lca = (ax - cx) ** 2 + (ay - cy) ** 2 + (az - cz) ** 2
    # the normal (b - a) x (c - a), computed at the vertex opposite the longest edge
    if lab >= lbc and lab >= lca:
        ux, uy, uz = ax - cx, ay - cy, az - cz
        wx, wy, wz = bx - cx, by - cy, bz - cz
        ox, oy, oz = cx, cy, cz
    elif lbc >= lca:
        ux, uy, uz = bx - ax, by - ay, bz - az
        wx, wy, wz = cx - ax, cy - ay, cz - az
        ox, oy, oz = ax, ay, az
    else:
        ux, uy, uz = cx - bx, cy - by, cz - bz
        wx, wy, wz = ax - bx, ay - by, az - bz
        ox, oy, oz = bx, by, bz
    nx = uy * wz - uz * wy
    ny = uz * wx - ux * wz
    nz = ux * wy - uy * wx
    nn = nx * nx + ny * ny + nz * nz
    if not nn > 0.0:
        return _tri_edges(ax, ay, az, bx, by, bz, cx, cy, cz, False, False, False)
    t = (nx * ox + ny * oy + nz * oz) / nn
    px = nx * t
    py = ny * t
    pz = nz * t
    # drop the coordinate of the largest normal component
    anx = abs(nx)
    any_ = abs(ny)
    anz = abs(nz)
    if anx >= any_ and anx >= anz:
        a1, a2, b1, b2, c1, c2, p1, p2 = ay, az, by, bz, cy, cz, py, pz
    elif any_ >= anz:
        a1, a2, b1, b2, c1, c2, p1, p2 = az, ax, bz, bx, cz, cx, pz, px
    else:
        a1, a2, b1, b2, c1, c2, p1, p2 = ax, ay, bx, by, cx, cy, px, py
    mu = (b1 - a1) * (c2 - a2) - (b2 - a2) * (c1 - a1)
    ca = (b1 - p1) * (c2 - p2) - (b2 - p2) * (c1 - p1)
    cb = (c1 - p1) * (a2 - p2) - (c2 - p2) * (a1 - p1)
    cc = (a1 - p1) * (b2 - p2) - (a2 - p2) * (b1 - p1)
    if mu == 0.0:
        return _tri_edges(ax, ay, az, bx, by, bz, cx, cy, cz, False, False, False)
    oa = ca * mu < 0.0
    ob = cb * mu < 0.0
    oc = cc * mu < 0.0
    if not (oa or ob or oc):
        return ca / mu, cb / mu, cc / mu
    # outside across the edges opposite the vertices whose sub-area changed sign: the nearest
    # point is on one of those edges
    return _tri_edges(ax, ay, az, bx, by, bz, cx, cy, cz, not oa, not ob, not oc)


@njit(cache=True, error_model='numpy', fastmath=False)
def _tri_sub(S, i, j, k):
    return _tri(S[i, 0], S[i, 1], S[i, 2], S[j, 0], S[j, 1], S[j, 2], S[k, 0], S[k, 1], S[k, 2])


@njit(cache=True, inline='always')
def _det(S, i, j, k, o):
    """(S_j - S_i) x (S_k - S_i) . (S_o - S_i), with S_o = the origin when o < 0."""
    ex = S[j, 0] - S[i, 0]
    ey = S[j, 1] - S[i, 1]
    ez = S[j, 2] - S[i, 2]
    fx = S[k, 0] - S[i, 0]
    fy = S[k, 1] - S[i, 1]
    fz = S[k, 2] - S[i, 2]
    nx = ey * fz - ez * fy
    ny = ez * fx - ex * fz
    nz = ex * fy - ey * fx
    if o < 0:
        return -(nx * S[i, 0] + ny * S[i, 1] + nz * S[i, 2])
    return nx * (S[o, 0] - S[i, 0]) + ny * (S[o, 1] - S[i, 1]) + nz * (S[o, 2] - S[i, 2])


@njit(cache=True, error_model='numpy', fastmath=False)
def _closest(S, n, lam):
    """Reduce simplex S[:n] to the smallest sub-simplex holding its point closest to the origin.

    Writes the barycentric weights into lam[:m] and returns m; m == 4 means the origin is inside
    the tetrahedron (the sets overlap)."""
    l0 = 1.0
    l1 = 0.0
    l2 = 0.0
    l3 = 0.0
    if n == 2:
        l0, l1 = _seg(S[0, 0], S[0, 1], S[0, 2], S[1, 0], S[1, 1], S[1, 2])
    elif n == 3:
        l0, l1, l2 = _tri_sub(S, 0, 1, 2)
    elif n == 4:
        # inside when the origin is on the inner side of all four faces (each sub-volume with the
        # origin for one vertex has the sign of the whole); a flat tetrahedron holds nothing
        # barycentric weights of the origin, each a ratio of the face's determinant with the
        # origin to that with the opposite vertex; on a sliver tetrahedron (nearly flat, as GJK
        # builds near curved surfaces) round-off can make all four positive, but not all in
        # [0, 1] with sum 1 unless the origin really is inside
        q0 = _det(S, 1, 2, 3, 0)
        q1 = _det(S, 0, 2, 3, 1)
        q2 = _det(S, 0, 1, 3, 2)
        q3 = _det(S, 0, 1, 2, 3)
        if q0 != 0.0 and q1 != 0.0 and q2 != 0.0 and q3 != 0.0:
            b0 = _det(S, 1, 2, 3, -1) / q0
            b1 = _det(S, 0, 2, 3, -1) / q1
            b2 = _det(S, 0, 1, 3, -1) / q2
            b3 = _det(S, 0, 1, 2, -1) / q3
            if b0 > 0.0 and b1 > 0.0 and b2 > 0.0 and b3 > 0.0 and abs(b0 + b1 + b2 + b3 - 1.0) <= 1e-9:
                lam[0] = b0
                lam[1] = b1
                lam[2] = b2
                lam[3] = b3
                return 4
        # outside: the nearest of the four faces' nearest points (all four, no plane-side
        # shortcut, which round-off gets wrong on the slivers GJK builds near curved surfaces)
        best = np.inf
        for f in range(4):
            if f == 0:
                i, j, k, o = 0, 1, 2, 3
            elif f == 1:
                i, j, k, o = 0, 1, 3, 2
            elif f == 2:
                i, j, k, o = 0, 2, 3, 1
            else:
                i, j, k, o = 1, 2, 3, 0
            a, b, c = _tri_sub(S, i, j, k)
            px = a * S[i, 0] + b * S[j, 0] + c * S[k, 0]
            py = a * S[i, 1] + b * S[j, 1] + c * S[k, 1]
            pz = a * S[i, 2] + b * S[j, 2] + c * S[k, 2]
            dd = px * px + py * py + pz * pz
            if dd < best:
                best = dd
                if o == 3:
                    l0, l1, l2, l3 = a, b, c, 0.0
                elif o == 2:
                    l0, l1, l2, l3 = a, b, 0.0, c
                elif o == 1:
                    l0, l1, l2, l3 = a, 0.0, b, c
                else:
                    l0, l1, l2, l3 = 0.0, a, b, c
    # compact to the vertices with weight > 0
    m = 0
    for i in range(n):
        li = l0 if i == 0 else (l1 if i == 1 else (l2 if i == 2 else l3))
        if li > 0.0:
            if m != i:
                for c in range(9):
                    S[m, c] = S[i, c]
            lam[m] = li
            m += 1
    if m == 0:
        lam[0] = 1.0
        m = 1
    return m


# -- GJK -------------------------------------------------------------------------------------------

@njit(cache=True, error_model='numpy', fastmath=False)
def _gjk(row_a, verts_a, fa, row_b, verts_b, fb, S, lam, out, cutoff=np.inf):
    """Distance between the CORES of two shapes (frames fa, fb).

    Returns (status, n, dist): status 0 = apart, dist the core distance and out[0:3], out[3:6] the
    witness points on A and B; status 1 = the cores touch or overlap, S[:n] GJK's last simplex
    (for EPA) and out the last witness pair; status 2 = given up, the core distance being proved
    >= cutoff by GJK's lower bound (dist = that bound): the union's pairs that cannot win."""
    dx = fa[9] - fb[9]
    dy = fa[10] - fb[10]
    dz = fa[11] - fb[11]
    if dx * dx + dy * dy + dz * dz == 0.0:
        dx = 1.0
    _support_pair(row_a, verts_a, fa, row_b, verts_b, fb, -dx, -dy, -dz, S, 0)
    n = 1
    lam[0] = 1.0
    vx = S[0, 0]
    vy = S[0, 1]
    vz = S[0, 2]
    vv = vx * vx + vy * vy + vz * vz
    for c in range(6):
        out[c] = S[0, 3 + c]
    zero2 = GJK_ZERO_M * GJK_ZERO_M
    out[7] = 3.0
    for it in range(GJK_MAX_ITER):
        out[6] = it
        if vv <= zero2:
            out[7] = 4.0
            return 1, n, 0.0
        _support_pair(row_a, verts_a, fa, row_b, verts_b, fb, -vx, -vy, -vz, S, n)
        vw = vx * S[n, 0] + vy * S[n, 1] + vz * S[n, 2]
        nv_ = math.sqrt(vv)
        # van den Bergen's test: |v| - v.w/|v| (upper minus lower bound) below the tolerance
        if vv - vw <= max(GJK_TOL_M, GJK_REL_TOL * nv_) * nv_:
            out[7] = 0.0
            break
        if vw >= cutoff * nv_:
            out[7] = 5.0
            return 2, n, vw / nv_
        dup = False
        for i in range(n):
            if S[i, 0] == S[n, 0] and S[i, 1] == S[n, 1] and S[i, 2] == S[n, 2]:
                dup = True
        if dup:
            out[7] = 1.0
            break
        n = _closest(S, n + 1, lam)
        if n == 4:
            return 1, 4, 0.0
        nx = 0.0
        ny = 0.0
        nz = 0.0
        for i in range(n):
            nx += lam[i] * S[i, 0]
            ny += lam[i] * S[i, 1]
            nz += lam[i] * S[i, 2]
        nvv = nx * nx + ny * ny + nz * nz
        if nvv >= vv:
            out[7] = 2.0
            break  # no progress (round-off): keep the previous, better, pair
        vx = nx
        vy = ny
        vz = nz
        vv = nvv
        for c in range(6):
            s = 0.0
            for i in range(n):
                s += lam[i] * S[i, 3 + c]
            out[c] = s
    ex = out[0] - out[3]
    ey = out[1] - out[4]
    ez = out[2] - out[5]
    d = math.sqrt(ex * ex + ey * ey + ez * ez)
    if d <= GJK_ZERO_M:
        return 1, n, 0.0
    return 0, n, d


# -- EPA -------------------------------------------------------------------------------------------

@njit(cache=True, error_model='numpy', fastmath=False)
def _face_plane(V, F, FN, f):
    a = F[f, 0]
    b = F[f, 1]
    c = F[f, 2]
    ex = V[b, 0] - V[a, 0]
    ey = V[b, 1] - V[a, 1]
    ez = V[b, 2] - V[a, 2]
    gx = V[c, 0] - V[a, 0]
    gy = V[c, 1] - V[a, 1]
    gz = V[c, 2] - V[a, 2]
    nx = ey * gz - ez * gy
    ny = ez * gx - ex * gz
    nz = ex * gy - ey * gx
    ln = math.sqrt(nx * nx + ny * ny + nz * nz)
    if ln <= 0.0:
        FN[f, 0] = 0.0
        FN[f, 1] = 0.0
        FN[f, 2] = 0.0
        FN[f, 3] = np.inf  # a sliver: never the nearest face, never visible
        return
    nx /= ln
    ny /= ln
    nz /= ln
    FN[f, 0] = nx
    FN[f, 1] = ny
    FN[f, 2] = nz
    FN[f, 3] = nx * V[a, 0] + ny * V[a, 1] + nz * V[a, 2]


@njit(cache=True, error_model='numpy', fastmath=False)
def _bary(V, ia, ib, ic, qx, qy, qz):
    """Barycentric weights of point q (in the triangle's plane) in triangle V[ia] V[ib] V[ic]."""
    px = qx - V[ia, 0]
    py = qy - V[ia, 1]
    pz = qz - V[ia, 2]
    e0x = V[ib, 0] - V[ia, 0]
    e0y = V[ib, 1] - V[ia, 1]
    e0z = V[ib, 2] - V[ia, 2]
    e1x = V[ic, 0] - V[ia, 0]
    e1y = V[ic, 1] - V[ia, 1]
    e1z = V[ic, 2] - V[ia, 2]
    d00 = e0x * e0x + e0y * e0y + e0z * e0z
    d01 = e0x * e1x + e0y * e1y + e0z * e1z
    d11 = e1x * e1x + e1y * e1y + e1z * e1z
    d20 = px * e0x + py * e0y + pz * e0z
    d21 = px * e1x + py * e1y + pz * e1z
    den = d00 * d11 - d01 * d01
    if not den > 0.0:
        return 1.0, -1.0, -1.0  # a sliver: never preferred
    lb = (d11 * d20 - d01 * d21) / den
    lc = (d00 * d21 - d01 * d20) / den
    return 1.0 - lb - lc, lb, lc


@njit(cache=True, error_model='numpy', fastmath=False)
def _perpendicular(ux, uy, uz):
    """A unit vector perpendicular to u (u need not be unit, must be nonzero)."""
    ax = abs(ux)
    ay = abs(uy)
    az = abs(uz)
    if ax <= ay and ax <= az:
        px, py, pz = 0.0, -uz, uy        # u x e_x
    elif ay <= az:
        px, py, pz = uz, 0.0, -ux        # u x e_y
    else:
        px, py, pz = -uy, ux, 0.0        # u x e_z
    ln = math.sqrt(px * px + py * py + pz * pz)
    if ln == 0.0:
        return 1.0, 0.0, 0.0
    return px / ln, py / ln, pz / ln


@njit(cache=True, error_model='numpy', fastmath=False)
def _epa(row_a, verts_a, fa, row_b, verts_b, fb, S, n, out, cand):
    """Penetration depth of overlapping CORES, from GJK's last simplex S[:n].

    Returns (depth, nx, ny, nz): n the unit normal pointing from A towards B (B moved by
    depth * n touches A); out[0:3], out[3:6] the witness points on A and B (pA - pB = depth * n).
    cand (K, 4): when the buffers fill (exit 11) the normals and distances of the K faces nearest
    the origin, nearest first (distance inf in unused rows): the starts ``_pair`` polishes from,
    since the nearest face of a capped polytope may lie in another basin of h than the depth."""
    mv = EPA_MAX_VERTS
    mf = mv * EPA_FACE_FACTOR
    V = np.empty((mv, 9))
    F = np.empty((mf, 3), np.int64)
    FN = np.empty((mf, 4))
    alive = np.zeros(mf, np.bool_)
    FA = np.empty((mf, 3), np.int64)
    E = np.empty((mf, 3), np.int64)
    free = np.empty(mf, np.int64)  # slots of removed faces, reused for new ones
    nfree = 0
    seen = np.zeros(mf, np.int64)
    stack = np.empty(mf, np.int64)
    rem = np.empty(mf, np.int64)
    newf = np.empty(mf, np.int64)
    start = np.empty(mv, np.int64)
    for i in range(n):
        for c in range(9):
            V[i, c] = S[i, c]
    nv = n
    scale = row_a[17] + row_b[17]
    if not scale > 0.0:
        scale = 1.0
    eps = 1e-12 * scale
    # blow GJK's simplex up to a tetrahedron (it holds the origin, so its hull does too)
    if nv == 1:
        for k in range(6):
            d = 1.0 if k % 2 == 0 else -1.0
            dx = d if k // 2 == 0 else 0.0
            dy = d if k // 2 == 1 else 0.0
            dz = d if k // 2 == 2 else 0.0
            _support_pair(row_a, verts_a, fa, row_b, verts_b, fb, dx, dy, dz, V, 1)
            if math.sqrt((V[1, 0] - V[0, 0]) ** 2 + (V[1, 1] - V[0, 1]) ** 2 + (V[1, 2] - V[0, 2]) ** 2) > eps:
                nv = 2
                break
    if nv == 2:
        ux = V[1, 0] - V[0, 0]
        uy = V[1, 1] - V[0, 1]
        uz = V[1, 2] - V[0, 2]
        lu = math.sqrt(ux * ux + uy * uy + uz * uz)
        px, py, pz = _perpendicular(ux, uy, uz)
        qx = (uy * pz - uz * py) / lu
        qy = (uz * px - ux * pz) / lu
        qz = (ux * py - uy * px) / lu
        for k in range(6):
            ang = k * math.pi / 3.0
            ca = math.cos(ang)
            sa = math.sin(ang)
            _support_pair(row_a, verts_a, fa, row_b, verts_b, fb,
                          ca * px + sa * qx, ca * py + sa * qy, ca * pz + sa * qz, V, 2)
            wx = V[2, 0] - V[0, 0]
            wy = V[2, 1] - V[0, 1]
            wz = V[2, 2] - V[0, 2]
            cx = wy * uz - wz * uy
            cy = wz * ux - wx * uz
            cz = wx * uy - wy * ux
            if math.sqrt(cx * cx + cy * cy + cz * cz) / lu > eps:
                nv = 3
                break
    if nv == 3:
        ux = V[1, 0] - V[0, 0]
        uy = V[1, 1] - V[0, 1]
        uz = V[1, 2] - V[0, 2]
        wx = V[2, 0] - V[0, 0]
        wy = V[2, 1] - V[0, 1]
        wz = V[2, 2] - V[0, 2]
        nx = uy * wz - uz * wy
        ny = uz * wx - ux * wz
        nz = ux * wy - uy * wx
        ln = math.sqrt(nx * nx + ny * ny + nz * nz)
        if ln > 0.0:
            nx /= ln
            ny /= ln
            nz /= ln
            for k in range(2):
                s = 1.0 if k == 0 else -1.0
                _support_pair(row_a, verts_a, fa, row_b, verts_b, fb, s * nx, s * ny, s * nz, V, 3)
                h = nx * (V[3, 0] - V[0, 0]) + ny * (V[3, 1] - V[0, 1]) + nz * (V[3, 2] - V[0, 2])
                if abs(h) > eps:
                    nv = 4
                    break
    if nv < 4:
        # the Minkowski difference is flat (no solid): touching, depth 0
        out[7] = 12.0
        return 0.0, 1.0, 0.0, 0.0
    # the four faces, each oriented away from the vertex it does not hold
    for f in range(4):
        if f == 0:
            i, j, k, o = 0, 1, 2, 3
        elif f == 1:
            i, j, k, o = 0, 1, 3, 2
        elif f == 2:
            i, j, k, o = 0, 2, 3, 1
        else:
            i, j, k, o = 1, 2, 3, 0
        F[f, 0] = i
        F[f, 1] = j
        F[f, 2] = k
        _face_plane(V, F, FN, f)
        if FN[f, 0] * (V[o, 0] - V[i, 0]) + FN[f, 1] * (V[o, 1] - V[i, 1]) + FN[f, 2] * (V[o, 2] - V[i, 2]) > 0.0:
            F[f, 1] = k
            F[f, 2] = j
            _face_plane(V, F, FN, f)
        alive[f] = True
    # adjacency: FA[f, e] is the face across edge e = (F[f, e], F[f, e + 1]); that edge runs the
    # other way in the neighbour
    for f in range(4):
        for e in range(3):
            i = F[f, e]
            j = F[f, (e + 1) % 3]
            for g2 in range(4):
                for e2 in range(3):
                    if F[g2, e2] == j and F[g2, (e2 + 1) % 3] == i:
                        FA[f, e] = g2
    nf = 4
    out[7] = 11.0
    fbest = -1
    dbest = np.inf
    mark = 0
    for _ in range(4 * mv):
        fbest = -1
        dbest = np.inf
        for f in range(nf):
            if alive[f] and FN[f, 3] < dbest:
                dbest = FN[f, 3]
                fbest = f
        if fbest < 0 or nv >= mv:
            break  # buffers full: the nearest face is a lower bound within the last gap
        nx = FN[fbest, 0]
        ny = FN[fbest, 1]
        nz = FN[fbest, 2]
        _support_pair(row_a, verts_a, fa, row_b, verts_b, fb, nx, ny, nz, V, nv)
        wx = V[nv, 0]
        wy = V[nv, 1]
        wz = V[nv, 2]
        sd = nx * wx + ny * wy + nz * wz
        if sd - dbest <= EPA_TOL_M:
            out[7] = 10.0
            break
        # the faces the new point sees, by flood fill from the nearest one (a connected cap, so
        # that its boundary, the horizon, is one loop)
        mark += 1
        seen[fbest] = mark
        stack[0] = fbest
        ns = 1
        nrem = 0
        while ns > 0:
            ns -= 1
            f = stack[ns]
            rem[nrem] = f
            nrem += 1
            for e in range(3):
                g2 = FA[f, e]
                if seen[g2] == mark:
                    continue
                if FN[g2, 0] * wx + FN[g2, 1] * wy + FN[g2, 2] * wz - FN[g2, 3] > 0.0:
                    seen[g2] = mark
                    stack[ns] = g2
                    ns += 1
        # horizon edges: edges of removed faces whose neighbour stays
        ne = 0
        for q in range(nrem):
            f = rem[q]
            for e in range(3):
                g2 = FA[f, e]
                if seen[g2] != mark:
                    E[ne, 0] = F[f, e]
                    E[ne, 1] = F[f, (e + 1) % 3]
                    E[ne, 2] = g2
                    ne += 1
        if nf - nrem + ne > mf:
            break
        # one loop: every horizon vertex starts exactly one horizon edge
        ok = True
        for q in range(ne):
            start[E[q, 0]] = -1
        for q in range(ne):
            if start[E[q, 0]] != -1:
                ok = False
            start[E[q, 0]] = q
        if not ok:
            out[7] = 14.0
            break  # a visible region with a hole (round-off): keep the current bound
        for q in range(nrem):
            alive[rem[q]] = False
            free[nfree] = rem[q]
            nfree += 1
        for q in range(ne):
            if nfree > 0:
                nfree -= 1
                f = free[nfree]
            else:
                f = nf
                nf += 1
            F[f, 0] = E[q, 0]
            F[f, 1] = E[q, 1]
            F[f, 2] = nv
            _face_plane(V, F, FN, f)
            alive[f] = True
            seen[f] = 0
            newf[q] = f
        for q in range(ne):
            f = newf[q]
            g2 = E[q, 2]
            FA[f, 0] = g2
            # the kept neighbour's edge that ran (j, i) now faces the new face
            for e2 in range(3):
                if F[g2, e2] == E[q, 1] and F[g2, (e2 + 1) % 3] == E[q, 0]:
                    FA[g2, e2] = f
            # edge 1 = (j, w): the new face of the horizon edge starting at j; edge 2 = (w, i):
            # the one of the horizon edge ending at i
            FA[f, 1] = newf[start[E[q, 1]]]
        for q in range(ne):
            f = newf[q]
            FA[FA[f, 1], 2] = f
        nv += 1
    out[6] = nv
    for r in range(cand.shape[0]):
        cand[r, 3] = np.inf
    if out[7] == 11.0:
        # the K nearest faces, by K passes (K is small, the faces a few hundred)
        for r in range(cand.shape[0]):
            fr = -1
            dr = np.inf
            for f in range(nf):
                if not alive[f] or FN[f, 3] >= dr:
                    continue
                taken = False
                for r2 in range(r):
                    if cand[r2, 3] == FN[f, 3] and cand[r2, 0] == FN[f, 0] and cand[r2, 1] == FN[f, 1] \
                            and cand[r2, 2] == FN[f, 2]:
                        taken = True
                if not taken:
                    fr = f
                    dr = FN[f, 3]
            if fr < 0:
                break
            for c in range(4):
                cand[r, c] = FN[fr, c]
    if fbest < 0:
        out[7] = 13.0
        return 0.0, 1.0, 0.0, 0.0
    nx = FN[fbest, 0]
    ny = FN[fbest, 1]
    nz = FN[fbest, 2]
    depth = dbest
    # barycentric coordinates of the origin's projection q on the nearest face; a flat side of
    # A - B (box faces) is several coplanar triangles and q may lie in a neighbour of the one
    # found nearest: take the coplanar triangle that holds q best (Ericson 3.4 for the weights)
    qx = depth * nx
    qy = depth * ny
    qz = depth * nz
    ia = F[fbest, 0]
    ib = F[fbest, 1]
    ic = F[fbest, 2]
    la, lb, lc = _bary(V, ia, ib, ic, qx, qy, qz)
    worst = min(la, min(lb, lc))
    if worst < 0.0:
        for f in range(nf):
            if not alive[f] or f == fbest:
                continue
            # q on this face's plane too (to round-off): a coplanar neighbour
            if abs(FN[f, 0] * qx + FN[f, 1] * qy + FN[f, 2] * qz - FN[f, 3]) > 1e-14 * (1.0 + depth):
                continue
            ja = F[f, 0]
            jb = F[f, 1]
            jc = F[f, 2]
            ma, mb, mc = _bary(V, ja, jb, jc, qx, qy, qz)
            m = min(ma, min(mb, mc))
            if m > worst:
                worst = m
                ia, ib, ic = ja, jb, jc
                la, lb, lc = ma, mb, mc
    if worst < 0.0:
        # round-off on a sliver: the point of the triangle nearest to q
        la, lb, lc = _tri(V[ia, 0] - qx, V[ia, 1] - qy, V[ia, 2] - qz,
                          V[ib, 0] - qx, V[ib, 1] - qy, V[ib, 2] - qz,
                          V[ic, 0] - qx, V[ic, 1] - qy, V[ic, 2] - qz)
    for c in range(6):
        out[c] = la * V[ia, 3 + c] + lb * V[ib, 3 + c] + lc * V[ic, 3 + c]
    # the pair must differ by q; on a sliver face the weights (even inside [0, 1]) may miss it
    rx = (out[0] - out[3]) - qx
    ry = (out[1] - out[4]) - qy
    rz = (out[2] - out[5]) - qz
    if out[7] == 10.0 and rx * rx + ry * ry + rz * rz > (1e-11 * (1.0 + depth)) ** 2:
        out[7] = 16.0  # converged, but the pair is only near q: the caller re-derives it
    if depth < 0.0:
        depth = 0.0
    # n is the outward normal of A - B there: A's support direction, pointing from A towards B
    return depth, nx, ny, nz


@njit(cache=True, error_model='numpy', fastmath=False)
def _polish(row_a, verts_a, fa, row_b, verts_b, fb, S, lam, out, depth, nx, ny, nz, iterations):
    """Refine a penetration depth on curved kinds, where EPA's inscribed polytope converges slowly.

    B is moved along the current normal n by T = h_{A-B}(n) + eps (just apart); GJK gives the exact
    nearest pair there and its direction u.  The fixed point u = n is the optimality condition of
    the depth (the boundary point depth * n of A - B has normal n); the iteration contracts by about
    T / (T + the distance from the origin to the centre of curvature).  Returns the upper bound
    h_{A-B}(n) least over the iterations (EPA's face distance is a lower bound; every h is an upper
    bound, so the least is the best answer: the iteration can leave EPA's basin for another
    stationary point of h with a larger value, as a cylinder against a hull did) with that
    iteration's pair (pA - pB = T n - d u, = depth * n at the fixed point); EPA's result if GJK
    fails.  With
    iterations = 1 only the pair is taken (B moved by depth + eps along EPA's converged normal) and
    EPA's depth kept."""
    fs = np.empty(12)
    for c in range(12):
        fs[c] = fb[c]
    w6 = np.empty(8)
    scale = row_a[17] + row_b[17]
    eps = 1e-4 * (scale if scale > 0.0 else 1.0)
    done = False
    h = depth
    best = np.inf  # the least upper bound so far, its normal and pair
    bx = nx
    by = ny
    bz = nz
    bp = np.empty(6)
    for _ in range(iterations):
        if iterations == 1:
            h = depth
        else:
            _support_pair(row_a, verts_a, fa, row_b, verts_b, fb, nx, ny, nz, S, 0)
            h = nx * S[0, 0] + ny * S[0, 1] + nz * S[0, 2]
        t = h + eps
        fs[9] = fb[9] + t * nx
        fs[10] = fb[10] + t * ny
        fs[11] = fb[11] + t * nz
        status, m, d = _gjk(row_a, verts_a, fa, row_b, verts_b, fs, S, lam, w6)
        if status != 0:
            break  # (cannot happen: apart by eps along n) keep the best so far, or EPA's answer
        ux = (w6[3] - w6[0]) / d
        uy = (w6[4] - w6[1]) / d
        uz = (w6[5] - w6[2]) / d
        if h < best:
            best = h
            bx = nx
            by = ny
            bz = nz
            for c in range(3):
                bp[c] = w6[c]
            bp[3] = w6[3] - t * nx
            bp[4] = w6[4] - t * ny
            bp[5] = w6[5] - t * nz
        dn = (ux - nx) ** 2 + (uy - ny) ** 2 + (uz - nz) ** 2
        if dn < 1e-22 or iterations == 1:
            done = True
            break
        nx = ux
        ny = uy
        nz = uz
    if best == np.inf:
        return depth, nx, ny, nz
    for c in range(6):
        out[c] = bp[c]
    if not done:
        out[7] = 15.0  # polish did not settle: the least upper bound met and its pair
    return best, bx, by, bz


# -- one pair, a union of pairs ------------------------------------------------------------------

@njit(cache=True, error_model='numpy', fastmath=False)
def _pair(row_a, verts_a, fa, row_b, verts_b, fb, S, lam, tmp, witness, cutoff=np.inf):
    """Signed distance of two shapes given their frames; witness[0], witness[1] on A and B."""
    ma = _margin(row_a)
    mb = _margin(row_b)
    status, n, dist = _gjk(row_a, verts_a, fa, row_b, verts_b, fb, S, lam, tmp, cutoff + ma + mb)
    if status == 2:
        return dist - ma - mb  # a lower bound >= cutoff; witness left as it was
    if status == 0:
        ux = (tmp[3] - tmp[0]) / dist
        uy = (tmp[4] - tmp[1]) / dist
        uz = (tmp[5] - tmp[2]) / dist
        witness[0, 0] = tmp[0] + ma * ux
        witness[0, 1] = tmp[1] + ma * uy
        witness[0, 2] = tmp[2] + ma * uz
        witness[1, 0] = tmp[3] - mb * ux
        witness[1, 1] = tmp[4] - mb * uy
        witness[1, 2] = tmp[5] - mb * uz
        return dist - ma - mb
    ka = int(row_a[0])
    kb = int(row_b[0])
    flat_a = ka == SPHERE or ka == CAPSULE
    flat_b = kb == SPHERE or kb == CAPSULE
    if flat_a and flat_b:
        # point/segment cores that meet: their difference is flat, any normal to both cores is a
        # direction of least translation and the depth is the sum of the radii
        if ka == CAPSULE and kb == CAPSULE:
            cx = fa[5] * fb[8] - fa[8] * fb[5]
            cy = fa[8] * fb[2] - fa[2] * fb[8]
            cz = fa[2] * fb[5] - fa[5] * fb[2]
            lc = math.sqrt(cx * cx + cy * cy + cz * cz)
            if lc > 1e-12:
                nx, ny, nz = cx / lc, cy / lc, cz / lc
            else:
                nx, ny, nz = _perpendicular(fa[2], fa[5], fa[8])
        elif ka == CAPSULE:
            nx, ny, nz = _perpendicular(fa[2], fa[5], fa[8])
        elif kb == CAPSULE:
            nx, ny, nz = _perpendicular(fb[2], fb[5], fb[8])
        else:
            nx, ny, nz = 0.0, 0.0, 1.0
        depth = 0.0
    else:
        cand = np.empty((EPA_POLISH_STARTS, 4))
        depth, nx, ny, nz = _epa(row_a, verts_a, fa, row_b, verts_b, fb, S, n, tmp, cand)
        if tmp[7] == 16.0:
            # EPA converged but its pair is off (a sliver face): the pair from B moved just apart
            depth, nx, ny, nz = _polish(row_a, verts_a, fa, row_b, verts_b, fb, S, lam, tmp, depth, nx, ny, nz, 1)
        elif tmp[7] != 10.0:
            # EPA stopped short (its polytope cap, on a curved surface): polish from its nearest
            # face, and from the next nearest ones (each result is an upper bound on the depth, so
            # the least is kept): the fixed point of one start can be a stationary point of h
            # other than the depth (a cylinder against a hull: 0.7565 m from the nearest face,
            # 0.6443 m the depth, tests/engine/test_geometry.py)
            depth, nx, ny, nz = _polish(row_a, verts_a, fa, row_b, verts_b, fb, S, lam, tmp, depth, nx, ny, nz, 60)
            alt = np.empty(8)
            for r in range(1, cand.shape[0]):
                if not cand[r, 3] < np.inf:
                    break
                alt[7] = tmp[7]
                # depth inf: a start whose GJK fails returns inf, never taken
                d2, mx, my, mz = _polish(row_a, verts_a, fa, row_b, verts_b, fb, S, lam, alt, np.inf,
                                         cand[r, 0], cand[r, 1], cand[r, 2], 60)
                if d2 < depth:
                    depth, nx, ny, nz = d2, mx, my, mz
                    for c in range(6):
                        tmp[c] = alt[c]
                    tmp[7] = alt[7]
    witness[0, 0] = tmp[0] + ma * nx
    witness[0, 1] = tmp[1] + ma * ny
    witness[0, 2] = tmp[2] + ma * nz
    witness[1, 0] = tmp[3] - mb * nx
    witness[1, 1] = tmp[4] - mb * ny
    witness[1, 2] = tmp[5] - mb * nz
    return -(depth + ma + mb)


#: The parity tests' ray direction: no mesh of flat, axis-aligned faces lines up with it.
_RAY = (0.5773502691896258 + 0.0123, 0.5773502691896258 - 0.0311, 0.5773502691896258 + 0.0077)


@njit(cache=True, inline='always')
def _ray_crosses(ax, ay, az, e1x, e1y, e1z, e2x, e2y, e2z, px, py, pz):
    """Does the ray from p along ``_RAY`` cross the triangle (a, a + e1, a + e2): Moller-Trumbore,
    shared by both parity tests (the mesh's faces and a MESH row's packed triangles)."""
    dx, dy, dz = _RAY
    hx = dy * e2z - dz * e2y
    hy = dz * e2x - dx * e2z
    hz = dx * e2y - dy * e2x
    det = e1x * hx + e1y * hy + e1z * hz
    if det == 0.0:
        return False
    inv = 1.0 / det
    sx = px - ax
    sy = py - ay
    sz = pz - az
    u = (sx * hx + sy * hy + sz * hz) * inv
    if u < 0.0 or u > 1.0:
        return False
    qx = sy * e1z - sz * e1y
    qy = sz * e1x - sx * e1z
    qz = sx * e1y - sy * e1x
    w = (dx * qx + dy * qy + dz * qz) * inv
    if w < 0.0 or u + w > 1.0:
        return False
    return (e2x * qx + e2y * qy + e2z * qz) * inv > 0.0


@njit(cache=True, error_model='numpy', fastmath=False)
def _soup_parity_inside(verts, t0, nt, px, py, pz):
    """``_ray_parity_inside`` over a MESH row's triangle soup (rows t0 .. t0 + 3 nt)."""
    count = 0
    for t in range(nt):
        i = t0 + 3 * t
        ax = verts[i, 0]
        ay = verts[i, 1]
        az = verts[i, 2]
        e1x = verts[i + 1, 0] - ax
        e1y = verts[i + 1, 1] - ay
        e1z = verts[i + 1, 2] - az
        e2x = verts[i + 2, 0] - ax
        e2y = verts[i + 2, 1] - ay
        e2z = verts[i + 2, 2] - az
        if _ray_crosses(ax, ay, az, e1x, e1y, e1z, e2x, e2y, e2z, px, py, pz):
            count += 1
    return count % 2 == 1


@njit(cache=True, inline='always')
def _height_b(row_b, verts_b, fb, fm, nx, ny, nz, ma):
    """B's support height along the unit mesh-frame direction n, measured from the mesh origin
    (B's farthest point along n, its margin included): the separating-plane bounds' other half."""
    wx = fm[0] * nx + fm[1] * ny + fm[2] * nz
    wy = fm[3] * nx + fm[4] * ny + fm[5] * nz
    wz = fm[6] * nx + fm[7] * ny + fm[8] * nz
    sx, sy, sz = _support_world(row_b, verts_b, fb, wx, wy, wz)
    return wx * (sx - fm[9]) + wy * (sy - fm[10]) + wz * (sz - fm[11]) + ma


@njit(cache=True, error_model='numpy', fastmath=False)
def _mesh_tri(t, t0, nt, verts_m, fm, row_b, verts_b, fb, S, lam, tmp, witness, trow, best, cx, cy, cz, rb, ma,
              planes, tie):
    """Triangle t of a MESH row's soup against B (B's origin (cx, cy, cz) in the mesh frame, bound
    radius rb, margin ma): (0, best) when a bound or GJK's cutoff proves it no closer than ``best``
    (the plane bounds, with ``planes``, and GJK's cutoff less ``tie``), (1, d) a new best d with its witness
    written, (2, d) B meets the triangle, d <= 0 that triangle's depth (indicative), witness
    written.  The per-triangle step shared by the brute-force scan and the BVH traversal."""
    cen = t0 + 3 * nt
    rad = t0 + 4 * nt
    # the sphere bound (cheaper than a workspace of nt bounds)
    nx = verts_m[cen + t, 0] - cx
    ny = verts_m[cen + t, 1] - cy
    nz = verts_m[cen + t, 2] - cz
    ln = math.sqrt(nx * nx + ny * ny + nz * nz)
    if ln - verts_m[rad + t, 0] - rb >= best:
        return 0, best
    if planes and ln > 0.0:
        # the plane normal to n (B's origin -> the triangle's centre) through B's farthest
        # point along n: the triangle is beyond it by min_i n.v_i
        nx /= ln
        ny /= ln
        nz /= ln
        lo = np.inf
        for i in range(3):
            j = t0 + 3 * t + i
            q = nx * verts_m[j, 0] + ny * verts_m[j, 1] + nz * verts_m[j, 2]
            if q < lo:
                lo = q
        hb = _height_b(row_b, verts_b, fb, fm, nx, ny, nz, ma)
        if lo - hb >= best - tie:
            return 0, best
        # the same bound along the triangle's own normal (turned toward the triangle from B's
        # origin): tight for a flat face beside B, where many triangles tie at the minimum
        j = t0 + 3 * t
        e1x = verts_m[j + 1, 0] - verts_m[j, 0]
        e1y = verts_m[j + 1, 1] - verts_m[j, 1]
        e1z = verts_m[j + 1, 2] - verts_m[j, 2]
        e2x = verts_m[j + 2, 0] - verts_m[j, 0]
        e2y = verts_m[j + 2, 1] - verts_m[j, 1]
        e2z = verts_m[j + 2, 2] - verts_m[j, 2]
        gx = e1y * e2z - e1z * e2y
        gy = e1z * e2x - e1x * e2z
        gz = e1x * e2y - e1y * e2x
        lg = math.sqrt(gx * gx + gy * gy + gz * gz)
        if lg > 0.0:
            if gx * nx + gy * ny + gz * nz < 0.0:
                lg = -lg
            gx /= lg
            gy /= lg
            gz /= lg
            lo = gx * verts_m[j, 0] + gy * verts_m[j, 1] + gz * verts_m[j, 2]
            hb = _height_b(row_b, verts_b, fb, fm, gx, gy, gz, ma)
            if lo - hb >= best - tie:
                return 0, best
    trow[13] = t0 + 3 * t
    status, n, dcore = _gjk(trow, verts_m, fm, row_b, verts_b, fb, S, lam, tmp, best + ma - tie)
    if status == 2:
        return 0, best  # proved no closer than the best so far
    if status == 1 or dcore - ma <= 0.0:
        # B meets this triangle: the sign is settled; the triangle's own depth for a magnitude
        d = _pair(trow, verts_m, fm, row_b, verts_b, fb, S, lam, tmp, witness)
        return 2, min(d, 0.0)
    d = dcore - ma
    if d >= best:
        return 0, best
    ux = (tmp[3] - tmp[0]) / dcore
    uy = (tmp[4] - tmp[1]) / dcore
    uz = (tmp[5] - tmp[2]) / dcore
    witness[0, 0] = tmp[0]
    witness[0, 1] = tmp[1]
    witness[0, 2] = tmp[2]
    witness[1, 0] = tmp[3] - ma * ux
    witness[1, 1] = tmp[4] - ma * uy
    witness[1, 2] = tmp[5] - ma * uz
    return 1, d


@njit(cache=True, inline='always')
def _trow_init(trow):
    """``trow`` as a 3-vertex HULL row in the mesh frame (dims a set per triangle)."""
    for c in range(ROW_COLS):
        trow[c] = 0.0
    trow[0] = HULL
    trow[14] = 3.0


@njit(cache=True, error_model='numpy', fastmath=False)
def _mesh_inside(row_m, verts_m, cx, cy, cz, stk):
    """Is B's origin (cx, cy, cz, mesh frame) inside the closed mesh of a MESH row: its bounding
    box, then ray parity over the triangles (through the BVH when the row has one)."""
    t0 = int(row_m[15])
    nt = int(row_m[16])
    bx = t0 + 5 * nt
    if not (verts_m[bx, 0] <= cx <= verts_m[bx + 1, 0] and verts_m[bx, 1] <= cy <= verts_m[bx + 1, 1]
            and verts_m[bx, 2] <= cz <= verts_m[bx + 1, 2]):
        return False
    if row_m[19] > 0.0:
        return _bvh_parity_inside(verts_m, t0, int(row_m[19]), cx, cy, cz, stk)
    return _soup_parity_inside(verts_m, t0, nt, cx, cy, cz)


@njit(cache=True, error_model='numpy', fastmath=False)
def _mesh_pair_brute(row_m, verts_m, fm, row_b, verts_b, fb, S, lam, tmp, witness, trow, cutoff, stk):
    """``_mesh_pair`` by a scan of every triangle (the nearest bounding sphere first, then in
    order): the method before the BVH, for a MESH row without one (column 19 = 0); kept as the
    baseline of bench/clearance_mesh.py and the reference the BVH is pinned to by tests."""
    t0 = int(row_m[15])
    nt = int(row_m[16])
    cen = t0 + 3 * nt
    rad = t0 + 4 * nt
    # B's origin in the mesh frame
    ex = fb[9] - fm[9]
    ey = fb[10] - fm[10]
    ez = fb[11] - fm[11]
    cx = fm[0] * ex + fm[3] * ey + fm[6] * ez
    cy = fm[1] * ex + fm[4] * ey + fm[7] * ez
    cz = fm[2] * ex + fm[5] * ey + fm[8] * ez
    rb = row_b[17]
    first = 0
    lb_first = np.inf
    for t in range(nt):
        lb = math.sqrt((verts_m[cen + t, 0] - cx) ** 2 + (verts_m[cen + t, 1] - cy) ** 2
                       + (verts_m[cen + t, 2] - cz) ** 2) - verts_m[rad + t, 0] - rb
        if lb < lb_first:
            lb_first = lb
            first = t
    _trow_init(trow)
    best = cutoff
    ma = _margin(row_b)
    for k in range(nt + 1):
        t = first if k == 0 else k - 1
        if k > 0 and t == first:
            continue
        code, d = _mesh_tri(t, t0, nt, verts_m, fm, row_b, verts_b, fb, S, lam, tmp, witness, trow, best,
                            cx, cy, cz, rb, ma, k > 0, MESH_TIE_M)
        if code == 2:
            return d
        best = d
    if row_m[18] > 0.5 and _mesh_inside(row_m, verts_m, cx, cy, cz, stk):
        # apart from every triangle: B is wholly inside the closed mesh
        return -abs(best)
    return best


@njit(cache=True, inline='always')
def _tie(best):
    """The BVH's tie with the best distance so far: GJK's own accuracy there (``GJK_TOL_M``-like
    ``MESH_TIE_M``, or ``GJK_REL_TOL`` of the distance), so that near-equal facets are not each
    measured to decide what GJK cannot resolve."""
    if best < np.inf:
        return max(MESH_TIE_M, GJK_REL_TOL * abs(best))
    return MESH_TIE_M


@njit(cache=True, error_model='numpy', fastmath=False)
def _node_bound(verts_m, nb, row_b, verts_b, fb, fm, cx, cy, cz, rb, ma, stop):
    """A lower bound on the distance from B to every triangle under the BVH node whose rows start
    at nb (layout at ``BVH_NODE_ROWS``): its bounding sphere against B's, then separating planes
    through B's farthest point along the direction to the node's centre and along the node box's
    three axes (the thinnest first: a flat patch's normal), each against the box's nearest
    corner.  Returns as soon as one reaches ``stop``."""
    ox = verts_m[nb, 0]
    oy = verts_m[nb, 1]
    oz = verts_m[nb, 2]
    dx = ox - cx
    dy = oy - cy
    dz = oz - cz
    ln = math.sqrt(dx * dx + dy * dy + dz * dz)
    lb = ln - verts_m[nb + 5, 0] - rb
    if lb >= stop:
        return lb
    if ln > 0.0:
        nx = dx / ln
        ny = dy / ln
        nz = dz / ln
        lo = nx * ox + ny * oy + nz * oz
        for i in range(3):
            u = nb + 1 + i
            lo -= verts_m[nb + 4, i] * abs(nx * verts_m[u, 0] + ny * verts_m[u, 1] + nz * verts_m[u, 2])
        q = lo - _height_b(row_b, verts_b, fb, fm, nx, ny, nz, ma)
        if q > lb:
            lb = q
            if lb >= stop:
                return lb
    for i in (2, 0, 1):
        u = nb + 1 + i
        nx = verts_m[u, 0]
        ny = verts_m[u, 1]
        nz = verts_m[u, 2]
        if nx * dx + ny * dy + nz * dz < 0.0:
            nx = -nx
            ny = -ny
            nz = -nz
        lo = nx * ox + ny * oy + nz * oz - verts_m[nb + 4, i]
        q = lo - _height_b(row_b, verts_b, fb, fm, nx, ny, nz, ma)
        if q > lb:
            lb = q
            if lb >= stop:
                return lb
    return lb


@njit(cache=True, error_model='numpy', fastmath=False)
def _mesh_pair_bvh(row_m, verts_m, fm, row_b, verts_b, fb, S, lam, tmp, witness, trow, cutoff, stk):
    """``_mesh_pair`` through the row's bounding-volume hierarchy: depth first, the child with
    the lower bound first, the other kept on the stack ``stk`` (2 BVH_STACK floats: node codes,
    then their bounds) with its bound; a node is skipped when its bound (``_node_bound``) is
    within ``_tie(best)`` of the best so far or above, a triangle as in the scan (``_mesh_tri``)
    with that tie.  The distance is the scan's to GJK's tolerance (the least over the triangles;
    a triangle within GJK's own accuracy of the best is a tie, not measured); on a tie the
    triangle that wins, hence the witness, may differ, and on contact the first triangle met,
    hence the indicative depth, may be another."""
    t0 = int(row_m[15])
    nt = int(row_m[16])
    b0 = int(row_m[19])
    cen = t0 + 3 * nt
    rad = t0 + 4 * nt
    ex = fb[9] - fm[9]
    ey = fb[10] - fm[10]
    ez = fb[11] - fm[11]
    cx = fm[0] * ex + fm[3] * ey + fm[6] * ez
    cy = fm[1] * ex + fm[4] * ey + fm[7] * ez
    cz = fm[2] * ex + fm[5] * ey + fm[8] * ez
    rb = row_b[17]
    ma = _margin(row_b)
    _trow_init(trow)
    best = cutoff
    sp = 0
    cur = 0  # node codes: k >= 0 internal node k, -(t + 1) triangle t
    stop = best - _tie(best)
    live = _node_bound(verts_m, b0, row_b, verts_b, fb, fm, cx, cy, cz, rb, ma, stop) < stop
    while True:
        while live:
            if cur < 0:
                code, d = _mesh_tri(-cur - 1, t0, nt, verts_m, fm, row_b, verts_b, fb, S, lam, tmp, witness, trow,
                                    best, cx, cy, cz, rb, ma, True, _tie(best))
                if code == 2:
                    return d
                best = d
                break
            nb = b0 + BVH_NODE_ROWS * cur
            c0 = int(verts_m[nb + 5, 1])
            c1 = int(verts_m[nb + 5, 2])
            stop = best - _tie(best)
            if c0 < 0:
                t = -c0 - 1
                l0 = math.sqrt((verts_m[cen + t, 0] - cx) ** 2 + (verts_m[cen + t, 1] - cy) ** 2
                               + (verts_m[cen + t, 2] - cz) ** 2) - verts_m[rad + t, 0] - rb
                a0 = l0 < best
            else:
                l0 = _node_bound(verts_m, b0 + BVH_NODE_ROWS * c0, row_b, verts_b, fb, fm, cx, cy, cz, rb, ma, stop)
                a0 = l0 < stop
            if c1 < 0:
                t = -c1 - 1
                l1 = math.sqrt((verts_m[cen + t, 0] - cx) ** 2 + (verts_m[cen + t, 1] - cy) ** 2
                               + (verts_m[cen + t, 2] - cz) ** 2) - verts_m[rad + t, 0] - rb
                a1 = l1 < best
            else:
                l1 = _node_bound(verts_m, b0 + BVH_NODE_ROWS * c1, row_b, verts_b, fb, fm, cx, cy, cz, rb, ma, stop)
                a1 = l1 < stop
            if a0 and a1:
                if l1 < l0:
                    c0, c1 = c1, c0
                    l0, l1 = l1, l0
                stk[sp] = c1
                stk[BVH_STACK + sp] = l1
                sp += 1
                cur = c0
            elif a0:
                cur = c0
            elif a1:
                cur = c1
            else:
                live = False
        live = False
        while sp > 0:
            sp -= 1
            code = int(stk[sp])
            if stk[BVH_STACK + sp] < (best if code < 0 else best - _tie(best)):
                cur = code
                live = True
                break
        if not live:
            break
    if row_m[18] > 0.5 and _mesh_inside(row_m, verts_m, cx, cy, cz, stk):
        # apart from every triangle: B is wholly inside the closed mesh
        return -abs(best)
    return best


@njit(cache=True, error_model='numpy', fastmath=False)
def _ray_hits_node(verts_m, nb, px, py, pz):
    """Does the ray from p along ``_RAY`` meet the node's box (slab test in the box's axes, the
    box grown by a relative 1e-9 so that round-off never loses a crossing)."""
    dx, dy, dz = _RAY
    sx = px - verts_m[nb, 0]
    sy = py - verts_m[nb, 1]
    sz = pz - verts_m[nb, 2]
    grow = 1e-9 * verts_m[nb + 5, 0] + 1e-12
    tmin = 0.0
    tmax = np.inf
    for i in range(3):
        u = nb + 1 + i
        o = sx * verts_m[u, 0] + sy * verts_m[u, 1] + sz * verts_m[u, 2]
        d = dx * verts_m[u, 0] + dy * verts_m[u, 1] + dz * verts_m[u, 2]
        e = verts_m[nb + 4, i] + grow
        if d == 0.0:
            if abs(o) > e:
                return False
            continue
        ta = (-e - o) / d
        tb = (e - o) / d
        if ta > tb:
            ta, tb = tb, ta
        if ta > tmin:
            tmin = ta
        if tb < tmax:
            tmax = tb
        if tmin > tmax:
            return False
    return True


@njit(cache=True, error_model='numpy', fastmath=False)
def _bvh_parity_inside(verts, t0, b0, px, py, pz, stk):
    """``_soup_parity_inside`` through the BVH: only the triangles under boxes the ray meets are
    tested, so the count of crossings is the scan's."""
    count = 0
    stk[0] = 0.0
    sp = 1
    while sp > 0:
        sp -= 1
        code = int(stk[sp])
        if code < 0:
            i = t0 + 3 * (-code - 1)
            ax = verts[i, 0]
            ay = verts[i, 1]
            az = verts[i, 2]
            if _ray_crosses(ax, ay, az, verts[i + 1, 0] - ax, verts[i + 1, 1] - ay, verts[i + 1, 2] - az,
                            verts[i + 2, 0] - ax, verts[i + 2, 1] - ay, verts[i + 2, 2] - az, px, py, pz):
                count += 1
            continue
        nb = b0 + BVH_NODE_ROWS * code
        if _ray_hits_node(verts, nb, px, py, pz):
            stk[sp] = verts[nb + 5, 1]
            stk[sp + 1] = verts[nb + 5, 2]
            sp += 2
    return count % 2 == 1


@njit(cache=True, error_model='numpy', fastmath=False)
def _mesh_pair(row_m, verts_m, fm, row_b, verts_b, fb, S, lam, tmp, witness, trow, cutoff, stk):
    """Signed distance of a MESH row (frame fm) and one shape of B (frame fb; a MESH row of B acts
    as its hull here): ``mesh_distance``'s per-triangle method on the packed triangle block, with
    the union's best so far as ``cutoff`` (a result >= cutoff means: this pair cannot win, the
    witness left as it was).  witness[0] on the mesh, witness[1] on B.  ``trow`` (ROW_COLS) is
    scratch: each triangle is measured as a 3-vertex HULL over its rows of the soup, no copy;
    ``stk`` (2 BVH_STACK) the traversal's stack.  Through the row's BVH when it has one
    (``_mesh_pair_bvh``), else by the scan (``_mesh_pair_brute``).

    Sign as ``mesh_distance``: positive exact (GJK's tolerance); B meeting a triangle gives minus
    that triangle's depth (sign exact, magnitude indicative); B wholly inside a closed mesh gives
    minus the least triangle distance found (a lower bound on the depth, or the cutoff's)."""
    if row_m[19] > 0.0:
        return _mesh_pair_bvh(row_m, verts_m, fm, row_b, verts_b, fb, S, lam, tmp, witness, trow, cutoff, stk)
    return _mesh_pair_brute(row_m, verts_m, fm, row_b, verts_b, fb, S, lam, tmp, witness, trow, cutoff, stk)


def workspace_size(n_a: int, n_b: int) -> int:
    """Length of the float64 workspace ``envelope_distance_ws`` needs for n_a and n_b shapes."""
    return 12 * (n_a + n_b) + 2 * n_a * n_b + 36 + 4 + 8 + 6 + 6 + ROW_COLS + 2 * BVH_STACK


@njit(cache=True, error_model='numpy', fastmath=False)
def envelope_distance_ws(rows_a, verts_a, r_a, p_a, rows_b, verts_b, r_b, p_b, witness, ws):
    """``envelope_distance`` with a caller-owned workspace (length ``workspace_size``): no allocation."""
    na = rows_a.shape[0]
    nb = rows_b.shape[0]
    if na == 0 or nb == 0:
        return np.inf, -1, -1
    nfr = 12 * (na + nb)
    fr = ws[0:nfr].reshape((na + nb, 12))
    npair = na * nb
    lb = ws[nfr:nfr + npair]
    order = ws[nfr + npair:nfr + 2 * npair]
    o = nfr + 2 * npair
    S = ws[o:o + 36].reshape((4, 9))
    lam = ws[o + 36:o + 40]
    tmp = ws[o + 40:o + 48]
    wk = ws[o + 48:o + 54].reshape((2, 3))
    wk2 = ws[o + 54:o + 60].reshape((2, 3))
    trow = ws[o + 60:o + 60 + ROW_COLS]
    stk = ws[o + 60 + ROW_COLS:o + 60 + ROW_COLS + 2 * BVH_STACK]
    for i in range(na):
        _shape_frame(rows_a[i], r_a, p_a, fr[i])
    for j in range(nb):
        _shape_frame(rows_b[j], r_b, p_b, fr[na + j])
    # bounding-sphere lower bounds, pairs sorted by them (insertion sort: a few tens of pairs)
    for i in range(na):
        for j in range(nb):
            q = i * nb + j
            ex = fr[i, 9] - fr[na + j, 9]
            ey = fr[i, 10] - fr[na + j, 10]
            ez = fr[i, 11] - fr[na + j, 11]
            lb[q] = math.sqrt(ex * ex + ey * ey + ez * ez) - rows_a[i, 17] - rows_b[j, 17]
            order[q] = q
            k = q
            while k > 0 and lb[int(order[k - 1])] > lb[q]:
                order[k] = order[k - 1]
                k -= 1
            order[k] = q
    best = np.inf
    bi = -1
    bj = -1
    for t in range(npair):
        q = int(order[t])
        if lb[q] >= best:
            break  # every later pair is at least this far apart
        i = q // nb
        j = q - i * nb
        ka = int(rows_a[i, 0])
        kb = int(rows_b[j, 0])
        if ka == MESH:
            d = _mesh_pair(rows_a[i], verts_a, fr[i], rows_b[j], verts_b, fr[na + j], S, lam, tmp, wk, trow, best, stk)
            if kb == MESH and d < best:
                # two exact meshes: each measured against the other's hull gives a lower bound on
                # their distance (a hull holds its mesh); the larger of the two is kept
                d2 = _mesh_pair(rows_b[j], verts_b, fr[na + j], rows_a[i], verts_a, fr[i], S, lam, tmp, wk2, trow,
                                best, stk)
                if d2 > d:
                    d = d2
                    for c in range(3):
                        wk[0, c] = wk2[1, c]
                        wk[1, c] = wk2[0, c]
        elif kb == MESH:
            d = _mesh_pair(rows_b[j], verts_b, fr[na + j], rows_a[i], verts_a, fr[i], S, lam, tmp, wk2, trow, best, stk)
            for c in range(3):
                wk[0, c] = wk2[1, c]
                wk[1, c] = wk2[0, c]
        else:
            d = _pair(rows_a[i], verts_a, fr[i], rows_b[j], verts_b, fr[na + j], S, lam, tmp, wk, best)
        if d < best:
            best = d
            bi = i
            bj = j
            for c in range(3):
                witness[0, c] = wk[0, c]
                witness[1, c] = wk[1, c]
    return best, bi, bj


@njit(cache=True, error_model='numpy', fastmath=False)
def envelope_distance(rows_a, verts_a, r_a, p_a, rows_b, verts_b, r_b, p_b, witness):
    """Signed minimum distance between the union of shapes A and the union of shapes B.

    r_x (3,3): body frame -> common frame rotation of body x; p_x (3,): its CG in the common
    frame; verts_x (N, 3): the hull vertices of body x's HULL rows ((0, 3) if none).  Returns
    (distance_m, index_of_shape_in_a, index_of_shape_in_b); writes the witness points (common
    frame) into witness[0, :] (on A) and witness[1, :] (on B).  Negative = penetration depth.
    Shapes of one body are never tested against each other; pairs whose bounding spheres are
    farther apart than the best distance so far are skipped.  (-1, -1) and +inf when a body has
    no shape.
    """
    na = rows_a.shape[0]
    nb = rows_b.shape[0]
    ws = np.empty(12 * (na + nb) + 2 * na * nb + 60 + ROW_COLS + 2 * BVH_STACK)  # workspace_size
    return envelope_distance_ws(rows_a, verts_a, r_a, p_a, rows_b, verts_b, r_b, p_b, witness, ws)


@njit(cache=True, error_model='numpy', fastmath=False)
def shape_distance_info(row_a, verts_a, r_a, p_a, row_b, verts_b, r_b, p_b, witness, info):
    """``shape_distance``, also writing how it ended into info (8,): info[6] GJK iterations or EPA
    vertices, info[7] the exit (GJK: 0 converged, 1 repeated support point, 2 no progress,
    3 iteration cap, 4 cores touch; EPA: 10 converged, 11 buffers full, 12 flat difference)."""
    ws = np.empty(24 + 40)
    fa = ws[0:12]
    fb = ws[12:24]
    S = ws[24:60].reshape((4, 9))
    lam = ws[60:64]
    _shape_frame(row_a, r_a, p_a, fa)
    _shape_frame(row_b, r_b, p_b, fb)
    return _pair(row_a, verts_a, fa, row_b, verts_b, fb, S, lam, info, witness)


@njit(cache=True, error_model='numpy', fastmath=False)
def shape_distance(row_a, verts_a, r_a, p_a, row_b, verts_b, r_b, p_b, witness):
    """Signed distance between one shape of A and one of B (arguments as ``envelope_distance``)."""
    info = np.empty(8)
    return shape_distance_info(row_a, verts_a, r_a, p_a, row_b, verts_b, r_b, p_b, witness, info)


# -- meshes --------------------------------------------------------------------------------------
#: Size limits of a mesh envelope (the schema's 422s): triangles and vertices.
MESH_MAX_TRIANGLES = 20_000
MESH_MAX_VERTICES = 60_000
#: A face whose area is below this fraction of the squared bounding-box diagonal is degenerate.
MESH_DEGENERATE_AREA = 1e-12
_MAX_LISTED = 5  # problems listed per kind; the rest counted


def mesh_topology(faces: np.ndarray) -> dict:
    """Edge counts of a triangle list: boundary edges (one face), non-manifold edges (three or
    more), edges two faces run the same way (inconsistent orientation), and ``closed`` (a
    consistently oriented 2-manifold without boundary: every edge in exactly two faces, once
    each way)."""
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    undirected = np.sort(directed, axis=1)
    _, inverse, counts = np.unique(undirected, axis=0, return_inverse=True, return_counts=True)
    boundary = int((counts == 1).sum())
    nonmanifold = int((counts > 2).sum())
    # same-direction duplicates: a directed edge that occurs twice
    _, dcounts = np.unique(directed, axis=0, return_counts=True)
    inconsistent = int((dcounts > 1).sum())
    return {"boundary_edges": boundary, "nonmanifold_edges": nonmanifold, "inconsistent_edges": inconsistent,
            "closed": boundary == 0 and nonmanifold == 0 and inconsistent == 0}


def mesh_checks(vertices, faces, *, max_triangles: int = MESH_MAX_TRIANGLES,
                max_vertices: int = MESH_MAX_VERTICES, require_closed: bool = False) -> list[str]:
    """Problems with a triangle mesh (empty list: fine), each naming ``vertices`` or ``faces``
    (with an index) so that the schema's 422 can point at the field.

    Checked: array shapes, finite coordinates, integer indices in range, size limits, degenerate
    faces (a repeated index or an area below MESH_DEGENERATE_AREA of the squared bounding-box
    diagonal), a mesh with no volume (its vertices coplanar), and with ``require_closed`` the
    topology of ``mesh_topology`` (open: boundary edges; non-manifold edges; inconsistent
    orientation).  Without it an open mesh is accepted: its convex hull and its exact distance
    (to its triangles) are still defined, only inside/outside is not.
    """
    out: list[str] = []
    v = np.asarray(vertices, dtype=np.float64)
    f_raw = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] < 4:
        return [f"vertices: expected an (n, 3) array with n >= 4, got shape {v.shape}"]
    if f_raw.ndim != 2 or f_raw.shape[1] != 3 or f_raw.shape[0] < 4:
        return [f"faces: expected an (m, 3) array of vertex indices with m >= 4, got shape {f_raw.shape}"]
    if v.shape[0] > max_vertices:
        out.append(f"vertices: {v.shape[0]} vertices, more than the limit of {max_vertices}")
    if f_raw.shape[0] > max_triangles:
        out.append(f"faces: {f_raw.shape[0]} triangles, more than the limit of {max_triangles}")
    bad = np.flatnonzero(~np.isfinite(v).all(axis=1))
    if bad.size:
        out.append(f"vertices[{int(bad[0])}]: non-finite coordinate ({bad.size} such vertices)")
    if not np.issubdtype(f_raw.dtype, np.integer):
        if not (np.isfinite(f_raw).all() and np.all(f_raw == np.round(f_raw))):
            return out + ["faces: indices must be integers"]
    f = f_raw.astype(np.int64)
    rng_bad = np.flatnonzero(((f < 0) | (f >= v.shape[0])).any(axis=1))
    for i in rng_bad[:_MAX_LISTED]:
        out.append(f"faces[{int(i)}]: vertex index out of range 0..{v.shape[0] - 1}: {f[i].tolist()}")
    if rng_bad.size > _MAX_LISTED:
        out.append(f"faces: {rng_bad.size - _MAX_LISTED} more faces with an index out of range")
    if out:
        return out
    repeated = np.flatnonzero((f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2]))
    diag2 = float(((v.max(axis=0) - v.min(axis=0)) ** 2).sum())
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    tiny = np.flatnonzero(area <= MESH_DEGENERATE_AREA * diag2)
    degenerate = np.union1d(repeated, tiny)
    for i in degenerate[:_MAX_LISTED]:
        why = "a repeated vertex index" if i in repeated else f"zero area ({area[i]:.3g} m^2)"
        out.append(f"faces[{int(i)}]: degenerate triangle, {why}")
    if degenerate.size > _MAX_LISTED:
        out.append(f"faces: {degenerate.size - _MAX_LISTED} more degenerate triangles")
    centred = v - v.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if not sv[-1] > 1e-9 * max(sv[0], 1e-300):
        out.append("vertices: all coplanar, the mesh encloses no volume")
    if require_closed:
        top = mesh_topology(f)
        if top["boundary_edges"]:
            out.append(f"faces: the mesh is open ({top['boundary_edges']} edges belong to one triangle only)")
        if top["nonmanifold_edges"]:
            out.append(f"faces: {top['nonmanifold_edges']} edges are shared by three or more triangles (non-manifold)")
        if top["inconsistent_edges"]:
            out.append(f"faces: {top['inconsistent_edges']} edges are run the same way by two triangles"
                       " (inconsistent orientation)")
    return out


def mesh_hull_vertices(vertices) -> np.ndarray:
    """The vertices of the mesh's convex hull (scipy's Qhull), for a HULL row: the fast path's
    conservative stand-in for a non-convex mesh (never closer than the mesh itself)."""
    from scipy.spatial import ConvexHull
    v = np.asarray(vertices, dtype=np.float64)
    return np.ascontiguousarray(v[ConvexHull(v).vertices])


def prepare_mesh(vertices, faces) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The arrays ``mesh_distance`` takes: float64 vertices, int64 faces and per-triangle bounding
    spheres (centre, radius) as an (m, 4) array; built once per mesh."""
    v = np.ascontiguousarray(np.asarray(vertices, dtype=np.float64))
    f = np.ascontiguousarray(np.asarray(faces, dtype=np.int64))
    tri = v[f]
    centre = tri.mean(axis=1)
    radius = np.sqrt(((tri - centre[:, None, :]) ** 2).sum(axis=2)).max(axis=1)
    return v, f, np.ascontiguousarray(np.c_[centre, radius])


def mesh_block(vertices, faces, origin) -> np.ndarray:
    """A MESH row's triangle block (layout at ``MESH``: 5 nt + 2 rows) for a mesh whose vertices
    are given in the frame its row places, less ``origin`` (the row's origin)."""
    v = np.asarray(vertices, dtype=np.float64) - np.asarray(origin, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    tri = v[f]  # (nt, 3, 3)
    centre = tri.mean(axis=1)
    radius = np.sqrt(((tri - centre[:, None, :]) ** 2).sum(axis=2)).max(axis=1)
    rad_rows = np.zeros((f.shape[0], 3))
    rad_rows[:, 0] = radius
    return np.ascontiguousarray(np.concatenate([tri.reshape(-1, 3), centre, rad_rows,
                                                v.min(axis=0)[None], v.max(axis=0)[None]]))


@njit(cache=True, error_model='numpy', fastmath=False)
def _bvh_box(tri, perm, a, b, nodes, k, m, C, lo, hi):
    """Node k's box and sphere (layout at ``BVH_NODE_ROWS``) over triangles perm[a:b]: the
    principal axes of their vertices' spread, the extents grown against round-off."""
    m[:] = 0.0
    for i in range(a, b):
        for j in range(3):
            for c in range(3):
                m[c] += tri[perm[i], j, c]
    m /= 3.0 * (b - a)
    C[:, :] = 0.0
    scale = 0.0
    for i in range(a, b):
        for j in range(3):
            for r in range(3):
                scale = max(scale, abs(tri[perm[i], j, r]))
                for c in range(3):
                    C[r, c] += (tri[perm[i], j, r] - m[r]) * (tri[perm[i], j, c] - m[c])
    _, U = np.linalg.eigh(C)  # ascending: the last column is the largest spread
    for c in range(3):
        nodes[k, 1, c] = U[c, 2]
        nodes[k, 2, c] = U[c, 1]
    nodes[k, 3, 0] = U[1, 2] * U[2, 1] - U[2, 2] * U[1, 1]  # right-handed third axis
    nodes[k, 3, 1] = U[2, 2] * U[0, 1] - U[0, 2] * U[2, 1]
    nodes[k, 3, 2] = U[0, 2] * U[1, 1] - U[1, 2] * U[0, 1]
    lo[:] = np.inf
    hi[:] = -np.inf
    for i in range(a, b):
        for j in range(3):
            for ax in range(3):
                q = (tri[perm[i], j, 0] * nodes[k, 1 + ax, 0] + tri[perm[i], j, 1] * nodes[k, 1 + ax, 1]
                     + tri[perm[i], j, 2] * nodes[k, 1 + ax, 2])
                lo[ax] = min(lo[ax], q)
                hi[ax] = max(hi[ax], q)
    grow = 1e-14 * (1.0 + scale)
    for c in range(3):
        nodes[k, 0, c] = 0.0
    for ax in range(3):
        mid = 0.5 * (lo[ax] + hi[ax])
        nodes[k, 4, ax] = 0.5 * (hi[ax] - lo[ax]) + grow
        for c in range(3):
            nodes[k, 0, c] += mid * nodes[k, 1 + ax, c]
    rr = 0.0
    for i in range(a, b):
        for j in range(3):
            q = 0.0
            for c in range(3):
                q += (tri[perm[i], j, c] - nodes[k, 0, c]) ** 2
            rr = max(rr, q)
    nodes[k, 5, 0] = math.sqrt(rr) + grow


@njit(cache=True, error_model='numpy', fastmath=False)
def _sort_range(perm, a, b, key):
    """perm[a:b] reordered by key[a:b] (a stable sort: the same tree for the same mesh)."""
    order = np.argsort(key[a:b], kind='mergesort')
    sub = perm[a:b].copy()
    for i in range(b - a):
        perm[a + i] = sub[order[i]]


@njit(cache=True, error_model='numpy', fastmath=False)
def _bvh_build(tri, patch, patches):
    """The hierarchy of the triangles ``tri`` ((nt, 3, 3), shape frame) as (nt - 1,
    BVH_NODE_ROWS, 3) nodes (layout at ``BVH_NODE_ROWS``) and its depth, top down: each node's
    triangles ordered along its box's first axis and halved at the median, or, with ``patches``,
    at the boundary between two flat patches (``patch``: a plane id per triangle) nearest the
    median unless that leaves less than a quarter to one side.  Whole flat patches under one node
    give it an exact bound along their normal, which is what tells apart the many facets of a
    faceted surface that nearly tie (a ring round a coaxial cylinder)."""
    nt = tri.shape[0]
    nodes = np.zeros((max(nt - 1, 0), BVH_NODE_ROWS, 3))
    perm = np.arange(nt)
    key = np.empty(nt)
    cen = np.empty((nt, 3))
    npatch = 0
    for t in range(nt):
        npatch = max(npatch, patch[t] + 1)
    pcen = np.zeros((npatch, 3))
    pcount = np.zeros(npatch)
    for t in range(nt):
        for c in range(3):
            cen[t, c] = (tri[t, 0, c] + tri[t, 1, c] + tri[t, 2, c]) / 3.0
            pcen[patch[t], c] += cen[t, c]
        pcount[patch[t]] += 1.0
    for p in range(npatch):
        pcen[p] /= pcount[p]
    st = np.empty((nt, 4), dtype=np.int64)
    st[0, 0] = 0
    st[0, 1] = 0
    st[0, 2] = nt
    st[0, 3] = 1
    sp = 1
    nxt = 1
    depth = 0
    C = np.empty((3, 3))
    m = np.empty(3)
    lo = np.empty(3)
    hi = np.empty(3)
    while sp > 0:
        sp -= 1
        k, a, b, dep = st[sp, 0], st[sp, 1], st[sp, 2], st[sp, 3]
        depth = max(depth, dep)
        _bvh_box(tri, perm, a, b, nodes, k, m, C, lo, hi)
        ux, uy, uz = nodes[k, 1, 0], nodes[k, 1, 1], nodes[k, 1, 2]
        for i in range(a, b):
            key[i] = cen[perm[i], 0] * ux + cen[perm[i], 1] * uy + cen[perm[i], 2] * uz
        _sort_range(perm, a, b, key)
        h = a + (b - a) // 2
        if patches:
            # (patch centre, patch, triangle) order: each patch contiguous
            for i in range(a, b):
                key[i] = patch[perm[i]]
            _sort_range(perm, a, b, key)
            for i in range(a, b):
                p = patch[perm[i]]
                key[i] = pcen[p, 0] * ux + pcen[p, 1] * uy + pcen[p, 2] * uz
            _sort_range(perm, a, b, key)
            best = -1
            for i in range(a + 1, b):
                if patch[perm[i]] != patch[perm[i - 1]]:
                    if best < 0 or abs(i - h) < abs(best - h):
                        best = i
            if best >= 0 and min(best - a, b - best) * 4 >= b - a:
                h = best
            elif best >= 0:
                for i in range(a, b):
                    key[i] = cen[perm[i], 0] * ux + cen[perm[i], 1] * uy + cen[perm[i], 2] * uz
                _sort_range(perm, a, b, key)
        for side in range(2):
            ca = a if side == 0 else h
            cb = h if side == 0 else b
            if cb - ca == 1:
                nodes[k, 5, 1 + side] = -(perm[ca] + 1)
            else:
                nodes[k, 5, 1 + side] = nxt
                st[sp, 0] = nxt
                st[sp, 1] = ca
                st[sp, 2] = cb
                st[sp, 3] = dep + 1
                sp += 1
                nxt += 1
    return nodes, depth


def flat_patches(tri: np.ndarray, quantum: float = 1e-11) -> np.ndarray:
    """A plane id per triangle ((nt, 3, 3)): triangles whose unit normal and offset agree to
    ``quantum`` (m) share one (a quantisation: a plane on a bin edge may split in two, which
    costs speed only)."""
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1)[:, None]
    off = (n * tri[:, 0]).sum(axis=1)
    key = np.round(np.c_[n, off] / quantum).astype(np.int64)
    _, inv = np.unique(key, axis=0, return_inverse=True)
    return np.ascontiguousarray(inv.astype(np.int64).ravel())


def mesh_bvh(block: np.ndarray, nt: int) -> np.ndarray:
    """The bounding-volume hierarchy rows (``BVH_NODE_ROWS`` (nt - 1) of them, layout there) of a
    MESH row's triangle block (``mesh_block``, nt triangles), to append after it; built once per
    mesh when the case is packed.  Flat patches are kept whole where that keeps the tree
    balanced; should the tree still be deeper than the traversal's stack it is rebuilt by plain
    median splits (depth at most ceil(log2 nt) + 1)."""
    tri = np.ascontiguousarray(np.asarray(block, dtype=np.float64)[:3 * nt].reshape(nt, 3, 3))
    if nt < 2:
        return np.zeros((0, 3))
    pid = flat_patches(tri)
    nodes, depth = _bvh_build(tri, pid, True)
    if depth + 1 > BVH_STACK:
        nodes, depth = _bvh_build(tri, pid, False)
    return nodes.reshape(-1, 3)


@njit(cache=True, error_model='numpy', fastmath=False)
def _ray_parity_inside(v, f, px, py, pz):
    """Is point p (mesh frame) inside the closed mesh: parity of the crossings of a ray from p
    (Moller-Trumbore), in a direction no mesh of flat, axis-aligned faces lines up with."""
    count = 0
    for t in range(f.shape[0]):
        ax = v[f[t, 0], 0]
        ay = v[f[t, 0], 1]
        az = v[f[t, 0], 2]
        e1x = v[f[t, 1], 0] - ax
        e1y = v[f[t, 1], 1] - ay
        e1z = v[f[t, 1], 2] - az
        e2x = v[f[t, 2], 0] - ax
        e2y = v[f[t, 2], 1] - ay
        e2z = v[f[t, 2], 2] - az
        if _ray_crosses(ax, ay, az, e1x, e1y, e1z, e2x, e2y, e2z, px, py, pz):
            count += 1
    return count % 2 == 1


@njit(cache=True, error_model='numpy', fastmath=False)
def mesh_distance(mesh_v, mesh_f, mesh_spheres, row_mesh, r_a, p_a, row_b, verts_b, r_b, p_b, witness):
    """Exact distance between a triangle mesh of body A and one convex shape of body B.

    mesh_v, mesh_f, mesh_spheres: from ``prepare_mesh`` (vertices in the mesh's shape frame);
    row_mesh: a row whose origin and rotation place the mesh in A's body frame (its kind and
    dimensions are ignored); the rest as ``shape_distance``.  Each triangle is a convex set of its
    own: the distance is the least GJK distance over the triangles, visited only while their
    bounding spheres could beat the best so far (the nearest-bound triangle first).

    Sign: positive = apart (exact, to GJK's tolerance); when B meets a triangle the result is minus
    that triangle's penetration depth (the first met, nearest bound first: the sign is exact, the
    magnitude indicative only, that of one triangle and not of the enclosed solid); when B lies
    wholly inside a closed mesh it is minus B's distance to the surface (a lower bound on the
    depth).  Returns (distance_m, triangle index).
    """
    ws = np.empty(24 + 36 + 4 + 8 + 6 + 9)
    fm = ws[0:12]
    fb = ws[12:24]
    S = ws[24:60].reshape((4, 9))
    lam = ws[60:64]
    tmp = ws[64:72]
    wk = ws[72:78].reshape((2, 3))
    tv = ws[78:87].reshape((3, 3))
    trow = np.zeros(ROW_COLS)
    trow[0] = HULL
    trow[4] = 1.0
    trow[8] = 1.0
    trow[12] = 1.0
    trow[13] = 0.0
    trow[14] = 3.0
    _shape_frame(row_mesh, r_a, p_a, fm)
    _shape_frame(row_b, r_b, p_b, fb)
    # B's origin in the mesh frame
    ex = fb[9] - fm[9]
    ey = fb[10] - fm[10]
    ez = fb[11] - fm[11]
    cx = fm[0] * ex + fm[3] * ey + fm[6] * ez
    cy = fm[1] * ex + fm[4] * ey + fm[7] * ez
    cz = fm[2] * ex + fm[5] * ey + fm[8] * ez
    rb = row_b[17]
    nt = mesh_f.shape[0]
    sphere_lb = np.empty(nt)
    first = 0
    for t in range(nt):
        sphere_lb[t] = math.sqrt((mesh_spheres[t, 0] - cx) ** 2 + (mesh_spheres[t, 1] - cy) ** 2
                                 + (mesh_spheres[t, 2] - cz) ** 2) - mesh_spheres[t, 3] - rb
        if sphere_lb[t] < sphere_lb[first]:
            first = t
    best = np.inf
    best_t = -1
    ma = _margin(row_b)
    for k in range(nt + 1):
        t = first if k == 0 else k - 1
        if k > 0 and t == first:
            continue
        if sphere_lb[t] >= best:
            continue
        if k > 0:
            # a tighter bound: the plane normal to n (from B's origin to the triangle's centre)
            # through B's farthest point along n; the triangle is beyond it by min_i n.v_i
            nx = mesh_spheres[t, 0] - cx
            ny = mesh_spheres[t, 1] - cy
            nz = mesh_spheres[t, 2] - cz
            ln = math.sqrt(nx * nx + ny * ny + nz * nz)
            if ln > 0.0:
                nx /= ln
                ny /= ln
                nz /= ln
                lo = np.inf
                for i in range(3):
                    q = (nx * mesh_v[mesh_f[t, i], 0] + ny * mesh_v[mesh_f[t, i], 1]
                         + nz * mesh_v[mesh_f[t, i], 2])
                    if q < lo:
                        lo = q
                # n in the common frame, B's support there, brought back to the mesh frame
                wx = fm[0] * nx + fm[1] * ny + fm[2] * nz
                wy = fm[3] * nx + fm[4] * ny + fm[5] * nz
                wz = fm[6] * nx + fm[7] * ny + fm[8] * nz
                sx, sy, sz = _support_world(row_b, verts_b, fb, wx, wy, wz)
                hb = wx * (sx - fm[9]) + wy * (sy - fm[10]) + wz * (sz - fm[11]) + ma
                if lo - hb >= best:
                    continue
        for i in range(3):
            for c in range(3):
                tv[i, c] = mesh_v[mesh_f[t, i], c]
        status, n, dcore = _gjk(trow, tv, fm, row_b, verts_b, fb, S, lam, tmp)
        if status == 1 or dcore - ma <= 0.0:
            # B meets this triangle: the sign is settled; the triangle's own depth for a magnitude
            d = _pair(trow, tv, fm, row_b, verts_b, fb, S, lam, tmp, witness)
            return min(d, 0.0), t
        d = _pair(trow, tv, fm, row_b, verts_b, fb, S, lam, tmp, wk)
        if d < best:
            best = d
            best_t = t
            for c in range(3):
                witness[0, c] = wk[0, c]
                witness[1, c] = wk[1, c]
    # apart from every triangle: inside the solid (closed mesh) or outside
    lo_x = np.inf
    hi_x = -np.inf
    inside_box = True
    for c in range(3):
        lo_x = np.inf
        hi_x = -np.inf
        for i in range(mesh_v.shape[0]):
            if mesh_v[i, c] < lo_x:
                lo_x = mesh_v[i, c]
            if mesh_v[i, c] > hi_x:
                hi_x = mesh_v[i, c]
        q = cx if c == 0 else (cy if c == 1 else cz)
        if q < lo_x or q > hi_x:
            inside_box = False
    if inside_box and _ray_parity_inside(mesh_v, mesh_f, cx, cy, cz):
        return -best, best_t
    return best, best_t
