"""``inproc://``: the ``battery`` option the states report (so an in-process flight can try its low-battery
paths), and the kill (motors cut wherever the plant is, put on the ground below, latched)."""

from __future__ import annotations

import math

import pytest

from flightctl.links.base import LinkError
from flightctl.links.inproc import InprocTransport
from flightctl.messages import Command
from sitl.config import linear_plant_params
from sitl.plant.linear import LinearPlant

CLIMB = Command(0, 0.0, 0.0, 0.8, 0.0)


def _plant(z: float = 0.0) -> LinearPlant:
    plant = LinearPlant(linear_plant_params(options={}), seed=0)
    plant.reset((0.5, -0.5, z))
    return plant


def test_the_battery_is_100_unless_told() -> None:
    with InprocTransport(plant=_plant()) as link:
        st = link.read_state(0.0)
        assert link.battery == 100.0 and st is not None and st.battery_pct == 100.0


def test_the_battery_option_the_uri_and_the_attribute() -> None:
    with InprocTransport(plant=_plant(), battery=12.5) as link:
        st = link.read_state(0.0)
        assert st is not None and st.battery_pct == 12.5
        link.battery = 4.0  # a flight's low-battery path, between steps
        link.send(CLIMB)
        st = link.read_state(0.0)
        assert st is not None and st.battery_pct == 4.0
    with InprocTransport("inproc://?battery=10", plant=_plant()) as link:
        st = link.read_state(0.0)
        assert st is not None and st.battery_pct == 10.0
    assert InprocTransport("inproc://?battery=10", plant=_plant(), battery=30).battery == 30.0  # the option wins


@pytest.mark.parametrize("value", [150, -1, math.nan, "full", None])
def test_a_battery_outside_0_100_is_refused(value: object) -> None:
    with pytest.raises(LinkError, match="battery"):
        InprocTransport(plant=_plant(), battery=value)


def test_the_battery_changes_nothing_else() -> None:
    a, b = InprocTransport(plant=_plant(1.0)), InprocTransport(plant=_plant(1.0), battery=20.0)
    with a, b:
        for _ in range(50):
            a.send(CLIMB)
            b.send(CLIMB)
            sa, sb = a.read_state(0.0), b.read_state(0.0)
            assert sa is not None and sb is not None
            assert (sa.position, sa.velocity, sa.attitude, sa.flying, sa.landed) == \
                (sb.position, sb.velocity, sb.attitude, sb.flying, sb.landed)


def test_the_kill_in_the_air_puts_the_plant_down_and_latches() -> None:
    with InprocTransport(plant=_plant(), flying=False) as link:
        link.takeoff()
        for _ in range(300):
            link.send(CLIMB)
            if link.truth().position[2] > 0.8:
                break
        truth = link.truth()
        assert truth.position[2] > 0.8
        x, y = truth.position[0], truth.position[1]
        link.emergency()
        st = link.read_state(0.0)
        assert st is not None and st.emergency and st.landed and not st.flying
        after = link.truth()
        assert after.position == pytest.approx((x, y, 0.0)) and after.position[2] == 0.0
        assert after.velocity == pytest.approx((0.0, 0.0, 0.0))
        link.takeoff()  # refused after the kill
        t0 = after.t
        for _ in range(20):
            link.send(CLIMB)
        st = link.read_state(0.0)
        assert st is not None and st.emergency and not st.flying and link.truth().position[2] == 0.0
        assert link.truth().t == pytest.approx(t0 + 20 * link.period)  # time passes on the ground


def test_a_kill_on_the_ground_moves_nothing() -> None:
    with InprocTransport(plant=_plant(), flying=False) as link:
        before = link.truth().position
        link.emergency()
        st = link.read_state(0.0)
        assert st is not None and st.emergency and link.truth().position == before
