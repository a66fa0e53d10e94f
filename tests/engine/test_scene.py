"""The 3-D scene at the minimum envelope clearance (``sepengine.scene``, issue 15 item 4): the
witness points lie on the posed shapes they are reported on (within the tessellation bound), a
posed shape sits where its body's pose puts it in the case's own conventions, the tessellation
bounds hold on the true surfaces, and every tessellated primitive is a closed outward mesh of
about the right volume."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from sepengine import geometry as g
from sepengine import layout as L
from sepengine.analysis import AnalysisSpec, run_analysis
from sepengine.case import SeparationCase
from sepengine.examples import jeyakumar2006_envelopes
from sepengine.results import to_body_point
from sepengine.scene import ClearanceScene, clearance_scene, poses_at_minimum, row_mesh, segments_for


@pytest.fixture(scope="module")
def case() -> SeparationCase:
    return jeyakumar2006_envelopes()


@pytest.fixture(scope="module")
def report(case: SeparationCase) -> dict:
    return run_analysis(case, AnalysisSpec(history=False))


def point_mesh_distance(p: np.ndarray, verts: np.ndarray, faces: np.ndarray) -> float:
    """Distance from a point to a triangle mesh (the nearest triangle: the plane where p projects
    inside it, else the nearest of its edges)."""
    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    n = np.cross(b - a, c - a)
    nn = np.einsum("ij,ij->i", n, n)
    h = np.einsum("ij,ij->i", p - a, n) / nn
    q = p - h[:, None] * n
    inside = np.ones(len(a), dtype=bool)
    for u, v in ((a, b), (b, c), (c, a)):
        inside &= np.einsum("ij,ij->i", np.cross(v - u, q - u), n) >= 0.0
    plane = np.abs(h) * np.sqrt(nn)

    def seg(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        d = v - u
        t = np.clip(np.einsum("ij,ij->i", p - u, d) / np.einsum("ij,ij->i", d, d), 0.0, 1.0)
        return np.linalg.norm(p - (u + t[:, None] * d), axis=1)

    edges = np.minimum(np.minimum(seg(a, b), seg(b, c)), seg(c, a))
    return float(np.min(np.where(inside, plane, edges)))


def _shape(scene: ClearanceScene, body: str, name: str):  # type: ignore[no-untyped-def]
    sb = next(b for b in scene.bodies if b.body == body)
    return next(s for s in sb.shapes if s.name == name)


def test_point_mesh_distance_is_right_on_a_box() -> None:
    """The test's own distance, on closed forms: inside a face's prism, beside an edge, at a corner."""
    v, f = row_mesh(_row(g.BOX, (1.0, 2.0, 3.0)))[:2]
    assert point_mesh_distance(np.array([0.0, 0.0, 5.0]), v, f) == pytest.approx(2.0)
    assert point_mesh_distance(np.array([2.0, 3.0, 0.0]), v, f) == pytest.approx(math.hypot(1.0, 1.0))
    assert point_mesh_distance(np.array([2.0, 3.0, 4.0]), v, f) == pytest.approx(math.sqrt(3.0))
    assert point_mesh_distance(np.array([0.5, 0.0, 0.0]), v, f) == pytest.approx(0.5)  # inside: to the +x face


def test_witness_points_lie_on_their_shapes(case: SeparationCase, report: dict) -> None:
    scene = clearance_scene(report, case)
    env = report["metrics"]["envelope"]
    assert scene.frame == "CBI" and scene.unit == "m"
    assert scene.distance_m == env["min_clearance_m"] and scene.time_s == env["min_clearance_time_s"]
    assert [b.body for b in scene.bodies] == ["ongoing", "spent"]
    assert [s.name for s in scene.bodies[0].shapes] == [s.name for s in case.bodies.ongoing.envelope]
    assert [s.name for s in scene.bodies[1].shapes] == [s.name for s in case.bodies.spent.envelope]
    w = {b: np.array(scene.witness[b].point_m) for b in ("ongoing", "spent")}
    assert np.linalg.norm(w["ongoing"] - w["spent"]) == pytest.approx(abs(scene.distance_m), rel=1e-9)
    for body, other in (("ongoing", "spent"), ("spent", "ongoing")):
        s = _shape(scene, body, scene.witness[body].shape)
        v, f = np.array(s.vertices_m), np.array(s.faces)
        assert point_mesh_distance(w[body], v, f) <= s.tessellation_tolerance_m + 1e-9, (body, s.name)
        # ... and the other body's witness point is the clearance away from it, not on it
        assert point_mesh_distance(w[other], v, f) >= abs(scene.distance_m) - s.tessellation_tolerance_m - 1e-9


def test_a_posed_shape_sits_where_its_body_puts_it(case: SeparationCase, report: dict) -> None:
    """Posed vertices mapped back into each body's frame in the case's conventions (``to_body_point``:
    x, y from the geometric axis, station aft) are the shape as the case gives it - here at an
    attitude far from the run's, so that a wrong rotation or arm shows."""
    rep = copy.deepcopy(report)
    for body, angles, shift in (("ongoing", (20.0, 100.0, -35.0), (0.3, -0.2, 1.0)),
                                ("spent", (-40.0, 75.0, 60.0), (-0.5, 0.1, -2.0))):
        st = rep["min_clearance_state"][body]
        st.update(psi_deg=angles[0], theta_deg=angles[1], phi_deg=angles[2])
        for k, d in zip(("x_m", "y_m", "z_m"), shift):
            st[k] += d
    scene = clearance_scene(rep, case)
    from sepengine import batch

    params = batch.pack(case).params
    y = np.zeros((1, L.N_STATE))
    for b, body in enumerate(L.BODY_NAMES):
        st = rep["min_clearance_state"][body]
        y[0, 12 * b + L.X:12 * b + L.Z + 1] = (st["x_m"], st["y_m"], st["z_m"])
        y[0, 12 * b + L.PSI], y[0, 12 * b + L.THETA], y[0, 12 * b + L.PHI] = (
            np.radians(st["psi_deg"]), np.radians(st["theta_deg"]), np.radians(st["phi_deg"]))

    def in_body(body: int, pts: list) -> np.ndarray:
        p = np.array(pts)
        return to_body_point(p, np.repeat(y, len(p), axis=0), np.repeat(params, len(p), axis=0), body)

    box = case.bodies.ongoing.envelope[1]
    hx, hy, hz = box.half_extents()
    got = in_body(L.ONGOING, _shape(scene, "ongoing", box.name).vertices_m)
    want = np.array([[box.x_m + sx * hx, box.y_m + sy * hy, box.station_m - sz * hz]
                     for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    np.testing.assert_allclose(got, want, atol=1e-12)
    cone = case.bodies.spent.envelope[0]
    got = in_body(L.SPENT, _shape(scene, "spent", cone.name).vertices_m)
    r = np.hypot(got[:, 0] - cone.x_m, got[:, 1] - cone.y_m)
    fwd = np.isclose(got[:, 2], cone.station_from_m, atol=1e-12)
    aft = np.isclose(got[:, 2], cone.station_to_m, atol=1e-12)
    assert fwd.sum() + aft.sum() == len(got)  # every vertex on one of the two end planes
    on_axis = r < 1e-12  # the two cap centres
    assert on_axis.sum() == 2
    np.testing.assert_allclose(r[fwd & ~on_axis], cone.radius_from_m, atol=1e-12)
    np.testing.assert_allclose(r[aft & ~on_axis], cone.radius_to_m, atol=1e-12)
    # the pose reported for each body is the one its shapes were placed with
    sb = scene.bodies[L.SPENT]
    rot = np.array(sb.rotation_body_to_cbi)
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
    assert sb.cg_m == pytest.approx((rep["min_clearance_state"]["spent"]["x_m"],
                                     rep["min_clearance_state"]["spent"]["y_m"],
                                     rep["min_clearance_state"]["spent"]["z_m"]))


def test_the_side_view_and_the_scene_share_the_poses(case: SeparationCase, report: dict) -> None:
    """``plots.envelope_view`` draws with ``scene.poses_at_minimum``: the witness points it maps into
    the spent frame are the report's own ``witness_spent_frame_m``."""
    poses = poses_at_minimum(report, case)
    env = report["metrics"]["envelope"]
    for body in ("ongoing", "spent"):
        w = np.array([env["witness_cbi_m"][body][k] for k in ("x_m", "y_m", "z_m")])
        v = (w - poses.cg[L.SPENT]) @ poses.rot[L.SPENT] - poses.arm(L.SPENT)  # about the reference point
        ws = env["witness_spent_frame_m"][body]
        assert (v[0], v[1], -v[2]) == pytest.approx((ws["x_m"], ws["y_m"], ws["station_m"]), abs=1e-12)


def _row(kind: int, dims: tuple[float, ...]) -> np.ndarray:
    r = np.zeros(g.ROW_COLS)
    r[0] = kind
    r[4:13] = np.eye(3).reshape(9)
    r[13:13 + len(dims)] = dims
    return r


def _surface_points(kind: int, dims: tuple[float, ...], rng: np.random.Generator, k: int = 4000) -> np.ndarray:
    """Random points on a primitive's true surface (shape frame)."""
    th = rng.uniform(0.0, 2.0 * np.pi, k)
    u = rng.uniform(0.0, 1.0, k)
    if kind == g.SPHERE:
        d = rng.normal(size=(k, 3))
        return dims[0] * d / np.linalg.norm(d, axis=1)[:, None]
    if kind == g.CAPSULE:
        a, b = dims[0], dims[1]
        d = rng.normal(size=(k, 3))
        d = a * d / np.linalg.norm(d, axis=1)[:, None]
        d[:, 2] += np.where(d[:, 2] > 0.0, b, -b)
        side = np.stack([a * np.cos(th), a * np.sin(th), rng.uniform(-b, b, k)], axis=1)
        return np.concatenate([d, side])
    a, b = dims[0], dims[1]
    top = dims[2] if kind == g.FRUSTUM else a
    z = rng.uniform(-b, b, k)
    r = a + (top - a) * (z + b) / (2 * b)
    side = np.stack([r * np.cos(th), r * np.sin(th), z], axis=1)
    caps = [np.stack([rad * np.sqrt(u) * np.cos(th), rad * np.sqrt(u) * np.sin(th), np.full(k, zc)], axis=1)
            for rad, zc in ((a, -b), (top, b))]
    return np.concatenate([side, *caps])


CURVED = [(g.SPHERE, (0.8,)), (g.SPHERE, (0.01,)), (g.CAPSULE, (0.3, 0.7)), (g.CYLINDER, (1.0, 4.0)),
          (g.CYLINDER, (0.05, 0.2)), (g.FRUSTUM, (1.0, 0.45, 0.55)), (g.FRUSTUM, (0.0, 0.3, 0.4)),
          (g.FRUSTUM, (0.6, 0.3, 0.0))]


@pytest.mark.parametrize(("kind", "dims"), CURVED)
def test_the_tessellation_bound_holds_on_the_true_surface(kind: int, dims: tuple[float, ...]) -> None:
    v, f, tol = row_mesh(_row(kind, dims))
    assert 0.0 < tol <= 1e-3  # the default bound, met for these radii (below the segment cap)
    pts = _surface_points(kind, dims, np.random.default_rng(kind), k=100)
    dist = np.array([point_mesh_distance(p, v, f) for p in pts])
    assert dist.max() <= tol * (1 + 1e-9) + 1e-15
    assert dist.max() >= 0.2 * tol  # a bound, not a vacuous one


@pytest.mark.parametrize(("kind", "dims"), [*CURVED, (g.BOX, (0.1, 0.2, 0.3))])
def test_tessellated_primitives_are_closed_outward_meshes(kind: int, dims: tuple[float, ...]) -> None:
    v, f, tol = row_mesh(_row(kind, dims))
    edges: dict[tuple[int, int], int] = {}
    for tri in f:
        for i in range(3):
            e = (int(tri[i]), int(tri[(i + 1) % 3]))
            edges[e] = edges.get(e, 0) + 1
    # closed and consistently wound: every directed edge once, and its reverse once
    assert all(n == 1 for n in edges.values()) and all((j, i) in edges for i, j in edges)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    assert np.all(np.linalg.norm(np.cross(b - a, c - a), axis=1) > 0.0)  # no degenerate triangle
    vol = float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)  # > 0: outward
    r, h = dims[0], 2 * dims[1] if len(dims) > 1 else 0.0
    exact = {g.SPHERE: 4 / 3 * math.pi * r**3, g.CAPSULE: math.pi * r**2 * (h + 4 / 3 * r),
             g.CYLINDER: math.pi * r**2 * h, g.BOX: 8 * dims[0] * dims[1] * dims[2] if kind == g.BOX else 0.0,
             g.FRUSTUM: math.pi * h / 3 * (r**2 + r * dims[-1] + dims[-1] ** 2)}[kind]
    rmax = max(dims[0], dims[-1]) if kind == g.FRUSTUM else dims[0]
    assert exact * (1 - 3 * tol / rmax) <= vol <= exact * (1 + 1e-12)  # inscribed: never larger


def test_segments_meet_the_tolerance_within_the_caps() -> None:
    for r in (0.01, 0.2, 1.0, 3.0):
        n = segments_for(r)
        assert r * (1 - math.cos(math.pi / n)) <= 1e-3
        assert n == 24 or r * (1 - math.cos(math.pi / (n - 1))) > 1e-3  # the fewest that do
    assert segments_for(50.0) == 128


def test_meshes_are_drawn_as_given(case: SeparationCase, report: dict) -> None:
    """A mesh shape is its own vertices and faces (body axes about the reference point, posed), and
    says whether the kernel measures its hull or its triangles."""
    d = case.model_dump(mode="json")
    tet = {"vertices_m": [[0.0, 0.9, 12.0], [0.2, 0.9, 12.3], [-0.2, 0.9, 12.3], [0.0, 1.1, 12.2]],
           "faces": [[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]]}
    d["bodies"]["spent"]["envelope"] += [{"kind": "mesh", "name": "probe", **tet},
                                         {"kind": "mesh", "name": "probe_exact", "exact": True, **tet}]
    c2 = SeparationCase.model_validate(d)
    scene = clearance_scene(report, c2)  # the same poses: only the drawn shapes differ
    for name, measured in (("probe", "convex_hull"), ("probe_exact", "mesh")):
        s = _shape(scene, "spent", name)
        assert s.kind == "mesh" and s.measured_as == measured and s.tessellation_tolerance_m == 0.0
        assert [list(f) for f in s.faces] == tet["faces"]
        poses = poses_at_minimum(report, c2)
        want = poses.place(L.SPENT, np.array(tet["vertices_m"]) * [1.0, 1.0, -1.0])
        np.testing.assert_allclose(np.array(s.vertices_m), want, atol=1e-12)


def test_a_report_without_envelopes_has_no_scene(case: SeparationCase) -> None:
    from sepengine.examples import jeyakumar2006

    plain = jeyakumar2006()
    rep = run_analysis(plain, AnalysisSpec(history=False))
    with pytest.raises(ValueError, match="no minimum envelope clearance"):
        clearance_scene(rep, plain)
