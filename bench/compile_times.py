"""Cold-cache compile time of every kernel specialisation (docs/performance.md, "The kernel package").

    NUMBA_CACHE_DIR=$(mktemp -d) .venv/bin/python bench/compile_times.py [ROOT]

ROOT: the directory holding the ``sepengine/`` to measure (default: this tree).  Runs the first
calls a worker makes (paper and contact, one case and a batch, then ``rhs``) and prints, from
numba's compile events, the CPU time of each first call and of each (function, signature)
compiled: inclusive (with the callees it compiled) and exclusive (its own typing, lowering and
LLVM work, callees inlined into it included).  CPU time (process_time), so that a busy machine
inflates the figures less than wall time; the cache directory must be empty for cold figures.
"""

from __future__ import annotations

import sys
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(sys.argv[1]).resolve() if len(sys.argv) > 1 else Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
t0 = time.process_time()
import numpy as np
from numba.core import event as ev

from sepengine import layout as L
from sepengine.batch import pack, tile
from sepengine.examples import jeyakumar2006
from sepengine.separation import rhs, simulate

t_import = time.process_time() - t0
_stack: list[list] = []
_rows: list[tuple[str, str, float, float]] = []


class _Recorder(ev.Listener):
    def on_start(self, event):
        _stack.append([time.process_time(), 0.0])

    def on_end(self, event):
        start, children = _stack.pop()
        dt = time.process_time() - start
        if _stack:
            _stack[-1][1] += dt
        d = event.data["dispatcher"]
        _rows.append((f"{d.py_func.__module__}.{d.py_func.__qualname__}", str(event.data["args"]), dt, dt - children))


def main() -> None:
    a = pack(jeyakumar2006())
    ac = pack(jeyakumar2006())
    ac.params[:, L.SPRING_MODEL] = L.SPRING_MODEL_CONTACT
    a64, ac64 = tile(a, 64), tile(ac, 64)
    calls = [
        ("paper, 1 case (lane kernel, calling thread)", lambda: simulate(a.params, a.springs, a.points, 0.02)),
        ("paper, 64 cases (lane kernel, threads)", lambda: simulate(a64.params, a64.springs, a64.points, 0.02)),
        ("contact, 1 case (scalar kernel, calling thread)", lambda: simulate(ac.params, ac.springs, ac.points, 0.02)),
        ("contact, 64 cases (scalar kernel, threads)", lambda: simulate(ac64.params, ac64.springs, ac64.points, 0.02)),
        ("paper, 1 case with a history (scalar kernel)",
         lambda: simulate(a.params, a.springs, a.points, 0.02, history_rows=100)),
        ("rhs", lambda: rhs(0.0, np.zeros((1, 24)) + 1e-3, a.params, a.springs)),
    ]
    ev.register("numba:compile", _Recorder())
    print(f"package {ROOT / 'sepengine'}; import {t_import:.2f} s CPU")
    for label, call in calls:
        c = time.process_time()
        call()
        print(f"{time.process_time() - c:8.2f} s CPU  first call: {label}")
    agg: dict[tuple[str, str], list[float]] = defaultdict(lambda: [0.0, 0.0])
    for name, args, inclusive, exclusive in _rows:
        agg[name, args][0] += inclusive
        agg[name, args][1] += exclusive
    print(f"\n{'exclusive s':>11} {'inclusive s':>11}  function (signature)")
    for (name, args), (inclusive, exclusive) in sorted(agg.items(), key=lambda kv: -kv[1][1]):
        if exclusive >= 0.05:
            print(f"{exclusive:11.2f} {inclusive:11.2f}  {name} {args[:100]}")
    print(f"{sum(v[1] for v in agg.values()):11.2f} s CPU in all, {len(agg)} specialisations")


if __name__ == "__main__":
    main()
