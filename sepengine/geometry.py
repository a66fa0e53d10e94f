"""TEMPORARY stand-in for the geometry helper's module (GEOMETRY_INTERFACE.md): same signature,
spheres only (every shape measured as its bounding sphere).  Replaced by ``git merge wt/geometry``."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

SPHERE, CAPSULE, CYLINDER, FRUSTUM, BOX, HULL = 0, 1, 2, 3, 4, 5
ROW_COLS = 20


def finish_rows(rows: np.ndarray, hull_vertices: np.ndarray) -> np.ndarray:
    for r in rows:
        k = int(r[0])
        a, b, c = r[13], r[14], r[15]
        if k == SPHERE:
            r[17] = a
        elif k in (CAPSULE,):
            r[17] = a + b
        elif k in (CYLINDER,):
            r[17] = math.hypot(a, b)
        elif k == FRUSTUM:
            r[17] = math.hypot(max(a, c), b)
        elif k == BOX:
            r[17] = math.sqrt(a * a + b * b + c * c)
        else:
            v = hull_vertices[int(a):int(a) + int(b)]
            r[17] = float(np.max(np.linalg.norm(v, axis=1)))
    return rows


@njit(cache=True)
def shape_distance(row_a, verts_a, r_a, p_a, row_b, verts_b, r_b, p_b, witness) -> float:
    ca = np.empty(3)
    cb = np.empty(3)
    for i in range(3):
        ca[i] = p_a[i] + r_a[i, 0] * row_a[1] + r_a[i, 1] * row_a[2] + r_a[i, 2] * row_a[3]
        cb[i] = p_b[i] + r_b[i, 0] * row_b[1] + r_b[i, 1] * row_b[2] + r_b[i, 2] * row_b[3]
    dx, dy, dz = cb[0] - ca[0], cb[1] - ca[1], cb[2] - ca[2]
    n = math.sqrt(dx * dx + dy * dy + dz * dz)
    ra, rb = row_a[17], row_b[17]
    ux, uy, uz = (dx / n, dy / n, dz / n) if n > 0 else (1.0, 0.0, 0.0)
    witness[0, 0], witness[0, 1], witness[0, 2] = ca[0] + ra * ux, ca[1] + ra * uy, ca[2] + ra * uz
    witness[1, 0], witness[1, 1], witness[1, 2] = cb[0] - rb * ux, cb[1] - rb * uy, cb[2] - rb * uz
    return n - ra - rb


@njit(cache=True)
def envelope_distance(rows_a, verts_a, r_a, p_a, rows_b, verts_b, r_b, p_b, witness):
    best = np.inf
    ia = -1
    ib = -1
    wt = np.empty((2, 3))
    for i in range(rows_a.shape[0]):
        for j in range(rows_b.shape[0]):
            d = shape_distance(rows_a[i], verts_a, r_a, p_a, rows_b[j], verts_b, r_b, p_b, wt)
            if d < best:
                best = d
                ia = i
                ib = j
                witness[:, :] = wt
    return best, ia, ib


def mesh_checks(vertices: np.ndarray, faces: np.ndarray) -> list[str]:
    return []
