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
    """Fly over ``link`` (a Transport, injected) or, without one, ``inproc://`` built by ``run_fly``."""
    return run_fly("inproc://" if link is None else link, mission, flight_cfg=cfg or read_flight_config(),
                   clock=LockstepClock(0.01), install_signals=False, max_duration=max_duration)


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


def test_a_link_factory_gets_the_options_run_fly_derives_from_the_uri():
    built = []

    def factory(uri, **options):
        built.append(SilentAfter(uri, silent_from=6.0, **options))  # the in-process plant and period come in
        return built[-1]

    doc = run_fly("inproc://", "square", clock=LockstepClock(0.01), install_signals=False, max_duration=60.0,
                  link_factory=factory)
    assert len(built) == 1 and built[0].period == 0.01 and not built[0].is_open  # run_fly closed it
    assert doc["failsafes"][:2] == ["link_lost_hover", "link_lost_land"] and doc["link"] == "inproc://"


def test_an_injected_link_takes_no_link_options():
    link = SilentAfter(**_inproc_options(0.01))
    with pytest.raises(ValueError, match="link_options"):
        run_fly(link, "square", clock=LockstepClock(0.01), install_signals=False, link_options={"period": 0.02})
    assert not link.is_open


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


def test_stop_request_lands_cleanly(monkeypatch):
    from flightctl.runtime import flight

    orig = flight.FlightSupervisor.decide

    def decide(self, t, meas):
        if t >= 3.0 and not self.stop_requested:
            self.request_stop("signal SIGTERM")
        return orig(self, t, meas)

    monkeypatch.setattr(flight.FlightSupervisor, "decide", decide)
    doc = fly("square")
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


def test_loop_scheduling_keys_are_read_and_checked(tmp_path):
    p = tmp_path / "flight.toml"
    p.write_text("[loop]\nrealtime_priority = 0\ncpu = 1\n")
    cfg = read_flight_config(p)
    assert (cfg.realtime_priority, cfg.cpu) == (0, 1)
    p.write_text("[loop]\ncpu = -1\n")
    assert read_flight_config(p).cpu is None
    p.write_text("[loop]\nrealtime_priority = 100\n")
    with pytest.raises(ConfigError, match=r"loop.realtime_priority.*\[0, 99\]"):
        read_flight_config(p)
    p.write_text("[loop]\nrealtime_priority = 1.5\n")
    with pytest.raises(ConfigError, match="loop.realtime_priority"):
        read_flight_config(p)


def test_a_wall_clock_flight_reports_how_its_loop_was_scheduled():
    from dataclasses import replace

    cfg = replace(read_flight_config(), realtime_priority=0, cpu=None)
    doc = run_fly("inproc://", "hover", flight_cfg=cfg, install_signals=False, max_duration=0.5)
    assert doc["loop"]["scheduling"]["policy"] == "normal"
    assert doc["loop"]["scheduling"]["priority"] == 0
    lockstep = fly("hover", max_duration=0.5)
    assert "scheduling" not in lockstep["loop"]  # simulated time: no thread to schedule
