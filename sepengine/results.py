"""Physical outputs of a batch run, in the CBI frame (Jeyakumar & Nageswara Rao 2006, eqs 18-20).

``outputs`` maps every named output to a (B,) array, the vocabulary shared by the nominal report,
the statistics and the comparisons:

* ``ongoing.<dof>`` / ``spent.<dof>`` - the 12 dof of each body at the end of the run: velocity
  and position of the CG in CBI axes, body rates r, q, p (deg/s), Euler angles w.r.t. LPI (deg);
* ``body_rate_deg_s.<body>`` - |omega| (eq 18);
* ``relative_velocity_m_s`` - v_R (eq 19); ``relative_distance_m`` - d_R between the CGs (eq 20);
* ``initial_distance_m``, ``gap_m`` (d_R at spring release minus d_R at t = 0, the paper's "gap"),
  ``interface_opening_m`` (smallest increase of a spring's seat distance at release),
  ``quarter_period_s``, ``release_time_s``;
* ``clearance.<pair>.min_m`` / ``.min_time_s`` / ``.release_m`` / ``.initial_m`` for each critical pair,
  and ``.min_after_release_m`` / ``.min_after_release_time_s``: the smallest clearance from spring
  release on (through the coast), where a shrinking clearance means a recontact hazard;
* with envelopes on both bodies (issue 15): ``min_clearance_m``, the smallest signed distance
  between the two envelopes over the stroke and the coast (negative: interpenetration), its time
  ``min_clearance_time_s`` and the distance at t = 0 ``initial_clearance_m``.
"""

from __future__ import annotations

import math

import numpy as np

from . import layout as L
from .frames import t_cbi_to_body
from .separation import BatchResult

_DEG = 180.0 / math.pi


def _cbi_velocity(y: np.ndarray, params: np.ndarray, b: int) -> np.ndarray:
    o = 12 * b
    t = t_cbi_to_body(y[:, o + L.PSI], y[:, o + L.THETA], y[:, o + L.PHI],
                      params[:, L.PSI0], params[:, L.THETA0], params[:, L.PHI0])
    return np.einsum("bji,bj->bi", t, y[:, o:o + 3])


def dof(y: np.ndarray, params: np.ndarray) -> dict[str, np.ndarray]:
    """The 12 dof of both bodies in output units from states (B, 24)."""
    out: dict[str, np.ndarray] = {}
    for b, body in enumerate(L.BODY_NAMES):
        o = 12 * b
        v = _cbi_velocity(y, params, b)
        vals = [v[:, 0], v[:, 1], v[:, 2], y[:, o + L.X], y[:, o + L.Y], y[:, o + L.Z]]
        vals += [y[:, o + i] * _DEG for i in (L.R, L.Q, L.P, L.PSI, L.THETA, L.PHI)]
        for name, val in zip(L.DOF_NAMES, vals):
            out[f"{body}.{name}"] = val
    return out


def _relative(y: np.ndarray, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    dv = _cbi_velocity(y, params, 0) - _cbi_velocity(y, params, 1)
    dr = y[:, L.X:L.Z + 1] - y[:, 12 + L.X:12 + L.Z + 1]
    return np.linalg.norm(dv, axis=1), np.linalg.norm(dr, axis=1)


def _distance(y: np.ndarray) -> np.ndarray:
    """d_R (eq 20) of states (B, 24), as ``_relative`` computes it."""
    return np.linalg.norm(y[:, L.X:L.Z + 1] - y[:, 12 + L.X:12 + L.Z + 1], axis=1)


def outputs(params: np.ndarray, result: BatchResult, pair_names: list[str] | tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """Every named output (see module doc) for a batch, (B,) arrays; NaN where a case failed."""
    y = result.y_final
    out = dof(y, params)
    for b, body in enumerate(L.BODY_NAMES):
        o = 12 * b
        out[f"body_rate_deg_s.{body}"] = np.linalg.norm(y[:, o + L.R:o + L.P + 1], axis=1) * _DEG  # eq (18)
    v_r, d_r = _relative(y, params)
    d_0 = _distance(result.y0)  # the same bits as _relative's, without its two attitude transforms
    d_rel = _distance(result.y_release)
    out["relative_velocity_m_s"] = v_r  # eq (19)
    out["relative_distance_m"] = d_r  # eq (20)
    out["initial_distance_m"] = d_0
    out["gap_m"] = d_rel - d_0
    if result.seat_opening_m.shape[1]:
        out["interface_opening_m"] = np.min(result.seat_opening_m, axis=1)
    out["quarter_period_s"] = result.quarter_period_s
    out["release_time_s"] = result.release_time_s
    out["end_time_s"] = result.final_time_s
    if result.clearance is not None:
        out["min_clearance_m"] = result.clearance[:, L.C_MIN].copy()
        out["min_clearance_time_s"] = result.clearance[:, L.C_TIME].copy()
        out["initial_clearance_m"] = result.clearance[:, L.C_INITIAL].copy()
    for k, name in enumerate(pair_names):
        out[f"clearance.{name}.initial_m"] = result.pairs[:, k, 0]
        out[f"clearance.{name}.release_m"] = result.pairs[:, k, 1]
        out[f"clearance.{name}.min_m"] = result.pairs[:, k, 2]
        out[f"clearance.{name}.min_time_s"] = result.pairs[:, k, 3]
        out[f"clearance.{name}.min_after_release_m"] = result.pairs[:, k, 4]
        out[f"clearance.{name}.min_after_release_time_s"] = result.pairs[:, k, 5]
    bad = result.status != L.STATUS_OK
    if bad.any():
        for v in out.values():
            v[bad] = np.nan
    return out


def release_outputs(params: np.ndarray, result: BatchResult) -> dict[str, np.ndarray]:
    """The 12 dof and eqs (18)-(20) at the spring-release instant, (B,) arrays."""
    y = result.y_release
    out = dof(y, params)
    for b, body in enumerate(L.BODY_NAMES):
        o = 12 * b
        out[f"body_rate_deg_s.{body}"] = np.linalg.norm(y[:, o + L.R:o + L.P + 1], axis=1) * _DEG
    v_r, d_r = _relative(y, params)
    out["relative_velocity_m_s"] = v_r
    out["relative_distance_m"] = d_r
    return out


def point_distance_m(y: np.ndarray, params: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Distance (eq 20 between points) of each critical pair at states (B, 24), m, (B, m).

    ``points`` (B, m, 6) holds each pair's (x, y, station) on the ongoing then the spent body."""
    pos = []
    for b in range(2):
        o = 12 * b
        t = t_cbi_to_body(y[:, o + L.PSI], y[:, o + L.THETA], y[:, o + L.PHI],
                          params[:, L.PSI0], params[:, L.THETA0], params[:, L.PHI0])
        cg = params[:, L.BODY0 + b * L.N_BODY_PARAMS:]
        arm = np.stack([points[:, :, 3 * b] - cg[:, None, L.B_CGX], points[:, :, 3 * b + 1] - cg[:, None, L.B_CGY],
                        cg[:, None, L.B_CGZ] - points[:, :, 3 * b + 2]], axis=-1)
        pos.append(y[:, None, o + L.X:o + L.Z + 1] + np.einsum("bji,bkj->bki", t, arm))
    return np.linalg.norm(pos[0] - pos[1], axis=-1)


def history_table(params: np.ndarray, result: BatchResult, i: int, points: np.ndarray | None = None,
                  pair_names: list[str] | tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """Decimated time history of case i: time, 12 dof per body (output units), v_R, d_R, |omega|,
    and the distance of each critical pair (``clearance.<pair>_m``) when ``points`` (B, m, 6) is given."""
    if result.history is None or result.history_len is None:
        raise ValueError("the run kept no history")
    n = int(result.history_len[i])
    h = result.history[i, :n]
    pr = np.repeat(params[i:i + 1], n, axis=0)
    y = h[:, 1:]
    table = {"t_s": h[:, 0]}
    table.update(dof(y, pr))
    v_r, d_r = _relative(y, pr)
    table["relative_velocity_m_s"] = v_r
    table["relative_distance_m"] = d_r
    for b, body in enumerate(L.BODY_NAMES):
        o = 12 * b
        table[f"body_rate_deg_s.{body}"] = np.linalg.norm(y[:, o + L.R:o + L.P + 1], axis=1) * _DEG
    if result.history_clearance is not None:
        table["envelope_clearance_m"] = result.history_clearance[i, :n].copy()
    if points is not None and len(pair_names):
        d = point_distance_m(y, pr, np.repeat(points[i:i + 1], n, axis=0))
        for k, name in enumerate(pair_names):
            table[f"clearance.{name}_m"] = d[:, k]
    return table


def body_poses(y: np.ndarray, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R, p) per body of states (B, 24): R (B, 2, 3, 3) body -> CBI rotations and p (B, 2, 3) the
    CG positions in CBI, m (the poses ``geometry.envelope_distance`` takes)."""
    rs, ps = [], []
    for b in range(2):
        o = 12 * b
        t = t_cbi_to_body(y[:, o + L.PSI], y[:, o + L.THETA], y[:, o + L.PHI],
                          params[:, L.PSI0], params[:, L.THETA0], params[:, L.PHI0])
        rs.append(np.transpose(t, (0, 2, 1)))
        ps.append(y[:, o + L.X:o + L.Z + 1])
    return np.stack(rs, axis=1), np.stack(ps, axis=1)


def to_body_point(point_cbi: np.ndarray, y: np.ndarray, params: np.ndarray, body: int) -> np.ndarray:
    """CBI points (B, 3) in a body's frame in the case's conventions (x_m, y_m, station_m): body
    axes about the CG, then x + cg_x, y + cg_y, station = cg_z - z (case.py)."""
    r, p = body_poses(y, params)
    v = np.einsum("bji,bj->bi", r[:, body], point_cbi - p[:, body])
    o = L.BODY0 + body * L.N_BODY_PARAMS
    return np.stack([v[:, 0] + params[:, o + L.B_CGX], v[:, 1] + params[:, o + L.B_CGY],
                     params[:, o + L.B_CGZ] - v[:, 2]], axis=1)
