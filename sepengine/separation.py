"""Separation dynamics of two rigid bodies pushed apart by springs (Jeyakumar & Nageswara Rao 2006,
Sec. 2.4, eqs 16-20), integrated for a batch of cases in one compiled call.

One case is 24 states (layout.py): the 12 dof of the ongoing body then of the spent body.  Forces
and moments per body (eqs 16-17): gravity (eqs 7-8, 11-12) plus its gradient moment (eq 13), and
the springs (eqs 14-15, `springs.py`).  Each body obeys eqs (4)-(6) (`rigidbody.py`).  Time is
advanced with the fixed-step RK4 tableau of `integrator.py`, the step a fraction of the spring
quarter period t_q.  The integration stops exactly at spring release (t_q for the paper model; the
located instant when the last spring reaches its free length for the contact model), then coasts
for the case's coast duration with the springs off (contact springs re-engage on recontact).

Units inside: SI, radians.  The kernel is pure: arrays in, arrays out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from . import layout as L
from .frames import _geocentric_latitude, _matmul3_into, _matmul3t_into, _t_eci_to_lpi_into, _t_lpi_to_body_into
from .gravity import _acceleration, _gradient_torque
from .integrator import RK4
from .rigidbody import _body_derivative

_A = RK4.a
_B = RK4.b
_C = RK4.c
_S = RK4.stages

#: Contact-model events are located until the compression is below this, m.
_EVENT_TOL_M = 1e-13
#: A spring whose compression is within this of zero at an event toggles with it, m.
_TOGGLE_TOL_M = 1e-11
#: The contact model gives up if the springs have not released after this many quarter periods.
_MAX_QUARTER_PERIODS = 50.0


# ----------------------------------------------------------------------------- right-hand side


@njit(cache=True)
def _attitude(y: np.ndarray, t_lb0: np.ndarray, tlb: np.ndarray, tcb: np.ndarray) -> None:
    """T_LPI->body and T_CBI->body = T_LB T_LB0^T for both bodies at state y."""
    for b in range(2):
        o = 12 * b
        _t_lpi_to_body_into(y[o + L.PSI], y[o + L.THETA], y[o + L.PHI], tlb[b])
        _matmul3t_into(tlb[b], t_lb0, tcb[b])


@njit(cache=True)
def _seat(y: np.ndarray, tcb: np.ndarray, b: int, arm: np.ndarray) -> tuple[float, float, float]:
    """CBI position of a body-fixed point with body-axis arm ``arm`` from body b's CG."""
    o = 12 * b
    t = tcb[b]
    return (
        y[o + L.X] + t[0, 0] * arm[0] + t[1, 0] * arm[1] + t[2, 0] * arm[2],
        y[o + L.Y] + t[0, 1] * arm[0] + t[1, 1] * arm[1] + t[2, 1] * arm[2],
        y[o + L.Z] + t[0, 2] * arm[0] + t[1, 2] * arm[1] + t[2, 2] * arm[2],
    )


@njit(cache=True)
def _compressions(y: np.ndarray, t_lb0: np.ndarray, tlb: np.ndarray, tcb: np.ndarray, arms: np.ndarray,
                  lfree: np.ndarray, out: np.ndarray) -> None:
    """L_free_j - L_j for every spring (positive while the spring is compressed), m."""
    _attitude(y, t_lb0, tlb, tcb)
    for j in range(lfree.shape[0]):
        ax, ay, az = _seat(y, tcb, 0, arms[0, j])
        bx, by, bz = _seat(y, tcb, 1, arms[1, j])
        out[j] = lfree[j] - math.sqrt((ax - bx) ** 2 + (ay - by) ** 2 + (az - bz) ** 2)


@njit(cache=True)
def _rhs(t: float, y: np.ndarray, out: np.ndarray, mass: np.ndarray, inertia: np.ndarray,
         inv_inertia: np.ndarray, t_el: np.ndarray, t_lb0: np.ndarray, t_cbi_eci: np.ndarray,
         arms: np.ndarray, kap: np.ndarray, lfree: np.ndarray, engaged: np.ndarray,
         fcoef: np.ndarray, mcoef: np.ndarray, sc: np.ndarray, tlb: np.ndarray, tcb: np.ndarray,
         tg: np.ndarray, force: np.ndarray, moment: np.ndarray) -> None:
    """dy/dt of the 24-state at time t (s since separation)."""
    _attitude(y, t_lb0, tlb, tcb)
    for b in range(2):
        for i in range(3):
            force[b, i] = 0.0
            moment[b, i] = 0.0
    if sc[_SC_GRAV] > 0.5:
        for b in range(2):
            o = 12 * b
            px = sc[_SC_R] + sc[_SC_V] * t
            py = sc[_SC_R + 1] + sc[_SC_V + 1] * t
            pz = sc[_SC_R + 2] + sc[_SC_V + 2] * t
            for i in range(3):
                d = t_cbi_eci[i, 0] * y[o + L.X] + t_cbi_eci[i, 1] * y[o + L.Y] + t_cbi_eci[i, 2] * y[o + L.Z]
                if i == 0:
                    px += d
                elif i == 1:
                    py += d
                else:
                    pz += d
            gx, gy, gz = _acceleration(px, py, pz, sc[_SC_MU], sc[_SC_RE], sc[_SC_J2], sc[_SC_J3], sc[_SC_J4])
            # eq (11): g_body = T_LB T_EL g_ECI;  eq (12): F_g = m g
            _matmul3_into(tlb[b], t_el, tg)
            m = mass[b]
            for i in range(3):
                force[b, i] += m * (tg[i, 0] * gx + tg[i, 1] * gy + tg[i, 2] * gz)
            if sc[_SC_GMOM] > 0.5:
                rn = math.sqrt(px * px + py * py + pz * pz)
                ux = (tg[0, 0] * px + tg[0, 1] * py + tg[0, 2] * pz) / rn
                uy = (tg[1, 0] * px + tg[1, 1] * py + tg[1, 2] * pz) / rn
                uz = (tg[2, 0] * px + tg[2, 1] * py + tg[2, 2] * pz) / rn
                mx, my, mz = _gradient_torque(ux, uy, uz, rn, sc[_SC_MU], inertia[b])
                moment[b, 0] += mx
                moment[b, 1] += my
                moment[b, 2] += mz
    if sc[_SC_MODEL] < 0.5:
        # eqs (14)-(15): the prescribed force, on until the quarter period
        if t <= sc[_SC_TQ] and sc[_SC_PHASE] < 0.5:
            c = math.cos(sc[_SC_W] * t)
            for b in range(2):
                force[b, 2] += fcoef[b] * c
                for i in range(3):
                    moment[b, i] += mcoef[b, i] * c
    else:
        for j in range(kap.shape[0]):
            if engaged[j] < 0.5:
                continue
            ax, ay, az = _seat(y, tcb, 0, arms[0, j])
            bx, by, bz = _seat(y, tcb, 1, arms[1, j])
            dx, dy, dz = ax - bx, ay - by, az - bz
            ln = math.sqrt(dx * dx + dy * dy + dz * dz)
            f = kap[j] * (lfree[j] - ln) / ln
            fx, fy, fz = f * dx, f * dy, f * dz  # CBI force on the ongoing seat
            for b in range(2):
                s = 1.0 if b == 0 else -1.0
                t3 = tcb[b]
                bfx = s * (t3[0, 0] * fx + t3[0, 1] * fy + t3[0, 2] * fz)
                bfy = s * (t3[1, 0] * fx + t3[1, 1] * fy + t3[1, 2] * fz)
                bfz = s * (t3[2, 0] * fx + t3[2, 1] * fy + t3[2, 2] * fz)
                a = arms[b, j]
                force[b, 0] += bfx
                force[b, 1] += bfy
                force[b, 2] += bfz
                moment[b, 0] += a[1] * bfz - a[2] * bfy
                moment[b, 1] += a[2] * bfx - a[0] * bfz
                moment[b, 2] += a[0] * bfy - a[1] * bfx
    for b in range(2):
        o = 12 * b
        _body_derivative(y[o:o + 3], y[o + 6:o + 9], y[o + 9:o + 12], tcb[b], force[b], moment[b],
                         mass[b], inertia[b], inv_inertia[b], out[o:o + 12])


# scalar context slots
_SC_W, _SC_TQ, _SC_R, _SC_V, _SC_MU, _SC_RE, _SC_J2, _SC_J3, _SC_J4, _SC_GRAV, _SC_GMOM, _SC_MODEL, _SC_PHASE = (
    0, 1, 2, 5, 8, 9, 10, 11, 12, 13, 14, 15, 16)
_N_SC = 17


@njit(cache=True)
def _rk_step(t: float, y: np.ndarray, h: float, ynew: np.ndarray, k: np.ndarray, ytmp: np.ndarray,
             mass, inertia, inv_inertia, t_el, t_lb0, t_cbi_eci, arms, kap, lfree, engaged, fcoef, mcoef,
             sc, tlb, tcb, tg, force, moment) -> None:
    n = y.shape[0]
    for s in range(_S):
        for i in range(n):
            acc = y[i]
            for r in range(s):
                acc += h * _A[s, r] * k[r, i]
            ytmp[i] = acc
        _rhs(t + _C[s] * h, ytmp, k[s], mass, inertia, inv_inertia, t_el, t_lb0, t_cbi_eci, arms, kap,
             lfree, engaged, fcoef, mcoef, sc, tlb, tcb, tg, force, moment)
    for i in range(n):
        acc = 0.0
        for s in range(_S):
            acc += _B[s] * k[s, i]
        ynew[i] = y[i] + h * acc


# ----------------------------------------------------------------------------- case set-up


@njit(cache=True)
def _setup(p: np.ndarray, spr: np.ndarray, pts: np.ndarray, y0: np.ndarray, mass: np.ndarray,
           inertia: np.ndarray, inv_inertia: np.ndarray, t_el: np.ndarray, t_lb0: np.ndarray,
           t_cbi_eci: np.ndarray, arms: np.ndarray, kap: np.ndarray, lfree: np.ndarray,
           engaged: np.ndarray, fcoef: np.ndarray, mcoef: np.ndarray, sc: np.ndarray,
           pt_arms: np.ndarray) -> None:
    ns = spr.shape[0]
    mt = 0.0
    cx = 0.0
    cy = 0.0
    cz = 0.0
    for b in range(2):
        o = L.BODY0 + b * L.N_BODY_PARAMS
        m = p[o + L.B_MASS]
        mass[b] = m
        mt += m
        cx += m * p[o + L.B_CGX]
        cy += m * p[o + L.B_CGY]
        cz += m * p[o + L.B_CGZ]
        ixx, iyy, izz = p[o + L.B_IXX], p[o + L.B_IYY], p[o + L.B_IZZ]
        ixy, ixz, iyz = p[o + L.B_IXY], p[o + L.B_IXZ], p[o + L.B_IYZ]
        # eq (3)
        inertia[b, 0, 0] = ixx
        inertia[b, 1, 1] = iyy
        inertia[b, 2, 2] = izz
        inertia[b, 0, 1] = -ixy
        inertia[b, 1, 0] = -ixy
        inertia[b, 0, 2] = -ixz
        inertia[b, 2, 0] = -ixz
        inertia[b, 1, 2] = -iyz
        inertia[b, 2, 1] = -iyz
        inv_inertia[b] = np.linalg.inv(inertia[b])
    cx /= mt
    cy /= mt
    cz /= mt
    mred = mass[0] * mass[1] / mt
    ktot = 0.0
    for j in range(ns):
        if spr[j, L.S_ENABLED] > 0.5:
            ktot += spr[j, L.S_K]
    w = math.sqrt(ktot / mred)
    sc[_SC_W] = w
    sc[_SC_TQ] = 0.5 * math.pi / w
    sc[_SC_R] = p[L.RX]
    sc[_SC_R + 1] = p[L.RY]
    sc[_SC_R + 2] = p[L.RZ]
    sc[_SC_V] = p[L.VX_ECI]
    sc[_SC_V + 1] = p[L.VY_ECI]
    sc[_SC_V + 2] = p[L.VZ_ECI]
    sc[_SC_MU] = p[L.MU]
    sc[_SC_RE] = p[L.RE]
    sc[_SC_J2] = p[L.J2]
    sc[_SC_J3] = p[L.J3]
    sc[_SC_J4] = p[L.J4]
    sc[_SC_GRAV] = p[L.GRAVITY_ON]
    sc[_SC_GMOM] = p[L.GRAVITY_MOMENT_ON]
    sc[_SC_MODEL] = p[L.SPRING_MODEL]
    sc[_SC_PHASE] = 0.0
    lat_gc = _geocentric_latitude(p[L.LAT_GD], p[L.RE], p[L.RP])
    _t_eci_to_lpi_into(p[L.LON], lat_gc, p[L.AZ], t_el)
    _t_lpi_to_body_into(p[L.PSI0], p[L.THETA0], p[L.PHI0], t_lb0)
    # CBI -> ECI = (T_LB0 T_EL)^T
    tmp = np.empty((3, 3))
    _matmul3_into(t_lb0, t_el, tmp)
    for i in range(3):
        for j in range(3):
            t_cbi_eci[i, j] = tmp[j, i]
    # initial state: CG positions from the combined CG; the combined body's rotation gives each CG
    # the velocity w0 x rho; each body also gets the separation-system disturbance rate
    w0 = (p[L.R0], p[L.Q0], p[L.P0])
    for b in range(2):
        o = L.BODY0 + b * L.N_BODY_PARAMS
        s = 12 * b
        rx = p[o + L.B_CGX] - cx
        ry = p[o + L.B_CGY] - cy
        rz = cz - p[o + L.B_CGZ]
        y0[s + L.X] = rx
        y0[s + L.Y] = ry
        y0[s + L.Z] = rz
        y0[s + L.VX] = w0[1] * rz - w0[2] * ry
        y0[s + L.VY] = w0[2] * rx - w0[0] * rz
        y0[s + L.VZ] = w0[0] * ry - w0[1] * rx
        y0[s + L.R] = w0[0] + p[L.DIST_RATE] * p[L.DIST_AX]
        y0[s + L.Q] = w0[1] + p[L.DIST_RATE] * p[L.DIST_AY]
        y0[s + L.P] = w0[2] + p[L.DIST_RATE] * p[L.DIST_AZ]
        y0[s + L.PSI] = p[L.PSI0]
        y0[s + L.THETA] = p[L.THETA0]
        y0[s + L.PHI] = p[L.PHI0]
        fcoef[b] = 0.0
        for i in range(3):
            mcoef[b, i] = 0.0
        sign = 1.0 if b == 0 else -1.0
        station_col = L.S_STATION_M if b == 0 else L.S_STATION_S
        for j in range(ns):
            rad = spr[j, L.S_RADIUS]
            az = spr[j, L.S_AZ]
            a0 = rad * math.cos(az) - p[o + L.B_CGX]
            a1 = -rad * math.sin(az) - p[o + L.B_CGY]
            a2 = p[o + L.B_CGZ] - spr[j, station_col]
            arms[b, j, 0] = a0
            arms[b, j, 1] = a1
            arms[b, j, 2] = a2
            if spr[j, L.S_ENABLED] > 0.5:
                # eq (15) with F_Sj = sign kappa xi cos(wt) k: r x k = (r_y, -r_x, 0)
                f = sign * spr[j, L.S_K] * spr[j, L.S_XI]
                fcoef[b] += f
                mcoef[b, 0] += a1 * f
                mcoef[b, 1] += -a0 * f
        for k in range(pts.shape[0]):
            pt_arms[k, b, 0] = pts[k, 3 * b] - p[o + L.B_CGX]
            pt_arms[k, b, 1] = pts[k, 3 * b + 1] - p[o + L.B_CGY]
            pt_arms[k, b, 2] = p[o + L.B_CGZ] - pts[k, 3 * b + 2]
    # contact springs: free length = initial seat distance + stroke
    tlb = np.empty((2, 3, 3))
    tcb = np.empty((2, 3, 3))
    _attitude(y0, t_lb0, tlb, tcb)
    for j in range(ns):
        ax, ay, az_ = _seat(y0, tcb, 0, arms[0, j])
        bx, by, bz = _seat(y0, tcb, 1, arms[1, j])
        l0 = math.sqrt((ax - bx) ** 2 + (ay - by) ** 2 + (az_ - bz) ** 2)
        lfree[j] = l0 + spr[j, L.S_XI]
        kap[j] = spr[j, L.S_K]
        engaged[j] = 1.0 if spr[j, L.S_ENABLED] > 0.5 else 0.0


# ----------------------------------------------------------------------------- the batch kernel


@njit(cache=True)
def _pair_distance(y, tcb, pt_arms, k) -> float:
    ax, ay, az = _seat(y, tcb, 0, pt_arms[k, 0])
    bx, by, bz = _seat(y, tcb, 1, pt_arms[k, 1])
    return math.sqrt((ax - bx) ** 2 + (ay - by) ** 2 + (az - bz) ** 2)


@njit(cache=True)
def _ok(y: np.ndarray) -> int:
    for i in range(y.shape[0]):
        if not math.isfinite(y[i]):
            return L.STATUS_NONFINITE
    if abs(math.cos(y[L.PSI])) < 1e-9 or abs(math.cos(y[12 + L.PSI])) < 1e-9:
        return L.STATUS_GIMBAL
    return L.STATUS_OK


@njit(cache=True)
def _run_case(p, spr, pts, step, output_every, y0_out, y_rel, y_fin, t_out, status_out, pair_out,
              gap_out, flags_out, hist, hist_n) -> None:
    ns = spr.shape[0]
    npts = pts.shape[0]
    y = np.empty(24)
    ynew = np.empty(24)
    ytmp = np.empty(24)
    k = np.empty((_S, 24))
    mass = np.empty(2)
    inertia = np.zeros((2, 3, 3))
    inv_inertia = np.empty((2, 3, 3))
    t_el = np.empty((3, 3))
    t_lb0 = np.empty((3, 3))
    t_cbi_eci = np.empty((3, 3))
    arms = np.empty((2, ns, 3))
    kap = np.empty(ns)
    lfree = np.empty(ns)
    engaged = np.empty(ns)
    fcoef = np.empty(2)
    mcoef = np.empty((2, 3))
    sc = np.empty(_N_SC)
    pt_arms = np.empty((max(npts, 1), 2, 3))
    tlb = np.empty((2, 3, 3))
    tcb = np.empty((2, 3, 3))
    tg = np.empty((3, 3))
    force = np.empty((2, 3))
    moment = np.empty((2, 3))
    g_old = np.empty(ns)
    g_new = np.empty(ns)
    _setup(p, spr, pts, y, mass, inertia, inv_inertia, t_el, t_lb0, t_cbi_eci, arms, kap, lfree, engaged,
           fcoef, mcoef, sc, pt_arms)
    contact = sc[_SC_MODEL] > 0.5
    tq = sc[_SC_TQ]
    h = step * tq
    coast = p[L.COAST_S]
    y0_out[:] = y
    t = 0.0
    released = False
    t_release = np.nan
    t_final = tq + coast if not contact else np.inf
    t_max = _MAX_QUARTER_PERIODS * tq
    status = L.STATUS_OK
    recontact = 0
    n_events = 0
    max_events = 8 * ns + 64
    nsteps = 0
    _attitude(y, t_lb0, tlb, tcb)
    for kk in range(npts):
        d = _pair_distance(y, tcb, pt_arms, kk)
        pair_out[kk, 0] = d
        pair_out[kk, 2] = d
        pair_out[kk, 3] = 0.0
    nh = 0
    cap = hist.shape[0]
    if cap > 0:
        hist[0, 0] = 0.0
        hist[0, 1:] = y
        nh = 1
    _compressions(y, t_lb0, tlb, tcb, arms, lfree, g_old)
    while True:
        if not released:
            h_try = min(h, (tq if not contact else t_max) - t)
        else:
            h_try = min(h, t_final - t)
        if h_try <= 0.0:
            h_try = h
        _rk_step(t, y, h_try, ynew, k, ytmp, mass, inertia, inv_inertia, t_el, t_lb0, t_cbi_eci, arms, kap,
                 lfree, engaged, fcoef, mcoef, sc, tlb, tcb, tg, force, moment)
        h_done = h_try
        _compressions(ynew, t_lb0, tlb, tcb, arms, lfree, g_new)
        event = False
        if contact:
            # phi(h) = min over crossing springs of s_j g_j(h): >= 0 at 0, < 0 at h_try
            phi_b = np.inf
            for j in range(ns):
                if spr[j, L.S_ENABLED] < 0.5:
                    continue
                if engaged[j] > 0.5 and g_new[j] < 0.0:
                    phi_b = min(phi_b, g_new[j])
                elif engaged[j] < 0.5 and g_old[j] <= 0.0 and g_new[j] > 0.0:
                    phi_b = min(phi_b, -g_new[j])
            if phi_b < 0.0:
                event = True
                n_events += 1
                # Illinois regula falsi on the step length
                a_h, fa = 0.0, np.inf
                for j in range(ns):
                    if spr[j, L.S_ENABLED] < 0.5:
                        continue
                    if engaged[j] > 0.5 and g_new[j] < 0.0:
                        fa = min(fa, g_old[j])
                    elif engaged[j] < 0.5 and g_old[j] <= 0.0 and g_new[j] > 0.0:
                        fa = min(fa, -g_old[j])
                b_h, fb = h_try, phi_b
                side = 0
                hm = h_try
                found = fa <= _EVENT_TOL_M
                if found:
                    hm = 0.0
                it = 0
                while not found and it < 100:
                    it += 1
                    hm = (a_h * fb - b_h * fa) / (fb - fa)
                    if not (a_h < hm < b_h):
                        hm = 0.5 * (a_h + b_h)
                    _rk_step(t, y, hm, ynew, k, ytmp, mass, inertia, inv_inertia, t_el, t_lb0, t_cbi_eci,
                             arms, kap, lfree, engaged, fcoef, mcoef, sc, tlb, tcb, tg, force, moment)
                    _compressions(ynew, t_lb0, tlb, tcb, arms, lfree, g_new)
                    fm = np.inf
                    for j in range(ns):
                        if spr[j, L.S_ENABLED] < 0.5:
                            continue
                        if engaged[j] > 0.5 and g_old[j] >= 0.0:
                            fm = min(fm, g_new[j])
                        elif engaged[j] < 0.5 and g_old[j] <= 0.0:
                            fm = min(fm, -g_new[j])
                    if abs(fm) <= _EVENT_TOL_M or (b_h - a_h) <= 1e-15 * tq:
                        found = True
                        break
                    if fm > 0.0:
                        a_h, fa = hm, fm
                        if side == 1:
                            fb *= 0.5
                        side = 1
                    else:
                        b_h, fb = hm, fm
                        if side == -1:
                            fa *= 0.5
                        side = -1
                if not found:
                    status = L.STATUS_EVENT
                    break
                if hm == 0.0:
                    ynew[:] = y
                    _compressions(ynew, t_lb0, tlb, tcb, arms, lfree, g_new)
                h_done = hm
                for j in range(ns):
                    if spr[j, L.S_ENABLED] < 0.5:
                        continue
                    if engaged[j] > 0.5 and g_new[j] <= _TOGGLE_TOL_M:
                        engaged[j] = 0.0
                    elif engaged[j] < 0.5 and g_new[j] >= -_TOGGLE_TOL_M and g_old[j] <= 0.0:
                        engaged[j] = 1.0
                        if released:
                            recontact = 1
                if n_events > max_events:
                    status = L.STATUS_EVENT
                    break
        t = t + h_done
        y[:] = ynew
        g_old[:] = g_new
        nsteps += 1
        status = _ok(y)
        if status != L.STATUS_OK:
            break
        if released and not contact:
            for j in range(ns):
                if spr[j, L.S_ENABLED] > 0.5 and g_new[j] > _TOGGLE_TOL_M:
                    recontact = 1
        _attitude(y, t_lb0, tlb, tcb)
        for kk in range(npts):
            d = _pair_distance(y, tcb, pt_arms, kk)
            if d < pair_out[kk, 2]:
                pair_out[kk, 2] = d
                pair_out[kk, 3] = t
        just_released = False
        if not released:
            if not contact:
                if t >= tq * (1.0 - 1e-14):
                    t = tq
                    just_released = True
            else:
                anyon = False
                for j in range(ns):
                    if engaged[j] > 0.5:
                        anyon = True
                if not anyon:
                    just_released = True
            if just_released:
                released = True
                t_release = t
                t_final = t + coast
                sc[_SC_PHASE] = 1.0
                y_rel[:] = y
                for kk in range(npts):
                    pair_out[kk, 1] = _pair_distance(y, tcb, pt_arms, kk)
                for j in range(ns):
                    gap_out[j] = lfree[j] - spr[j, L.S_XI] - g_new[j]
            elif t >= t_max:
                status = L.STATUS_NO_RELEASE
                break
        done = released and t >= t_final * (1.0 - 1e-14)
        if cap > 0 and nh < cap and (nsteps % output_every == 0 or just_released or done or event):
            hist[nh, 0] = t
            hist[nh, 1:] = y
            nh += 1
        if done:
            break
    y_fin[:] = y
    t_out[0] = tq
    t_out[1] = t_release
    t_out[2] = t
    status_out[0] = status
    flags_out[0] = recontact
    flags_out[1] = n_events
    flags_out[2] = nsteps
    hist_n[0] = nh
    if status != L.STATUS_OK:
        if not released:
            y_rel[:] = np.nan
            for j in range(ns):
                gap_out[j] = np.nan


@njit(parallel=True, cache=True)
def _run_batch(params, springs, points, step, output_every, y0, y_rel, y_fin, times, status, pairs, gaps,
               flags, hist, hist_n) -> None:
    n = params.shape[0]
    for i in prange(n):
        _run_case(params[i], springs[i], points[i], step, output_every, y0[i], y_rel[i], y_fin[i], times[i],
                  status[i], pairs[i], gaps[i], flags[i], hist[i], hist_n[i])


# ----------------------------------------------------------------------------- Python driver


@dataclass
class BatchResult:
    """Raw kernel output for a batch of B cases (SI units, radians).

    ``pairs[:, k]`` = (initial, at release, minimum, time of minimum) distance of critical pair k;
    ``seat_opening_m`` = increase of each spring's seat distance at release; ``flags`` =
    (recontact, events located, steps taken)."""

    y0: np.ndarray
    y_release: np.ndarray
    y_final: np.ndarray
    quarter_period_s: np.ndarray
    release_time_s: np.ndarray
    final_time_s: np.ndarray
    status: np.ndarray
    pairs: np.ndarray
    seat_opening_m: np.ndarray
    recontact: np.ndarray
    events: np.ndarray
    steps: np.ndarray
    history: np.ndarray | None
    history_len: np.ndarray | None


def history_capacity(step: float, coast_over_tq: float, output_every: int, n_springs: int) -> int:
    """Rows needed for a case's decimated history (release is within 3 quarter periods for any
    case this engine accepts; a longer one is truncated and says so)."""
    steps = math.ceil(3.0 / step) + math.ceil(coast_over_tq / step) + 2
    return steps // output_every + 8 + 4 * n_springs


def simulate(params: np.ndarray, springs: np.ndarray, points: np.ndarray, step: float,
             output_every: int = 1, history_rows: int = 0) -> BatchResult:
    """Integrate a batch of cases.  params (B, N_PARAMS), springs (B, n, N_SPRING), points (B, m, 6).

    ``history_rows`` > 0 keeps up to that many decimated rows (t, 24 states) per case."""
    params = np.ascontiguousarray(params, dtype=np.float64)
    springs = np.ascontiguousarray(springs, dtype=np.float64)
    points = np.ascontiguousarray(points, dtype=np.float64)
    if params.ndim != 2 or params.shape[1] != L.N_PARAMS:
        raise ValueError(f"params must have shape (B, {L.N_PARAMS})")
    nb = params.shape[0]
    if springs.ndim != 3 or springs.shape[0] != nb or springs.shape[2] != L.N_SPRING:
        raise ValueError(f"springs must have shape (B, n, {L.N_SPRING})")
    if points.ndim != 3 or points.shape[0] != nb or points.shape[2] != 6:
        raise ValueError("points must have shape (B, m, 6)")
    if not (0.0 < step <= 0.5):
        raise ValueError("step must be in (0, 0.5] quarter periods")
    ns, npt = springs.shape[1], points.shape[1]
    y0 = np.empty((nb, 24))
    y_rel = np.empty((nb, 24))
    y_fin = np.empty((nb, 24))
    times = np.empty((nb, 3))
    status = np.zeros((nb, 1), dtype=np.int64)
    pairs = np.empty((nb, npt, 4))
    gaps = np.empty((nb, ns))
    flags = np.zeros((nb, 3), dtype=np.int64)
    hist = np.empty((nb, history_rows, 25))
    hist_n = np.zeros((nb, 1), dtype=np.int64)
    _run_batch(params, springs, points, float(step), int(output_every), y0, y_rel, y_fin, times, status, pairs,
               gaps, flags, hist, hist_n)
    return BatchResult(
        y0=y0, y_release=y_rel, y_final=y_fin, quarter_period_s=times[:, 0], release_time_s=times[:, 1],
        final_time_s=times[:, 2], status=status[:, 0], pairs=pairs, seat_opening_m=gaps,
        recontact=flags[:, 0].astype(bool), events=flags[:, 1], steps=flags[:, 2],
        history=hist if history_rows > 0 else None, history_len=hist_n[:, 0] if history_rows > 0 else None,
    )


def rhs(t_s: float, y: np.ndarray, params: np.ndarray, springs: np.ndarray) -> np.ndarray:
    """The 24-state right-hand side for a batch at one time (the kernel's own function), (B, 24);
    for tests and for the reference driver in `integrator.py`.  Contact springs are all engaged."""
    y = np.ascontiguousarray(y, dtype=np.float64)
    out = np.empty_like(y)
    _rhs_batch(float(t_s), y, np.ascontiguousarray(params, np.float64), np.ascontiguousarray(springs, np.float64), out)
    return out


@njit(cache=True)
def _rhs_batch(t, y, params, springs, out) -> None:
    for i in range(y.shape[0]):
        ns = springs.shape[1]
        y0 = np.empty(24)
        mass = np.empty(2)
        inertia = np.zeros((2, 3, 3))
        inv_inertia = np.empty((2, 3, 3))
        t_el = np.empty((3, 3))
        t_lb0 = np.empty((3, 3))
        t_cbi_eci = np.empty((3, 3))
        arms = np.empty((2, ns, 3))
        kap = np.empty(ns)
        lfree = np.empty(ns)
        engaged = np.empty(ns)
        fcoef = np.empty(2)
        mcoef = np.empty((2, 3))
        sc = np.empty(_N_SC)
        pt_arms = np.empty((1, 2, 3))
        _setup(params[i], springs[i], np.empty((0, 6)), y0, mass, inertia, inv_inertia, t_el, t_lb0, t_cbi_eci,
               arms, kap, lfree, engaged, fcoef, mcoef, sc, pt_arms)
        _rhs(t, y[i], out[i], mass, inertia, inv_inertia, t_el, t_lb0, t_cbi_eci, arms, kap, lfree, engaged,
             fcoef, mcoef, sc, np.empty((2, 3, 3)), np.empty((2, 3, 3)), np.empty((3, 3)), np.empty((2, 3)),
             np.empty((2, 3)))
