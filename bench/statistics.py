"""Benchmark of the statistics layer on the paper's case (Jeyakumar & Nageswara Rao 2006), and its
Table 4 comparison.

Prints: the FOSM compute time (eqs 21-22, 2n+1 cases in one batch) after JIT warm-up; the cost of
sampling vs integrating vs reducing one Monte Carlo block; a baseline of a per-case loop over
``scipy.integrate.solve_ivp`` (RK45, rtol 1e-9, atol 1e-12) on the kernel's own right-hand side
(``separation.rhs``, batch of 1) to the quarter period, and the engine's throughput against it; a
Monte Carlo of ``--samples`` (default 1,000,000) samples with wall time and peak memory; then the
paper's Table 4, body rates, v_R and d_R beside FOSM (direct and post-processed) and Monte Carlo.

    .venv/bin/python bench/statistics.py [--samples N] [--seed S] [--json OUT]

Timings depend on the machine; nothing here is asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time

import numpy as np
from scipy.integrate import solve_ivp

from sepengine import dispersion, separation, stepping
from sepengine import statistics as S
from sepengine.analysis import AnalysisSpec
from sepengine.examples import jeyakumar2006
from sepengine.results import outputs

#: Table 4 of the paper: (expected value, standard deviation) per dof and body.
TABLE4 = {
    "v_x_m_s": ((1.37196, 0.01089), (1.36914, 0.00609)),
    "v_y_m_s": ((-0.28197, 0.05270), (-0.16397, 0.02479)),
    "v_z_m_s": ((0.4754, 0.00373), (-0.49118, 0.00282)),
    "x_m": ((0.10321, 0.00102), (0.10321, 0.00092)),
    "y_m": ((-0.01211, 0.00012), (-0.01219, 0.00012)),
    "z_m": ((4.36191, 0.00173), (-2.18456, 0.05)),
    "r_deg_s": ((1.49115, 1.0214), (0.06419, 0.66693)),
    "q_deg_s": ((0.06009, 0.11469), (-0.04549, 0.02467)),
    "p_deg_s": ((0.02311, 0.01022), (-0.00173, 0.00587)),
    "psi_deg": ((1.21645, 0.10326), (1.05495, 0.10136)),
    "theta_deg": ((142.18363, 0.011), (142.17345, 0.00236)),
    "phi_deg": ((-0.06893, 0.00099), (-0.07131, 0.00057)),
}
#: Sec. 4 text: (expected value, E - 3 sigma or None, E + 3 sigma) of the derived outputs.
DERIVED = {
    "body_rate_deg_s.ongoing": (1.49762, None, 4.55899),
    "body_rate_deg_s.spent": (1.02737, None, 2.65991),
    "relative_velocity_m_s": (0.97488, 0.94954, 1.00023),
    "relative_distance_m": (6.54609, 6.39599, 6.69618),
}


def _median_time(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def _baseline(case, n_cases: int) -> tuple[float, float]:
    """Cases/s of a per-case solve_ivp loop (RK45, rtol 1e-9, atol 1e-12) to the quarter period,
    and the largest relative difference of its final state from the engine's (same cases)."""
    plan = S.plan_montecarlo(case, n_cases, seed=7, block_size=n_cases)
    values = S.block_values(plan, 0)
    ok, _ = dispersion.validity(case, plan.params, values)
    arrays = dispersion.apply(plan.base, plan.params, values[ok])
    res = separation.simulate(arrays.params, arrays.springs, arrays.points, case.integration.step)
    worst = 0.0
    separation.rhs(0.0, res.y0[:1], arrays.params[:1], arrays.springs[:1])  # compile rhs outside the timing
    t0 = time.perf_counter()
    for i in range(arrays.size):
        p, s = arrays.params[i:i + 1], arrays.springs[i:i + 1]
        sol = solve_ivp(lambda t, y: separation.rhs(t, y[None, :], p, s)[0], (0.0, float(res.quarter_period_s[i])),
                        res.y0[i], method="RK45", rtol=1e-9, atol=1e-12)
        scale = np.maximum(np.abs(sol.y[:, -1]), 1e-6)
        worst = max(worst, float(np.max(np.abs(sol.y[:, -1] - res.y_final[i]) / scale)))
    return arrays.size / (time.perf_counter() - t0), worst


def _phases(plan, blocks: int) -> dict[str, float]:
    """Seconds per block spent sampling (draw, validity, batch build), integrating (kernel and
    outputs), and reducing (moments, tails, histogram)."""
    t_s = t_i = t_r = 0.0
    names = [p.name for p in plan.case.critical_pairs]
    acc = S.empty_partial(plan)
    for k in range(blocks):
        t = time.perf_counter()
        values = S.block_values(plan, k)
        ok, reasons = dispersion.validity(plan.case, plan.params, values)
        arrays = dispersion.apply(plan.base, plan.params, values[ok])
        t_s += time.perf_counter() - t
        t = time.perf_counter()
        res = separation.simulate(arrays.params, arrays.springs, arrays.points, plan.case.integration.step)
        out = outputs(arrays.params, res, names)
        psi = np.stack([out[n] for n in plan.names], axis=1)
        t_i += time.perf_counter() - t
        t = time.perf_counter()
        S.reduce_block(plan, k, psi, res.status, reasons, acc)
        t_r += time.perf_counter() - t
    return {"sampling": t_s / blocks, "integration": t_i / blocks, "reduction": t_r / blocks}


def _verdict(ours: float, ref: float, ref_std: float) -> str:
    """E: a match when within a quarter of the paper's standard deviation (a shift that moves no
    band materially) or within 0.1 %; std: a match when within 5 %."""
    return "match" if abs(ours - ref) <= max(0.25 * ref_std, 1e-3 * abs(ref)) else "differs"


def _std_verdict(ours: float, ref: float) -> str:
    return "match" if abs(ours - ref) <= 0.05 * ref else "differs"


def table4(fosm_stats: dict, post: dict, mc: dict) -> str:
    """Markdown: Table 4 and the Sec. 4 derived numbers beside FOSM (direct, post-processed) and MC."""
    lines = ["| output | paper E | FOSM E | rel. err. | (E - paper)/paper std | MC mean | paper std | FOSM std | "
             "rel. err. | MC std | verdict E, std |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for dof, (ong, spt) in TABLE4.items():
        for body, (e, s) in (("ongoing", ong), ("spent", spt)):
            name = f"{body}.{dof}"
            f, m = fosm_stats[name], mc[name]
            lines.append(
                f"| {name} | {e:.6g} | {f['mean']:.6g} | {(f['mean'] - e) / abs(e):+.1%} | {(f['mean'] - e) / s:+.2f} | "
                f"{m['mean']:.6g} | {s:.6g} | {f['std']:.6g} | {(f['std'] - s) / s:+.1%} | {m['std']:.6g} | "
                f"{_verdict(f['mean'], e, s)}, {_std_verdict(f['std'], s)} |")
    lines += ["", "| output | paper E [lower, upper] | FOSM direct E [lower, upper] | "
              "FOSM post-processed E [lower, upper] | MC mean [0.135 %, 99.865 %] | MC std |", "|---|---|---|---|---|---|"]

    def band(d: dict | None) -> str:
        if not d or d.get("mean") is None:
            return "-"
        return f"{d['mean']:.5f} [{d['lower']:.5f}, {d['upper']:.5f}]"

    for name, (e, lo, hi) in DERIVED.items():
        paper = f"{e} [{lo if lo is not None else '-'}, {hi}]"
        lines.append(f"| {name} | {paper} | {band(fosm_stats[name])} | {band(post.get(name))} | {band(mc[name])} | "
                     f"{mc[name]['std']:.5f} |")
    return "\n".join(lines)


def paper_norm_montecarlo(samples: int, seed: int) -> str:
    """The paper's own post-processing assumption tested by sampling: r, q, p independent normals
    with Table 4's means and standard deviations; |omega| statistics by eqs (21)-(22) beside the
    sampled mean, std and 0.135 % / 99.865 % points."""
    rng = np.random.default_rng(seed)
    lines = ["| body | eqs (21)-(22) E, std, E+3std | sampled mean, std | sampled 0.135 %, 99.865 % |", "|---|---|---|---|"]
    for b, body in enumerate(("ongoing", "spent")):
        m = np.array([TABLE4[d][b][0] for d in ("r_deg_s", "q_deg_s", "p_deg_s")])
        sd = np.array([TABLE4[d][b][1] for d in ("r_deg_s", "q_deg_s", "p_deg_s")])
        e, v = S.norm_postprocess(m, sd**2)
        w = np.linalg.norm(m + sd * rng.standard_normal((samples, 3)), axis=1)
        lo, hi = np.quantile(w, [S.TAIL_P, 1.0 - S.TAIL_P])
        lines.append(f"| {body} | {e:.5f}, {v ** 0.5:.5f}, {e + 3 * v ** 0.5:.5f} | {w.mean():.5f}, {w.std(ddof=1):.5f} | "
                     f"{lo:.5f}, {hi:.5f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=int, default=1_000_000)
    ap.add_argument("--seed", type=int, default=20061214)
    ap.add_argument("--baseline-cases", type=int, default=20)
    ap.add_argument("--json", help="write the Monte Carlo analysis result here")
    args = ap.parse_args(argv)
    case = stepping.resolved(jeyakumar2006())
    print(f"case {case.name}: step {case.integration.step} quarter periods, {len(dispersion.table(case))} dispersed "
          f"parameters, {os.cpu_count()} CPUs, numba threads {os.environ.get('NUMBA_NUM_THREADS', 'default')}")

    t = time.perf_counter()
    S.engine_fosm(case)
    print(f"JIT warm-up (first engine call in the process): {time.perf_counter() - t:.2f} s")
    t_fosm = _median_time(lambda: S.engine_fosm(case), 50)
    print(f"FOSM (2n+1 = {2 * len(dispersion.table(case)) + 1} cases, one batch): median {t_fosm * 1e3:.2f} ms "
          f"(target < 20 ms)")

    plan = S.plan_montecarlo(case, 10 * S.BLOCK_SIZE, seed=args.seed)
    ph = _phases(plan, 5)
    tot = sum(ph.values())
    print(f"one block of {S.BLOCK_SIZE}: sampling {ph['sampling'] * 1e3:.1f} ms ({ph['sampling'] / tot:.1%}), "
          f"integration {ph['integration'] * 1e3:.1f} ms ({ph['integration'] / tot:.1%}), "
          f"reduction {ph['reduction'] * 1e3:.1f} ms ({ph['reduction'] / tot:.1%}); "
          f"engine {S.BLOCK_SIZE / ph['integration']:.0f} cases/s")

    rate_base, worst = _baseline(case, args.baseline_cases)
    print(f"baseline solve_ivp RK45 per-case loop: {rate_base:.2f} cases/s "
          f"(largest relative final-state difference from the engine at step {case.integration.step}: {worst:.2e})")

    ru0 = resource.getrusage(resource.RUSAGE_SELF)
    t = time.perf_counter()
    res = S.analyze(case, AnalysisSpec(method="montecarlo", samples=args.samples, seed=args.seed))
    dt = time.perf_counter() - t
    ru1 = resource.getrusage(resource.RUSAGE_SELF)
    cpu = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
    rate = args.samples / dt
    # CPU seconds per wall second: how many cores the run actually got (the machine may be shared)
    print(f"Monte Carlo {args.samples} samples: {dt:.1f} s ({rate:.0f} samples/s; target 1e6 in < 30 s), "
          f"{cpu / dt:.2f} cores busy on average (load average now {os.getloadavg()[0]:.2f}); "
          f"peak RSS of the process {ru1.ru_maxrss / 1024.0:.0f} MiB (before the run {ru0.ru_maxrss / 1024.0:.0f} MiB)")
    print(f"per case per busy core: {cpu / args.samples * 1e6:.0f} us; 1e6 samples on 2 fully busy cores: "
          f"{cpu / args.samples * 1e6 / 2.0:.0f} s")
    print(f"engine Monte Carlo throughput / solve_ivp baseline: {rate / rate_base:.0f}x")
    print(f"invalid samples {res['invalid_samples']} ({res['invalid_samples'] / args.samples:.3%}) "
          f"{res['invalid_reasons']}; failed {res['failed_samples']}")
    flagged = [n for n, row in (res["comparison"] or {}).items() if row["flag"]]
    print(f"FOSM vs MC flagged: {flagged}")
    print()
    print(table4(res["fosm"]["statistics"], res["fosm"]["statistics_postprocessed"], res["statistics"]))
    print()
    print(f"the paper's |omega| post-processing on its own Table 4 inputs, sampled ({args.samples} samples):")
    print(paper_norm_montecarlo(args.samples, args.seed))
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(res, fh, indent=1, allow_nan=False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
