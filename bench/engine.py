"""Throughput, memory, compile time and accuracy of the separation kernel, against a SciPy baseline.

    .venv/bin/python bench/engine.py            # full run (a few minutes)
    .venv/bin/python bench/engine.py --quick    # smaller batches (well under a minute)
    .venv/bin/python bench/engine.py --json out.json

What it measures, all in one run:

* JIT: cold compile (empty numba cache) and cached load, each in a fresh subprocess with its own
  NUMBA_CACHE_DIR (so the project's cache is not touched);
* baseline: a per-case loop over scipy.integrate.solve_ivp (RK45, rtol 1e-9, atol 1e-12) on the
  kernel's own right-hand side (``separation.rhs`` with a batch of one) to the quarter period;
* cases/s of ``simulate`` for batches of 1, 1,000 and 100,000 copies of the paper case
  (examples.jeyakumar2006, paper spring model, gravity on) at the paper model's default step
  (case.DEFAULT_STEP, or Integration().step) and at 0.001, best and median of repeated runs, each
  as a ratio to the baseline, plus cases per CPU-second; the contact model on 1,000 cases at its
  own default step;
* the compression-driven spring models (``contact`` and ``plunger`` on the paper's case, ``plunger``
  with a measured-style force curve on ``smallsat_ring``): Monte Carlo draws of each case on the
  lane kernel against the scalar kernel in the same minute, cases/s and case-steps/s, at the
  model's default step and at the largest step whose release outputs meet 1e-8 of their scale
  against step/8 on 200 dispersed draws;
* peak memory: tracemalloc peak of one 100,000-case ``simulate`` (NumPy-side allocations) and the
  process's max RSS;
* accuracy of each step: |difference| of v_R, d_R and |omega| at spring release against a
  fine-step (1e-4) reference, paper and contact models, and the baseline's own difference.

The machine is shared: timings are best-of-n wall time; the median is printed beside it.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
# --root PATH benchmarks the sepengine package of another tree (e.g. an older commit, unpacked with
# `git archive <commit> sepengine | tar -x -C PATH`) with this script; read before the imports.
if "--root" in sys.argv:
    ROOT = Path(sys.argv[sys.argv.index("--root") + 1]).resolve()
sys.path.insert(0, str(ROOT))

from sepengine import layout as L
from sepengine.batch import pack, tile
from sepengine.case import Integration
from sepengine.examples import jeyakumar2006
from sepengine.results import release_outputs
from sepengine.separation import rhs, simulate

_FIRST_CALL = """
import time, sys
sys.path.insert(0, {root!r})
t0 = time.perf_counter()
from sepengine.batch import pack, tile
from sepengine.examples import jeyakumar2006
from sepengine.separation import simulate
t1 = time.perf_counter()
a = pack(jeyakumar2006())
simulate(a.params, a.springs, a.points, 0.02)
b = tile(a, 32)  # a batch: the lane kernel, where the tree has one
simulate(b.params, b.springs, b.points, 0.02)
a.params[:, {model}] = 1.0
simulate(a.params, a.springs, a.points, 0.02)
t2 = time.perf_counter()
print(t1 - t0, t2 - t1)
"""


def jit_times() -> dict[str, float]:
    """Cold compile and cached load of the kernels (first simulate calls: one paper case, a batch
    of 32, one contact case), fresh processes."""
    code = _FIRST_CALL.format(root=str(ROOT), model=L.SPRING_MODEL)
    out = {}
    with tempfile.TemporaryDirectory() as d:
        env = dict(os.environ, NUMBA_CACHE_DIR=d)
        for label in ("cold_compile_s", "cached_load_s"):
            r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
            imp, first = map(float, r.stdout.split())
            out[label] = first
            out["import_s"] = imp
    return out


def default_steps() -> dict[str, float]:
    """The converged default step of each spring model (case.DEFAULT_STEP when the case schema has
    one, else Integration().step for both)."""
    try:
        from sepengine.case import DEFAULT_STEP

        return {k: float(v) for k, v in DEFAULT_STEP.items()}
    except ImportError:
        s = float(Integration().step)
        return {"paper": s, "contact": s}


def nominal(model: float = L.SPRING_MODEL_PAPER):
    a = pack(jeyakumar2006())
    a.params[:, L.SPRING_MODEL] = model
    return a


def time_batch(a, step: float, reps: int, kernel: str | None = None) -> tuple[float, float, float]:
    """(best, median) wall-clock cases/s of simulate on batch a, and cases per CPU-second (all
    threads; the per-core cost, which a busy machine distorts much less than wall time).
    ``kernel`` forces separation.simulate's kernel ("scalar" / "lanes"; None: its default)."""
    n = a.size
    ts, cs = [], []
    kw = {} if kernel is None else {"kernel": kernel}
    for _ in range(reps):
        c0 = time.process_time()
        t0 = time.perf_counter()
        simulate(a.params, a.springs, a.points, step, **kw)
        ts.append(time.perf_counter() - t0)
        cs.append(time.process_time() - c0)
    return n / min(ts), n / float(np.median(ts)), n / min(cs)


def baseline_solve_ivp(n_cases: int, model: float = L.SPRING_MODEL_PAPER) -> tuple[float, np.ndarray]:
    """cases/s of a per-case solve_ivp loop on the kernel's rhs, and the final state of the case."""
    from scipy.integrate import solve_ivp

    a = nominal(model)
    r = simulate(a.params, a.springs, a.points, 0.02)
    tq = float(r.quarter_period_s[0])
    y0 = r.y0[0].copy()
    p, s = a.params, a.springs

    def f(t, y):
        return rhs(t, y[None, :], p, s)[0]

    f(0.0, y0)  # compile
    t0 = time.perf_counter()
    for _ in range(n_cases):
        sol = solve_ivp(f, (0.0, tq), y0, method="RK45", rtol=1e-9, atol=1e-12)
    dt = time.perf_counter() - t0
    return n_cases / dt, sol.y[:, -1]  # best-effort wall clock, single thread


def metrics(a, y: np.ndarray, like) -> dict[str, float]:
    """v_R, d_R, |omega| of both bodies for state(s) y taken as the release state."""
    res = dataclasses.replace(like, y_release=np.atleast_2d(y))
    o = release_outputs(a.params, res)
    return {
        "v_R_m_s": float(o["relative_velocity_m_s"][0]),
        "d_R_m": float(o["relative_distance_m"][0]),
        "omega_ongoing_deg_s": float(o["body_rate_deg_s.ongoing"][0]),
        "omega_spent_deg_s": float(o["body_rate_deg_s.spent"][0]),
    }


def accuracy(steps: list[float], ivp_final: np.ndarray) -> dict:
    """|metric(step) - metric(1e-4)| at release, paper and contact models."""
    out = {}
    for model, name in ((L.SPRING_MODEL_PAPER, "paper"), (L.SPRING_MODEL_CONTACT, "contact")):
        a = nominal(model)
        ref_res = simulate(a.params, a.springs, a.points, 1e-4)
        ref = metrics(a, ref_res.y_release, ref_res)
        rows = {"reference_step_1e-4": ref}
        for st in steps:
            r = simulate(a.params, a.springs, a.points, st)
            m = metrics(a, r.y_release, r)
            rows[f"{st:g}"] = {k: abs(m[k] - ref[k]) for k in ref} | {"rk4_steps": int(r.steps[0])}
        if model == L.SPRING_MODEL_PAPER:
            m = metrics(a, ivp_final, ref_res)
            rows["solve_ivp_RK45_1e-9"] = {k: abs(m[k] - ref[k]) for k in ref}
        out[name] = rows
    return out



# ----------------------------------------------------------------------------- compression-driven models

#: The compression-driven Monte Carlo figures (issue 13 item 4): name -> (example, spring model).
SPRING_CASES = {"contact": ("jeyakumar2006", L.SPRING_MODEL_CONTACT),
                "plunger": ("jeyakumar2006", L.SPRING_MODEL_PLUNGER),
                "plunger, curve (smallsat_ring)": ("smallsat_ring", L.SPRING_MODEL_PLUNGER)}


def dispersed(example: str, model: float, n: int, seed: int = 1):
    """n valid Monte Carlo draws of an example case (its own tolerances) with the given spring model,
    as sepengine.montecarlo samples them."""
    from sepengine import dispersion
    from sepengine.batch import parameters
    from sepengine.examples import EXAMPLES

    case = EXAMPLES[example]()
    params = parameters(case)
    rng = np.random.default_rng(seed)
    values = dispersion.values_from_scores(params, dispersion.standard_scores(rng, int(n * 1.1) + 8, len(params)))
    ok, _ = dispersion.validity(case, params, values)
    a = dispersion.apply(pack(case), params, values[ok][:n])
    a.params[:, L.SPRING_MODEL] = model
    return a


def _release_metrics(a, r) -> np.ndarray:
    o = release_outputs(a.params, r)
    return np.stack([o["relative_velocity_m_s"], o["relative_distance_m"], o["body_rate_deg_s.ongoing"],
                     o["body_rate_deg_s.spent"]], axis=1)


def step_meeting(a, target: float = 1e-8, steps=(0.02, 0.01, 0.005, 0.0025, 0.00125, 0.000625)) -> tuple[float, dict]:
    """The largest step whose release outputs (v_R, d_R, |omega| of each body) on the draws ``a`` are
    within ``target`` of their scale (the largest |value| over the draws; the rates' scale floored
    at 1 deg/s) against the same draws at step/8, and the error at each step tried."""
    errs = {}
    best = None
    for st in steps:
        r = simulate(a.params, a.springs, a.points, st)
        ref = simulate(a.params, a.springs, a.points, st / 8)
        x, y = _release_metrics(a, r), _release_metrics(a, ref)
        scale = np.maximum(np.nanmax(np.abs(y), axis=0), np.array([0.0, 0.0, 1.0, 1.0]))
        errs[f"{st:g}"] = float(np.nanmax(np.abs(x - y) / scale))
        if errs[f"{st:g}"] <= target and best is None:
            best = st
        if best is not None and errs[f"{st:g}"] <= target * 1e-2:
            break
    return (best if best is not None else steps[-1]), errs


def spring_throughput(n: int, reps: int, defaults: dict[str, float]) -> dict:
    """Monte Carlo throughput of the compression-driven models, lane kernel against scalar kernel in
    the same minute, at the model's default step and at the step meeting 1e-8 on dispersed draws."""
    out: dict = {}
    print(f"\ncompression-driven spring models, Monte Carlo draws (each case's own tolerances), {n:,} cases:")
    print(f"{'case':>31} {'step':>8} {'steps':>6} {'kernel':>7} {'cases/s':>9} {'M case-steps/s':>15} "
          f"{'cases/CPU-s':>12} {'lanes/scalar':>13}")
    for name, (example, model) in SPRING_CASES.items():
        small = dispersed(example, model, 200, seed=3)
        st_acc, errs = step_meeting(small)
        a = dispersed(example, model, n)
        rows = {"step_meeting_1e-8": st_acc, "step_errors": errs}
        default_step = defaults["contact" if model == L.SPRING_MODEL_CONTACT else "plunger"]
        for st, tag in ((default_step, "default"), (st_acc, "1e-8")):
            res = {}
            for kernel in ("lanes", "scalar"):
                best, med, cpu = time_batch(a, st, reps if kernel == "lanes" else max(1, reps - 1), kernel=kernel)
                r = simulate(a.params[:64], a.springs[:64], a.points[:64], st)
                steps = float(np.mean(r.steps))
                res[kernel] = {"best_cases_s": best, "median_cases_s": med, "cases_per_cpu_s": cpu,
                               "mean_steps": steps, "case_steps_s": best * steps}
            ratio = res["lanes"]["best_cases_s"] / res["scalar"]["best_cases_s"]
            rows[tag] = res | {"step": st, "lanes_over_scalar": ratio}
            for kernel in ("lanes", "scalar"):
                v = res[kernel]
                print(f"{name:>31} {st:>8g} {v['mean_steps']:>6.0f} {kernel:>7} {v['best_cases_s']:>9,.0f} "
                      f"{v['case_steps_s'] / 1e6:>15.2f} {v['cases_per_cpu_s']:>12,.0f} "
                      + (f"{ratio:>12.2f}x" if kernel == "lanes" else ""))
        print(f"{'':>31} step meeting 1e-8 on 200 draws: {st_acc:g}  (errors against step/8: "
              + ", ".join(f"{k}: {v:.1e}" for k, v in errs.items()) + ")")
        out[name] = rows
    return out


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="smaller batches and fewer repetitions")
    ap.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    ap.add_argument("--root", type=Path, help="benchmark the sepengine package under this directory")
    ap.add_argument("--no-jit", action="store_true", help="skip the cold-compile / cached-load subprocesses")
    args = ap.parse_args(argv)

    import numba

    defaults = default_steps()
    default_step = defaults["paper"]
    steps = [default_step] + ([0.001] if default_step != 0.001 else [])
    sizes = [1, 1000, 20000] if args.quick else [1, 1000, 100000]
    report: dict = {
        "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
        "machine": {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
                    "numba": numba.__version__, "numba_threads": numba.get_num_threads(),
                    "python": platform.python_version()},
        "default_steps": defaults,
    }
    import sepengine

    report["package"] = str(Path(sepengine.__file__).parent)
    print(f"sepengine kernel benchmark  {report['date_utc']} UTC  {os.cpu_count()} cores, numba {numba.__version__} "
          f"({numba.get_num_threads()} threads), package {report['package']}")

    if not args.no_jit:
        jt = jit_times()
        report["jit"] = jt
        print(f"JIT: cold compile {jt['cold_compile_s']:.1f} s, cached load {jt['cached_load_s']:.2f} s "
              f"(first simulate calls: paper case, paper batch, contact case; package import {jt['import_s']:.2f} s)")

    a1 = nominal()
    simulate(a1.params, a1.springs, a1.points, default_step)  # load / compile here
    print(f"threading layer: {numba.threading_layer()}")
    report["machine"]["threading_layer"] = numba.threading_layer()

    n_ivp = 5 if args.quick else 15
    base, ivp_final = baseline_solve_ivp(n_ivp)
    report["baseline_solve_ivp_cases_s"] = base
    print(f"baseline: solve_ivp RK45 rtol 1e-9 atol 1e-12 on separation.rhs, per-case loop: {base:.1f} cases/s "
          f"({n_ivp} cases)")

    has_kernels = "kernel" in inspect.signature(simulate).parameters  # not in trees before the lane kernel
    print(f"\n{'step':>7} {'batch':>8} {'best cases/s':>13} {'median':>10} {'x baseline':>11} {'cases/CPU-s':>12}"
          + (f" {'scalar kernel cases/s':>22} {'x scalar':>9}" if has_kernels else ""))
    thr = {}
    for st in steps:
        for n in sizes:
            work = n / st  # RK4 steps in the batch, roughly
            reps = max(1, min(7, int(2e6 / max(work, 1.0))))
            if n == 1:
                reps = 50 if st >= 0.01 else 20
            a = tile(a1, n)
            best, med, cpu = time_batch(a, st, reps)
            thr[f"{st:g}/{n}"] = {"best_cases_s": best, "median_cases_s": med, "reps": reps, "x_baseline": best / base,
                                  "cases_per_cpu_s": cpu}
            line = f"{st:>7g} {n:>8,} {best:>13,.0f} {med:>10,.0f} {best / base:>10,.1f}x {cpu:>12,.0f}"
            if has_kernels and n > 1:
                # the same batch on the scalar kernel, in the same minute (fewer repetitions)
                sb, _, sc = time_batch(a, st, max(1, reps // 2), kernel="scalar")
                thr[f"{st:g}/{n}"].update(scalar_best_cases_s=sb, scalar_cases_per_cpu_s=sc, x_scalar=best / sb)
                line += f" {sb:>22,.0f} {best / sb:>8,.2f}x"
            print(line)
    report["throughput"] = thr
    ac = tile(nominal(L.SPRING_MODEL_CONTACT), 1000)
    for st in sorted({defaults["contact"], default_step, 0.001}, reverse=True):
        best, med, cpu = time_batch(ac, st, 3)
        thr[f"contact/{st:g}/1000"] = {"best_cases_s": best, "median_cases_s": med, "x_baseline": best / base,
                                       "cases_per_cpu_s": cpu}
        tag = " (contact default)" if st == defaults["contact"] else ""
        print(f"contact model, step {st:g}{tag}, 1,000 cases: {best:,.0f} cases/s (median {med:,.0f}, "
              f"{cpu:,.0f} per CPU-s, {best / base:,.1f}x baseline)")

    if has_kernels and "plunger" in defaults:
        n_spr = 2000 if args.quick else 10000
        report["springs"] = spring_throughput(n_spr, 2 if args.quick else 3, defaults)

    n_mem = sizes[-1]
    a = tile(a1, n_mem)
    tracemalloc.start()
    r = simulate(a.params, a.springs, a.points, default_step)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    out_bytes = sum(v.nbytes for v in vars(r).values() if isinstance(v, np.ndarray))
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    report["memory"] = {"cases": n_mem, "tracemalloc_peak_mib": peak / 2**20, "outputs_mib": out_bytes / 2**20,
                        "inputs_mib": (a.params.nbytes + a.springs.nbytes + a.points.nbytes) / 2**20,
                        "max_rss_mib": rss}
    print(f"\nmemory, {n_mem:,} cases: simulate peak (tracemalloc) {peak / 2**20:.1f} MiB, of which outputs "
          f"{out_bytes / 2**20:.1f} MiB; inputs {report['memory']['inputs_mib']:.1f} MiB; process max RSS {rss:.0f} MiB")

    acc_steps = sorted({default_step, defaults["contact"], 0.05, 0.02, 0.01, 0.005, 0.0025, 0.002, 0.001}, reverse=True)
    acc = accuracy(acc_steps, ivp_final)
    report["accuracy"] = acc
    for model, rows in acc.items():
        ref = rows["reference_step_1e-4"]
        print(f"\naccuracy at release, {model} model: |x(step) - x(step 1e-4)|;  reference v_R {ref['v_R_m_s']:.9f} m/s, "
              f"d_R {ref['d_R_m']:.9f} m, |w| {ref['omega_ongoing_deg_s']:.9f} / {ref['omega_spent_deg_s']:.9f} deg/s")
        print(f"{'step':>20} {'RK4 steps':>9} {'v_R m/s':>10} {'d_R m':>10} {'|w|_M deg/s':>12} {'|w|_S deg/s':>12}")
        for k, v in rows.items():
            if k.startswith("reference"):
                continue
            print(f"{k:>20} {v.get('rk4_steps', ''):>9} {v['v_R_m_s']:>10.1e} {v['d_R_m']:>10.1e} "
                  f"{v['omega_ongoing_deg_s']:>12.1e} {v['omega_spent_deg_s']:>12.1e}")
    if args.json:
        args.json.write_text(json.dumps(report, indent=2))
    return report


if __name__ == "__main__":
    main()
