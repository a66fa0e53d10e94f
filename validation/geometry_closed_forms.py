"""The closed-form table of docs/validation.md (geometry section): each configuration's exact
signed distance beside sepengine.geometry's (the same configurations as tests/engine/test_geometry.py).

    PYTHONPATH=$PWD python validation/geometry_closed_forms.py
"""

from __future__ import annotations

import math
import sys

import numpy as np

from sepengine import geometry as g

I3 = np.eye(3)
Z3 = np.zeros(3)
NOV = np.zeros((0, 3))


def _row(kind, origin=(0.0, 0.0, 0.0), rotation=None, dims=(0.0,)):
    r = g.make_row(kind, origin, rotation, dims)
    g.finish_rows(r[None, :])
    return r


def _rx(t):
    c, s = math.cos(t), math.sin(t)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(t):
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def cases():
    cyl_a = _row(g.CYLINDER, dims=(1.0, 0.5))
    cyl_b = _row(g.CYLINDER, dims=(0.4, 0.3))
    R = _rx(0.4) @ _ry(-0.7)
    box = _row(g.BOX, dims=(1.0, 2.0, 3.0))
    sph = _row(g.SPHERE, dims=(0.5,))
    Rb = _rx(1.1) @ _ry(0.3)
    tb = np.array([0.3, -2.0, 5.0])
    out = []
    for gap in (0.25, 1e-3, 0.0, -0.05):
        out.append((f"coaxial cylinders r 1 / 0.4, end faces {gap:g} m apart", gap,
                    (cyl_a, I3, Z3, cyl_b, I3, np.array([0, 0, 0.8 + gap]))))
    pa = _row(g.CYLINDER, dims=(0.5, 1.0))
    pb = _row(g.CYLINDER, dims=(0.25, 0.6))
    for gap in (0.3, 1e-4, -0.02):
        out.append((f"parallel cylinders r 0.5 / 0.25 side by side, gap {gap:g} m (turned)", gap,
                    (pa, R, Z3, pb, R, R @ np.array([0.75 + gap, 0, 0.1]))))
    out.append(("coaxial: cylinder r 0.2 through cylinder r 1 (depth rA + rB)", -1.2,
                (cyl_a, I3, Z3, _row(g.CYLINDER, dims=(0.2, 2.0)), I3, np.array([0, 0, 0.3]))))
    for label, c, expected in (("face", (2.0, 0, 0), 0.5), ("edge", (2.0, 3.0, 0), math.sqrt(2) - 0.5),
                               ("corner", (2.0, 3.0, 4.0), math.sqrt(3) - 0.5),
                               ("centre inside", (0.5, 0, 0), -1.0)):
        out.append((f"sphere r 0.5 - box (1, 2, 3), {label} region (turned, moved)", expected,
                    (box, Rb, tb, sph, Rb, Rb @ np.array(c) + tb)))
    out.append(("cone (r 1, h 2) - cylinder (r 0.5, h 1) beside it, axes parallel (by hand)", 1.5 / math.sqrt(5),
                (_row(g.FRUSTUM, dims=(1.0, 1.0, 0.0)), I3, Z3, _row(g.CYLINDER, dims=(0.5, 0.5)), I3,
                 np.array([2.0, 0, 0]))))
    out.append(("box (1,1,1) face on box (0.5,0.5,0.5) face, offset, 0.01 m", 0.01,
                (_row(g.BOX, dims=(1, 1, 1)), I3, Z3, _row(g.BOX, dims=(0.5, 0.5, 0.5)), I3, np.array([0.7, 0.4, 1.51]))))
    s1, s2 = _row(g.SPHERE, dims=(1.0,)), _row(g.SPHERE, dims=(0.7,))
    for off in ((1.5, 0, 0), (0.3, 0.4, -0.2), (0, 0, 0)):
        out.append((f"spheres r 1 / 0.7, centres {np.linalg.norm(off):.3g} m apart", np.linalg.norm(off) - 1.7,
                    (s1, I3, Z3, s2, I3, np.array(off, float))))
    ha, hb = np.array([1.0, 0.8, 0.6]), np.array([0.5, 0.7, 0.3])
    Rbb = _ry(0.9) @ _rx(-0.4)
    for off in ((1.2, 0.3, -0.1), (0.0, 1.4, 0.2), (0, 0, 0)):
        out.append((f"boxes (1, 0.8, 0.6) / (0.5, 0.7, 0.3) half, offset {off} (turned)", -float(np.min(ha + hb - np.abs(off))),
                    (_row(g.BOX, dims=tuple(ha)), Rbb, Z3, _row(g.BOX, dims=tuple(hb)), Rbb, Rbb @ np.array(off, float))))
    out.append(("capsules r 0.2 / 0.3 crossing at right angles (depth rA + rB)", -0.5,
                (_row(g.CAPSULE, dims=(0.2, 1.0)), I3, Z3, _row(g.CAPSULE, rotation=_rx(math.pi / 2), dims=(0.3, 1.0)),
                 I3, Z3)))
    out.append(("capsules r 0.2 / 0.3, parallel segments 1 m apart, overlapping in z", 0.5,
                (_row(g.CAPSULE, dims=(0.2, 1.0)), I3, Z3, _row(g.CAPSULE, dims=(0.3, 0.5)), I3, np.array([1.0, 0, 0.7]))))
    return out


def main() -> int:
    w = np.zeros((2, 3))
    print("| configuration | closed form (m) | ours (m) | difference (m) | \\|witness gap\\| - \\|d\\| (m) |")
    print("| --- | --- | --- | --- | --- |")
    for label, expected, (a, ra, pa, b, rb, pb) in cases():
        d = g.shape_distance(a, NOV, ra, np.asarray(pa, float), b, NOV, rb, np.asarray(pb, float), w)
        wg = abs(np.linalg.norm(w[1] - w[0]) - abs(d))
        print(f"| {label} | {expected:.12f} | {d:.12f} | {abs(d - expected):.1e} | {wg:.1e} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
