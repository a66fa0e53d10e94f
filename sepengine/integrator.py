"""Fixed-step explicit Runge-Kutta integration (Jeyakumar & Nageswara Rao 2006, Sec. 4).

The method is data: a Butcher tableau (A, B, C) as in scipy's ``integrate._ivp``; the paper's
classical fourth-order Runge-Kutta is ``RK4``.  :func:`integrate_fixed` is the batch reference
driver for any right-hand side ``f(t, y) -> dy/dt`` with y of shape (B, n); the separation kernel
(`separation.py`) runs the same tableau inside its compiled loop, with event location at spring
release.  The paper normalises time by the spring quarter period t_q and uses a step of 0.001; a
step ``h`` here is likewise a fraction of t_q (h_s = h t_q).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Tableau:
    a: np.ndarray  # (s, s) strictly lower triangular
    b: np.ndarray  # (s,)
    c: np.ndarray  # (s,)
    order: int

    @property
    def stages(self) -> int:
        return self.b.shape[0]


RK4 = Tableau(
    a=np.array([[0.0, 0.0, 0.0, 0.0], [0.5, 0.0, 0.0, 0.0], [0.0, 0.5, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]]),
    b=np.array([1.0 / 6.0, 1.0 / 3.0, 1.0 / 3.0, 1.0 / 6.0]),
    c=np.array([0.0, 0.5, 0.5, 1.0]),
    order=4,
)


def step(f: Callable[[float, np.ndarray], np.ndarray], t: float, y: np.ndarray, h: float,
         tableau: Tableau = RK4) -> np.ndarray:
    """One explicit Runge-Kutta step of size h from (t, y), y of shape (B, n)."""
    k = np.empty((tableau.stages,) + y.shape)
    for i in range(tableau.stages):
        yi = y + h * np.tensordot(tableau.a[i, :i], k[:i], axes=(0, 0)) if i else y
        k[i] = f(t + tableau.c[i] * h, yi)
    return y + h * np.tensordot(tableau.b, k, axes=(0, 0))


def integrate_fixed(f: Callable[[float, np.ndarray], np.ndarray], t0: float, y0: np.ndarray, t1: float,
                    h: float, tableau: Tableau = RK4) -> np.ndarray:
    """Integrate from t0 to t1 with steps of h; the last step is shortened to land on t1 exactly."""
    y = np.array(y0, dtype=float)
    n = int(np.ceil((t1 - t0) / h - 1e-9))
    t = t0
    for i in range(n):
        hi = t1 - t if i == n - 1 else h
        y = step(f, t, y, hi, tableau)
        t = t0 + (i + 1) * h if i < n - 1 else t1
    return y


def steps_for(duration: float, h: float) -> int:
    """Number of steps of (at most) h covering ``duration``."""
    return max(1, int(np.ceil(duration / h - 1e-9)))
