"""Integrators kept apart from the plants: exact ZOH for linear plants, Heun for nonlinear ones.

A plant is a vector field; the integrator decides how to advance it. For a linear time-invariant
plant driven by a zero-order-held input the exact discrete map is exp([[A, B], [0, 0]] dt).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import scipy.linalg


def tf2ss(num: np.ndarray, den: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Controllable canonical realization (A, B, C, D) of num(s)/den(s), highest power first: the
    realization (and arithmetic) of MATLAB's and scipy's ``tf2ss``, without importing ``scipy.signal``
    on the plant's start-up path. ``den[0]`` must be non-zero and ``len(num) <= len(den)``."""
    d = np.asarray(den, dtype=float)
    n = np.atleast_1d(np.asarray(num, dtype=float)) / d[0]
    d = d / d[0]
    lead = 0  # numerator coefficients that are zero to rounding are no coefficients
    while lead < n.size - 1 and abs(n[lead]) <= 1e-14:
        lead += 1
    n = n[lead:]
    K = d.size
    if n.size > K:
        raise ValueError("improper transfer function: num is longer than den")
    n = np.concatenate((np.zeros(K - n.size), n))
    A = np.vstack((-d[1:][np.newaxis, :], np.eye(K - 2, K - 1)))
    B = np.eye(K - 1, 1)
    C = n[np.newaxis, 1:] - np.outer(n[:1], d[1:])
    return A, B, C, n[:1].reshape(1, 1)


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
