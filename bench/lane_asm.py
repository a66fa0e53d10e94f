"""Instruction counts of the lane kernel's paper-model right-hand side and RK4 step (asm).

    NUMBA_CACHE_DIR=$(mktemp -d) .venv/bin/python bench/lane_asm.py [ROOT] [--save PREFIX]

Numba shows no assembly for code loaded from its cache, so run it with an empty cache
directory (it compiles ``lanes._rhs`` and ``lanes._rk4`` alone, about a minute).  Per function:
all instructions, the packed (ymm / zmm) and scalar double arithmetic by kind, and the loads and
stores relative to the stack pointer (register spills, mostly).  Static counts: ``_rhs`` holds
the lane loop once (LLVM's vector body runs 16 / width times per call).
"""

from __future__ import annotations

import collections
import re
import sys
import time
from pathlib import Path

args = [a for a in sys.argv[1:] if not a.startswith("--")]
ROOT = Path(args[0]).resolve() if args else Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
SAVE = sys.argv[sys.argv.index("--save") + 1] if "--save" in sys.argv else None

import numpy as np

from sepengine.kernel import lanes

KINDS = ("vfmadd", "vfmsub", "vfnmadd", "vfnmsub", "vmul", "vadd", "vsub", "vdiv", "vsqrt", "vround",
         "vblendv", "vcmp", "vand", "vxor", "vmax", "vmin", "vbroadcast", "vperm", "vgather")


def counts(asm: str) -> dict[str, int]:
    c: collections.Counter[str] = collections.Counter()
    for raw in asm.splitlines():
        line = raw.strip()
        if not line or line.startswith((".", "#")) or line.endswith(":"):
            continue
        op = line.split()[0]
        c["instructions"] += 1
        if re.search(r"\((%rsp|%rbp)\)", line):
            src_dst = line.split(None, 1)[1] if " " in line or "\t" in line else ""
            c["stack store" if re.search(r"\((%rsp|%rbp)\)\s*$", src_dst) else "stack load"] += 1
        for k in KINDS:
            if op.startswith(k):
                width = "pd" if op.endswith("pd") else ("sd" if op.endswith("sd") else "")
                reg = "zmm" if "zmm" in line else ("ymm" if "ymm" in line else "xmm")
                c[f"{k}{width}/{reg}" if width else k] += 1
    return dict(c)


def main() -> None:
    n = lanes.LANES
    v, Y, C, K = np.zeros(n), np.zeros(24 * n), np.zeros(400 * n), np.zeros(24 * n)
    t0 = time.process_time()
    lanes._rhs(v, Y, C, v, K)
    lanes._rk4(v, v, Y, C, v, K, *(K.copy() for _ in range(5)), v.copy(), K.copy())
    print(f"{ROOT}: lanes._FM = {lanes._FM!r}; compiled in {time.process_time() - t0:.1f} CPU-s")
    for f in (lanes._rhs, lanes._rk4):
        asm = next(iter(f.inspect_asm().values()))
        if SAVE:
            Path(f"{SAVE}_{f.__name__}.s").write_text(asm)
        c = counts(asm)
        main_keys = ["instructions", "stack load", "stack store"]
        print(f"{f.__name__}: " + ", ".join(f"{k} {c.get(k, 0)}" for k in main_keys))
        print("   " + ", ".join(f"{k} {v}" for k, v in sorted(c.items(), key=lambda kv: -kv[1])
                                 if k not in main_keys))


if __name__ == "__main__":
    main()
