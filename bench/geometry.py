"""Calls per second of sepengine.geometry.envelope_distance (issue 15 item 6).

    PYTHONPATH=$PWD python bench/geometry.py [--n 20000] [--repeats 5]

Two bodies of 3, 4 and 5 convex primitives each (cylinders, frustums, boxes, capsules, spheres:
a stage adapter and a satellite with an antenna box), at random poses from touching to a few
metres apart (about 10% overlapping), called from a compiled loop as the kernel will call it.
Baseline, measured in the same run: the kernel's point-pair clearance today (two body points to
the common frame and their distance, compiled the same way).  Best of --repeats; the machine is
shared with other work, so absolute figures vary by a few times: read the ratios.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
from numba import njit

from sepengine import geometry as g


def _rot(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def bodies(n_shapes: int):
    """An adapter-like stage and a satellite-like body of n_shapes primitives each (body frames)."""
    stage = [g.make_row(g.FRUSTUM, (0, 0, -0.4), None, (0.8, 0.4, 0.5)),
             g.make_row(g.CYLINDER, (0, 0, -1.3), None, (0.8, 0.5)),
             g.make_row(g.BOX, (0.6, 0, -0.1), None, (0.1, 0.2, 0.1)),
             g.make_row(g.CAPSULE, (-0.5, 0.3, -0.2), None, (0.05, 0.2)),
             g.make_row(g.SPHERE, (0, -0.6, -0.3), None, (0.1,))][:n_shapes]
    sat = [g.make_row(g.CYLINDER, (0, 0, 0.6), None, (0.5, 0.5)),
           g.make_row(g.BOX, (0.55, 0, 0.4), None, (0.1, 0.05, 0.3)),
           g.make_row(g.FRUSTUM, (0, 0, 1.3), None, (0.5, 0.2, 0.2)),
           g.make_row(g.CAPSULE, (0, 0.5, 0.8), None, (0.05, 0.3)),
           g.make_row(g.SPHERE, (-0.5, 0, 0.9), None, (0.08,))][:n_shapes]
    a = g.finish_rows(np.array(stage))
    b = g.finish_rows(np.array(sat))
    return a, b


def poses(n: int, seed: int = 1):
    rng = np.random.default_rng(seed)
    R = np.empty((n, 3, 3))
    P = np.empty((n, 3))
    for i in range(n):
        # small attitude changes and a separation of 0-3 m along z, as during a departure
        tilt = rng.normal(scale=0.15, size=3)
        c = np.cos(np.linalg.norm(tilt))
        R[i] = _rot(rng) if i % 10 == 0 else np.eye(3) * c + (1 - c) * np.outer(tilt, tilt) / max(
            tilt @ tilt, 1e-30) + np.array([[0, -tilt[2], tilt[1]], [tilt[2], 0, -tilt[0]], [-tilt[1], tilt[0], 0]]) \
            * np.sin(np.linalg.norm(tilt)) / max(np.linalg.norm(tilt), 1e-30)
        P[i] = [rng.normal(scale=0.05), rng.normal(scale=0.05), rng.uniform(-0.1, 3.0)]
    return R, P


@njit  # not cached: a cached loop would keep a stale copy of the geometry it inlines
def loop_envelope_ws(rows_a, rows_b, R, P, out):
    verts = np.zeros((0, 3))
    w = np.zeros((2, 3))
    ws = np.empty(12 * (rows_a.shape[0] + rows_b.shape[0]) + 2 * rows_a.shape[0] * rows_b.shape[0] + 54)
    I = np.eye(3)
    z = np.zeros(3)
    for i in range(R.shape[0]):
        out[i] = g.envelope_distance_ws(rows_a, verts, I, z, rows_b, verts, R[i], P[i], w, ws)[0]


@njit  # not cached: a cached loop would keep a stale copy of the geometry it inlines
def loop_envelope(rows_a, rows_b, R, P, out):
    verts = np.zeros((0, 3))
    w = np.zeros((2, 3))
    I = np.eye(3)
    z = np.zeros(3)
    for i in range(R.shape[0]):
        out[i] = g.envelope_distance(rows_a, verts, I, z, rows_b, verts, R[i], P[i], w)[0]


@njit  # not cached: a cached loop would keep a stale copy of the geometry it inlines
def loop_point_pair(arm_a, arm_b, R, P, out):
    """The point-pair clearance the kernel computes today: each body's point to the common frame."""
    for i in range(R.shape[0]):
        s = 0.0
        for c in range(3):
            xa = arm_a[c]
            xb = R[i, c, 0] * arm_b[0] + R[i, c, 1] * arm_b[1] + R[i, c, 2] * arm_b[2] + P[i, c]
            s += (xa - xb) ** 2
        out[i] = np.sqrt(s)


def best_of(fn, args, repeats):
    fn(*args)  # compile / load
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(*args)
        best = min(best, time.perf_counter() - t0)
    return best


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    R, P = poses(args.n)
    out = np.empty(args.n)
    t_pp = best_of(loop_point_pair, (np.array([0.8, 0.0, 0.1]), np.array([0.5, 0.0, 0.1]), R, P, out), args.repeats)
    pp = args.n / t_pp
    print(f"{args.n} poses, best of {args.repeats}; machine shared with other work (figures vary, ratios less)")
    print()
    print("| shapes per body | pairs | calls/s, workspace (no allocation) | calls/s, envelope_distance |"
          " overlapping | point-pair calls/s (baseline) | point-pair / envelope (ws) |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for n_shapes in (3, 4, 5):
        a, b = bodies(n_shapes)
        t_ws = best_of(loop_envelope_ws, (a, b, R, P, out), args.repeats)
        overlapping = float((out < 0).mean())
        t_al = best_of(loop_envelope, (a, b, R, P, out), args.repeats)
        print(f"| {n_shapes} | {n_shapes * n_shapes} | {args.n / t_ws:,.0f} | {args.n / t_al:,.0f} | "
              f"{overlapping:.0%} | {pp:,.0f} | {pp / (args.n / t_ws):.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
