"""Flight state machine and failsafes for ``flightctl fly``.

States: LANDED -> TAKING_OFF -> HOVERING -> MISSION -> LANDING -> LANDED, plus EMERGENCY. Every
transition is an event. The supervisor is asked once per loop iteration what to do
(:meth:`FlightSupervisor.decide`): fly the autopilot toward a setpoint, send the hover command,
or send nothing. It calls the link's flight actions (arm, take-off, land) itself.

What it decides is the transition table :data:`TRANSITIONS`: rows of (states, conditions) ->
(action, what the loop does, reason), tried in a fixed priority order (described above the table).
The failsafes among them (thresholds in ``flight.toml``, in seconds of the loop's clock)
are listed in :data:`FAILSAFES`, which the README's failsafe table is checked against. Navdata
that returns after a loss is used again at once (the link reconnects itself).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

from flightctl.config import ConfigError, config_file, load_toml
from flightctl.geofence import Geofence, Zone
from flightctl.messages import FlightState, Setpoint, Severity, VehicleState
from flightctl.mission import MissionReference
from flightctl.reference import Reference
from flightctl.runtime.plan import PlanReference
from flightctl.runtime.preflight import Check, PreflightInputs, first_failure, run_checks
from protocols.units import wrap_pi

if TYPE_CHECKING:
    from flightctl.links.base import FlightAction
    from flightctl.runtime.loop import Loop


FENCE_MARGIN = 0.3
"""[m] setpoints are kept this far inside the geofence (the controller's overshoot room)."""
FENCE_DECEL = 2.5
"""[m/s^2] the braking assumed for a predicted breach: stopping point = p + v|v| / (2 FENCE_DECEL), per axis."""
FENCE_CLEAR_S = 2.0
"""[s] a geofence breach is reported again only after this long without one."""
LANDED_REPORT_S = 0.5
"""[s] a vehicle that reports landed this long while hovering or flying the mission has landed by itself (a link
loss long enough for its own failsafe): it is LANDED, and disarms as after any touch-down."""
LAND_REPEAT_S = 2.0
"""[s] a land command not confirmed by the vehicle is sent again this often, until it is."""
COM_OF_LOSS_T = 1.0
"""[s] default offboard setpoint-stream loss time (the ground-station parameter COM_OF_LOSS_T)."""
COM_DL_LOSS_T = 10.0
"""[s] default ground-station heartbeat loss time (COM_DL_LOSS_T)."""
NAV_DLL_ACT = 1
"""Default action on ground-station heartbeat loss (NAV_DLL_ACT): an index of :data:`DLL_ACTIONS`."""
DLL_ACTIONS = ("continue", "hold", "land")


@dataclass(frozen=True)
class FlightConfig:
    """``flight.toml``: loop rate, stage budgets, take-off and failsafe thresholds."""

    rate_hz: float = 100.0
    realtime_priority: int = 20  # SCHED_FIFO priority of the loop thread (0: normal scheduling)
    cpu: int | None = None  # the CPU the loop thread runs on (None: any)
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
    land_wait: float = 10.0  # [s] after a land request: warn once, and the most a closing flight waits
    position_timeout: float = 3.0  # [s] with --position: dead reckoning this long in the air -> hold
    yaw_gain: float = 1.5  # [1/s] yaw-rate command per rad of yaw error
    yaw_rate_max: float = 1.0  # [rad/s]
    min_battery_pct: float = 30.0  # [%] pre-flight: no start below it
    arm_timeout: float = 10.0  # [s] armed on the ground with no take-off -> disarm (PX4 COM_DISARM_PRFLT)
    land_disarm: float = 2.0  # [s] after touch-down -> disarm (PX4 COM_DISARM_LAND)
    geofence: Geofence = field(default_factory=lambda: Geofence(max_distance=3.0, max_altitude=2.5))
    log_folder: str = "logs"  # `fly` writes its logs here unless --log F or --no-log
    gcs_sysid: tuple[int, ...] = (255, 245)  # ground-station system ids whose heartbeats count (COM_DL_LOSS_T)
    home_lat: float = 47.397742  # [deg] home for GLOBAL_POSITION_INT / HOME_POSITION
    home_lon: float = 8.545594  # [deg]
    home_alt: float = 488.0  # [m] AMSL


@dataclass(frozen=True)
class SystemIds:
    """``[gcs] gcs_sysid``: a MAVLink system id or a non-empty list of them, each an integer in [1, 255]
    (the reader's rule, :meth:`flightctl.config.Section.checked`)."""

    def allowed(self) -> str:
        return "a MAVLink system id in [1, 255], or a list of them"

    def problem(self, value: object) -> str:
        ids = [value] if not isinstance(value, list) else value
        if ids and all(isinstance(i, int) and not isinstance(i, bool) and 1 <= i <= 255 for i in ids):
            return ""
        return f"{value!r}: must be {self.allowed()}"


@dataclass(frozen=True)
class FolderName:
    """``[log] folder``: a non-empty string, a folder (relative to the current directory) or a path."""

    def allowed(self) -> str:
        return "a folder: any non-empty string (relative to the current directory, or a path)"

    def problem(self, value: object) -> str:
        return "" if isinstance(value, str) and value.strip() else f"{value!r}: must be {self.allowed()}"


FLIGHT_TABLES = ("loop", "budgets_us", "takeoff", "failsafe", "preflight", "geofence", "yaw", "log", "gcs")
"""The tables of ``flight.toml`` ([gcs]: read by the MAVLink face, :mod:`flightctl.gcs.bridge`)."""


def _cpu(n: int) -> int | None:
    return None if n < 0 else n


def _ids(value: int | list[int]) -> tuple[int, ...]:
    return (value,) if isinstance(value, int) else tuple(value)


def read_flight_config(path: str | Path | None = None) -> FlightConfig:
    p = Path(path) if path is not None else config_file("flight.toml")
    root = load_toml(p).check_keys(*FLIGHT_TABLES)
    loop = root.sub("loop", required=False).check_keys("rate_hz", "realtime_priority", "cpu")
    b = root.sub("budgets_us", required=False).check_keys("read", "estimate", "control", "send")
    to = root.sub("takeoff", required=False).check_keys("altitude", "timeout", "hover_settle")
    fs = root.sub("failsafe", required=False).check_keys("link_timeout", "land_timeout", "fallback_streak",
                                                         "low_battery_pct", "land_wait", "position_timeout")
    yw = root.sub("yaw", required=False).check_keys("gain", "rate_max")
    pf = root.sub("preflight", required=False).check_keys("min_battery_pct", "arm_timeout", "land_disarm")
    gf = root.sub("geofence", required=False).check_keys("enabled", "max_distance", "max_altitude", "action")
    lg = root.sub("log", required=False).check_keys("folder")
    gc = root.sub("gcs", required=False).check_keys("gcs_sysid", "home_lat", "home_lon", "home_alt")
    d = FlightConfig()
    cfg = FlightConfig(
        rate_hz=loop.number("rate_hz", d.rate_hz, lo=1.0, hi=1000.0),
        realtime_priority=loop.integer("realtime_priority", d.realtime_priority, lo=0, hi=99),
        cpu=_cpu(loop.integer("cpu", -1, lo=-1, hi=4095)),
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
        position_timeout=fs.number("position_timeout", d.position_timeout, lo=0.5, hi=60.0),
        yaw_gain=yw.number("gain", d.yaw_gain, lo=0.0, hi=20.0),
        yaw_rate_max=yw.number("rate_max", d.yaw_rate_max, lo=0.0, hi=10.0),
        min_battery_pct=pf.number("min_battery_pct", d.min_battery_pct, lo=0.0, hi=100.0),
        arm_timeout=pf.number("arm_timeout", d.arm_timeout, lo=5.0, hi=600.0),
        land_disarm=pf.number("land_disarm", d.land_disarm, lo=0.0, hi=60.0),
        geofence=Geofence(
            max_distance=gf.number("max_distance", d.geofence.max_distance, lo=0.5, hi=10000.0),
            max_altitude=gf.number("max_altitude", d.geofence.max_altitude, lo=0.3, hi=500.0),
            action=gf.string("action", d.geofence.action, choices=("hold", "land")),
            enabled=gf.boolean("enabled", d.geofence.enabled)),
        log_folder=str(lg.checked("folder", FolderName(), d.log_folder)),
        gcs_sysid=_ids(gc.checked("gcs_sysid", SystemIds(), list(d.gcs_sysid))),
        home_lat=gc.number("home_lat", d.home_lat, lo=-90.0, hi=90.0),
        home_lon=gc.number("home_lon", d.home_lon, lo=-180.0, hi=180.0),
        home_alt=gc.number("home_alt", d.home_alt, lo=-500.0, hi=9000.0),
    )
    if cfg.land_timeout <= cfg.link_timeout:
        raise ConfigError(p, "failsafe.land_timeout", f"must exceed failsafe.link_timeout ({cfg.link_timeout})")
    if cfg.min_battery_pct <= cfg.low_battery_pct:
        raise ConfigError(p, "preflight.min_battery_pct",
                          f"must exceed failsafe.low_battery_pct ({cfg.low_battery_pct:g}): a flight must "
                          "start with more charge than the low-battery landing")
    if cfg.geofence.max_altitude < cfg.takeoff_altitude + FENCE_MARGIN:
        raise ConfigError(p, "geofence.max_altitude",
                          f"must be at least takeoff.altitude + {FENCE_MARGIN:g} m ({cfg.takeoff_altitude:g} m)")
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


# ---- the transition table ------------------------------------------------------------------------
class When(StrEnum):
    """A condition of a transition row (its test: ``_CONDITIONS`` at the end of this module)."""

    ALWAYS = "always"
    STATE_BACK = "state_back"  # a vehicle state arrived while the link-loss hover was on
    VEHICLE_EMERGENCY = "vehicle_emergency"  # this period's vehicle state reports an emergency
    CUT_CONFIRMED = "cut_confirmed"  # no kill confirmation wanted, or a state since the kill shows the motors cut
    CUT_WAIT_OVER = "cut_wait_over"  # kill_confirm_s or more in this state
    STOP = "stop"  # a stop (Ctrl-C, SIGTERM, an error) was requested
    NO_STOP = "no_stop"
    START_PENDING = "start_pending"  # start() ran, the take-off waits for a fresh vehicle state
    NO_STATE = "no_state"  # no vehicle state this period
    PREFLIGHT_REFUSED = "preflight_refused"  # a pre-flight check fails that will not pass by itself
    PREFLIGHT_WAITING = "preflight_waiting"  # a pre-flight check fails that may pass by itself (a first fix)
    TAKEOFF_TIMED_OUT = "takeoff_timed_out"  # more than takeoff_timeout in this state
    LOW_BATTERY = "low_battery"  # this period's vehicle state: battery below low_battery_pct
    GCS_MODE = "gcs_mode"  # no mission: the ground station commands the flight
    STANDALONE = "standalone"  # not gcs_mode
    DISARM_DUE = "disarm_due"  # armed, and the auto-disarm time has come (after touch-down; an arm without take-off)
    SILENT_HOVER = "silent_hover"  # no vehicle state for link_timeout
    SILENT_LAND = "silent_land"  # no vehicle state for land_timeout
    SILENT_GIVE_UP = "silent_give_up"  # no vehicle state for land_timeout + land_wait
    LINK_LOSS_NEW = "link_loss_new"  # this silence is not reported yet
    LAND_REPEAT_DUE = "land_repeat_due"  # not confirmed landed LAND_REPEAT_S after the last land command
    FENCE_BREACH = "fence_breach"  # outside the geofence, or going to be at this speed; not reported yet
    FENCE_LAND = "fence_land"  # the geofence action is land
    GCS_LOST_NEW = "gcs_lost_new"  # the ground station's heartbeat is lost (COM_DL_LOSS_T); not acted on yet
    GCS_BACK = "gcs_back"  # the heartbeat is back after a loss that was acted on
    DLL_HOLD = "dll_hold"  # NAV_DLL_ACT = 1
    DLL_LAND = "dll_land"  # NAV_DLL_ACT = 2
    OFFBOARD_LOSS_NEW = "offboard_loss_new"  # following offboard setpoints, the stream is stale (COM_OF_LOSS_T)
    OFFBOARD_LOSS_LONG = "offboard_loss_long"  # ... and still stale land_timeout after the hold
    OFFBOARD_BACK = "offboard_back"  # the stream is fresh again after a loss
    POSITION_LOST_NEW = "position_lost_new"  # dead reckoning position_timeout (fixed since take-off); not acted on
    POSITION_LOST_LONG = "position_lost_long"  # ... acted on, and still dead reckoning land_timeout later
    POSITION_BACK = "position_back"  # the position fixes are back after a loss that was acted on
    STREAK = "streak"  # fallback_streak or more solver fallbacks in a row
    STREAK_BEGINS = "streak_begins"  # exactly fallback_streak in a row, not reported yet
    STREAK_ENDED = "streak_ended"  # fewer than fallback_streak, and a streak was reported
    AIRBORNE = "airborne"  # last state: flying, not landed, z >= 70 % of min(take-off altitude, 1 m)
    AUTONOMOUS_TAKEOFF = "autonomous_takeoff"  # the vehicle's firmware climbs by itself
    MISSION_PENDING = "mission_pending"  # a mission is loaded and has not been started
    POSITION_READY = "position_ready"  # no position source, or its fixes since the take-off are fused
    NO_MISSION = "no_mission"
    SETTLED = "settled"  # hover_settle or more in this state
    MISSION_FINISHED = "mission_finished"  # the mission's last leg is over
    PLAN = "plan"  # the mission is flown by arrival (uploaded by the ground station: PlanReference)
    MISSION_HOLDS = "mission_holds"  # the mission ended without a landing (it holds at its last point)
    TOUCHED_DOWN = "touched_down"  # a vehicle state newer than this state's start says landed
    LANDED_BY_ITSELF = "landed_by_itself"  # the vehicle states have said landed for LANDED_REPORT_S, in this state
    LAND_WAIT_OVER = "land_wait_over"  # more than land_wait in this state
    LAND_WAIT_NEW = "land_wait_new"  # the land wait is not reported yet


class Do(StrEnum):
    """What a row does (``FlightSupervisor._do_<value>``)."""

    NOTHING = "nothing"
    CLEAR_LINK_LOSS = "clear_link_loss"  # the link-loss hover ends
    EMERGENCY = "emergency"  # -> EMERGENCY
    END = "end"  # the flight is over (done)
    STAY_DOWN = "stay_down"  # no take-off: the take-off is no longer pending, the flight is over
    TAKE_OFF = "take_off"  # arm, take off -> TAKING_OFF
    DISARM = "disarm"
    WAIT = "wait"  # on the ground for the ground station: over once a stop is requested
    LAND = "land"  # the land action -> LANDING (ends offboard control)
    REPEAT_LAND = "repeat_land"  # the land action again (the state stays LANDING)
    FLAG_LINK_LOSS = "flag_link_loss"  # remember the silence is reported (until a state is back)
    FLAG_LAND_WAIT = "flag_land_wait"  # remember the land wait is reported (until the next land)
    FENCE_HOLD = "fence_hold"  # hold at the nearest point inside the geofence -> HOVERING
    FENCE_LAND = "fence_land"  # remember the breach is reported, land
    GCS_LOST_HOLD = "gcs_lost_hold"  # remember the loss is acted on, hold here -> HOVERING
    GCS_LOST_LAND = "gcs_lost_land"  # remember the loss is acted on, land
    FLAG_GCS_LOST = "flag_gcs_lost"  # remember the loss is reported (NAV_DLL_ACT 0: go on)
    CLEAR_GCS_LOST = "clear_gcs_lost"
    OFFBOARD_HOLD = "offboard_hold"  # hold here, still waiting for the stream (offboard stays on)
    CLEAR_OFFBOARD_LOSS = "clear_offboard_loss"
    POSITION_LOST_HOLD = "position_lost_hold"  # remember the loss is acted on, hold on the estimate -> HOVERING
    CLEAR_POSITION_LOST = "clear_position_lost"  # the fixes are back: no landing (the hold goes on)
    FLAG_STREAK = "flag_streak"  # remember the fallback streak is reported
    CLEAR_STREAK = "clear_streak"
    HOLD_HERE = "hold_here"  # hold (x, y) of the last state at the take-off altitude -> HOVERING
    CLIMB = "climb"  # hold (0, 0, take-off altitude)
    START_MISSION = "start_mission"  # -> MISSION, from its first leg
    FINISH_MISSION = "finish_mission"  # hold the mission's last setpoint, land -> LANDING
    ADVANCE_MISSION = "advance_mission"  # an arrival-flown mission: on to the next item on arrival
    HOLD_MISSION_END = "hold_mission_end"  # hold the mission's last point -> HOVERING
    TOUCH_DOWN = "touch_down"  # -> LANDED (auto-disarm due land_disarm later); over unless the GCS may fly again


class Out(StrEnum):
    """What the loop does this period; NEXT: not decided by this row, evaluation goes on."""

    NEXT = "next"
    IDLE = "idle"  # send nothing
    HOVER = "hover"  # the hover command
    PROBE = "probe"  # the hover command; still solve (not send) toward the setpoint to see the solver recover
    STEER = "steer"  # control toward the setpoint, no yaw-rate command (take-off climb)
    FLY = "fly"  # control toward the setpoint, yaw rate from the yaw error


@dataclass(frozen=True)
class Transition:
    """One row: in one of ``states``, when every condition of ``when`` holds, ``do`` and ``out``.

    ``reason``: why the state changes (the ``state`` event's detail); ``failsafe``: the failsafe kind
    recorded (``failsafes`` of the fly JSON and a ``failsafe`` event), or ``event``: a plain event kind;
    ``note``: that failsafe's or event's detail. ``say``: what the pilot is told (a ground station's
    STATUSTEXT, the terminal), at ``severity``; every failsafe is told (its ``say``, else its kind and
    note), an event only when it has a ``say``. Texts are templates over the fields of
    ``FlightSupervisor._fields``.
    """

    name: str
    states: frozenset[FlightState]
    when: tuple[When, ...]
    do: Do
    out: Out = Out.NEXT
    reason: str = ""
    failsafe: str = ""
    event: str = ""
    note: str = ""
    say: str = ""
    severity: Severity = Severity.WARNING


_S = FlightState
ANY = frozenset(_S)
FLYING = frozenset((_S.TAKING_OFF, _S.HOVERING, _S.MISSION))  # in the air, not on the way down
IN_AIR = FLYING | {_S.LANDING}
_LANDED, _TAKING_OFF, _LANDING = frozenset({_S.LANDED}), frozenset({_S.TAKING_OFF}), frozenset({_S.LANDING})
_HOVERING, _MISSION, _EMERGENCY = frozenset({_S.HOVERING}), frozenset({_S.MISSION}), frozenset({_S.EMERGENCY})
_W, _D, _O, _SEV = When, Do, Out, Severity
TAKEOFF_REASON = "take-off to {takeoff_alt:.2f} m"
_GCS_LOST = "no ground-station heartbeat for {com_dl_loss_t:g} s"
_POSITION_LOST = "no position fix, dead reckoning for {position_lost:.1f} s"

# Evaluated top to bottom, each period, against the current state: a row that changes the state
# hands over to the rows below it in the new state; the first row whose ``out`` is not NEXT ends the
# period. So earlier rows win: emergency, then a stop request, then the ground rules, the repeated
# land, link loss, low battery, the geofence, the ground station's and the offboard stream's loss,
# the position source's loss, the solver streak, and the rules of each flight state. Every state
# ends in an ALWAYS row. The per-state blocks are ordered TAKING_OFF, LANDING, MISSION, HOVERING: a
# HOVERING row that starts the mission or lands goes on to the last two rows (fly this period), not
# to the rows of the state it entered.
TRANSITIONS: tuple[Transition, ...] = (
    # any state
    Transition("state_back", ANY, (_W.STATE_BACK,), _D.CLEAR_LINK_LOSS, event="link", note="vehicle state is back",
               say="Vehicle state back", severity=_SEV.INFO),
    Transition("gcs_back", ANY, (_W.GCS_BACK,), _D.CLEAR_GCS_LOST, event="gcs", note="ground station back",
               say="Ground station back", severity=_SEV.INFO),
    Transition("offboard_back", ANY, (_W.OFFBOARD_BACK,), _D.CLEAR_OFFBOARD_LOSS, event="offboard",
               note="setpoint stream back", say="Offboard setpoints back", severity=_SEV.INFO),
    Transition("position_back", FLYING, (_W.POSITION_BACK,), _D.CLEAR_POSITION_LOST, event="position",
               note="position fixes back: holding (the mission does not resume)", say="Position back: holding",
               severity=_SEV.INFO),
    Transition("vehicle_emergency", ANY - {_S.EMERGENCY}, (_W.VEHICLE_EMERGENCY,), _D.EMERGENCY,
               reason="vehicle emergency", failsafe="emergency", note="vehicle reports emergency",
               say="Emergency: the vehicle reports its motors cut", severity=_SEV.EMERGENCY),
    # the kill: over once the vehicle shows its motors cut, or after the link's kill_confirm_s (the link goes on
    # sending the kill meanwhile: the AR.Drone's REF until its navdata shows it)
    Transition("kill_confirmed", _EMERGENCY, (_W.CUT_CONFIRMED,), _D.END, _O.IDLE),
    Transition("kill_unconfirmed", _EMERGENCY, (_W.CUT_WAIT_OVER,), _D.END, _O.IDLE, event="kill",
               note="no vehicle state showed the motors cut within {kill_confirm_s:g} s of the kill",
               say="Kill not confirmed by the vehicle", severity=_SEV.EMERGENCY),
    Transition("kill_wait", _EMERGENCY, (_W.ALWAYS,), _D.NOTHING, _O.IDLE),
    # before the link-loss rows: AT/commands often still get through when navdata is lost
    Transition("stop", FLYING, (_W.STOP,), _D.LAND,
               reason="{landing_reason}", failsafe="stop", note="{landing_reason}",
               say="Landing: {landing_reason}", severity=_SEV.NOTICE),
    Transition("landed_by_itself", _HOVERING | _MISSION, (_W.LANDED_BY_ITSELF,), _D.TOUCH_DOWN, _O.IDLE,
               reason="landed by itself", event="landed",
               note="the vehicle reports landed without a land command: it landed by itself",
               say="Landed by itself", severity=_SEV.WARNING),
    # on the ground (decide() runs after start(): LANDED without a pending take-off is after a flight)
    Transition("start_stop", _LANDED, (_W.START_PENDING, _W.STOP), _D.STAY_DOWN, _O.IDLE,
               event="stop", note="{landing_reason} before take-off: staying on the ground"),
    Transition("start_no_state_timeout", _LANDED,
               (_W.START_PENDING, _W.NO_STATE, _W.TAKEOFF_TIMED_OUT), _D.STAY_DOWN, _O.IDLE,
               failsafe="no_vehicle_state", note="no vehicle state for {takeoff_timeout:.0f} s",
               say="No vehicle state for {takeoff_timeout:.0f} s: not taking off"),
    Transition("start_no_state", _LANDED, (_W.START_PENDING, _W.NO_STATE), _D.NOTHING, _O.IDLE),
    Transition("start_refused", _LANDED, (_W.START_PENDING, _W.PREFLIGHT_REFUSED), _D.STAY_DOWN, _O.IDLE,
               failsafe="preflight", note="{preflight}: take-off refused", say="Preflight fail: {preflight}",
               severity=_SEV.CRITICAL),
    Transition("start_wait_timeout", _LANDED, (_W.START_PENDING, _W.PREFLIGHT_WAITING, _W.TAKEOFF_TIMED_OUT),
               _D.STAY_DOWN, _O.IDLE, failsafe="preflight",
               note="{preflight} after {takeoff_timeout:.0f} s: take-off refused", say="Preflight fail: {preflight}",
               severity=_SEV.CRITICAL),
    Transition("start_wait", _LANDED, (_W.START_PENDING, _W.PREFLIGHT_WAITING), _D.NOTHING, _O.IDLE),
    Transition("take_off", _LANDED, (_W.START_PENDING,), _D.TAKE_OFF, reason=TAKEOFF_REASON),
    Transition("auto_disarm", _LANDED, (_W.GCS_MODE, _W.DISARM_DUE), _D.DISARM,
               event="armed", note="disarmed: {disarm_reason}", say="Disarmed: {disarm_reason}",
               severity=_SEV.INFO),
    Transition("wait_for_gcs", _LANDED, (_W.GCS_MODE,), _D.WAIT, _O.IDLE),
    Transition("after_flight", _LANDED, (_W.ALWAYS,), _D.END, _O.IDLE),
    # a land is asked again until the vehicle confirms it (a lost REF, an unanswered NAV_LAND)
    Transition("land_repeat", _LANDING, (_W.LAND_REPEAT_DUE,), _D.REPEAT_LAND),
    # link loss: hover after link_timeout, land after land_timeout
    Transition("link_lost_land", FLYING, (_W.SILENT_LAND,), _D.LAND, _O.HOVER,
               reason="link lost", failsafe="link_lost_land", note="no vehicle state for {silent:.2f} s",
               say="No vehicle state for {silent:.1f} s: landing", severity=_SEV.CRITICAL),
    Transition("link_lost_hover", IN_AIR, (_W.SILENT_HOVER, _W.LINK_LOSS_NEW), _D.FLAG_LINK_LOSS,
               failsafe="link_lost_hover", note="no vehicle state for {silent:.2f} s",
               say="No vehicle state for {silent:.1f} s: hovering"),
    Transition("link_lost_give_up", _LANDING, (_W.SILENT_HOVER, _W.SILENT_GIVE_UP), _D.END,
               _O.HOVER, failsafe="link_lost_landing",
               note="no vehicle state for {silent:.2f} s while landing: the vehicle's own link-loss failsafe lands it",
               say="No vehicle state for {silent:.0f} s while landing: its own failsafe lands it",
               severity=_SEV.CRITICAL),
    Transition("link_silent", IN_AIR, (_W.SILENT_HOVER,), _D.NOTHING, _O.HOVER),
    Transition("low_battery", FLYING, (_W.LOW_BATTERY,), _D.LAND,
               reason="low battery", failsafe="low_battery", note="{battery:.0f} % < {low_battery_pct:.0f} %",
               say="Low battery {battery:.0f} % < {low_battery_pct:.0f} %: landing", severity=_SEV.CRITICAL),
    # the geofence: a breach, or a predicted one (the stopping point outside), holds or lands
    Transition("fence_land", FLYING, (_W.FENCE_BREACH, _W.FENCE_LAND), _D.FENCE_LAND,
               reason="geofence", failsafe="geofence_land", note="{fence}: landing",
               say="Geofence {fence}: landing", severity=_SEV.CRITICAL),
    Transition("fence_hold", FLYING, (_W.FENCE_BREACH,), _D.FENCE_HOLD,
               reason="geofence", failsafe="geofence_hold", note="{fence}: holding inside it",
               say="Geofence {fence}: holding"),
    # the ground station's heartbeat (COM_DL_LOSS_T) -> NAV_DLL_ACT
    Transition("gcs_lost_land", FLYING, (_W.GCS_LOST_NEW, _W.DLL_LAND), _D.GCS_LOST_LAND,
               reason="ground station lost", failsafe="gcs_lost_land", note=_GCS_LOST + ": landing",
               say="Ground station lost: landing", severity=_SEV.CRITICAL),
    Transition("gcs_lost_hold", FLYING, (_W.GCS_LOST_NEW, _W.DLL_HOLD), _D.GCS_LOST_HOLD,
               reason="ground station lost", failsafe="gcs_lost_hold", note=_GCS_LOST + ": holding",
               say="Ground station lost: holding"),
    Transition("gcs_lost_continue", FLYING, (_W.GCS_LOST_NEW,), _D.FLAG_GCS_LOST,
               failsafe="gcs_lost_continue", note=_GCS_LOST + ": going on", say="Ground station lost: going on"),
    # the offboard setpoint stream (COM_OF_LOSS_T): hold, then land after land_timeout
    Transition("offboard_loss_land", _HOVERING, (_W.OFFBOARD_LOSS_LONG,), _D.LAND,
               reason="offboard setpoints lost", failsafe="offboard_loss_land",
               note="no offboard setpoint for {offboard_lost:.1f} s: landing", say="Offboard lost: landing"),
    Transition("offboard_loss_hold", _HOVERING, (_W.OFFBOARD_LOSS_NEW,), _D.OFFBOARD_HOLD,
               failsafe="offboard_loss_hold", note="setpoint stream lost: holding", say="Offboard lost: holding"),
    # the position source (--position): the fusion dead reckoning for position_timeout holds on the estimate
    # (the mission stops), land_timeout more lands; not before the source's first fix since the take-off
    Transition("position_lost_land", FLYING, (_W.POSITION_LOST_LONG,), _D.LAND,
               reason="position lost", failsafe="position_lost_land", note=_POSITION_LOST + ": landing",
               say="Position lost {position_lost:.0f} s: landing", severity=_SEV.CRITICAL),
    Transition("position_lost_hold", FLYING, (_W.POSITION_LOST_NEW,), _D.POSITION_LOST_HOLD,
               reason="position lost", failsafe="position_lost_hold", note=_POSITION_LOST + ": holding",
               say="Position lost: holding"),
    # solver fallback streak: reported once when it begins, and when it ends
    Transition("streak_begins", IN_AIR, (_W.STREAK_BEGINS,), _D.FLAG_STREAK,
               failsafe="solver_fallback_streak", note="{fallbacks} fallbacks in a row: hover",
               say="Controller: {fallbacks} solver fallbacks in a row: hovering"),
    Transition("streak_ends", IN_AIR, (_W.STREAK_ENDED,), _D.CLEAR_STREAK,
               event="solver", note="solver recovered: control resumed", say="Controller recovered",
               severity=_SEV.INFO),
    # TAKING_OFF
    Transition("airborne", _TAKING_OFF, (_W.AIRBORNE,), _D.HOLD_HERE, _O.HOVER,
               reason="airborne at {z:.2f} m"),
    Transition("takeoff_timeout", _TAKING_OFF, (_W.TAKEOFF_TIMED_OUT,), _D.LAND, _O.HOVER,
               reason="take-off timeout", failsafe="takeoff_timeout",
               note="not airborne after {takeoff_timeout:.0f} s",
               say="Not airborne after {takeoff_timeout:.0f} s: landing"),
    Transition("firmware_climb", _TAKING_OFF, (_W.AUTONOMOUS_TAKEOFF,), _D.NOTHING, _O.HOVER),
    Transition("climb_streak", _TAKING_OFF, (_W.STREAK,), _D.CLIMB, _O.PROBE),
    Transition("climb", _TAKING_OFF, (_W.ALWAYS,), _D.CLIMB, _O.STEER),
    # LANDING (never over while the vehicle may be airborne: the land goes on, repeated above)
    Transition("touch_down", _LANDING, (_W.TOUCHED_DOWN,), _D.TOUCH_DOWN, _O.IDLE,
               reason="touch-down"),
    Transition("land_wait_over", _LANDING, (_W.LAND_WAIT_OVER, _W.LAND_WAIT_NEW), _D.FLAG_LAND_WAIT,
               event="land_wait", note="no touch-down {land_wait:g} s after the land command: still landing",
               say="No touch-down {land_wait:g} s after land: still landing"),
    Transition("land_wait_stop", _LANDING, (_W.LAND_WAIT_OVER, _W.STOP), _D.END, _O.HOVER,
               event="land_wait", note="closing {land_wait:g} s after the land command, touch-down not confirmed",
               say="Closing: touch-down not confirmed", severity=_SEV.CRITICAL),
    Transition("landing", _LANDING, (_W.ALWAYS,), _D.NOTHING, _O.HOVER),
    # MISSION (an uploaded mission advances on arrival, and ends holding unless it lands or returns)
    Transition("mission_progress", _MISSION, (_W.PLAN,), _D.ADVANCE_MISSION),
    Transition("mission_end_hold", _MISSION, (_W.MISSION_FINISHED, _W.MISSION_HOLDS), _D.HOLD_MISSION_END,
               reason="mission complete: holding at its last item"),
    Transition("mission_complete", _MISSION, (_W.MISSION_FINISHED,), _D.FINISH_MISSION, _O.HOVER,
               reason="mission complete"),
    # HOVERING (the mission starts once; after an interruption only the ground station restarts it)
    Transition("start_mission", _HOVERING, (_W.MISSION_PENDING, _W.SETTLED, _W.NO_STOP, _W.POSITION_READY),
               _D.START_MISSION, reason="mission {mission}"),
    Transition("no_mission", _HOVERING, (_W.NO_MISSION, _W.STANDALONE, _W.SETTLED), _D.LAND,
               reason="no mission"),
    # HOVERING, MISSION (and LANDING in the period a HOVERING row landed)
    Transition("hold_streak", _HOVERING | _MISSION | _LANDING, (_W.STREAK,), _D.NOTHING, _O.PROBE),
    Transition("fly", _HOVERING | _MISSION | _LANDING, (_W.ALWAYS,), _D.NOTHING, _O.FLY),
)


@dataclass(frozen=True)
class FailsafeDoc:
    """A failsafe as the README's table shows it: ``trigger`` (a template over ``FlightConfig``'s
    fields and the module's defaults), ``action``, and the failsafe kinds it records."""

    kinds: tuple[str, ...]
    trigger: str
    action: str

    def row(self, cfg: FlightConfig | None = None) -> tuple[str, str, str]:
        """(trigger, action, kinds) as the README table's cells."""
        c = cfg if cfg is not None else FlightConfig()
        fields = {**{k: v for k, v in asdict(c).items() if k != "geofence"},
                  "max_distance": c.geofence.max_distance, "max_altitude": c.geofence.max_altitude,
                  "com_of_loss_t": COM_OF_LOSS_T, "com_dl_loss_t": COM_DL_LOSS_T}
        trigger = self.trigger.format(**fields)
        return trigger, self.action, ", ".join(f"`{k}`" for k in self.kinds)


KILL_FAILSAFES = ("kill",)
"""The failsafe kinds recorded outside the table (:meth:`FlightSupervisor.kill`, a ground station's order)."""

# every failsafe kind of TRANSITIONS and KILL_FAILSAFES, in the order the README lists them
FAILSAFES: tuple[FailsafeDoc, ...] = (
    FailsafeDoc(("link_lost_hover",), "no vehicle state for `link_timeout` ({link_timeout:g} s)",
                "hover command (never a stale setpoint)"),
    FailsafeDoc(("link_lost_land",), "no vehicle state for `land_timeout` ({land_timeout:g} s)", "land"),
    FailsafeDoc(("link_lost_landing",), "no vehicle state while landing for `land_timeout` + `land_wait` "
                "({land_timeout:g} + {land_wait:g} s)", "stop waiting: the land command stands, the vehicle's "
                "own link-loss failsafe lands it"),
    FailsafeDoc(("solver_fallback_streak",), "`fallback_streak` ({fallback_streak}) consecutive solver fallbacks",
                "hover until the solver recovers"),
    FailsafeDoc(("low_battery",), "battery below `low_battery_pct` ({low_battery_pct:g} %) in the air", "land"),
    FailsafeDoc(("preflight",), "a pre-flight check fails at a start (battery below `min_battery_pct` "
                "({min_battery_pct:g} %), no fresh state, link, position source, geofence, emergency, flat trim)",
                "stay on the ground; to a ground station: DENIED + STATUSTEXT \"Preflight fail: ...\""),
    FailsafeDoc(("geofence_hold", "geofence_land"), "outside the geofence (`max_distance` {max_distance:g} m, "
                "`max_altitude` {max_altitude:g} m, uploaded zones), or the stopping point is",
                "`[geofence] action`: hold at the nearest point inside, or land"),
    FailsafeDoc(("stop",), "Ctrl-C / SIGTERM / SIGHUP, an error in the loop or a helper thread",
                "land, then exit cleanly (before take-off: stay on the ground)"),
    FailsafeDoc(("takeoff_timeout",), "not airborne `takeoff_timeout` ({takeoff_timeout:g} s) after take-off",
                "land"),
    FailsafeDoc(("no_vehicle_state",), "no vehicle state for `takeoff_timeout` ({takeoff_timeout:g} s) before take-off",
                "stay on the ground, exit"),
    FailsafeDoc(("emergency",), "the vehicle reports an emergency (motors cut)", "EMERGENCY: send nothing, exit"),
    FailsafeDoc(("kill",), "a ground station's kill: ARM_DISARM with 21196, DO_FLIGHTTERMINATION",
                "motors stopped through the link (EMERGENCY), exit"),
    FailsafeDoc(("offboard_loss_hold", "offboard_loss_land"),
                "offboard setpoint stream lost for COM_OF_LOSS_T ({com_of_loss_t:g} s, `--gcs`)",
                "hold, then land after `land_timeout`"),
    FailsafeDoc(tuple(f"gcs_lost_{a}" for a in DLL_ACTIONS),
                "GCS heartbeat lost for COM_DL_LOSS_T ({com_dl_loss_t:g} s, `--gcs`)",
                "NAV_DLL_ACT: " + ", ".join(f"{i} {a}" + (" (default)" if i == NAV_DLL_ACT else "")
                                            for i, a in enumerate(DLL_ACTIONS))),
    FailsafeDoc(("position_lost_hold", "position_lost_land"),
                "with `--position`: dead reckoning (no fix) for `position_timeout` ({position_timeout:g} s) in "
                "the air, once the source had a fix since take-off; or no fix at all for as long after the climb",
                "hold on the estimate (the mission stops), land after `land_timeout` more; fixes back: hold on"),
)


class FlightSupervisor(Reference):
    """Decides each iteration; also the loop's setpoint source (``Reference``).

    What the pilot must be told (every failsafe, every refusal, with a :class:`Severity`) goes to each
    of :attr:`listeners` as ``(severity, text)``: the ground-station bridge sends it as STATUSTEXT, ``fly``
    prints it on the terminal; the same text is in the flight's events. The ground-station bridge
    sets :attr:`offboard_stale`, :attr:`gcs_lost` and :attr:`dll_action` before each period: the
    rows of :data:`TRANSITIONS` act on them.
    """

    def __init__(self, cfg: FlightConfig, mission: MissionReference | None, autonomous_takeoff: bool,
                 gcs_mode: bool = False, kill_confirm_s: float = 0.0) -> None:
        self.cfg = cfg
        self.mission = mission
        self.autonomous_takeoff = autonomous_takeoff
        self.kill_confirm_s = kill_confirm_s
        """[s] after a kill, how long to wait for a vehicle state showing the motors cut (the link's
        ``kill_confirm_s``; 0: the flight ends in the next period)."""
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
        self.geofence: Geofence = cfg.geofence
        """The geofence in force: ``[geofence]`` of flight.toml plus the zones a ground station uploaded."""
        self.listeners: list[Callable[[Severity, str], None]] = []
        self.position_check: Callable[[], tuple[bool, str]] | None = None
        """With ``--position``: (healthy, why) of the position source, for the pre-flight checks."""
        # set by the ground-station bridge each period (the rows act on them)
        self.offboard_stale = False  # the offboard setpoint stream is older than COM_OF_LOSS_T
        self.gcs_lost = False  # no ground-station heartbeat for COM_DL_LOSS_T
        self.dll_action = NAV_DLL_ACT  # NAV_DLL_ACT: what a GCS loss does
        self.com_dl_loss_t = COM_DL_LOSS_T
        # set by fly each period with --position (the rows act on them)
        self.position_fixes = 0  # the position fixes the source delivered so far
        self.dead_reckoning = False  # the position fusion is dead reckoning (PositionFusion.in_dropout)
        self.position_estimate: Callable[[], tuple[float, float, float] | None] | None = None
        """With ``--position``: the fused (while dead reckoning: dead-reckoned) position [m], before the estimate
        has started the source's last fix, None before a first fix: where the vehicle is for the pre-flight
        geofence check, the holds, the geofence and the mission (:meth:`here`)."""
        self._loop: Loop | None = None
        self._fallbacks_in_row = 0
        self._link_hover = False
        self.done = False
        self._streak_reported = False
        self._start_pending = False  # take off once a fresh vehicle state passes the pre-flight checks
        self.fired: tuple[str, ...] = ()  # the names of the rows that fired in the last period
        self._mission_started = False  # the mission starts once; after an interruption only the GCS resumes it
        self._meas_t = -math.inf  # when the last vehicle state arrived
        self._landed_since: float | None = None  # the first of the vehicle states in a row that say landed
        self._checks: tuple[float, tuple[Check, ...]] | None = None  # this period's pre-flight checks
        self._disarm_at: float | None = None  # auto-disarm then (after touch-down; after an arm without take-off)
        self._disarm_reason = ""
        self._land_sent_t = -math.inf  # the last land command
        self._land_wait_told = False
        self._fence_breach: str | None = None  # this period: the fence broken (or about to be), None: inside
        self._fence_told = False  # a breach is reported (until FENCE_CLEAR_S without one)
        self._fence_clear_since = 0.0
        self._setpoint_fenced = False  # an offboard setpoint was held at the fence (reported once)
        self._setpoint_refused: FlightState | None = None  # setpoints refused in this state were told
        self._gcs_lost_acted = False
        self._offboard_lost_since: float | None = None
        self._fixes_at_takeoff = 0  # position_fixes at the last take-off: a loss counts after a fix since
        self._position_lost_since: float | None = None  # dead reckoning since then (after a fix since take-off)
        self._position_lost_acted = False  # the loss was acted on (held), until the fixes are back
        self._action_error = ""  # the last flight action's failure

    # Reference interface: the loop asks for the setpoint of the current mode
    def at(self, t: float) -> Setpoint:
        if self.state == FlightState.MISSION and self.mission is not None:
            return self._fenced(self.mission.at(t))
        if self.hold is not None:
            return self._fenced(Setpoint(round(t * 1e6), self.hold.x, self.hold.y, self.hold.z, self.hold.yaw))
        return Setpoint(round(t * 1e6), 0.0, 0.0, self.takeoff_alt)

    def _fenced(self, sp: Setpoint) -> Setpoint:
        """``sp`` moved inside the geofence (FENCE_MARGIN to spare), when it is not."""
        fence = self.geofence
        if not fence.enabled:
            return sp
        p, moved = fence.limit((sp.x, sp.y, sp.z), FENCE_MARGIN)
        return sp if moved is None else Setpoint(sp.t_us, p[0], p[1], p[2], sp.yaw)

    def attach(self, loop: Loop) -> None:
        self._loop = loop

    def _event(self, kind: str, detail: str = "") -> None:
        if self._loop is not None:
            self._loop.event(kind, detail)

    def _notify(self, severity: Severity, text: str) -> None:
        for listener in self.listeners:
            listener(severity, text)

    def transition(self, t: float, new: FlightState, why: str = "") -> None:
        if new == self.state:
            return
        self._event("state", f"{self.state.value} -> {new.value}" + (f" ({why})" if why else ""))
        if self.state == FlightState.MISSION and isinstance(self.mission, PlanReference):
            self.mission.pause()  # a mission left (hold, land, setpoint) resumes at its current item
        self.state = new
        self.state_since = t

    def request_stop(self, why: str = "stop requested") -> None:
        """End the flight: land (before take-off: stay down). A second request changes nothing."""
        if not self.stop_requested:
            self.landing_reason = why
        self.stop_requested = True

    def observe_result(self, fallbacks: int) -> None:
        self._fallbacks_in_row = self._fallbacks_in_row + 1 if fallbacks else 0

    def _land(self, t: float, why: str) -> None:
        if self.state in (FlightState.LANDING, FlightState.LANDED, FlightState.EMERGENCY):
            return
        self._action("land")
        self._land_sent_t = t
        self._land_wait_told = False
        self.offboard = False  # a landing ends offboard control (no offboard-loss failsafe after it)
        self._offboard_lost_since = None
        self.transition(t, FlightState.LANDING, why)

    def _failsafe(self, t: float, kind: str, detail: str, severity: Severity = Severity.WARNING,
                  say: str = "") -> None:
        self.failsafes.append(kind)
        self._event("failsafe", f"{kind}: {detail}")
        self._notify(severity, say or f"{kind}: {detail}")

    def _refused(self, what: str, why: str) -> str:
        """A ground station's request refused: logged, told, and ``why`` returned (the ACK is DENIED)."""
        self._event("refused", f"{what}: {why}")
        preflight = why.startswith("Preflight fail")
        self._notify(Severity.CRITICAL if preflight else Severity.WARNING,
                     why if preflight else f"{what} refused: {why}")
        return why

    def start(self, t: float) -> None:
        """Begin the flight: take off now, or in GCS mode wait on the ground for the ground station."""
        self.last_fresh_t = t
        self.last_state_t = t
        self.state_since = t
        if self.stop_requested:  # Ctrl-C while the link was opening: never spin the motors up
            self._event("stop", f"{self.landing_reason} before take-off: staying on the ground")
            self.done = True
            return
        if self.gcs_mode:
            self._event("gcs", "waiting on the ground, disarmed, for the ground station")
            return
        self._start_pending = True  # take off once a fresh state passes the pre-flight checks

    def _action(self, name: FlightAction) -> bool:
        """A link flight action that never raises into the loop; False (and an event) if it failed."""
        if self._loop is None:
            return True
        link = self._loop.transport
        act = {"arm": link.arm, "takeoff": link.takeoff, "land": link.land, "emergency": link.emergency}[name]
        try:
            act()
            return True
        except Exception as exc:  # noqa: BLE001 - a failed action is a failsafe matter, not a crash
            self._event("action_error", f"{name}: {type(exc).__name__}: {exc}")
            self._action_error = f"{type(exc).__name__}: {exc}"
            return False

    def _takeoff(self, t: float, why: str) -> None:
        self._action("arm")
        self._action("takeoff")
        self._disarm_at = None
        self._fixes_at_takeoff = self.position_fixes  # a loss counts from the first fix since this take-off
        self._position_lost_since = None
        self._position_lost_acted = False
        self.transition(t, FlightState.TAKING_OFF, why)

    # -- pre-flight checks ----------------------------------------------------------------------------
    def preflight(self, t: float) -> tuple[Check, ...]:
        """The pre-flight checks (:mod:`flightctl.runtime.preflight`) against what is known at ``t``."""
        cached = self._checks
        if cached is not None and cached[0] == t:
            return cached[1]
        link = self._loop.transport if self._loop is not None else None
        m = self.last_meas
        checks = run_checks(PreflightInputs(
            state=m, state_age=t - self._meas_t if m is not None else math.inf,
            link_open=link is not None and link.is_open, link_lost=link is not None and link.link_lost,
            position=self.position_check() if self.position_check is not None else None,
            geofence=self.geofence, flat_trim=link.flat_trim if link is not None else None,
            in_emergency=self.state == FlightState.EMERGENCY, min_battery_pct=self.cfg.min_battery_pct,
            max_state_age=max(self.cfg.link_timeout, 0.05), here=self.here(m) if m is not None else None))
        self._checks = (t, checks)
        return checks

    def can_start(self, t: float) -> str:
        """"" when every pre-flight check passes at ``t``, else the refusal ("Preflight fail: ...")."""
        bad = first_failure(self.preflight(t))
        return "" if bad is None else bad.text

    # -- ground-station requests (flightctl.gcs.bridge applies GcsFace requests through these) --------
    def _stopping(self) -> str:
        """Why nothing may start any more ("" while the flight goes on): a stop was requested."""
        return f"stopping ({self.landing_reason})" if self.stop_requested else ""

    def gcs_arm(self, t: float, arm: bool) -> str:
        """Arm/disarm; returns "" when done or the reason it was refused (logged and told)."""
        if arm:
            if self.state == FlightState.EMERGENCY:
                return self._refused("Arm", "emergency")
            if self._stopping():
                return self._refused("Arm", self._stopping())
            if self.state == FlightState.LANDED:
                why = self.can_start(t)
                if why:
                    return self._refused("Arm", why)
            if not self.armed:
                self.armed = True
                self._event("armed", "armed by the ground station")
            if self.state == FlightState.LANDED:  # disarmed again unless a take-off follows (COM_DISARM_PRFLT)
                self._disarm_at = t + self.cfg.arm_timeout
                self._disarm_reason = f"no take-off {self.cfg.arm_timeout:g} s after arming"
            return ""
        if self.state not in (FlightState.LANDED,):
            return self._refused("Disarm", "in the air (land first, or kill)")
        if self.armed:
            self.armed = False
            self._disarm_at = None
            self._event("armed", "disarmed by the ground station")
        return ""

    def kill(self, t: float, who: str) -> str:
        """Stop the motors now, wherever the vehicle is (the link's ``emergency()``): "" once the link has
        been told, else why not. The flight state becomes EMERGENCY; the log says who killed it."""
        if not self._action("emergency"):
            return self._refused("Kill", f"the link did not take it ({self._action_error})")
        self._failsafe(t, "kill", f"motors stopped by {who}", Severity.EMERGENCY, f"Kill: motors stopped by {who}")
        self.armed = False
        self._disarm_at = None
        self.transition(t, FlightState.EMERGENCY, f"kill by {who}")
        return ""

    def gcs_takeoff(self, t: float, altitude: float | None) -> str:
        """Take off to ``altitude`` [m] (None: the configured one). Taking off or hovering, a new
        altitude is flown (inside the geofence); "" or why not."""
        if self._stopping():
            return self._refused("Takeoff", self._stopping())
        if not self.armed:
            return self._refused("Takeoff", "not armed")
        if self.state != FlightState.LANDED:
            if self.state in (FlightState.TAKING_OFF, FlightState.HOVERING):
                if altitude is not None:
                    self.takeoff_alt = altitude
                    if self.state == FlightState.HOVERING and self.hold is not None:
                        self.hold = self._fenced(Setpoint(round(t * 1e6), self.hold.x, self.hold.y, altitude,
                                                          self.hold.yaw))
                return ""
            return self._refused("Takeoff", f"busy ({self.state.value})")
        why = self.can_start(t)
        if why:
            return self._refused("Takeoff", why)
        self.takeoff_alt = self.cfg.takeoff_altitude if altitude is None else altitude
        self.hold = None
        self._takeoff(t, TAKEOFF_REASON.format(takeoff_alt=self.takeoff_alt))
        return ""

    def start_mission(self, t: float, why: str) -> None:
        """Start (or, from the ground station, restart) the mission: a TOML mission from its first leg,
        an uploaded one (:class:`PlanReference`) from its current item."""
        assert self.mission is not None
        self.mission.t0 = t
        if isinstance(self.mission, PlanReference):
            m = self.last_meas
            pos = self.here(m) if m is not None else (0.0, 0.0, self.takeoff_alt)
            yaw = self.hold.yaw if self.hold is not None else (m.attitude[2] if m is not None else 0.0)
            self.mission.start(t, pos, yaw)
        self._mission_started = True
        self.offboard = False
        self._offboard_lost_since = None
        self.transition(t, FlightState.MISSION, why)

    def gcs_start_mission(self, t: float) -> str:
        """AUTO.MISSION / MISSION_START: fly the mission; "" or why not. Hovering: now (an uploaded one
        from its current item). On the ground, armed: take off (to the altitude of a first NAV_TAKEOFF,
        else the configured one), then start once airborne and settled, like a TOML mission. The
        pre-flight checks run first, in the air too."""
        if self.mission is None:
            return self._refused("Mission", "no mission")
        if self.state == FlightState.MISSION:
            return ""
        if self._stopping():
            return self._refused("Mission", self._stopping())
        if self.state not in (FlightState.HOVERING, FlightState.TAKING_OFF, FlightState.LANDED):
            return self._refused("Mission", f"busy ({self.state.value})")
        if self.state == FlightState.LANDED and not self.armed:
            return self._refused("Mission", "not armed")
        why = self.can_start(t)
        if why:
            return self._refused("Mission", why)
        if self.state == FlightState.HOVERING:
            self.start_mission(t, "mission started by the ground station")
        elif self.state == FlightState.TAKING_OFF:
            self._mission_started = False  # starts once airborne and settled
        else:
            alt = self.mission.takes_off_to if isinstance(self.mission, PlanReference) else None
            self.takeoff_alt = alt if alt is not None else self.cfg.takeoff_altitude
            self.hold = None
            self._mission_started = False
            self._takeoff(t, TAKEOFF_REASON.format(takeoff_alt=self.takeoff_alt) + " for the mission")
        return ""

    def gcs_set_mission(self, t: float, plan: PlanReference) -> str:
        """An uploaded mission replaces the current one (never while it is flown); it waits for
        AUTO.MISSION."""
        if self.state == FlightState.MISSION:
            return self._refused("Mission", "flying a mission")
        self.mission = plan
        self._mission_started = True  # an uploaded mission never starts by itself
        self._event("mission", f"uploaded by the ground station: {len(plan.steps)} items")
        return ""

    def gcs_clear_mission(self, t: float) -> str:
        if self.state == FlightState.MISSION:
            return self._refused("Mission clear", "flying a mission")
        if self.mission is not None:
            self.mission = None
            self._event("mission", "cleared by the ground station")
        return ""

    def gcs_set_fence(self, t: float, zones: tuple[Zone, ...]) -> str:
        """A ground station's fence zones (MAV_MISSION_TYPE_FENCE) replace the uploaded ones; the
        ``[geofence]`` limits stay."""
        self.geofence = self.geofence.with_zones(zones)
        self._checks = None
        self._event("geofence", f"{len(zones)} zones from the ground station: {self.geofence.describe()}")
        return ""

    def gcs_set_current(self, t: float, seq: int) -> str:
        """MISSION_SET_CURRENT: the uploaded mission goes on from item ``seq`` (at once in MISSION)."""
        plan = self.mission
        if not isinstance(plan, PlanReference):
            return self._refused("Set current item", "only an uploaded mission can jump to an item")
        index = plan.index_of(seq)
        if index is None:
            return self._refused("Set current item", f"no item {seq}")
        m = self.last_meas
        plan.set_current(index, t, self.here(m) if m is not None else (0.0, 0.0, self.takeoff_alt))
        self._event("mission", f"current item {seq}")
        return ""

    def gcs_land(self, t: float) -> None:
        self._land(t, "ground station")

    def gcs_setpoint(self, t: float, sp: Setpoint) -> str:
        """Offboard position setpoint: moves the hold point (interrupts a mission). A setpoint outside
        the geofence is held at the fence, and that is told once (until a setpoint inside comes)."""
        if self.state not in (FlightState.HOVERING, FlightState.MISSION):
            why = f"setpoint ignored in {self.state.value}"
            if self._setpoint_refused != self.state:  # told once per state, not once per setpoint of a stream
                self._setpoint_refused = self.state
                return self._refused("Setpoint", why)
            return why
        self._setpoint_refused = None
        if self.state == FlightState.MISSION:
            self.transition(t, FlightState.HOVERING, "mission interrupted by the ground station")
        fenced = self._fenced(sp)
        if fenced is not sp:
            if not self._setpoint_fenced:
                self._setpoint_fenced = True
                where = self.geofence.breach((sp.x, sp.y, sp.z), FENCE_MARGIN) or "geofence"
                text = (f"setpoint ({sp.x:+.1f}, {sp.y:+.1f}, {sp.z:+.1f}) m outside the geofence ({where}): "
                        f"held at ({fenced.x:+.1f}, {fenced.y:+.1f}, {fenced.z:+.1f}) m")
                self._event("geofence", text)
                self._notify(Severity.WARNING, f"Setpoint held at the geofence ({where})")
        else:
            self._setpoint_fenced = False
        self.hold = fenced
        self.offboard = True
        self._offboard_lost_since = None
        return ""

    def here(self, m: VehicleState) -> tuple[float, float, float]:
        """Where the vehicle is [m], in the frame of its setpoints, its geofence and its mission: with a position
        source (``--position``) the fused estimate (dead-reckoned through a dropout), else, and until that
        estimate has started, ``m``'s position (the link's: on the AR.Drone its odometry from the take-off)."""
        if self.position_estimate is not None:
            p = self.position_estimate()
            if p is not None:
                return p
        return m.position

    def gcs_hold(self, t: float, why: str) -> None:
        """Hold where the vehicle can stop (offboard loss, a loiter request, a ground-station loss). In the air,
        the mission does not start or resume by itself after it (one asked for during the climb: the climb ends
        in a hover); a ground station may start it."""
        m = self.last_meas
        if self.state in FLYING:
            self._mission_started = True
        if self.state == FlightState.MISSION:
            self.transition(t, FlightState.HOVERING, why)
        if m is not None and self.state == FlightState.HOVERING:
            # where it can stop (braking at FENCE_DECEL), not where the request found it: no overshoot
            # and return; inside the geofence
            (px, py, pz), (vx, vy, _) = self.here(m), m.velocity
            stop = Setpoint(round(t * 1e6), px + vx * abs(vx) / (2.0 * FENCE_DECEL),
                            py + vy * abs(vy) / (2.0 * FENCE_DECEL), max(pz, 0.3), m.attitude[2])
            self.hold = self._fenced(stop)
        self.offboard = False
        self._offboard_lost_since = None

    def decide(self, t: float, meas: VehicleState | None) -> Decision:
        """This period's decision: the first row of :data:`TRANSITIONS` that ends it (see there)."""
        if self.last_state_t is not None:
            self.time_in_state[self.state.value] += t - self.last_state_t
        self.last_state_t = t
        self._checks = None  # the pre-flight checks are run again with this period's state
        if meas is not None:
            self.last_fresh_t = t
            self._meas_t = t
            self.last_meas = meas
            if not meas.landed:
                self._landed_since = None
            elif self._landed_since is None:
                self._landed_since = t
            if self.state in IN_AIR:
                self._watch_fence(t, meas)
        # a position loss, counted in HOVERING and MISSION only (a climb is the vehicle's own, a landing goes
        # on): dead reckoning once the source had a fix since the take-off (tags:// sees none on the ground:
        # its first fix comes in the climb), or a source that has given none since the take-off (a camera
        # over no tag, a mocap that never sees the body)
        fixed = self.position_fixes > self._fixes_at_takeoff
        hovering = self.state in (_S.HOVERING, _S.MISSION)
        never = self.position_check is not None and not fixed
        if hovering and ((self.dead_reckoning and fixed) or never):
            if self._position_lost_since is None:
                self._position_lost_since = t
        else:
            self._position_lost_since = None
        return self._run(_Period(t, meas, t - self.last_fresh_t), _ROWS_AFTER[self.state, -1], [])

    def _watch_fence(self, t: float, m: VehicleState) -> None:
        """This period's breach (or predicted breach); a reported one is forgotten after FENCE_CLEAR_S
        without one."""
        fence = self.geofence
        if not fence.enabled:
            self._fence_breach = None
            return
        here = self.here(m)
        self._fence_breach = fence.breach(here) or fence.predicted_breach(here, m.velocity, FENCE_DECEL)
        if self._fence_breach is not None:
            self._fence_clear_since = t
        elif self._fence_told and t - self._fence_clear_since >= FENCE_CLEAR_S:
            self._fence_told = False

    def _run(self, now: _Period, rows: tuple[_Compiled, ...], fired: list[str]) -> Decision:
        """Try ``rows`` (of the current state) in order; see :data:`TRANSITIONS`."""
        state = self.state
        for index, row, tests, action in rows:
            for test in tests:
                if not test(self, now):
                    break
            else:
                fired.append(row.name)
                if row.failsafe:
                    self._failsafe(now.t, row.failsafe, self._text(row.note, now), row.severity,
                                   self._text(row.say, now))
                elif row.event:
                    self._event(row.event, self._text(row.note, now))
                    if row.say:
                        self._notify(row.severity, self._text(row.say, now))
                action(self, now.t, self._text(row.reason, now) if row.reason else "")
                if row.out is not _NEXT:
                    self.fired = tuple(fired)
                    return self._decision(row.out, now.t)
                if self.state is not state:  # go on with the rows below this one, in the new state
                    return self._run(now, _ROWS_AFTER[self.state, index], fired)
        raise AssertionError(f"no transition ends the period in {self.state.value}")  # every state has one

    def _decision(self, out: Out, t: float) -> Decision:
        if out is Out.IDLE:
            return Decision("idle")
        if out is Out.HOVER:
            return Decision("hover")
        sp = self.at(t)
        if out is Out.PROBE:
            return Decision("hover", sp, probe=True)  # keep solving (not sending) to see it recover
        if out is Out.STEER:
            return Decision("control", sp)
        cfg = self.cfg
        m = self.last_meas
        yaw_rate = 0.0
        if m is not None:
            err = wrap_pi(sp.yaw - m.attitude[2])
            # np.clip's value without its call per period (nan stays nan, a bound is returned as is)
            yaw_rate = float(min(max(cfg.yaw_gain * err, -cfg.yaw_rate_max), cfg.yaw_rate_max))
        return Decision("control", sp, yaw_rate)

    def _fields(self, now: _Period) -> dict[str, object]:
        """What the texts of a row may name."""
        cfg, m = self.cfg, self.last_meas
        bad = first_failure(self.preflight(now.t)) if self._start_pending else None
        return {
            "silent": now.silent,
            "battery": now.meas.battery_pct if now.meas is not None else math.nan,
            "low_battery_pct": cfg.low_battery_pct,
            "takeoff_timeout": cfg.takeoff_timeout,
            "takeoff_alt": self.takeoff_alt,
            "fallbacks": self._fallbacks_in_row,
            "z": m.position[2] if m is not None else math.nan,
            "landing_reason": self.landing_reason,
            "mission": self.mission.name if self.mission is not None else "",
            "preflight": bad.detail if bad is not None else "",
            "disarm_reason": self._disarm_reason,
            "land_wait": cfg.land_wait,
            "fence": self._fence_breach or "",
            "com_dl_loss_t": self.com_dl_loss_t,
            "offboard_lost": now.t - self._offboard_lost_since if self._offboard_lost_since is not None else 0.0,
            "position_lost": now.t - self._position_lost_since if self._position_lost_since is not None else 0.0,
            "kill_confirm_s": self.kill_confirm_s,
        }

    def _text(self, template: str, now: _Period) -> str:
        return template.format(**self._fields(now)) if "{" in template else template

    # -- the table's actions: (t, reason) ------------------------------------------------------------
    def _do_nothing(self, t: float, why: str) -> None:
        pass

    def _do_clear_link_loss(self, t: float, why: str) -> None:
        self._link_hover = False

    def _do_emergency(self, t: float, why: str) -> None:
        self.armed = False
        self.transition(t, FlightState.EMERGENCY, why)

    def _do_end(self, t: float, why: str) -> None:
        self.done = True

    def _do_stay_down(self, t: float, why: str) -> None:
        self._start_pending = False
        self.done = True

    def _do_take_off(self, t: float, why: str) -> None:
        self._start_pending = False
        self._takeoff(t, why)

    def _do_disarm(self, t: float, why: str) -> None:
        self.armed = False  # auto-disarm after touch-down, or after an arm with no take-off, like PX4
        self._disarm_at = None

    def _do_wait(self, t: float, why: str) -> None:
        self.done = self.stop_requested

    def _do_land(self, t: float, why: str) -> None:
        self._land(t, why)

    def _do_repeat_land(self, t: float, why: str) -> None:
        self._action("land")
        self._land_sent_t = t

    def _do_flag_link_loss(self, t: float, why: str) -> None:
        self._link_hover = True

    def _do_flag_land_wait(self, t: float, why: str) -> None:
        self._land_wait_told = True

    def _do_fence_hold(self, t: float, why: str) -> None:
        m = self.last_meas
        assert m is not None  # a breach is seen in a vehicle state
        self._fence_told = True
        p, _ = self.geofence.limit(self.here(m), FENCE_MARGIN)
        self.hold = Setpoint(round(t * 1e6), p[0], p[1], max(p[2], 0.3), m.attitude[2])
        self.offboard = False
        self._offboard_lost_since = None
        self.transition(t, FlightState.HOVERING, why)

    def _do_fence_land(self, t: float, why: str) -> None:
        self._fence_told = True
        self._land(t, why)

    def _do_gcs_lost_hold(self, t: float, why: str) -> None:
        self._gcs_lost_acted = True
        lost_since, following = self._offboard_lost_since, self.offboard
        self.gcs_hold(t, why)
        if lost_since is not None:  # an offboard loss's landing stays due: the more severe of the two actions
            self.offboard, self._offboard_lost_since = following, lost_since

    def _do_gcs_lost_land(self, t: float, why: str) -> None:
        self._gcs_lost_acted = True
        self._land(t, why)

    def _do_flag_gcs_lost(self, t: float, why: str) -> None:
        self._gcs_lost_acted = True

    def _do_clear_gcs_lost(self, t: float, why: str) -> None:
        self._gcs_lost_acted = False

    def _do_offboard_hold(self, t: float, why: str) -> None:
        self.gcs_hold(t, "offboard setpoint stream lost")
        self.offboard = True  # still following the stream once it is back (cleared by a land)
        self._offboard_lost_since = t

    def _do_clear_offboard_loss(self, t: float, why: str) -> None:
        self._offboard_lost_since = None

    def _do_position_lost_hold(self, t: float, why: str) -> None:
        """Hold where the vehicle can stop, on the (dead-reckoned) estimate; the mission does not start or
        resume by itself after it (a ground station may start it again once the fixes are back)."""
        self._position_lost_acted = True
        self._mission_started = True
        m = self.last_meas
        if m is not None:
            px, py, pz = self.here(m)
            vx, vy, _ = m.velocity
            # taking off: the climb goes on to the take-off altitude (the altimeter is the vehicle's own)
            z = self.takeoff_alt if self.state == FlightState.TAKING_OFF else max(pz, 0.3)
            self.hold = self._fenced(Setpoint(round(t * 1e6), px + vx * abs(vx) / (2.0 * FENCE_DECEL),
                                              py + vy * abs(vy) / (2.0 * FENCE_DECEL), z, m.attitude[2]))
        self.offboard = False
        self._offboard_lost_since = None
        self.transition(t, FlightState.HOVERING, why)

    def _do_clear_position_lost(self, t: float, why: str) -> None:
        """The fixes are back: no landing; the hold goes on where the vehicle now is by the fixes (the hold
        was set on dead reckoning, which a first fix may move by the map's offset)."""
        self._position_lost_acted = False
        m = self.last_meas
        if self.position_estimate is not None and m is not None and self.hold is not None:
            px, py, _ = self.here(m)
            self.hold = self._fenced(Setpoint(round(t * 1e6), px, py, self.hold.z, self.hold.yaw))

    def _do_flag_streak(self, t: float, why: str) -> None:
        self._streak_reported = True

    def _do_clear_streak(self, t: float, why: str) -> None:
        self._streak_reported = False

    def _do_hold_here(self, t: float, why: str) -> None:
        m = self.last_meas
        assert m is not None  # AIRBORNE needs a vehicle state
        px, py, _ = self.here(m)
        self.hold = Setpoint(round(t * 1e6), px, py, self.takeoff_alt)
        self.transition(t, FlightState.HOVERING, why)

    def _do_climb(self, t: float, why: str) -> None:
        self.hold = Setpoint(round(t * 1e6), 0.0, 0.0, self.takeoff_alt)

    def _do_start_mission(self, t: float, why: str) -> None:
        self.start_mission(t, why)

    def _do_advance_mission(self, t: float, why: str) -> None:
        m = self.last_meas
        if isinstance(self.mission, PlanReference) and m is not None:
            self.mission.update(t, self.here(m), m.velocity)

    def _do_hold_mission_end(self, t: float, why: str) -> None:
        assert self.mission is not None
        self.hold = self.mission.at(t)
        self.transition(t, FlightState.HOVERING, why)

    def _do_finish_mission(self, t: float, why: str) -> None:
        assert self.mission is not None
        self.hold = self.mission.at(t)
        self._land(t, why)

    def _do_touch_down(self, t: float, why: str) -> None:
        self.transition(t, FlightState.LANDED, why)
        self._disarm_at = t + self.cfg.land_disarm
        self._disarm_reason = f"{self.cfg.land_disarm:g} s after touch-down"
        self.done = not self.gcs_mode or self.stop_requested


class _Period(NamedTuple):
    """What the conditions of one period see besides the supervisor: the time, this period's vehicle
    state (None: none arrived) and the time since the last one."""

    t: float
    meas: VehicleState | None
    silent: float


def _airborne(s: FlightSupervisor, p: _Period) -> bool:
    m = s.last_meas
    return m is not None and m.flying and not m.landed and m.position[2] >= 0.7 * min(s.takeoff_alt, 1.0)


def _mission_finished(s: FlightSupervisor, p: _Period) -> bool:
    assert s.mission is not None  # MISSION is entered with a mission only
    return p.t >= s.mission.finished_at


def _preflight_refused(s: FlightSupervisor, p: _Period) -> bool:
    bad = first_failure(s.preflight(p.t))
    return bad is not None and not bad.transient


def _preflight_waiting(s: FlightSupervisor, p: _Period) -> bool:
    return first_failure(s.preflight(p.t)) is not None


def _land_repeat_due(s: FlightSupervisor, p: _Period) -> bool:
    m = s.last_meas
    return p.t - s._land_sent_t >= LAND_REPEAT_S and not (m is not None and m.landed)


_CONDITIONS: dict[When, Callable[[FlightSupervisor, _Period], bool]] = {
    When.ALWAYS: lambda s, p: True,
    When.STATE_BACK: lambda s, p: p.meas is not None and s._link_hover,
    When.VEHICLE_EMERGENCY: lambda s, p: p.meas is not None and p.meas.emergency,
    When.CUT_CONFIRMED: lambda s, p: s.kill_confirm_s <= 0.0 or (
        s.last_meas is not None and s._meas_t > s.state_since and (s.last_meas.emergency or not s.last_meas.flying)),
    When.CUT_WAIT_OVER: lambda s, p: p.t - s.state_since >= s.kill_confirm_s,
    When.STOP: lambda s, p: s.stop_requested,
    When.NO_STOP: lambda s, p: not s.stop_requested,
    When.START_PENDING: lambda s, p: s._start_pending,
    When.NO_STATE: lambda s, p: p.meas is None,
    When.PREFLIGHT_REFUSED: _preflight_refused,
    When.PREFLIGHT_WAITING: _preflight_waiting,
    When.TAKEOFF_TIMED_OUT: lambda s, p: p.t - s.state_since > s.cfg.takeoff_timeout,
    When.LOW_BATTERY: lambda s, p: p.meas is not None and p.meas.battery_pct < s.cfg.low_battery_pct,
    When.GCS_MODE: lambda s, p: s.gcs_mode,
    When.STANDALONE: lambda s, p: not s.gcs_mode,
    When.DISARM_DUE: lambda s, p: s.armed and s._disarm_at is not None and p.t >= s._disarm_at,
    When.SILENT_HOVER: lambda s, p: p.silent >= s.cfg.link_timeout,
    When.SILENT_LAND: lambda s, p: p.silent >= s.cfg.land_timeout,
    When.SILENT_GIVE_UP: lambda s, p: p.silent >= s.cfg.land_timeout + s.cfg.land_wait,
    When.LINK_LOSS_NEW: lambda s, p: not s._link_hover,
    When.LAND_REPEAT_DUE: _land_repeat_due,
    When.FENCE_BREACH: lambda s, p: s._fence_breach is not None and not s._fence_told,
    When.FENCE_LAND: lambda s, p: s.geofence.action == "land",
    When.GCS_LOST_NEW: lambda s, p: s.gcs_lost and not s._gcs_lost_acted,
    When.GCS_BACK: lambda s, p: s._gcs_lost_acted and not s.gcs_lost,
    When.DLL_HOLD: lambda s, p: s.dll_action == 1,
    When.DLL_LAND: lambda s, p: s.dll_action == 2,
    When.OFFBOARD_LOSS_NEW: lambda s, p: s.offboard and s.offboard_stale and s._offboard_lost_since is None,
    When.OFFBOARD_LOSS_LONG: lambda s, p: (s.offboard and s.offboard_stale and s._offboard_lost_since is not None
                                           and p.t - s._offboard_lost_since >= s.cfg.land_timeout),
    When.OFFBOARD_BACK: lambda s, p: s._offboard_lost_since is not None and not s.offboard_stale,
    When.POSITION_LOST_NEW: lambda s, p: (s._position_lost_since is not None and not s._position_lost_acted
                                          and p.t - s._position_lost_since >= s.cfg.position_timeout),
    When.POSITION_LOST_LONG: lambda s, p: (s._position_lost_acted and s._position_lost_since is not None
                                           and p.t - s._position_lost_since
                                           >= s.cfg.position_timeout + s.cfg.land_timeout),
    When.POSITION_BACK: lambda s, p: s._position_lost_acted and s._position_lost_since is None,
    When.STREAK: lambda s, p: s._fallbacks_in_row >= s.cfg.fallback_streak,
    When.STREAK_BEGINS: lambda s, p: s._fallbacks_in_row == s.cfg.fallback_streak and not s._streak_reported,
    When.STREAK_ENDED: lambda s, p: s._fallbacks_in_row < s.cfg.fallback_streak and s._streak_reported,
    When.AIRBORNE: _airborne,
    When.AUTONOMOUS_TAKEOFF: lambda s, p: s.autonomous_takeoff,
    When.MISSION_PENDING: lambda s, p: s.mission is not None and not s._mission_started,
    When.POSITION_READY: lambda s, p: s.position_check is None or (s.position_fixes > s._fixes_at_takeoff
                                                                   and not s.dead_reckoning),
    When.NO_MISSION: lambda s, p: s.mission is None,
    When.SETTLED: lambda s, p: p.t - s.state_since >= s.cfg.hover_settle,
    When.MISSION_FINISHED: _mission_finished,
    When.PLAN: lambda s, p: isinstance(s.mission, PlanReference),
    When.MISSION_HOLDS: lambda s, p: isinstance(s.mission, PlanReference) and not s.mission.lands_at_end,
    # a state from after the land began: one from before the take-off must not end the flight
    When.TOUCHED_DOWN: lambda s, p: s.last_meas is not None and s.last_meas.landed and s._meas_t > s.state_since,
    When.LANDED_BY_ITSELF: lambda s, p: (s._landed_since is not None and s._landed_since > s.state_since
                                         and p.t - s._landed_since >= LANDED_REPORT_S),
    When.LAND_WAIT_OVER: lambda s, p: p.t - s.state_since > s.cfg.land_wait,
    When.LAND_WAIT_NEW: lambda s, p: not s._land_wait_told,
}
_ACTIONS: dict[Do, Callable[[FlightSupervisor, float, str], None]] = {
    d: getattr(FlightSupervisor, f"_do_{d.value}") for d in Do
}
# the table with its conditions and actions looked up once (a missing one fails at import)
_Compiled = tuple[int, Transition, tuple[Callable[[FlightSupervisor, _Period], bool], ...],
                  Callable[[FlightSupervisor, float, str], None]]
_COMPILED: tuple[_Compiled, ...] = tuple(
    (i, row, tuple(_CONDITIONS[w] for w in row.when if w is not When.ALWAYS), _ACTIONS[row.do])
    for i, row in enumerate(TRANSITIONS))
# the rows of each state below row ``index`` (-1: all of them), in table order
_ROWS_AFTER: dict[tuple[FlightState, int], tuple[_Compiled, ...]] = {
    (s, index): tuple(c for c in _COMPILED if c[0] > index and s in c[1].states)
    for s in FlightState for index in range(-1, len(TRANSITIONS))}
_NEXT = Out.NEXT


def default_log_folder() -> Path:
    """``[log] folder`` of flight.toml (relative to the current directory), default ``logs``."""
    root = load_toml(config_file("flight.toml"))
    return Path(str(root.sub("log", required=False).checked("folder", FolderName(), FlightConfig.log_folder)))
