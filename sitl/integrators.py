"""Integrators kept apart from the plants: exact ZOH for linear plants, Heun for nonlinear ones.

A plant is a vector field; the integrator decides how to advance it. For a linear time-invariant
plant driven by a zero-order-held input the exact discrete map is exp([[A, B], [0, 0]] dt).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import scipy.linalg


def zoh_discretize(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretization of x' = A x + B u with u held constant over ``dt`` [s]."""
    n, m = A.shape[0], B.shape[1]
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A * dt
    M[:n, n:] = B * dt
    E = scipy.linalg.expm(M)
    return E[:n, :n], E[:n, n:]


def heun_step(
    f: Callable[[float, np.ndarray], np.ndarray], t: float, x: np.ndarray, dt: float
) -> np.ndarray:
    """One trapezoidal (Heun) step of x' = f(t, x): the paper's 2 kHz nonlinear integrator."""
    k1 = f(t, x)
    k2 = f(t + dt, x + dt * k1)
    return np.asarray(x + 0.5 * dt * (k1 + k2))
