"""Exact mesh envelopes (issue 15: "meshes of a few thousand triangles on nominal and FOSM runs"):
a mesh shape with ``exact: true`` is measured triangle by triangle in the kernel (a MESH row and
its triangle block, ``geometry.MESH``) instead of by its convex hull."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sepengine import envelopes
from sepengine import geometry as g
from sepengine.case import SeparationCase
from sepengine.examples import jeyakumar2006
from sepengine.fosm import engine_fosm
from sepengine.nominal import run_nominal

pytestmark = pytest.mark.timeout(900)


def ring_mesh(r_in: float, r_out: float, z0: float, z1: float, n: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    """A closed, outward-oriented annular tube (a payload ring): n segments round, m along z.
    Its inner wall is a prism whose flat faces lie r_in cos(pi/n) from the axis."""
    th = 2.0 * math.pi * np.arange(n) / n
    zs = np.linspace(z0, z1, m + 1)
    verts = []
    for r in (r_out, r_in):
        for z in zs:
            verts += [[r * math.cos(a), r * math.sin(a), z] for a in th]
    v = np.array(verts)

    def idx(wall: int, k: int, i: int) -> int:
        return wall * (m + 1) * n + k * n + (i % n)

    faces = []
    for k in range(m):
        for i in range(n):
            a, b, c, d = idx(0, k, i), idx(0, k, i + 1), idx(0, k + 1, i + 1), idx(0, k + 1, i)
            faces += [[a, b, c], [a, c, d]]  # outer wall, normal outward
            a, b, c, d = idx(1, k, i), idx(1, k, i + 1), idx(1, k + 1, i + 1), idx(1, k + 1, i)
            faces += [[a, c, b], [a, d, c]]  # inner wall, normal toward the axis
    for i in range(n):
        o0, o1, i0, i1 = idx(0, 0, i), idx(0, 0, i + 1), idx(1, 0, i), idx(1, 0, i + 1)
        faces += [[o0, i1, o1], [o0, i0, i1]]  # z0 end, normal -z
        o0, o1, i0, i1 = idx(0, m, i), idx(0, m, i + 1), idx(1, m, i), idx(1, m, i + 1)
        faces += [[o0, o1, i1], [o0, i1, i0]]  # z1 end, normal +z
    return v, np.array(faces)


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


def _ring_case(exact: bool, n: int = 64, m: int = 12) -> tuple[SeparationCase, int]:
    """The paper's bodies pushed straight apart (no rotation) with a payload ring on the stage round
    the bus's aft end: the ring's hole clears the bus by 0.7 cos(pi/n) - 0.6 (the minimum, the
    cone 0.3 m aft being farther); its hull overlaps the bus."""
    d = jeyakumar2006().model_dump(mode="json")
    for b in ("ongoing", "spent"):
        for k in ("cg_x_m", "cg_y_m", "ixy_kg_m2", "ixz_kg_m2", "iyz_kg_m2"):
            d["bodies"][b][k] = 0.0
    for k in ("r_deg_s", "q_deg_s", "p_deg_s", "disturbance_rate_deg_s"):
        d["mission"][k] = 0.0
    d["integration"]["gravity"] = False
    d["integration"]["coast_duration_s"] = 0.5
    v, f = ring_mesh(0.7, 0.9, 6.5, 6.9, n, m)  # (x, y, station)
    d["bodies"]["ongoing"]["envelope"] = [
        {"kind": "cylinder", "name": "bus", "station_from_m": 5.0, "station_to_m": 7.0, "radius_m": 0.6}]
    d["bodies"]["spent"]["envelope"] = [
        {"kind": "frustum", "name": "cone", "station_from_m": 7.3, "station_to_m": 8.0,
         "radius_from_m": 0.5, "radius_to_m": 1.0},
        {"kind": "mesh", "name": "ring", "vertices_m": v.tolist(), "faces": f.tolist(), "exact": exact}]
    return SeparationCase.model_validate(d), len(f)


def test_nominal_run_with_an_exact_mesh_of_thousands_of_triangles() -> None:
    case, nt = _ring_case(exact=True)
    assert 2000 <= nt <= 5000
    r = run_nominal(case, history=False)
    e = r["metrics"]["envelope"]
    assert r["status"] == "ok"
    assert e["min_clearance_m"] == pytest.approx(0.7 * math.cos(math.pi / 64) - 0.6, abs=1e-9)
    assert e["shapes"] == {"ongoing": "bus", "spent": "ring"}
    assert not e["recontact"]
    hull = run_nominal(_ring_case(exact=False)[0], history=False)["metrics"]["envelope"]
    assert hull["min_clearance_m"] < 0.0 and hull["recontact"], "the hull reports a contact that is not there"


def test_fosm_run_with_an_exact_mesh() -> None:
    # A coarser ring than the nominal test's (384 triangles, not 3,328): the subject here is FOSM's
    # dispersed batch through the exact-mesh distance, whose cost grows with the triangle count
    # (84 s of the suite at load 18 with the fine ring; thousands of triangles are the test above's).
    n = 32
    case, _ = _ring_case(exact=True, n=n, m=2)
    f = engine_fosm(case)
    assert f.ok
    k = f.names.index("min_clearance_m")
    nominal = 0.7 * math.cos(math.pi / n) - 0.6
    # lateral CG dispersions tilt the bus in the ring: the mean stays near the nominal clearance
    assert f.result.mean[k] == pytest.approx(nominal, abs=0.02)
    assert f.result.mean[k] > 0.0 and np.isfinite(f.result.std[k])
