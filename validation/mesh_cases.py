"""Shared mesh cases (issue 15): the payload ring round the bus that tests/engine/test_clearance_mesh.py
checks and bench/clearance_mesh.py times, in one place outside the tests so that the bench does not
import a test module (both put this directory on sys.path, as tests/engine/test_geometry.py does for
geometry_mesh)."""

from __future__ import annotations

import math

import numpy as np

from sepengine.case import SeparationCase
from sepengine.examples import jeyakumar2006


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



def straight_apart() -> dict:
    """The paper's case as a dict with the CGs on the axis, no products of inertia, no rates or
    disturbance, gravity off and a 0.5 s coast: the springs (evenly spaced, equal) push the bodies
    straight apart, so a clearance has a closed form."""
    d = jeyakumar2006().model_dump(mode="json")
    for b in ("ongoing", "spent"):
        for k in ("cg_x_m", "cg_y_m", "ixy_kg_m2", "ixz_kg_m2", "iyz_kg_m2"):
            d["bodies"][b][k] = 0.0
    for k in ("r_deg_s", "q_deg_s", "p_deg_s", "disturbance_rate_deg_s"):
        d["mission"][k] = 0.0
    d["integration"]["gravity"] = False
    d["integration"]["coast_duration_s"] = 0.5
    return d


def ring_case(exact: bool, n: int = 64, m: int = 12) -> tuple[SeparationCase, int]:
    """The paper's bodies pushed straight apart (``straight_apart``) with a payload ring on the
    stage round the bus's aft end: the ring's hole clears the bus by 0.7 cos(pi/n) - 0.6 (the
    minimum, the cone 0.3 m aft being farther); its hull overlaps the bus."""
    d = straight_apart()
    v, f = ring_mesh(0.7, 0.9, 6.5, 6.9, n, m)  # (x, y, station)
    d["bodies"]["ongoing"]["envelope"] = [
        {"kind": "cylinder", "name": "bus", "station_from_m": 5.0, "station_to_m": 7.0, "radius_m": 0.6}]
    d["bodies"]["spent"]["envelope"] = [
        {"kind": "frustum", "name": "cone", "station_from_m": 7.3, "station_to_m": 8.0,
         "radius_from_m": 0.5, "radius_to_m": 1.0},
        {"kind": "mesh", "name": "ring", "vertices_m": v.tolist(), "faces": f.tolist(), "exact": exact}]
    return SeparationCase.model_validate(d), len(f)
