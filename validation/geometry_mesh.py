"""Exact mesh distance: our per-triangle GJK (sepengine.geometry.mesh_distance) against coal and
python-fcl, by measurement (issue 15 item 2: "choose by measurement and say why").

    PYTHONPATH=$PWD python validation/geometry_mesh.py

Meshes: an icosphere of 5,120 triangles (convex, so its exact distance is also the distance to its
convex hull, which our HULL row computes by GJK: the reference) and a torus of 4,608 triangles
(non-convex: the libraries are compared with each other).  Shapes: a box, a sphere, a capsule and
a cylinder at random poses around the mesh (some overlapping).  Times are per call, best of 3,
on a machine shared with other work (say so beside any figure).
"""

from __future__ import annotations

import sys
import time

import numpy as np

from sepengine import geometry as g

sys.path.insert(0, __file__.rsplit("/", 1)[0])
from geometry_reference import coal_geometry, random_rotation  # noqa: E402


def icosphere(subdivisions: int = 4, radius: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    t = (1 + 5 ** 0.5) / 2
    v = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t), (0, -1, -t), (0, 1, -t),
         (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    f = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4), (11, 10, 2), (10, 7, 6),
         (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9), (4, 9, 5), (2, 4, 11), (6, 2, 10),
         (8, 6, 7), (9, 8, 1)]
    verts = [np.array(p, dtype=float) / np.linalg.norm(p) for p in v]
    faces = f
    for _ in range(subdivisions):
        cache: dict[tuple[int, int], int] = {}

        def mid(i, j):
            key = (min(i, j), max(i, j))
            if key not in cache:
                m = verts[i] + verts[j]
                verts.append(m / np.linalg.norm(m))
                cache[key] = len(verts) - 1
            return cache[key]
        new = []
        for a, b, c in faces:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            new += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        faces = new
    return np.array(verts) * radius, np.array(faces, dtype=np.int64)


def torus(n_major: int = 48, n_minor: int = 48, major: float = 1.0, minor: float = 0.3):
    u = np.linspace(0, 2 * np.pi, n_major, endpoint=False)
    w = np.linspace(0, 2 * np.pi, n_minor, endpoint=False)
    U, W = np.meshgrid(u, w, indexing="ij")
    v = np.c_[((major + minor * np.cos(W)) * np.cos(U)).ravel(), ((major + minor * np.cos(W)) * np.sin(U)).ravel(),
              (minor * np.sin(W)).ravel()]
    faces = []
    for i in range(n_major):
        for j in range(n_minor):
            a = i * n_minor + j
            b = ((i + 1) % n_major) * n_minor + j
            c = ((i + 1) % n_major) * n_minor + (j + 1) % n_minor
            d = i * n_minor + (j + 1) % n_minor
            faces += [(a, b, c), (a, c, d)]
    return v, np.array(faces, dtype=np.int64)


def shapes(rng):
    out = []
    for kind, dims in ((g.BOX, (0.2, 0.3, 0.15)), (g.SPHERE, (0.25,)), (g.CAPSULE, (0.1, 0.3)), (g.CYLINDER, (0.2, 0.25))):
        out.append(g.make_row(kind, (0, 0, 0), np.eye(3), dims))
        g.finish_rows(out[-1][None, :])
    return out


def poses(rng, n, radius):
    res = []
    for _ in range(n):
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        res.append((random_rotation(rng), d * radius * rng.uniform(0.7, 1.6)))
    return res


def ours(mesh, row_mesh, cases, rows_b):
    v, f, sph = mesh
    w = np.zeros((2, 3))
    I = np.eye(3)
    z = np.zeros(3)
    out = []
    empty = np.zeros((0, 3))
    for (r, p), rb in zip(cases, rows_b):
        out.append(g.mesh_distance(v, f, sph, row_mesh, I, z, rb, empty, r, p, w)[0])
    return np.array(out)


def hull_reference(vertices, cases, rows_b):
    hv = g.mesh_hull_vertices(vertices)
    row = g.make_row(g.HULL, dims=(0, len(hv)))
    g.finish_rows(row[None, :], hv)
    w = np.zeros((2, 3))
    empty = np.zeros((0, 3))
    return np.array([g.shape_distance(row, hv, np.eye(3), np.zeros(3), rb, empty, r, p, w)
                     for (r, p), rb in zip(cases, rows_b)])


def coal_run(vertices, faces, cases, rows_b):
    import coal
    bvh = coal.BVHModelOBBRSS()
    bvh.beginModel(len(faces), len(vertices))
    bvh.addVertices(np.asarray(vertices, dtype=float))
    bvh.addTriangles(np.asarray(faces, dtype=np.int32))
    bvh.endModel()
    req = coal.DistanceRequest()
    req.gjk_tolerance = 1e-12
    res = coal.DistanceResult()
    I = coal.Transform3s()
    out = []
    for (r, p), rb in zip(cases, rows_b):
        shape, R, o = coal_geometry(rb, np.zeros((0, 3)))
        res.clear()
        out.append(coal.distance(bvh, I, shape, coal.Transform3s(r @ R, r @ o + p), req, res))
    return np.array(out)


def fcl_run(vertices, faces, cases, rows_b):
    import fcl
    m = fcl.BVHModel()
    m.beginModel(len(vertices), len(faces))
    m.addSubModel(np.asarray(vertices, dtype=float), np.asarray(faces, dtype=np.int64))
    m.endModel()
    o1 = fcl.CollisionObject(m, fcl.Transform())
    out = []
    for (r, p), rb in zip(cases, rows_b):
        kind = int(rb[0])
        a, b, c = rb[13:16]
        geom = {g.BOX: lambda: fcl.Box(2 * a, 2 * b, 2 * c), g.SPHERE: lambda: fcl.Sphere(a),
                g.CAPSULE: lambda: fcl.Capsule(a, 2 * b), g.CYLINDER: lambda: fcl.Cylinder(a, 2 * b)}[kind]()
        o2 = fcl.CollisionObject(geom, fcl.Transform(r, p))
        out.append(fcl.distance(o1, o2, fcl.DistanceRequest(), fcl.DistanceResult()))
    return np.array(out)


def timed(fn, *args, repeats: int = 3):
    best = np.inf
    out = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn(*args)
        best = min(best, time.perf_counter() - t0)
    return out, best


def main() -> int:
    rng = np.random.default_rng(3)
    rows = shapes(rng)
    n = 200
    print("Exact distance, mesh vs primitive; per-call time best of 3 (machine shared with other work)")
    print()
    print("| mesh | triangles | method | us per call | max \\|d - reference\\| apart (m) | sign agrees |")
    print("| --- | --- | --- | --- | --- | --- |")
    for name, (v, f), radius in (("icosphere r=1", icosphere(4), 1.0), ("torus R=1 r=0.3", torus(), 1.3)):
        cases = poses(rng, n, radius)
        rows_b = [rows[i % len(rows)] for i in range(n)]
        mesh = g.prepare_mesh(v, f)
        row_mesh = g.make_row(g.HULL)
        ours(mesh, row_mesh, cases[:2], rows_b[:2])  # compile
        d_ours, t_ours = timed(ours, mesh, row_mesh, cases, rows_b)
        if name.startswith("icosphere"):
            ref, t_hull = timed(hull_reference, v, cases, rows_b)
            ref_name = "our GJK on the mesh's convex hull (exact for a convex mesh)"
        else:
            ref = None
            ref_name = "ours (per-triangle GJK)"
        results = [("ours: per-triangle GJK, numba", d_ours, t_ours)]
        if ref is not None:
            results.append(("ours: HULL row (convex hull)", ref, t_hull))
        for label, fn in (("coal 3 (BVH OBBRSS)", coal_run), ("python-fcl 0.7", fcl_run)):
            try:
                d, t = timed(fn, v, f, cases, rows_b)
            except ImportError:
                print(f"| {name} | {len(f)} | {label} | not installed | | |")
                continue
            results.append((label, d, t))
        base = ref if ref is not None else d_ours
        for label, d, t in results:
            apart = (base > 0) & (d > 0)
            err = float(np.abs(d[apart] - base[apart]).max()) if apart.any() else float("nan")
            sign = int(((d > 0) == (base > 0)).sum())
            print(f"| {name} | {len(f)} | {label} | {t / n * 1e6:.0f} | {err:.1e} | {sign}/{n} |")
        print(f"|  |  | reference: {ref_name} |  |  |  |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
