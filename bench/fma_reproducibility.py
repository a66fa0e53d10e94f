"""Do processes that compiled the lane kernel themselves and processes that loaded it from numba's
on-disk cache compute the same bits?  (docs/performance.md, "Fused multiply-adds, reproducibly")

    .venv/bin/python bench/fma_reproducibility.py [--entry group|serial|simulate] [--quick] [--root DIR]

Runs child processes on one fixed dispersed batch of the paper case (step 0.02), each in its own
interpreter, and compares their outputs byte for byte:

* ``fresh-lanes``   : empty NUMBA_CACHE_DIR, the lane kernel compiled first;
* ``cached-lanes``  : the same cache directory again, everything loaded from it;
* ``fresh-scalar``  : another empty cache directory, the scalar kernel compiled (and run) first,
  so that the callees the two kernels share (``packing._case_constants`` and the functions it
  calls) are compiled from the scalar kernel before the lane kernel asks for them;
* ``cached-scalar`` : that second directory again, the lane kernel first this time;
* ``mixed``         : the first directory, scalar kernel first (a process loading a cache written
  in the other order).

``--quick`` replaces the scalar kernel by the shared set-up alone (``packing._case_constants``
called from Python first, as a process that set up cases before it ran the lane kernel does):
the same question about the shared callees for a minute's compile instead of several.
``--root DIR`` runs the children on the ``sepengine/`` under DIR (a copy with an experimental
edit, say) instead of this tree.

``--entry group`` calls the paper model's group loop (``lanes._run_group``) directly, which
compiles only the paper model (~1 min cold); ``serial`` goes through ``run_lanes_serial``
(compiles the contact models too, minutes); ``simulate`` through ``separation.simulate(kernel=
"lanes")`` (the parallel ``run_lanes``, what a worker runs).  Prints one digest per process and
whether all agree; the exit status is 1 if they do not.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STEP = 0.02


def _batch(n: int = 32, seed: int = 3):
    """The dispersed batch of tests/engine/test_lanes.py: every tolerance dispersed (3 sigma),
    some cases with a coast, one without gravity, one without its moment, one spring disabled."""
    from sepengine import dispersion
    from sepengine import layout as L
    from sepengine.batch import pack, parameters
    from sepengine.examples import jeyakumar2006

    case = jeyakumar2006()
    params = parameters(case)
    rng = __import__("numpy").random.default_rng(seed)
    values = dispersion.values_from_scores(params, dispersion.standard_scores(rng, n, len(params)))
    ok, _ = dispersion.validity(case, params, values)
    arrays = dispersion.apply(pack(case), params, values[ok])
    p = arrays.params
    p[1::3, L.COAST_S] = 0.05 * (1 + __import__("numpy").arange(p[1::3].shape[0]) % 4)
    p[2, L.GRAVITY_ON] = 0.0
    p[3, L.GRAVITY_MOMENT_ON] = 0.0
    arrays.springs[4, 5, L.S_ENABLED] = 0.0
    return arrays


def _lane_outputs(a, entry: str) -> list:
    import numpy as np

    from sepengine.kernel import lanes
    from sepengine.separation import simulate

    if entry == "simulate":
        r = simulate(a.params, a.springs, a.points, STEP, kernel="lanes")
        return [np.asarray(getattr(r, f)) for f in ("y0", "y_release", "y_final", "quarter_period_s",
                                                      "release_time_s", "final_time_s", "pairs",
                                                      "seat_opening_m", "status", "steps")]
    p, s, q = (np.ascontiguousarray(x) for x in (a.params, a.springs, a.points))
    n, ns, npt = p.shape[0], s.shape[1], q.shape[1]
    out = [np.empty((n, 24)), np.empty((n, 24)), np.empty((n, 24)), np.empty((n, 3)),
           np.zeros((n, 1), dtype=np.int64), np.empty((n, npt, 6)), np.empty((n, ns)),
           np.zeros((n, 3), dtype=np.int64)]
    if entry == "serial":
        lanes.run_lanes_serial(p, s, q, STEP, *out)
    else:
        for g in range(0, n, lanes.LANES):
            e = min(n, g + lanes.LANES)
            lanes._run_group(p[g:e], s[g:e], q[g:e], STEP, *(o[g:e] for o in out))
    return out


def child(order: str, entry: str) -> None:
    sys.path.insert(0, os.environ.get("FMA_REPRO_ROOT", str(ROOT)))
    import numpy as np

    t0 = time.process_time()
    a = _batch()
    if order == "setup":
        from sepengine.kernel import packing

        ncx = packing._n_cx(a.springs.shape[1])
        packing._case_constants(a.params[0], a.springs[0], a.points[0], np.empty(24),
                                np.empty((max(a.points.shape[1], 1), 2, 3)), np.empty(ncx))
    if order == "scalar":
        from sepengine.separation import simulate

        simulate(a.params, a.springs, a.points, STEP, kernel="scalar")
    out = _lane_outputs(a, entry)
    h = hashlib.sha256()
    for o in out:
        h.update(np.ascontiguousarray(o).tobytes())
    y_fin = out[2]
    print(f"{h.hexdigest()[:16]} {float(np.abs(y_fin).sum()):.17g} {time.process_time() - t0:.1f}")
    np.save(os.environ["FMA_REPRO_OUT"], np.concatenate([np.ravel(o).astype(np.float64) for o in out]))


def _run(label: str, cache: str, order: str, entry: str, outdir: str, root: Path) -> tuple[str, str]:
    env = dict(os.environ, NUMBA_CACHE_DIR=cache, FMA_REPRO_OUT=os.path.join(outdir, f"{label}.npy"),
               FMA_REPRO_ROOT=str(root), PYTHONPATH=str(root))
    r = subprocess.run([sys.executable, __file__, "--child", order, "--entry", entry], env=env,
                       capture_output=True, text=True, check=False)
    if r.returncode:
        sys.stderr.write(r.stderr)
        raise SystemExit(f"{label}: child failed")
    digest, total, cpu = r.stdout.split()[-3:]
    print(f"{label:14s} cache={Path(cache).name:14s} first={order:6s} digest {digest}  "
          f"sum|y_fin| {total}  ({cpu} CPU-s)", flush=True)
    return digest, os.path.join(outdir, f"{label}.npy")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--child", choices=("lanes", "scalar", "setup"))
    ap.add_argument("--entry", choices=("group", "serial", "simulate"), default="group")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--root", type=Path, default=ROOT)
    args = ap.parse_args()
    if args.child:
        child(args.child, args.entry)
        return
    import numpy as np

    root = args.root.resolve()
    print(f"load average {os.getloadavg()}; entry {args.entry}; tree {root}", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        first = "setup" if args.quick else "scalar"
        c1, c2 = os.path.join(tmp, "cache-lanes"), os.path.join(tmp, f"cache-{first}")
        runs = [("fresh-lanes", c1, "lanes"), ("cached-lanes", c1, "lanes"),
                (f"fresh-{first}", c2, first), (f"cached-{first}", c2, "lanes"), ("mixed", c1, first)]
        got = {label: _run(label, cache, order, args.entry, tmp, root) for label, cache, order in runs}
        ref = np.load(got["fresh-lanes"][1])
        same = True
        for label, (_, path) in got.items():
            x = np.load(path)
            d = np.nanmax(np.abs(x - ref)) if x.shape == ref.shape else float("inf")
            eq = x.shape == ref.shape and x.tobytes() == ref.tobytes()
            same &= eq
            print(f"{label:14s} vs fresh-lanes: {'identical' if eq else f'DIFFER (max |diff| {d:.3g})'}")
    print("all processes agree bit for bit" if same else "PROCESSES DISAGREE")
    raise SystemExit(0 if same else 1)


if __name__ == "__main__":
    main()
