"""Failsafes that meet in one flight, period by period through a real :class:`FlightSupervisor` over an in-process
link, the vehicle scripted as the AR.Drone behaves (it climbs after the take-off command, comes down after a
land, and lands by itself when the link is gone long enough): a ground-station loss during the climb, an
offboard loss and a ground-station loss at once, and a vehicle that touched down without a land command."""

from __future__ import annotations

from collections.abc import Callable

import pytest

from flightctl.fly import _inproc_options
from flightctl.links.inproc import InprocTransport
from flightctl.messages import FlightState, VehicleState
from flightctl.mission import load_mission
from flightctl.runtime.flight import FlightConfig, FlightSupervisor, Setpoint

S = FlightState
PERIOD = 0.01


class Surface:
    """What the supervisor uses of the loop: the in-process link (its actions recorded) and the event sink."""

    def __init__(self) -> None:
        self.transport = InprocTransport("inproc://", **_inproc_options(PERIOD))
        self.transport.open()
        self.events: list[tuple[float, str, str]] = []
        self.actions: list[str] = []
        self.t = 0.0
        for name in ("takeoff", "land"):
            act = getattr(self.transport, name)

            def recorded(act: Callable[[], None] = act, name: str = name) -> None:
                self.actions.append(name)
                act()

            setattr(self.transport, name, recorded)

    def event(self, kind: str, detail: str = "") -> None:
        self.events.append((self.t, kind, detail))


class Flight:
    """A scripted vehicle under a real supervisor; ``silent(t)``: no vehicle state in the period at ``t``;
    ``self_landed_at``: the vehicle is on the ground from then on (its own landing, out of our sight)."""

    def __init__(self, mission: str | None = "square", gcs_mode: bool = False) -> None:
        self.sup = FlightSupervisor(FlightConfig(), load_mission(mission) if mission else None,
                                    autonomous_takeoff=False, gcs_mode=gcs_mode)
        self.loop = Surface()
        self.sup.attach(self.loop)  # type: ignore[arg-type]
        self.told: list[str] = []
        self.sup.listeners.append(lambda severity, text: self.told.append(text))
        self.t = 0.0
        self.z = 0.0
        self.seen = 0
        self.phase = "landed"
        self.silent: Callable[[float], bool] = lambda t: False
        self.self_landed_at = float("inf")
        self.before: Callable[[Flight], None] = lambda f: None
        self.sup.start(0.0)

    def meas(self) -> VehicleState | None:
        for name in self.loop.actions[self.seen:]:
            if name == "takeoff" and self.phase == "landed":
                self.phase = "climb"
            elif name == "land" and self.phase != "landed":
                self.phase = "landing"
        self.seen = len(self.loop.actions)
        if self.t >= self.self_landed_at:
            self.phase, self.z = "landed", 0.0
        elif self.phase == "climb":
            self.z = min(1.0, self.z + 0.5 * PERIOD)
        elif self.phase == "landing":
            self.z = max(0.0, self.z - 0.3 * PERIOD)
            if self.z == 0.0:
                self.phase = "landed"
        if self.silent(self.t):
            return None
        landed = self.phase == "landed"
        return VehicleState(0, (0.1, 0.2, self.z), (0.0, 0.0, 0.0), battery_pct=80.0, landed=landed,
                            flying=not landed)

    def fly_until(self, t_end: float) -> None:
        while self.t < t_end - 1e-9 and not self.sup.done:
            self.loop.t = self.t
            self.before(self)
            self.sup.decide(self.t, self.meas())
            self.t = round(self.t + PERIOD, 6)

    def states(self) -> list[str]:
        return [d for _, k, d in self.loop.events if k == "state"]


@pytest.mark.parametrize("lost_at", [0.5, 1.6])  # in the climb, in the settle hover before the mission
def test_a_ground_station_lost_before_the_mission_holds_and_the_mission_does_not_start(lost_at: float) -> None:
    f = Flight()
    f.before = lambda fl: setattr(fl.sup, "gcs_lost", fl.t >= lost_at)  # the heartbeat never comes back
    f.fly_until(12.0)
    assert "gcs_lost_hold" in f.sup.failsafes and "Ground station lost: holding" in f.told
    assert not any("-> MISSION" in s for s in f.states()), f.states()
    assert f.sup.state == S.HOVERING
    held = f.sup.at(12.0)
    assert (held.x, held.y) == pytest.approx((0.1, 0.2), abs=0.05)


def test_an_offboard_loss_still_lands_when_the_ground_station_is_lost_too() -> None:
    # the ground station's computer dies during offboard control: the setpoints stop, then its heartbeat
    # (COM_DL_LOSS_T 3 s, sooner than the offboard loss's land_timeout): the offboard loss's landing stays due
    f = Flight(mission=None, gcs_mode=True)
    f.fly_until(0.05)
    assert f.sup.gcs_arm(f.t, True) == ""
    assert f.sup.gcs_takeoff(f.t, None) == ""
    f.fly_until(4.0)
    assert f.sup.state == S.HOVERING, f.states()
    f.sup.gcs_setpoint(f.t, Setpoint(round(f.t * 1e6), 0.3, 0.2, 1.0, 0.0))
    f.sup.offboard_stale = False
    stream_stops = f.t

    def losses(fl: Flight) -> None:
        fl.sup.offboard_stale = fl.t >= stream_stops + 1.0
        fl.sup.gcs_lost = fl.t >= stream_stops + 3.0

    f.before = losses
    f.fly_until(30.0)
    assert f.sup.failsafes[:2] == ["offboard_loss_hold", "gcs_lost_hold"], f.sup.failsafes
    assert "offboard_loss_land" in f.sup.failsafes, (f.sup.failsafes, f.states())
    assert f.sup.state == S.LANDED


def test_a_vehicle_that_landed_by_itself_is_landed_and_disarms() -> None:
    # the link is lost for 4.6 s in a ground-station flight; the AR.Drone lands by itself after about 4 s without
    # commands, before the link-loss landing would; when its navdata is back it reports landed
    f = Flight(mission=None, gcs_mode=True)
    f.fly_until(0.05)
    assert f.sup.gcs_arm(f.t, True) == "" and f.sup.gcs_takeoff(f.t, None) == ""
    f.fly_until(5.0)
    assert f.sup.state == S.HOVERING, f.states()
    f.silent = lambda t: 5.0 <= t < 9.6
    f.self_landed_at = 9.0
    f.fly_until(15.0)
    assert f.sup.state == S.LANDED, f.states()
    assert any(k == "landed" and "by itself" in d for _, k, d in f.loop.events), f.loop.events
    assert not f.sup.armed  # the auto-disarm after touch-down (land_disarm 2 s)
