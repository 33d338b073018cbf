"""Per-loop Kalman observer on the discrete position model (paper's TF + integrator).

The MPC needs the full model state, but only position (dead reckoning / altitude sensor) and
velocity (optical flow / sonar differentiation) are measured; the TF's internal states are not.
A steady-state Kalman filter (gain from the filter DARE, computed once) reconstructs them:

    x_pred = A x + B u_prev                      (u in model units)
    x      = x_pred + L ([p_meas, v_meas] - Cm x_pred)

Process noise enters through the input (an input-disturbance model of std ``sigma_u`` [model
units]) plus a small diagonal term; measurement noise has std ``sigma_p`` [m] and ``sigma_v`` [m/s]
(the paper's scenarios use white noise of 10-20 % of the operating point).

Disturbance state (``disturbance=True``, what ``mpc.offset_free`` turns on; Pannocchia & Rawlings
2003, Maeder, Borrelli & Morari 2009): the state is augmented by a constant input disturbance d
[model units], the input-equivalent of whatever the model lacks (a steady wind, a thrust or trim
error, the part of the cross-coupling drop the fuzzy feed-forward leaves):

    [x; d]+ = [[A, B], [0, 1]] [x; d] + [B; 0] u,      y = [Cm, 0] [x; d]

d is driven by a random walk of std ``sigma_d`` per period. The augmented pair is detectable iff
(A, Cm) is and ``rank [[A - I, B], [Cm, 0]] = n + 1`` (Pannocchia & Rawlings, Lemma 1); the
constructor checks both. Every array of the filter (``x``, ``A``, ``b``, ``L``, ``Cm``, ``update_matrix``)
is then the augmented one, x[-1] being d, so the batched update and the delay compensation run
unchanged on it. The MPC (``offset_free``) reads d as the last state and tracks the steady-state
target it implies (:func:`flightctl.control.mpc.steady_state_target`). Because the measured velocity of
a vehicle at rest is zero whatever holds it there, the observer's fixed point has zero innovation, so
one disturbance per loop (fewer than the two measurements) is enough for a zero position offset.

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

import math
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
    sigma_d: float = 0.05  # [model units per period^0.5] random walk of the disturbance state
    delay_compensation: bool = False  # predict over the link's reported delays (none: no effect)
    max_delay: float = 0.5  # [s] longest delay compensated (longer ones are clipped to it)


def read_estimator_config(root: Section) -> EstimatorConfig:
    sec = root.sub("estimator", required=False).check_keys(
        "sigma_p", "sigma_v", "sigma_u", "sigma_x", "delay_compensation", "max_delay", "sigma_d")
    return EstimatorConfig(
        sigma_p=sec.number("sigma_p", 0.05, lo=0.0, hi=100.0, lo_open=True),
        sigma_v=sec.number("sigma_v", 0.05, lo=0.0, hi=100.0, lo_open=True),
        sigma_u=sec.number("sigma_u", 1.0, lo=0.0, hi=1e4, lo_open=True),
        sigma_x=sec.number("sigma_x", 1e-4, lo=0.0, hi=1.0, lo_open=True),
        sigma_d=sec.number("sigma_d", 0.05, lo=0.0, hi=100.0, lo_open=True),
        delay_compensation=sec.boolean("delay_compensation", False),
        max_delay=sec.number("max_delay", 0.5, lo=0.0, hi=5.0),
    )


def disturbance_model(model: LoopModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The loop's model augmented by a constant input disturbance: (A_a, b_a, Cm_a) over [x; d]."""
    n = model.n
    A = np.zeros((n + 1, n + 1))
    A[:n, :n] = model.A
    A[:n, n] = model.B[:, 0]
    A[n, n] = 1.0
    b = np.zeros(n + 1)
    b[:n] = model.B[:, 0]
    Cm = np.hstack([np.vstack([model.C, model.Cv]), np.zeros((2, 1))])
    return A, b, Cm


def check_disturbance_detectable(model: LoopModel) -> None:
    """Raise ValueError unless the input-disturbance model of ``model`` is detectable: (A, Cm)
    detectable and rank [[A - I, B], [Cm, 0]] = n + 1 (Pannocchia & Rawlings 2003, Lemma 1)."""
    n = model.n
    Cm = np.vstack([model.C, model.Cv])
    for lam in np.linalg.eigvals(model.A):  # Hautus test on the modes outside the open unit disc
        if abs(lam) >= 1.0 - 1e-9:
            M = np.vstack([lam * np.eye(n) - model.A, Cm])
            if np.linalg.matrix_rank(M) < n:
                raise ValueError(f"{model.loop}: (A, Cm) not detectable (mode {lam})")
    M = np.block([[model.A - np.eye(n), model.B], [Cm, np.zeros((2, 1))]])
    if np.linalg.matrix_rank(M) < n + 1:
        raise ValueError(f"{model.loop}: the input disturbance is not detectable (rank < n + 1)")


class LoopEstimator:
    """Steady-state Kalman observer for one loop (with ``disturbance``: over [x; d], see the module
    docstring)."""

    def __init__(self, model: LoopModel, cfg: EstimatorConfig, disturbance: bool = False) -> None:
        self.model = model
        self.cfg = cfg
        self.disturbance = disturbance
        n = model.n
        if disturbance:
            check_disturbance_detectable(model)
            A, b, self.Cm = disturbance_model(model)
            Bq = np.zeros((n + 1, 1))
            Bq[:n] = model.B
            Qn = cfg.sigma_u**2 * (Bq @ Bq.T) + cfg.sigma_x**2 * np.eye(n + 1)
            Qn[n, n] = cfg.sigma_d**2
            self._Cp = np.append(model.C[0], 0.0)
            self._Cv = np.append(model.Cv[0], 0.0)
            n += 1
        else:
            A, b = model.A, model.B[:, 0].copy()
            self.Cm = np.vstack([model.C, model.Cv])  # (2, n): position, velocity
            Qn = cfg.sigma_u**2 * (model.B @ model.B.T) + cfg.sigma_x**2 * np.eye(n)
            self._Cp, self._Cv = model.C[0], model.Cv[0]
        Rn = np.diag([cfg.sigma_p**2, cfg.sigma_v**2])
        # filter DARE (dual of the control DARE): prior covariance Pp
        Pp = scipy.linalg.solve_discrete_are(A.T, self.Cm.T, Qn, Rn)
        S = self.Cm @ Pp @ self.Cm.T + Rn
        self.L = Pp @ self.Cm.T @ np.linalg.inv(S)  # (n, 2)
        self.A = A
        self.b = b
        self.nx = n
        """Length of the state ``x`` (the model's n, plus one with the disturbance state)."""
        # update() in one matvec: x+ = (I - L Cm)(A x + b u) + L [p; v] = F [x; u; p; v]
        ILC = np.eye(n) - self.L @ self.Cm
        self._F = np.hstack([ILC @ self.A, (ILC @ self.b)[:, None], self.L])
        self._z = np.zeros(n + 3)
        self._n = n
        self._position_is_x0 = bool(np.array_equal(self._Cp, np.eye(n)[0]))  # true for every paper model
        self.x = np.zeros(n)
        self._initialized = False

    def reset(self, position: float = 0.0, velocity: float = 0.0) -> None:
        """Start at rest at ``position``; the velocity part is set consistently when possible."""
        x = self.model.steady_state(position)
        self.x = np.append(x, 0.0) if self.disturbance else x  # d = 0: nothing known yet
        if velocity != 0.0:
            cv = self._Cv
            self.x += cv * (velocity / float(cv @ cv))
        self._initialized = True

    @property
    def initialized(self) -> bool:
        return self._initialized

    @property
    def update_matrix(self) -> np.ndarray:
        """F of ``x+ = F [x; u_prev; p_meas; v_meas]`` (one predict-and-correct), shape (nx, nx + 3)."""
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
        return float(self._Cp @ self.x)

    @property
    def velocity(self) -> float:
        return float(self._Cv @ self.x)

    @property
    def disturbance_estimate(self) -> float:
        """d [model units], the estimated input disturbance (0 without the disturbance state)."""
        return float(self.x[-1]) if self.disturbance else 0.0


# ------------------------------------------------------------------------------------ position fusion
@dataclass(frozen=True, slots=True)
class FusionConfig:
    """External position fusion (``fly --position``), see :class:`PositionFusion`.

    gate: Mahalanobis gate on the 3-axis innovation (squared; 16.27 = chi-square 3 dof, 99.9 %);
    gate_streak: after this many gated fixes in a row the filter trusts the source again (its position
    variance is widened to the innovation, so the next fix passes and is slewed in); dropout [s]: no fix
    for this long is a dropout (dead reckoning on the navdata velocity, an event); max_rate [m/s]: the
    largest position correction per second a fix may apply (a return after a dropout is slewed in at
    this rate, so the commanded attitude has no step); history [s]: how old a fix may be and still
    correct the state at its own time (older ones correct the oldest state kept); drift [m/s]: how fast
    dead reckoning may drift without fixes (the navdata velocity's bias): the gate widens by ``drift``
    times the time since the last fix, so the first fix after a dropout is not taken for an outlier.
    """

    gate: float = 16.27
    gate_streak: int = 10
    dropout: float = 0.2
    max_rate: float = 0.5
    history: float = 0.25
    drift: float = 0.1


class PositionFusion:
    """Position measurements on top of the navdata-velocity filter, delay-aware, per loop.

    With a position source the three loops run a Kalman filter with its covariance (the same model and
    process noise as :class:`LoopEstimator`): each period predicts with the input applied and corrects
    with the navdata velocity only (the link's dead-reckoned position is not used: the source owns the
    position); each fix corrects the position at its own time: the filter keeps the last ``history`` s
    of states, covariances, inputs and velocities, updates the state of the period the fix was measured
    in and re-propagates to now. A fix is gated (Mahalanobis, all three axes), and its correction of
    the position is bounded to ``max_rate * T`` per fix (the covariance then stays as predicted, so the
    next fixes keep correcting). The loops' :attr:`LoopEstimator.x` are set to the result each period.
    Positions are in the autopilot's frames (the pitch/roll loops in the body-yaw frame): the caller
    rotates the fix. Events (dropout, recovery, gate reset) are collected in :attr:`events`.
    """

    def __init__(self, estimators: Sequence[LoopEstimator], T: float, cfg: FusionConfig,
                 est_cfg: EstimatorConfig) -> None:
        self.est = list(estimators)
        self.T = T
        self.cfg = cfg
        # the observer's own matrices (A, b, Cm and, when it keeps one, its process noise Qn), so an
        # observer with more states than the model (a disturbance state) is fused the same way
        self.Q = [np.asarray(getattr(e, "Qn", None)) if getattr(e, "Qn", None) is not None
                  else est_cfg.sigma_u**2 * np.outer(e.b, e.b) + est_cfg.sigma_x**2 * np.eye(e.A.shape[0])
                  for e in self.est]
        self.rv = est_cfg.sigma_v**2
        self.C = [e.Cm[0].copy() for e in self.est]
        self.Cv = [e.Cm[1].copy() for e in self.est]
        self.P = [np.eye(e.A.shape[0]) for e in self.est]
        self._hist_len = max(1, int(round(cfg.history / T)) + 1)
        # entry: (period index, states, covariances, inputs that predicted into it, velocities or None)
        self._hist: list[tuple[int, list[np.ndarray], list[np.ndarray], tuple[float, ...],
                               tuple[float, ...] | None]] = []
        self._n = 0
        self._last_fix_n: int | None = None
        self._last_full_n: int | None = None
        self._first = True
        self.in_dropout = False
        self.accepted = 0
        self.gated = 0
        self.slewed = 0
        self.dropouts = 0
        self.gate_resets = 0
        self.late = 0
        self._gate_run = 0
        self.events: list[tuple[str, str]] = []

    def reset(self) -> None:
        """Restart from the estimators' states (the autopilot was reset); the first fix sets the position."""
        self.P = [np.eye(e.A.shape[0]) for e in self.est]
        self._hist = []
        self._first = True
        self._last_fix_n = self._last_full_n = None
        self.in_dropout = False
        self._gate_run = 0

    def rotate_history(self, c: float, s: float, i: int = 0, j: int = 1) -> None:
        """Turn the position of loops ``i``, ``j`` in every kept state by (c, s) (a yaw change)."""
        for _, xs, _, _, _ in self._hist:
            px, py = xs[i][0], xs[j][0]
            xs[i][0] = c * px + s * py
            xs[j][0] = -s * px + c * py

    def _predict(self, k: int, x: np.ndarray, P: np.ndarray, u: float) -> tuple[np.ndarray, np.ndarray]:
        e = self.est[k]
        return e.A @ x + e.b * u, e.A @ P @ e.A.T + self.Q[k]

    def _vel_update(self, k: int, x: np.ndarray, P: np.ndarray, v: float) -> tuple[np.ndarray, np.ndarray]:
        cv = self.Cv[k]
        pc = P @ cv
        gain = pc / (float(cv @ pc) + self.rv)
        return x + gain * (v - float(cv @ x)), P - np.outer(gain, pc)

    def step(self, inputs: Sequence[float], velocities: Sequence[float] | None,
             fixes: Sequence[tuple[Sequence[float], Sequence[float], float]]) -> None:
        """One period: predict each loop with ``inputs`` (model units), correct with the navdata
        ``velocities`` (None: no packet this period), then apply ``fixes`` = (position, sigma, age [s])
        in the loops' frames, oldest first."""
        self._n += 1
        xs, Ps = [], []
        for k, e in enumerate(self.est):
            x, P = self._predict(k, e.x, self.P[k], float(inputs[k]))
            if velocities is not None:
                x, P = self._vel_update(k, x, P, float(velocities[k]))
            xs.append(x)
            Ps.append(P)
        self._hist.append((self._n, xs, Ps, tuple(float(u) for u in inputs),
                           None if velocities is None else tuple(float(v) for v in velocities)))
        if len(self._hist) > self._hist_len:
            del self._hist[0]
        for pos, sig, age in fixes:
            self._fix(pos, sig, age)
        _, xs, Ps, _, _ = self._hist[-1]
        for k, e in enumerate(self.est):
            e.x = xs[k].copy()
            self.P[k] = Ps[k]
        self._watch_dropout()

    def _watch_dropout(self) -> None:
        if self._last_fix_n is None:
            return
        silent = (self._n - self._last_fix_n) * self.T
        if not self.in_dropout and silent > self.cfg.dropout:
            self.in_dropout = True
            self.dropouts += 1
            self.events.append(("position_dropout", f"no position fix for {silent:.2f} s: dead reckoning"))

    def _fix(self, pos: Sequence[float], sig: Sequence[float], age: float) -> None:
        hist = self._hist
        back = int(round(max(0.0, age) / self.T))
        if back >= len(hist):
            back = len(hist) - 1
            self.late += 1
        j = len(hist) - 1 - back
        _, xs, Ps, _, _ = hist[j]
        ys, Ss = [], []
        for k in range(3):
            c = self.C[k]
            ys.append(float(pos[k]) - float(c @ xs[k]))
            Ss.append(float(c @ Ps[k] @ c) + float(sig[k]) ** 2)
        # time since the last fix applied in full (a slewed return keeps widening until it is in)
        silent = 0.0 if self._last_full_n is None else (self._n - back - self._last_full_n) * self.T
        widen = (self.cfg.drift * max(0.0, silent)) ** 2
        d2 = sum(y * y / (s + widen) for y, s in zip(ys, Ss, strict=True))
        if self._first:  # the first fix sets the position (the estimate started from the link's)
            self._first = False
            for k in range(3):
                xs[k] = xs[k] + self.C[k] * (ys[k] / float(self.C[k] @ self.C[k]))
                Ps[k] = Ps[k].copy()
            full = True
        elif d2 > self.cfg.gate:
            self._gate_run += 1
            if self._gate_run < self.cfg.gate_streak:
                self.gated += 1
                return
            self.gate_resets += 1
            self.events.append(("position_gate_reset", f"{self._gate_run} fixes gated in a row: trusting "
                                                       f"the source again (innovation {math.sqrt(d2):.1f} sigma)"))
            for k in range(3):  # widen the position variance to the innovation: this fix passes
                c = self.C[k]
                Ps[k] = Ps[k] + np.outer(c, c) * (ys[k] ** 2 / float(c @ c) ** 2)
                Ss[k] = float(c @ Ps[k] @ c) + float(sig[k]) ** 2
            full = self._apply(xs, Ps, ys, Ss)
        else:
            full = self._apply(xs, Ps, ys, Ss)
        if full:
            self._last_full_n = self._n - back
        self._gate_run = 0
        self.accepted += 1
        if self.in_dropout:
            self.in_dropout = False
            gap = (self._n - (self._last_fix_n or self._n)) * self.T
            self.events.append(("position_recovered", f"position fixes back after {gap:.2f} s"))
        self._last_fix_n = self._n
        for i in range(j + 1, len(hist)):  # re-propagate to now with the inputs and velocities kept
            n_i, xs_i, Ps_i, u_i, v_i = hist[i]
            for k in range(3):
                x, P = self._predict(k, xs[k], Ps[k], u_i[k])
                if v_i is not None:
                    x, P = self._vel_update(k, x, P, v_i[k])
                xs_i[k], Ps_i[k] = x, P
            xs, Ps = xs_i, Ps_i

    def _apply(self, xs: list[np.ndarray], Ps: list[np.ndarray], ys: list[float], Ss: list[float]) -> bool:
        """The Kalman correction of each loop, its position part bounded; True when none was bounded."""
        step = self.cfg.max_rate * self.T
        full = True
        for k in range(3):
            c = self.C[k]
            pc = Ps[k] @ c
            gain = pc / Ss[k]
            dx = gain * ys[k]
            dp = float(c @ dx)
            if abs(dp) > step:  # bounded correction: slewed in, the covariance kept as predicted
                xs[k] = xs[k] + dx * (step / abs(dp))
                full = False
            else:
                xs[k] = xs[k] + dx
                Ps[k] = Ps[k] - np.outer(gain, pc)
        if not full:
            self.slewed += 1
        return full

    def health(self) -> dict[str, int | bool]:
        return {"fused": self.accepted, "gated": self.gated, "slewed": self.slewed, "dropouts": self.dropouts,
                "gate_resets": self.gate_resets, "older_than_history": self.late, "dead_reckoning": self.in_dropout}
