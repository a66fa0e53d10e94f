"""Largest difference between the current kernel and tests/perf_equivalence/reference.npz, per
scenario and output, in units of the output column's magnitude (the test's measure).

    .venv/bin/python bench/equivalence_report.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sepengine.separation import simulate

REF = Path(__file__).resolve().parents[1] / "tests" / "perf_equivalence" / "reference.npz"
FIELDS = ("y0", "y_release", "y_final", "release_time_s", "final_time_s", "pairs", "seat_opening_m", "history")


def rel_err(new: np.ndarray, old: np.ndarray) -> float:
    if old.size == 0:
        return 0.0
    axes = (0,) if old.ndim <= 2 else tuple(range(old.ndim - 1))
    scale = np.nanmax(np.abs(old), axis=axes, keepdims=True)
    scale = np.where(scale > 0.0, scale, 1.0)
    return float(np.max(np.where(np.isnan(old), 0.0, np.abs(new - old)) / scale))


def main() -> float:
    d = np.load(REF)
    worst = 0.0
    for name in sorted({k.split("/")[0] for k in d.files}):
        step, every, rows = d[f"{name}/config"]
        r = simulate(d[f"{name}/params"], d[f"{name}/springs"], d[f"{name}/points"], float(step), int(every), int(rows))
        errs = {}
        for f in FIELDS:
            if f"{name}/{f}" not in d.files:
                continue
            old = d[f"{name}/{f}"]
            new = np.asarray(getattr(r, f), float)
            if f == "history":
                mask = (np.arange(old.shape[1])[None, :] < d[f"{name}/history_len"][:, None])[..., None]
                old, new = np.where(mask, old, 0.0), np.where(mask, new, 0.0)
            errs[f] = rel_err(new, old)
        same = all(np.array_equal(getattr(r, f), d[f"{name}/{f}"]) for f in ("status", "events", "steps", "recontact"))
        w = max(errs.values())
        worst = max(worst, w)
        print(f"{name:20s} max {w:.2e}  discrete outputs identical: {same}  "
              + " ".join(f"{k}={v:.1e}" for k, v in errs.items()))
    print(f"worst {worst:.2e} (test limit 1e-12)")
    return worst


if __name__ == "__main__":
    main()
