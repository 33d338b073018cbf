"""The hybrid autopilot of Fig. 3: three MPCs as feedback plus the fuzzy feedforward u_F.

Controllers are interchangeable by name:

* ``hybrid``: MPC-x (pitch), MPC-y (roll), MPC-z (vertical speed) + FIS feedforward u_F added to
  the vertical command, u_F = G_F * output_scale * FIS(theta_in / theta_ref, phi_in / phi_ref).
* ``mpc``: the same MPCs, no FIS.
* ``pd``: the paper's PD baselines with filtered derivative, on the measured position.

The pitch and roll loops are closed in the body-yaw frame (x forward, y left of the vehicle's
current heading), where the identified TFs (2)-(3) hold; measurements, estimates and references
are rotated into it, so the commands leave as body-frame pitch and roll. The vertical loop is
frame-free. All internal arithmetic is in model units
(deg for pitch/roll, m/s for vertical); the :class:`~flightctl.messages.Command` is SI.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from flightctl.config import LOOPS, Section
from flightctl.control.batched import BatchedEstimators, BatchedShortcut
from flightctl.control.estimator import (
    EstimatorConfig,
    FusionConfig,
    LoopEstimator,
    PositionFusion,
    read_estimator_config,
)
from flightctl.control.fuzzy import FuzzyCompensator, FuzzyConfig
from flightctl.control.mpc import LoopMPC, MPCConfig, read_mpc_config
from flightctl.control.pd import PDController, PDGains
from flightctl.control.slots import SetupCache, read_only, remember_key, slot_setters, value_key
from flightctl.messages import Command, LoopStatus, Setpoint, StepResult, VehicleLimits, VehicleState
from flightctl.model.tf import LoopModel, ModelConfig, read_model_config
from protocols.units import wrap_pi

CONTROLLERS = ("hybrid", "mpc", "pd")
_NOT_SHOWN = (False, False, False)  # no loop's check shown to fail (no batched check this step)
AXIS_INDEX = {"pitch": 0, "roll": 1, "vertical": 2}


def _loop_status_builder() -> Callable[[str, str, int, float, bool], LoopStatus]:
    """``LoopStatus(loop, status, iterations, solve_us, fallback)``, the same value built by setting its
    slots (what the dataclass ``__init__`` does, without its per-field ``object.__setattr__`` lookups):
    the control step builds three per period."""
    setters = slot_setters(LoopStatus, ("loop", "status", "iterations", "solve_us", "fallback"))
    if setters is None:  # the message changed shape: its own constructor, by field name
        return lambda loop, status, iterations, solve_us, fallback: LoopStatus(
            loop=loop, status=status, iterations=iterations, solve_us=solve_us, fallback=fallback)
    new = object.__new__
    s_loop, s_status, s_iter, s_us, s_fb = setters

    def build(loop: str, status: str, iterations: int, solve_us: float, fallback: bool) -> LoopStatus:
        o: LoopStatus = new(LoopStatus)
        s_loop(o, loop)
        s_status(o, status)
        s_iter(o, iterations)
        s_us(o, solve_us)
        s_fb(o, fallback)
        return o

    return build


def _settled_statuses_builder() -> Callable[[float], tuple[LoopStatus, LoopStatus, LoopStatus]]:
    """``(LoopStatus("pitch", "solved", 0, us, False), LoopStatus("roll", ...), LoopStatus("vertical", ...))``,
    the three loops' statuses of a step the batched check settled, built as :func:`_loop_status_builder`
    (in one call)."""
    setters = slot_setters(LoopStatus, ("loop", "status", "iterations", "solve_us", "fallback"))
    if setters is None:
        return lambda us: (LoopStatus("pitch", "solved", 0, us, False), LoopStatus("roll", "solved", 0, us, False),
                           LoopStatus("vertical", "solved", 0, us, False))
    new = object.__new__
    s_loop, s_status, s_iter, s_us, s_fb = setters

    def build(us: float) -> tuple[LoopStatus, LoopStatus, LoopStatus]:
        a: LoopStatus = new(LoopStatus)
        b: LoopStatus = new(LoopStatus)
        c: LoopStatus = new(LoopStatus)
        s_loop(a, "pitch")
        s_loop(b, "roll")
        s_loop(c, "vertical")
        for o in (a, b, c):
            s_status(o, "solved")
            s_iter(o, 0)
            s_us(o, us)
            s_fb(o, False)
        return a, b, c

    return build


def _command_builder() -> Callable[[int, float, float, float, float, float, bool], Command]:
    """``Command(t_us, theta_in, phi_in, v_z_in, yaw_rate, u_F, hover)``, built as :func:`_loop_status_builder`."""
    setters = slot_setters(Command, ("t_us", "theta_in", "phi_in", "v_z_in", "yaw_rate", "u_F", "hover"))
    if setters is None:
        return lambda t_us, theta_in, phi_in, v_z_in, yaw_rate, u_F, hover: Command(
            t_us=t_us, theta_in=theta_in, phi_in=phi_in, v_z_in=v_z_in, yaw_rate=yaw_rate, u_F=u_F, hover=hover)
    new = object.__new__
    s_t, s_theta, s_phi, s_vz, s_yr, s_uf, s_hover = setters

    def build(t_us: int, theta_in: float, phi_in: float, v_z_in: float, yaw_rate: float, u_F: float,
              hover: bool) -> Command:
        o: Command = new(Command)
        s_t(o, t_us)
        s_theta(o, theta_in)
        s_phi(o, phi_in)
        s_vz(o, v_z_in)
        s_yr(o, yaw_rate)
        s_uf(o, u_F)
        s_hover(o, hover)
        return o

    return build


def _step_result_builder() -> Callable[[Command, str, tuple[LoopStatus, ...], tuple[float, float]], StepResult]:
    """``StepResult(command, controller, loops, fuzzy_inputs)``, built as :func:`_loop_status_builder`."""
    setters = slot_setters(StepResult, ("command", "controller", "loops", "fuzzy_inputs"))
    if setters is None:
        return lambda command, controller, loops, fuzzy_inputs: StepResult(
            command=command, controller=controller, loops=loops, fuzzy_inputs=fuzzy_inputs)
    new = object.__new__
    s_cmd, s_ctl, s_loops, s_fz = setters

    def build(command: Command, controller: str, loops: tuple[LoopStatus, ...],
              fuzzy_inputs: tuple[float, float]) -> StepResult:
        o: StepResult = new(StepResult)
        s_cmd(o, command)
        s_ctl(o, controller)
        s_loops(o, loops)
        s_fz(o, fuzzy_inputs)
        return o

    return build


_MODELS: SetupCache[dict[str, LoopModel]] = SetupCache(32)


def _build_models(model: ModelConfig, T: float | None) -> dict[str, LoopModel]:
    models = model.models(T)
    for m in models.values():
        for a in (m.A, m.B, m.C, m.Cv):
            read_only(a)
        remember_key(m)  # frozen, read-only and shared: the estimators' and MPCs' caches key it by its value
    return models


def loop_models(model: ModelConfig, T: float | None) -> dict[str, LoopModel]:
    """The three loops' discrete models of ``model`` at period ``T`` (:meth:`ModelConfig.models`), shared by
    every caller with the same transfer functions, units and period in this process: the models are frozen
    and their arrays read-only. A new dict each call (the caller may replace its entries)."""
    try:
        key = (value_key(model.tfs), value_key(model.units), value_key(model.T), value_key(T))
    except TypeError:
        return model.models(T)
    return dict(_MODELS.get(key, lambda: _build_models(model, T)))


_loop_status = _loop_status_builder()
_settled_statuses = _settled_statuses_builder()
_command = _command_builder()
_step_result = _step_result_builder()


@dataclass(frozen=True)
class FuzzyScaling:
    """How commands map onto the FIS input square and its output onto v_z_in."""

    theta_ref: float  # [rad] pitch command that is FIS input 1
    phi_ref: float  # [rad] roll command that is FIS input 1
    output_scale: float  # [m/s] u_F at G_F = 1 and the corner input
    gain: float  # G_F


@dataclass(frozen=True)
class AutopilotConfig:
    controller: str
    model: ModelConfig
    T: float
    mpc: dict[str, MPCConfig]
    estimator: EstimatorConfig
    fuzzy: FuzzyConfig
    fuzzy_scaling: FuzzyScaling
    pd: dict[str, PDGains]
    file: str = ""


def read_autopilot_config(root: Section, controller: str = "hybrid", T: float | None = None) -> AutopilotConfig:
    """Build the autopilot config from a paper.toml-style Section (scenario overrides merged)."""
    if controller not in CONTROLLERS:
        raise ValueError(f"controller {controller!r} not one of {CONTROLLERS}")
    model = read_model_config(root)
    period = model.T if T is None else T
    mpc = {loop: read_mpc_config(root, loop) for loop in LOOPS}
    fz = root.sub("fuzzy").check_keys("gain", "n_mfs", "theta_ref", "phi_ref", "output_scale")
    gain = fz.number("gain", lo=0.0, hi=5.0)
    fuzzy_cfg = FuzzyConfig(n_mfs=fz.integer("n_mfs", 6, lo=2, hi=15), gain=gain,
                            output_scale=fz.number("output_scale", lo=0.0, hi=50.0))
    scaling = FuzzyScaling(
        theta_ref=fz.number("theta_ref", lo=0.0, hi=math.pi / 2, lo_open=True),
        phi_ref=fz.number("phi_ref", lo=0.0, hi=math.pi / 2, lo_open=True),
        output_scale=fuzzy_cfg.output_scale,
        gain=gain,
    )
    pd = {}
    pds = root.sub("pd").check_keys(*LOOPS)
    for loop in LOOPS:
        s = pds.sub(loop).check_keys("kp", "kd", "kf")
        pd[loop] = PDGains(
            kp=s.number("kp", lo=0.0, hi=1e6),
            kd=s.number("kd", lo=0.0, hi=1e6),
            kf=s.number("kf", lo=0.0, hi=1e6, lo_open=True),
        )
    return AutopilotConfig(controller, model, period, mpc, read_estimator_config(root), fuzzy_cfg,
                           scaling, pd, str(root.file))


class Autopilot:
    """One outer-loop controller instance: estimate, then control, each callable on its own."""

    def __init__(self, cfg: AutopilotConfig) -> None:
        self.cfg = cfg
        self.controller = cfg.controller
        self.models = loop_models(cfg.model, cfg.T)  # shared read-only models: a pure function of the config
        # offset-free MPC (mpc.offset_free): the observer carries the input disturbance the MPC's target uses
        self.estimators = {loop: LoopEstimator(self.models[loop], cfg.estimator, cfg.mpc[loop].offset_free)
                           for loop in LOOPS}
        self.mpcs = {loop: LoopMPC(self.models[loop], cfg.mpc[loop]) for loop in LOOPS}
        self.fis = FuzzyCompensator(cfg.fuzzy)
        self.pds = {
            loop: PDController(cfg.pd[loop], cfg.T, -cfg.mpc[loop].u_max * self.models[loop].input_scale,
                               cfg.mpc[loop].u_max * self.models[loop].input_scale)
            for loop in LOOPS
        }
        self.gain = cfg.fuzzy_scaling.gain
        self._theta_ref = cfg.fuzzy_scaling.theta_ref
        self._phi_ref = cfg.fuzzy_scaling.phi_ref
        self._fis_scale = cfg.fuzzy_scaling.output_scale
        self._u_model = {loop: 0.0 for loop in LOOPS}  # last applied input, model units
        self._meas: VehicleState | None = None
        self.yaw = 0.0
        # the three loops' matvecs stacked (same math, one numpy call each); off = the per-loop path
        self.batched = True
        self._est_batch = BatchedEstimators([self.estimators[loop] for loop in LOOPS])
        self._shortcut: BatchedShortcut | None = None
        self._shortcut_of: tuple[LoopMPC, ...] = ()
        self._shortcut_us = 0.0
        self._input_scale = tuple(self.models[loop].input_scale for loop in LOOPS)
        # offset-free: the pitch and roll input disturbances are body-frame; a world-fixed wind turns in
        # that frame with the yaw, so they are rotated as the steady velocities (d times the DC gain) they hold
        self._d_gain: tuple[float, float] | None = None
        if self.estimators["pitch"].disturbance and self.estimators["roll"].disturbance:
            tfx, tfy = self.models["pitch"].tf, self.models["roll"].tf
            self._d_gain = (tfx.num[-1] / tfx.den[-1], tfy.num[-1] / tfy.den[-1])
        self._stacked_ok = False
        self._rebuild_shortcut()
        # delay compensation (see flightctl.control.estimator): the inputs applied, newest last, and
        # the filter states on the vehicle's delayed timeline (None while no delay is compensated)
        ec = cfg.estimator
        self._max_k = int(round(ec.max_delay / cfg.T)) if ec.delay_compensation else 0
        self._u_hist: deque[tuple[float, float, float]] = deque(maxlen=self._max_k + 1)
        self._filt: dict[str, np.ndarray] | None = None
        self._filt_at = 0  # the filter states' time (a command index, see _push_input)
        self._n = 0  # inputs applied so far
        self.delay_steps = 0
        """Periods of delay compensated at the last estimate (0: none)."""
        self.fusion: PositionFusion | None = None
        """External position fusion (None: no position source, the filters above unchanged)."""
        self.vehicle_limits: VehicleLimits | None = None
        """The limits of the vehicle flown (:meth:`fly_vehicle`); None: a simulation, the configured bounds."""
        self._fixes: list[tuple[tuple[float, float, float], tuple[float, float, float], float]] = []
        self._headings: list[tuple[float, float]] = []
        self._nav_yaw = 0.0  # the navdata heading of the last measurement [rad]
        # cos and sin of the last nonzero yaw they were taken of (the same floats math gives each time)
        self._trig_of = math.nan
        self._cos = 1.0
        self._sin = 0.0
        # a preview turned into the body-yaw frame: per pair of preview arrays, whether each is one float
        # repeated (then so is the turned preview); otherwise the turned arrays are written into these buffers
        self._flat_px: np.ndarray | None = None
        self._flat_py: np.ndarray | None = None
        self._flat_vals: tuple[float, float] | None = None
        self._turn_buf: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._p_bounds: tuple[LoopMPC | None, LoopMPC | None, float, float, float, float] = (
            None, None, 0.0, 0.0, 0.0, 0.0)  # see _bounds_now

    def attach_position(self, cfg: FusionConfig | None = None) -> PositionFusion:
        """Fuse an external position source from now on (see :class:`PositionFusion`); fixes come in
        through :meth:`set_position_fixes` (and the source's yaw through :meth:`set_heading_fixes`). Not with
        the navdata delay compensation (ValueError)."""
        if self._max_k:
            raise ValueError("a position source and estimator.delay_compensation together are not supported")
        self.fusion = PositionFusion([self.estimators[loop] for loop in LOOPS], self.cfg.T, cfg or FusionConfig())
        return self.fusion

    def set_position_fixes(self, fixes: list[tuple[tuple[float, float, float], tuple[float, float, float], float]]
                           ) -> None:
        """Position fixes: (position [m, world frame], per-axis std [m], age [s]: measured that long before
        now), oldest first; fused at the next :meth:`estimate` or :meth:`predict`, each at its own time (the
        fusion's :attr:`~PositionFusion.clock`, or the coming period's time when it counts periods). Fixes
        of periods that did not estimate wait for the next one (those older than the fusion's history are
        left out)."""
        fusion = self.fusion
        if fusion is None:
            return
        now = fusion.now()
        self._fixes = [f for f in self._fixes if f[2] >= now - fusion.cfg.history]
        self._fixes.extend((p, s, now - a) for p, s, a in fixes)

    def set_heading_fixes(self, headings: list[tuple[float, float]]) -> None:
        """The position source's yaw: (yaw [rad, world frame: the source's, counter-clockwise], age [s]),
        oldest first; each corrects the heading the pitch and roll loops are closed in (the navdata heading
        plus :attr:`PositionFusion.heading_offset`) at the next :meth:`estimate` or :meth:`predict`."""
        fusion = self.fusion
        if fusion is None:
            return
        now = fusion.now()
        self._headings = [h for h in self._headings if h[1] >= now - fusion.cfg.history]
        self._headings.extend((float(y), now - a) for y, a in headings)

    def fused_position(self) -> tuple[float, float, float]:
        """The estimated position [m], world frame (the pitch/roll estimates turned back from the body-yaw frame)."""
        e = self.estimators
        bx, by = e["pitch"].position, e["roll"].position
        if self.yaw == 0.0:
            return (bx, by, e["vertical"].position)
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return (c * bx - s * by, s * bx + c * by, e["vertical"].position)

    def _fuse(self, meas: VehicleState | None) -> dict[str, np.ndarray]:
        """One period of the position fusion: the navdata velocity (when ``meas``), the source's yaw and the
        queued fixes. The loops are closed in the navdata heading corrected by the source's yaw; the navdata
        velocity, which the link turned into the world by the navdata heading, is turned back by it."""
        fusion = self.fusion
        assert fusion is not None
        u = self._u_model
        if meas is not None:
            self._meas = meas
            self._nav_yaw = meas.attitude[2]
        nav = self._nav_yaw
        if self._headings:
            fusion.update_heading(self._headings, nav)
            self._headings = []
        yaw = nav if fusion.heading_offset == 0.0 else wrap_pi(nav + fusion.heading_offset)
        self._rotate_estimates(yaw)
        self.yaw = yaw
        vel = None
        if meas is not None:
            vel = self._body(meas.velocity) if nav == yaw else _turn(meas.velocity, nav)
        fixes = [(self._body(p), s, t) for p, s, t in self._fixes]
        self._fixes = []
        fusion.step((u["pitch"], u["roll"], u["vertical"]), vel, fixes, nav)
        est = self.estimators
        return {"pitch": est["pitch"].x, "roll": est["roll"].x, "vertical": est["vertical"].x}

    def _rebuild_shortcut(self) -> None:
        mpcs = tuple(self.mpcs[loop] for loop in LOOPS)
        self._shortcut_of = mpcs
        self._shortcut = BatchedShortcut(mpcs) if all(m.cfg.check_unconstrained for m in mpcs) else None
        # the estimators' stacked state is the shortcut's state layout (the same loops, the same lengths)
        self._stacked_ok = all(self.estimators[loop].nx == m.nx for loop, m in zip(LOOPS, mpcs, strict=True))

    def replace_mpc(self, loop: str, mpc: LoopMPC) -> None:
        """Swap one loop's MPC (a live parameter change) and rebuild the batched check now, between
        two steps, so the next control step does not pay for it."""
        self.mpcs[loop] = mpc
        self._rebuild_shortcut()

    # -- live parameters -------------------------------------------------------------------------
    def set_fuzzy_gain(self, gain: float) -> None:
        if not 0.0 <= gain <= 5.0:
            raise ValueError(f"fuzzy gain {gain} outside [0, 5]")
        self.gain = gain

    def reset(self, state: VehicleState | None = None) -> None:
        """Start the estimate at ``state`` (None: at rest at the origin), the last inputs at zero; after
        :meth:`fly_vehicle`, at the measured motion with the inputs that hold it (see there)."""
        self.yaw = state.attitude[2] if state is not None else 0.0
        self._nav_yaw = self.yaw
        for loop in LOOPS:
            u0 = 0.0
            if state is not None:
                pos, vel = self._body(state.position), self._body(state.velocity)
                i = AXIS_INDEX[loop]
                if self.vehicle_limits is not None:
                    mpc = self.mpcs[loop]
                    u0 = max(-mpc.u_max_m, min(mpc.u_max_m, self.estimators[loop].reset_moving(pos[i], vel[i])))
                else:
                    self.estimators[loop].reset(pos[i], vel[i])
            self.mpcs[loop].reset(u0 / self.models[loop].input_scale)
            self.pds[loop].reset()
            self._u_model[loop] = u0
        self._u_hist.clear()
        self._filt = None
        self._n = self._filt_at = 0
        self.delay_steps = 0
        if self.fusion is not None:
            self.fusion.reset()

    def fly_vehicle(self, limits: VehicleLimits) -> list[str]:
        """Fly a vehicle with these limits (``fly``, after its link opened; the paper's scenarios and studies
        never call it and keep the printed constraints).

        * Each MPC's input bound becomes the vehicle's own (pitch: ``theta``, roll: ``phi``, vertical:
          ``v_z``), and its rate bound the vehicle's rate limit where it has one, never wider than the
          configured (paper.toml) bound; an unknown limit (None) leaves the bound as configured. The PD
          baselines clip at the same bounds. An MPC that plans beyond what the vehicle follows asks for
          commands the vehicle clips (the AR.Drone firmware at ``control_vz_max``), and its estimate takes
          the difference for a disturbance: the altitude overshoots.
        * The next :meth:`reset` (the first control step: the hand-over from the vehicle's own take-off)
          starts each loop's estimate in a steady motion at the measured velocity, with the input that holds
          it as the last input (for the prediction and the rate bound), instead of at rest with zero input:
          the controller takes over the climb where it is, without a step in its commands.

        Returns one line per bound changed ("vertical u_max 25 -> 1 m/s"), for the flight's events.
        """
        self.vehicle_limits = limits
        changed = []
        per_loop = {"pitch": (limits.theta, limits.theta_rate, "rad"), "roll": (limits.phi, limits.phi_rate, "rad"),
                    "vertical": (limits.v_z, limits.v_z_rate, "m/s")}
        for loop in LOOPS:
            mpc = self.mpcs[loop]
            cfg = mpc.cfg
            u_lim, du_lim, unit = per_loop[loop]
            u_max = cfg.u_max if u_lim is None else min(cfg.u_max, u_lim)
            du_max = cfg.du_max if du_lim is None else min(cfg.du_max, du_lim)
            if u_max == cfg.u_max and du_max == cfg.du_max:
                continue
            if u_max != cfg.u_max:
                changed.append(f"{loop} u_max {cfg.u_max:.4g} -> {u_max:.4g} {unit}")
            if du_max != cfg.du_max:
                changed.append(f"{loop} du_max {cfg.du_max:.4g} -> {du_max:.4g} {unit}/s")
            new = LoopMPC(mpc.model, replace(cfg, u_max=u_max, du_max=du_max))
            u_prev = mpc.u_prev_m / mpc.scale
            new.reset(max(-u_max, min(u_max, u_prev)))
            self.replace_mpc(loop, new)
            scale = self.models[loop].input_scale
            self.pds[loop] = PDController(self.cfg.pd[loop], self.cfg.T, -u_max * scale, u_max * scale)
        return changed

    def applied_hover(self) -> None:
        """The runtime sent the hover command (all zeros) instead of ours: model that input."""
        for loop in LOOPS:
            self._u_model[loop] = 0.0
            self.mpcs[loop].reset(0.0)

    # -- frames ------------------------------------------------------------------------------------
    def _body(self, v: tuple[float, float, float]) -> tuple[float, float, float]:
        """World (x fwd at take-off, y left) -> body-yaw frame at the current yaw; z unchanged."""
        if self.yaw == 0.0:  # the same numbers as the rotation by cos 0 = 1, sin 0 = 0 (for finite v)
            return v
        c, s = self._trig()
        return (c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2])

    def _trig(self) -> tuple[float, float]:
        """``(cos yaw, sin yaw)`` of the current yaw [rad], taken once per heading (a nonzero yaw: at 0 the
        callers skip the rotation; a NaN yaw is never equal to the one held, so it is taken each time)."""
        yaw = self.yaw
        if yaw != self._trig_of:
            self._cos = math.cos(yaw)
            self._sin = math.sin(yaw)
            self._trig_of = yaw
        return self._cos, self._sin

    def _turn_state(self, c: float, s: float) -> None:
        """Turn the pitch and roll loops' position estimates (and, offset-free, their disturbances, as the
        velocities they hold) by the heading change whose cosine and sine are ``c``, ``s``, in Python floats."""
        est = self.estimators
        xx, xy = est["pitch"].x, est["roll"].x
        px, py = xx.item(0), xy.item(0)
        xx[0] = c * px + s * py
        xy[0] = -s * px + c * py
        if self._d_gain is not None:
            kx, ky = self._d_gain
            vx, vy = kx * xx.item(-1), ky * xy.item(-1)
            xx[-1] = (c * vx + s * vy) / kx
            xy[-1] = (-s * vx + c * vy) / ky

    def _rotate_estimates(self, new_yaw: float) -> None:
        """Re-express the estimated horizontal position in the new body-yaw frame.

        The velocity TFs (2)-(3) act along the body axes, so their internal states turn with the
        vehicle; only the position (a world quantity seen from the body) is rotated.
        """
        d = new_yaw - self.yaw
        if d == 0.0:
            return
        c, s = math.cos(d), math.sin(d)
        est = self.estimators
        if self._filt is None and self.fusion is None:  # one pair, in Python floats (as estimate() does)
            self._turn_state(c, s)
            return
        pairs = [(est["pitch"].x, est["roll"].x)]
        if self._filt is not None:
            pairs.append((self._filt["pitch"], self._filt["roll"]))
        if self.fusion is not None:
            self.fusion.rotate_history(c, s, self._d_gain)
        for xx, xy in pairs:
            px, py = xx[0], xy[0]
            xx[0] = c * px + s * py
            xy[0] = -s * px + c * py
        if self._d_gain is not None:  # offset-free: the disturbances, as the velocities they hold, turn too
            kx, ky = self._d_gain
            for xx, xy in pairs:
                vx, vy = kx * xx[-1], ky * xy[-1]
                xx[-1] = (c * vx + s * vy) / kx
                xy[-1] = (-s * vx + c * vy) / ky

    # -- stages ----------------------------------------------------------------------------------
    def estimate(self, meas: VehicleState) -> dict[str, np.ndarray]:
        """Kalman update of each loop from the measured position and velocity.

        The pitch and roll loops are closed in the body-yaw frame, where TFs (2)-(3) hold: the
        measurement is rotated into it, and so is the state estimate when the yaw changed.
        """
        if self.fusion is not None:
            return self._fuse(meas)
        if self._max_k:
            self._push_input()
            k = self._delay_periods(meas)
            if k or self._filt is not None:
                return self._estimate_delayed(meas, k)
        self._meas = meas
        yaw = meas.attitude[2]
        d = yaw - self.yaw
        if d != 0.0:  # _rotate_estimates (a NaN yaw goes in too), its one-pair case
            self._turn_state(math.cos(d), math.sin(d))
        self.yaw = yaw
        if yaw == 0.0:  # what _body returns at yaw 0
            pos, vel = meas.position, meas.velocity
        else:  # _body of both, its trigonometry taken once
            c, s = self._trig()
            p0, p1, p2 = meas.position
            v0, v1, v2 = meas.velocity
            pos = (c * p0 + s * p1, -s * p0 + c * p1, p2)
            vel = (c * v0 + s * v1, -s * v0 + c * v1, v2)
        est = self.estimators
        u = self._u_model
        batch = self._est_batch
        if (self.batched and (batch._ready or batch.ready())
                and batch.update([u["pitch"], u["roll"], u["vertical"], *pos, *vel])):
            return {"pitch": est["pitch"].x, "roll": est["roll"].x, "vertical": est["vertical"].x}
        return {
            loop: est[loop].update(self._u_model[loop], pos[AXIS_INDEX[loop]], vel[AXIS_INDEX[loop]])
            for loop in LOOPS
        }

    def predict(self) -> None:
        """Advance every estimate one period without a measurement."""
        if self.fusion is not None:
            self._fuse(None)
            return
        if self._max_k:
            self._push_input()
            if self._filt is not None:  # the filter waits at its time; the estimate moves on
                self._catch_up(self._n - self._max_k)
                self._forward()
                return
        for loop in LOOPS:
            self.estimators[loop].predict(self._u_model[loop])

    # -- delay compensation ----------------------------------------------------------------------
    # Times are command indices: input n is the n-th one applied (counted by _push_input); the state
    # "at n" is the state once inputs 0..n-1 have acted. Now is self._n (the input of this period is
    # the n-th); the filter state is at self._filt_at; a measurement delayed k periods is at n - k.
    def _push_input(self) -> None:
        u = self._u_model
        self._u_hist.append((u["pitch"], u["roll"], u["vertical"]))
        self._n += 1

    def _delay_periods(self, meas: VehicleState) -> int:
        """The state's reported delay (age + command delay) in loop periods, clipped to max_delay."""
        d = meas.age + meas.command_delay
        if not (d > 0.0 and math.isfinite(d)):
            return 0
        return min(self._max_k, int(round(d / self.cfg.T)))

    def _u(self, n: int, i: int) -> float:
        """Loop ``i``'s input n (0 when it is older than the history or before the first)."""
        back = self._n - n
        h = self._u_hist
        return h[-back][i] if 0 < back <= len(h) else 0.0

    def _catch_up(self, target: int) -> None:
        """Predict the filter states (no measurement) up to time ``target`` with the inputs applied."""
        assert self._filt is not None
        est = self.estimators
        while self._filt_at < target:
            f = self._filt_at
            for loop in LOOPS:
                e = est[loop]
                self._filt[loop] = e.A @ self._filt[loop] + e.b * self._u(f, AXIS_INDEX[loop])
            self._filt_at = f + 1

    def _forward(self) -> None:
        """Each estimate := its filter state propagated from the filter's time to now."""
        assert self._filt is not None
        f = self._filt_at
        for loop in LOOPS:
            i = AXIS_INDEX[loop]
            e = self.estimators[loop]
            e.x = e.forward(self._filt[loop], [self._u(m, i) for m in range(f, self._n)])

    def _estimate_delayed(self, meas: VehicleState, k: int) -> dict[str, np.ndarray]:
        """The filter on the vehicle's delayed timeline, then forward to now with the inputs since."""
        self._meas = meas
        self._rotate_estimates(meas.attitude[2])
        self.yaw = meas.attitude[2]
        pos, vel = self._body(meas.position), self._body(meas.velocity)
        est = self.estimators
        if self._filt is None:  # delay just appeared: the current estimate is the state at now - 1
            self._filt = {loop: est[loop].x.copy() for loop in LOOPS}
            self._filt_at = self._n - 1
        filt = self._filt
        target = self._n - k  # the time of the measured state
        self._catch_up(target - 1)
        if self._filt_at < target:  # predict one period with the input then applied, correct
            f = self._filt_at
            for loop in LOOPS:
                i = AXIS_INDEX[loop]
                e = est[loop]
                e.x = filt[loop]
                e.update(self._u(f, i), pos[i], vel[i])
                filt[loop] = e.x.copy()
            self._filt_at = target
        else:  # no newer than the filter (the delay grew): correct only
            for loop in LOOPS:
                i = AXIS_INDEX[loop]
                e = est[loop]
                x = filt[loop]
                filt[loop] = x + e.L @ (np.array([pos[i], vel[i]]) - e.Cm @ x)
        self._forward()
        self.delay_steps = k
        if k == 0 and self._filt_at == self._n:
            self._filt = None  # the delay went away: the plain filter from here on
        return {"pitch": est["pitch"].x, "roll": est["roll"].x, "vertical": est["vertical"].x}

    @property
    def horizon(self) -> int:
        """The longest MPC horizon [steps]: how far the loop previews the reference."""
        m = self.mpcs
        return max(m["pitch"].N, m["roll"].N, m["vertical"].N)

    @property
    def initialized(self) -> bool:
        return self._meas is not None

    def control(self, sp: Setpoint, preview: dict[str, np.ndarray] | None = None,
                predict: bool = False) -> StepResult:
        """Commands for this period from the last estimate toward ``sp`` (optionally previewed).

        References are rotated into the body-yaw frame (position bounds therefore act along the
        body axes; at yaw 0 those are the world axes).
        """
        yaw = self.yaw
        if yaw == 0.0:  # what _body returns at yaw 0
            bx, by = sp.x, sp.y
        else:  # _body
            c, s = self._trig()
            sx, sy = sp.x, sp.y
            bx, by = c * sx + s * sy, -s * sx + c * sy
        refs: tuple[float | np.ndarray, float | np.ndarray, float | np.ndarray] = (bx, by, sp.z)
        if preview is not None and "pitch" in preview and "roll" in preview:
            if yaw == 0.0:  # body-yaw frame = world frame: the preview as it is (the MPCs copy it)
                refs = (preview["pitch"], preview["roll"], preview["vertical"])
            else:
                refs = self._turned_preview(c, s, preview["pitch"], preview["roll"], preview["vertical"])
        u_model = self._u_model
        controller = self.controller
        if controller == "pd":
            u_si = [0.0, 0.0, 0.0]  # pitch, roll, vertical [SI]
            pd_statuses: list[LoopStatus] = []
            meas = self._meas
            bref = (bx, by, sp.z)
            for loop in LOOPS:
                i = AXIS_INDEX[loop]
                pos = self._body(meas.position)[i] if meas is not None else self.estimators[loop].position
                t0 = time.perf_counter()
                u_m = self.pds[loop].step(bref[i] - pos)
                u_model[loop] = u_m
                u_si[i] = u_m / self.models[loop].input_scale
                pd_statuses.append(LoopStatus(loop, "pd", 0, (time.perf_counter() - t0) * 1e6))
            statuses = tuple(pd_statuses)
            theta_b, phi_b, v_fb = u_si
        else:
            quick: list[float | None] | None = None
            if self.batched and not predict:  # the batched shortcut: per loop its settled move, or None
                mpcs, built = self.mpcs, self._shortcut_of
                if not (mpcs["pitch"] is built[0] and mpcs["roll"] is built[1] and mpcs["vertical"] is built[2]):
                    self._rebuild_shortcut()  # an MPC was swapped without replace_mpc()
                sc = self._shortcut
                if sc is not None:
                    states = self._est_batch.stacked() if self._stacked_ok else None
                    if states is None:
                        est = self.estimators
                        quick = sc.settle([est["pitch"].x, est["roll"].x, est["vertical"].x], refs)
                    else:  # the estimates as the batched update left them, in the check's layout: one copy
                        quick = sc.settle(states, refs)
                    self._shortcut_us = sc.check_us / 3.0  # the one check's time, shared by the three loops
            up, ur, uv = quick if quick is not None else (None, None, None)
            if up is not None and ur is not None and uv is not None:  # all settled by the one check: no solver
                scale = self._input_scale
                u_model["pitch"] = up
                u_model["roll"] = ur
                u_model["vertical"] = uv
                theta_b, phi_b, v_fb = up / scale[0], ur / scale[1], uv / scale[2]
                statuses = _settled_statuses(self._shortcut_us)
            else:
                theta_b, phi_b, v_fb, statuses = self._solve_loops(quick, refs, predict)
        u_F = 0.0
        p = r = 0.0
        if controller == "hybrid":
            # max(-1.0, min(1.0, x)) without the two calls (the same value, a NaN included: it gives 1.0)
            p = theta_b / self._theta_ref
            p = p if p < 1.0 else 1.0
            p = p if p > -1.0 else -1.0
            r = phi_b / self._phi_ref
            r = r if r < 1.0 else 1.0
            r = r if r > -1.0 else -1.0
            u_F = self.gain * self._fis_scale * self.fis.lookup(p, r)
            # The estimator is fed the feedback part only: u_F is the FIS's model of -gamma, so the
            # pair u_F + gamma is invisible to the linear model (feeding u_F alone would bias it).
        # theta_b, phi_b: already body-frame commands
        return _step_result(_command(sp.t_us, theta_b, phi_b, v_fb + u_F, 0.0, u_F, False), controller, statuses,
                            (p, r))

    def _bounds_now(self) -> tuple[LoopMPC | None, LoopMPC | None, float, float, float, float]:
        """The pitch and roll MPCs and their position bounds [m], ``(mpc_x, mpc_y, p_min_x, p_max_x, p_min_y,
        p_max_y)``: those held since the last step, read again when an MPC was swapped."""
        mx, my = self.mpcs["pitch"], self.mpcs["roll"]
        if not (mx is self._p_bounds[0] and my is self._p_bounds[1]):
            self._p_bounds = (mx, my, mx.cfg.p_min, mx.cfg.p_max, my.cfg.p_min, my.cfg.p_max)
        return self._p_bounds

    def _turned_preview(self, c: float, s: float, px: np.ndarray, py: np.ndarray, pz: np.ndarray
                        ) -> tuple[float | np.ndarray, float | np.ndarray, float | np.ndarray]:
        """The previewed positions [m] of pitch and roll, ``(c px + s py, -s px + c py)`` with ``c, s`` the
        cosine and sine of the current (nonzero) yaw, and ``pz`` as it is.

        A preview that repeats one float (a set point held over the horizon: the scenario reference hands
        out the same read-only arrays then) turns into one float per axis, computed as numpy would for each
        element; it goes on as that float when it lies strictly inside the loop's position bounds, where
        clamping a float and clamping the array give that very value (the MPCs and the batched check then
        fill it without array copies or clamps). Any other preview is turned into preallocated buffers,
        the same elementwise products and sums as the expression above."""
        if px is self._flat_px and py is self._flat_py:
            flat = self._flat_vals
        else:
            flat = _flat_pair(px, py)
            if flat is not None or (not px.flags.writeable and px.base is None
                                    and not py.flags.writeable and py.base is None):
                # read-only arrays owning their data: the same objects hold the same numbers
                self._flat_px, self._flat_py, self._flat_vals = px, py, flat
            else:
                self._flat_px = self._flat_py = None
        if flat is not None:
            x0, y0 = flat
            rx, ry = c * x0 + s * y0, -s * x0 + c * y0
            _, _, lo_x, hi_x, lo_y, hi_y = self._bounds_now()
            if lo_x < rx < hi_x and lo_y < ry < hi_y:
                return rx, ry, pz
        if (type(px) is np.ndarray and type(py) is np.ndarray and px.dtype == np.float64
                and py.dtype == np.float64 and px.ndim == 1 and px.shape == py.shape):
            buf = self._turn_buf
            if buf is None or buf[0].shape != px.shape:
                buf = self._turn_buf = (np.empty(px.shape), np.empty(px.shape), np.empty(px.shape))
            bx, by, tmp = buf
            np.multiply(px, c, out=bx)
            np.multiply(py, s, out=tmp)
            np.add(bx, tmp, out=bx)
            np.multiply(px, -s, out=by)
            np.multiply(py, c, out=tmp)
            np.add(by, tmp, out=by)
            return bx, by, pz
        return c * px + s * py, -s * px + c * py, pz

    def _solve_loops(self, quick: list[float | None] | None,
                     refs: tuple[float | np.ndarray, float | np.ndarray, float | np.ndarray],
                     predict: bool) -> tuple[float, float, float, tuple[LoopStatus, ...]]:
        """The MPC loops one by one (a loop the batched check settled, ``quick[i]``, takes its move):
        the commands [SI] of pitch, roll and vertical, and the loops' statuses."""
        u_si = [0.0, 0.0, 0.0]
        statuses: list[LoopStatus] = []
        u_model = self._u_model
        scale = self._input_scale
        us = self._shortcut_us
        sc = self._shortcut
        # per loop: the batched check failed it beyond its rounding margin, so its own check would fail too
        infeasible = sc.infeasible if quick is not None and sc is not None else _NOT_SHOWN
        mpcs, est = self.mpcs, self.estimators
        for i, loop in enumerate(LOOPS):
            q = quick[i] if quick is not None else None
            if q is not None:  # settled by the batched unconstrained check: exact, no solver
                u_model[loop] = q
                u_si[i] = q / scale[i]
                statuses.append(_loop_status(loop, "solved", 0, us, False))
                continue
            # the MPC's step without its result message (the predicted positions it would add are not used here)
            mpc = mpcs[loop]
            u_m, status, iters, solve_us, z = mpc.advance(est[loop].x, refs[i], infeasible[i])
            u_si[i] = u_m / mpc.scale
            u_model[loop] = u_m
            statuses.append(_loop_status(loop, status, iters, solve_us, z is None))
        return u_si[0], u_si[1], u_si[2], tuple(statuses)


def _flat_pair(px: np.ndarray, py: np.ndarray) -> tuple[float, float] | None:
    """``(px[0], py[0])`` when ``px`` and ``py`` are read-only 1-d float64 arrays of equal length, each one
    float repeated bit for bit (a signed zero included), that own their data; else None."""
    if not (type(px) is np.ndarray and type(py) is np.ndarray and px.dtype == np.float64
            and py.dtype == np.float64 and px.ndim == 1 and px.shape == py.shape and px.shape[0] > 0
            and not px.flags.writeable and not py.flags.writeable and px.base is None and py.base is None):
        return None
    bits_x, bits_y = px.view(np.int64), py.view(np.int64)
    if not (bool((bits_x == bits_x[0]).all()) and bool((bits_y == bits_y[0]).all())):
        return None
    return px.item(0), py.item(0)


def _turn(v: tuple[float, float, float], yaw: float) -> tuple[float, float, float]:
    """World -> the body-yaw frame at ``yaw`` [rad]; z unchanged."""
    c, s = math.cos(yaw), math.sin(yaw)
    return (c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2])
