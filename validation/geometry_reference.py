"""Independent checks of sepengine.geometry (issue 15 item 5): coal (hpp-fcl) on random poses,
and a duality certificate that needs no library.

    PYTHONPATH=$PWD python validation/geometry_reference.py [--n 200] [--seed 1]

prints, per pair of kinds, the largest difference of our signed distance from coal's and the
largest certificate gap, as the markdown table of docs/validation.md (geometry section).

The certificate.  For separated convex A, B with our witness points pA, pB and n = (pB - pA)/d:
if pA lies in A, pB in B (membership by the closed-form inequalities below, not by our support
functions) and the plane through pA normal to n supports A (h_A(n) = n.pA) and the plane through
pB supports B (h_B(-n) = -n.pB), then every x in A and y in B have |y - x| >= n.(y - x) >= d, and
|pB - pA| = d is attained: d is the distance.  The gap max(h_A(n) - n.pA, h_B(-n) + n.pB,
membership violations) bounds the error of d.  For overlapping shapes with depth p and normal n the
sum h_A(n) + h_B(-n) must equal p (B moved by p n touches A); that it is the *least* such
translation is checked against coal.
"""

from __future__ import annotations

import argparse
import math
import sys
from itertools import combinations_with_replacement

import numpy as np

from sepengine import geometry as g

KINDS = (g.SPHERE, g.CAPSULE, g.CYLINDER, g.FRUSTUM, g.BOX, g.HULL)


# -- random shapes and poses --------------------------------------------------------------------

def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def random_hull_vertices(rng: np.random.Generator, n: int = 12) -> np.ndarray:
    """Vertices of a random convex polytope (all of them on its hull: points on an ellipsoid)."""
    from scipy.spatial import ConvexHull
    p = rng.normal(size=(n, 3))
    p /= np.linalg.norm(p, axis=1)[:, None]
    p *= rng.uniform(0.2, 0.8, size=3)
    return p[ConvexHull(p).vertices]


def random_row(rng: np.random.Generator, kind: int, verts: list[np.ndarray], frustum_cone: bool = False) -> np.ndarray:
    """A shape of the kind with random dimensions (0.1-1 m), origin and rotation in its body frame."""
    o = rng.uniform(-0.5, 0.5, size=3)
    R = random_rotation(rng)
    u = rng.uniform(0.1, 1.0, size=3)
    if kind == g.SPHERE:
        dims = (u[0],)
    elif kind in (g.CAPSULE, g.CYLINDER):
        dims = (u[0], u[1])
    elif kind == g.FRUSTUM:
        dims = (u[0], u[1], 0.0 if frustum_cone else u[2])
    elif kind == g.BOX:
        dims = tuple(u)
    else:
        v = random_hull_vertices(rng)
        start = sum(len(x) for x in verts)
        verts.append(v)
        dims = (start, len(v))
    return g.make_row(kind, o, R, dims)


def random_pose(rng: np.random.Generator, spread_m: float) -> tuple[np.ndarray, np.ndarray]:
    return random_rotation(rng), rng.uniform(-spread_m, spread_m, size=3)


# -- coal ----------------------------------------------------------------------------------------

def coal_geometry(row: np.ndarray, verts: np.ndarray):
    """The coal shape of a row and its shape-frame -> body-frame transform (R, o); None if coal
    has no such shape (a frustum with two radii > 0)."""
    import coal
    kind = int(row[0])
    a, b, c = row[13:16]
    if kind == g.SPHERE:
        shape = coal.Sphere(a)
    elif kind == g.CAPSULE:
        shape = coal.Capsule(a, 2 * b)
    elif kind == g.CYLINDER:
        shape = coal.Cylinder(a, 2 * b)
    elif kind == g.FRUSTUM:
        if c == 0.0:
            shape = coal.Cone(a, 2 * b)            # coal: base radius at -lz/2, apex at +lz/2
        elif a == 0.0:
            shape = coal.Cone(c, 2 * b)            # apex at -b: turned over below
        else:
            return None
    elif kind == g.BOX:
        shape = coal.Box(2 * a, 2 * b, 2 * c)
    else:
        v = verts[int(a):int(a) + int(b)]
        pts = coal.StdVec_Vec3s()
        for x in v:
            pts.append(np.asarray(x, dtype=float))
        shape = coal.Convex.convexHull(pts, False, "")
    R = row[4:13].reshape(3, 3).copy()
    if kind == g.FRUSTUM and row[13] == 0.0:
        R = R @ np.diag([1.0, -1.0, -1.0])
    return shape, R, row[1:4].copy()


def coal_distance(row_a, verts_a, r_a, p_a, row_b, verts_b, r_b, p_b) -> float | None:
    import coal
    ga = coal_geometry(row_a, verts_a)
    gb = coal_geometry(row_b, verts_b)
    if ga is None or gb is None:
        return None
    req = coal.DistanceRequest()
    req.enable_signed_distance = True
    req.gjk_tolerance = 1e-14
    req.epa_tolerance = 1e-14
    req.gjk_max_iterations = 2000
    req.epa_max_iterations = 2000
    res = coal.DistanceResult()
    ta = coal.Transform3s(r_a @ ga[1], r_a @ ga[2] + p_a)
    tb = coal.Transform3s(r_b @ gb[1], r_b @ gb[2] + p_b)
    return float(coal.distance(ga[0], ta, gb[0], tb, req, res))


# -- closed-form support and membership (independent of sepengine.geometry) -----------------------

def _local(row, r, p):
    """Shape-frame -> common rotation and origin."""
    Q = r @ row[4:13].reshape(3, 3)
    return Q, r @ row[1:4] + p


def support_value(row, verts, r, p, n) -> float:
    """h(n) = max over the shape of n.x, by closed forms per kind (margins included)."""
    Q, t = _local(row, r, p)
    d = Q.T @ n
    kind = int(row[0])
    a, b, c = row[13:16]
    rxy = math.hypot(d[0], d[1])
    if kind == g.SPHERE:
        h = a * np.linalg.norm(d)
    elif kind == g.CAPSULE:
        h = b * abs(d[2]) + a * np.linalg.norm(d)
    elif kind == g.CYLINDER:
        h = b * abs(d[2]) + a * rxy
    elif kind == g.FRUSTUM:
        h = max(-b * d[2] + a * rxy, b * d[2] + c * rxy)
    elif kind == g.BOX:
        h = a * abs(d[0]) + b * abs(d[1]) + c * abs(d[2])
    else:
        v = verts[int(a):int(a) + int(b)]
        h = float((v @ d).max())
    return float(h + n @ t)


def membership_violation(row, verts, r, p, x) -> float:
    """How far (m, roughly) x is outside the shape; <= 0 inside."""
    Q, t = _local(row, r, p)
    y = Q.T @ (np.asarray(x) - t)
    kind = int(row[0])
    a, b, c = row[13:16]
    rxy = math.hypot(y[0], y[1])
    if kind == g.SPHERE:
        return float(np.linalg.norm(y) - a)
    if kind == g.CAPSULE:
        zc = min(max(y[2], -b), b)
        return float(math.hypot(rxy, y[2] - zc) - a)
    if kind == g.CYLINDER:
        return float(max(rxy - a, abs(y[2]) - b))
    if kind == g.FRUSTUM:
        radius = a + (c - a) * (y[2] + b) / (2 * b)
        slope = math.hypot(1.0, (c - a) / (2 * b))
        return float(max((rxy - radius) / slope, abs(y[2]) - b))
    if kind == g.BOX:
        return float(max(abs(y[0]) - a, abs(y[1]) - b, abs(y[2]) - c))
    from scipy.spatial import ConvexHull
    v = verts[int(a):int(a) + int(b)]
    eq = ConvexHull(v).equations  # unit outward normals . y + offset <= 0 inside
    return float((eq[:, :3] @ y + eq[:, 3]).max())


def certificate_gap(row_a, verts_a, r_a, p_a, row_b, verts_b, r_b, p_b, d, witness) -> float:
    """An upper bound on |d - true signed distance| from the duality certificate (see module doc);
    for overlaps only the 'B moved by |d| n touches A' half."""
    pa, pb = witness
    gap = max(membership_violation(row_a, verts_a, r_a, p_a, pa), membership_violation(row_b, verts_b, r_b, p_b, pb), 0.0)
    e = pb - pa
    gap = max(gap, abs(np.linalg.norm(e) - abs(d)))
    if abs(d) < 1e-12:
        return gap
    n = e / np.linalg.norm(e) if d > 0 else -e / np.linalg.norm(e)
    ha = support_value(row_a, verts_a, r_a, p_a, n)
    hb = support_value(row_b, verts_b, r_b, p_b, -n)
    if d > 0:
        # the planes through pA and pB normal to n support A and B
        gap = max(gap, ha - n @ pa, hb + n @ pb)
    else:
        gap = max(gap, abs(ha + hb - (-d)))
    return float(gap)


# -- a third, library-free method: the primal problem by SLSQP, the dual by direction search --------

def _constraints(row, verts, r, p, offset):
    """SLSQP inequality constraints (>= 0) for 'point z[offset:offset+3] (and, for a capsule, the
    segment parameter z[offset+3]) lies in the shape', smooth per kind."""
    Q, t = _local(row, r, p)
    kind = int(row[0])
    a, b, c = row[13:16]

    def loc(z):
        return Q.T @ (z[offset:offset + 3] - t)

    cons = []
    if kind == g.SPHERE:
        cons.append(lambda z: a * a - loc(z) @ loc(z))
    elif kind == g.CAPSULE:
        def f(z):
            y = loc(z)
            s = z[offset + 3]
            return a * a - (y[0] ** 2 + y[1] ** 2 + (y[2] - s) ** 2)
        cons += [f, lambda z: b * b - z[offset + 3] ** 2]
    elif kind == g.CYLINDER:
        cons += [lambda z: a * a - loc(z)[0] ** 2 - loc(z)[1] ** 2, lambda z: b * b - loc(z)[2] ** 2]
    elif kind == g.FRUSTUM:
        def radius(y):
            return a + (c - a) * (y[2] + b) / (2 * b)
        cons += [lambda z: radius(loc(z)) ** 2 - loc(z)[0] ** 2 - loc(z)[1] ** 2,
                 lambda z: b * b - loc(z)[2] ** 2]
    elif kind == g.BOX:
        for i, h in enumerate((a, b, c)):
            cons += [lambda z, i=i, h=h: h - loc(z)[i], lambda z, i=i, h=h: h + loc(z)[i]]
    else:
        from scipy.spatial import ConvexHull
        eq = ConvexHull(verts[int(a):int(a) + int(b)]).equations
        cons.append(lambda z: -(eq[:, :3] @ loc(z) + eq[:, 3]))
    return [{"type": "ineq", "fun": f} for f in cons]


def slsqp_distance(row_a, verts_a, r_a, p_a, row_b, verts_b, r_b, p_b) -> float:
    """min |x - y| over x in A, y in B by SLSQP on the closed-form inequalities (separated shapes
    only: for overlapping ones it returns 0)."""
    from scipy.optimize import minimize
    _, ta = _local(row_a, r_a, p_a)
    _, tb = _local(row_b, r_b, p_b)
    z0 = np.concatenate([ta, [0.0], tb, [0.0]])
    cons = _constraints(row_a, verts_a, r_a, p_a, 0) + _constraints(row_b, verts_b, r_b, p_b, 4)

    def obj(z):
        e = z[0:3] - z[4:7]
        return e @ e

    def jac(z):
        e = z[0:3] - z[4:7]
        return np.concatenate([2 * e, [0.0], -2 * e, [0.0]])

    best = np.inf
    x = z0
    for _ in range(3):  # restarts from the last optimum tighten SLSQP's final digits
        res = minimize(obj, x, jac=jac, constraints=cons, method="SLSQP",
                       options={"ftol": 1e-20, "maxiter": 1000})
        x = res.x
        best = min(best, float(np.sqrt(max(res.fun, 0.0))))
    return best


def direction_depth(row_a, verts_a, r_a, p_a, row_b, verts_b, r_b, p_b, n_dirs: int = 4000) -> float:
    """Penetration depth min over unit n of h_A(n) + h_B(-n) (closed-form supports): the best of a
    Fibonacci sphere of directions, refined by Nelder-Mead on the two angles."""
    from scipy.optimize import minimize

    def h(nv):
        nv = nv / np.linalg.norm(nv)
        return support_value(row_a, verts_a, r_a, p_a, nv) + support_value(row_b, verts_b, r_b, p_b, -nv)

    k = np.arange(n_dirs) + 0.5
    phi = np.arccos(1 - 2 * k / n_dirs)
    th = np.pi * (1 + 5 ** 0.5) * k
    dirs = np.c_[np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)]
    vals = np.array([h(d) for d in dirs])
    best = float(vals.min())
    for i in np.argsort(vals)[:5]:
        d0 = dirs[i]

        def f(ang):
            return h(np.array([math.cos(ang[0]) * math.sin(ang[1]), math.sin(ang[0]) * math.sin(ang[1]),
                               math.cos(ang[1])]))
        ang0 = np.array([math.atan2(d0[1], d0[0]), math.acos(max(-1.0, min(1.0, d0[2])))])
        res = minimize(f, ang0, method="Nelder-Mead", options={"xatol": 1e-12, "fatol": 1e-14, "maxiter": 4000})
        best = min(best, float(res.fun))
    return best


# -- the comparison --------------------------------------------------------------------------------

def random_case(rng: np.random.Generator, ka: int, kb: int, cone: bool, spread_m: float = 1.5):
    va: list[np.ndarray] = []
    vb: list[np.ndarray] = []
    row_a = random_row(rng, ka, va, cone)
    row_b = random_row(rng, kb, vb, cone)
    verts_a = np.concatenate(va) if va else np.zeros((0, 3))
    verts_b = np.concatenate(vb) if vb else np.zeros((0, 3))
    g.finish_rows(row_a[None, :], verts_a)
    g.finish_rows(row_b[None, :], verts_b)
    r_a, p_a = random_pose(rng, spread_m)
    r_b, p_b = random_pose(rng, spread_m)
    return row_a, verts_a, r_a, p_a, row_b, verts_b, r_b, p_b


def compare(n_poses: int, seed: int, third: bool = True) -> list[dict]:
    """Per pair of kinds: ours against the certificate, the library-free third method and coal."""
    rng = np.random.default_rng(seed)
    rows = []
    witness = np.zeros((2, 3))
    try:
        import coal  # noqa: F401
        have_coal = True
    except ImportError:
        have_coal = False
    for ka, kb in combinations_with_replacement(KINDS, 2):
        r = dict(a=g.KIND_NAMES[ka], b=g.KIND_NAMES[kb], n_sep=0, n_pen=0, third_sep=0.0, third_pen=0.0,
                 cert=0.0, n_coal=0, coal_ok=0, coal_fail=0, coal_worst_ok=0.0)
        for i in range(n_poses):
            case = random_case(rng, ka, kb, bool(i % 2))  # every other frustum a cone, which coal has
            d = g.shape_distance(*case, witness)
            r["cert"] = max(r["cert"], certificate_gap(*case, d, witness))
            if d > 0:
                r["n_sep"] += 1
                if third:
                    r["third_sep"] = max(r["third_sep"], abs(d - slsqp_distance(*case)))
            else:
                r["n_pen"] += 1
                if third:
                    r["third_pen"] = max(r["third_pen"], abs(d + direction_depth(*case)))
            if have_coal:
                dc = coal_distance(*case)
                if dc is not None:
                    r["n_coal"] += 1
                    if abs(d - dc) <= 1e-9:
                        r["coal_ok"] += 1
                        r["coal_worst_ok"] = max(r["coal_worst_ok"], abs(d - dc))
                    elif not abs(dc) < 1e300:
                        r["coal_fail"] += 1
        rows.append(r)
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200, help="random poses per pair of kinds")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    rows = compare(args.n, args.seed)
    print(f"{args.n} random poses per pair (seed {args.seed}); shapes 0.1-1 m, body centres within +-1.5 m")
    print()
    print("| A | B | apart | overlapping | max certificate gap (m) | third method: max diff apart (m) | overlapping (m) |"
          " coal: compared | within 1e-9 m | coal failed (inf) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        print(f"| {r['a']} | {r['b']} | {r['n_sep']} | {r['n_pen']} | {r['cert']:.1e} | {r['third_sep']:.1e} | "
              f"{r['third_pen']:.1e} | {r['n_coal']} | {r['coal_ok']} | {r['coal_fail']} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
