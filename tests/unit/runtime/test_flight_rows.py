"""The supervisor's decision table, walked row by row: one case per row (a few rows have a second case).

Each case puts a real :class:`FlightSupervisor` in a state, feeds one vehicle state (or none) to
``decide`` and checks everything that period does: the decision, the state after, the failsafes and
events recorded (with their text), the link flight actions called and ``done``. ``row`` names the row
of ``flightctl.runtime.flight.TRANSITIONS`` the case is about.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import pytest

from flightctl.fly import _inproc_options
from flightctl.geofence import Geofence
from flightctl.links.base import FlightAction
from flightctl.links.inproc import InprocTransport
from flightctl.messages import FlightState, Setpoint, VehicleState
from flightctl.mission import load_mission
from flightctl.runtime.flight import (
    FAILSAFES,
    KILL_FAILSAFES,
    TRANSITIONS,
    FlightConfig,
    FlightSupervisor,
    Out,
    When,
)
from flightctl.runtime.plan import PlanReference, PlanStep, StepKind

S = FlightState
TO, HOV, MIS, LDG, LDD, EMG = S.TAKING_OFF, S.HOVERING, S.MISSION, S.LANDING, S.LANDED, S.EMERGENCY


class RecordingLink(InprocTransport):
    """The in-process link, recording the flight actions the supervisor calls."""

    def __init__(self) -> None:
        super().__init__("inproc://", **_inproc_options(0.01))
        self.actions: list[str] = []

    def _action(self, name: FlightAction) -> None:  # arm, takeoff, land, emergency (on an open link)
        self.actions.append(name)
        super()._action(name)


class LoopSurface:
    """What the supervisor uses of the loop: the transport and the event sink."""

    def __init__(self) -> None:
        self.transport = RecordingLink()
        self.transport.open()  # flight actions are refused on a link that is not open
        self.events: list[tuple[str, str]] = []

    def event(self, kind: str, detail: str = "") -> None:
        self.events.append((kind, detail))


def air(z: float = 1.0, battery: float = 80.0, yaw: float = 0.0, x: float = 0.0) -> VehicleState:
    return VehicleState(0, (x, 0.0, z), (0.0, 0.0, 0.0), (0.0, 0.0, yaw), battery, landed=False, flying=True)


def ground(battery: float = 80.0) -> VehicleState:
    return VehicleState(0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), battery, landed=True, flying=False)


EMERGENCY_STATE = VehicleState(0, (0.0, 0.0, 0.5), (0.0, 0.0, 0.0), emergency=True)


@dataclass(frozen=True)
class Case:
    row: str
    state: FlightState
    t: float
    meas: VehicleState | None
    setup: dict[str, Any] = field(default_factory=dict)  # supervisor attributes set before decide
    mission: bool = False  # fly the square mission
    plan: str = ""  # fly an uploaded mission of PLANS (started at t = 0 from (0, 0, 1))
    gcs_mode: bool = False
    autonomous: bool = False
    # what the period does
    kind: str = "control"
    probe: bool = False
    setpoint: tuple[float, float, float, float] | None | str = "any"  # (x, y, z, yaw); "any": not checked
    yaw_rate: float = 0.0
    after: FlightState | None = None  # None: unchanged
    failsafes: tuple[str, ...] = ()
    events: tuple[tuple[str, str], ...] = ()
    actions: tuple[str, ...] = ()
    done: bool = False
    check: dict[str, Any] = field(default_factory=dict)  # supervisor attributes after decide
    variant: str = ""
    fires: bool = True  # False: a variant where the row's condition just fails
    meas_velocity: tuple[float, float, float] | None = None  # the vehicle state's velocity (default: at rest)

    @property
    def id(self) -> str:
        return self.row + (f"/{self.variant}" if self.variant else "")


def _meas(case: Case) -> VehicleState | None:
    m = case.meas
    if m is None or case.meas_velocity is None:
        return m
    return replace(m, velocity=case.meas_velocity)


def NO_FIX() -> tuple[bool, str]:  # noqa: N802 - a position source that has not delivered a fix
    return False, "position source: no fix yet"


def fs(kind: str, detail: str) -> tuple[str, str]:
    return ("failsafe", f"{kind}: {detail}")


def st(old: FlightState, new: FlightState, why: str) -> tuple[str, str]:
    return ("state", f"{old.value} -> {new.value} ({why})")


SILENT = {"last_fresh_t": 1.0}  # no vehicle state since t = 1 s
# with --position: 10 fixes since take-off, dead reckoning since t = 1 s
LOST = {"dead_reckoning": True, "position_fixes": 10, "_position_lost_since": 1.0}
# uploaded missions (flown by arrival): a waypoint; a landing at a point
PLANS = {
    "waypoint": (PlanStep(0, StepKind.WAYPOINT, 1.0, 0.0, 1.0),),
    "land": (PlanStep(0, StepKind.LAND, 0.5, 0.0),),
}

CASES = [
    # any state -------------------------------------------------------------------------------------
    Case("state_back", HOV, 2.0, air(), {"_link_hover": True, "state_since": 1.5}, gcs_mode=True,
         events=(("link", "vehicle state is back"),), check={"_link_hover": False}),
    Case("vehicle_emergency", HOV, 2.0, EMERGENCY_STATE, gcs_mode=True, kind="idle", after=EMG,
         failsafes=("emergency",), done=True,
         events=(fs("emergency", "vehicle reports emergency"), st(HOV, EMG, "vehicle emergency"))),
    # a link whose kill needs no confirmation: over at once
    Case("kill_confirmed", EMG, 2.0, air(), kind="idle", done=True),
    Case("kill_confirmed", EMG, 2.0, EMERGENCY_STATE, {"kill_confirm_s": 5.0}, kind="idle", done=True,
         variant="shown"),
    Case("kill_confirmed", EMG, 2.0, air(), {"kill_confirm_s": 5.0}, kind="idle", variant="still_flying",
         fires=False),
    Case("kill_unconfirmed", EMG, 5.0, air(), {"kill_confirm_s": 5.0}, kind="idle", done=True,
         events=(("kill", "no vehicle state showed the motors cut within 5 s of the kill"),)),
    Case("kill_wait", EMG, 2.0, None, {"kill_confirm_s": 5.0}, kind="idle"),
    Case("stop", MIS, 3.0, air(), {"stop_requested": True, "landing_reason": "signal SIGTERM",
                                   "_mission_started": True}, mission=True,
         kind="hover", setpoint=None, after=LDG, failsafes=("stop",), actions=("land",),
         events=(fs("stop", "signal SIGTERM"), st(MIS, LDG, "signal SIGTERM"))),
    # on the ground ---------------------------------------------------------------------------------
    Case("start_no_state_timeout", LDD, 10.5, None, {"_start_pending": True, "last_fresh_t": 0.0},
         mission=True, kind="idle", failsafes=("no_vehicle_state",), done=True,
         events=(fs("no_vehicle_state", "no vehicle state for 10 s"),), check={"_start_pending": False}),
    Case("start_no_state", LDD, 3.0, None, {"_start_pending": True, "last_fresh_t": 0.0}, mission=True,
         kind="idle", check={"_start_pending": True}),
    Case("start_stop", LDD, 0.5, ground(), {"_start_pending": True, "stop_requested": True,
                                            "landing_reason": "signal SIGINT"}, mission=True,
         kind="idle", done=True, events=(("stop", "signal SIGINT before take-off: staying on the ground"),),
         check={"_start_pending": False}),
    Case("start_refused", LDD, 0.5, ground(battery=10.0), {"_start_pending": True}, mission=True,
         kind="idle", done=True, failsafes=("preflight",),
         events=(fs("preflight", "battery 10 % < 30 %: take-off refused"),), check={"_start_pending": False}),
    Case("start_wait", LDD, 3.0, ground(), {"_start_pending": True, "position_check": NO_FIX}, mission=True,
         kind="idle", check={"_start_pending": True}),
    Case("start_wait_timeout", LDD, 10.5, ground(), {"_start_pending": True, "position_check": NO_FIX},
         mission=True, kind="idle", done=True, failsafes=("preflight",),
         events=(fs("preflight", "position source: no fix yet after 10 s: take-off refused"),),
         check={"_start_pending": False}),
    Case("take_off", LDD, 0.5, ground(), {"_start_pending": True}, mission=True,
         kind="control", setpoint=(0.0, 0.0, 1.0, 0.0), after=TO, actions=("arm", "takeoff"),
         events=(st(LDD, TO, "take-off to 1.00 m"),), check={"_start_pending": False, "state_since": 0.5}),
    Case("auto_disarm", LDD, 4.6, ground(), {"armed": True, "_disarm_at": 4.5,
                                             "_disarm_reason": "2 s after touch-down"}, gcs_mode=True,
         kind="idle", events=(("armed", "disarmed: 2 s after touch-down"),), check={"armed": False,
                                                                                   "_disarm_at": None}),
    Case("auto_disarm", LDD, 4.4, ground(), {"armed": True, "_disarm_at": 4.5}, gcs_mode=True,
         kind="idle", check={"armed": True}, variant="too_soon", fires=False),
    Case("wait_for_gcs", LDD, 5.0, ground(), gcs_mode=True, kind="idle"),
    Case("wait_for_gcs", LDD, 5.0, ground(), {"stop_requested": True}, gcs_mode=True, kind="idle", done=True,
         variant="stop"),
    Case("after_flight", LDD, 30.0, ground(), mission=True, kind="idle", done=True),
    # link loss -------------------------------------------------------------------------------------
    Case("link_lost_land", HOV, 6.0, None, dict(SILENT, _link_hover=True), mission=True,
         kind="hover", setpoint=None, after=LDG, failsafes=("link_lost_land",), actions=("land",),
         events=(fs("link_lost_land", "no vehicle state for 5.00 s"), st(HOV, LDG, "link lost"))),
    Case("link_lost_hover", MIS, 1.5, None, dict(SILENT, _mission_started=True), mission=True,
         kind="hover", setpoint=None, failsafes=("link_lost_hover",),
         events=(fs("link_lost_hover", "no vehicle state for 0.50 s"),), check={"_link_hover": True}),
    Case("link_lost_hover", LDG, 1.5, None, dict(SILENT), mission=True, kind="hover", setpoint=None,
         failsafes=("link_lost_hover",), events=(fs("link_lost_hover", "no vehicle state for 0.50 s"),),
         variant="landing"),
    Case("link_lost_give_up", LDG, 16.0, None, dict(SILENT, _link_hover=True), mission=True,
         kind="hover", setpoint=None, done=True, failsafes=("link_lost_landing",),
         events=(fs("link_lost_landing", "no vehicle state for 15.00 s while landing: the vehicle's own "
                    "link-loss failsafe lands it"),)),
    Case("land_repeat", LDG, 4.0, air(z=0.5), {"_land_sent_t": 1.9}, mission=True, kind="hover", setpoint=None,
         actions=("land",), check={"_land_sent_t": 4.0}),
    Case("land_repeat", LDG, 4.0, ground(), {"_land_sent_t": 1.9}, mission=True, kind="idle", after=LDD,
         done=True, events=(st(LDG, LDD, "touch-down"),), variant="touched_down", fires=False),
    Case("link_silent", TO, 2.0, None, dict(SILENT, _link_hover=True), mission=True, kind="hover",
         setpoint=None),
    Case("link_silent", LDG, 15.9, None, dict(SILENT, _link_hover=True), mission=True, kind="hover",
         setpoint=None, variant="landing"),
    # in the air ------------------------------------------------------------------------------------
    Case("low_battery", MIS, 3.0, air(battery=10.0), {"_mission_started": True}, mission=True,
         kind="hover", setpoint=None, after=LDG, failsafes=("low_battery",), actions=("land",),
         events=(fs("low_battery", "10 % < 15 %"), st(MIS, LDG, "low battery"))),
    # geofence ---------------------------------------------------------------------------------------
    Case("fence_hold", HOV, 2.0, air(x=3.5), gcs_mode=True, setpoint=(2.7, 0.0, 1.0, 0.0),
         failsafes=("geofence_hold",), events=(fs("geofence_hold", "max_distance 3.0 m: holding inside it"),),
         check={"_fence_told": True}),
    Case("fence_hold", MIS, 2.0, air(x=2.5), {"_mission_started": True}, mission=True,
         meas_velocity=(2.0, 0.0, 0.0), setpoint=(2.5, 0.0, 1.0, 0.0), after=HOV, failsafes=("geofence_hold",),
         events=(fs("geofence_hold", "max_distance 3.0 m: holding inside it"), st(MIS, HOV, "geofence")),
         variant="predicted"),
    Case("fence_hold", HOV, 2.0, air(x=3.5), {"_fence_told": True, "hold": Setpoint(0, 2.7, 0.0, 1.0)},
         gcs_mode=True, setpoint=(2.7, 0.0, 1.0, 0.0), variant="told", fires=False),
    Case("fence_land", HOV, 2.0, air(z=2.6), {"geofence": Geofence(3.0, 2.5, action="land")}, gcs_mode=True,
         kind="hover", setpoint=None, after=LDG, failsafes=("geofence_land",), actions=("land",),
         events=(fs("geofence_land", "max_altitude 2.5 m: landing"), st(HOV, LDG, "geofence"))),
    # the ground station ------------------------------------------------------------------------------
    Case("gcs_lost_land", HOV, 2.0, air(), {"gcs_lost": True, "dll_action": 2}, gcs_mode=True, kind="hover",
         setpoint=None, after=LDG, failsafes=("gcs_lost_land",), actions=("land",),
         events=(fs("gcs_lost_land", "no ground-station heartbeat for 10 s: landing"),
                 st(HOV, LDG, "ground station lost")), check={"_gcs_lost_acted": True}),
    Case("gcs_lost_hold", MIS, 2.0, air(x=0.4), {"gcs_lost": True, "dll_action": 1, "_mission_started": True},
         mission=True, setpoint=(0.4, 0.0, 1.0, 0.0), after=HOV, failsafes=("gcs_lost_hold",),
         events=(fs("gcs_lost_hold", "no ground-station heartbeat for 10 s: holding"),
                 st(MIS, HOV, "ground station lost")), check={"_gcs_lost_acted": True}),
    Case("gcs_lost_continue", MIS, 2.0, air(), {"gcs_lost": True, "dll_action": 0, "_mission_started": True},
         mission=True, failsafes=("gcs_lost_continue",),
         events=(fs("gcs_lost_continue", "no ground-station heartbeat for 10 s: going on"),),
         check={"_gcs_lost_acted": True}),
    Case("gcs_back", HOV, 2.0, air(), {"_gcs_lost_acted": True}, gcs_mode=True,
         events=(("gcs", "ground station back"),), check={"_gcs_lost_acted": False}),
    Case("offboard_loss_hold", HOV, 2.0, air(x=0.3), {"offboard": True, "offboard_stale": True}, gcs_mode=True,
         setpoint=(0.3, 0.0, 1.0, 0.0), failsafes=("offboard_loss_hold",),
         events=(fs("offboard_loss_hold", "setpoint stream lost: holding"),),
         check={"_offboard_lost_since": 2.0, "offboard": True}),
    Case("offboard_loss_land", HOV, 6.5, air(), {"offboard": True, "offboard_stale": True,
                                                 "_offboard_lost_since": 1.0}, gcs_mode=True,
         kind="hover", setpoint=None, after=LDG, failsafes=("offboard_loss_land",), actions=("land",),
         events=(fs("offboard_loss_land", "no offboard setpoint for 5.5 s: landing"),
                 st(HOV, LDG, "offboard setpoints lost")), check={"offboard": False}),
    Case("offboard_back", HOV, 2.0, air(), {"offboard": True, "_offboard_lost_since": 1.0}, gcs_mode=True,
         events=(("offboard", "setpoint stream back"),), check={"_offboard_lost_since": None}),
    # the position source (--position): dead reckoning for position_timeout holds, land_timeout more lands
    Case("position_lost_hold", MIS, 4.1, air(x=0.4), dict(LOST, _mission_started=True), mission=True,
         setpoint=(0.4, 0.0, 1.0, 0.0), after=HOV, failsafes=("position_lost_hold",),
         events=(fs("position_lost_hold", "no position fix, dead reckoning for 3.1 s: holding"),
                 st(MIS, HOV, "position lost")), check={"_position_lost_acted": True, "_mission_started": True}),
    Case("position_lost_hold", HOV, 4.1, air(x=0.4), dict(LOST, position_estimate=lambda: (0.7, -0.2, 1.1)),
         mission=True, setpoint=(0.7, -0.2, 1.1, 0.0), failsafes=("position_lost_hold",),
         events=(fs("position_lost_hold", "no position fix, dead reckoning for 3.1 s: holding"),),
         check={"_position_lost_acted": True, "_mission_started": True}, variant="on_the_estimate"),
    Case("position_lost_hold", MIS, 3.9, air(x=0.4), dict(LOST, _mission_started=True), mission=True,
         variant="too_soon", fires=False),
    Case("position_lost_hold", TO, 9.0, air(z=0.3), dict(LOST, _fixes_at_takeoff=10), mission=True,
         setpoint=(0.0, 0.0, 1.0, 0.0), check={"_position_lost_since": None}, variant="no_fix_since_take_off",
         fires=False),
    Case("position_lost_land", HOV, 9.0, air(), dict(LOST, _position_lost_acted=True,
                                                     hold=Setpoint(0, 0.4, 0.0, 1.0)), gcs_mode=True,
         kind="hover", setpoint=None, after=LDG, failsafes=("position_lost_land",), actions=("land",),
         events=(fs("position_lost_land", "no position fix, dead reckoning for 8.0 s: landing"),
                 st(HOV, LDG, "position lost"))),
    Case("position_lost_land", LDG, 9.0, air(z=0.5), dict(LOST, _position_lost_acted=True), mission=True,
         kind="hover", setpoint=None, variant="landing", fires=False),
    Case("position_back", HOV, 6.0, air(), dict(LOST, dead_reckoning=False, _position_lost_acted=True,
                                                hold=Setpoint(0, 0.4, 0.0, 1.0)), gcs_mode=True,
         setpoint=(0.4, 0.0, 1.0, 0.0),
         events=(("position", "position fixes back: holding (the mission does not resume)"),),
         check={"_position_lost_acted": False, "_position_lost_since": None}),
    # solver ----------------------------------------------------------------------------------------
    Case("streak_begins", HOV, 2.0, air(), {"_fallbacks_in_row": 20, "hold": Setpoint(0, 0.5, 0.0, 1.0)},
         gcs_mode=True, kind="hover", probe=True, setpoint=(0.5, 0.0, 1.0, 0.0),
         failsafes=("solver_fallback_streak",),
         events=(fs("solver_fallback_streak", "20 fallbacks in a row: hover"),), check={"_streak_reported": True}),
    Case("streak_ends", HOV, 2.0, air(), {"_fallbacks_in_row": 0, "_streak_reported": True}, gcs_mode=True,
         events=(("solver", "solver recovered: control resumed"),), check={"_streak_reported": False}),
    # taking off ------------------------------------------------------------------------------------
    Case("airborne", TO, 2.0, air(z=0.8, x=0.1), mission=True, kind="hover", setpoint=None, after=HOV,
         events=(st(TO, HOV, "airborne at 0.80 m"),), check={"hold": Setpoint(2_000_000, 0.1, 0.0, 1.0)}),
    Case("takeoff_timeout", TO, 10.5, ground(), mission=True, kind="hover", setpoint=None, after=LDG,
         failsafes=("takeoff_timeout",), actions=("land",),
         events=(fs("takeoff_timeout", "not airborne after 10 s"), st(TO, LDG, "take-off timeout"))),
    Case("firmware_climb", TO, 2.0, air(z=0.3), mission=True, autonomous=True, kind="hover", setpoint=None),
    Case("climb_streak", TO, 2.0, air(z=0.3, yaw=0.4), {"_fallbacks_in_row": 25, "_streak_reported": True},
         mission=True, kind="hover", probe=True, setpoint=(0.0, 0.0, 1.0, 0.0)),
    Case("climb", TO, 2.0, air(z=0.3, yaw=0.4), mission=True, setpoint=(0.0, 0.0, 1.0, 0.0), yaw_rate=0.0,
         check={"hold": Setpoint(2_000_000, 0.0, 0.0, 1.0)}),
    # landing ---------------------------------------------------------------------------------------
    # on the ground for 0.5 s of states without a land command (its own landing after a long link loss)
    Case("landed_by_itself", HOV, 4.0, ground(), {"_landed_since": 3.5}, gcs_mode=True, kind="idle", after=LDD,
         events=(("landed", "the vehicle reports landed without a land command: it landed by itself"),
                 st(HOV, LDD, "landed by itself")), check={"_disarm_at": 6.0}),
    Case("landed_by_itself", MIS, 4.0, ground(), {"_landed_since": 3.8}, mission=True, fires=False,
         variant="not_yet"),
    Case("touch_down", LDG, 4.0, ground(), mission=True, kind="idle", after=LDD, done=True,
         events=(st(LDG, LDD, "touch-down"),), check={"_disarm_at": 6.0}),
    Case("touch_down", LDG, 4.0, ground(), gcs_mode=True, kind="idle", after=LDD,
         events=(st(LDG, LDD, "touch-down"),), variant="gcs"),
    Case("land_wait_over", LDG, 10.5, air(z=0.5), mission=True, kind="hover", setpoint=None,
         events=(("land_wait", "no touch-down 10 s after the land command: still landing"),),
         check={"_land_wait_told": True}),
    Case("land_wait_over", LDG, 10.5, air(z=0.5), {"_land_wait_told": True}, mission=True, kind="hover",
         setpoint=None, variant="told", fires=False),
    Case("land_wait_stop", LDG, 10.5, air(z=0.5), {"_land_wait_told": True, "stop_requested": True},
         mission=True, kind="hover", setpoint=None, done=True,
         events=(("land_wait", "closing 10 s after the land command, touch-down not confirmed"),)),
    Case("landing", LDG, 4.0, air(z=0.5), mission=True, kind="hover", setpoint=None),
    # mission and hover -----------------------------------------------------------------------------
    Case("mission_complete", MIS, 21.0, air(), {"_mission_started": True}, mission=True, kind="hover",
         setpoint=None, after=LDG, actions=("land",), events=(st(MIS, LDG, "mission complete"),),
         check={"hold": Setpoint(21_000_000, 0.0, 0.0, 1.0)}),
    Case("mission_progress", MIS, 2.0, air(), {"_mission_started": True}, plan="waypoint",
         setpoint=(1.0, 0.0, 1.0, 0.0)),
    Case("mission_end_hold", MIS, 2.0, air(x=1.0), {"_mission_started": True}, plan="waypoint",
         setpoint=(1.0, 0.0, 1.0, 0.0), after=HOV, events=(st(MIS, HOV, "mission complete: holding at its last item"),),
         check={"hold": Setpoint(2_000_000, 1.0, 0.0, 1.0, 0.0)}),
    Case("mission_complete", MIS, 2.0, air(x=0.5), {"_mission_started": True}, plan="land", kind="hover",
         setpoint=None, after=LDG, actions=("land",), events=(st(MIS, LDG, "mission complete"),),
         check={"hold": Setpoint(2_000_000, 0.5, 0.0, 1.0, 0.0)}, variant="uploaded_land"),
    Case("start_mission", HOV, 1.0, air(), mission=True, setpoint=(1.5, 0.0, 1.0, 0.0), after=MIS,
         events=(st(HOV, MIS, "mission square"),), check={"_mission_started": True}),
    Case("start_mission", HOV, 1.0, air(), {"_mission_started": True, "hold": Setpoint(0, 0.2, 0.0, 1.0)},
         mission=True, setpoint=(0.2, 0.0, 1.0, 0.0), variant="already_flown", fires=False),
    Case("no_mission", HOV, 1.0, air(), {"hold": Setpoint(0, 0.2, 0.0, 1.0)}, kind="control",
         setpoint=(0.2, 0.0, 1.0, 0.0), after=LDG, actions=("land",), events=(st(HOV, LDG, "no mission"),)),
    Case("hold_streak", MIS, 3.0, air(), {"_mission_started": True, "_fallbacks_in_row": 30,
                                           "_streak_reported": True}, mission=True, kind="hover", probe=True,
         setpoint=(1.5, 0.0, 1.0, 0.0)),
    Case("fly", HOV, 2.0, air(yaw=0.2), {"hold": Setpoint(0, 0.5, 0.0, 1.0, 0.0)}, gcs_mode=True,
         setpoint=(0.5, 0.0, 1.0, 0.0), yaw_rate=-0.3),
    Case("fly", HOV, 2.0, air(yaw=2.0), {"hold": Setpoint(0, 0.5, 0.0, 1.0, 0.0)}, gcs_mode=True,
         setpoint=(0.5, 0.0, 1.0, 0.0), yaw_rate=-1.0, variant="yaw_rate_max"),
]


def supervisor(case: Case) -> tuple[FlightSupervisor, LoopSurface]:
    mission = load_mission("square") if case.mission else None
    if case.plan:
        mission = PlanReference("uploaded", PLANS[case.plan])
        mission.start(0.0, (0.0, 0.0, 1.0), 0.0)
    sup = FlightSupervisor(FlightConfig(), mission, autonomous_takeoff=case.autonomous, gcs_mode=case.gcs_mode)
    loop = LoopSurface()
    sup.attach(loop)  # type: ignore[arg-type]
    sup.state = case.state
    sup.state_since = 0.0
    sup.last_state_t = case.t - 0.01
    sup.last_fresh_t = case.t - 0.01
    sup._land_sent_t = case.t - 0.01  # a land just sent (land_repeat cases set it earlier)
    for name, value in case.setup.items():
        setattr(sup, name, value)
    return sup, loop


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_row(case: Case) -> None:
    sup, loop = supervisor(case)
    failsafes_before = list(sup.failsafes)
    d = sup.decide(case.t, _meas(case))
    assert (d.kind, d.probe) == (case.kind, case.probe)
    if case.setpoint != "any":
        got = None if d.setpoint is None else (d.setpoint.x, d.setpoint.y, d.setpoint.z, d.setpoint.yaw)
        assert got == case.setpoint
    if d.setpoint is not None:
        assert d.setpoint.t_us == round(case.t * 1e6)
    assert d.yaw_rate == pytest.approx(case.yaw_rate, abs=1e-12)
    assert sup.state == (case.after or case.state)
    assert sup.failsafes[len(failsafes_before):] == list(case.failsafes)
    assert loop.events == list(case.events)
    assert loop.transport.actions == list(case.actions)
    assert sup.done is case.done
    for name, value in case.check.items():
        assert getattr(sup, name) == value, name


def test_time_in_state_counts_the_period_before_the_transition() -> None:
    sup, _ = supervisor(Case("take_off", LDD, 0.5, ground(), {"_start_pending": True}, mission=True))
    sup.decide(0.5, ground())
    sup.decide(0.75, air(z=0.3))
    assert sup.time_in_state[LDD.value] == pytest.approx(0.01)
    assert sup.time_in_state[TO.value] == pytest.approx(0.25)


# ---- the table itself ------------------------------------------------------------------------------
def test_every_row_has_a_case_and_every_case_a_row() -> None:
    rows = [r.name for r in TRANSITIONS]
    assert len(set(rows)) == len(rows)
    assert {c.row for c in CASES} == set(rows)


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_the_case_fires_its_row(case: Case) -> None:
    sup, _ = supervisor(case)
    sup.decide(case.t, _meas(case))
    assert (case.row in sup.fired) is case.fires, sup.fired
    assert [r.out for r in TRANSITIONS if r.name in sup.fired][-1] is not Out.NEXT  # the last one decided


def test_every_state_ends_in_an_unconditional_row() -> None:
    """No period can fall off the table, whatever state a row hands over to."""
    for state in FlightState:
        rows = [r for r in TRANSITIONS if state in r.states]
        assert rows[-1].when == (When.ALWAYS,) and rows[-1].out is not Out.NEXT, state


def test_failsafe_rows_and_the_failsafe_list_name_the_same_kinds() -> None:
    in_table = {r.failsafe for r in TRANSITIONS if r.failsafe} | set(KILL_FAILSAFES)
    documented = [k for d in FAILSAFES for k in d.kinds]
    assert len(documented) == len(set(documented))
    assert in_table == set(documented)
