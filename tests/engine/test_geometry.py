"""sepengine.geometry: signed distances between envelope shapes against closed forms, a duality
certificate, a library-free optimiser and (when installed) coal; the envelope union; meshes.

The reference helpers (closed-form supports and membership, the certificate, SLSQP and the
direction search) live in validation/geometry_reference.py, which also prints the docs' table.
"""

from __future__ import annotations

import math
import sys
from itertools import combinations_with_replacement
from pathlib import Path

import numpy as np
import pytest

from sepengine import geometry as g

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "validation"))
import geometry_reference as ref  # noqa: E402
from geometry_mesh import icosphere, torus  # noqa: E402

I3 = np.eye(3)
Z3 = np.zeros(3)
NOV = np.zeros((0, 3))
TOL = 1e-9  # the agreement target for primitives (m)


def row(kind, origin=(0.0, 0.0, 0.0), rotation=None, dims=(0.0,), verts=None):
    r = g.make_row(kind, origin, rotation, dims)
    g.finish_rows(r[None, :], verts)
    return r


def dist(a, b, pa=Z3, pb=Z3, ra=I3, rb=I3, va=NOV, vb=NOV):
    w = np.zeros((2, 3))
    d = g.shape_distance(a, va, ra, np.asarray(pa, float), b, vb, rb, np.asarray(pb, float), w)
    return d, w


def rot_x(t):
    c, s = math.cos(t), math.sin(t)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(t):
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


# -- the interface -------------------------------------------------------------------------------

def test_interface_constants_and_layout():
    assert (g.SPHERE, g.CAPSULE, g.CYLINDER, g.FRUSTUM, g.BOX, g.HULL) == (0, 1, 2, 3, 4, 5)
    assert g.ROW_COLS == 20
    r = g.make_row(g.BOX, (1, 2, 3), rot_x(0.3), (0.1, 0.2, 0.3))
    assert r[0] == g.BOX and list(r[1:4]) == [1, 2, 3]
    assert np.array_equal(r[4:13].reshape(3, 3), rot_x(0.3))
    assert list(r[13:16]) == [0.1, 0.2, 0.3] and r[17] == 0.0
    g.finish_rows(r[None, :])
    assert r[17] == pytest.approx(math.sqrt(0.01 + 0.04 + 0.09))


@pytest.mark.parametrize("kind,dims", [(g.SPHERE, (0.3,)), (g.CAPSULE, (0.2, 0.5)), (g.CYLINDER, (0.4, 0.3)),
                                       (g.FRUSTUM, (0.5, 0.4, 0.1)), (g.FRUSTUM, (0.0, 0.4, 0.6)),
                                       (g.BOX, (0.1, 0.2, 0.3))])
def test_bounding_radius_holds_the_shape(kind, dims):
    r = row(kind, dims=dims)
    rng = np.random.default_rng(0)
    for n in rng.normal(size=(200, 3)):
        n /= np.linalg.norm(n)
        assert ref.support_value(r, NOV, I3, Z3, n) <= r[17] + 1e-12


def test_check_rows_names_the_problems():
    bad = np.array([g.make_row(g.BOX, dims=(0.1, -1, 0.2)), g.make_row(g.SPHERE, rotation=2 * I3, dims=(1,)),
                    g.make_row(g.HULL, dims=(0, 10))])
    problems = g.check_rows(bad, np.zeros((4, 3)))
    assert any("row 0 (box)" in p for p in problems)
    assert any("row 1" in p and "rotation" in p for p in problems)
    assert any("row 2 (hull)" in p for p in problems)
    with pytest.raises(ValueError):
        g.finish_rows(bad, np.zeros((4, 3)))


# -- closed forms --------------------------------------------------------------------------------

@pytest.mark.parametrize("gap", [0.25, 1e-3, 1e-9, 0.0, -1e-3, -0.05])
def test_coaxial_cylinders_axial_gap(gap):
    """End face on end face (parallel faces): the distance is the axial gap; a small axial overlap
    is the depth (the radial way out is longer)."""
    a = row(g.CYLINDER, dims=(1.0, 0.5))
    b = row(g.CYLINDER, dims=(0.4, 0.3))
    d, w = dist(a, b, pb=(0, 0, 0.5 + 0.3 + gap))
    assert d == pytest.approx(gap, abs=TOL)
    assert np.linalg.norm(w[1] - w[0]) == pytest.approx(abs(d), abs=TOL)


@pytest.mark.parametrize("gap", [0.3, 1e-4, 0.0, -0.02])
def test_parallel_cylinders_radial_gap(gap):
    """Side by side, axes parallel (the contact is a line): gap = axis distance - radii."""
    a = row(g.CYLINDER, dims=(0.5, 1.0))
    b = row(g.CYLINDER, dims=(0.25, 0.6))
    R = rot_x(0.4) @ rot_y(-0.7)  # a common rotation of both: invariance too
    d, _ = dist(a, b, ra=R, rb=R, pb=R @ np.array([0.75 + gap, 0.0, 0.1]))
    # exactly touching along a line of two curved sides, GJK stalls at ~1e-8 m (docs/validation.md:
    # the support's tie between a cylinder's two ends brings no new point); 1e-9 m elsewhere
    assert d == pytest.approx(gap, abs=TOL if gap else 2e-8)


def test_nested_coaxial_cylinders_depth():
    """A thin long cylinder through a short wide one, coaxial: the least way out is sideways,
    depth = rA + rB (not the axial hA + hB)."""
    a = row(g.CYLINDER, dims=(1.0, 0.5))
    b = row(g.CYLINDER, dims=(0.2, 2.0))
    d, w = dist(a, b, pb=(0.0, 0.0, 0.3))
    assert d == pytest.approx(-(1.0 + 0.2), abs=TOL)
    # and with the radii the other way round the axial way out (hA + hB) is shorter
    c = row(g.CYLINDER, dims=(3.0, 0.2))
    d2, _ = dist(a, c, pb=(0.0, 0.0, 0.1))
    assert d2 == pytest.approx(-min(1.0 + 3.0, 0.5 + 0.2 - 0.1), abs=TOL)


@pytest.mark.parametrize("centre,expected", [
    ((2.0, 0.0, 0.0), 1.0 - 0.5),                                 # face region
    ((0.3, 2.6, -1.0), 0.6 - 0.5),                                # face region (y face)
    ((2.0, 3.0, 0.0), math.sqrt(1 + 1) - 0.5),                    # edge region
    ((2.0, 3.0, 4.0), math.sqrt(3) - 0.5),                        # corner region
    ((1.2, 2.0, 3.0), math.sqrt(0.04) - 0.5),                     # corner, overlapping the sphere
    ((0.5, 0.0, 0.0), -(0.5 + 0.5)),                              # centre inside: nearest face + r
])
def test_sphere_box_regions(centre, expected):
    box = row(g.BOX, dims=(1.0, 2.0, 3.0))
    sph = row(g.SPHERE, dims=(0.5,))
    R = rot_x(1.1) @ rot_y(0.3)
    t = np.array([0.3, -2.0, 5.0])
    d, w = dist(box, sph, ra=R, rb=R, pa=t, pb=R @ np.array(centre) + t)
    assert d == pytest.approx(expected, abs=TOL)
    assert np.linalg.norm(w[1] - w[0]) == pytest.approx(abs(expected), abs=TOL)


def test_cone_cylinder_worked_by_hand():
    """Cone: base radius 1 at z = -1, apex at z = +1.  Cylinder r = 0.5, half-length 0.5, axis
    parallel, centre at x = 2.  In the xz half-plane the cone's side is the line 2x + z = 1 with
    unit outward normal (2, 1)/sqrt(5); the cylinder's nearest point is its bottom rim point
    (1.5, 0, -0.5), at (2 * 1.5 - 0.5 - 1)/sqrt(5) = 1.5/sqrt(5), whose foot (0.9, 0, -0.8) is on
    the side.  No other point of the cylinder is nearer: its distance to the cone grows with the
    distance from the axis, least at y = 0."""
    cone = row(g.FRUSTUM, dims=(1.0, 1.0, 0.0))
    cyl = row(g.CYLINDER, dims=(0.5, 0.5))
    d, w = dist(cone, cyl, pb=(2.0, 0.0, 0.0))
    assert d == pytest.approx(1.5 / math.sqrt(5), abs=TOL)
    assert w[0] == pytest.approx([0.9, 0.0, -0.8], abs=1e-6)
    assert w[1] == pytest.approx([1.5, 0.0, -0.5], abs=1e-6)
    # the same cone turned over (apex down, given as a = 0, c = 1) mirrors the answer
    cone2 = row(g.FRUSTUM, dims=(0.0, 1.0, 1.0))
    d2, _ = dist(cone2, cyl, pb=(2.0, 0.0, 0.0))
    assert d2 == pytest.approx(d, abs=TOL)


def test_frustum_with_equal_radii_is_the_cylinder():
    rng = np.random.default_rng(5)
    f = row(g.FRUSTUM, dims=(0.4, 0.3, 0.4))
    c = row(g.CYLINDER, dims=(0.4, 0.3))
    other = row(g.BOX, dims=(0.2, 0.1, 0.3))
    for _ in range(20):
        R = ref.random_rotation(rng)
        p = rng.uniform(-1, 1, 3)
        assert dist(f, other, rb=R, pb=p)[0] == pytest.approx(dist(c, other, rb=R, pb=p)[0], abs=TOL)


def test_box_face_on_box_face_offset():
    """Parallel faces, laterally offset: the gap; witness points on the overlap of the faces."""
    a = row(g.BOX, dims=(1.0, 1.0, 1.0))
    b = row(g.BOX, dims=(0.5, 0.5, 0.5))
    d, w = dist(a, b, pb=(0.7, 0.4, 1.5 + 0.01))
    assert d == pytest.approx(0.01, abs=TOL)
    assert w[0][2] == pytest.approx(1.0) and w[1][2] == pytest.approx(1.01)
    assert 0.2 - 1e-9 <= w[0][0] <= 1.0 + 1e-9 and -0.1 - 1e-9 <= w[0][1] <= 0.9 + 1e-9


def _segment_distance(p1, q1, p2, q2):
    """Closest points of two segments (Ericson 5.1.9), independent of the module."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e, f = d1 @ d1, d2 @ d2, d2 @ r
    c = d1 @ r
    b = d1 @ d2
    den = a * e - b * b
    s = np.clip((b * f - c * e) / den, 0, 1) if den > 1e-300 else 0.0
    t = (b * s + f) / e
    if t < 0:
        t, s = 0.0, np.clip(-c / a, 0, 1)
    elif t > 1:
        t, s = 1.0, np.clip((b - c) / a, 0, 1)
    return float(np.linalg.norm(p1 + d1 * s - (p2 + d2 * t)))


def test_capsule_capsule_against_segment_closed_form():
    rng = np.random.default_rng(11)
    for _ in range(60):
        ra, rb = rng.uniform(0.05, 0.4, 2)
        ha, hb = rng.uniform(0.1, 1.0, 2)
        Ra, Rb = ref.random_rotation(rng), ref.random_rotation(rng)
        pa, pb = rng.uniform(-1, 1, 3), rng.uniform(-1, 1, 3)
        a = row(g.CAPSULE, dims=(ra, ha))
        b = row(g.CAPSULE, dims=(rb, hb))
        d, _ = dist(a, b, ra=Ra, rb=Rb, pa=pa, pb=pb)
        sd = _segment_distance(pa - Ra[:, 2] * ha, pa + Ra[:, 2] * ha, pb - Rb[:, 2] * hb, pb + Rb[:, 2] * hb)
        if sd > 1e-9:  # cores apart: the signed distance is exactly that of the segments minus the radii
            assert d == pytest.approx(sd - ra - rb, abs=TOL)


@pytest.mark.parametrize("offset", [(1.5, 0.0, 0.0), (0.3, 0.4, -0.2), (0.0, 0.0, 0.0)])
def test_sphere_sphere_penetration(offset):
    a = row(g.SPHERE, dims=(1.0,))
    b = row(g.SPHERE, dims=(0.7,))
    d, w = dist(a, b, pb=offset)
    assert d == pytest.approx(np.linalg.norm(offset) - 1.7, abs=TOL)
    assert np.linalg.norm(w[0]) == pytest.approx(1.0, abs=TOL)           # on A's surface
    assert np.linalg.norm(w[1] - offset) == pytest.approx(0.7, abs=TOL)  # on B's
    assert np.linalg.norm(w[1] - w[0]) == pytest.approx(abs(d), abs=TOL)


@pytest.mark.parametrize("offset", [(1.2, 0.3, -0.1), (0.1, 0.05, 0.0), (0.0, 0.0, 0.0), (0.0, 1.4, 0.2)])
def test_box_box_penetration(offset):
    """Aligned boxes (then both turned by one rotation): depth = least per-axis overlap."""
    ha = np.array([1.0, 0.8, 0.6])
    hb = np.array([0.5, 0.7, 0.3])
    a = row(g.BOX, dims=tuple(ha))
    b = row(g.BOX, dims=tuple(hb))
    expected = -float(np.min(ha + hb - np.abs(offset)))
    R = rot_y(0.9) @ rot_x(-0.4)
    d, w = dist(a, b, ra=R, rb=R, pb=R @ np.array(offset))
    assert d == pytest.approx(expected, abs=TOL)
    assert np.linalg.norm(w[1] - w[0]) == pytest.approx(abs(d), abs=TOL)


def test_deep_penetration_and_degenerate_cores():
    # crossing capsules (segments meet: the depth is the sum of radii)
    a = row(g.CAPSULE, dims=(0.2, 1.0))
    b = row(g.CAPSULE, rotation=rot_x(math.pi / 2), dims=(0.3, 1.0))
    d, w = dist(a, b)
    assert d == pytest.approx(-0.5, abs=TOL)
    assert np.linalg.norm(w[1] - w[0]) == pytest.approx(0.5, abs=TOL)
    # a sphere centred on a capsule's segment
    d, _ = dist(a, row(g.SPHERE, dims=(0.1,)), pb=(0, 0, 0.5))
    assert d == pytest.approx(-0.3, abs=TOL)
    # a small box deep inside a big one: the least way out
    d, _ = dist(row(g.BOX, dims=(2.0, 3.0, 4.0)), row(g.BOX, dims=(0.1, 0.1, 0.1)), pb=(1.5, 0.0, 0.0))
    assert d == pytest.approx(-(0.5 + 0.1), abs=TOL)


def test_touching_shapes():
    box = row(g.BOX, dims=(1.0, 1.0, 1.0))
    d, _ = dist(box, box, pb=(2.0, 0.3, -0.4))
    assert abs(d) <= 1e-12
    d, _ = dist(box, row(g.SPHERE, dims=(0.5,)), pb=(1.5, 0.0, 0.0))
    assert abs(d) <= 1e-12


def test_hull_of_box_vertices_is_the_box():
    rng = np.random.default_rng(2)
    h = np.array([0.3, 0.2, 0.5])
    verts = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
    hull = row(g.HULL, dims=(0, 8), verts=verts)
    box = row(g.BOX, dims=tuple(h))
    other = row(g.CYLINDER, dims=(0.2, 0.4))
    for _ in range(30):
        R = ref.random_rotation(rng)
        p = rng.uniform(-1, 1, 3)
        dh, _ = dist(hull, other, rb=R, pb=p, va=verts)
        db, _ = dist(box, other, rb=R, pb=p)
        assert dh == pytest.approx(db, abs=TOL)


# -- every pair of kinds: certificate, symmetry, witnesses, invariance ---------------------------

PAIRS = list(combinations_with_replacement(ref.KINDS, 2))


@pytest.mark.parametrize("ka,kb", PAIRS, ids=[f"{g.KIND_NAMES[a]}-{g.KIND_NAMES[b]}" for a, b in PAIRS])
def test_random_poses_certificate_symmetry_invariance(ka, kb):
    """On random poses (some overlapping): the duality certificate of validation/geometry_reference
    (witnesses in the shapes, supporting planes) within 1e-9 m; d(A, B) = d(B, A) with the witnesses
    swapped; the same under a common rigid motion."""
    rng = np.random.default_rng(100 + 7 * ka + kb)
    w = np.zeros((2, 3))
    w2 = np.zeros((2, 3))
    for i in range(25):
        case = ref.random_case(rng, ka, kb, bool(i % 2))
        row_a, va, r_a, p_a, row_b, vb, r_b, p_b = case
        d = g.shape_distance(*case, w)
        assert ref.certificate_gap(*case, d, w) <= TOL, (i, d)
        assert np.linalg.norm(w[1] - w[0]) == pytest.approx(abs(d), abs=TOL)
        ds = g.shape_distance(row_b, vb, r_b, p_b, row_a, va, r_a, p_a, w2)
        assert ds == pytest.approx(d, abs=TOL)
        if d > 1e-6:  # witnesses are unique apart from flat contacts; compare the gap vector
            assert np.linalg.norm(w2[0] - w2[1]) == pytest.approx(abs(d), abs=TOL)
        Q = ref.random_rotation(rng)
        t = rng.uniform(-3, 3, 3)
        dm = g.shape_distance(row_a, va, Q @ r_a, Q @ p_a + t, row_b, vb, Q @ r_b, Q @ p_b + t, w2)
        assert dm == pytest.approx(d, abs=TOL)


@pytest.mark.parametrize("ka,kb", [(g.CYLINDER, g.CYLINDER), (g.FRUSTUM, g.BOX), (g.CAPSULE, g.FRUSTUM),
                                   (g.CYLINDER, g.HULL), (g.FRUSTUM, g.FRUSTUM)],
                         ids=lambda k: g.KIND_NAMES[k] if isinstance(k, int) else str(k))
def test_random_poses_against_the_optimiser(ka, kb):
    """Against a library-free method: SLSQP on the closed-form membership inequalities (apart), a
    direction search over h_A(n) + h_B(-n) (overlapping); curved kinds, where GJK is iterative."""
    rng = np.random.default_rng(7 + ka * 10 + kb)
    w = np.zeros((2, 3))
    n_apart = n_over = 0
    while n_apart < 4 or n_over < 1:
        case = ref.random_case(rng, ka, kb, False)
        d = g.shape_distance(*case, w)
        if d > 0 and n_apart < 4:
            n_apart += 1
            assert d == pytest.approx(ref.slsqp_distance(*case), abs=TOL)
        elif d < -1e-3 and n_over < 1:
            n_over += 1
            assert d == pytest.approx(-ref.direction_depth(*case, n_dirs=1500), abs=1e-7)


def test_random_poses_against_coal():
    """coal (hpp-fcl) where it has the shape (no frustum with two radii): apart, within 1e-9 m
    for all but the rare coal miss; each disagreement is settled by the optimiser in our favour."""
    pytest.importorskip("coal")
    rng = np.random.default_rng(21)
    w = np.zeros((2, 3))
    agree = total = 0
    for ka, kb in PAIRS:
        for i in range(6):
            case = ref.random_case(rng, ka, kb, True)
            d = g.shape_distance(*case, w)
            dc = ref.coal_distance(*case)
            if dc is None or d <= 0:
                continue
            total += 1
            if abs(d - dc) <= TOL:
                agree += 1
            else:
                assert d == pytest.approx(ref.slsqp_distance(*case), abs=TOL)
    assert total > 60 and agree >= 0.9 * total


# -- the union of shapes -------------------------------------------------------------------------

def test_envelope_distance_is_the_least_pair_and_culls():
    rng = np.random.default_rng(4)
    va: list[np.ndarray] = []
    vb: list[np.ndarray] = []
    kinds = [g.CYLINDER, g.FRUSTUM, g.BOX, g.SPHERE, g.HULL]
    rows_a = np.array([ref.random_row(rng, k, va) for k in kinds])
    rows_b = np.array([ref.random_row(rng, k, vb) for k in kinds[::-1]])
    verts_a, verts_b = np.concatenate(va), np.concatenate(vb)
    g.finish_rows(rows_a, verts_a)
    g.finish_rows(rows_b, verts_b)
    w = np.zeros((2, 3))
    wp = np.zeros((2, 3))
    for _ in range(30):
        r_a, p_a = ref.random_pose(rng, 1.5)
        r_b, p_b = ref.random_pose(rng, 1.5)
        d, i, j = g.envelope_distance(rows_a, verts_a, r_a, p_a, rows_b, verts_b, r_b, p_b, w)
        brute = [[g.shape_distance(rows_a[x], verts_a, r_a, p_a, rows_b[y], verts_b, r_b, p_b, wp)
                  for y in range(len(rows_b))] for x in range(len(rows_a))]
        assert d == pytest.approx(np.min(brute), abs=1e-12)
        assert brute[i][j] == pytest.approx(d, abs=1e-12)
        g.shape_distance(rows_a[i], verts_a, r_a, p_a, rows_b[j], verts_b, r_b, p_b, wp)
        assert np.allclose(w, wp, atol=1e-12)
        ws = np.empty(g.workspace_size(len(rows_a), len(rows_b)))
        assert g.envelope_distance_ws(rows_a, verts_a, r_a, p_a, rows_b, verts_b, r_b, p_b, w, ws)[0] == d


def test_envelope_shapes_of_one_body_do_not_collide():
    """Two overlapping shapes on one body, the other body far: the distance is between bodies."""
    a = np.array([row(g.CYLINDER, dims=(1.0, 1.0)), row(g.BOX, (0.5, 0, 0), dims=(1.0, 0.2, 0.2))])
    b = np.array([row(g.SPHERE, dims=(0.5,))])
    w = np.zeros((2, 3))
    d, i, j = g.envelope_distance(a, NOV, I3, Z3, b, NOV, I3, np.array([4.0, 0, 0]), w)
    assert (d, i, j) == (pytest.approx(4.0 - 1.5 - 0.5), 1, 0)
    assert g.envelope_distance(a, NOV, I3, Z3, b[:0], NOV, I3, Z3, w) == (np.inf, -1, -1)


# -- meshes --------------------------------------------------------------------------------------

def _cube_mesh():
    v = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=float)
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return v, f


def test_mesh_checks_closed_cube_is_fine():
    v, f = _cube_mesh()
    assert g.mesh_checks(v, f, require_closed=True) == []
    assert g.mesh_topology(f)["closed"]


def test_mesh_checks_report_each_problem():
    v, f = _cube_mesh()
    assert any("out of range" in p and "faces[2]" in p for p in g.mesh_checks(v, np.vstack([f[:2], [[0, 1, 99]], f[3:]])))
    assert any("degenerate" in p for p in g.mesh_checks(v, np.vstack([f, [[0, 0, 1]]])))
    v2 = np.vstack([v, [0.0, 0.0, 0.5]])  # a zero-area sliver: three collinear points
    assert any("zero area" in p for p in g.mesh_checks(v2, np.vstack([f, [[0, 8, 1]]])))
    open_f = f[:-1]
    assert g.mesh_checks(v, open_f) == []  # open meshes are accepted unless closed is required
    assert any("open" in p for p in g.mesh_checks(v, open_f, require_closed=True))
    flipped = f.copy()
    flipped[0] = flipped[0][::-1]
    assert any("orientation" in p for p in g.mesh_checks(v, flipped, require_closed=True))
    assert any("limit" in p for p in g.mesh_checks(v, f, max_triangles=10))
    assert any("non-finite" in p for p in g.mesh_checks(np.vstack([v[:-1], [np.nan, 0, 0]]), f))
    assert any("coplanar" in p for p in g.mesh_checks(v * [1, 1, 0], f))
    assert any("vertices" in p for p in g.mesh_checks(v[:, :2], f))


def test_mesh_distance_convex_mesh_equals_its_hull():
    """On a convex mesh (icosphere, 1,280 triangles) the exact per-triangle distance equals the
    HULL row's; inside the mesh the sign is negative."""
    v, f = icosphere(3)
    mesh = g.prepare_mesh(v, f)
    hv = g.mesh_hull_vertices(v)
    hull = row(g.HULL, dims=(0, len(hv)), verts=hv)
    rng = np.random.default_rng(8)
    w = np.zeros((2, 3))
    for kind, dims in ((g.BOX, (0.2, 0.1, 0.3)), (g.CYLINDER, (0.2, 0.2)), (g.SPHERE, (0.2,)), (g.CAPSULE, (0.1, 0.3))):
        b = row(kind, dims=dims)
        for _ in range(5):
            R = ref.random_rotation(rng)
            n = rng.normal(size=3)
            p = n / np.linalg.norm(n) * rng.uniform(1.5, 2.0)
            d, t = g.mesh_distance(*mesh, g.make_row(g.HULL), I3, Z3, b, NOV, R, p, w)
            assert d == pytest.approx(dist(hull, b, rb=R, pb=p, va=hv)[0], abs=TOL)
            assert np.linalg.norm(w[1] - w[0]) == pytest.approx(d, abs=TOL)
        d, _ = g.mesh_distance(*mesh, g.make_row(g.HULL), I3, Z3, b, NOV, I3, Z3, w)
        assert d < 0  # wholly inside the closed mesh
    d, _ = g.mesh_distance(*mesh, g.make_row(g.HULL), I3, Z3, row(g.BOX, dims=(0.5, 0.5, 0.5)), NOV, I3,
                           np.array([1.0, 0, 0]), w)
    assert d < 0  # across the surface


def test_mesh_distance_non_convex_torus():
    """A sphere in the hole of a torus (R = 1, r = 0.3) is apart from it, though inside its hull."""
    v, f = torus(24, 24)
    mesh = g.prepare_mesh(v, f)
    w = np.zeros((2, 3))
    s = row(g.SPHERE, dims=(0.2,))
    d, _ = g.mesh_distance(*mesh, g.make_row(g.HULL), I3, Z3, s, NOV, I3, Z3, w)
    inner = np.linalg.norm(v[:, :2], axis=1).min()  # the facets' inner radius is below 0.7
    assert 0.0 < d <= inner - 0.2 + 1e-12 and d > 0.4
    hv = g.mesh_hull_vertices(v)
    assert dist(row(g.HULL, dims=(0, len(hv)), verts=hv), s, va=hv)[0] < 0  # the hull is conservative
