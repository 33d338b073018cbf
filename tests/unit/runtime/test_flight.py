"""Flight state machine and failsafes, flown over inproc:// in lockstep (simulated time)."""

from dataclasses import replace

import pytest

from flightctl.config import ConfigError
from flightctl.fly import _inproc_options, run_fly
from flightctl.links.inproc import InprocTransport
from flightctl.runtime.clock import LockstepClock
from flightctl.runtime.flight import FlightConfig, read_flight_config


class SilentAfter(InprocTransport):
    """The in-process plant whose vehicle state stops arriving after ``silent_from`` seconds."""

    def __init__(self, uri="inproc://", silent_from=5.0, silent_until=1e9, **kw):
        super().__init__(uri, **kw)
        self.silent_from = silent_from
        self.silent_until = silent_until

    def _read_state(self, timeout):
        if self.silent_from <= self.plant.t < self.silent_until:
            return None
        return super()._read_state(timeout)


def fly(mission="square", link=None, cfg=None, max_duration=120.0):
    cfg = cfg or read_flight_config()
    opts = {"link_options": {}} if link is None else {}
    if link is not None:
        from flightctl import links

        links.REGISTRY["inproc-test"] = (__name__, "_Factory")
        _Factory.instance = link
        return run_fly("inproc-test://", mission, flight_cfg=cfg, clock=LockstepClock(0.01),
                       install_signals=False, max_duration=max_duration)
    return run_fly("inproc://", mission, flight_cfg=cfg, clock=LockstepClock(0.01), install_signals=False,
                   max_duration=max_duration, **opts)


class _Factory:
    instance = None

    def __new__(cls, uri, **kw):
        return cls.instance


def kinds(doc):
    return [e["detail"] for e in doc["events"] if e["kind"] == "state"]


def test_square_mission_goes_through_every_state_and_lands():
    doc = fly("square")
    assert doc["final_state"] == "LANDED"
    seq = kinds(doc)
    assert [s.split(" (")[0] for s in seq] == [
        "LANDED -> TAKING_OFF", "TAKING_OFF -> HOVERING", "HOVERING -> MISSION", "MISSION -> LANDING",
        "LANDING -> LANDED"]
    assert doc["failsafes"] == []
    assert doc["metrics"]["final_abs_error"]["x"] < 0.05
    assert doc["time_in_state_s"]["MISSION"] == pytest.approx(20.0, abs=0.05)


def test_link_loss_hovers_then_lands():
    link = SilentAfter(silent_from=6.0, **_inproc_options(0.01))
    doc = fly("square", link=link)
    fs = doc["failsafes"]
    assert fs[:2] == ["link_lost_hover", "link_lost_land"]
    ev = {e["detail"].split(":")[0]: e["t"] for e in doc["events"] if e["kind"] == "failsafe"}
    assert ev["link_lost_hover"] == pytest.approx(6.5, abs=0.02)
    assert ev["link_lost_land"] == pytest.approx(11.0, abs=0.02)
    assert link.plant.truth().position[2] <= 0.05  # it did come down


def test_short_dropout_recovers_and_mission_completes():
    link = SilentAfter(silent_from=6.0, silent_until=6.3, **_inproc_options(0.01))
    doc = fly("square", link=link)
    assert doc["final_state"] == "LANDED"
    assert doc["failsafes"] == []
    assert doc["loop"]["missed_reads"] == pytest.approx(30, abs=1)


def test_low_battery_lands():
    class LowBattery(InprocTransport):
        def _read_state(self, timeout):
            s = super()._read_state(timeout)
            return replace(s, battery_pct=10.0 if self.plant.t > 4.0 else 80.0)

    doc = fly("square", link=LowBattery(**_inproc_options(0.01)))
    assert "low_battery" in doc["failsafes"]
    assert doc["final_state"] == "LANDED"


def test_stop_request_lands_cleanly():
    from flightctl.runtime import flight

    orig = flight.FlightSupervisor.decide

    def decide(self, t, meas):
        if t >= 3.0 and not self.stop_requested:
            self.request_stop("signal SIGTERM")
        return orig(self, t, meas)

    flight.FlightSupervisor.decide = decide
    try:
        doc = fly("square")
    finally:
        flight.FlightSupervisor.decide = orig
    assert "stop" in doc["failsafes"] and doc["final_state"] == "LANDED"
    assert doc["time_in_state_s"].get("MISSION", 0.0) < 2.0


def test_bad_flight_config_names_key(tmp_path):
    p = tmp_path / "flight.toml"
    p.write_text("[failsafe]\nlink_timeout = 2.0\nland_timeout = 1.0\n")
    with pytest.raises(ConfigError, match="failsafe.land_timeout"):
        read_flight_config(p)
    p.write_text("[loop]\nrate_hz = 0\n")
    with pytest.raises(ConfigError, match=r"loop.rate_hz.*\[1, 1000\]"):
        read_flight_config(p)


def test_flightconfig_defaults_match_the_file():
    assert read_flight_config() == FlightConfig()
