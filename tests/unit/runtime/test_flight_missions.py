"""Uploaded missions in the supervisor: start on the ground or in the air, pause, resume, jump, the
rules of replacing and clearing; and the arrival-flown reference's RTL, yaw and end."""

from __future__ import annotations

import math

import pytest
from test_flight_rows import LoopSurface, air, ground

from flightctl.messages import FlightState, VehicleState
from flightctl.runtime.flight import FlightConfig, FlightSupervisor
from flightctl.runtime.plan import PlanReference, PlanStep, StepKind

S = FlightState


def plan(*steps: PlanStep) -> PlanReference:
    return PlanReference("uploaded", steps)


WP = PlanStep(1, StepKind.WAYPOINT, 1.0, 0.0, 1.0)
TAKEOFF = PlanStep(0, StepKind.TAKEOFF, z=1.5)


def gcs_sup(state: FlightState = S.LANDED, armed: bool = True) -> tuple[FlightSupervisor, LoopSurface]:
    sup = FlightSupervisor(FlightConfig(), None, autonomous_takeoff=False, gcs_mode=True)
    loop = LoopSurface()
    sup.attach(loop)  # type: ignore[arg-type]
    sup.state, sup.armed = state, armed
    return sup, loop


def test_start_on_the_ground_takes_off_to_the_takeoff_item_then_flies() -> None:
    sup, loop = gcs_sup()
    assert sup.gcs_start_mission(0.0) == "no mission"
    assert sup.gcs_set_mission(0.0, plan(TAKEOFF, WP)) == ""
    sup.armed = False
    assert sup.gcs_start_mission(0.0) == "not armed"
    sup.armed = True
    assert sup.gcs_start_mission(0.0) == "Preflight fail: no vehicle state yet"  # the checks run first
    sup.decide(0.0, ground())
    assert sup.gcs_start_mission(0.0) == ""
    assert sup.state is S.TAKING_OFF and sup.takeoff_alt == 1.5 and loop.transport.actions == ["arm", "takeoff"]
    sup.decide(1.0, air(z=1.5))  # airborne -> HOVERING
    assert sup.state is S.HOVERING
    sup.decide(2.1, air(z=1.5))  # settled: the mission starts
    assert sup.state is S.MISSION
    d = sup.decide(2.2, air(z=1.5))  # the take-off item is reached at once; on to the waypoint
    assert isinstance(sup.mission, PlanReference) and sup.mission.take_reached() == [0]
    assert d.setpoint is not None and (d.setpoint.x, d.setpoint.z) == (1.0, 1.0)


def test_pause_resume_jump_and_the_end_holds() -> None:
    sup, _ = gcs_sup(S.HOVERING)
    p = plan(PlanStep(0, StepKind.WAYPOINT, 0.5, 0.0, 1.0), WP, PlanStep(2, StepKind.WAYPOINT, 0.0, 0.5, 1.0))
    sup.gcs_set_mission(0.0, p)
    sup.decide(0.0, air())
    assert sup.state is S.HOVERING  # an uploaded mission never starts by itself
    assert sup.gcs_start_mission(0.1) == "" and sup.state is S.MISSION
    sup.decide(0.2, air(x=0.5))
    assert p.index == 1
    sup.gcs_hold(0.3, "mode AUTO.LOITER")
    assert sup.state is S.HOVERING and p.paused and p.index == 1
    other = plan(WP)
    assert sup.gcs_set_mission(0.3, other) == "" and sup.mission is other  # replacing is allowed while paused
    sup.mission = p  # (here the paused one is resumed)
    assert sup.gcs_start_mission(0.4) == "" and sup.state is S.MISSION and p.index == 1
    assert sup.gcs_set_mission(0.5, plan(WP)) == "flying a mission"
    assert sup.gcs_clear_mission(0.5) == "flying a mission"
    assert sup.gcs_set_current(0.5, 2) == "" and p.index == 2
    assert sup.gcs_set_current(0.5, 7) == "no item 7"
    sup.decide(0.6, VehicleState(0, (0.0, 0.5, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 80.0, landed=False))
    assert sup.state is S.HOVERING and p.done and not p.lands_at_end  # the end: hold at the last point
    assert sup.hold is not None and (sup.hold.x, sup.hold.y) == (0.0, 0.5)
    assert sup.gcs_clear_mission(0.7) == "" and sup.mission is None


def test_rtl_flies_home_at_height_then_lands() -> None:
    sup, loop = gcs_sup(S.HOVERING)
    p = plan(PlanStep(0, StepKind.WAYPOINT, 1.0, 1.0, 1.2), PlanStep(1, StepKind.RTL))
    sup.gcs_set_mission(0.0, p)
    sup.decide(0.0, VehicleState(0, (1.0, 1.0, 1.2), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 80.0, landed=False))
    assert sup.gcs_start_mission(0.0) == ""
    sup.decide(0.1, VehicleState(0, (1.0, 1.0, 1.2), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 80.0, landed=False))
    sp = sup.at(0.2)
    assert (sp.x, sp.y, sp.z) == (0.0, 0.0, pytest.approx(1.2))  # home, at the height it had
    sup.decide(0.3, VehicleState(0, (0.02, 0.0, 1.2), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 80.0, landed=False))
    assert sup.state is S.LANDING and loop.transport.actions[-1] == "land"
    sup.decide(3.0, ground())
    assert sup.state is S.LANDED


def test_yaw_and_speed_steps() -> None:
    p = plan(PlanStep(0, StepKind.YAW, yaw=0.5), PlanStep(1, StepKind.YAW, yaw=0.25, relative=True),
             PlanStep(2, StepKind.SPEED, speed=0.5), PlanStep(3, StepKind.WAYPOINT, 1.0, 0.0, 1.0),
             PlanStep(4, StepKind.WAYPOINT, 1.0, 0.0, 1.0, yaw=-1.0))
    p.start(0.0, (0.0, 0.0, 1.0), 0.0)
    assert p.take_reached() == [0, 1, 2] and p.index == 3
    sp = p.at(1.0)
    assert (sp.x, sp.yaw) == (pytest.approx(0.5), pytest.approx(0.75))  # 0.5 m/s along the way; 0.5 + 0.25 rad
    p.update(2.0, (1.0, 0.0, 1.0), (0.0, 0.0, 0.0))
    assert p.at(2.0).yaw == -1.0 and p.current_seq == 4
    assert math.isinf(p.finished_at)
