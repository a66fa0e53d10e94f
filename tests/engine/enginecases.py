"""Small builders of separation cases for the exact-physics tests (tests/engine).

Every builder returns a validated :class:`~sepengine.case.SeparationCase`; the tests change the
few fields they exercise and leave the rest neutral (gravity off, no initial rates, CG on the
spring axis, diagonal inertia), so that a closed form exists.  Units: SI, angles in degrees at
the case edge (the case schema's convention).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from sepengine import layout as L
from sepengine.batch import CaseArrays, pack
from sepengine.case import SeparationCase
from sepengine.separation import BatchResult, simulate
from sepengine.stepping import step_for

# Paper-like numbers (Table 2, Sec. 4) so that the magnitudes tested are the ones that matter.
M_ONGOING = 1582.6
M_SPENT = 3200.0
KAPPA = 9360.0
XI = 0.0938
N_SPRINGS = 12


def base_dict(model: str = "paper") -> dict[str, Any]:
    """A symmetric no-gravity case: CG on the spring axis, diagonal inertia, no initial rates."""
    return {
        "name": "test",
        "mission": {
            "position_eci_m": [-5.04096e6, 4.2639e6, -3.63485e5],
            "psi_deg": 1.06252, "theta_deg": 142.173, "phi_deg": -0.0716475,
        },
        "launch_site": {"longitude_deg": 80.23621, "geodetic_latitude_deg": 13.73204, "azimuth_deg": 102.0},
        "bodies": {
            "ongoing": {"mass_kg": M_ONGOING, "cg_x_m": 0.0, "cg_y_m": 0.0, "cg_z_m": 5.8042,
                        "ixx_kg_m2": 663.0, "iyy_kg_m2": 769.0, "izz_kg_m2": 809.0},
            "spent": {"mass_kg": M_SPENT, "cg_x_m": 0.0, "cg_y_m": 0.0, "cg_z_m": 12.258,
                      "ixx_kg_m2": 32741.0, "iyy_kg_m2": 32416.0, "izz_kg_m2": 3734.0},
        },
        "springs": {"count": N_SPRINGS, "model": model, "stiffness_n_per_m": KAPPA, "stroke_m": XI,
                    "radius_m": 0.5, "station_ongoing_m": 7.0, "station_spent_m": 7.1},
        "integration": {"step": 0.001, "gravity": False},
    }


def merge(d: dict[str, Any], patch: dict[str, Any]) -> dict[str, Any]:
    """Recursive dict update (returns a new dict)."""
    out = dict(d)
    for k, v in patch.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def make_case(model: str = "paper", **patch: Any) -> SeparationCase:
    return SeparationCase.model_validate(merge(base_dict(model), patch))


def run(case: SeparationCase, step: float | None = None, history_rows: int = 0,
        arrays: CaseArrays | None = None) -> tuple[CaseArrays, BatchResult]:
    a = arrays if arrays is not None else pack(case)
    res = simulate(a.params, a.springs, a.points, step_for(case) if step is None else step,
                   history_rows=history_rows)
    assert res.status[0] == L.STATUS_OK, L.STATUS_MESSAGES[int(res.status[0])]
    return a, res


def reduced_mass(m1: float = M_ONGOING, m2: float = M_SPENT) -> float:
    return m1 * m2 / (m1 + m2)


def ideal_release_speed(n: int = N_SPRINGS, kappa: float = KAPPA, xi: float = XI,
                        m_star: float | None = None) -> float:
    """sqrt(2E/m*), E = sum 1/2 kappa xi^2: the 1-D two-body oscillator's speed at release, m/s."""
    m_star = reduced_mass() if m_star is None else m_star
    return math.sqrt(2.0 * 0.5 * n * kappa * xi * xi / m_star)


def t_cbi_to_body_state(y: np.ndarray, params: np.ndarray, b: int) -> np.ndarray:
    """T_CBI->body of body b for states (B, 24), (B, 3, 3)."""
    from sepengine.frames import t_cbi_to_body

    o = 12 * b
    return t_cbi_to_body(y[:, o + L.PSI], y[:, o + L.THETA], y[:, o + L.PHI],
                         params[:, L.PSI0], params[:, L.THETA0], params[:, L.PHI0])


def inertia(params: np.ndarray, b: int) -> np.ndarray:
    """Eq (3) inertia tensor of body b from packed params (batch of one), (3, 3)."""
    from sepengine.case import inertia_tensor

    o = L.BODY0 + b * L.N_BODY_PARAMS
    p = params[0]
    return inertia_tensor(p[o + L.B_IXX], p[o + L.B_IYY], p[o + L.B_IZZ], p[o + L.B_IXY], p[o + L.B_IXZ],
                          p[o + L.B_IYZ])


def momenta_cbi(y: np.ndarray, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Total linear momentum (kg m/s) and angular momentum about the CBI origin (kg m^2/s) of the
    two-body system, CBI components, for one state (24,)."""
    yy = y[None, :]
    p_tot = np.zeros(3)
    l_tot = np.zeros(3)
    for b in range(2):
        o = 12 * b
        m = params[0, L.BODY0 + b * L.N_BODY_PARAMS + L.B_MASS]
        t = t_cbi_to_body_state(yy, params, b)[0]
        v = t.T @ y[o:o + 3]
        r = y[o + L.X:o + L.Z + 1]
        w = y[o + L.R:o + L.P + 1]
        p_tot += m * v
        l_tot += m * np.cross(r, v) + t.T @ (inertia(params, b) @ w)
    return p_tot, l_tot
