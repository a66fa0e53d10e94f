"""Reproduce the paper's case (Jeyakumar & Nageswara Rao 2006) and compare every published number.

Run:  .venv/bin/python validation/paper_case.py [--json validation/out/paper_case.json]

Prints the markdown tables of docs/validation.md ("The paper's case"), so they can be regenerated.
Every interpretation of the paper is an *input transformation* (of the packed arrays) or an
*output transformation* (of the final state); the kernel is never edited.  The engine's own
answer ("ours") is the physics as implemented: M = r x F of the force actually applied, eq (3)
products of inertia, CBI positions from the combined CG, bodies moving with the rotating
combined body at t = 0.

Step 0.001 t_q throughout (the paper's step; our RK4 error there is < 1e-12, docs/validation.md).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from paper_data import DOF, TABLE3, TABLE4_MEAN, TABLE4_STD, TEXT

from sepengine import layout as L
from sepengine.batch import CaseArrays, pack
from sepengine.examples import jeyakumar2006
from sepengine.frames import t_cbi_to_body
from sepengine.separation import simulate

DEG = math.pi / 180.0
STEP = 0.001
BODIES = ("ongoing", "spent")


# ----------------------------------------------------------------------------- input transforms
# Each takes a CaseArrays (batch of one) and edits it in place.

def disturbance(rate_deg_s: float) -> Callable[[CaseArrays], None]:
    """The separation-system disturbance on the yaw rate r of both bodies (Table 1 last row)."""
    def f(a: CaseArrays) -> None:
        a.params[:, L.DIST_RATE] = rate_deg_s * DEG
    return f


def flip_cg(body: int, axes: tuple[int, ...]) -> Callable[[CaseArrays], None]:
    """Negate a body's lateral CG offsets: in the paper spring model this flips the sign of that
    component of the spring moment (eq 15, arm = spring seat - CG) and nothing else of the
    dynamics (the initial lateral position changes too; see ``lateral_displacement``)."""
    cols = {0: L.B_CGX, 1: L.B_CGY}

    def f(a: CaseArrays) -> None:
        for ax in axes:
            a.params[:, L.BODY0 + body * L.N_BODY_PARAMS + cols[ax]] *= -1.0
    return f


def flip_products(a: CaseArrays) -> None:
    """Products of inertia with the other sign convention: Table 2's I_xy etc. taken as the
    off-diagonal tensor elements themselves instead of entering eq (3) negated."""
    for b in range(2):
        for col in (L.B_IXY, L.B_IXZ, L.B_IYZ):
            a.params[:, L.BODY0 + b * L.N_BODY_PARAMS + col] *= -1.0


def frequency_in_hz(a: CaseArrays) -> None:
    """f_S = (1/2 pi) sqrt(n kappa / m*) used as the argument of cos(f_S t) (eq 14 literally):
    kappa -> kappa/(2 pi)^2 gives w = f_S; xi -> xi (2 pi)^2 keeps the amplitude kappa xi."""
    a.springs[:, :, L.S_K] /= (2 * math.pi) ** 2
    a.springs[:, :, L.S_XI] *= (2 * math.pi) ** 2


def site(lon_deg: float | None = None, lat_gd_deg: float | None = None,
         az_deg: float | None = None) -> Callable[[CaseArrays], None]:
    """Replace the launch-site angles that build T_EL (eq 9)."""
    def f(a: CaseArrays) -> None:
        if lon_deg is not None:
            a.params[:, L.LON] = lon_deg * DEG
        if lat_gd_deg is not None:
            a.params[:, L.LAT_GD] = lat_gd_deg * DEG
        if az_deg is not None:
            a.params[:, L.AZ] = az_deg * DEG
    return f


def flip_position_z(a: CaseArrays) -> None:
    """Table 1's ECI position with the sign of Z_I reversed (+3.63485e5 m, 3.15 deg north instead
    of south): the position at which the paper's own gravity components are reproduced (lead c)."""
    a.params[:, L.RZ] *= -1.0


def spring_geometry(radius_m: float | None = None, compressed_m: float | None = None) -> Callable[[CaseArrays], None]:
    def f(a: CaseArrays) -> None:
        if radius_m is not None:
            a.springs[:, :, L.S_RADIUS] = radius_m
        if compressed_m is not None:
            a.springs[:, :, L.S_STATION_S] = a.springs[:, :, L.S_STATION_M] + compressed_m
    return f


def contact(a: CaseArrays) -> None:
    a.params[:, L.SPRING_MODEL] = L.SPRING_MODEL_CONTACT


# ----------------------------------------------------------------------------- output transforms
# Each maps (dof dict of one body, context) -> dof dict.

def _cbi(y: np.ndarray, p: np.ndarray, b: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """CBI velocity, position, angular velocity (rad/s) of body b from one 24-state."""
    o = 12 * b
    t = t_cbi_to_body(np.array([y[o + L.PSI]]), np.array([y[o + L.THETA]]), np.array([y[o + L.PHI]]),
                      p[[L.PSI0]], p[[L.THETA0]], p[[L.PHI0]])[0]
    return t.T @ y[o:o + 3], y[o + 3:o + 6].copy(), t.T @ y[o + 6:o + 9]


class Run:
    """One integration with the engine, and the 12 dof per body under output conventions."""

    def __init__(self, transforms: list[Callable[[CaseArrays], None]], step: float = STEP):
        self.arrays = pack(jeyakumar2006())
        for f in transforms:
            f(self.arrays)
        a = self.arrays
        self.res = simulate(a.params, a.springs, a.points, step)
        if self.res.status[0] != L.STATUS_OK:
            raise RuntimeError(L.STATUS_MESSAGES[int(self.res.status[0])])
        self.t = float(self.res.final_time_s[0])

    def dof(self, b: int, rest_start: bool = False, lateral_displacement: bool = False,
            omega_cross_r: bool = False) -> dict[str, float]:
        p = self.arrays.params[0]
        y = self.res.y_final[0]
        v, r, w = _cbi(y, p, b)
        v0, r0, _ = _cbi(self.res.y0[0], p, b)
        if rest_start:  # the bodies start at rest in CBI (no w0 x rho from the combined rotation)
            v = v - v0
            r = r - v0 * self.t
        if lateral_displacement:  # the paper's x, y: displacement from the initial lateral position
            r[:2] -= r0[:2]
        if omega_cross_r:  # hypothesis (d): the paper reports v + omega x r (CBI)
            v = v + np.cross(w, r)
        o = 12 * b
        vals = [*v, *r] + [y[o + i] / DEG for i in (L.R, L.Q, L.P, L.PSI, L.THETA, L.PHI)]
        return dict(zip(DOF, (float(x) for x in vals)))

    def metrics(self, **conv) -> dict[str, float]:
        """eqs (18)-(20) from the (possibly transformed) dof, plus the initial CG distance."""
        d = [self.dof(b, **conv) for b in range(2)]
        vr = math.sqrt(sum((d[0][k] - d[1][k]) ** 2 for k in DOF[:3]))
        dr = math.sqrt(sum((d[0][k] - d[1][k]) ** 2 for k in DOF[3:6]))
        y0 = self.res.y0[0]
        d0 = float(np.linalg.norm(y0[L.X:L.Z + 1] - y0[12 + L.X:12 + L.Z + 1]))
        d0_axial = abs(float(y0[L.Z] - y0[12 + L.Z]))
        return {
            "body_rate_ongoing_deg_s": math.sqrt(sum(d[0][k] ** 2 for k in DOF[6:9])),
            "body_rate_spent_deg_s": math.sqrt(sum(d[1][k] ** 2 for k in DOF[6:9])),
            "relative_velocity_m_s": vr, "relative_distance_m": dr,
            "initial_cg_distance_m": d0, "initial_axial_distance_m": d0_axial,
            "gap_m": dr - d0, "gap_axial_m": dr - d0_axial,
            "quarter_period_s": float(self.res.quarter_period_s[0]),
        }


# ----------------------------------------------------------------------------- scoring

def zscores(ours: dict[str, float], paper: dict[str, float], std: dict[str, float]) -> dict[str, float]:
    """(ours - paper) / sigma_paper: the error in units of the paper's own Table 4 spread."""
    return {k: (ours[k] - paper[k]) / std[k] for k in DOF}


def rel(ours: float, paper: float) -> float:
    return (ours - paper) / paper if paper else math.inf


#: Quantities whose value is dominated by a constant of the case (the initial attitude of Table 1,
#: the initial axial position): their verdict is on the change from t = 0, the part the dynamics
#: produce (psi0, theta0, phi0 from Table 1; z0 from the combined CG, which both sides share).
OFFSET_QUANTITIES = ("z_m", "psi_deg", "theta_deg", "phi_deg")


def verdict(ours: float, paper: float, initial: float = 0.0) -> str:
    """On the relative error of the value (or of its change from ``initial``, for
    OFFSET_QUANTITIES): match <= 0.5 %, close <= 5 %, else MISMATCH."""
    r = abs(rel(ours - initial, paper - initial))
    if r <= 5e-3:
        return "match"
    if r <= 5e-2:
        return "close"
    return "MISMATCH"


def initial_value(run: Run, b: int, k: str) -> float:
    if k not in OFFSET_QUANTITIES:
        return 0.0
    if k == "z_m":
        return float(run.res.y0[0, 12 * b + L.Z])
    p = run.arrays.params[0]
    return float({"psi_deg": p[L.PSI0], "theta_deg": p[L.THETA0], "phi_deg": p[L.PHI0]}[k] / DEG)


_MOMENTS = [flip_cg(0, (0, 1)), flip_cg(1, (0,))]
_PAPER_OUT = dict(rest_start=True, lateral_displacement=True, omega_cross_r=True)
EMULATION = "emulation: all of the above"

INTERPRETATIONS: dict[str, dict] = {
    # name: input transforms (besides the disturbance, +2 deg/s for Table 3, 0 for Table 4) and
    # output conventions.  Rows are cumulative from "ours" down to the emulation, then ablations.
    "ours": dict(inputs=[], out={}),
    "+ x, y as displacements; bodies start at rest in CBI": dict(
        inputs=[], out=dict(rest_start=True, lateral_displacement=True)),
    "+ ongoing spring moment sign flipped (M_x = +Y F, M_y = -X F)": dict(
        inputs=[flip_cg(0, (0, 1))], out=dict(rest_start=True, lateral_displacement=True)),
    "+ spent M_y sign flipped (M_y = +X_S F)": dict(
        inputs=_MOMENTS, out=dict(rest_start=True, lateral_displacement=True)),
    "+ products of inertia sign flipped": dict(
        inputs=[*_MOMENTS, flip_products], out=dict(rest_start=True, lateral_displacement=True)),
    "+ Z_I of Table 1 sign flipped": dict(
        inputs=[*_MOMENTS, flip_products, flip_position_z], out=dict(rest_start=True, lateral_displacement=True)),
    EMULATION + " + reported v = v + omega x r": dict(
        inputs=[*_MOMENTS, flip_products, flip_position_z], out=_PAPER_OUT),
    "ablation: emulation with Table 1 Z_I as printed": dict(
        inputs=[*_MOMENTS, flip_products], out=_PAPER_OUT),
    "ablation: emulation with eq (3) products": dict(
        inputs=[*_MOMENTS, flip_position_z], out=_PAPER_OUT),
    "ablation: emulation with physical moments (ours)": dict(
        inputs=[flip_products, flip_position_z], out=_PAPER_OUT),
    "ablation: emulation with w0 x rho initial velocities": dict(
        inputs=[*_MOMENTS, flip_products, flip_position_z], out=dict(lateral_displacement=True, omega_cross_r=True)),
}


def table3_and_4(name: str, spec: dict) -> dict:
    r3 = Run([disturbance(2.0), *spec["inputs"]])
    r4 = Run([disturbance(0.0), *spec["inputs"]])
    t3 = r3.dof(0, **spec["out"])
    t4 = {b: r4.dof(i, **spec["out"]) for i, b in enumerate(BODIES)}
    z3 = zscores(t3, TABLE3[0.001], TABLE4_STD["ongoing"])
    z4 = {b: zscores(t4[b], TABLE4_MEAN[b], TABLE4_STD[b]) for b in BODIES}
    allz = list(z3.values()) + [v for b in BODIES for v in z4[b].values()]
    return {"name": name, "table3": t3, "table4": t4, "z3": z3, "z4": z4,
            "rms_z": float(np.sqrt(np.mean(np.square(allz)))), "max_abs_z": float(np.max(np.abs(allz))),
            "metrics3": r3.metrics(**spec["out"]), "metrics4": r4.metrics(**spec["out"])}


def fmt(x: float, n: int = 5) -> str:
    return f"{x:.{n}g}" if abs(x) >= 1e-3 or x == 0 else f"{x:.3e}"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    results: dict = {}

    # ---- interpretations: score table ------------------------------------------------------------
    rows = {name: table3_and_4(name, spec) for name, spec in INTERPRETATIONS.items()}
    results["interpretations"] = rows
    print("## Interpretations scored against Tables 3-4 (error in units of the paper's Table 4 sigma)\n")
    print("| interpretation | RMS z | max abs z | worst | T3 r | T3 q | T3 v_y | T3 y | T4 spent q | T4 spent v_y | T4 spent v_z |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name, r in rows.items():
        allz = {f"T3 {k}": v for k, v in r["z3"].items()}
        allz.update({f"T4 {b} {k}": v for b in BODIES for k, v in r["z4"][b].items()})
        worst = max(allz, key=lambda k: abs(allz[k]))
        print(f"| {name} | {r['rms_z']:.3g} | {r['max_abs_z']:.3g} | {worst} | {r['table3']['r_deg_s']:.4f} | "
              f"{r['table3']['q_deg_s']:.4f} | {r['table3']['v_y_m_s']:.4f} | {r['table3']['y_m']:.4f} | "
              f"{r['table4']['spent']['q_deg_s']:.4f} | {r['table4']['spent']['v_y_m_s']:.4f} | "
              f"{r['table4']['spent']['v_z_m_s']:.4f} |")
    print("| paper | | | | 3.6331 | 0.0600 | -0.4360 | -0.0122 | -0.04549 | -0.16397 | -0.49118 |")
    print()
    # the disturbance reading: which (Table 3, Table 4) nominal disturbance reproduces r
    print("Disturbance reading (emulation inputs): ongoing r, deg/s\n")
    print("| disturbance on r, deg/s | ongoing r | spent r | paper Table 3 r | paper Table 4 E[r] ongoing / spent |")
    print("|---|---|---|---|---|")
    spec = INTERPRETATIONS[EMULATION + " + reported v = v + omega x r"]
    for dist in (0.0, 2.0):
        rr = Run([disturbance(dist), *spec["inputs"]])
        print(f"| {dist} | {rr.dof(0)['r_deg_s']:.4f} | {rr.dof(1)['r_deg_s']:.4f} | 3.6331 | 1.49115 / 0.06419 |")
    print()

    # ---- Table 3 and Table 4 beside ours and the emulation -------------------------------------------
    ours, emu = rows["ours"], rows[EMULATION + " + reported v = v + omega x r"]
    print("## Table 3 (ongoing body, nominal, disturbance +2 deg/s on r, step 0.001)\n")
    print("Relative errors (and verdicts) of z, psi, theta, phi are on the change from t = 0 "
          "(z0 = combined-CG origin, angles of Table 1); z uses the paper's Table 4 sigma of the ongoing body.\n")
    print("| quantity | paper | ours | rel. err | z (paper sigma) | verdict | paper-emulation | rel. err | verdict |")
    print("|---|---|---|---|---|---|---|---|---|")
    ref_run = Run([disturbance(2.0)])
    for k in DOF:
        p, o, e, s = TABLE3[0.001][k], ours["table3"][k], emu["table3"][k], TABLE4_STD["ongoing"][k]
        i0 = initial_value(ref_run, 0, k)
        print(f"| {k} | {p} | {fmt(o)} | {rel(o - i0, p - i0):+.2%} | {(o - p) / s:+.2f} | {verdict(o, p, i0)} | "
              f"{fmt(e)} | {rel(e - i0, p - i0):+.2%} | {verdict(e, p, i0)} |")
    print("\n## Table 4 expected values vs our nominal (disturbance 0 +- 2 deg/s: nominal 0)\n")
    print("The paper's E[.] includes eq (21)'s second-order correction; ours is the nominal run. "
          "z = (ours - paper)/sigma_paper; rel. err of z, psi, theta, phi on the change from t = 0.\n")
    print("| body | quantity | paper E | paper sigma | ours | rel. err | z | verdict | paper-emulation | rel. err | z | verdict |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for bi, b in enumerate(BODIES):
        for k in DOF:
            p, s = TABLE4_MEAN[b][k], TABLE4_STD[b][k]
            o, e = ours["table4"][b][k], emu["table4"][b][k]
            i0 = initial_value(ref_run, bi, k)
            print(f"| {b} | {k} | {p} | {s} | {fmt(o)} | {rel(o - i0, p - i0):+.2%} | {(o - p) / s:+.2f} | "
                  f"{verdict(o, p, i0)} | {fmt(e)} | {rel(e - i0, p - i0):+.2%} | {(e - p) / s:+.2f} | "
                  f"{verdict(e, p, i0)} |")

    # ---- scalars of the text -----------------------------------------------------------------------------
    m, me = ours["metrics4"], emu["metrics4"]
    print("\n## Sec. 4 scalars (Table 4 conditions: nominal, disturbance 0)\n")
    print("| quantity | paper | ours | rel. err | verdict | paper-emulation | rel. err |")
    print("|---|---|---|---|---|---|---|")
    pairs = [
        ("initial CG distance (3-D), m", TEXT["initial_cg_distance_m"], m["initial_cg_distance_m"], me["initial_cg_distance_m"]),
        ("initial CG distance (axial only), m", TEXT["initial_cg_distance_m"], m["initial_axial_distance_m"], me["initial_axial_distance_m"]),
        ("d_R at release, m", TEXT["expected_relative_distance_m"], m["relative_distance_m"], me["relative_distance_m"]),
        ("gap = d_R - d_0, m", TEXT["gap_m"], m["gap_m"], me["gap_axial_m"]),
        ("v_R, m/s", TEXT["expected_relative_velocity_m_s"], m["relative_velocity_m_s"], me["relative_velocity_m_s"]),
        ("norm(omega) ongoing, deg/s", TEXT["expected_body_rate_ongoing_deg_s"], m["body_rate_ongoing_deg_s"], me["body_rate_ongoing_deg_s"]),
        ("norm(omega) spent, deg/s", TEXT["expected_body_rate_spent_deg_s"], m["body_rate_spent_deg_s"], me["body_rate_spent_deg_s"]),
    ]
    for label, p, o, e in pairs:
        print(f"| {label} | {p} | {o:.5f} | {rel(o, p):+.2%} | {verdict(o, p)} | {e:.5f} | {rel(e, p):+.2%} |")
    print(f"\nquarter period t_q = {m['quarter_period_s']:.6f} s (w = {math.pi / 2 / m['quarter_period_s']:.5f} rad/s)")
    results["scalars"] = {lab: {"paper": p, "ours": o, "emulation": e} for lab, p, o, e in pairs}

    # ---- Table 3 convergence: the paper's vs ours ----------------------------------------------------
    print("\n## Table 3 convergence: successive differences 0.1->0.01 and 0.01->0.001\n")
    print("| quantity | paper d1 | paper d2 | paper d1/d2 | ours d1 | ours d2 | ours d1/d2 |")
    print("|---|---|---|---|---|---|---|")
    runs = {h: Run([disturbance(2.0)], step=h).dof(0) for h in (0.1, 0.01, 0.001)}
    conv = {}
    for k in DOF:
        p1, p2 = TABLE3[0.01][k] - TABLE3[0.1][k], TABLE3[0.001][k] - TABLE3[0.01][k]
        o1, o2 = runs[0.01][k] - runs[0.1][k], runs[0.001][k] - runs[0.01][k]
        pr = f"{p1 / p2:.3g}" if p2 else "-"
        orr = f"{o1 / o2:.3g}" if o2 else "-"
        conv[k] = (p1, p2, o1, o2)
        print(f"| {k} | {p1:+.4f} | {p2:+.4f} | {pr} | {o1:+.2e} | {o2:+.2e} | {orr} |")
    results["table3_convergence"] = conv

    # ---- hypothesis checks -------------------------------------------------------------------------------
    print("\n## Hypothesis checks\n")
    c = (1582.6 * TABLE4_MEAN["ongoing"]["v_z_m_s"] + 3200 * TABLE4_MEAN["spent"]["v_z_m_s"]) / 4782.6
    res_mom = 1582.6 * (TABLE4_MEAN["ongoing"]["v_z_m_s"] - c) + 3200 * (TABLE4_MEAN["spent"]["v_z_m_s"] - c)
    print(f"(b) common v_z of the paper's Table 4 pair: c = {c:.5f} m/s "
          f"(momentum residual {res_mom:.1e} kg m/s by construction); relative v_z = "
          f"{TABLE4_MEAN['ongoing']['v_z_m_s'] - TABLE4_MEAN['spent']['v_z_m_s']:.5f} m/s")
    r4 = Run([disturbance(0.0)])
    d = [r4.dof(b) for b in range(2)]
    c_ours = (1582.6 * d[0]["v_z_m_s"] + 3200 * d[1]["v_z_m_s"]) / 4782.6
    print(f"    ours: c = {c_ours:.5f} m/s, relative v_z = {d[0]['v_z_m_s'] - d[1]['v_z_m_s']:.5f} m/s")
    tq = r4.t
    g_paper = np.array([TABLE4_MEAN["spent"]["v_x_m_s"], TABLE4_MEAN["spent"]["v_y_m_s"], c]) / tq
    dr = [r4.dof(b, rest_start=True) for b in range(2)]
    g_ours = np.array([(1582.6 * dr[0][k] + 3200 * dr[1][k]) / 4782.6 for k in DOF[:3]]) / tq
    ang = math.degrees(math.acos(g_paper @ g_ours / np.linalg.norm(g_paper) / np.linalg.norm(g_ours)))
    print(f"(c) mean CBI gravity implied by the paper (spent v_x, v_y, common v_z)/t_q = {np.round(g_paper, 4)} "
          f"|g| = {np.linalg.norm(g_paper):.4f} m/s^2")
    print(f"    ours (combined-CG velocity change / t_q) = {np.round(g_ours, 4)} |g| = {np.linalg.norm(g_ours):.4f}; "
          f"angle between them {ang:.2f} deg")
    # one-parameter fits of the launch-site angles to the paper's body-y gravity
    fits = {}
    for lab, mk, x0 in (("azimuth A_z", lambda x: site(az_deg=x), 102.0),
                        ("longitude Theta", lambda x: site(lon_deg=x), 80.23621),
                        ("geodetic latitude", lambda x: site(lat_gd_deg=x), 13.73204)):
        def gy(x):
            rr = Run([disturbance(0.0), mk(x)])
            dd = [rr.dof(b, rest_start=True) for b in range(2)]
            return (1582.6 * dd[0]["v_y_m_s"] + 3200 * dd[1]["v_y_m_s"]) / 4782.6 / rr.t - g_paper[1]
        from scipy.optimize import brentq
        try:
            sol = brentq(gy, x0 - 30, x0 + 30, xtol=1e-6)
            rr = Run([disturbance(0.0), mk(sol)])
            dd = [rr.dof(b, rest_start=True) for b in range(2)]
            gz = (1582.6 * dd[0]["v_z_m_s"] + 3200 * dd[1]["v_z_m_s"]) / 4782.6 / rr.t
            fits[lab] = (sol, sol - x0, gz)
            print(f"    body-y gravity {g_paper[1]:.4f} needs {lab} = {sol:.3f} deg (shift {sol - x0:+.3f} deg); "
                  f"then g_z = {gz:.4f} (paper {g_paper[2]:.4f})")
        except ValueError:
            print(f"    body-y gravity {g_paper[1]:.4f}: no {lab} within +-30 deg gives it")
    for lab, tr in (("Z_I sign flipped", flip_position_z), ("Theta + Omega_E t", site(lon_deg=80.23621 + 7.29211e-5 * 1175 / DEG)),
                    ("Theta - Omega_E t", site(lon_deg=80.23621 - 7.29211e-5 * 1175 / DEG)),
                    ("geodetic latitude used as geocentric in T_EL",
                     site(lat_gd_deg=math.degrees(math.atan((6378165.6 / 6356783.8) ** 2 * math.tan(13.73204 * DEG)))))):
        rr = Run([disturbance(0.0), tr])
        dd = [rr.dof(b, rest_start=True) for b in range(2)]
        gg = np.array([(1582.6 * dd[0][k] + 3200 * dd[1][k]) / 4782.6 for k in DOF[:3]]) / rr.t
        print(f"    {lab}: CBI gravity {np.round(gg, 4)}")
    results["gravity"] = {"paper": g_paper.tolist(), "ours": g_ours.tolist(), "angle_deg": ang,
                          "fits": {k: list(v) for k, v in fits.items()}}
    # (d) omega x r
    e3 = Run([disturbance(2.0), *_MOMENTS, flip_products, flip_position_z])
    dv = e3.dof(0, rest_start=True, lateral_displacement=True)
    p_, _, w_ = _cbi(e3.res.y_final[0], e3.arrays.params[0], 0)
    r_ = np.array([dv["x_m"], dv["y_m"], dv["z_m"]])
    wxr = np.cross(w_, r_)
    print(f"(d) Table 3: emulated v_y = {dv['v_y_m_s']:.4f}; (omega x r)_y = {wxr[1]:.4f}; sum {dv['v_y_m_s'] + wxr[1]:.4f} "
          f"(paper -0.4360); -omega_x z = {-w_[0] * r_[2]:.4f}")
    # (f) f_S in Hz
    rh = Run([disturbance(0.0), frequency_in_hz])
    mh = rh.metrics()
    print(f"(f) f_S in Hz in cos(f_S t): t_q = {mh['quarter_period_s']:.4f} s, v_R = {mh['relative_velocity_m_s']:.4f} m/s, "
          f"ongoing v_x = {rh.dof(0)['v_x_m_s']:.4f} m/s (paper t_q implied by v_x/g ~ 0.1525 s, v_R 0.975)")
    results["frequency_hz"] = mh

    # ---- contact model on the paper's case --------------------------------------------------------------
    print("\n## Contact vs paper spring model on the paper's case (disturbance 0, engine physics)\n")
    print("| model | radius m | compressed length m | release t/t_q | ongoing r | ongoing q | spent r | spent q | "
          "v_R m/s | gap m | norm(omega) ongoing |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    sens = []
    configs = [("paper", 0.5, 0.1)] + [("contact", rad, lc) for rad in (0.3, 0.5, 0.7) for lc in (0.05, 0.1, 0.2)]
    for model, rad, lc in configs:
        tr = [disturbance(0.0), spring_geometry(rad, lc)] + ([contact] if model == "contact" else [])
        rr = Run(tr)
        d0, d1, mm = rr.dof(0), rr.dof(1), rr.metrics()
        row = dict(model=model, radius=rad, compressed=lc, release=float(rr.res.release_time_s[0] / rr.res.quarter_period_s[0]),
                   r_M=d0["r_deg_s"], q_M=d0["q_deg_s"], r_S=d1["r_deg_s"], q_S=d1["q_deg_s"],
                   v_R=mm["relative_velocity_m_s"], gap=mm["gap_m"], w_M=mm["body_rate_ongoing_deg_s"])
        sens.append(row)
        print(f"| {model} | {rad} | {lc} | {row['release']:.4f} | {row['r_M']:.4f} | {row['q_M']:.4f} | {row['r_S']:.4f} | "
              f"{row['q_S']:.4f} | {row['v_R']:.5f} | {row['gap']:.5f} | {row['w_M']:.4f} |")
    results["contact_sensitivity"] = sens

    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=1, default=float))


if __name__ == "__main__":
    main()
