"""Exact mesh envelopes (issue 15: "meshes of a few thousand triangles on nominal and FOSM runs"):
a mesh shape with ``exact: true`` is measured triangle by triangle in the kernel (a MESH row and
its triangle block, ``geometry.MESH``) instead of by its convex hull."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from sepengine import envelopes
from sepengine import geometry as g
from sepengine.fosm import engine_fosm
from sepengine.nominal import run_nominal

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "validation"))
from mesh_cases import ring_case, ring_mesh

pytestmark = pytest.mark.timeout(900)


def icosphere(radius: float, subdivisions: int) -> tuple[np.ndarray, np.ndarray]:
    """A closed icosphere: 20 * 4^subdivisions triangles."""
    p = (1.0 + math.sqrt(5.0)) / 2.0
    v = [[-1, p, 0], [1, p, 0], [-1, -p, 0], [1, -p, 0], [0, -1, p], [0, 1, p], [0, -1, -p], [0, 1, -p],
         [p, 0, -1], [p, 0, 1], [-p, 0, -1], [-p, 0, 1]]
    f = [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2],
         [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11],
         [6, 2, 10], [8, 6, 7], [9, 8, 1]]
    verts = [np.array(x, dtype=float) / np.linalg.norm(x) for x in v]
    for _ in range(subdivisions):
        cache: dict[tuple[int, int], int] = {}

        def mid(a: int, b: int) -> int:
            key = (min(a, b), max(a, b))
            if key not in cache:
                c = verts[a] + verts[b]
                verts.append(c / np.linalg.norm(c))
                cache[key] = len(verts) - 1
            return cache[key]

        nf = []
        for a, b, c in f:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            nf += [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
        f = nf
    return np.array(verts) * radius, np.array(f)


def _mesh_rows(v: np.ndarray, f: np.ndarray, exact: bool) -> tuple[np.ndarray, np.ndarray]:
    """One body's rows for a mesh given in body axes (x, y, -station), as envelopes.pack does."""
    from sepengine.case import MeshShape

    shape = MeshShape(kind="mesh", name="m", vertices_m=[(x, y, -z) for x, y, z in v.tolist()],
                      faces=[tuple(t) for t in f.tolist()], exact=exact)
    verts: list[np.ndarray] = []
    rows = np.array(envelopes.shape_rows([shape], verts, 0))
    vv = np.ascontiguousarray(np.concatenate(verts))
    g.finish_rows(rows, vv)
    return rows, vv


def _rot(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def test_ring_exact_distance_against_closed_form_and_mesh_distance() -> None:
    """A sphere centred in a ring's hole: the hull (a solid drum) swallows it, the exact mesh gives
    r_in cos(pi/n) - R; off-centre capsules agree with geometry.mesh_distance on the same pose."""
    n = 48
    v, f = ring_mesh(0.7, 0.9, -0.2, 0.2, n, 4)
    rows_h, vh = _mesh_rows(v, f, exact=False)
    rows_x, vx = _mesh_rows(v, f, exact=True)
    assert int(rows_x[0, 0]) == g.MESH and rows_x[0, 18] == 1.0  # the ring is closed
    sphere = g.finish_rows(np.array([g.make_row(g.SPHERE, dims=(0.5,))]))
    none = np.zeros((0, 3))
    eye, zero = np.eye(3), np.zeros(3)
    wit = np.empty((2, 3))
    d_hull, _, _ = g.envelope_distance(rows_h, vh, eye, zero, sphere, none, eye, zero, wit)
    d_exact, ia, ib = g.envelope_distance(rows_x, vx, eye, zero, sphere, none, eye, zero, wit)
    assert d_hull < 0.0, "the hull fills the ring's hole"
    assert d_exact == pytest.approx(0.7 * math.cos(math.pi / n) - 0.5, abs=1e-9)
    assert (ia, ib) == (0, 0)
    assert np.linalg.norm(wit[0] - wit[1]) == pytest.approx(d_exact, abs=1e-9)
    # the same pose in geometry.mesh_distance (the reference, per triangle, unpacked)
    mv, mf, ms = g.prepare_mesh(v - rows_x[0, 1:4], f)
    rng = np.random.default_rng(5)
    capsule = g.finish_rows(np.array([g.make_row(g.CAPSULE, dims=(0.08, 0.15))]))
    for _ in range(20):
        ra, rb = _rot(rng), _rot(rng)
        pa = rng.normal(size=3)
        pb = pa + ra @ (rows_x[0, 1:4] + rng.uniform(-0.6, 0.6, size=3))
        d_ours, _, _ = g.envelope_distance(rows_x, vx, ra, pa, capsule, none, rb, pb, wit)
        ref, _ = g.mesh_distance(mv, mf, ms, rows_x[0], ra, pa, capsule[0], none, rb, pb, np.empty((2, 3)))
        if ref > 0.0:
            assert d_ours == pytest.approx(ref, abs=1e-10)
        else:
            assert d_ours <= 0.0
        # B first: the same distance with the roles swapped
        d_swap, _, _ = g.envelope_distance(capsule, none, rb, pb, rows_x, vx, ra, pa, wit)
        assert d_swap == pytest.approx(d_ours, abs=1e-12)


def test_a_body_inside_a_closed_mesh_is_a_penetration() -> None:
    """A small sphere inside the ring's solid wall touches no triangle: the parity test makes it
    negative (the hull would too); outside the ring it is positive."""
    v, f = ring_mesh(0.7, 0.9, -0.2, 0.2, 32, 2)
    rows_x, vx = _mesh_rows(v, f, exact=True)
    c = rows_x[0, 1:4]
    small = g.finish_rows(np.array([g.make_row(g.SPHERE, dims=(0.02,))]))
    eye = np.eye(3)
    wit = np.empty((2, 3))
    inside = np.array([0.8, 0.0, 0.0]) - c  # in the wall, mesh frame origin at c
    d, _, _ = g.envelope_distance(rows_x, vx, eye, np.zeros(3), small, np.zeros((0, 3)), eye, inside + c, wit)
    assert d < 0.0
    outside = np.array([1.2, 0.0, 0.0])
    d, _, _ = g.envelope_distance(rows_x, vx, eye, np.zeros(3), small, np.zeros((0, 3)), eye, outside, wit)
    assert d == pytest.approx(1.2 - 0.02 - 0.9, abs=1e-9)


def test_exact_equals_hull_for_a_convex_mesh() -> None:
    """An icosphere is convex: its exact distance is its hull's, on random poses against a box, and
    between two exact meshes (each against the other's hull) too."""
    v, f = icosphere(0.4, 2)
    rows_h, vh = _mesh_rows(v, f, exact=False)
    rows_x, vx = _mesh_rows(v, f, exact=True)
    box = g.finish_rows(np.array([g.make_row(g.BOX, dims=(0.2, 0.1, 0.3))]))
    none = np.zeros((0, 3))
    rng = np.random.default_rng(3)
    wit = np.empty((2, 3))
    n_apart = 0
    for _ in range(40):
        ra, rb = _rot(rng), _rot(rng)
        pa = rng.normal(size=3)
        pb = pa + rng.normal(size=3) * 0.7
        dh, _, _ = g.envelope_distance(rows_h, vh, ra, pa, box, none, rb, pb, wit)
        dx, _, _ = g.envelope_distance(rows_x, vx, ra, pa, box, none, rb, pb, wit)
        if dh > 0.0:
            n_apart += 1
            assert dx == pytest.approx(dh, abs=1e-9)
        else:
            assert dx <= 1e-12
        dmm, _, _ = g.envelope_distance(rows_x, vx, ra, pa, rows_x, vx, rb, pb + 0.5 * (pb - pa), wit)
        dhh, _, _ = g.envelope_distance(rows_h, vh, ra, pa, rows_h, vh, rb, pb + 0.5 * (pb - pa), wit)
        if dhh > 0.0:
            assert dmm == pytest.approx(dhh, abs=1e-9)
    assert n_apart > 10


def test_nominal_run_with_an_exact_mesh_of_thousands_of_triangles() -> None:
    case, nt = ring_case(exact=True)
    assert 2000 <= nt <= 5000
    r = run_nominal(case, history=False)
    e = r["metrics"]["envelope"]
    assert r["status"] == "ok"
    assert e["min_clearance_m"] == pytest.approx(0.7 * math.cos(math.pi / 64) - 0.6, abs=1e-9)
    assert e["shapes"] == {"ongoing": "bus", "spent": "ring"}
    assert not e["recontact"]
    hull = run_nominal(ring_case(exact=False)[0], history=False)["metrics"]["envelope"]
    assert hull["min_clearance_m"] < 0.0 and hull["recontact"], "the hull reports a contact that is not there"


def test_fosm_run_with_an_exact_mesh() -> None:
    # A coarser ring than the nominal test's (384 triangles, not 3,328): the subject here is FOSM's
    # dispersed batch through the exact-mesh distance, whose cost grows with the triangle count
    # (84 s of the suite at load 18 with the fine ring; thousands of triangles are the test above's).
    n = 32
    case, _ = ring_case(exact=True, n=n, m=2)
    f = engine_fosm(case)
    assert f.ok
    k = f.names.index("min_clearance_m")
    nominal = 0.7 * math.cos(math.pi / n) - 0.6
    # the ring case disperses nothing that moves the bus off the ring's axis (the bvh run measured a
    # std of 5e-17 m over its 25 integrations): the mean is the nominal clearance
    assert f.result.mean[k] == pytest.approx(nominal, abs=0.02)
    assert f.result.mean[k] > 0.0 and np.isfinite(f.result.std[k])


# -- the bounding-volume hierarchy (geometry.mesh_bvh) pinned to the scan it replaces -------------------

def _scan_rows(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``_mesh_rows(exact=True)`` packed without the hierarchy (the brute-force scan)."""
    envelopes.MESH_BVH = False
    try:
        return _mesh_rows(v, f, exact=True)
    finally:
        envelopes.MESH_BVH = True


def _torus(n_major: int, n_minor: int, major: float = 0.8, minor: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
    u = 2.0 * math.pi * np.arange(n_major) / n_major
    w = 2.0 * math.pi * np.arange(n_minor) / n_minor
    uu, ww = np.meshgrid(u, w, indexing="ij")
    v = np.c_[((major + minor * np.cos(ww)) * np.cos(uu)).ravel(), ((major + minor * np.cos(ww)) * np.sin(uu)).ravel(),
              (minor * np.sin(ww)).ravel()]
    f = []
    for i in range(n_major):
        for j in range(n_minor):
            a, b = i * n_minor + j, ((i + 1) % n_major) * n_minor + j
            c, d = ((i + 1) % n_major) * n_minor + (j + 1) % n_minor, i * n_minor + (j + 1) % n_minor
            f += [[a, b, c], [a, c, d]]
    return v, np.array(f)


def test_bvh_holds_every_triangle_once_in_boxes_that_contain_them() -> None:
    """The tree of a ring (flat patches) and of a torus (none): nt - 1 nodes, each triangle a leaf
    exactly once, every node's box and sphere holding all the triangles under it, unit orthogonal
    axes, depth within the traversal's stack."""
    for v, f in (ring_mesh(0.7, 0.9, -0.2, 0.2, 32, 6), _torus(20, 12)):
        rows, vv = _mesh_rows(v, f, exact=True)
        r = rows[0]
        t0, nt, b0 = int(r[15]), int(r[16]), int(r[19])
        assert b0 == t0 + 5 * nt + 2 and vv.shape[0] == b0 + g.BVH_NODE_ROWS * (nt - 1)
        tri = vv[t0:t0 + 3 * nt].reshape(nt, 3, 3)
        nodes = vv[b0:].reshape(nt - 1, g.BVH_NODE_ROWS, 3)
        seen = np.zeros(nt, dtype=int)
        under: dict[int, list[int]] = {}

        def collect(k: int, depth: int) -> list[int]:
            assert depth <= g.BVH_STACK
            out: list[int] = []
            for c in nodes[k, 5, 1:].astype(int):
                if c < 0:
                    seen[-c - 1] += 1
                    out.append(-c - 1)
                else:
                    out += collect(c, depth + 1)
            under[k] = out
            return out

        collect(0, 1)
        assert (seen == 1).all() and len(under) == nt - 1
        for k, ts in under.items():
            axes = nodes[k, 1:4]
            assert np.allclose(axes @ axes.T, np.eye(3), atol=1e-12) and np.linalg.det(axes) > 0
            p = (tri[ts].reshape(-1, 3) - nodes[k, 0]) @ axes.T
            assert (np.abs(p) <= nodes[k, 4] + 1e-15).all()
            assert (np.linalg.norm(tri[ts].reshape(-1, 3) - nodes[k, 0], axis=1) <= nodes[k, 5, 0] + 1e-15).all()


def test_bvh_distance_equals_the_scan_on_random_poses() -> None:
    """Ring, torus and icosphere, each against a capsule, cylinder, box and sphere on random poses
    (apart, touching and inside): through the hierarchy the distance is the scan's to GJK's
    tolerance when apart, the sign is the scan's always, the shapes' witnesses lie that far apart."""
    rng = np.random.default_rng(11)
    none = np.zeros((0, 3))
    others = [g.finish_rows(np.array([g.make_row(k, dims=d)])) for k, d in
              ((g.CAPSULE, (0.08, 0.15)), (g.CYLINDER, (0.3, 0.4)), (g.BOX, (0.2, 0.1, 0.3)), (g.SPHERE, (0.1,)))]
    wit, wit0 = np.empty((2, 3)), np.empty((2, 3))
    n_apart = n_neg = 0
    for v, f in (ring_mesh(0.7, 0.9, -0.2, 0.2, 48, 6), _torus(24, 16), icosphere(0.5, 2)):
        rows, vv = _mesh_rows(v, f, exact=True)
        rows0, vv0 = _scan_rows(v, f)
        assert rows[0, 19] > 0 and rows0[0, 19] == 0
        for i in range(60):
            b = others[i % len(others)]
            ra, rb = _rot(rng), _rot(rng)
            pa = rng.normal(size=3)
            pb = pa + ra @ (rows[0, 1:4] + rng.uniform(-1.0, 1.0, size=3))
            d, _, _ = g.envelope_distance(rows, vv, ra, pa, b, none, rb, pb, wit)
            d0, _, _ = g.envelope_distance(rows0, vv0, ra, pa, b, none, rb, pb, wit0)
            assert (d > 0) == (d0 > 0)
            if d0 > 0:
                n_apart += 1
                assert d == pytest.approx(d0, abs=max(1e-12, 2 * g.GJK_REL_TOL * d0))
                assert np.linalg.norm(wit[1] - wit[0]) == pytest.approx(d, abs=1e-9)
            else:
                n_neg += 1
    assert n_apart > 100 and n_neg > 10


def test_bvh_ray_parity_equals_the_scan() -> None:
    """Inside/outside of a closed ring by ray parity through the hierarchy = over every triangle,
    on points in and around the wall (some on the bounding box's faces)."""
    v, f = ring_mesh(0.7, 0.9, -0.2, 0.2, 40, 5)
    rows, vv = _mesh_rows(v, f, exact=True)
    t0, nt, b0 = int(rows[0, 15]), int(rows[0, 16]), int(rows[0, 19])
    c = rows[0, 1:4]
    rng = np.random.default_rng(2)
    stk = np.empty(2 * g.BVH_STACK)
    n_in = 0
    for _ in range(400):
        r, th = rng.uniform(0.6, 1.0), rng.uniform(0.0, 2.0 * math.pi)
        p = np.array([r * math.cos(th), r * math.sin(th), rng.uniform(-0.25, 0.25)]) - c
        inside = g._soup_parity_inside(vv, t0, nt, *p)
        assert g._bvh_parity_inside(vv, t0, b0, *p, stk) == inside
        n_in += inside
    assert 50 < n_in < 350


def test_bvh_agrees_with_coal() -> None:
    """The independent library: coal's distance between its own BVH of the torus (OBBRSS) and a
    primitive equals ours through our hierarchy wherever both are apart (to 1e-9 m: coal's GJK
    tolerance), on random poses."""
    coal = pytest.importorskip("coal")
    v, f = _torus(32, 16)
    rows, vv = _mesh_rows(v, f, exact=True)
    model = coal.BVHModelOBBRSS()
    model.beginModel(len(f), len(v))
    model.addVertices(np.asarray(v, dtype=float))
    model.addTriangles(np.asarray(f, dtype=np.int32))
    model.endModel()
    req = coal.DistanceRequest()
    req.gjk_tolerance = 1e-12
    res = coal.DistanceResult()
    rng = np.random.default_rng(9)
    none = np.zeros((0, 3))
    wit = np.empty((2, 3))
    n = 0
    for kind, dims, shape in ((g.BOX, (0.2, 0.1, 0.15), coal.Box(0.4, 0.2, 0.3)), (g.SPHERE, (0.12,), coal.Sphere(0.12)),
                              (g.CAPSULE, (0.08, 0.2), coal.Capsule(0.08, 0.4))):
        b = g.finish_rows(np.array([g.make_row(kind, dims=dims)]))
        for _ in range(25):
            rb = _rot(rng)
            pb = rng.normal(size=3)
            pb *= rng.uniform(0.3, 1.6) / np.linalg.norm(pb)
            # at the identity pose the rows place the mesh at its own vertex coordinates, as coal has it
            d, _, _ = g.envelope_distance(rows, vv, np.eye(3), np.zeros(3), b, none, rb, pb, wit)
            res.clear()
            dc = coal.distance(model, coal.Transform3s(), shape, coal.Transform3s(rb, pb), req, res)
            if d > 1e-6 and dc > 1e-6:
                n += 1
                assert d == pytest.approx(dc, abs=1e-9)
    assert n > 30


def test_nominal_run_bvh_equals_the_scan() -> None:
    """The whole nominal run of the 3,328-triangle ring case: the same minimum clearance (to GJK's
    tolerance) and shapes through the hierarchy as by the scan (its time is not compared: the
    minimum is a plateau while the bus is in the ring)."""
    case, _ = ring_case(exact=True)
    e = run_nominal(case, history=False)["metrics"]["envelope"]
    envelopes.MESH_BVH = False
    try:
        e0 = run_nominal(case, history=False)["metrics"]["envelope"]
    finally:
        envelopes.MESH_BVH = True
    assert e["min_clearance_m"] == pytest.approx(e0["min_clearance_m"], abs=1e-11)
    assert e["shapes"] == e0["shapes"]
