"""CPU cost of a lone paper-model case on the lane kernel, on the calling thread against numba's
parallel region, called the way a worker serving nominal runs calls it: one case, then a pause.

    python bench/lone_case_cpu.py [--calls 200] [--pause-ms 5]

Prints, for each path, the CPU time per call of the whole process and of the calling thread; the
difference is what other threads burned (the OpenMP threads spin for a while after a parallel
region ends).  Both paths run the same ``_run_group`` code; the run compares their outputs too.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sepengine.batch import pack
from sepengine.examples import jeyakumar2006
from sepengine.kernel import lanes


def outputs(n: int, ns: int, npt: int) -> tuple[np.ndarray, ...]:
    return (np.empty((n, 24)), np.empty((n, 24)), np.empty((n, 24)), np.empty((n, 3)),
            np.zeros((n, 1), dtype=np.int64), np.empty((n, npt, 6)), np.empty((n, ns)),
            np.zeros((n, 3), dtype=np.int64))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--calls", type=int, default=200)
    p.add_argument("--pause-ms", type=float, default=5.0)
    p.add_argument("--step", type=float, default=0.1, help="step in quarter periods (the load test's)")
    args = p.parse_args(argv)
    a = pack(jeyakumar2006())
    params, springs, points = (np.ascontiguousarray(x, dtype=np.float64) for x in (a.params, a.springs, a.points))
    results = {}
    for name, run in (("parallel region (run_lanes)", lanes.run_lanes),
                      ("calling thread (run_lanes_serial)", lanes.run_lanes_serial)):
        out = outputs(1, springs.shape[1], points.shape[1])
        run(params, springs, points, args.step, *out)  # compile or load
        cpu0, thread0 = time.process_time(), time.thread_time()
        for _ in range(args.calls):
            run(params, springs, points, args.step, *out)
            time.sleep(args.pause_ms / 1000.0)
        cpu = (time.process_time() - cpu0) / args.calls * 1e3
        own = (time.thread_time() - thread0) / args.calls * 1e3
        results[name] = (cpu, own, out)
        print(f"{name:36s} CPU per call {cpu:6.2f} ms, of which the calling thread {own:6.2f} ms")
    (par, _, o1), (ser, _, o2) = results.values()
    same = all(np.array_equal(x, y, equal_nan=True) for x, y in zip(o1, o2, strict=True))
    print(f"ratio parallel / calling thread: {par / ser:.1f}x; outputs identical: {same}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
