"""Discrete PD position controller with a first-order filtered derivative.

This is the baseline controller of Santoso et al., IEEE TSMC 2018, Sec. VII (Figs. 25-27):

    C(s) = K_p + K_d * K_f s / (s + K_f)

The paper prints the filter as ``K_f s / (s + K_f s)``, a typo: that expression is the
constant ``K_f / (1 + K_f)`` and has no derivative action. ``K_f`` [rad/s] is the
derivative-filter bandwidth.

Discretization (period ``T`` [s]). The derivative filter ``K_f / (s + K_f)`` is discretized
exactly by zero-order hold (step invariance, pole ``a = exp(-K_f T)``) and driven by the
backward-difference derivative of the error:

    d[k] = a d[k-1] + K_d (1 - a) / T * (e[k] - e[k-1])
    u[k] = clip(K_p e[k] + d[k], u_min, u_max)

so that

    C(z) = K_p + K_d (1 - a) / T * (1 - z^-1) / (1 - a z^-1).

Why this discretization:

* The pole ``a = exp(-K_f T)`` lies in ``(0, 1)`` for any ``K_f T > 0``: always stable and
  never oscillating. The paper's roll gains (``K_f = 1151.2`` rad/s, ``T = 0.01`` s, so
  ``K_f T = 11.5``) put the filter far beyond Nyquist (``pi / T = 314`` rad/s). Tustin
  would then place the pole at ``(1 - K_f T/2) / (1 + K_f T/2) = -0.70``, an alternating,
  ringing derivative. Step-invariant ZOH of the whole ``K_d K_f s / (s + K_f)`` would give a
  first-sample derivative kick of ``K_d K_f = 9.97e4`` per metre of error step.
* The derivative gain never exceeds that of the plain backward difference: the Nyquist gain
  of the derivative path is ``2 K_d (1 - a) / (T (1 + a)) <= 2 K_d / T``. As
  ``K_f T -> inf`` the scheme becomes the unfiltered backward difference
  ``K_d (e[k] - e[k-1]) / T``.
* As ``K_f T -> 0`` it converges to the continuous controller. Low-frequency response
  ``C(e^{jwT}) = C(jw) (1 + O(wT))``, and the unit-step samples match the continuous step
  response to relative order ``K_f T / 2`` in the derivative term.

The output is clipped to ``[u_min, u_max]``. A PD has no integrator, so saturation cannot
wind anything up: the internal state evolves exactly as in the unclipped controller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["PDController", "PDGains"]


@dataclass(frozen=True)
class PDGains:
    """Gains of ``C(s) = kp + kd * kf s / (s + kf)``.

    Attributes:
        kp: proportional gain [output unit / m].
        kd: derivative gain [output unit * s / m].
        kf: derivative low-pass filter bandwidth [rad/s], > 0.
    """

    kp: float
    kd: float
    kf: float

    def __post_init__(self) -> None:
        for name in ("kp", "kd", "kf"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value}")
        if not self.kf > 0.0:
            raise ValueError(f"kf must be > 0, got {self.kf}")

    def continuous_transfer_function(
        self,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Continuous ``C(s)`` as ``(num, den)`` in descending powers of ``s``.

        ``C(s) = ((kp + kd kf) s + kp kf) / (s + kf)``.
        """
        num = np.array([self.kp + self.kd * self.kf, self.kp * self.kf], dtype=np.float64)
        den = np.array([1.0, self.kf], dtype=np.float64)
        return num, den


class PDController:
    """Discrete PD controller with a ZOH-discretized derivative filter (see module doc).

    ``step(error)`` is plain float arithmetic, suitable for the control loop.
    """

    __slots__ = ("_gains", "_T", "_u_min", "_u_max", "_a", "_cd", "_kp", "_d", "_e_prev")

    def __init__(
        self,
        gains: PDGains,
        T: float,
        u_min: float = -math.inf,
        u_max: float = math.inf,
    ) -> None:
        """Create the controller in its zero initial state (see :meth:`reset`).

        Args:
            gains: PD gains (``kp``, ``kd``, ``kf``).
            T: sample period [s], > 0.
            u_min: lower output bound [output unit].
            u_max: upper output bound [output unit], ``>= u_min``.
        """
        if not (math.isfinite(T) and T > 0.0):
            raise ValueError(f"T must be finite and > 0, got {T}")
        if math.isnan(u_min) or math.isnan(u_max) or u_min > u_max:
            raise ValueError(f"need u_min <= u_max, got [{u_min}, {u_max}]")
        self._gains = gains
        self._T = float(T)
        self._u_min = float(u_min)
        self._u_max = float(u_max)
        # a = exp(-kf T); 1 - a computed as -expm1(-kf T) to keep precision when kf T << 1.
        self._a = math.exp(-gains.kf * self._T)
        self._cd = gains.kd * (-math.expm1(-gains.kf * self._T)) / self._T
        self._kp = float(gains.kp)
        self._d = 0.0
        self._e_prev = 0.0

    @property
    def gains(self) -> PDGains:
        """The continuous-time gains."""
        return self._gains

    @property
    def T(self) -> float:
        """Sample period [s]."""
        return self._T

    @property
    def bounds(self) -> tuple[float, float]:
        """Output bounds ``(u_min, u_max)``."""
        return self._u_min, self._u_max

    @property
    def pole(self) -> float:
        """Derivative-filter pole ``a = exp(-kf T)``, in ``(0, 1)``."""
        return self._a

    def reset(self, initial_error: float = 0.0) -> None:
        """Reset the filter state.

        Args:
            initial_error: error [m] assumed to have been held before the next ``step``. The
                default 0 is the zero initial state of :meth:`transfer_function`: a nonzero
                first error then produces the derivative kick of a step. Passing the current
                error gives a bumpless start (no derivative kick).
        """
        if not math.isfinite(initial_error):
            raise ValueError(f"initial_error must be finite, got {initial_error}")
        self._d = 0.0
        self._e_prev = float(initial_error)

    def step(self, error: float) -> float:
        """Advance one period.

        Args:
            error: ``reference - measured`` position [m].

        Returns:
            Control output ``u[k]`` clipped to ``[u_min, u_max]``.

        Raises:
            ValueError: on a non-finite error, leaving the state untouched.
        """
        e = float(error)
        if not math.isfinite(e):
            raise ValueError(f"error must be finite, got {error}")
        d = self._a * self._d + self._cd * (e - self._e_prev)
        self._d = d
        self._e_prev = e
        u = self._kp * e + d
        if u > self._u_max:
            return self._u_max
        if u < self._u_min:
            return self._u_min
        return u

    def transfer_function(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Discrete unclipped ``C(z)`` as ``(num, den)`` in descending powers of ``z``.

        ``C(z) = ((kp + c) z - (kp a + c)) / (z - a)`` with ``a = exp(-kf T)`` and
        ``c = kd (1 - a) / T``. This form suits ``scipy.signal.dlti`` and, because both
        polynomials have degree 1, also ``scipy.signal.lfilter`` (powers of ``z^-1``).
        """
        a = self._a
        c = self._cd
        kp = self._kp
        num = np.array([kp + c, -(kp * a + c)], dtype=np.float64)
        den = np.array([1.0, -a], dtype=np.float64)
        return num, den
