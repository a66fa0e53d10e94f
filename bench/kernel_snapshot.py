"""Bit-level snapshot of the kernels' outputs, to prove a refactor changed no bit.

    .venv/bin/python bench/kernel_snapshot.py OUT.npz [ROOT]     # ROOT: the tree holding sepengine/
    .venv/bin/python bench/kernel_snapshot.py --compare A.npz B.npz

The inputs are the scenarios of tests/perf_equivalence/reference.npz, run with histories and on
each kernel ("auto", "scalar", "lanes"), each also with gravity off, with the gravity-gradient
moment off and with the other spring model, plus ``rhs`` at t = 0 and at release.  ``--compare``
compares the bytes (history rows past each case's history length are np.empty and skipped).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

REFERENCE = Path(__file__).resolve().parents[1] / "tests" / "perf_equivalence" / "reference.npz"
FIELDS = ("y0", "y_release", "y_final", "quarter_period_s", "release_time_s", "final_time_s", "status", "pairs",
          "seat_opening_m", "recontact", "events", "steps", "history", "history_len")


def snapshot(out: Path) -> None:
    from sepengine import layout as L
    from sepengine.separation import rhs, simulate

    d = np.load(REFERENCE)
    res: dict[str, np.ndarray] = {}

    def put(tag, r):
        for f in FIELDS:
            if getattr(r, f) is not None:
                res[f"{tag}/{f}"] = np.asarray(getattr(r, f))

    for n in sorted({k.split("/")[0] for k in d.files}):
        p, s, q = d[n + "/params"], d[n + "/springs"], d[n + "/points"]
        step, every, rows = d[n + "/config"]
        put(f"{n}/hist", simulate(p, s, q, float(step), int(every), int(rows)))
        for k in ("auto", "scalar", "lanes"):
            m = p[:, L.SPRING_MODEL] < 0.5 if k == "lanes" else np.ones(p.shape[0], dtype=bool)
            if m.any():
                put(f"{n}/{k}", simulate(p[m], s[m], q[m], float(step), kernel=k))
        for col, val in ((L.GRAVITY_ON, 0.0), (L.GRAVITY_MOMENT_ON, 0.0), (L.SPRING_MODEL, 1.0 - p[0, L.SPRING_MODEL])):
            pp = p.copy()
            pp[:, col] = val
            put(f"{n}/var{col}", simulate(pp, s, q, float(step)))
            put(f"{n}/var{col}/scalar", simulate(pp, s, q, float(step), kernel="scalar"))
        r = simulate(p, s, q, float(step))
        res[f"{n}/rhs0"] = rhs(0.0, r.y0, p, s)
        res[f"{n}/rhsrel"] = rhs(0.01, np.nan_to_num(r.y_release), p, s)
    for n, (a, step) in _packed().items():
        p, s, q = a.params, a.springs, a.points
        put(f"{n}/hist", simulate(p, s, q, step, 1, 4096))
        put(f"{n}/scalar", simulate(p, s, q, step, kernel="scalar"))
        r = simulate(p, s, q, step)
        res[f"{n}/rhs0"] = rhs(0.0, r.y0, p, s)
        res[f"{n}/rhsrel"] = rhs(0.01, np.nan_to_num(r.y_release), p, s)
    np.savez(out, **res)
    print(f"{len(res)} arrays written to {out}")


_CURVE = [(0.0, 40.0), (0.02, 230.0), (0.04, 410.0), (0.06, 600.0), (0.08, 760.0), (0.1, 960.0), (0.12, 1250.0)]


def _packed() -> dict:
    """The compression-driven models' cases (arrays, step), each tiled to 3 with a dispersed CG."""
    from sepengine import layout as L
    from sepengine.batch import pack, tile
    from sepengine.case import SeparationCase
    from sepengine.examples import EXAMPLES

    def case(model: str, **springs) -> SeparationCase:
        d = EXAMPLES["jeyakumar2006"]().model_dump()
        d["springs"].update(model=model, **springs)
        d["integration"]["coast_duration_s"] = 0.3
        return SeparationCase.model_validate(d)

    strokes = [{"index": j, "stroke_m": 0.0938 * (1.0 + 0.04 * ((5 * j) % 12 - 5.5) / 5.5)} for j in range(12)]
    cases = {
        "packed_plunger": case("plunger"),
        "packed_plunger_housings": case("plunger", overrides=[{"index": 2, "housing": "ongoing"},
                                                               {"index": 7, "housing": "ongoing"}]),
        "packed_plunger_curve": case("plunger", stiffness_n_per_m=None, force_curve=_CURVE),
        "packed_plunger_strokes": case("plunger", overrides=strokes),
        "packed_contact_curve": case("contact", stiffness_n_per_m=None, force_curve=_CURVE),
        "packed_smallsat": EXAMPLES["smallsat_ring"](),
    }
    out = {}
    for n, c in cases.items():
        a = tile(pack(c), 3)
        a.params[1:, L.BODY0 + L.B_CGX] += np.array([0.004, -0.003])  # ongoing cg_x: three different cases
        out[n] = (a, 0.0025)
    return out


def _view(d, k: str) -> np.ndarray:
    v = d[k]
    if k.endswith("/history"):
        n = d[k[:-len("history")] + "history_len"]
        return np.concatenate([v[i, :n[i]].ravel() for i in range(v.shape[0])])
    return v


def compare(a_path: Path, b_path: Path) -> int:
    a, b = np.load(a_path), np.load(b_path)
    if set(a.files) != set(b.files):
        print("different arrays:", sorted(set(a.files) ^ set(b.files)))
        return 1
    bad = [k for k in sorted(a.files) if _view(a, k).dtype != _view(b, k).dtype
           or _view(a, k).shape != _view(b, k).shape or _view(a, k).tobytes() != _view(b, k).tobytes()]
    print(f"{len(a.files)} arrays, {sum(_view(a, k).size for k in a.files)} values; bitwise different: {len(bad)}",
          bad[:10])
    return 1 if bad else 0


if __name__ == "__main__":
    if sys.argv[1] == "--compare":
        sys.exit(compare(Path(sys.argv[2]), Path(sys.argv[3])))
    if len(sys.argv) > 2:
        sys.path.insert(0, str(Path(sys.argv[2]).resolve()))
    snapshot(Path(sys.argv[1]))
