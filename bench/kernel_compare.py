"""Cases per CPU-second of the scalar and the lane kernel on the paper case, back to back.

    NUMBA_NUM_THREADS=1 .venv/bin/python bench/kernel_compare.py      # one core, best of 3

CPU time (all threads) is what a core does, which a shared machine distorts less than wall time.
The figures of docs/performance.md ("one thread") come from this script.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sepengine.batch import pack, tile
from sepengine.examples import jeyakumar2006
from sepengine.separation import simulate


def main() -> None:
    a = pack(jeyakumar2006())
    warm = tile(a, 32)
    for k in ("scalar", "lanes"):
        simulate(warm.params, warm.springs, warm.points, 0.02, kernel=k)  # compile or load
    for step, n in ((0.02, 20000), (0.001, 2000)):
        b = tile(a, n)
        for k in ("scalar", "lanes"):
            best = 0.0
            for _ in range(3):
                c0 = time.process_time()
                simulate(b.params, b.springs, b.points, step, kernel=k)
                best = max(best, n / (time.process_time() - c0))
            print(f"step {step:<6g} {k:6s} kernel: {best:>9,.0f} cases per CPU-s ({n:,} cases, best of 3)")


if __name__ == "__main__":
    main()
