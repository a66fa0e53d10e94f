"""Write the reference outputs of the separation kernel for tests/perf_equivalence.

Run once with the kernel you trust (it was run on the pre-optimisation kernel of commit 9961f22):

    .venv/bin/python bench/make_reference.py [out.npz]

The file stores the *inputs* (params, springs, points, step, output_every, history_rows) of every
scenario next to every array of ``simulate``'s ``BatchResult``, so the equivalence test does not
depend on examples.py or the case defaults staying the same.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from sepengine import layout as L
from sepengine.batch import pack, tile
from sepengine.examples import jeyakumar2006
from sepengine.separation import rhs, simulate

OUT = Path(__file__).resolve().parents[1] / "tests" / "perf_equivalence" / "reference.npz"
FIELDS = ("y0", "y_release", "y_final", "quarter_period_s", "release_time_s", "final_time_s", "status",
          "pairs", "seat_opening_m", "recontact", "events", "steps", "history", "history_len")


def _nominal(model: float, gravity: bool, coast: float):
    a = pack(jeyakumar2006())
    a.params[:, L.SPRING_MODEL] = model
    a.params[:, L.GRAVITY_ON] = float(gravity)
    a.params[:, L.GRAVITY_MOMENT_ON] = float(gravity)
    a.params[:, L.COAST_S] = coast
    return a


def _perturbed(n: int, seed: int = 20261214):
    """n randomly perturbed copies of the paper case: masses, CGs, inertias, initial rates and
    attitude, disturbance rate, per-spring stiffness/stroke, mixed spring model, gravity, coast,
    ECI velocity, an occasional disabled spring."""
    rng = np.random.default_rng(seed)
    a = tile(pack(jeyakumar2006()), n)
    p, s = a.params, a.springs
    for b in range(2):
        o = L.BODY0 + b * L.N_BODY_PARAMS
        p[:, o + L.B_MASS] *= 1.0 + 0.02 * rng.standard_normal(n)
        for c in (L.B_CGX, L.B_CGY):
            p[:, o + c] += 0.03 * rng.standard_normal(n)
        p[:, o + L.B_CGZ] += 0.05 * rng.standard_normal(n)
        for c in (L.B_IXX, L.B_IYY, L.B_IZZ):
            p[:, o + c] *= 1.0 + 0.05 * rng.standard_normal(n)
        for c in (L.B_IXY, L.B_IXZ, L.B_IYZ):
            p[:, o + c] = 0.02 * np.minimum(p[:, o + L.B_IXX], p[:, o + L.B_IZZ]) * rng.standard_normal(n)
    for c in (L.R0, L.Q0, L.P0):
        p[:, c] += np.radians(0.5) * rng.standard_normal(n)
    for c in (L.PSI0, L.THETA0, L.PHI0):
        p[:, c] += np.radians(20.0) * rng.standard_normal(n)
    p[:, L.DIST_RATE] = np.radians(2.0 / 3.0) * rng.standard_normal(n)
    ax = rng.standard_normal((n, 3))
    p[:, [L.DIST_AX, L.DIST_AY, L.DIST_AZ]] = ax / np.linalg.norm(ax, axis=1, keepdims=True)
    p[:, [L.VX_ECI, L.VY_ECI, L.VZ_ECI]] = np.where(rng.random((n, 1)) < 0.5, 7500.0 * rng.standard_normal((n, 3)) / 1.7, 0.0)
    p[:, L.SPRING_MODEL] = (np.arange(n) % 2).astype(float)  # alternate paper / contact
    grav = (np.arange(n) // 2) % 4 != 3
    p[:, L.GRAVITY_ON] = grav
    p[:, L.GRAVITY_MOMENT_ON] = grav & ((np.arange(n) // 8) % 2 == 0)
    p[:, L.COAST_S] = np.where((np.arange(n) // 4) % 2 == 0, 1.0, 0.0)
    s[:, :, L.S_K] *= 1.0 + 0.03 * rng.standard_normal((n, s.shape[1]))
    s[:, :, L.S_XI] *= 1.0 + 0.03 * rng.standard_normal((n, s.shape[1]))
    off = rng.random(n) < 0.15
    s[off, rng.integers(0, s.shape[1], off.sum()), L.S_ENABLED] = 0.0
    return a


def scenarios():
    """name -> (arrays, step, output_every, history_rows)."""
    out = {}
    for model, mname in ((L.SPRING_MODEL_PAPER, "paper"), (L.SPRING_MODEL_CONTACT, "contact")):
        out[f"{mname}_grav_coast"] = (_nominal(model, True, 1.0), 0.02, 1, 600)
        out[f"{mname}_nograv"] = (_nominal(model, False, 0.0), 0.02, 1, 120)
        out[f"{mname}_fine"] = (_nominal(model, True, 0.0), 0.001, 50, 80)
    b = _perturbed(64)
    out["batch64"] = (b, 0.02, 25, 30)
    out["batch64_odd_step"] = (b, 0.037, 1, 0)
    return out


def run(arrays, step, output_every, history_rows):
    r = simulate(arrays.params, arrays.springs, arrays.points, step, output_every, history_rows)
    return {f: getattr(r, f) for f in FIELDS if getattr(r, f) is not None}


def main(path: Path = OUT) -> None:
    data = {}
    for name, (a, step, every, rows) in scenarios().items():
        data[f"{name}/params"] = a.params
        data[f"{name}/springs"] = a.springs
        data[f"{name}/points"] = a.points
        data[f"{name}/config"] = np.array([step, every, rows], dtype=float)
        res = run(a, step, every, rows)
        for f, v in res.items():
            data[f"{name}/{f}"] = v
        # the public right-hand side at the start and at a mid-run state
        data[f"{name}/rhs_t0"] = rhs(0.0, res["y0"], a.params, a.springs)
        data[f"{name}/rhs_mid"] = rhs(0.05, res["y_release"], a.params, a.springs)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **data)
    print(f"wrote {path} ({path.stat().st_size / 1024:.0f} KiB, {len(data)} arrays)")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else OUT)
