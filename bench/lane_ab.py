"""The lane kernel of two source trees, A (the baseline) and B, on the paper case, interleaved.

    NUMBA_NUM_THREADS=1 .venv/bin/python bench/lane_ab.py BASE_ROOT [B_ROOT] [--rounds 3]

Each ROOT is a directory holding a ``sepengine/`` (B defaults to this tree; make the baseline
with e.g. ``git worktree add /tmp/base HEAD`` or ``git archive``).  Each round runs one child
process per tree, alternately (A B A B ...), so that a shared machine's load falls on both alike;
a child times ``simulate(kernel="lanes")`` on the paper case at step 0.02 (20,000 cases) and
0.001 (2,000 cases) in cases per CPU-second of the process (its kernels compiled or loaded
first, outside the timing).  Prints every round, the best per tree, and B / A; the load average
before and after.  One thread (NUMBA_NUM_THREADS=1) gives the robust per-core figures.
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
a = pack(jeyakumar2006())
w = tile(a, 32)
simulate(w.params, w.springs, w.points, 0.02, kernel="lanes")
out = []
for step, n in CASES:
    b = tile(a, n)
    c0 = time.process_time()
    simulate(b.params, b.springs, b.points, step, kernel="lanes")
    out.append(n / (time.process_time() - c0))
print(" ".join(f"{x:.1f}" for x in out))
"""


def _child(root: Path) -> list[float]:
    r = subprocess.run([sys.executable, "-c", _CHILD, str(root), repr(CASES)], capture_output=True, text=True, check=False,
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
    args = ap.parse_args()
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
