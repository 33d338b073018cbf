"""The AR.Drone driver over a bad Wi-Fi link: the SITL drone on 127.0.0.1 with seeded impairments
(loss, delay with jitter and so reordering, outages) on the real UDP path, both directions."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable

import pytest
from helpers import ardrone_uri, sitl_drone

from flightctl.fly import run_fly
from flightctl.links.ardrone import ArdroneTransport
from flightctl.messages import HOVER_COMMAND, VehicleState
from flightctl.runtime.flight import read_flight_config
from sitl.server import ArdroneServer

JITTER = "delay=20ms,jitter=10ms"
MISSION = """
[mission]
name = "wifi"
[[leg]]
x = 0.5
y = 0.0
z = 1.0
hold_s = 2.0
"""


def drone(impair: str, seed: int = 1) -> contextlib.AbstractContextManager[ArdroneServer]:
    return sitl_drone(impair=impair, impair_seed=seed)



def link_to(srv: ArdroneServer, **vehicle: float) -> ArdroneTransport:
    return ArdroneTransport(ardrone_uri(srv), vehicle={"ftrim": False, **vehicle})


def fly_until(link: ArdroneTransport, done: Callable[[VehicleState], bool], within: float) -> VehicleState | None:
    """The control loop's rhythm (read, send hover, 100 Hz) until ``done(state)``; None after ``within`` s."""
    end = time.monotonic() + within
    while time.monotonic() < end:
        st = link.read_state(0.005)
        link.send(HOVER_COMMAND)
        if st is not None and done(st):
            return st
        time.sleep(0.005)
    return None


def stale(srv: ArdroneServer) -> tuple[int, int]:
    with srv.lock:
        s = srv.firmware.session
        return s.commands_rejected, s.commands_accepted


def mission(tmp_path) -> str:
    m = tmp_path / "wifi.toml"
    m.write_text(MISSION)
    return str(m)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_takeoff_under_jitter_with_reordering(seed):
    # a cycle every send (100 Hz) under 20 +- 10 ms: datagrams overtake each other all the time
    with drone(JITTER, seed) as srv, link_to(srv, at_period_s=0.0) as link:
        fly_until(link, lambda s: False, within=1.0)
        assert srv.impairment_stats()["up"]["reordered"] > 0  # type: ignore[index]  # datagrams overtake
        assert stale(srv)[0] > 0  # and the drone drops the overtaken ones
        link.takeoff()
        st = fly_until(link, lambda s: s.flying, within=5.0)
        assert st is not None, f"not flying: {link.drain_events()}"
        events = link.drain_events()
        assert any(d.startswith("takeoff REF confirmed") for _, d in events), events


def test_takeoff_through_an_outage_at_the_moment_of_takeoff():
    with drone(JITTER, 4) as srv, link_to(srv) as link:
        assert fly_until(link, lambda s: s.landed, within=2.0) is not None
        with srv.lock:
            srv.impairment.outages.force(srv.now_us(), 0.5)  # type: ignore[union-attr]
        t0 = time.monotonic()
        link.takeoff()  # the first REFs go into the outage and are lost
        st = fly_until(link, lambda s: s.flying, within=5.0)
        assert st is not None
        assert time.monotonic() - t0 >= 0.5
        confirmed = [d for _, d in link.drain_events() if d.startswith("takeoff REF confirmed")]
        assert len(confirmed) == 1
        cycles = int(confirmed[0].split(" after ")[1].split()[0])
        assert cycles >= 20  # 20 ms cycles through 0.5 s of outage
        assert srv.impairment_stats()["outages"] == 1  # type: ignore[index]
        assert srv.truth().position[2] > 0.0 or fly_until(link, lambda s: s.position[2] > 0.2, 5.0)


def test_stale_commands_fall_to_about_zero_under_jitter():
    with drone(JITTER, 5) as srv, link_to(srv) as link:  # cycles at most every 20 ms (the default)
        link.takeoff()
        assert fly_until(link, lambda s: s.flying, within=5.0) is not None
        fly_until(link, lambda s: False, within=2.0)
        rejected, accepted = stale(srv)
    assert accepted > 80 and rejected <= 0.01 * accepted, (rejected, accepted)
    with drone(JITTER, 5) as srv, link_to(srv, at_period_s=0.0) as link:  # the same at 100 Hz
        link.takeoff()
        fly_until(link, lambda s: False, within=2.0)
        rejected, accepted = stale(srv)
    assert rejected > 0.05 * accepted  # 10 ms apart under +- 10 ms jitter: about 1 in 8 overtaken


@pytest.mark.parametrize("seed", [1, 2])
def test_config_is_acknowledged_under_loss(seed):
    with drone("loss=0.3", seed) as srv:
        link = link_to(srv, euler_angle_max=0.3, control_vz_max=800.0)
        link.open()  # raises unless every CONFIG was acknowledged
        try:
            with srv.lock:
                cfg = dict(srv.firmware.session.config)
            assert cfg["control:euler_angle_max"] == repr(0.3)
            assert cfg["control:control_vz_max"] == repr(800.0)
            assert cfg["general:navdata_demo"] == ("TRUE" if link.navdata_demo else "FALSE")  # the configured mode
            d = link.health().detail
            assert d["config_timeouts"] == 0
            assert d["config_retries"] > 0  # 30 % loss: some CONFIG or CTRL went again
        finally:
            link.close()


def test_bootstrap_survives_the_loss_of_the_wakeup_and_the_first_navdata():
    with drone("delay=5ms", 1) as srv:
        with srv.lock:
            srv.impairment.outages.force(srv.now_us(), 0.6)  # type: ignore[union-attr]
        link = link_to(srv)
        link.open()  # the first wake-ups are lost; they are sent again until navdata comes
        try:
            assert srv.stats["wakeups"] >= 1
            assert srv.impairment_stats()["up"]["lost_outage"] >= 2  # type: ignore[index]
            assert fly_until(link, lambda s: s.landed, within=2.0) is not None
        finally:
            link.close()


def test_landing_completes_under_30_percent_loss(tmp_path):
    with drone("loss=0.3", 3) as srv:
        doc = run_fly(ardrone_uri(srv), mission(tmp_path), install_signals=False, max_duration=40.0)
        assert doc["final_state"] == "LANDED", doc["events"]
        assert doc["failsafes"] == []
        assert srv.truth().position[2] < 0.05  # landed in the SITL too
    details = [e["detail"] for e in doc["events"] if e["kind"] == "link"]
    assert any(d.startswith("land REF confirmed") for d in details), details


@pytest.mark.parametrize(("outage", "failsafes"), [(0.3, []), (0.8, ["link_lost_hover"])])
def test_an_outage_shorter_than_link_timeout_fires_no_failsafe(tmp_path, outage, failsafes):
    cfg = read_flight_config()
    # 0.3 s, the Wi-Fi's typical drop-out: with the navdata period (67 ms), the delay and the
    # scheduling on top, the gap in states stays inside link_timeout; 0.8 s does not
    assert (outage + 0.15 < cfg.link_timeout) == (not failsafes)
    with drone(JITTER, 6) as srv:
        forced = {"done": False}

        def stop() -> bool:
            if not forced["done"] and srv.truth().position[0] > 0.2:  # the mission is under way
                with srv.lock:
                    srv.impairment.outages.force(srv.now_us(), outage)  # type: ignore[union-attr]
                forced["done"] = True
            return False

        doc = run_fly(ardrone_uri(srv), mission(tmp_path), flight_cfg=cfg, install_signals=False,
                      max_duration=40.0, stop=stop)
        assert forced["done"] and srv.impairment_stats()["outages"] == 1  # type: ignore[index]
    assert doc["failsafes"] == failsafes, doc["events"]
    assert doc["final_state"] == "LANDED"


def test_a_land_on_the_way_out_goes_out_in_several_cycles():
    with drone("loss=0.3", 2) as srv:
        link = link_to(srv)
        link.open()
        try:
            link.takeoff()
            assert fly_until(link, lambda s: s.flying, within=5.0) is not None
            sent: list[bytes] = []
            link.raw_hook = lambda way, data: sent.append(data) if way == "tx" else None
            link.land()  # and close at once, as the runtime does when it crashes
        finally:
            link.close()
        lands = [d for d in sent if b"AT*REF=" in d and b",290717696" in d]
        assert len(lands) >= 3, sent  # one lost datagram does not lose the landing
        time.sleep(0.2)
        with srv.lock:
            assert not srv.firmware.session.takeoff_requested  # the drone is landing
