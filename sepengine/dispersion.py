"""Dispersion of a case's parameters: the table of random inputs, their sampling, and the physical
validity of each sample (Jeyakumar & Nageswara Rao 2006, Sec. 3 and Table 2).

The random inputs are exactly ``batch.parameters(case)`` (the dispersed ones, in its fixed order),
in case units.  A ``normal`` parameter is N(nominal, sigma^2) with sigma = tolerance / sigma_level
(the paper's tolerances read as 3 sigma); a ``uniform`` one is uniform on nominal +- tolerance;
``fixed`` ones are not dispersed and do not appear.  The parameters are independent, as eqs (21)-(22)
assume.

Sampling goes through standard-normal scores ``z`` (one column per parameter): plain random draws
``z ~ N(0, 1)``, or a Latin hypercube, one stratum of probability 1/m per sample in every column.
A uniform parameter maps its score through the normal CDF, so both schemes serve every
distribution with one array.

Validity.  A normal draw has unbounded support, so a sample can describe a body no physics admits:
a non-positive mass, stiffness or stroke, a negative spring radius, or an inertia tensor (eq 3)
that is not positive definite or whose principal moments break the triangle inequality
I1 + I2 >= I3 (the same test the case schema applies to nominal values, ``case.check_inertia``).
Such a sample is **rejected**: it is not integrated, it is counted per reason, and the statistics
are those of the distribution truncated to physical bodies.  Rejection (rather than clipping or
redrawing) keeps every accepted sample an exact draw of the conditional distribution, keeps the
sample stream of a block independent of what was rejected (so sharding stays exact), and makes
the size of the effect visible: with the paper's spent-body tolerances (+-10 % on the moments as
3 sigma) about 1.4 % of draws have Iyy + Izz < Ixx - a physically impossible tensor.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Literal

import numpy as np
from numba import njit
from scipy.special import ndtr, ndtri

from . import batch
from .batch import CaseArrays, Parameter
from .case import SeparationCase

Sampling = Literal["random", "lhs"]

_INERTIA = ("ixx_kg_m2", "iyy_kg_m2", "izz_kg_m2", "ixy_kg_m2", "ixz_kg_m2", "iyz_kg_m2")
#: Relative slack on the triangle inequality, as in ``case.check_inertia`` (a thin rod or flat
#: plate sits exactly on the boundary).
_TRIANGLE_SLACK = 1e-9
#: Latin-hypercube probabilities are kept this far inside (0, 1) so the normal quantile is finite.
_U_EPS = 2.0**-53


def table(case: SeparationCase) -> list[Parameter]:
    """The dispersed parameters of ``case`` (``batch.parameters``, dispersed only), fixed order."""
    return batch.parameters(case, dispersed_only=True)


def table_json(params: Sequence[Parameter]) -> list[dict[str, Any]]:
    """The dispersion table as JSON-ready rows (case units)."""
    return [
        {"path": p.path, "nominal": p.nominal, "sigma": p.sigma, "distribution": p.distribution,
         "tolerance": p.tolerance, "unit": p.unit}
        for p in params
    ]


def variances(params: Sequence[Parameter]) -> np.ndarray:
    """Var(x_i) of every parameter (case units squared), the Var(x_i) of eqs (21)-(22)."""
    return np.array([p.sigma**2 for p in params], dtype=float)


def standard_scores(rng: np.random.Generator, m: int, n: int, sampling: Sampling = "random") -> np.ndarray:
    """(m, n) standard-normal scores.

    ``random``: independent N(0, 1).  ``lhs``: a Latin hypercube of m points - in every column
    each probability stratum [j/m, (j+1)/m) holds exactly one sample, at a uniform position inside
    it, with an independent random permutation per column - mapped through the normal quantile."""
    if sampling == "random":
        return rng.standard_normal((m, n))
    if sampling == "lhs":
        strata = rng.permuted(np.tile(np.arange(m, dtype=float), (n, 1)), axis=1).T
        u = (strata + rng.random((m, n))) / m
        return ndtri(np.clip(u, _U_EPS, 1.0 - _U_EPS))
    raise ValueError(f"unknown sampling {sampling!r}")


def values_from_scores(params: Sequence[Parameter], z: np.ndarray) -> np.ndarray:
    """Parameter values (m, n), case units, from standard-normal scores (m, n)."""
    out = np.empty_like(z)
    for i, p in enumerate(params):
        if p.distribution == "normal":
            out[:, i] = p.nominal + p.sigma * z[:, i]
        elif p.distribution == "uniform":
            out[:, i] = p.nominal + p.tolerance * (2.0 * ndtr(z[:, i]) - 1.0)
        elif p.distribution == "fixed":
            out[:, i] = p.nominal
        else:
            raise ValueError(f"{p.path}: unknown distribution {p.distribution!r}")
    return out


def _column(params: Sequence[Parameter], values: np.ndarray, path: str, nominal: float) -> np.ndarray:
    for i, p in enumerate(params):
        if p.path == path:
            return values[:, i]
    return np.full(values.shape[0], nominal)


def validity(case: SeparationCase, params: Sequence[Parameter], values: np.ndarray) -> tuple[np.ndarray, dict[str, int]]:
    """Which samples describe physical bodies (see module doc).

    Returns the (m,) mask of valid samples and the count of samples failing each test (a sample
    can fail several; ``rejected`` counts each rejected sample once)."""
    m = values.shape[0]
    ok = np.ones(m, dtype=bool)
    reasons: dict[str, int] = {}

    def fail(name: str, bad: np.ndarray) -> None:
        nonlocal ok
        n = int(np.count_nonzero(bad))
        if n:
            reasons[name] = reasons.get(name, 0) + n
            ok &= ~bad

    for bname in ("ongoing", "spent"):
        body = getattr(case.bodies, bname)
        pre = f"bodies.{bname}."
        fail(f"{pre}mass_kg<=0", _column(params, values, pre + "mass_kg", body.mass_kg.nominal) <= 0.0)
        ixx, iyy, izz, ixy, ixz, iyz = (_column(params, values, pre + n, getattr(body, n).nominal) for n in _INERTIA)
        cols = [np.ascontiguousarray(a, dtype=float) for a in (ixx, iyy, izz, ixy, ixz, iyz)]
        not_pd, triangle = _inertia_flags(cols[0], cols[1], cols[2], cols[3], cols[4], cols[5], _TRIANGLE_SLACK)
        fail(f"{pre}inertia_not_positive_definite", not_pd)
        fail(f"{pre}inertia_triangle_inequality", triangle)
    for i, p in enumerate(params):
        if not p.path.startswith("springs."):
            continue
        v = values[:, i]
        if p.path.startswith("springs.radius_m"):
            fail(f"{p.path}<0", v < 0.0)
        else:  # stiffness and stroke, shared or per spring
            fail(f"{p.path}<=0", v <= 0.0)
    rejected = int(m - np.count_nonzero(ok))
    if rejected:
        reasons["rejected"] = rejected
    return ok, reasons


@njit(cache=True)
def _inertia_flags(ixx: np.ndarray, iyy: np.ndarray, izz: np.ndarray, ixy: np.ndarray, ixz: np.ndarray,
                   iyz: np.ndarray, slack: float) -> tuple[np.ndarray, np.ndarray]:
    """Per sample: the eq-3 tensor [[Ixx, -Ixy, -Ixz], [-Ixy, Iyy, -Iyz], [-Ixz, -Iyz, Izz]] is not
    positive definite; or it is, and its principal moments break I1 + I2 >= I3 (1 - slack).

    The principal moments in closed form (the trigonometric solution of the characteristic
    cubic of a symmetric 3x3 matrix), one sample at a time: LAPACK's eigvalsh on a (m, 3, 3)
    stack was most of a block's sampling time.  They agree with eigvalsh to ~1e-15 of the largest
    moment, so only a draw within that of a boundary could be judged differently."""
    m = ixx.shape[0]
    not_pd = np.zeros(m, dtype=np.bool_)
    triangle = np.zeros(m, dtype=np.bool_)
    for i in range(m):
        a, b, c = ixx[i], iyy[i], izz[i]
        d, e, f = -ixy[i], -ixz[i], -iyz[i]  # off-diagonal entries (0,1), (0,2), (1,2)
        p1 = d * d + e * e + f * f
        if p1 == 0.0:
            lo = min(a, min(b, c))
            hi = max(a, max(b, c))
            mid = a + b + c - lo - hi
        else:
            q = (a + b + c) / 3.0
            p2 = (a - q) * (a - q) + (b - q) * (b - q) + (c - q) * (c - q) + 2.0 * p1
            p = math.sqrt(p2 / 6.0)
            ba, bb, bc = (a - q) / p, (b - q) / p, (c - q) / p
            bd, be, bf = d / p, e / p, f / p
            r = 0.5 * (ba * (bb * bc - bf * bf) - bd * (bd * bc - bf * be) + be * (bd * bf - bb * be))
            r = min(max(r, -1.0), 1.0)
            phi = math.acos(r) / 3.0
            hi = q + 2.0 * p * math.cos(phi)
            lo = q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)
            mid = 3.0 * q - hi - lo
        bad = min(a, min(b, c)) <= 0.0 or lo <= 0.0
        not_pd[i] = bad
        triangle[i] = (not bad) and (lo + mid < hi * (1.0 - slack))
    return not_pd, triangle


def apply(base: CaseArrays, params: Sequence[Parameter], values: np.ndarray) -> CaseArrays:
    """A batch of len(values) cases: the nominal batch-of-one ``base`` with each row's parameter
    values written in (``batch.set_parameter``; shared spring values act relative to nominal)."""
    m = values.shape[0]
    # the same values as batch.tile (np.repeat), written by a broadcast copy (3x faster)
    par, spr, pts = (np.broadcast_to(a, (m,) + a.shape[1:]).copy() for a in (base.params, base.springs, base.points))
    arrays = CaseArrays(par, spr, pts, base.envelopes)  # the envelopes are shared (shapes are not dispersed)
    for i, p in enumerate(params):
        batch.set_parameter(arrays, p.path, values[:, i], p.nominal)
    return arrays
