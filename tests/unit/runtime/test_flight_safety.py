"""Safety behaviour of the supervisor and the loop, flown over inproc:// in lockstep."""

import math
from dataclasses import replace

import pytest

from flightctl.fly import _inproc_options, run_fly
from flightctl.links.inproc import InprocTransport
from flightctl.messages import FlightState
from flightctl.mission import load_mission
from flightctl.runtime import flight
from flightctl.runtime.clock import LockstepClock
from flightctl.runtime.flight import FlightSupervisor, read_flight_config


def test_stop_before_start_never_takes_off():
    link = InprocTransport("inproc://", **_inproc_options(0.01))
    link.open()  # an action would reach the hook
    sup = FlightSupervisor(read_flight_config(), load_mission("square"), autonomous_takeoff=False)
    taken = []
    link._action = lambda name: taken.append(name)  # type: ignore[method-assign]

    class L:  # the minimal loop surface the supervisor uses
        transport = link

        def event(self, kind, detail=""):
            pass

    sup.attach(L())  # type: ignore[arg-type]
    sup.request_stop("signal SIGINT")
    sup.start(0.0)
    assert sup.done and sup.state == FlightState.LANDED and "takeoff" not in taken


def test_ground_station_hold_during_a_mission_is_not_undone(monkeypatch):
    orig = flight.FlightSupervisor.decide
    seen = {}

    def decide(self, t, meas):
        if self.state == FlightState.MISSION and t >= 6.0 and "held" not in seen:
            self.gcs_hold(t, "ground station loiter")
            seen["held"] = t
        if "held" in seen and t >= seen["held"] + 3.0 and "state" not in seen:
            seen["state"] = self.state
            self.gcs_land(t)
        return orig(self, t, meas)

    monkeypatch.setattr(flight.FlightSupervisor, "decide", decide)
    doc = run_fly("inproc://", "square", clock=LockstepClock(0.01), install_signals=False)
    assert seen["state"] == FlightState.HOVERING  # still holding 3 s later, mission not restarted
    assert doc["final_state"] == "LANDED"


class RaisingAfter(InprocTransport):
    def __init__(self, uri="inproc://", t_fail=5.0, **kw):
        super().__init__(uri, **kw)
        self.t_fail, self.exc = t_fail, OSError("network is down")

    def _read_state(self, timeout):
        if self.plant.t >= self.t_fail:
            raise self.exc
        return super()._read_state(timeout)


class NaNAfter(InprocTransport):
    def _read_state(self, timeout):
        s = super()._read_state(timeout)
        if self.plant.t >= 5.0:
            return replace(s, position=(math.nan, s.position[1], s.position[2]))
        return s


def _fly(link, cfg=None, mission="square"):
    return run_fly(link, mission, flight_cfg=cfg or read_flight_config(), clock=LockstepClock(0.01),
                   install_signals=False, max_duration=60.0)


@pytest.mark.parametrize("link_cls", [RaisingAfter, NaNAfter])
def test_a_failing_or_poisoned_link_is_no_state_then_hover_then_land(link_cls):
    link = link_cls(**_inproc_options(0.01))
    doc = _fly(link)
    assert doc["failsafes"][:2] == ["link_lost_hover", "link_lost_land"]
    assert link.landing or not link.flying  # the land action reached the vehicle


def test_stop_during_link_loss_lands_at_once(monkeypatch):
    class Silent(InprocTransport):
        def _read_state(self, timeout):
            return None if self.plant.t >= 5.0 else super()._read_state(timeout)

    orig = flight.FlightSupervisor.decide

    def decide(self, t, meas):
        if t >= 6.0 and not self.stop_requested:
            self.request_stop("signal SIGTERM")
        return orig(self, t, meas)

    monkeypatch.setattr(flight.FlightSupervisor, "decide", decide)
    doc = _fly(Silent(**_inproc_options(0.01)))
    landing = next(e["t"] for e in doc["events"] if e["kind"] == "state" and "-> LANDING" in e["detail"])
    assert landing == pytest.approx(6.0, abs=0.02)  # not at land_timeout (10 s)


def test_low_battery_on_the_ground_refuses_take_off():
    class Flat(InprocTransport):
        def _read_state(self, timeout):
            return replace(super()._read_state(timeout), battery_pct=5.0)

    link = Flat(**_inproc_options(0.01))
    doc = _fly(link)
    assert doc["failsafes"] == ["preflight"] and doc["final_state"] == "LANDED"
    assert any("battery 5 % < 30 %" in e["detail"] for e in doc["events"] if e["kind"] == "failsafe")
    assert not any("TAKING_OFF" in e["detail"] for e in doc["events"] if e["kind"] == "state")
    assert link.plant.truth().position[2] == 0.0


def test_solver_streak_hovers_and_recovers():
    cfg = read_flight_config()
    sup = FlightSupervisor(cfg, None, autonomous_takeoff=False, gcs_mode=True)
    sup.state = FlightState.HOVERING
    from flightctl.messages import Setpoint, VehicleState

    sup.hold = Setpoint(0, 0.0, 0.0, 1.0)
    meas = VehicleState(0, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0))
    for _ in range(cfg.fallback_streak):
        sup.observe_result(1)
    d = sup.decide(1.0, meas)
    assert d.kind == "hover" and d.probe and "solver_fallback_streak" in sup.failsafes
    sup.observe_result(0)
    assert sup.decide(1.01, meas).kind == "control"
