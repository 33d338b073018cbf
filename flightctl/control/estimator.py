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
filter or by the plain one.

Position fusion (:class:`PositionFusion`, ``fly --position``): a Kalman filter with its covariance on the
same models and the same process noise (:attr:`LoopEstimator.Qn`, the disturbance's random walk included),
corrected by the navdata velocity every period and by each external position fix at the time it was
measured. Its history is kept in the loop's time (the fly loop's clock), so it predicts over a stalled
loop's long period and puts the fixes behind the stall where they belong; fixes that arrive out of order
are applied in time order. The source's yaw corrects the heading the pitch and roll loops are closed in.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from flightctl.config import Section
from flightctl.control.slots import SetupCache, known_key, value_key
from flightctl.model.tf import LoopModel
from protocols.units import wrap_pi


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


class _FilterDesign:
    """What a :class:`LoopEstimator` derives from its model, noise configuration and disturbance flag alone:
    the filter's matrices and its steady-state gain (the filter DARE), read-only and shared by every
    estimator of the same values (:func:`filter_design`)."""

    __slots__ = ("A", "b", "Cm", "Qn", "Rn", "L", "F", "Cp", "Cv", "nx", "position_is_x0")

    def __init__(self, model: LoopModel, cfg: EstimatorConfig, disturbance: bool) -> None:
        n = model.n
        if disturbance:
            check_disturbance_detectable(model)
            A, b, Cm = disturbance_model(model)
            Bq = np.zeros((n + 1, 1))
            Bq[:n] = model.B
            Qn = cfg.sigma_u**2 * (Bq @ Bq.T) + cfg.sigma_x**2 * np.eye(n + 1)
            Qn[n, n] = cfg.sigma_d**2
            Cp = np.append(model.C[0], 0.0)
            Cv = np.append(model.Cv[0], 0.0)
            n += 1
        else:
            A, b = model.A, model.B[:, 0].copy()
            Cm = np.vstack([model.C, model.Cv])  # (2, n): position, velocity
            Qn = cfg.sigma_u**2 * (model.B @ model.B.T) + cfg.sigma_x**2 * np.eye(n)
            Cp, Cv = model.C[0], model.Cv[0]
        Rn = np.diag([cfg.sigma_p**2, cfg.sigma_v**2])
        # filter DARE (dual of the control DARE): prior covariance Pp
        Pp = scipy.linalg.solve_discrete_are(A.T, Cm.T, Qn, Rn)
        S = Cm @ Pp @ Cm.T + Rn
        L = Pp @ Cm.T @ np.linalg.inv(S)  # (n, 2)
        # update() in one matvec: x+ = (I - L Cm)(A x + b u) + L [p; v] = F [x; u; p; v]
        ILC = np.eye(n) - L @ Cm
        self.F = np.hstack([ILC @ A, (ILC @ b)[:, None], L])
        self.A, self.b, self.Cm, self.Qn, self.Rn, self.L, self.Cp, self.Cv = A, b, Cm, Qn, Rn, L, Cp, Cv
        self.nx = n
        self.position_is_x0 = bool(np.array_equal(Cp, np.eye(n)[0]))  # true for every paper model
        own = ("A", "b", "Cm", "Qn", "Rn", "L", "F", "Cp", "Cv") if disturbance else ("b", "Cm", "Qn", "Rn", "L", "F")
        for name in own:  # without the disturbance, A, Cp and Cv are the model's own arrays (views): left as they are
            getattr(self, name).flags.writeable = False


_DESIGNS: SetupCache[_FilterDesign] = SetupCache(32)


def filter_design(model: LoopModel, cfg: EstimatorConfig, disturbance: bool) -> _FilterDesign:
    """The filter of a :class:`LoopEstimator` of ``model``, ``cfg`` and ``disturbance``, from the cache when an
    estimator of the same model, noise standard deviations and flag was built before in this process (built
    and cached otherwise). The delay settings of ``cfg`` do not enter the filter, so they are no part of the key."""
    try:
        key = (known_key(model), value_key((cfg.sigma_p, cfg.sigma_v, cfg.sigma_u, cfg.sigma_x,
                                            cfg.sigma_d if disturbance else None)), disturbance)
    except TypeError:  # a value without a key (not a plain model): built for this one
        return _FilterDesign(model, cfg, disturbance)
    return _DESIGNS.get(key, lambda: _FilterDesign(model, cfg, disturbance))


class LoopEstimator:
    """Steady-state Kalman observer for one loop (with ``disturbance``: over [x; d], see the module
    docstring). Its matrices come from :func:`filter_design` (shared, read-only); the state is its own."""

    def __init__(self, model: LoopModel, cfg: EstimatorConfig, disturbance: bool = False) -> None:
        self.model = model
        self.cfg = cfg
        self.disturbance = disturbance
        d = filter_design(model, cfg, disturbance)
        self.Cm: np.ndarray = d.Cm
        """The measurement matrix of (position, velocity) over ``x``, shape (2, nx)."""
        self._Cp, self._Cv = d.Cp, d.Cv
        self.Qn: np.ndarray = d.Qn
        """The process noise covariance per period the filter is designed with, over ``x`` (with the
        disturbance state: ``sigma_d**2`` on its diagonal entry): the model noise of every filter on
        this loop (the observer's gain, the position fusion's covariance)."""
        self.Rn: np.ndarray = d.Rn
        """The measurement noise covariance of (position, velocity)."""
        self.L: np.ndarray = d.L
        """The steady-state Kalman gain, shape (nx, 2)."""
        self.A: np.ndarray = d.A
        self.b: np.ndarray = d.b
        n = d.nx
        self.nx = n
        """Length of the state ``x`` (the model's n, plus one with the disturbance state)."""
        self._F = d.F
        self._z = np.zeros(n + 3)
        self._n = n
        self._position_is_x0 = d.position_is_x0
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

    def reset_moving(self, position: float, velocity: float) -> float:
        """Start in a steady motion at ``position`` [m] and ``velocity`` [m/s]: the TF's states where the
        constant input that holds that velocity keeps them (a vehicle handed over in a steady climb, say),
        the disturbance 0. Returns that input [model units] (the input to predict with next)."""
        m = self.model
        Aw, Bw, Cw = m.A[1:, 1:], m.B[1:, 0], m.Cv[0, 1:]
        w1 = np.linalg.solve(np.eye(m.n - 1) - Aw, Bw)  # the TF's steady state per unit input
        gain = float(Cw @ w1)  # the DC gain [m/s per model unit]
        u0 = velocity / gain if gain != 0.0 else 0.0
        x = self.model.steady_state(position)
        x[1:] = w1 * u0
        self.x = np.append(x, 0.0) if self.disturbance else x
        self._initialized = True
        return u0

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
        self.x = self._F.dot(z)  # ndarray.dot: the same BLAS gemv as @, less call overhead
        return self.x

    def predict(self, u_prev_model: float) -> np.ndarray:
        """Prediction only, for a period without a fresh measurement (navdata slower than the loop)."""
        if self._initialized:
            self.x = self.A.dot(self.x) + self.b * u_prev_model
        return self.x

    def forward(self, x: np.ndarray, inputs: Sequence[float]) -> np.ndarray:
        """``x`` propagated one period per input of ``inputs`` (oldest first, model units), no
        measurement: the open-loop prediction over a known delay. Returns a new array."""
        A, b = self.A, self.b
        for u in inputs:
            x = A.dot(x) + b * u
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
    largest position correction per second of the source's own fix interval (a fix may move the position
    by at most ``max_rate`` times the time since the fix before it, at most :data:`SLEW_INTERVAL_MAX`; the
    first fix after a dropout, and a forced one, by one period's worth: a 30 Hz camera, a 100 Hz and a 500 Hz
    mocap slew a return in at the same speed, and the commanded attitude has no step); history [s]: how old
    a fix may be and still
    correct the state at its own time (older ones correct the oldest state kept); drift [m/s]: how fast
    dead reckoning may drift without fixes (the navdata velocity's bias): the gate widens by ``drift``
    times the time since the last fix, so the first fix after a dropout is not taken for an outlier.
    heading_tau [s]: the time constant over which the source's yaw corrects the navdata heading;
    heading_max_rate [rad/s]: the fastest that correction may turn the heading the loops are closed in.
    bias_sigma [m/s]: the prior std of the navdata velocity's bias (optical flow over a floor; a state of
    each loop, estimated from the fixes and taken out of the velocity, so dead reckoning drifts less);
    bias_walk [m/s per sqrt(s)]: how fast that bias may wander (its random walk); 0 and 0: no bias state.
    """

    gate: float = 16.27
    gate_streak: int = 10
    dropout: float = 0.2
    max_rate: float = 0.5
    history: float = 0.25
    drift: float = 0.1
    heading_tau: float = 0.5
    heading_max_rate: float = 0.5
    bias_sigma: float = 0.1
    bias_walk: float = 0.01


@dataclass(slots=True)
class _Fix:
    """One position fix in the history: measured at ``t`` [s, the fusion's time], ``pos`` [m] in the loops'
    frames (turned with the history when the heading changes), ``sig`` its per-axis std [m]; ``forced``:
    the fix that ended a streak of gated ones (applied with the position variance widened to its
    innovation, whenever it is applied); ``new``: not yet applied once (counted then)."""

    t: float
    pos: list[float]
    sig: tuple[float, float, float]
    forced: bool = False
    new: bool = True


@dataclass(slots=True)
class _Entry:
    """One period of the history: at time ``t`` [s], ``periods`` model periods predicted into it from the
    entry before with the inputs ``u`` (model units; a stalled loop's entry holds many), corrected with the
    navdata velocities ``v`` (None: no packet), then with ``fixes`` in time order. ``xs``, ``Ps``: the
    loops' states and covariances after all that; ``last_full``: the measuring time of the last fix applied
    in full up to here; ``last_fix``: the measuring time of the last fix applied at all up to here (the
    fix interval that bounds the next one's correction); ``seen``: a fix was applied up to here since the
    reset (the first one sets the position); ``nav_yaw``: the navdata heading of the period [rad]."""

    t: float
    periods: int
    u: tuple[float, ...]
    v: tuple[float, ...] | None
    nav_yaw: float
    fixes: list[_Fix]
    xs: list[np.ndarray]
    Ps: list[np.ndarray]
    last_full: float | None = None
    last_fix: float | None = None
    seen: bool = False


SLEW_INTERVAL_MAX = 0.07
"""[s] the longest fix interval a fix's correction bound counts (a 15 Hz camera's): at ``max_rate`` 0.5 m/s
one fix moves the position at most 3.5 cm."""


def _block(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The block-diagonal matrix [[a, 0], [0, b]]."""
    out = np.zeros((a.shape[0] + b.shape[0], a.shape[1] + b.shape[1]))
    out[:a.shape[0], :a.shape[1]] = a
    out[a.shape[0]:, a.shape[1]:] = b
    return out


class PositionFusion:
    """Position measurements on top of the navdata-velocity filter, delay-aware, per loop.

    With a position source the three loops run a Kalman filter with its covariance (the observers' own
    model and process noise, :attr:`LoopEstimator.Qn`, the disturbance state included): each period
    predicts with the input applied and corrects with the navdata velocity only (the link's dead-reckoned
    position is not used: the source owns the position). Each fix corrects the position at its own time,
    out-of-sequence measurements handled as robot_localization does with its history of states and
    measurements (PX4's EKF2 gets the same order by fusing on a delayed time horizon): the filter keeps the
    last ``history`` seconds of periods, each time-stamped with the loop's time (:attr:`clock`), with its
    inputs, velocities and fixes; a fix is put into the period it was measured in (a stalled loop's long
    period is split at the fix's time), and the history from there on is computed again, every fix in it
    applied anew in time order. So a fix that arrives after a newer one is applied before it, and a loop
    that stalls keeps every fix at its own time (the prediction across a stall covers the time the
    vehicle flew). A fix older than the history corrects the oldest period kept (``older_than_history``);
    one measured before the estimate started (before the reset's state) is left out. A fix is gated
    (Mahalanobis, all three axes; again each time it is applied anew), and its correction of the position
    is bounded to ``max_rate`` times the time since the fix before it (one period for the first fix after
    a dropout; the covariance then stays as predicted, so the next fixes keep
    correcting). The loops' :attr:`LoopEstimator.x` are set to the result each period. Positions are in
    the autopilot's frames (the pitch/roll loops in the body-yaw frame): the caller rotates the fix.
    Events (dropout, recovery, gate reset) are collected in :attr:`events`; the counters count each fix
    once, by what became of it the first time it was applied.

    Heading: the source's yaw (:meth:`update_heading`) is compared with the navdata heading of the period
    it was measured in; their difference, filtered over ``heading_tau`` and turned at most at
    ``heading_max_rate``, is :attr:`heading_offset`, which the autopilot adds to the navdata heading.
    """

    def __init__(self, estimators: Sequence[LoopEstimator], T: float, cfg: FusionConfig) -> None:
        self.est = list(estimators)
        self.T = T
        self.cfg = cfg
        # each loop's state with the navdata velocity's bias appended: v_meas = Cv x + bias
        self._bias = cfg.bias_sigma > 0.0 or cfg.bias_walk > 0.0
        extra = 1 if self._bias else 0
        self.n = [e.A.shape[0] for e in self.est]
        """The loops' own state sizes (the fusion's states hold ``extra`` more: the bias last)."""
        self.A = [_block(e.A, np.eye(extra)) for e in self.est]
        self.b = [np.concatenate([e.b, np.zeros(extra)]) for e in self.est]
        self.Q = [_block(e.Qn, np.eye(extra) * cfg.bias_walk ** 2 * T) for e in self.est]
        """The process noise per period of each loop: its observer's own (:attr:`LoopEstimator.Qn`), and the
        bias's random walk."""
        self.rv = [float(e.Rn[1, 1]) for e in self.est]
        self.C = [np.concatenate([e.Cm[0], np.zeros(extra)]) for e in self.est]
        self.Cv = [np.concatenate([e.Cm[1], np.ones(extra)]) for e in self.est]
        self._P0 = [_block(np.eye(n), np.eye(extra) * cfg.bias_sigma ** 2) for n in self.n]
        self.P = [P.copy() for P in self._P0]
        self.clock: Callable[[], float] | None = None
        """The loop's time [s] the history is stamped with (``fly``: its clock); None: periods are counted
        (the n-th period is at n T), as in a lockstep simulation."""
        self._hist: list[_Entry] = []
        self._base: _Entry | None = None  # the state before the oldest entry (the last one dropped)
        self._n = 0
        self._t_model: float | None = None
        self._t_start = -math.inf  # the time of the state the estimate started from (the reset's)
        self._last_fix_at: float | None = None  # the loop's time the last fix was first applied
        self.in_dropout = False
        self.accepted = 0
        self.gated = 0
        self.slewed = 0
        self.dropouts = 0
        self.gate_resets = 0
        self.late = 0
        self._gate_run = 0
        self.heading_offset = 0.0
        """[rad] the source's heading minus the navdata heading (0 until the source sends a yaw)."""
        self.heading_fixes = 0
        self._heading_at: float | None = None
        self.events: list[tuple[str, str]] = []

    @property
    def velocity_bias(self) -> tuple[float, ...]:
        """[m/s] the navdata velocity's bias the fusion estimates, per loop (the loops' frames; zeros
        without the bias state)."""
        entry = self._hist[-1] if self._hist else self._base
        if not self._bias or entry is None or not entry.xs:
            return tuple(0.0 for _ in self.est)
        return tuple(float(x[-1]) for x in entry.xs)

    def reset(self) -> None:
        """Restart from the estimators' states (the autopilot was reset); the first fix sets the position."""
        self.P = [P.copy() for P in self._P0]
        self._hist = []
        self._base = None
        self._t_model = None
        self._t_start = -math.inf
        self._last_fix_at = None
        self.in_dropout = False
        self._gate_run = 0
        self.heading_offset = 0.0
        self._heading_at = None

    # -- time ---------------------------------------------------------------------------------------
    def now(self) -> float:
        """The fusion's time [s] of the coming period: the loop's clock, or (n + 1) T counting periods."""
        return float(self.clock()) if self.clock is not None else (self._n + 1) * self.T

    def rotate_history(self, c: float, s: float, d_gain: tuple[float, float] | None = None, i: int = 0,
                       j: int = 1) -> None:
        """Turn the position of loops ``i``, ``j`` by (c, s) (a yaw change) in every kept state and fix;
        with ``d_gain`` (the loops' DC gains) their disturbance states too, as the velocities they hold."""
        entries = self._hist if self._base is None else [self._base, *self._hist]
        for e in entries:
            xs = e.xs
            px, py = xs[i][0], xs[j][0]
            xs[i][0] = c * px + s * py
            xs[j][0] = -s * px + c * py
            if d_gain is not None:
                kx, ky = d_gain
                di, dj = self.n[i] - 1, self.n[j] - 1  # the disturbance: the loop's own last state
                vx, vy = kx * xs[i][di], ky * xs[j][dj]
                xs[i][di] = (c * vx + s * vy) / kx
                xs[j][dj] = (-s * vx + c * vy) / ky
            for f in e.fixes:
                fx, fy = f.pos[i], f.pos[j]
                f.pos[i] = c * fx + s * fy
                f.pos[j] = -s * fx + c * fy

    # -- one period ---------------------------------------------------------------------------------
    def step(self, inputs: Sequence[float], velocities: Sequence[float] | None,
             fixes: Sequence[tuple[Sequence[float], Sequence[float], float]], nav_yaw: float = 0.0) -> None:
        """One period: predict each loop with ``inputs`` (model units) over the time since the last period,
        correct with the navdata ``velocities`` (None: no packet this period), then put ``fixes`` =
        (position, sigma, measured at [s, this fusion's time: :meth:`now` minus the fix's age]) in the
        loops' frames into the history at their own times and compute it again from the oldest of them.
        ``nav_yaw``: the navdata heading this period [rad] (for the source's yaw)."""
        t = self.now()
        self._n += 1
        if self._base is None:
            extra = np.zeros(1 if self._bias else 0)
            self._base = _Entry(t - self.T, 0, (), None, nav_yaw, [],
                                [np.concatenate([e.x, extra]) for e in self.est], [P.copy() for P in self.P])
            self._t_start = t - self.T
        if self._t_model is None:
            periods, self._t_model = 1, t
        else:
            periods = max(0, round((t - self._t_model) / self.T))
            self._t_model += periods * self.T
        entry = _Entry(t, periods, tuple(float(u) for u in inputs),
                       None if velocities is None else tuple(float(v) for v in velocities), nav_yaw, [], [], [])
        self._hist.append(entry)
        self._drop_older_than(t - self.cfg.history)
        dirty = len(self._hist) - 1
        for pos, sig, t_fix in sorted(fixes, key=lambda f: f[2]):
            if t_fix < self._t_start - 0.5 * self.T:
                continue  # measured before the estimate started (before the reset's state): nothing to correct
            k = self._place(float(t_fix))
            self._hist[k].fixes.append(_Fix(float(t_fix), [float(p) for p in pos], (float(sig[0]), float(sig[1]),
                                                                                       float(sig[2]))))
            self._hist[k].fixes.sort(key=lambda f: f.t)
            dirty = min(dirty, k)
        for k in range(dirty, len(self._hist)):
            self._compute(k, t)
        last = self._hist[-1]
        for k, e in enumerate(self.est):
            e.x = last.xs[k][:self.n[k]].copy()
            self.P[k] = last.Ps[k]
        self._watch_dropout(t)

    def _drop_older_than(self, t_min: float) -> None:
        """Fold the entries older than ``t_min`` into the base (the newest entry always stays)."""
        hist = self._hist
        while len(hist) > 1 and hist[0].t < t_min:
            self._base = hist.pop(0)
            self._base.fixes = []

    def _place(self, t_fix: float) -> int:
        """The index of the entry a fix measured at ``t_fix`` belongs to: the period nearest its time; inside
        a period that holds several model periods (a stalled loop) a new entry is split off at the model
        period nearest the fix. A fix older than the history goes to the oldest entry (counted ``late``)."""
        hist, T = self._hist, self.T
        assert self._base is not None
        prev_t = self._base.t
        for k, e in enumerate(hist):
            if t_fix <= e.t + 0.5 * T or k == len(hist) - 1:
                if k == 0 and t_fix < prev_t - 0.5 * T:
                    self.late += 1
                    return 0
                m = min(e.periods, max(0, round((t_fix - prev_t) / T)))
                if m == 0 and k > 0:
                    return k - 1
                if m == 0 or m >= e.periods:
                    return k
                # a long period: split it at the fix (no navdata in between; the same input held)
                split = _Entry(prev_t + m * T, m, e.u, None, e.nav_yaw, [], [], [])
                e.periods -= m
                hist.insert(k, split)
                return k
            prev_t = e.t
        return len(hist) - 1  # not reached

    def _compute(self, k: int, now: float) -> None:
        """Entry ``k`` from the one before it: the prediction, the velocity, its fixes in time order."""
        prev = self._hist[k - 1] if k > 0 else self._base
        assert prev is not None
        e = self._hist[k]
        xs, Ps = [], []
        for i in range(len(self.est)):
            x, P = prev.xs[i], prev.Ps[i]
            for _ in range(e.periods):
                x, P = self._predict(i, x, P, e.u[i])
            if e.v is not None:
                x, P = self._vel_update(i, x, P, e.v[i])
            xs.append(x)
            Ps.append(P)
        last_full, last_fix, seen = prev.last_full, prev.last_fix, prev.seen
        for f in e.fixes:
            full, applied, seen = self._apply_fix(xs, Ps, f, last_full, last_fix, seen, now)
            if applied:
                last_fix = f.t
                if full:
                    last_full = f.t
        e.xs, e.Ps, e.last_full, e.last_fix, e.seen = xs, Ps, last_full, last_fix, seen

    def _predict(self, k: int, x: np.ndarray, P: np.ndarray, u: float) -> tuple[np.ndarray, np.ndarray]:
        A = self.A[k]
        return A @ x + self.b[k] * u, A @ P @ A.T + self.Q[k]

    def _vel_update(self, k: int, x: np.ndarray, P: np.ndarray, v: float) -> tuple[np.ndarray, np.ndarray]:
        cv = self.Cv[k]
        pc = P @ cv
        gain = pc / (float(cv @ pc) + self.rv[k])
        return x + gain * (v - float(cv @ x)), P - np.outer(gain, pc)

    def _watch_dropout(self, now: float) -> None:
        # silent since the last fix, or since the estimate (re)started with none yet: a source whose fixes
        # all came before a reset (the take-off's hand-over) is as lost as one that stopped
        last = self._last_fix_at if self._last_fix_at is not None else self._t_start
        if not math.isfinite(last):
            return
        silent = now - last
        if not self.in_dropout and silent > self.cfg.dropout:
            self.in_dropout = True
            self.dropouts += 1
            self.events.append(("position_dropout", f"no position fix for {silent:.2f} s: dead reckoning"))

    def _apply_fix(self, xs: list[np.ndarray], Ps: list[np.ndarray], f: _Fix, last_full: float | None,
                   last_fix: float | None, seen: bool, now: float) -> tuple[bool, bool, bool]:
        """Apply fix ``f`` to the states of its period (in place): (applied in full, applied, seen).
        The first time it is applied its outcome is counted (and a streak of gated fixes may end at it)."""
        ys, Ss = [], []
        for k in range(3):
            c = self.C[k]
            ys.append(f.pos[k] - float(c @ xs[k]))
            Ss.append(float(c @ Ps[k] @ c) + f.sig[k] ** 2)
        # time since the last fix applied in full (a slewed return keeps widening until it is in)
        silent = 0.0 if last_full is None else max(0.0, f.t - last_full)
        widen = (self.cfg.drift * silent) ** 2
        d2 = sum(y * y / (s + widen) for y, s in zip(ys, Ss, strict=True))
        new, f.new = f.new, False
        if not seen:  # the first fix sets the position (the estimate started from the link's)
            for k in range(3):
                xs[k] = xs[k] + self.C[k] * (ys[k] / float(self.C[k] @ self.C[k]))
            full = True
        else:
            if not f.forced and d2 > self.cfg.gate:
                if not new:
                    return False, False, seen
                self._gate_run += 1
                if self._gate_run < self.cfg.gate_streak:
                    self.gated += 1
                    return False, False, seen
                f.forced = True
                self.gate_resets += 1
                self.events.append(("position_gate_reset",
                                    f"{self._gate_run} fixes gated in a row: trusting the source again "
                                    f"(innovation {math.sqrt(d2):.1f} sigma)"))
            if f.forced:  # widen the position variance to the innovation: this fix passes
                for k in range(3):
                    c = self.C[k]
                    Ps[k] = Ps[k] + np.outer(c, c) * (ys[k] ** 2 / float(c @ c) ** 2)
                    Ss[k] = float(c @ Ps[k] @ c) + f.sig[k] ** 2
            # the source's fix interval bounds the correction (SLEW_INTERVAL_MAX at most; a source faster than
            # the loop gets its own, shorter interval per fix, so the position moves at max_rate whatever the
            # rate); the first fix after a dropout and a forced one get one period, so a return or a re-trusted
            # source is slewed in from where the estimate was
            gap = math.inf if last_fix is None else f.t - last_fix
            interval = (min(max(gap, 0.0), SLEW_INTERVAL_MAX) if gap <= self.cfg.dropout and not f.forced
                        else self.T)
            full = self._correct(xs, Ps, ys, Ss, self.cfg.max_rate * interval)
            if new and not full:
                self.slewed += 1
        if new:
            self._gate_run = 0
            self.accepted += 1
            if self.in_dropout:
                self.in_dropout = False
                since = self._last_fix_at if self._last_fix_at is not None else self._t_start
                gap = now - since if math.isfinite(since) else 0.0
                self.events.append(("position_recovered", f"position fixes back after {gap:.2f} s"))
            self._last_fix_at = now
        return full, True, True

    def _correct(self, xs: list[np.ndarray], Ps: list[np.ndarray], ys: list[float], Ss: list[float],
                 step: float) -> bool:
        """The Kalman correction of each loop, its position part bounded to ``step`` [m]; True when none
        was bounded."""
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
        return full

    # -- heading ------------------------------------------------------------------------------------
    def update_heading(self, headings: Sequence[tuple[float, float]], nav_yaw: float) -> float:
        """Correct :attr:`heading_offset` with the source's ``headings`` = (yaw [rad, the source's frame],
        measured at [s, this fusion's time]), oldest first, against the navdata heading of the period each
        was measured in (``nav_yaw``: this period's). The first yaw after a reset sets the offset; later ones
        move it by ``T / heading_tau`` of their difference, at most ``heading_max_rate`` per second.
        Returns the offset [rad]."""
        cfg = self.cfg
        for yaw, t_fix in headings:
            nav = nav_yaw
            best = math.inf
            for e in self._hist:  # the navdata heading of the period nearest the yaw's time
                dt = abs(e.t - t_fix)
                if dt < best:
                    best, nav = dt, e.nav_yaw
            if best > abs(self.now() - t_fix):
                nav = nav_yaw
            diff = wrap_pi(float(yaw) - nav)
            self.heading_fixes += 1
            if self._heading_at is None:
                self.heading_offset = diff
            else:
                gap = max(0.0, t_fix - self._heading_at)  # the yaws' own interval: 0.5 rad/s at any rate
                move = min(1.0, gap / cfg.heading_tau) * wrap_pi(diff - self.heading_offset)
                bound = cfg.heading_max_rate * gap
                self.heading_offset = wrap_pi(self.heading_offset + max(-bound, min(bound, move)))
            self._heading_at = t_fix if self._heading_at is None else max(self._heading_at, t_fix)
        return self.heading_offset

    def health(self) -> dict[str, int | bool | float]:
        return {"fused": self.accepted, "gated": self.gated, "slewed": self.slewed, "dropouts": self.dropouts,
                "gate_resets": self.gate_resets, "older_than_history": self.late, "dead_reckoning": self.in_dropout,
                "heading_fixes": self.heading_fixes, "heading_offset_rad": round(self.heading_offset, 5)}
