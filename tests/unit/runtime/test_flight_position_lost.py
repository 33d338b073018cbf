"""The position-lost failsafe over time: a flight with a position source (``--position``), period by period
through a real :class:`FlightSupervisor`, as ``fly`` hands it the source's state (``position_fixes``: the fixes
delivered so far, ``dead_reckoning``: the fusion's ``in_dropout``) before each period.

A source like ``tags://bottom`` sees nothing on the ground: its first fix comes during the climb. Its fixes stop
(the camera covered) while the mission is flown; the fusion dead reckons 0.2 s later. After ``position_timeout``
of dead reckoning the supervisor holds on the estimate (the mission stops), after ``land_timeout`` more it lands.
Fixes that come back during the hold cancel the landing and the hold goes on; the mission does not resume.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import pytest

from flightctl.fly import _inproc_options
from flightctl.links.inproc import InprocTransport
from flightctl.messages import FlightState, VehicleState
from flightctl.mission import load_mission
from flightctl.runtime.flight import FlightConfig, FlightSupervisor

S = FlightState
PERIOD = 0.01
DROPOUT = 0.2  # [s] the fusion's dropout: dead reckoning this long after the last fix
LAND_S = 5.0  # [s] from the land command to the touch-down


class Surface:
    """What the supervisor uses of the loop: the (in-process) link and the event sink, with the times."""

    def __init__(self) -> None:
        self.transport = InprocTransport("inproc://", **_inproc_options(PERIOD))
        self.transport.open()
        self.events: list[tuple[float, str, str]] = []
        self.t = 0.0

    def event(self, kind: str, detail: str = "") -> None:
        self.events.append((self.t, kind, detail))


@dataclass
class Flight:
    """A scripted flight: ``fixes_at(t)`` says whether the source delivers a fix in the period at ``t``."""

    fixes_at: Callable[[float], bool]
    cfg: FlightConfig = FlightConfig()
    gcs_mode: bool = False
    odometry_x: float = 0.1  # [m] the link's (odometry) x while airborne

    def __post_init__(self) -> None:
        mission = None if self.gcs_mode else load_mission("square")
        self.sup = FlightSupervisor(self.cfg, mission, autonomous_takeoff=False, gcs_mode=self.gcs_mode)
        self.loop = Surface()
        self.sup.attach(self.loop)  # type: ignore[arg-type]
        self.told: list[str] = []
        self.sup.listeners.append(lambda severity, text: self.told.append(text))
        self.last_fix = -1.0
        self.t = 0.0
        self.sup.start(0.0)

    def meas(self) -> VehicleState:
        s = self.sup.state
        if s in (S.LANDED, S.EMERGENCY) or (s == S.LANDING and self.t - self.sup.state_since > LAND_S):
            return VehicleState(0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), battery_pct=80.0, landed=True, flying=False)
        z = min(1.0, 0.5 * (self.t - self.sup.state_since)) if s == S.TAKING_OFF else 1.0
        return VehicleState(0, (self.odometry_x, 0.2, z), (0.0, 0.0, 0.0), battery_pct=80.0, landed=False,
                           flying=True)

    def fly_until(self, t_end: float) -> None:
        sup = self.sup
        while self.t < t_end - 1e-9 and not sup.done:
            if self.fixes_at(self.t):
                sup.position_fixes += 1
                self.last_fix = self.t
            # the fusion: dead reckoning DROPOUT after the last fix (never before the first one)
            sup.dead_reckoning = self.last_fix >= 0.0 and self.t - self.last_fix > DROPOUT
            self.loop.t = self.t
            sup.decide(self.t, self.meas())
            self.t = round(self.t + PERIOD, 6)

    def at(self, kind: str, text: str = "") -> list[float]:
        return [t for t, k, d in self.loop.events if k == kind and text in d]


def test_a_lost_source_holds_then_lands() -> None:
    # tags://bottom: nothing on the ground, fixes from 1.2 s into the climb, the camera covered from 6 s
    f = Flight(lambda t: 1.2 <= t < 6.0)
    f.fly_until(30.0)
    hold = f.at("failsafe", "position_lost_hold")
    land = f.at("failsafe", "position_lost_land")
    lost = 6.0 - PERIOD + DROPOUT  # the last fix at 5.99, dead reckoning from just after 6.19
    assert hold == [pytest.approx(lost + 3.0, abs=0.025)], f.loop.events
    assert land == [pytest.approx(lost + 3.0 + 5.0, abs=0.025)], f.loop.events
    assert f.sup.failsafes == ["position_lost_hold", "position_lost_land"]
    assert f.at("state", "MISSION -> HOVERING (position lost)") == hold
    assert f.at("state", "HOVERING -> LANDING (position lost)") == land
    assert f.sup.state == S.LANDED and f.sup.done
    assert "Position lost: holding" in f.told and any(t.startswith("Position lost 8 s: landing") for t in f.told)
    # held on the estimate from the hold on, never back to the mission
    assert not [t for t in f.at("state", "-> MISSION") if t > hold[0]]


def test_no_failsafe_before_the_first_fix_since_take_off_nor_while_landing() -> None:
    # a fix on the ground (in the period of the take-off), dead reckoning from then on, the first fix since the
    # take-off 4 s after it, then steady
    f = Flight(lambda t: t == 0.0 or t >= 4.0)
    f.fly_until(12.0)
    assert f.sup.failsafes == [] and f.sup.state == S.MISSION
    # fixes lost after the mission's landing began: the landing goes on, no failsafe
    g = Flight(lambda t: 1.0 <= t < 22.8)  # the landing from ~22.4 s to ~27.4 s
    g.fly_until(40.0)
    assert g.at("state", "MISSION -> LANDING (mission complete)"), g.loop.events
    assert g.sup.failsafes == [] and g.sup.state == S.LANDED


def test_a_source_with_no_fix_since_the_take_off_holds_then_lands_once_airborne() -> None:
    # a camera over no tag (or a mocap that never sees the body): the climb ends, no fix comes
    f = Flight(lambda t: False)
    f.sup.position_check = lambda: (True, "position source: no view on the ground")
    f.fly_until(30.0)
    airborne = f.at("state", "TAKING_OFF -> HOVERING")
    assert len(airborne) == 1, f.loop.events
    hold = f.at("failsafe", "position_lost_hold")
    assert hold == [pytest.approx(airborne[0] + 3.0, abs=0.025)], f.loop.events
    assert f.at("failsafe", "position_lost_land") == [pytest.approx(hold[0] + 5.0, abs=0.025)]
    assert f.sup.state == S.LANDED and f.sup.done
    # without a position source (no --position) nothing of this applies
    g = Flight(lambda t: False)
    g.fly_until(12.0)
    assert g.sup.failsafes == [] and g.sup.state == S.MISSION


def test_the_mission_waits_for_the_sources_first_fix() -> None:
    # hovering from the climb's end (1.4 s), the first fix 3.5 s after the take-off (before the position-lost
    # hold): the mission starts at it, not hover_settle after the climb (on dead reckoning)
    f = Flight(lambda t: t >= 3.5)
    f.sup.position_check = lambda: (True, "position source: no view on the ground")
    f.fly_until(8.0)
    airborne = f.at("state", "TAKING_OFF -> HOVERING")
    started = f.at("state", "HOVERING -> MISSION")
    assert airborne and airborne[0] + f.sup.cfg.hover_settle < 3.5, f.loop.events
    assert started == [pytest.approx(3.5, abs=0.025)], f.loop.events
    assert f.sup.failsafes == []


def test_the_hold_moves_to_where_the_fixes_put_the_vehicle_when_they_are_back() -> None:
    # the hold is set on dead reckoning; the fixes come back with the estimate 0.4 m away (a tag map whose
    # origin is not the take-off point): the hold goes on there, not at the dead-reckoned point
    estimate = [0.1, 0.2, 1.0]
    f = Flight(lambda t: 1.2 <= t < 6.0 or t >= 10.0)
    f.sup.position_estimate = lambda: (estimate[0], estimate[1], estimate[2])
    f.fly_until(9.9)
    assert f.sup.failsafes == ["position_lost_hold"] and f.sup.hold is not None
    held = (f.sup.hold.x, f.sup.hold.y)
    estimate[0] += 0.4
    f.fly_until(11.0)
    assert f.at("position", "back"), f.loop.events
    assert f.sup.failsafes == ["position_lost_hold"] and f.sup.state == S.HOVERING
    assert (f.sup.hold.x, f.sup.hold.y) == pytest.approx((held[0] + 0.4, held[1]), abs=0.05)


def test_short_dropouts_are_dead_reckoned_through() -> None:
    # covered for 2 s twice: less than position_timeout (3 s) of dead reckoning each
    f = Flight(lambda t: t >= 1.0 and not (6.0 <= t < 8.0 or 10.0 <= t < 12.0))
    f.fly_until(40.0)
    assert f.sup.failsafes == []
    assert f.at("state", "MISSION -> LANDING (mission complete)") and f.sup.state == S.LANDED


def test_fixes_back_during_the_hold_cancel_the_landing_and_the_hold_goes_on() -> None:
    # covered from 6 s to 10 s: held at ~9.2 s, fixes back at 10 s; covered again from 20 s
    f = Flight(lambda t: 1.0 <= t < 6.0 or 10.0 <= t < 20.0)
    f.fly_until(20.0)
    assert f.sup.failsafes == ["position_lost_hold"]
    assert f.at("position", "position fixes back") == [pytest.approx(10.0, abs=0.025)], f.loop.events
    assert "Position back: holding" in f.told
    assert f.sup.state == S.HOVERING  # 10 s after the fixes came back: still holding, the mission not resumed
    held = f.sup.at(20.0)
    assert (held.x, held.y, held.z) == (0.1, 0.2, 1.0)
    # a second loss is a new one: hold again after position_timeout, land after land_timeout more
    f.fly_until(40.0)
    assert f.sup.failsafes == ["position_lost_hold", "position_lost_hold", "position_lost_land"]
    lost = 20.0 - PERIOD + DROPOUT
    assert f.at("failsafe", "position_lost_hold")[1] == pytest.approx(lost + 3.0, abs=0.025)
    assert f.at("failsafe", "position_lost_land") == [pytest.approx(lost + 8.0, abs=0.025)]
    assert f.sup.state == S.LANDED


def test_the_thresholds_are_the_configs() -> None:
    cfg = replace(FlightConfig(), position_timeout=1.0, land_timeout=1.5)
    f = Flight(lambda t: 1.0 <= t < 6.0, cfg)
    f.fly_until(20.0)
    lost = 6.0 - PERIOD + DROPOUT
    assert f.at("failsafe", "position_lost_hold") == [pytest.approx(lost + 1.0, abs=0.025)]
    assert f.at("failsafe", "position_lost_land") == [pytest.approx(lost + 2.5, abs=0.025)]


def test_a_ground_station_may_fly_the_mission_again_once_the_fixes_are_back() -> None:
    from flightctl.runtime.plan import PlanReference, PlanStep, StepKind

    f = Flight(lambda t: 1.0 <= t < 3.0 or t >= 7.0, gcs_mode=True)
    sup = f.sup
    f.fly_until(0.05)  # a vehicle state on the ground
    assert sup.gcs_arm(f.t, True) == ""
    sup.gcs_set_mission(f.t, PlanReference("uploaded", (PlanStep(0, StepKind.WAYPOINT, 0.5, 0.0, 1.0),)))
    assert sup.gcs_start_mission(f.t) == ""
    f.fly_until(6.5)
    assert sup.failsafes == ["position_lost_hold"] and sup.state == S.HOVERING
    f.fly_until(9.0)
    assert sup.state == S.HOVERING  # back, still holding
    assert sup.gcs_start_mission(9.0) == "" and sup.state == S.MISSION


# ---- the supervisor's positions with a source: the fused estimate, not the link's odometry ------------------
# The link's position is the drone's odometry (the navdata velocity integrated from the take-off point); the
# fused estimate is where the fixes put it, in the frame the setpoints, the ground station's map and the
# geofence are in. Here the two are metres apart (a tag map whose origin is not the take-off point).

def _fused(f: Flight, estimate: list[float]) -> None:
    f.sup.position_estimate = lambda: (estimate[0], estimate[1], estimate[2])


def test_an_uploaded_mission_flies_from_and_arrives_at_the_fused_position() -> None:
    from flightctl.runtime.plan import PlanReference, PlanStep, StepKind

    estimate = [2.0, -1.0, 1.0]  # the odometry says (0.1, 0.2, 1.0)
    f = Flight(lambda t: t >= 1.0, gcs_mode=True)
    _fused(f, estimate)
    sup = f.sup
    f.fly_until(0.05)
    assert sup.gcs_arm(f.t, True) == ""
    sup.gcs_set_mission(f.t, PlanReference("uploaded", (PlanStep(0, StepKind.SPEED, speed=0.5),
                                                          PlanStep(1, StepKind.WAYPOINT, 2.5, -1.0, 1.0),
                                                          PlanStep(2, StepKind.WAYPOINT, 2.5, 0.0, 1.0))))
    assert sup.gcs_start_mission(f.t) == ""
    while sup.state != S.MISSION and f.t < 5.0:
        f.fly_until(f.t + PERIOD)
    assert sup.state == S.MISSION, f.loop.events
    # the carrot (0.5 m/s) starts where the vehicle is by the fixes: no lunge towards the odometry's point
    sp = sup.at(f.t)
    assert math.hypot(sp.x - 2.0, sp.y + 1.0) < 0.1, sp
    # the first waypoint is reached when the fused position is there, whatever the odometry says
    estimate[0] = 2.5
    f.fly_until(8.0)
    assert isinstance(sup.mission, PlanReference) and sup.mission.current_seq == 2, f.loop.events
    sp = sup.at(f.t)
    assert sp.x == pytest.approx(2.5) and -1.0 < sp.y <= 0.0  # on the way to the second one from the first


def test_a_ground_station_hold_holds_at_the_fused_position() -> None:
    estimate = [1.5, -0.5, 1.0]
    f = Flight(lambda t: t >= 1.0)
    _fused(f, estimate)
    f.fly_until(6.0)
    assert f.sup.state == S.MISSION, f.loop.events
    f.sup.gcs_hold(f.t, "mode LOITER")
    assert f.sup.state == S.HOVERING
    held = f.sup.at(f.t)
    assert (held.x, held.y, held.z) == pytest.approx((1.5, -0.5, 1.0))


def test_the_geofence_watches_the_fused_position() -> None:
    # the fixes put the vehicle past the 3 m fence while its odometry says 0.2 m from home: held inside
    estimate = [0.1, 0.2, 1.0]
    f = Flight(lambda t: t >= 1.0)
    _fused(f, estimate)
    f.fly_until(6.0)
    assert f.sup.failsafes == []
    estimate[0] = 3.4
    f.fly_until(6.5)
    assert f.sup.failsafes == ["geofence_hold"], f.loop.events
    held = f.sup.at(f.t)
    assert 2.0 < held.x < 3.0 and held.y == pytest.approx(0.2, abs=0.05)
    # and odometry that drifted past the fence does not trip it while the fixes say the vehicle is inside
    g = Flight(lambda t: t >= 1.0)
    _fused(g, [0.1, 0.2, 1.0])
    g.odometry_x = 3.4
    g.fly_until(8.0)
    assert g.sup.failsafes == [], g.loop.events


def test_before_the_estimate_starts_the_link_position_counts() -> None:
    f = Flight(lambda t: t >= 1.0)
    f.sup.position_estimate = lambda: None  # the autopilot's estimate not started yet
    f.fly_until(6.0)
    f.sup.gcs_hold(f.t, "mode LOITER")
    held = f.sup.at(f.t)
    assert (held.x, held.y) == pytest.approx((0.1, 0.2))
