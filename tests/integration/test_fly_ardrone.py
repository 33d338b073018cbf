"""`fly` end to end: the real AR.Drone driver against the SITL drone over UDP on 127.0.0.1, paced by
the wall clock (the same code path as a real flight)."""

from dataclasses import replace

import pytest
from helpers import ardrone_uri, sitl_drone, wait_until

from flightctl.fly import run_fly
from flightctl.runtime.flight import read_flight_config

MISSION = """
[mission]
name = "short"
[[leg]]
x = 0.8
y = 0.0
z = 1.0
hold_s = 4.0
[[leg]]
x = 0.8
y = 0.6
z = 1.0
hold_s = 4.0
"""


@pytest.fixture()
def drone():
    with sitl_drone() as srv:
        yield srv



def test_takeoff_waypoints_and_landing_over_udp(drone, tmp_path):
    m = tmp_path / "short.toml"
    m.write_text(MISSION)
    doc = run_fly(ardrone_uri(drone), m, install_signals=False, max_duration=40.0, log=tmp_path / "f.mcap",
                  log_raw=True)
    states = [e["detail"].split(" (")[0] for e in doc["events"] if e["kind"] == "state"]
    assert states == ["LANDED -> TAKING_OFF", "TAKING_OFF -> HOVERING", "HOVERING -> MISSION",
                      "MISSION -> LANDING", "LANDING -> LANDED"]
    assert doc["final_state"] == "LANDED" and doc["failsafes"] == []
    # the second waypoint is reached: dead-reckoned position near (0.8, 0.6, 1.0) at the end of the mission
    assert doc["metrics"]["final_abs_error"]["x"] < 0.15
    assert doc["metrics"]["final_abs_error"]["z"] < 0.1
    assert doc["link_health"]["malformed"] == 0 and doc["link_health"]["packets_rx"] > 100
    truth = drone.truth()
    assert truth.position[2] < 0.05  # landed in the SITL too
    from flightctl.logs.review import summary

    s = summary(tmp_path / "f.mcap")
    assert s["time_in_state_s"]["MISSION"] == pytest.approx(8.0, abs=0.2)
    from flightctl.logs.review import read_log

    raw = [msg for msg in read_log(tmp_path / "f.mcap").messages.get("/link/raw", [])]
    assert len(raw) > 100  # AT datagrams out, navdata in: a replayable record of the link


def test_lost_navdata_hovers_then_lands(drone, tmp_path):
    m = tmp_path / "short.toml"
    m.write_text(MISSION)
    cfg = replace(read_flight_config(), land_timeout=2.0, land_wait=3.0)
    cut = {"done": False}

    def stop():
        # cut the navdata stream once the mission is under way (the drone keeps flying)
        if not cut["done"] and drone.truth().position[0] > 0.3:
            drone.navdata_enabled = False
            cut["done"] = True
        return False

    doc = run_fly(ardrone_uri(drone), m, flight_cfg=cfg, install_signals=False, max_duration=40.0, stop=stop)
    assert cut["done"]
    assert doc["failsafes"][:2] == ["link_lost_hover", "link_lost_land"]
    fs = {e["detail"].split(":")[0]: e["t"] for e in doc["events"] if e["kind"] == "failsafe"}
    assert 1.4 <= fs["link_lost_land"] - fs["link_lost_hover"] <= 1.7  # 2.0 s - 0.5 s
    drone.navdata_enabled = True
    # the land command got through: it came down
    wait_until(lambda: drone.truth().position[2] <= 0.05, 6.0, "the drone to come down to 5 cm after the land")
