"""Glue between the MAVLink face and the runtime: telemetry out, requests in, parameters live.

Once per loop iteration (outside the control stages) :meth:`GcsBridge.step` builds a
:class:`Telemetry` from the supervisor and the last vehicle state, lets :class:`GcsServer` move
bytes, and applies what the ground station asked for through the supervisor's ``gcs_*`` methods.

Live parameters (range-checked by the face, applied here, each change an event): FUZZY_GAIN (G_F),
MPC_{X,Y,Z}_N (horizon), MPC_{X,Y,Z}_Q (weight) and the constraint limits (X = pitch loop, Y = roll
loop, Z = vertical loop). An MPC parameter rebuilds that loop's MPC, which takes tens of
milliseconds: the bridge's worker thread builds it (while the loop sleeps) and :meth:`GcsBridge.step`
swaps it in between two steps, with a ``param`` event "MPC_X_N = 12 applied" (changes of one loop
made while it is built all go into the MPC built next). Behind a lockstep clock the step that takes
the request waits for the build, so a simulated flight is the same every time. The limits:

==============  ==========================================================  ==============
MPC_X_UMAX      |theta_in| bound [rad] (paper.toml mpc.pitch.u_max)          [0.01, pi/2]
MPC_Y_UMAX      |phi_in| bound [rad] (mpc.roll.u_max)                        [0.01, pi/2]
MPC_Z_UMAX      |v_z_in| bound [m/s] (mpc.vertical.u_max)                    [0.1, 50]
MPC_X_DUMAX     |d theta_in/dt| bound [rad/s]; 0 = none (du_max = inf)       [0, 20]
MPC_Y_DUMAX     |d phi_in/dt| bound [rad/s]; 0 = none                        [0, 20]
MPC_Z_DUMAX     |d v_z_in/dt| bound [m/s^2]; 0 = none                        [0, 100]
MPC_X_PMAX      |p_x| <= value [m] (p_min = -p_max); 0 = unbounded           [0, 100]
MPC_Y_PMAX      |p_y| <= value [m]; 0 = unbounded                            [0, 100]
MPC_Z_PMAX      p_z <= value [m] (p_min kept); 0 = unbounded                 [0, 100]
==============  ==========================================================  ==============

(a configured value outside a range widens that range, so any valid paper.toml is shown as is), then
FS_LINK_TO / FS_LAND_TO (link-loss hover / land [s]), COM_OF_LOSS_T (offboard stream loss [s], PX4's
name), COM_DL_LOSS_T and NAV_DLL_ACT (GCS heartbeat loss [s] and action: 0 continue, 1 hold, 2 land
— PX4's names; the NAV_DLL_ACT values are flightctl's own: PX4's 2 is return to launch).

Signing: without a key a ``security`` event says commands are unauthenticated (the face also tells
the ground station). With a key and its file (``key_path``) the signing state is loaded from
``KEY.timestamp`` at start and saved at most every :data:`SIGNING_SAVE_S` wall seconds, by the
store's own thread, and on close (``flightctl.signing.SigningStateStore``); a key installed by
SETUP_SIGNING (disarmed only) is written to the key file (0600) by the bridge's worker and logged.

The loop thread itself does no file I/O here and sends only on the GCS server's non-blocking UDP
socket (:meth:`~flightctl.gcs.server.GcsServer.poll`: the face's output to the ground station).
"""

from __future__ import annotations

import collections
import math
import os
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import replace
from typing import Any, Protocol

from flightctl import signing
from flightctl.config import LOOPS, config_file, load_toml
from flightctl.control.mpc import LoopMPC, MPCConfig
from flightctl.gcs.face import (
    Arm,
    GcsFace,
    GcsRequest,
    Kill,
    Land,
    ParamSet,
    ParamSpec,
    SetMode,
    SetPosition,
    Severity,
    Takeoff,
    Telemetry,
)
from flightctl.gcs.mission_protocol import (
    FenceCleared,
    FenceUploaded,
    MissionCleared,
    MissionSetCurrent,
    MissionUploaded,
    items_from_mission,
)
from flightctl.gcs.server import GcsServer
from flightctl.messages import FlightState, Setpoint, VehicleLimits
from flightctl.runtime.clock import Clock
from flightctl.runtime.flight import (
    COM_DL_LOSS_T,
    COM_OF_LOSS_T,
    DLL_ACTIONS,
    NAV_DLL_ACT,
    FlightSupervisor,
)
from flightctl.runtime.loop import LoopStats
from flightctl.runtime.plan import PlanReference
from flightctl.signing import SigningStateStore, wall_timestamp
from protocols.mavlink import mavlink2

AXIS_LOOP = {"X": "pitch", "Y": "roll", "Z": "vertical"}
SIGNING_SAVE_S = 5.0
CHECK_SENSORS = {
    "vehicle_state": (mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink2.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                      | mavlink2.MAV_SYS_STATUS_SENSOR_3D_MAG
                      | mavlink2.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                      | mavlink2.MAV_SYS_STATUS_SENSOR_BATTERY),
    "battery": mavlink2.MAV_SYS_STATUS_SENSOR_BATTERY,
    "geofence": mavlink2.MAV_SYS_STATUS_GEOFENCE,
}
"""The SYS_STATUS sensor bits a failing pre-flight check clears from the health word."""
CAN_ARM_EVERY_S = 0.2
"""[s] how often the pre-flight checks are run for SYS_STATUS's pre-arm bit (an ARM runs them itself)."""
# constraint-limit ranges per axis: (UMAX, DUMAX, PMAX)
_LIMITS = {
    "X": ((0.01, math.pi / 2), (0.0, 20.0), (0.0, 100.0)),
    "Y": ((0.01, math.pi / 2), (0.0, 20.0), (0.0, 100.0)),
    "Z": ((0.1, 50.0), (0.0, 100.0), (0.0, 100.0)),
}


WORKER_ROOM_S = 0.001
"""The loop's sleep left [s] for the bridge's worker (and the signing store) to start a job in."""
WORKER_GATE_S = 0.02
"""How long a job waits for such a sleep [s] before it starts anyway (a loop that never sleeps)."""


class Fusion(Protocol):
    """The autopilot's position fusion as the bridge reads it (``fly --position``)."""

    @property
    def in_dropout(self) -> bool: ...
    def health(self) -> Mapping[str, Any]: ...


class BridgeAutopilot(Protocol):
    """What the bridge needs of the autopilot (:class:`~flightctl.control.hybrid.Autopilot`): its live
    parameters (the fuzzy gain, one MPC per loop), whether it has started, and the position fusion."""

    @property
    def gain(self) -> float: ...
    @property
    def mpcs(self) -> Mapping[str, LoopMPC]: ...
    @property
    def initialized(self) -> bool: ...
    @property
    def fusion(self) -> Fusion | None: ...
    @property
    def vehicle_limits(self) -> VehicleLimits | None: ...
    def fused_position(self) -> tuple[float, float, float]: ...
    def set_fuzzy_gain(self, gain: float) -> None: ...
    def replace_mpc(self, loop: str, mpc: LoopMPC) -> None: ...


class BridgeLoop(Protocol):
    """What the bridge needs of the loop (:class:`~flightctl.runtime.loop.Loop`): its events, its
    stats (the compute time for SYS_STATUS's load) and its clock (period, sleeps, lockstep or paced)."""

    @property
    def stats(self) -> LoopStats: ...
    @property
    def clock(self) -> Clock: ...
    def event(self, kind: str, detail: str = "") -> None: ...


class PositionHealth(Protocol):
    """An external position source (``fly --position``) as the bridge reports it."""

    def health(self) -> Mapping[str, Any]: ...


class Worker:
    """The bridge's thread for what must not run on the loop thread (building an MPC, writing a key
    file). Work is put in named slots: a slot holds one job, a newer one replaces a job not started
    yet (so the queue is bounded by the slots), and each job's ``(slot, token, value, error)`` comes
    back through :meth:`done`. ``before_job``: called on the worker's thread before each job (to wait
    for the loop's sleep). Start it before the loop raises its own priority: the thread must not
    inherit it."""

    def __init__(self, name: str, before_job: Callable[[], object] | None = None) -> None:
        self.before_job = before_job
        self._slots: dict[str, tuple[Any, Callable[[], Any]]] = {}
        self._results: collections.deque[tuple[str, Any, Any, BaseException | None]] = collections.deque()
        self._cond = threading.Condition()
        self._busy = False
        self._closed = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    @property
    def native_thread_id(self) -> int | None:
        return self._thread.native_id

    def put(self, slot: str, token: Any, job: Callable[[], Any]) -> None:
        """Run ``job()`` on the worker (replacing a job of ``slot`` not started yet); never blocks."""
        with self._cond:
            self._slots.pop(slot, None)
            self._slots[slot] = (token, job)
            self._cond.notify()

    def done(self) -> list[tuple[str, Any, Any, BaseException | None]] | tuple[()]:
        """The jobs finished since the last call, in the order they finished."""
        if not self._results:
            return ()  # the usual answer, every period: nothing allocated
        out = []
        while self._results:
            out.append(self._results.popleft())
        return out

    @property
    def idle(self) -> bool:
        return not self._slots and not self._busy

    def wait_idle(self, timeout_s: float = 60.0) -> bool:
        """Wait until every job put has finished (for a lockstep loop: no real time passes meanwhile)."""
        with self._cond:
            return self._cond.wait_for(lambda: self.idle, timeout_s)

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._slots.clear()
            self._cond.notify_all()
        self._thread.join(timeout=10.0)

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._slots and not self._closed:
                    self._cond.wait()
                if self._closed:
                    return
                slot = next(iter(self._slots))
                token, job = self._slots.pop(slot)
                self._busy = True
            try:
                if self.before_job is not None:
                    self.before_job()
                result: tuple[str, Any, Any, BaseException | None]
                try:
                    result = (slot, token, job(), None)
                except Exception as exc:  # noqa: BLE001 - told to the bridge, which tells the ground station
                    result = (slot, token, None, exc)
                self._results.append(result)
            finally:
                with self._cond:
                    self._busy = False
                    self._cond.notify_all()


def _spec(value: float, lo: float, hi: float, integer: bool = False) -> ParamSpec:
    """A ParamSpec whose range is widened to hold the configured value."""
    return ParamSpec(float(value), min(lo, value), max(hi, value), integer)


def _pmax(ax: str, cfg: MPCConfig) -> float:
    """The PMAX parameter of a loop's MPCConfig (0 = unbounded)."""
    if ax == "Z":
        return float(cfg.p_max) if math.isfinite(cfg.p_max) else 0.0
    b = max(abs(cfg.p_min), abs(cfg.p_max))
    return float(b) if math.isfinite(b) else 0.0


def param_table(sup: FlightSupervisor, autopilot: BridgeAutopilot) -> dict[str, ParamSpec]:
    t: dict[str, ParamSpec] = {"FUZZY_GAIN": ParamSpec(autopilot.gain, 0.0, 2.0)}
    for ax, loop in AXIS_LOOP.items():
        m = autopilot.mpcs[loop]
        t[f"MPC_{ax}_N"] = ParamSpec(float(m.cfg.N), 2.0, 50.0, integer=True)
        t[f"MPC_{ax}_Q"] = ParamSpec(m.cfg.Q, 0.01, 10000.0)
    vl = autopilot.vehicle_limits
    vehicle = {"X": vl.theta, "Y": vl.phi, "Z": vl.v_z} if vl is not None else {}
    for ax, loop in AXIS_LOOP.items():
        cfg = autopilot.mpcs[loop].cfg
        (ulo, uhi), (dlo, dhi), (plo, phi) = _LIMITS[ax]
        own = vehicle.get(ax)
        if own is not None:  # never wider than what the vehicle follows (fly narrowed the bound to it)
            uhi = min(uhi, own)
        t[f"MPC_{ax}_UMAX"] = _spec(cfg.u_max, ulo, uhi)
        t[f"MPC_{ax}_DUMAX"] = _spec(cfg.du_max if math.isfinite(cfg.du_max) else 0.0, dlo, dhi)
        t[f"MPC_{ax}_PMAX"] = _spec(_pmax(ax, cfg), plo, phi)
    t["FS_LINK_TO"] = ParamSpec(sup.cfg.link_timeout, 0.05, 10.0)
    t["FS_LAND_TO"] = ParamSpec(sup.cfg.land_timeout, 0.1, 60.0)
    t["COM_OF_LOSS_T"] = ParamSpec(COM_OF_LOSS_T, 0.1, 60.0)
    t["COM_DL_LOSS_T"] = ParamSpec(COM_DL_LOSS_T, 1.0, 300.0)
    t["NAV_DLL_ACT"] = ParamSpec(float(NAV_DLL_ACT), 0.0, len(DLL_ACTIONS) - 1.0, integer=True)
    return t


def mpc_param(ax: str, cfg: MPCConfig, suffix: str) -> float:
    """The value of the parameter ``MPC_<ax>_<suffix>`` in ``cfg`` (as the parameter table shows it)."""
    if suffix == "N":
        return float(cfg.N)
    if suffix == "Q":
        return float(cfg.Q)
    if suffix == "UMAX":
        return float(cfg.u_max)
    if suffix == "DUMAX":
        return float(cfg.du_max) if math.isfinite(cfg.du_max) else 0.0
    if suffix == "PMAX":
        return _pmax(ax, cfg)
    raise KeyError(suffix)


def mpc_config_with(ax: str, cfg: MPCConfig, suffix: str, value: float) -> MPCConfig:
    """``cfg`` (an MPCConfig) with the parameter ``MPC_<ax>_<suffix>`` set to ``value``."""
    if suffix == "N":
        return replace(cfg, N=int(value))
    if suffix == "Q":
        return replace(cfg, Q=float(value))
    if suffix == "UMAX":
        return replace(cfg, u_max=float(value))
    if suffix == "DUMAX":
        return replace(cfg, du_max=float(value) if value > 0 else math.inf)
    if suffix == "PMAX":
        bound = float(value) if value > 0 else math.inf
        if ax == "Z":
            return replace(cfg, p_max=bound)
        return replace(cfg, p_min=-bound, p_max=bound)
    raise KeyError(suffix)


class GcsBridge:
    """The ground station's side of a flight: :meth:`step` once a period, between two loop steps;
    :meth:`close` at the end (saves the signing state, stops the bridge's threads)."""

    def __init__(self, connstr: str, sup: FlightSupervisor, autopilot: BridgeAutopilot, loop: BridgeLoop,
                 signing_key: bytes | None = None, key_path: str | os.PathLike[str] | None = None,
                 position_source: PositionHealth | None = None) -> None:
        root = load_toml(config_file("flight.toml")).sub("gcs", required=False).check_keys(
            "gcs_sysid", "home_lat", "home_lon", "home_alt")
        self.home = (root.number("home_lat", 47.397742, -90, 90), root.number("home_lon", 8.545594, -180, 180),
                     root.number("home_alt", 488.0, -500, 9000))
        self.sup = sup
        self.autopilot = autopilot
        self.loop = loop
        ids = root.raw().get("gcs_sysid", [255, 245])
        ids = [ids] if isinstance(ids, int) else ids
        if not ids or not all(isinstance(i, int) and not isinstance(i, bool) and 1 <= i <= 255 for i in ids):
            from flightctl.config import ConfigError

            raise ConfigError(config_file("flight.toml"), "gcs.gcs_sysid", "an id or a list of ids in [1, 255]")
        self.face = GcsFace(param_table(sup, autopilot), gcs_sysid=ids, announce_states=True,
                            signing_clock=wall_timestamp, decide=self.decide, geofence=sup.geofence)
        self._t = 0.0  # the time of the step being made (requests are decided within it)
        self._can_arm: tuple[float, bool, int] = (-1.0, False, 0)  # (when, checks passed, unhealthy sensor bits)
        sup.listeners.append(self._tell)
        self.key_path = os.fspath(key_path) if key_path is not None else None
        asleep = loop.clock.asleep
        self._lockstep = not asleep.paced  # no real time passes while the bridge waits for its worker

        def in_sleep() -> None:  # the worker's and the store's jobs start while the loop sleeps
            asleep.wait_room(WORKER_ROOM_S, WORKER_GATE_S)

        self._in_sleep = in_sleep
        # started now, before the loop raises its priority: its thread keeps the normal one
        self._worker = Worker("flightctl-gcs-worker", before_job=in_sleep)
        self._mpc_want: dict[str, tuple[int, MPCConfig]] = {}  # loop -> (version, config) being built
        self._mpc_names: dict[str, dict[str, float]] = {}  # loop -> the parameters that build applies
        self._mpc_version = 0
        self._store: SigningStateStore | None = None
        if signing_key is None and self.key_path is not None:
            signing_key = signing.load_key(self.key_path)
        if signing_key is not None:
            state = None
            if self.key_path is not None:
                state = self._open_store().load()
            self.face.enable_signing(signing_key, state=state)
            loop.event("security", "MAVLink signing on" + (f" (state {state.timestamp})" if state else ""))
        else:
            loop.event("security", "MAVLink signing off: ground-station commands are unauthenticated")
        self.server = GcsServer(connstr, self.face)
        if sup.mission is not None:  # a --mission is offered for download: the ground station shows it
            try:
                self.face.load_mission(items_from_mission(sup.mission, sup.takeoff_alt), self.home)
            except ValueError as exc:
                loop.event("mission", f"--mission not offered for download: {exc}")
        self._pos_dropout = False
        self.position_source = position_source
        """The external position source (``fly --position``), whose health is sent at 1 Hz."""
        self._pos_health_t = -1.0

    @property
    def native_thread_ids(self) -> list[int]:
        """The ids for the OS of the bridge's threads (its worker, the signing store's), to schedule
        them with the loop's other helpers."""
        ids = [self._worker.native_thread_id, self._store.native_thread_id if self._store is not None else None]
        return [i for i in ids if i is not None]

    def close(self) -> None:
        if self._tell in self.sup.listeners:
            self.sup.listeners.remove(self._tell)
        self._worker.wait_idle(10.0)  # a key being written is written
        self._worker.close()
        self._take_done()
        if self._store is not None:
            self._store.close(self.face.signing_state() if self.face.signing else None)
        self.server.close()

    def _open_store(self) -> SigningStateStore:
        """The signing state store of the key file, its thread started (at start: never on the loop
        thread, whose priority a thread started there would inherit)."""
        if self._store is None:
            assert self.key_path is not None
            self._store = SigningStateStore(signing.state_path(self.key_path), SIGNING_SAVE_S,
                                            before_write=self._in_sleep).start()
        return self._store

    def _tell(self, severity: int, text: str) -> None:
        """A notice of the supervisor (a failsafe, a refusal) to the ground station as STATUSTEXT."""
        self.face.statustext(severity, text)

    def _save_signing(self, force: bool = False) -> None:
        """Hand the signing state to the store's thread: every SIGNING_SAVE_S wall seconds, or now."""
        store = self._store
        if store is None:
            return
        now = time.monotonic()
        if force or store.due(now):
            store.post(self.face.signing_state(), now)

    def _new_key(self) -> None:
        """A key installed by SETUP_SIGNING: written to the key file by the worker (told when done)."""
        key = self.face.take_new_key()
        if key is None:
            return
        if self.key_path is None:
            self.loop.event("security", "SETUP_SIGNING: new key applied for this run only (no key file)")
            self.face.statustext(Severity.WARNING, "New key not persisted: no key file")
            return
        path = self.key_path
        self._worker.put("key", path, lambda: signing.save_key(path, key))

    def _key_written(self, path: str, error: BaseException | None) -> None:
        if error is not None:
            self.loop.event("security", f"SETUP_SIGNING: cannot write {path}: {error}")
            self.face.statustext(Severity.ERROR, "New key not persisted: write failed")
            return
        self._save_signing(force=True)  # the store of the key file (made at start: signing was on)
        self.loop.event("security", f"SETUP_SIGNING: new key written to {path}")

    def _take_done(self) -> None:
        """What the worker finished since the last step: a new MPC swapped in, a key file written."""
        for slot, token, value, error in self._worker.done():
            if slot == "key":
                self._key_written(token, error)
            elif slot.startswith("mpc:"):
                self._mpc_built(slot[4:], token, value, error)

    def telemetry(self, t: float) -> Telemetry:
        sup = self.sup
        m = sup.last_meas
        sp = sup.at(t) if sup.state in (FlightState.HOVERING, FlightState.MISSION, FlightState.TAKING_OFF) else None
        c = self.loop.stats.last_compute_us
        plan = sup.mission if isinstance(sup.mission, PlanReference) else None
        fused = self.autopilot.fusion is not None and self.autopilot.initialized
        return Telemetry(
            t_us=round(t * 1e6), flight_state=sup.state, armed=sup.armed,
            position=(self.autopilot.fused_position() if fused
                      else m.position if m is not None else (0.0, 0.0, 0.0)),
            velocity=m.velocity if m is not None else (0.0, 0.0, 0.0),
            attitude=m.attitude if m is not None else (0.0, 0.0, 0.0),
            battery_pct=m.battery_pct if m is not None else math.nan,  # SYS_STATUS -1: unknown
            load_pct=100.0 * c * 1e-6 / self.loop.clock.period,
            setpoint=(sp.x, sp.y, sp.z) if sp is not None else None,
            home=self.home, landed=sup.state == FlightState.LANDED, can_arm=self._armable(t),
            unhealthy=self._can_arm[2],
            offboard=sup.offboard, mission_loaded=sup.mission is not None,
            mission_seq=plan.current_seq if plan is not None else self._toml_seq(t),
            mission_done=plan is not None and plan.done, mission_paused=plan is not None and plan.paused,
        )

    def _armable(self, t: float) -> bool:
        """The pre-flight checks pass (SYS_STATUS's pre-arm bit), run every CAN_ARM_EVERY_S; the
        sensors they find failing are kept for SYS_STATUS's health bits (:data:`CHECK_SENSORS`)."""
        when, ok, bad = self._can_arm
        if t - when >= CAN_ARM_EVERY_S or t < when:
            checks = self.sup.preflight(t)
            ok = self.sup.state != FlightState.EMERGENCY and all(c.ok for c in checks)
            bad = 0
            for c in checks:
                if not c.ok:
                    bad |= CHECK_SENSORS.get(c.name, 0)
            self._can_arm = (t, ok, bad)
        return ok

    def _send_position_health(self, now_us: int) -> None:
        """The position source's health as NAMED_VALUE_FLOAT: POS_RATE [Hz], POS_AGE [s] (of the last
        fix at arrival), POS_GAPS, POS_REJECT (source rejections plus fusion gates) and POS_DR (1 while
        dead reckoning)."""
        assert self.position_source is not None
        h = self.position_source.health()
        fusion = self.autopilot.fusion
        fh: Mapping[str, Any] = fusion.health() if fusion is not None else {}
        rejected = sum(int(v) for v in (h.get("rejected") or {}).values()) + int(fh.get("gated", 0))
        nan = float("nan")
        for name, value in (("POS_RATE", h.get("rate_hz")), ("POS_AGE", h.get("age_s")),
                            ("POS_GAPS", h.get("gaps")), ("POS_REJECT", rejected),
                            ("POS_DR", 1.0 if fh.get("dead_reckoning") else 0.0)):
            self.face.named_value(name, nan if value is None else float(value), now_us)

    def _toml_seq(self, t: float) -> int | None:
        """The item of a ``--mission`` being flown, as offered for download (0 is its NAV_TAKEOFF)."""
        ms, sup = self.sup.mission, self.sup
        if ms is None or isinstance(ms, PlanReference) or sup.state != FlightState.MISSION:
            return None
        return 1 + max((i for i, s in enumerate(ms.starts) if t - ms.t0 >= s), default=0)

    def step(self, t: float) -> None:
        """One period: telemetry out, requests in (each decided as the face makes it, so the ACK tells
        what happened), the link-loss flags the supervisor's rows act on in the next period."""
        now_us = round(t * 1e6)
        self._t = t
        self._take_done()  # built since the last step: swapped in now, between two steps
        for req in self.server.poll(now_us, self.telemetry(t)):
            self.decide(req)  # none: the face decides through ``decide``; kept for a face without it
        face, sup = self.face, self.sup
        fusion = self.autopilot.fusion
        if fusion is not None and fusion.in_dropout != self._pos_dropout:  # position source health
            self._pos_dropout = fusion.in_dropout
            if fusion.in_dropout:
                face.statustext(Severity.WARNING, "Position source lost: dead reckoning")
            else:
                face.statustext(Severity.INFO, "Position source back")
        if self.position_source is not None and t - self._pos_health_t >= 1.0:
            self._pos_health_t = t
            self._send_position_health(now_us)
        if isinstance(sup.mission, PlanReference):  # progress: MISSION_ITEM_REACHED as items are reached
            for seq in sup.mission.take_reached():
                face.mission.set_current(seq)
                face.mission_reached(seq)
                self.loop.event("mission", f"item {seq} reached")
        if face.signing:
            self._new_key()
            self._save_signing()
        # the losses the supervisor's rows act on (offboard_loss_*, gcs_lost_*, gcs_back)
        sup.offboard_stale = face.offboard_stale(now_us)
        if sup.offboard_stale and not sup.offboard:
            face.reset_offboard()  # a stream the runtime no longer follows (it landed) is forgotten
            sup.offboard_stale = False
        sup.gcs_lost = face.gcs_lost(now_us)
        sup.dll_action = int(face.param("NAV_DLL_ACT"))
        sup.com_dl_loss_t = face.com_dl_loss_t
        if self._lockstep:  # simulated time: the work asked for in this step is done within it
            if not self._worker.idle:
                self._worker.wait_idle()
            self._take_done()

    def decide(self, req: GcsRequest | Any) -> str:
        """Apply one ground-station request through the supervisor: "" when done, else why not (the
        supervisor has logged it and told the ground station)."""
        sup, t = self.sup, self._t
        if isinstance(req, Kill):
            return sup.kill(t, req.who)
        if isinstance(req, Arm):
            return sup.gcs_arm(t, req.arm)
        if isinstance(req, Takeoff):
            return sup.gcs_takeoff(t, req.altitude)
        if isinstance(req, Land):
            sup.gcs_land(t)
        elif isinstance(req, SetPosition):
            yaw = req.yaw if req.yaw is not None else (sup.hold.yaw if sup.hold is not None else 0.0)
            sup.gcs_setpoint(t, Setpoint(round(t * 1e6), req.x, req.y, req.z, yaw))  # a refusal is told once
        elif isinstance(req, SetMode):
            name = req.name
            if name == "AUTO.LAND":
                sup.gcs_land(t)
            elif name in ("AUTO.LOITER", "POSCTL"):
                sup.gcs_hold(t, f"mode {name}")
            elif name == "AUTO.TAKEOFF":
                return sup.gcs_takeoff(t, None)
            elif name == "AUTO.MISSION":
                return sup.gcs_start_mission(t)
        elif isinstance(req, ParamSet):
            self.set_param(t, req.name, req.value)
        elif isinstance(req, MissionUploaded):
            return sup.gcs_set_mission(t, PlanReference("uploaded", req.steps))
        elif isinstance(req, MissionCleared):
            return sup.gcs_clear_mission(t)
        elif isinstance(req, MissionSetCurrent):
            return sup.gcs_set_current(t, req.seq)
        elif isinstance(req, FenceUploaded):
            return sup.gcs_set_fence(t, req.zones)
        elif isinstance(req, FenceCleared):
            return sup.gcs_set_fence(t, ())
        return ""

    def apply(self, t: float, req: Any) -> str:
        """:meth:`decide` at ``t`` (for callers outside a step)."""
        self._t = t
        return self.decide(req)

    def set_param(self, t: float, name: str, value: float) -> None:
        ap, sup = self.autopilot, self.sup
        if name == "FUZZY_GAIN":
            ap.set_fuzzy_gain(value)
        elif name.startswith("MPC_") and name[4] in AXIS_LOOP:
            self._build_mpc(name[4], name, value)
            return  # told when it is applied
        elif name in ("FS_LINK_TO", "FS_LAND_TO"):
            link_to = value if name == "FS_LINK_TO" else sup.cfg.link_timeout
            land_to = value if name == "FS_LAND_TO" else sup.cfg.land_timeout
            if land_to <= link_to:  # hover must come before land: deny, never apply
                old = sup.cfg.link_timeout if name == "FS_LINK_TO" else sup.cfg.land_timeout
                self.face.update_param(name, old)
                self.face.statustext(Severity.WARNING, f"{name} denied: FS_LAND_TO must exceed FS_LINK_TO")
                self.loop.event("param_denied", f"{name} = {value:g} (FS_LAND_TO must exceed FS_LINK_TO)")
                return
            sup.cfg = replace(sup.cfg, link_timeout=link_to, land_timeout=land_to)
        self.loop.event("param", f"{name} = {value:g}")

    def _build_mpc(self, ax: str, name: str, value: float) -> None:
        """Have the worker build the loop's MPC with ``name`` = ``value`` (on top of the changes of that
        loop still being built); :meth:`_mpc_built` swaps it in."""
        loop = AXIS_LOOP[ax]
        current = self.autopilot.mpcs[loop]
        base = self._mpc_want[loop][1] if loop in self._mpc_want else current.cfg
        cfg = mpc_config_with(ax, base, name[6:], value)
        self._mpc_version += 1
        version = self._mpc_version
        self._mpc_want[loop] = (version, cfg)
        names = self._mpc_names.setdefault(loop, {})
        names.pop(name, None)
        names[name] = value
        model = current.model
        self._worker.put(f"mpc:{loop}", version, lambda: LoopMPC(model, cfg))

    def _mpc_built(self, loop: str, version: int, new: LoopMPC | None, error: BaseException | None) -> None:
        want = self._mpc_want.get(loop)
        if want is None or want[0] != version:
            return  # a newer change of this loop is being built: that one is swapped in
        del self._mpc_want[loop]
        names = self._mpc_names.pop(loop, {})
        ap = self.autopilot
        if error is not None or new is None:
            old_cfg = ap.mpcs[loop].cfg
            for name in names:  # the face shows what is flown
                self.face.update_param(name, mpc_param(name[4], old_cfg, name[6:]))
            text = ", ".join(f"{n} = {v:g}" for n, v in names.items())
            self.face.statustext(Severity.WARNING, f"{', '.join(names)} not applied: {error}")
            self.loop.event("param_denied", f"{text} not applied: {type(error).__name__}: {error}")
            return
        old = ap.mpcs[loop]
        cfg = new.cfg
        u_prev = old.u_prev_m / old.scale
        new.reset(max(-cfg.u_max, min(cfg.u_max, u_prev)))  # a tighter UMAX clips the last command
        ap.replace_mpc(loop, new)
        for name, value in names.items():
            self.loop.event("param", f"{name} = {value:g} applied")


__all__ = ["BridgeAutopilot", "BridgeLoop", "GcsBridge", "LOOPS", "SIGNING_SAVE_S", "Worker", "mpc_config_with",
           "mpc_param", "param_table"]
