"""The lane kernel of two source trees, A (the baseline) and B, on the paper case, interleaved.

    NUMBA_NUM_THREADS=1 .venv/bin/python bench/lane_ab.py BASE_ROOT [B_ROOT] [--rounds 3] [--entry group]

Each ROOT is a directory holding a ``sepengine/`` (B defaults to this tree; make the baseline
with e.g. ``git worktree add /tmp/base HEAD`` or ``git archive``).  Each round runs one child
process per tree, alternately (A B A B ...), so that a shared machine's load falls on both alike;
a child times ``simulate(kernel="lanes")`` on the paper case at step 0.02 (20,000 cases) and
0.001 (2,000 cases) in cases per CPU-second of the process (its kernels compiled or loaded
first, outside the timing).  Prints every round, the best per tree, and B / A; the load average
before and after.  One thread (NUMBA_NUM_THREADS=1) gives the robust per-core figures.
``--entry group`` times the paper model's group loop (``lanes._run_group``) called directly, one
group after another, instead of ``simulate``: the same kernel without the dispatch and the
parallel loop around it, and a tree whose cache is cold compiles only the paper model (about a
minute and a half of CPU instead of several).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]
CASES = ((0.02, 20000), (0.001, 2000))

_CHILD = r"""
import sys, time
sys.path.insert(0, sys.argv[1])
CASES = eval(sys.argv[2])
import sepengine
assert sepengine.__file__.startswith(sys.argv[1]), sepengine.__file__
from sepengine.batch import pack, tile
from sepengine.examples import jeyakumar2006
from sepengine.separation import simulate
from sepengine.kernel import lanes
import numpy as np


def run(b, step):
    if sys.argv[3] == "simulate":
        simulate(b.params, b.springs, b.points, step, kernel="lanes")
        return
    p, s, q = b.params, b.springs, b.points  # the paper model's group loop, one group at a time
    n, ns, npt = p.shape[0], s.shape[1], q.shape[1]
    out = [np.empty((n, 24)), np.empty((n, 24)), np.empty((n, 24)), np.empty((n, 3)),
           np.zeros((n, 1), dtype=np.int64), np.empty((n, npt, 6)), np.empty((n, ns)),
           np.zeros((n, 3), dtype=np.int64)]
    for g in range(0, n, lanes.LANES):
        e = min(n, g + lanes.LANES)
        lanes._run_group(p[g:e], s[g:e], q[g:e], step, *(o[g:e] for o in out))


a = pack(jeyakumar2006())
run(tile(a, 32), 0.02)
out = []
for step, n in CASES:
    b = tile(a, n)
    c0 = time.process_time()
    run(b, step)
    out.append(n / (time.process_time() - c0))
print(" ".join(f"{x:.1f}" for x in out))
"""


ENTRY = "simulate"


def _child(root: Path) -> list[float]:
    r = subprocess.run([sys.executable, "-c", _CHILD, str(root), repr(CASES), ENTRY], capture_output=True, text=True, check=False,
                       env=dict(os.environ, PYTHONPATH=str(root)))
    if r.returncode:
        sys.stderr.write(r.stderr)
        raise SystemExit(f"child for {root} failed")
    return [float(x) for x in r.stdout.split()[-len(CASES):]]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("base", type=Path)
    ap.add_argument("new", type=Path, nargs="?", default=HERE)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--entry", choices=("simulate", "group"), default="simulate")
    args = ap.parse_args()
    global ENTRY
    ENTRY = args.entry
    roots = {"A": args.base.resolve(), "B": args.new.resolve()}
    print(f"A = {roots['A']}\nB = {roots['B']}\nload average before: {os.getloadavg()}; "
          f"NUMBA_NUM_THREADS={os.environ.get('NUMBA_NUM_THREADS', 'default')}", flush=True)
    best = {k: [0.0] * len(CASES) for k in roots}
    for i in range(args.rounds):
        for k, root in roots.items():
            got = _child(root)
            best[k] = [max(b, g) for b, g in zip(best[k], got, strict=True)]
            print(f"round {i + 1} {k}: " + "  ".join(f"step {s:g}: {g:8,.0f} cases/CPU-s" for (s, _), g in
                                                     zip(CASES, got, strict=True)), flush=True)
    for j, (step, n) in enumerate(CASES):
        a, b = best["A"][j], best["B"][j]
        steps = round(1.0 / step)
        print(f"step {step:<6g} ({n:,} cases, {steps} steps): A {a:9,.0f}  B {b:9,.0f} cases per CPU-s "
              f"(B: {b * steps / 1e6:.2f} M case-steps per CPU-s)   B / A = {b / a:.3f}")
    print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
