"""The integrator (Sec. 4): classical RK4 shows order 4 on the paper's case, and the compiled
kernel is the reference driver (`integrator.integrate_fixed`) applied to the kernel's own
right-hand side (`separation.rhs`)."""

from __future__ import annotations

import numpy as np
import pytest
from enginecases import make_case

from sepengine import integrator
from sepengine import layout as L
from sepengine.batch import pack
from sepengine.examples import jeyakumar2006
from sepengine.separation import rhs, simulate


def _errors(case, steps, h_ref):
    a = pack(case)
    ref = simulate(a.params, a.springs, a.points, h_ref).y_release[0]
    # per-state error scaled by the state's size, with a floor (1e-3 of the unit) for states ~0
    scale = np.maximum(np.abs(ref), 1e-3)
    return np.array([np.max(np.abs(simulate(a.params, a.springs, a.points, h).y_release[0] - ref) / scale)
                     for h in steps])


@pytest.mark.parametrize("model", ["paper", "contact"])
def test_observed_order_is_four(model):
    """Errors at h, h/2, h/4 against h/64 on the paper's nominal case (gravity on): the observed
    order log2(e(h)/e(h/2)) must be 4 within 0.25 (measured: 3.98 and 3.99 for the paper model,
    3.96 and 3.98 for the contact model).  h = 0.05 t_q keeps the errors (1e-7 .. 1e-9) far
    above roundoff (1e-15) and in the asymptotic range; the reference's own error is ~4e-15."""
    case = jeyakumar2006()
    case.springs.model = model
    e = _errors(case, (0.05, 0.025, 0.0125), 0.05 / 64)
    order = np.log2(e[:-1] / e[1:])
    assert np.all(np.abs(order - 4.0) < 0.25), order


def test_kernel_equals_reference_driver_on_the_same_rhs():
    """simulate() and integrate_fixed(rhs) take the same RK4 steps on the same right-hand side
    (paper model, whole spring phase [0, t_q]): agreement to roundoff, 1e-12 relative."""
    case = jeyakumar2006()
    a = pack(case)
    h = 0.02
    res = simulate(a.params, a.springs, a.points, h)
    tq = res.quarter_period_s[0]
    y = integrator.integrate_fixed(lambda t, yy: rhs(t, yy, a.params, a.springs), 0.0, res.y0, tq, h * tq)
    scale = np.maximum(np.abs(res.y_release[0]), 1e-3)
    assert np.max(np.abs(y[0] - res.y_release[0]) / scale) < 1e-12


def test_rhs_is_the_equations_of_motion_at_t0():
    """Spot check of separation.rhs against eqs (4)-(6) written out by hand for the symmetric
    no-gravity case at t = 0: dv_z = +-sum kappa xi / m, everything else zero except the Euler
    rates of the (zero) body rates and the position rates (= velocities, zero)."""
    case = make_case("paper")
    a = pack(case)
    res = simulate(a.params, a.springs, a.points, 0.5)
    d = rhs(0.0, res.y0, a.params, a.springs)[0]
    f = 12 * 9360.0 * 0.0938
    expect = np.zeros(24)
    expect[L.VZ] = f / 1582.6
    expect[12 + L.VZ] = -f / 3200.0
    np.testing.assert_allclose(d, expect, atol=1e-12)


def test_rk4_tableau_on_linear_decay_is_exact_stability_polynomial():
    """integrator.RK4 on y' = -y: one step multiplies y by R(h) = 1 - h + h^2/2 - h^3/6 + h^4/24
    exactly (the classical RK4 stability polynomial), so n steps give R(h)^n to roundoff (1e-15).
    The global error against exp(-1) then falls as h^4 (order 4 +- 0.1 in the pre-asymptotic
    range: the next term of the error is h^5 with a comparable coefficient)."""
    f = lambda t, y: -y  # noqa: E731
    errs = []
    for n in (10, 20, 40):
        h = 1.0 / n
        y = integrator.integrate_fixed(f, 0.0, np.ones((1, 1)), 1.0, h)[0, 0]
        rh = 1 - h + h**2 / 2 - h**3 / 6 + h**4 / 24
        assert y == pytest.approx(rh**n, rel=1e-14)
        errs.append(abs(y - np.exp(-1.0)))
    order = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    np.testing.assert_allclose(order, 4.0, atol=0.1)
