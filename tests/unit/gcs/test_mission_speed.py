"""DO_CHANGE_SPEED as MAVLink's common.xml defines param2: a speed [m/s], -1 "no change", -2 "back to
the default speed" (here: no cap), in an uploaded mission flown by arrival."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as m
from test_mission_protocol import local

from flightctl.gcs.mission_protocol import MissionItem, Rejected, item_step
from flightctl.runtime.plan import PlanReference, PlanStep, StepKind

HOME = (47.397742, 8.545594, 488.0)


def speed_item(seq: int, p2: float) -> MissionItem:
    return MissionItem.from_msg(local(seq, m.MAV_CMD_DO_CHANGE_SPEED, 0.0, 0.0, 0.0, p1=1.0, p2=p2,
                                      frame=m.MAV_FRAME_MISSION))


def cap_after(*speeds: float) -> float | None:
    """The speed cap in force after the DO_CHANGE_SPEED items ``speeds``, then a waypoint 2 m away."""
    steps = [item_step(speed_item(k, v), HOME) for k, v in enumerate(speeds)]
    assert all(isinstance(s, PlanStep) for s in steps), steps
    plan = PlanReference("test", (*steps, PlanStep(len(steps), StepKind.WAYPOINT, 2.0, 0.0, 1.0)))  # type: ignore[arg-type]
    plan.start(0.0, (0.0, 0.0, 1.0), 0.0)
    x = plan.at(1.0).x  # the setpoint 1 s after leaving: the cap, or the target itself
    return None if x == pytest.approx(2.0) else x


def test_a_speed_caps_the_setpoint() -> None:
    assert cap_after(0.5) == pytest.approx(0.5)


def test_minus_one_changes_nothing() -> None:
    assert cap_after(0.5, -1.0) == pytest.approx(0.5)
    assert cap_after(-1.0) is None


def test_minus_two_is_back_to_the_default() -> None:
    assert cap_after(0.5, -2.0) is None


@pytest.mark.parametrize("bad", [-3.0, -0.5, -math.inf])
def test_other_negative_speeds_are_rejected_naming_the_item(bad: float) -> None:
    r = item_step(speed_item(4, bad), HOME)
    assert isinstance(r, Rejected) and r.result == m.MAV_MISSION_INVALID_PARAM2 and "item 4" in r.text
