"""Per-loop Kalman observer on the discrete position model (paper's TF + integrator).

The MPC needs the full model state, but only position (dead reckoning / altitude sensor) and
velocity (optical flow / sonar differentiation) are measured; the TF's internal states are not.
A steady-state Kalman filter (gain from the filter DARE, computed once) reconstructs them:

    x_pred = A x + B u_prev                      (u in model units)
    x      = x_pred + L ([p_meas, v_meas] - Cm x_pred)

Process noise enters through the input (an input-disturbance model of std ``sigma_u`` [model
units]) plus a small diagonal term; measurement noise has std ``sigma_p`` [m] and ``sigma_v`` [m/s]
(the paper's scenarios use white noise of 10-20 % of the operating point).

Delay compensation (``delay_compensation``; tum_ardrone's scheme; off by default, since it measured no
better on the square mission, README "Navdata mode and link delay"): a measurement that is ``age`` s old
when it arrives, and a command that takes ``command_delay`` s to reach the vehicle, make the controller
act on a state that is ``D = age + command_delay`` old. With ``k = round(D / T)`` loop periods, the
filter runs on the vehicle's delayed timeline (its prediction uses the input sent ``k`` periods before
the last one, the input the vehicle was flying on when it measured) and the state handed to the
controller is that filter state propagated ``k`` periods forward with the ``k`` inputs sent since, i.e.
the state at the moment this period's command takes effect. ``k = 0`` (a link without delay, every
simulation over inproc://) is the plain filter, unchanged. ``max_delay`` [s] bounds ``k``. The filter
keeps its own time: periods without a packet only move the forward prediction; a delay that shrinks is
caught up by prediction, one that grows (a packet no newer than the filter) corrects without predicting.
The delay is counted in loop periods, so a stalled loop (periods longer than T) is not modelled, by this
filter or by the plain one. """

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from flightctl.config import Section
from flightctl.model.tf import LoopModel


@dataclass(frozen=True, slots=True)
class EstimatorConfig:
    sigma_p: float = 0.05  # [m] position measurement noise std
    sigma_v: float = 0.05  # [m/s] velocity measurement noise std
    sigma_u: float = 1.0  # [model units] input-disturbance std (covers the cross-coupling drop, gusts)
    sigma_x: float = 1e-4  # small diagonal process noise on every state
    delay_compensation: bool = False  # predict over the link's reported delays (none: no effect)
    max_delay: float = 0.5  # [s] longest delay compensated (longer ones are clipped to it)


def read_estimator_config(root: Section) -> EstimatorConfig:
    sec = root.sub("estimator", required=False).check_keys(
        "sigma_p", "sigma_v", "sigma_u", "sigma_x", "delay_compensation", "max_delay")
    return EstimatorConfig(
        sigma_p=sec.number("sigma_p", 0.05, lo=0.0, hi=100.0, lo_open=True),
        sigma_v=sec.number("sigma_v", 0.05, lo=0.0, hi=100.0, lo_open=True),
        sigma_u=sec.number("sigma_u", 1.0, lo=0.0, hi=1e4, lo_open=True),
        sigma_x=sec.number("sigma_x", 1e-4, lo=0.0, hi=1.0, lo_open=True),
        delay_compensation=sec.boolean("delay_compensation", False),
        max_delay=sec.number("max_delay", 0.5, lo=0.0, hi=5.0),
    )


class LoopEstimator:
    """Steady-state Kalman observer for one loop."""

    def __init__(self, model: LoopModel, cfg: EstimatorConfig) -> None:
        self.model = model
        self.cfg = cfg
        n = model.n
        self.Cm = np.vstack([model.C, model.Cv])  # (2, n): position, velocity
        Qn = cfg.sigma_u**2 * (model.B @ model.B.T) + cfg.sigma_x**2 * np.eye(n)
        Rn = np.diag([cfg.sigma_p**2, cfg.sigma_v**2])
        # filter DARE (dual of the control DARE): prior covariance Pp
        Pp = scipy.linalg.solve_discrete_are(model.A.T, self.Cm.T, Qn, Rn)
        S = self.Cm @ Pp @ self.Cm.T + Rn
        self.L = Pp @ self.Cm.T @ np.linalg.inv(S)  # (n, 2)
        self.A = model.A
        self.b = model.B[:, 0].copy()
        # update() in one matvec: x+ = (I - L Cm)(A x + b u) + L [p; v] = F [x; u; p; v]
        ILC = np.eye(n) - self.L @ self.Cm
        self._F = np.hstack([ILC @ self.A, (ILC @ self.b)[:, None], self.L])
        self._z = np.zeros(n + 3)
        self._n = n
        self._position_is_x0 = bool(np.array_equal(model.C[0], np.eye(n)[0]))  # true for every paper model
        self.x = np.zeros(n)
        self._initialized = False

    def reset(self, position: float = 0.0, velocity: float = 0.0) -> None:
        """Start at rest at ``position``; the velocity part is set consistently when possible."""
        self.x = self.model.steady_state(position)
        if velocity != 0.0:
            cv = self.model.Cv[0]
            self.x += cv * (velocity / float(cv @ cv))
        self._initialized = True

    @property
    def initialized(self) -> bool:
        return self._initialized

    @property
    def update_matrix(self) -> np.ndarray:
        """F of ``x+ = F [x; u_prev; p_meas; v_meas]`` (one predict-and-correct), shape (n, n + 3)."""
        return self._F

    def update(self, u_prev_model: float, position: float, velocity: float) -> np.ndarray:
        """Predict with the last applied input, correct with the measurements; returns the state."""
        if not self._initialized:
            self.reset(position, velocity)
            return self.x
        z = self._z
        n = self._n
        z[:n] = self.x
        z[n] = u_prev_model
        z[n + 1] = position
        z[n + 2] = velocity
        self.x = self._F @ z
        return self.x

    def predict(self, u_prev_model: float) -> np.ndarray:
        """Prediction only, for a period without a fresh measurement (navdata slower than the loop)."""
        if self._initialized:
            self.x = self.A @ self.x + self.b * u_prev_model
        return self.x

    def forward(self, x: np.ndarray, inputs: Sequence[float]) -> np.ndarray:
        """``x`` propagated one period per input of ``inputs`` (oldest first, model units), no
        measurement: the open-loop prediction over a known delay. Returns a new array."""
        A, b = self.A, self.b
        for u in inputs:
            x = A @ x + b * u
        return x if inputs else x.copy()

    @property
    def position(self) -> float:
        if self._position_is_x0:
            return float(self.x[0])
        return float(self.model.C[0] @ self.x)

    @property
    def velocity(self) -> float:
        return float(self.model.Cv[0] @ self.x)
