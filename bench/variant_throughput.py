"""Cases per CPU-second of ``simulate`` for one copy of the package (the per-optimisation table of
docs/performance.md).  Make a copy of ``sepengine/`` with the kernel (``kernel/``, ``separation.py``) of interest, then

    NUMBA_NUM_THREADS=1 .venv/bin/python bench/variant_throughput.py /path/to/copy

(the directory that contains the copied ``sepengine/``).  Prints one JSON line: CPU time of the
first paper + contact calls (compile, on the copy's own cache), and cases per CPU-second for the
paper case at steps 0.02 and 0.001 and the contact model at 0.0025.
"""

import json
import sys
import time

root = sys.argv[1]
sys.path.insert(0, root)

from sepengine import layout as L
from sepengine.batch import pack, tile
from sepengine.examples import jeyakumar2006
from sepengine.separation import simulate

a1 = pack(jeyakumar2006())
c0 = time.process_time()
simulate(a1.params, a1.springs, a1.points, 0.02)
ac = pack(jeyakumar2006())
ac.params[:, L.SPRING_MODEL] = 1.0
simulate(ac.params, ac.springs, ac.points, 0.02)
out = {"variant": root, "first_calls_cpu_s": time.process_time() - c0}
for label, arr, step, n, reps in (("paper_0.02", a1, 0.02, 4000, 5), ("paper_0.001", a1, 0.001, 400, 3),
                                  ("contact_0.0025", ac, 0.0025, 1000, 3)):
    b = tile(arr, n)
    best = 1e9
    for _ in range(reps):
        c = time.process_time()
        simulate(b.params, b.springs, b.points, step)
        best = min(best, time.process_time() - c)
    out[label] = n / best
print(json.dumps(out))
