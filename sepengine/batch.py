"""From a :class:`~sepengine.case.SeparationCase` to the engine's arrays, and back by parameter path.

``pack`` turns one case into its nominal arrays (layout.py); ``tile`` repeats them into a batch;
``set_parameter`` writes B values of one dispersible parameter, named by its stable path (for
example ``bodies.spent.mass_kg``, ``springs.stiffness_n_per_m[3]`` or ``springs.force_curve_scale``),
into a batch.  Paths are
the same ones the service and the comparisons use.  Values are in the case's own units (degrees
for ``_deg`` fields); conversion to SI radians happens here, at the edge.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import layout as L
from .case import Quantity, SeparationCase
from .springs import curve_force_n, pchip_table

_BODY_FIELDS = {
    "mass_kg": L.B_MASS, "cg_x_m": L.B_CGX, "cg_y_m": L.B_CGY, "cg_z_m": L.B_CGZ,
    "ixx_kg_m2": L.B_IXX, "iyy_kg_m2": L.B_IYY, "izz_kg_m2": L.B_IZZ,
    "ixy_kg_m2": L.B_IXY, "ixz_kg_m2": L.B_IXZ, "iyz_kg_m2": L.B_IYZ,
}
_MISSION_FIELDS = {
    "r_deg_s": L.R0, "q_deg_s": L.Q0, "p_deg_s": L.P0,
    "psi_deg": L.PSI0, "theta_deg": L.THETA0, "phi_deg": L.PHI0,
    "disturbance_rate_deg_s": L.DIST_RATE,
}
_SPRING_FIELDS = {"stiffness_n_per_m": L.S_K, "stroke_m": L.S_XI, "radius_m": L.S_RADIUS,
                  "force_curve_scale": L.S_FSCALE, "pad_friction_coefficient": L.S_FRICTION}


@dataclass
class CaseArrays:
    """A batch of cases as the kernel takes it (leading batch axis on every array)."""

    params: np.ndarray  # (B, N_PARAMS)
    springs: np.ndarray  # (B, n, N_SPRING)
    points: np.ndarray  # (B, m, 6)
    #: the bodies' envelopes (``envelopes.EnvelopeArrays``, shared by every case: shapes are not
    #: dispersed), None without envelopes on both bodies
    envelopes: Any = None

    @property
    def size(self) -> int:
        return self.params.shape[0]

    def copy(self) -> CaseArrays:
        return CaseArrays(self.params.copy(), self.springs.copy(), self.points.copy(), self.envelopes)

    def take(self, sl: slice | np.ndarray) -> CaseArrays:
        return CaseArrays(self.params[sl], self.springs[sl], self.points[sl], self.envelopes)


def pack(case: SeparationCase) -> CaseArrays:
    """The nominal arrays of one case, batch size 1."""
    p = np.zeros(L.N_PARAMS)
    for b, body in enumerate((case.bodies.ongoing, case.bodies.spent)):
        o = L.BODY0 + b * L.N_BODY_PARAMS
        for name, col in _BODY_FIELDS.items():
            p[o + col] = getattr(body, name).nominal
    m = case.mission
    for name, col in _MISSION_FIELDS.items():
        p[col] = math.radians(getattr(m, name).nominal)
    p[[L.DIST_AX, L.DIST_AY, L.DIST_AZ]] = m.disturbance_axis
    p[[L.RX, L.RY, L.RZ]] = m.position_eci_m
    p[[L.VX_ECI, L.VY_ECI, L.VZ_ECI]] = m.velocity_eci_m_s or (0.0, 0.0, 0.0)
    s = case.launch_site
    p[L.LON] = math.radians(s.longitude_deg)
    p[L.LAT_GD] = math.radians(s.geodetic_latitude_deg)
    p[L.AZ] = math.radians(s.azimuth_deg)
    e = case.earth
    p[[L.MU, L.J2, L.J3, L.J4, L.RE, L.RP, L.OMEGA_E]] = (
        e.mu_m3_s2, e.j2, e.j3, e.j4, e.equatorial_radius_m, e.polar_radius_m, e.rotation_rate_rad_s)
    i = case.integration
    p[L.GRAVITY_ON] = float(i.gravity)
    p[L.GRAVITY_MOMENT_ON] = float(i.gravity and i.gravity_moment)
    p[L.SPRING_MODEL] = {"paper": L.SPRING_MODEL_PAPER, "contact": L.SPRING_MODEL_CONTACT,
                         "plunger": L.SPRING_MODEL_PLUNGER}[case.springs.model]
    p[L.COAST_S] = i.coast_duration_s
    sp = case.springs
    # force curves: the PCHIP coefficients once here (springs.pchip_table), per-spring tables after
    # the fixed columns (layout.S_CURVE0), as wide as the longest
    tables = [None if (c := sp.spring_curve(j)) is None else pchip_table(c) for j in range(sp.count)]
    width = max((len(tb[0]) for tb in tables if tb is not None), default=0)
    springs = np.zeros((sp.count, L.N_SPRING + L.N_CURVE_COLS * width))
    for j in range(sp.count):
        tb = tables[j]
        if tb is None:
            springs[j, L.S_K] = sp.spring_value(j, "stiffness_n_per_m")
        else:
            n = len(tb[0])
            xi = sp.spring_value(j, "stroke_m")
            scale = sp.spring_value(j, "force_curve_scale")
            springs[j, L.S_K] = float(curve_force_n(np.array(xi), tb[0], tb[1], scale)) / xi  # secant: t_q only
            springs[j, L.S_CURVE_N] = n
            springs[j, L.S_FSCALE] = scale
            rows = springs[j, L.S_CURVE0:L.S_CURVE0 + L.N_CURVE_COLS * n].reshape(n, L.N_CURVE_COLS)
            rows[:, 0] = tb[0]
            rows[:, 1:] = tb[1]
        springs[j, L.S_XI] = sp.spring_value(j, "stroke_m")
        springs[j, L.S_HOUSING] = L.HOUSING_SPENT if sp.spring_housing(j) == "spent" else L.HOUSING_ONGOING
        springs[j, L.S_FRICTION] = sp.spring_value(j, "pad_friction_coefficient")
        springs[j, L.S_RADIUS] = sp.spring_value(j, "radius_m")
        springs[j, L.S_AZ] = math.radians(sp.azimuth_deg(j))
        springs[j, L.S_STATION_M] = sp.station_ongoing_m
        springs[j, L.S_STATION_S] = sp.station_spent_m
        springs[j, L.S_ENABLED] = 1.0 if sp.spring_enabled(j) else 0.0
    points = np.zeros((len(case.critical_pairs), 6))
    for k, pair in enumerate(case.critical_pairs):
        points[k] = (pair.ongoing.x_m, pair.ongoing.y_m, pair.ongoing.z_m,
                     pair.spent.x_m, pair.spent.y_m, pair.spent.z_m)
    env = None
    if case.has_envelopes:
        from . import envelopes  # loads the compiled geometry only for cases that need it

        env = envelopes.pack(case)
    return CaseArrays(p[None, :], springs[None, :, :], points[None, :, :], env)


def tile(arrays: CaseArrays, n: int) -> CaseArrays:
    """Repeat a batch-of-one n times."""
    return CaseArrays(
        np.repeat(arrays.params, n, axis=0),
        np.repeat(arrays.springs, n, axis=0),
        np.repeat(arrays.points, n, axis=0),
        arrays.envelopes,
    )


# ----------------------------------------------------------------------------- parameter paths


@dataclass(frozen=True)
class Parameter:
    """One dispersible scalar of a case, by stable path, with its nominal and spread (case units)."""

    path: str
    nominal: float
    sigma: float
    distribution: str
    tolerance: float  # half-width, case units
    unit: str


def _unit(name: str) -> str:
    for suffix, unit in (("_deg_s", "deg/s"), ("_deg", "deg"), ("_kg_m2", "kg m^2"), ("_kg", "kg"),
                         ("_n_per_m", "N/m"), ("_m", "m")):
        if name.endswith(suffix):
            return unit
    return ""


def _param(path: str, qty: Quantity) -> Parameter:
    return Parameter(path, qty.nominal, qty.sigma, qty.distribution, qty.tolerance_abs, _unit(path.split(".")[-1].split("[")[0]))


def parameters(case: SeparationCase, dispersed_only: bool = True) -> list[Parameter]:
    """Every dispersible parameter of a case, in a fixed order.

    With ``case.spring_tolerances == "independent"`` each spring's stiffness and stroke is its own
    parameter ``springs.stiffness_n_per_m[j]`` (same spread as the common value); otherwise one draw
    scales all springs together (the paper's reading)."""
    out: list[Parameter] = []
    for bname in ("ongoing", "spent"):
        body = getattr(case.bodies, bname)
        for name in _BODY_FIELDS:
            out.append(_param(f"bodies.{bname}.{name}", getattr(body, name)))
    for name in _MISSION_FIELDS:
        out.append(_param(f"mission.{name}", getattr(case.mission, name)))
    sp = case.springs
    for name in _SPRING_FIELDS:
        qty = getattr(sp, name)
        if qty is None or (name == "force_curve_scale" and sp.force_curve is None):
            continue  # a linear system has no curve factor, a tabulated one no stiffness
        if name == "pad_friction_coefficient" and sp.model != "plunger":
            continue  # only a plunger has a pad
        if case.spring_tolerances == "independent" and name != "radius_m":
            for j in range(sp.count):
                if sp.spring_enabled(j):
                    nominal = sp.spring_value(j, name)
                    scale = nominal / qty.nominal if qty.nominal else 1.0
                    tol_abs = qty.tolerance_abs * scale
                    out.append(Parameter(f"springs.{name}[{j}]", nominal, qty.sigma * scale, qty.distribution,
                                         tol_abs, _unit(name)))
        else:
            out.append(_param(f"springs.{name}", qty))
    if dispersed_only:
        out = [p for p in out if p.sigma > 0.0]
    return out


def set_parameter(arrays: CaseArrays, path: str, values: np.ndarray, nominal: float) -> None:
    """Write ``values`` (B,) of the parameter at ``path`` (case units) into the batch, in place.

    Spring-system values act relative to their nominal: a shared stiffness draw of +2 % raises
    every spring's stiffness (overridden ones included) by 2 %."""
    v = np.asarray(values, dtype=float)
    parts = path.split(".")
    if parts[0] == "bodies" and len(parts) == 3 and parts[1] in ("ongoing", "spent") and parts[2] in _BODY_FIELDS:
        o = L.BODY0 + (0 if parts[1] == "ongoing" else 1) * L.N_BODY_PARAMS
        arrays.params[:, o + _BODY_FIELDS[parts[2]]] = v
        return
    if parts[0] == "mission" and len(parts) == 2 and parts[1] in _MISSION_FIELDS:
        arrays.params[:, _MISSION_FIELDS[parts[1]]] = np.radians(v)
        return
    if parts[0] == "springs" and len(parts) == 2:
        name, _, idx = parts[1].partition("[")
        if name in _SPRING_FIELDS:
            col = _SPRING_FIELDS[name]
            if idx:  # one spring, absolute value
                arrays.springs[:, int(idx.rstrip("]")), col] = v
            elif nominal:  # all springs, relative to the common nominal
                arrays.springs[:, :, col] *= (v / nominal)[:, None]
            else:
                arrays.springs[:, :, col] = v[:, None]
            return
    raise KeyError(f"unknown parameter path {path!r}")
