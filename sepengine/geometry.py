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
    17       bounding-sphere radius about the origin (culling), filled by ``finish_rows``
    18..19   reserved (0)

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
KIND_NAMES = ("sphere", "capsule", "cylinder", "frustum", "box", "hull")
ROW_COLS = 20
COL_KIND = 0
COL_ORIGIN = 1
COL_ROT = 4
COL_DIMS = 13
COL_BOUND = 17

# -- tolerances -------------------------------------------------------------------------------
#: GJK stops when its upper and lower bounds on the core distance are this close (m).
GJK_TOL_M = 1e-12
#: Iteration cap of GJK (curved kinds need ~20-40 to reach GJK_TOL_M; polytopes a few).
GJK_MAX_ITER = 200
#: Below this core distance (m) the cores are taken as touching and EPA decides the depth.
GJK_ZERO_M = 1e-14
#: EPA stops when the new support point is this close to the nearest face (m).
EPA_TOL_M = 1e-12
#: EPA's polytope size cap (vertices); its face buffer is EPA_FACE_FACTOR times that.
EPA_MAX_VERTS = 160
EPA_FACE_FACTOR = 8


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
    if kind == HULL:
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
        if kind != row[COL_KIND] or kind not in range(6):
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
        elif kind == HULL:
            i0, n = int(a), int(b)
            if i0 != a or n != b or i0 < 0 or n < 4 or i0 + n > verts.shape[0]:
                out.append(f"row {i} ({name}): vertex range [{a}, {a}+{b}) not within {verts.shape[0]} vertices"
                           " (at least 4)")
    return out


# -- support functions ----------------------------------------------------------------------------

@njit(cache=True)
def _margin(row):
    k = int(row[0])
    if k == SPHERE or k == CAPSULE:
        return row[13]
    return 0.0


@njit(cache=True)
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


@njit(cache=True)
def _shape_frame(row, r, p, f):
    """f[0:9] = r @ R_shape (shape -> common, row-major), f[9:12] = r @ origin + p."""
    for i in range(3):
        for j in range(3):
            f[3 * i + j] = r[i, 0] * row[4 + j] + r[i, 1] * row[7 + j] + r[i, 2] * row[10 + j]
        f[9 + i] = r[i, 0] * row[1] + r[i, 1] * row[2] + r[i, 2] * row[3] + p[i]


@njit(cache=True)
def _support_world(row, verts, f, dx, dy, dz):
    lx = f[0] * dx + f[3] * dy + f[6] * dz
    ly = f[1] * dx + f[4] * dy + f[7] * dz
    lz = f[2] * dx + f[5] * dy + f[8] * dz
    sx, sy, sz = _support_local(row, verts, lx, ly, lz)
    return (f[0] * sx + f[1] * sy + f[2] * sz + f[9],
            f[3] * sx + f[4] * sy + f[5] * sz + f[10],
            f[6] * sx + f[7] * sy + f[8] * sz + f[11])


@njit(cache=True)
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

@njit(cache=True)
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


@njit(cache=True)
def _tri(ax, ay, az, bx, by, bz, cx, cy, cz):
    """Barycentric (la, lb, lc) of the point of triangle abc closest to the origin (Ericson 5.1.5)."""
    abx = bx - ax
    aby = by - ay
    abz = bz - az
    acx = cx - ax
    acy = cy - ay
    acz = cz - az
    d1 = -(abx * ax + aby * ay + abz * az)
    d2 = -(acx * ax + acy * ay + acz * az)
    if d1 <= 0.0 and d2 <= 0.0:
        return 1.0, 0.0, 0.0
    d3 = -(abx * bx + aby * by + abz * bz)
    d4 = -(acx * bx + acy * by + acz * bz)
    if d3 >= 0.0 and d4 <= d3:
        return 0.0, 1.0, 0.0
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        return 1.0 - v, v, 0.0
    d5 = -(abx * cx + aby * cy + abz * cz)
    d6 = -(acx * cx + acy * cy + acz * cz)
    if d6 >= 0.0 and d5 <= d6:
        return 0.0, 0.0, 1.0
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        return 1.0 - w, 0.0, w
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return 0.0, 1.0 - w, w
    den = va + vb + vc
    if not den > 0.0:
        # collinear (degenerate) triangle: the best of its edges
        l0, l1 = _seg(ax, ay, az, bx, by, bz)
        px = l0 * ax + l1 * bx
        py = l0 * ay + l1 * by
        pz = l0 * az + l1 * bz
        best = px * px + py * py + pz * pz
        r0, r1, r2 = l0, l1, 0.0
        l0, l1 = _seg(ax, ay, az, cx, cy, cz)
        px = l0 * ax + l1 * cx
        py = l0 * ay + l1 * cy
        pz = l0 * az + l1 * cz
        if px * px + py * py + pz * pz < best:
            best = px * px + py * py + pz * pz
            r0, r1, r2 = l0, 0.0, l1
        l0, l1 = _seg(bx, by, bz, cx, cy, cz)
        px = l0 * bx + l1 * cx
        py = l0 * by + l1 * cy
        pz = l0 * bz + l1 * cz
        if px * px + py * py + pz * pz < best:
            r0, r1, r2 = 0.0, l0, l1
        return r0, r1, r2
    v = vb / den
    w = vc / den
    return 1.0 - v - w, v, w


@njit(cache=True)
def _tri_sub(S, i, j, k):
    return _tri(S[i, 0], S[i, 1], S[i, 2], S[j, 0], S[j, 1], S[j, 2], S[k, 0], S[k, 1], S[k, 2])


@njit(cache=True)
def _outside(S, i, j, k, o):
    """True when the origin is on the other side of plane ijk than vertex o (or the tet is flat)."""
    ex = S[j, 0] - S[i, 0]
    ey = S[j, 1] - S[i, 1]
    ez = S[j, 2] - S[i, 2]
    fx = S[k, 0] - S[i, 0]
    fy = S[k, 1] - S[i, 1]
    fz = S[k, 2] - S[i, 2]
    nx = ey * fz - ez * fy
    ny = ez * fx - ex * fz
    nz = ex * fy - ey * fx
    so = nx * (S[o, 0] - S[i, 0]) + ny * (S[o, 1] - S[i, 1]) + nz * (S[o, 2] - S[i, 2])
    sp = -(nx * S[i, 0] + ny * S[i, 1] + nz * S[i, 2])
    nn = math.sqrt(nx * nx + ny * ny + nz * nz)
    eo = math.sqrt((S[o, 0] - S[i, 0]) ** 2 + (S[o, 1] - S[i, 1]) ** 2 + (S[o, 2] - S[i, 2]) ** 2)
    if abs(so) <= 1e-13 * nn * eo:
        return True  # flat tetrahedron: test this face as a candidate
    return sp * so < 0.0


@njit(cache=True)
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
        best = np.inf
        found = False
        # faces with their opposite vertex
        for f in range(4):
            if f == 0:
                i, j, k, o = 0, 1, 2, 3
            elif f == 1:
                i, j, k, o = 0, 1, 3, 2
            elif f == 2:
                i, j, k, o = 0, 2, 3, 1
            else:
                i, j, k, o = 1, 2, 3, 0
            if not _outside(S, i, j, k, o):
                continue
            found = True
            a, b, c = _tri_sub(S, i, j, k)
            px = a * S[i, 0] + b * S[j, 0] + c * S[k, 0]
            py = a * S[i, 1] + b * S[j, 1] + c * S[k, 1]
            pz = a * S[i, 2] + b * S[j, 2] + c * S[k, 2]
            dd = px * px + py * py + pz * pz
            if dd < best:
                best = dd
                w = (0.0, 0.0, 0.0, 0.0)
                if o == 3:
                    w = (a, b, c, 0.0)
                elif o == 2:
                    w = (a, b, 0.0, c)
                elif o == 1:
                    w = (a, 0.0, b, c)
                else:
                    w = (0.0, a, b, c)
                l0, l1, l2, l3 = w
        if not found:
            lam[0] = 0.25
            lam[1] = 0.25
            lam[2] = 0.25
            lam[3] = 0.25
            return 4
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

@njit(cache=True)
def _gjk(row_a, verts_a, fa, row_b, verts_b, fb, S, lam, out):
    """Distance between the CORES of two shapes (frames fa, fb).

    Returns (status, n, dist): status 0 = apart, dist the core distance and out[0:3], out[3:6] the
    witness points on A and B; status 1 = the cores touch or overlap, S[:n] GJK's last simplex
    (for EPA) and out the last witness pair."""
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
    for _ in range(GJK_MAX_ITER):
        if vv <= zero2:
            return 1, n, 0.0
        _support_pair(row_a, verts_a, fa, row_b, verts_b, fb, -vx, -vy, -vz, S, n)
        vw = vx * S[n, 0] + vy * S[n, 1] + vz * S[n, 2]
        # van den Bergen's test: |v| - v.w/|v| (upper minus lower bound) below the tolerance
        if vv - vw <= GJK_TOL_M * math.sqrt(vv):
            break
        dup = False
        for i in range(n):
            if S[i, 0] == S[n, 0] and S[i, 1] == S[n, 1] and S[i, 2] == S[n, 2]:
                dup = True
        if dup:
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

@njit(cache=True)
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


@njit(cache=True)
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


@njit(cache=True)
def _epa(row_a, verts_a, fa, row_b, verts_b, fb, S, n, out):
    """Penetration depth of overlapping CORES, from GJK's last simplex S[:n].

    Returns (depth, nx, ny, nz): n the unit normal pointing from A towards B (B moved by
    depth * n touches A); out[0:3], out[3:6] the witness points on A and B (pA - pB = depth * n)."""
    mv = EPA_MAX_VERTS
    mf = mv * EPA_FACE_FACTOR
    V = np.empty((mv, 9))
    F = np.empty((mf, 3), np.int64)
    FN = np.empty((mf, 4))
    alive = np.zeros(mf, np.bool_)
    E = np.empty((mf, 2), np.int64)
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
        return 0.0, 1.0, 0.0, 0.0
    # the four faces, each oriented away from the vertex it does not hold
    nf = 0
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
        nf += 1
    vis_eps = 0.25 * EPA_TOL_M
    fbest = 0
    dbest = np.inf
    for _ in range(4 * mv):
        fbest = -1
        dbest = np.inf
        for f in range(nf):
            if alive[f] and FN[f, 3] < dbest:
                dbest = FN[f, 3]
                fbest = f
        if fbest < 0:
            break
        if nv >= mv or nf + 2 * nv + 8 > mf:
            break  # buffers full: the nearest face is a lower bound within the last gap
        nx = FN[fbest, 0]
        ny = FN[fbest, 1]
        nz = FN[fbest, 2]
        _support_pair(row_a, verts_a, fa, row_b, verts_b, fb, nx, ny, nz, V, nv)
        sd = nx * V[nv, 0] + ny * V[nv, 1] + nz * V[nv, 2]
        if sd - dbest <= EPA_TOL_M:
            break
        # remove the faces the new point sees; their unshared edges are the horizon
        ne = 0
        for f in range(nf):
            if not alive[f]:
                continue
            if FN[f, 0] * V[nv, 0] + FN[f, 1] * V[nv, 1] + FN[f, 2] * V[nv, 2] - FN[f, 3] > vis_eps:
                alive[f] = False
                for e in range(3):
                    i = F[f, e]
                    j = F[f, (e + 1) % 3]
                    found = -1
                    for q in range(ne):
                        if E[q, 0] == j and E[q, 1] == i:
                            found = q
                            break
                    if found >= 0:
                        E[found, 0] = E[ne - 1, 0]
                        E[found, 1] = E[ne - 1, 1]
                        ne -= 1
                    else:
                        E[ne, 0] = i
                        E[ne, 1] = j
                        ne += 1
        for q in range(ne):
            F[nf, 0] = E[q, 0]
            F[nf, 1] = E[q, 1]
            F[nf, 2] = nv
            _face_plane(V, F, FN, nf)
            alive[nf] = True
            nf += 1
        nv += 1
    if fbest < 0:
        return 0.0, 1.0, 0.0, 0.0
    nx = FN[fbest, 0]
    ny = FN[fbest, 1]
    nz = FN[fbest, 2]
    depth = dbest
    # barycentric coordinates of the origin's projection on the nearest face (Ericson 3.4)
    ia = F[fbest, 0]
    ib = F[fbest, 1]
    ic = F[fbest, 2]
    px = depth * nx - V[ia, 0]
    py = depth * ny - V[ia, 1]
    pz = depth * nz - V[ia, 2]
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
    lb = 0.0
    lc = 0.0
    if den > 0.0:
        lb = (d11 * d20 - d01 * d21) / den
        lc = (d00 * d21 - d01 * d20) / den
    la = 1.0 - lb - lc
    for c in range(6):
        out[c] = la * V[ia, 3 + c] + lb * V[ib, 3 + c] + lc * V[ic, 3 + c]
    if depth < 0.0:
        depth = 0.0
    # n is the outward normal of A - B there: A's support direction, pointing from A towards B
    return depth, nx, ny, nz


# -- one pair, a union of pairs ------------------------------------------------------------------

@njit(cache=True)
def _pair(row_a, verts_a, fa, row_b, verts_b, fb, S, lam, tmp, witness):
    """Signed distance of two shapes given their frames; witness[0], witness[1] on A and B."""
    ma = _margin(row_a)
    mb = _margin(row_b)
    status, n, dist = _gjk(row_a, verts_a, fa, row_b, verts_b, fb, S, lam, tmp)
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
        depth, nx, ny, nz = _epa(row_a, verts_a, fa, row_b, verts_b, fb, S, n, tmp)
    witness[0, 0] = tmp[0] + ma * nx
    witness[0, 1] = tmp[1] + ma * ny
    witness[0, 2] = tmp[2] + ma * nz
    witness[1, 0] = tmp[3] - mb * nx
    witness[1, 1] = tmp[4] - mb * ny
    witness[1, 2] = tmp[5] - mb * nz
    return -(depth + ma + mb)


def workspace_size(n_a: int, n_b: int) -> int:
    """Length of the float64 workspace ``envelope_distance_ws`` needs for n_a and n_b shapes."""
    return 12 * (n_a + n_b) + 2 * n_a * n_b + 36 + 4 + 6 + 6


@njit(cache=True)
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
    tmp = ws[o + 40:o + 46]
    wk = ws[o + 46:o + 52].reshape((2, 3))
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
        d = _pair(rows_a[i], verts_a, fr[i], rows_b[j], verts_b, fr[na + j], S, lam, tmp, wk)
        if d < best:
            best = d
            bi = i
            bj = j
            for c in range(3):
                witness[0, c] = wk[0, c]
                witness[1, c] = wk[1, c]
    return best, bi, bj


@njit(cache=True)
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
    ws = np.empty(12 * (rows_a.shape[0] + rows_b.shape[0]) + 2 * rows_a.shape[0] * rows_b.shape[0] + 52)
    return envelope_distance_ws(rows_a, verts_a, r_a, p_a, rows_b, verts_b, r_b, p_b, witness, ws)


@njit(cache=True)
def shape_distance(row_a, verts_a, r_a, p_a, row_b, verts_b, r_b, p_b, witness):
    """Signed distance between one shape of A and one of B (arguments as ``envelope_distance``)."""
    ws = np.empty(24 + 52)
    fa = ws[0:12]
    fb = ws[12:24]
    S = ws[24:60].reshape((4, 9))
    lam = ws[60:64]
    tmp = ws[64:70]
    _shape_frame(row_a, r_a, p_a, fa)
    _shape_frame(row_b, r_b, p_b, fb)
    return _pair(row_a, verts_a, fa, row_b, verts_b, fb, S, lam, tmp, witness)
