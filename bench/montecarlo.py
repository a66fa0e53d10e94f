"""Whole-process Monte Carlo of the paper's case (issue 14), beside a solve_ivp baseline measured
in the same run.

    .venv/bin/python bench/montecarlo.py                    # 10^5 and 10^6 samples (a few minutes)
    .venv/bin/python bench/montecarlo.py --samples 100000   # one size
    .venv/bin/python bench/montecarlo.py --json out.json

What it prints, all from one run:

* the machine: CPUs, load average before and after (the machine is shared: say so beside any figure);
* baseline: a per-case loop over scipy.integrate.solve_ivp (RK45, rtol 1e-9, atol 1e-12) on the
  kernel's right-hand side to the quarter period, cases/s;
* the step the accuracy target chooses for the paper's case (``sepengine.stepping``), its estimated
  error, and what the choice costs;
* at that step, a batch of 100,000 dispersed draws of the paper's case (the Monte Carlo's own first
  draws): cases/s of ``simulate`` (best of 3) and the largest error of the outputs the target covers
  against a step/8 reference of the same batch (relative with the convergence study's floors);
* the whole ``sepengine analyze CASE --method montecarlo --samples N --seed 7 --json`` process per N,
  under ``/usr/bin/time -v``: wall, CPU, max RSS, and cases/s = N / wall;
* the in-process split of a Monte Carlo's blocks: sampling (draws, validity, batch), kernel
  (``simulate``), outputs (eqs 18-20), reductions (moments, tails, histograms), as fractions;
* FOSM of the paper's case: compute time (best of 5) and its parts (step choice, the 2n+1
  integrations, the norm bands and flags).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sepengine import dispersion, fosm, separation, statistics, stepping
from sepengine.analysis import AnalysisSpec, run_analysis
from sepengine.batch import pack
from sepengine.examples import jeyakumar2006
from sepengine.results import outputs


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def baseline(case, n_cases: int) -> float:
    """cases/s of a per-case solve_ivp loop to the quarter period (the nominal case)."""
    from scipy.integrate import solve_ivp

    c = stepping.resolved(case)
    a = pack(c)
    r = separation.simulate(a.params, a.springs, a.points, c.integration.step)
    tq, y0 = float(r.quarter_period_s[0]), r.y0[0].copy()

    def f(t, y):
        return separation.rhs(t, y[None, :], a.params, a.springs)[0]

    f(0.0, y0)
    t0 = time.perf_counter()
    for _ in range(n_cases):
        solve_ivp(f, (0.0, tq), y0, method="RK45", rtol=1e-9, atol=1e-12)
    return n_cases / (time.perf_counter() - t0)


def step_at_scale(case, batch: int) -> dict:
    """The chosen step, its cost, and the batch's throughput and error at it against step/8."""
    t = time.perf_counter()
    choice = stepping.choose_step(case)
    cost = []
    for _ in range(5):
        t = time.perf_counter()
        stepping.choose_step(case)
        cost.append(time.perf_counter() - t)
    c = choice.case
    plan = statistics.plan_montecarlo(c, batch, 7, block_size=batch)
    values, ok, _ = statistics.block_sample(plan, 0)
    arrays = dispersion.apply(plan.base, plan.params, values[ok])
    h = choice.step
    times = []
    for _ in range(3):
        t = time.perf_counter()
        res = separation.simulate(arrays.params, arrays.springs, arrays.points, h)
        times.append(time.perf_counter() - t)
    ref = separation.simulate(arrays.params, arrays.springs, arrays.points, h / 8)
    names = stepping.quantity_names(c)
    floors = np.array([stepping.floor_of(n) for n in names])
    y = np.stack([outputs(arrays.params, res)[n] for n in names], axis=1)
    r = np.stack([outputs(arrays.params, ref)[n] for n in names], axis=1)
    err = np.abs(y - r) / np.maximum(np.abs(r), floors)
    worst = np.unravel_index(int(np.nanargmax(err)), err.shape)
    return {"step": h, "steps_per_tq": round(1 / h), "source": choice.source, "estimated_error": choice.estimated_error,
            "error_quantity": choice.error_quantity, "choice_ms": 1e3 * min(cost), "choice_integrations": choice.integrations,
            "batch": int(arrays.size), "cases_per_s": arrays.size / min(times),
            "max_error_vs_step_over_8": float(np.nanmax(err)), "worst_quantity": names[worst[1]],
            "target": choice.target, "all_ok": bool(np.all(res.status == 0))}


def whole_process(case_path: str, samples: int) -> dict:
    """``sepengine analyze`` in its own process under /usr/bin/time -v."""
    cmd = ["/usr/bin/time", "-v", sys.executable, "-m", "sepengine.cli", "analyze", case_path, "--method",
           "montecarlo", "--samples", str(samples), "--seed", "7", "--json"]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    with tempfile.TemporaryFile() as out:
        t = time.perf_counter()
        p = subprocess.run(cmd, stdout=out, stderr=subprocess.PIPE, env=env, cwd=str(ROOT), check=True)
        wall = time.perf_counter() - t
        out.seek(0)
        result = json.load(out)
    err = p.stderr.decode()

    def field(name: str) -> str:
        m = re.search(rf"{re.escape(name)}: (.*)", err)
        return m.group(1).strip() if m else ""

    return {"samples": samples, "wall_s": wall, "user_s": float(field("User time (seconds)")),
            "sys_s": float(field("System time (seconds)")), "max_rss_mib": int(field("Maximum resident set size (kbytes)")) / 1024,
            "cases_per_s": samples / wall, "valid_samples": result["valid_samples"], "step": result["engine"]["step"],
            "status": result["status"]}


def split(case, blocks: int) -> dict:
    """Seconds per part of a Monte Carlo block (as montecarlo._block does them), wall and process
    CPU (every thread), after one block that is not counted (first calls load compiled code)."""
    plan = statistics.plan_montecarlo(stepping.resolved(case), (blocks + 1) * statistics.BLOCK_SIZE, 7)
    names = [p.name for p in plan.case.critical_pairs]
    acc = statistics.empty_partial(plan)
    keys = ("sampling", "kernel", "outputs", "reductions")
    wall = dict.fromkeys(keys, 0.0)
    cpu = dict.fromkeys(keys, 0.0)
    for k in range(blocks + 1):
        marks = [(time.perf_counter(), time.process_time())]
        values, ok, reasons = statistics.block_sample(plan, k)
        arrays = dispersion.apply(plan.base, plan.params, values[ok])
        marks.append((time.perf_counter(), time.process_time()))
        res = separation.simulate(arrays.params, arrays.springs, arrays.points, plan.case.integration.step)
        marks.append((time.perf_counter(), time.process_time()))
        out = outputs(arrays.params, res, names)
        psi = np.stack([out[n] for n in plan.names], axis=1)
        marks.append((time.perf_counter(), time.process_time()))
        statistics.reduce_block(plan, k, psi, res.status, reasons, acc)
        marks.append((time.perf_counter(), time.process_time()))
        if k == 0:
            continue
        for i, key in enumerate(keys):
            wall[key] += marks[i + 1][0] - marks[i][0]
            cpu[key] += marks[i + 1][1] - marks[i][1]
    tw, tc = sum(wall.values()), sum(cpu.values())
    return {"blocks": blocks, "wall_s": wall, "cpu_s": cpu, "fractions": {k: v / tw for k, v in wall.items()},
            "cpu_fractions": {k: v / tc for k, v in cpu.items()}}


def fosm_cost(case) -> dict:
    """Best of 5 of the FOSM analysis and its parts: wall ms and process CPU ms."""
    spec = AnalysisSpec(method="fosm")
    run_analysis(case, spec)

    def best(fn) -> tuple[float, float]:
        ts, cs = [], []
        for _ in range(5):
            t, c = time.perf_counter(), time.process_time()
            fn()
            ts.append(time.perf_counter() - t)
            cs.append(time.process_time() - c)
        return 1e3 * min(ts), 1e3 * min(cs)

    c = stepping.resolved(case)
    f = fosm.engine_fosm(c)
    return {"fosm_ms": best(lambda: run_analysis(case, spec)), "choose_step_ms": best(lambda: stepping.choose_step(case)),
            "engine_fosm_ms": best(lambda: fosm.engine_fosm(c)), "bands_and_flags_ms": best(lambda: fosm.reliability(f))}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=int, nargs="+", default=[100_000, 1_000_000])
    ap.add_argument("--batch", type=int, default=100_000, help="the batch of the step check")
    ap.add_argument("--baseline-cases", type=int, default=20)
    ap.add_argument("--split-blocks", type=int, default=25)
    ap.add_argument("--split-only", action="store_true", help="only the block split and the FOSM cost")
    ap.add_argument("--json", help="write the figures here")
    args = ap.parse_args(argv)
    case = jeyakumar2006()
    out: dict = {"cpus": os.cpu_count(), "load_before": _load()}
    print(f"{os.cpu_count()} CPUs, numba threads {os.environ.get('NUMBA_NUM_THREADS', 'default')}, "
          f"load average {out['load_before']} (the machine is shared)")
    with tempfile.TemporaryDirectory() as tmp:
        if args.split_only:
            args.samples = []
        case_path = str(Path(tmp) / "case.json")
        Path(case_path).write_text(case.model_dump_json(indent=2))
        if not args.split_only:
            whole_process(case_path, 2_000)  # load the kernels' cache once (a cold compile would be timed otherwise)
        out["baseline_cases_per_s"] = baseline(case, args.baseline_cases)
        print(f"baseline solve_ivp (RK45, rtol 1e-9): {out['baseline_cases_per_s']:,.0f} cases/s")
        s = out["step"] = step_at_scale(case, args.batch if not args.split_only else 8192)
        print(f"step chosen for target {s['target']:g}: {s['step']:.6g} t_q ({s['steps_per_tq']} steps per t_q, "
              f"{s['source']}), estimated error {s['estimated_error']:.2e} ({s['error_quantity']}); choice "
              f"{s['choice_ms']:.1f} ms, {s['choice_integrations']} nominal integrations")
        print(f"  batch {s['batch']:,} draws at that step: {s['cases_per_s']:,.0f} cases/s "
              f"({s['cases_per_s'] / out['baseline_cases_per_s']:.0f}x baseline); largest error vs step/8 "
              f"{s['max_error_vs_step_over_8']:.2e} ({s['worst_quantity']}) "
              f"{'<=' if s['max_error_vs_step_over_8'] <= s['target'] else '>'} target")
        out["runs"] = []
        for n in args.samples:
            r = whole_process(case_path, n)
            out["runs"].append(r)
            print(f"sepengine analyze --samples {n:,}: {r['wall_s']:.1f} s wall, {r['user_s'] + r['sys_s']:.1f} s CPU, "
                  f"max RSS {r['max_rss_mib']:.0f} MiB, {r['cases_per_s']:,.0f} cases/s "
                  f"({r['cases_per_s'] / out['baseline_cases_per_s']:.0f}x baseline), step {r['step']:.6g}, {r['status']}")
    sp = out["split"] = split(case, args.split_blocks)
    print(f"split of {sp['blocks']} blocks of {statistics.BLOCK_SIZE}, wall: " +
          ", ".join(f"{k} {100 * v:.1f} %" for k, v in sp["fractions"].items()) + "; CPU (all threads): " +
          ", ".join(f"{k} {100 * v:.1f} %" for k, v in sp["cpu_fractions"].items()))
    fc = out["fosm"] = fosm_cost(case)
    print("FOSM of the paper's case, best of 5, wall / CPU ms: " + ", ".join(
        f"{k.removesuffix('_ms')} {w:.1f} / {c:.1f}" for k, (w, c) in fc.items()))
    out["load_after"] = _load()
    print(f"load average after: {out['load_after']}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
