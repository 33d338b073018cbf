"""Flight state machine and failsafes for ``flightctl fly``.

States: LANDED -> TAKING_OFF -> HOVERING -> MISSION -> LANDING -> LANDED, plus EMERGENCY. Every
transition is an event. The supervisor is asked once per loop iteration what to do
(:meth:`FlightSupervisor.decide`): fly the autopilot toward a setpoint, send the hover command,
or send nothing. It calls the link's flight actions (take-off, land, emergency) itself.

Failsafes (thresholds in ``configs/flight.toml``, all in seconds of the loop's clock):

* no vehicle state for ``link_timeout`` (0.5 s) -> hover command (never fly a stale setpoint);
* no vehicle state for ``land_timeout`` (5 s) -> land;
* ``fallback_streak`` consecutive solver fallbacks -> hover until the solver recovers;
* battery below ``low_battery_pct`` -> land;
* a stop request (Ctrl-C / SIGTERM) -> land, then the loop ends when landed (or after
  ``land_wait`` s).
Navdata that returns after a loss is used again at once (the link reconnects itself).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from flightctl.config import ConfigError, configs_dir, load_toml
from flightctl.messages import FlightState, Setpoint, VehicleState
from flightctl.mission import MissionReference
from flightctl.reference import Reference
from protocols.units import wrap_pi

if TYPE_CHECKING:
    from flightctl.runtime.loop import Loop


@dataclass(frozen=True)
class FlightConfig:
    """``configs/flight.toml``: loop rate, stage budgets, take-off and failsafe thresholds."""

    rate_hz: float = 100.0
    budget_read_us: float = 2000.0
    budget_estimate_us: float = 1000.0
    budget_control_us: float = 3000.0
    budget_send_us: float = 2000.0
    takeoff_altitude: float = 1.0  # [m] the AR.Drone firmware climbs to ~1 m by itself
    takeoff_timeout: float = 10.0  # [s] give up (land) if not airborne by then
    hover_settle: float = 1.0  # [s] hover before the mission starts
    link_timeout: float = 0.5  # [s] no state -> hover
    land_timeout: float = 5.0  # [s] no state -> land
    fallback_streak: int = 20  # consecutive solver fallbacks -> hover
    low_battery_pct: float = 15.0  # [%] -> land
    land_wait: float = 10.0  # [s] after a land request, stop waiting for LANDED
    yaw_gain: float = 1.5  # [1/s] yaw-rate command per rad of yaw error
    yaw_rate_max: float = 1.0  # [rad/s]


def read_flight_config(path: str | Path | None = None) -> FlightConfig:
    p = Path(path) if path is not None else configs_dir() / "flight.toml"
    root = load_toml(p)
    loop = root.sub("loop", required=False)
    b = root.sub("budgets_us", required=False)
    to = root.sub("takeoff", required=False)
    fs = root.sub("failsafe", required=False)
    yw = root.sub("yaw", required=False)
    d = FlightConfig()
    cfg = FlightConfig(
        rate_hz=loop.number("rate_hz", d.rate_hz, lo=1.0, hi=1000.0),
        budget_read_us=b.number("read", d.budget_read_us, lo=1.0, hi=1e6),
        budget_estimate_us=b.number("estimate", d.budget_estimate_us, lo=1.0, hi=1e6),
        budget_control_us=b.number("control", d.budget_control_us, lo=1.0, hi=1e6),
        budget_send_us=b.number("send", d.budget_send_us, lo=1.0, hi=1e6),
        takeoff_altitude=to.number("altitude", d.takeoff_altitude, lo=0.2, hi=3.0),
        takeoff_timeout=to.number("timeout", d.takeoff_timeout, lo=1.0, hi=60.0),
        hover_settle=to.number("hover_settle", d.hover_settle, lo=0.0, hi=30.0),
        link_timeout=fs.number("link_timeout", d.link_timeout, lo=0.05, hi=10.0),
        land_timeout=fs.number("land_timeout", d.land_timeout, lo=0.1, hi=60.0),
        fallback_streak=fs.integer("fallback_streak", d.fallback_streak, lo=1, hi=10000),
        low_battery_pct=fs.number("low_battery_pct", d.low_battery_pct, lo=0.0, hi=100.0),
        land_wait=fs.number("land_wait", d.land_wait, lo=0.5, hi=120.0),
        yaw_gain=yw.number("gain", d.yaw_gain, lo=0.0, hi=20.0),
        yaw_rate_max=yw.number("rate_max", d.yaw_rate_max, lo=0.0, hi=10.0),
    )
    if cfg.land_timeout <= cfg.link_timeout:
        raise ConfigError(p, "failsafe.land_timeout", f"must exceed failsafe.link_timeout ({cfg.link_timeout})")
    return cfg


# ---- supervisor ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Decision:
    """What the loop does this period. ``probe``: with "hover", still solve (not send) the control
    problem so that a solver-fallback streak can be seen to end."""

    kind: str  # "control" | "hover" | "idle"
    setpoint: Setpoint | None = None
    yaw_rate: float = 0.0
    probe: bool = False


class FlightSupervisor(Reference):
    """Decides each iteration; also the loop's setpoint source (``Reference``)."""

    def __init__(self, cfg: FlightConfig, mission: MissionReference | None, autonomous_takeoff: bool,
                 gcs_mode: bool = False) -> None:
        self.cfg = cfg
        self.mission = mission
        self.autonomous_takeoff = autonomous_takeoff
        # gcs_mode: without a mission, wait on the ground, disarmed, for a ground station
        self.gcs_mode = gcs_mode
        self.armed = not gcs_mode
        self.takeoff_alt = cfg.takeoff_altitude
        self.offboard = False
        self.state = FlightState.LANDED
        self.state_since = 0.0
        self.time_in_state: dict[str, float] = {s.value: 0.0 for s in FlightState}
        self.last_state_t: float | None = None
        self.last_fresh_t = 0.0
        self.last_meas: VehicleState | None = None
        self.hold: Setpoint | None = None
        self.stop_requested = False
        self.failsafes: list[str] = []
        self.landing_reason = ""
        self._loop: Loop | None = None
        self._fallbacks_in_row = 0
        self._link_hover = False
        self.done = False
        self._streak_reported = False
        self._start_pending = False  # take off at the first fresh vehicle state (pre-flight checks)
        self._mission_started = False  # the mission starts once; after an interruption only the GCS resumes it

    # Reference interface: the loop asks for the setpoint of the current mode
    def at(self, t: float) -> Setpoint:
        if self.state == FlightState.MISSION and self.mission is not None:
            return self.mission.at(t)
        if self.hold is not None:
            return Setpoint(round(t * 1e6), self.hold.x, self.hold.y, self.hold.z, self.hold.yaw)
        return Setpoint(round(t * 1e6), 0.0, 0.0, self.takeoff_alt)

    def attach(self, loop: Loop) -> None:
        self._loop = loop

    def _event(self, kind: str, detail: str = "") -> None:
        if self._loop is not None:
            self._loop.event(kind, detail)

    def transition(self, t: float, new: FlightState, why: str = "") -> None:
        if new == self.state:
            return
        self._event("state", f"{self.state.value} -> {new.value}" + (f" ({why})" if why else ""))
        self.state = new
        self.state_since = t

    def request_stop(self, why: str = "stop requested") -> None:
        self.stop_requested = True
        self.landing_reason = why

    def observe_result(self, fallbacks: int) -> None:
        self._fallbacks_in_row = self._fallbacks_in_row + 1 if fallbacks else 0

    def _land(self, t: float, why: str) -> None:
        if self.state in (FlightState.LANDING, FlightState.LANDED, FlightState.EMERGENCY):
            return
        self._action("land")
        self.offboard = False  # a landing ends offboard control (no offboard-loss failsafe after it)
        self.transition(t, FlightState.LANDING, why)

    def _failsafe(self, t: float, kind: str, detail: str) -> None:
        self.failsafes.append(kind)
        self._event("failsafe", f"{kind}: {detail}")

    def start(self, t: float) -> None:
        """Begin the flight: take off now, or in GCS mode wait on the ground for the ground station."""
        self.last_fresh_t = t
        self.last_state_t = t
        if self.stop_requested:  # Ctrl-C while the link was opening: never spin the motors up
            self._event("stop", f"{self.landing_reason} before take-off: staying on the ground")
            self.done = True
            return
        if self.gcs_mode:
            self._event("gcs", "waiting on the ground, disarmed, for the ground station")
            return
        self._start_pending = True  # take off once a fresh state passes the pre-flight checks

    def _action(self, name: str) -> bool:
        """A link flight action that never raises into the loop; False (and an event) if it failed."""
        if self._loop is None:
            return True
        try:
            getattr(self._loop.transport, name)()
            return True
        except Exception as exc:  # noqa: BLE001 - a failed action is a failsafe matter, not a crash
            self._event("action_error", f"{name}: {type(exc).__name__}: {exc}")
            return False

    def _takeoff(self, t: float) -> None:
        self._action("arm")
        self._action("takeoff")
        self.transition(t, FlightState.TAKING_OFF, f"take-off to {self.takeoff_alt:.2f} m")

    # -- ground-station requests (flightctl.fly applies GcsFace requests through these) -----------
    def gcs_arm(self, t: float, arm: bool) -> str:
        """Arm/disarm; returns "" when done or the reason it was refused."""
        if arm:
            if self.state == FlightState.EMERGENCY:
                return "emergency"
            if not self.armed:
                self.armed = True
                self._event("armed", "armed by the ground station")
            return ""
        if self.state not in (FlightState.LANDED,):
            return "cannot disarm in the air"
        if self.armed:
            self.armed = False
            self._event("armed", "disarmed by the ground station")
        return ""

    def gcs_takeoff(self, t: float, altitude: float | None) -> str:
        if not self.armed:
            return "not armed"
        if self.state != FlightState.LANDED:
            return "" if self.state in (FlightState.TAKING_OFF, FlightState.HOVERING) else "busy"
        self.takeoff_alt = self.cfg.takeoff_altitude if altitude is None else altitude
        self.hold = None
        self._takeoff(t)
        return ""

    def start_mission(self, t: float, why: str) -> None:
        """Start (or, from the ground station, restart) the mission from its first leg."""
        assert self.mission is not None
        self.mission.t0 = t
        self._mission_started = True
        self.transition(t, FlightState.MISSION, why)

    def gcs_land(self, t: float) -> None:
        self._land(t, "ground station")

    def gcs_setpoint(self, t: float, sp: Setpoint) -> str:
        """Offboard position setpoint: moves the hold point (interrupts a mission)."""
        if self.state not in (FlightState.HOVERING, FlightState.MISSION):
            return f"setpoint ignored in {self.state.value}"
        if self.state == FlightState.MISSION:
            self.transition(t, FlightState.HOVERING, "mission interrupted by the ground station")
        self.hold = sp
        self.offboard = True
        return ""

    def gcs_hold(self, t: float, why: str) -> None:
        """Hold the current position (offboard loss, loiter request)."""
        m = self.last_meas
        if self.state == FlightState.MISSION:
            self.transition(t, FlightState.HOVERING, why)
        if m is not None and self.state == FlightState.HOVERING:
            self.hold = Setpoint(round(t * 1e6), m.position[0], m.position[1], max(m.position[2], 0.3),
                                 m.attitude[2])
        self.offboard = False

    def decide(self, t: float, meas: VehicleState | None) -> Decision:
        cfg = self.cfg
        if self.last_state_t is not None:
            self.time_in_state[self.state.value] += t - self.last_state_t
        self.last_state_t = t
        if meas is not None:
            self.last_fresh_t = t
            self.last_meas = meas
            if self._link_hover:
                self._link_hover = False
                self._event("link", "vehicle state is back")
            if meas.emergency and self.state != FlightState.EMERGENCY:
                self._failsafe(t, "emergency", "vehicle reports emergency")
                self.transition(t, FlightState.EMERGENCY, "vehicle emergency")
        silent = t - self.last_fresh_t
        st = self.state
        if st == FlightState.EMERGENCY:
            self.done = True
            return Decision("idle")
        if self.stop_requested and st not in (FlightState.LANDING, FlightState.LANDED):
            # before the link-loss branch: AT/commands often still get through when navdata is lost
            self._failsafe(t, "stop", self.landing_reason)
            self._land(t, self.landing_reason)
            st = self.state
        if st == FlightState.LANDED and self._start_pending:
            if meas is None:
                if t - self.state_since > cfg.takeoff_timeout:
                    self._failsafe(t, "no_vehicle_state", f"no vehicle state for {cfg.takeoff_timeout:.0f} s")
                    self._start_pending = False
                    self.done = True
                return Decision("idle")
            self._start_pending = False
            if self.stop_requested:
                self._event("stop", f"{self.landing_reason} before take-off: staying on the ground")
                self.done = True
                return Decision("idle")
            if meas.battery_pct < cfg.low_battery_pct:
                self._failsafe(t, "low_battery", f"{meas.battery_pct:.0f} % < {cfg.low_battery_pct:.0f} %: "
                               "take-off refused")
                self.done = True
                return Decision("idle")
            self._takeoff(t)
            st = self.state
        if st == FlightState.LANDED:
            if self.gcs_mode:
                if self.armed and self.state_since > 0 and t - self.state_since > 0.5:
                    self.armed = False  # auto-disarm after touch-down, like PX4
                    self._event("armed", "disarmed after landing")
                self.done = self.stop_requested
            else:
                self.done = True  # only reached after a flight: decide() runs after start()
            return Decision("idle")
        # link loss: hover after link_timeout, land after land_timeout
        if silent >= cfg.land_timeout and st != FlightState.LANDING:
            self._failsafe(t, "link_lost_land", f"no vehicle state for {silent:.2f} s")
            self._land(t, "link lost")
            return Decision("hover")
        if silent >= cfg.link_timeout:
            if not self._link_hover:
                self._link_hover = True
                self._failsafe(t, "link_lost_hover", f"no vehicle state for {silent:.2f} s")
            if st == FlightState.LANDING and silent >= cfg.land_timeout + cfg.land_wait:
                self.done = True
            return Decision("hover")
        if meas is not None and meas.battery_pct < cfg.low_battery_pct and st not in (FlightState.LANDING,):
            self._failsafe(t, "low_battery", f"{meas.battery_pct:.0f} % < {cfg.low_battery_pct:.0f} %")
            self._land(t, "low battery")
        st = self.state
        m = self.last_meas
        streak = self._fallbacks_in_row >= cfg.fallback_streak
        if streak and self._fallbacks_in_row == cfg.fallback_streak and not self._streak_reported:
            self._streak_reported = True
            self._failsafe(t, "solver_fallback_streak", f"{self._fallbacks_in_row} fallbacks in a row: hover")
        if not streak and self._streak_reported:
            self._streak_reported = False
            self._event("solver", "solver recovered: control resumed")
        if st == FlightState.TAKING_OFF:
            alt = self.takeoff_alt
            airborne = m is not None and m.flying and not m.landed and m.position[2] >= 0.7 * min(alt, 1.0)
            if airborne and m is not None:
                self.hold = Setpoint(round(t * 1e6), m.position[0], m.position[1], alt)
                self.transition(t, FlightState.HOVERING, f"airborne at {m.position[2]:.2f} m")
                return Decision("hover")
            if t - self.state_since > cfg.takeoff_timeout:
                self._failsafe(t, "takeoff_timeout", f"not airborne after {cfg.takeoff_timeout:.0f} s")
                self._land(t, "take-off timeout")
                return Decision("hover")
            if self.autonomous_takeoff:
                return Decision("hover")  # the firmware climbs by itself
            self.hold = Setpoint(round(t * 1e6), 0.0, 0.0, alt)
            return Decision("hover" if streak else "control", self.at(t), probe=streak)
        if st == FlightState.HOVERING:
            if (self.mission is not None and not self._mission_started and t - self.state_since >= cfg.hover_settle
                    and not self.stop_requested):
                self.start_mission(t, f"mission {self.mission.name}")
            elif self.mission is None and not self.gcs_mode and t - self.state_since >= cfg.hover_settle:
                self._land(t, "no mission")
        elif st == FlightState.MISSION:
            assert self.mission is not None
            if t >= self.mission.finished_at:
                last = self.mission.at(t)
                self.hold = last
                self._land(t, "mission complete")
                return Decision("hover")
        elif st == FlightState.LANDING:
            if m is not None and m.landed:
                self.transition(t, FlightState.LANDED, "touch-down")
                self.done = not self.gcs_mode or self.stop_requested
                return Decision("idle")
            if t - self.state_since > cfg.land_wait:
                self._event("land_wait", "gave up waiting for LANDED")
                self.done = not self.gcs_mode or self.stop_requested
            return Decision("hover")
        sp = self.at(t)
        if streak:
            return Decision("hover", sp, probe=True)  # keep solving (not sending) to see it recover
        yaw_rate = 0.0
        if m is not None:
            err = wrap_pi(sp.yaw - m.attitude[2])
            yaw_rate = float(np.clip(cfg.yaw_gain * err, -cfg.yaw_rate_max, cfg.yaw_rate_max))
        return Decision("control", sp, yaw_rate)


def default_log_folder() -> Path:
    """``[log] folder`` of configs/flight.toml (relative to the current directory), default ``logs``."""
    root = load_toml(configs_dir() / "flight.toml")
    return Path(root.sub("log", required=False).string("folder", "logs"))
