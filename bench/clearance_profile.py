"""Where the time of an envelope Monte Carlo case goes (issue 15 item 6): CPU time per case on one
thread for the scalar kernel with and without envelopes, the lane kernel without, the lane path
with envelopes (``kernel/lanes_clearance.py``), and the cost of one envelope distance evaluation at
the states of the minimum and of the end, so that evaluations x cost can be set against the time
the envelopes add.  The bench case of ``bench/clearance.py``.

    PYTHONPATH=. .venv/bin/python bench/clearance_profile.py [--samples N]

Prints the load average before and after: say it beside the figures.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np
from numba import njit

sys.path.insert(0, os.path.dirname(__file__))
from clearance import dispersed_batch

from sepengine import layout as L
from sepengine import stepping
from sepengine.kernel import lanes, lanes_clearance
from sepengine.kernel.packing import _N_W, _W_ATY, _W_Y, _case_constants, _n_cx_curves
from sepengine.kernel.scalar import _att
from sepengine.kernel.scalar_run import _clearance_at, _run_batch_serial
from sepengine.separation import _envelope_args


@njit(cache=False)
def _evaluations(p, s, q, states, ea, va, eb, vb, wsn, reps):
    """The envelope distance at each case's given state, reps times (the scalar kernel's call)."""
    tot = 0.0
    for c in range(states.shape[0]):
        cx = np.empty(_n_cx_curves(s.shape[1], s.shape[2]))
        _case_constants(p[c], s[c], q[c], np.empty(24), np.empty((max(q.shape[1], 1), 2, 3)), cx)
        w = np.empty(_N_W)
        for i in range(24):
            w[_W_Y + i] = states[c, i]
        _att(w, _W_Y, _W_ATY, cx)
        arms = np.empty((2, 3))
        for b in range(2):
            o = L.BODY0 + b * L.N_BODY_PARAMS
            arms[b, 0] = -p[c, o + L.B_CGX]
            arms[b, 1] = -p[c, o + L.B_CGY]
            arms[b, 2] = p[c, o + L.B_CGZ]
        ra, rb, pa, pb = np.empty((3, 3)), np.empty((3, 3)), np.empty(3), np.empty(3)
        wit, ws = np.empty((2, 3)), np.empty(wsn)
        for _ in range(reps):
            tot += _clearance_at(w, _W_Y, _W_ATY, arms, ea, va, eb, vb, ra, pa, rb, pb, wit, ws)[0]
    return tot


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--samples", type=int, default=320)
    args = ap.parse_args()
    case, a = dispersed_batch(args.samples)
    step = float(stepping.step_for(case))
    n = a.size
    p, s, q = (np.ascontiguousarray(x) for x in (a.params, a.springs, a.points))
    env, none = _envelope_args(a.envelopes), _envelope_args(None)

    def outs():
        return (np.empty((n, 24)), np.empty((n, 24)), np.empty((n, 24)), np.empty((n, 3)),
                np.zeros((n, 1), np.int64), np.empty((n, q.shape[1], 6)), np.empty((n, s.shape[1])),
                np.zeros((n, 3), np.int64), np.empty((n, 0, 25)), np.zeros((n, 1), np.int64),
                np.full((n, L.N_CLEARANCE), np.nan), np.full((n, 0), np.nan))

    def scalar(e):
        o = outs()
        _run_batch_serial(p, s, q, *e, step, 1, *o)
        return o

    def lane():
        o = outs()
        lanes.run_lanes_serial(p, s, q, step, *o[:8])
        return o

    def lane_env():
        o = outs()
        lanes_clearance.run_lanes_env_serial(p, s, q, step, *env, *o[:8], o[10])
        return o

    runs = {"scalar kernel with envelopes": lambda: scalar(env), "scalar kernel without": lambda: scalar(none),
            "lane kernel without": lane, "lane path with envelopes": lane_env}
    for fn in runs.values():
        fn()
    print("load average before", os.getloadavg())
    cpu = {}
    for k, fn in runs.items():
        best = np.inf
        for _ in range(3):
            t0 = time.process_time()
            fn()
            best = min(best, time.process_time() - t0)
        cpu[k] = best / n * 1e6
        print(f"  {k:32s} {cpu[k]:8.0f} us CPU per case")
    o = scalar(env)
    clr = o[10]
    print(f"{n} cases, {o[7][:, 2].mean():.0f} steps and {clr[:, L.C_EVALS].mean():.1f} envelope evaluations per case")
    for label, st in (("at the minimum", clr[:, L.C_STATE:L.C_STATE + 24]), ("at the end", o[2])):
        st = np.ascontiguousarray(st)
        _evaluations(p, s, q, st, *env, 1)
        t0 = time.process_time()
        _evaluations(p, s, q, st, *env, 20)
        print(f"one envelope evaluation ({label}): {(time.process_time() - t0) / (20 * n) * 1e6:.2f} us")
    w = cpu["lane kernel without"]
    print(f"ratio (CPU) lane path with envelopes / lane kernel without: {w / cpu['lane path with envelopes']:.2f}; "
          f"scalar kernel with envelopes / lane kernel without: {w / cpu['scalar kernel with envelopes']:.2f}")
    print("load average after", os.getloadavg())


if __name__ == "__main__":
    main()
