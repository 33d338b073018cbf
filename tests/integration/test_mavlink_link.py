"""mavlink:// against the SITL's MAVLink vehicle over real UDP on 127.0.0.1: take-off, waypoints, land
through flightctl's one loop (``run_fly``), plus signing (signed accepted, unsigned rejected, counted)."""

import socket
import time

import pytest

from flightctl.fly import run_fly
from flightctl.links.mavlink import MavlinkTransport, command_to_attitude_target
from flightctl.messages import Command
from protocols.mavlink import new_codec
from protocols.units import climb_rate_to_thrust, quaternion_to_euler, thrust_to_climb_rate
from sitl.mavlink_vehicle import MavlinkVehicleServer

MISSION = """
[mission]
name = "short"
[[leg]]
x = 0.8
y = 0.0
z = 1.0
hold_s = 3.0
[[leg]]
x = 0.8
y = 0.5
z = 1.0
hold_s = 3.0
"""
KEY = bytes(range(100, 132))
STATES = ["LANDED -> TAKING_OFF", "TAKING_OFF -> HOVERING", "HOVERING -> MISSION", "MISSION -> LANDING",
          "LANDING -> LANDED"]


@pytest.fixture()
def mission(tmp_path):
    m = tmp_path / "short.toml"
    m.write_text(MISSION)
    return m


def _states(doc):
    return [e["detail"].split(" (")[0] for e in doc["events"] if e["kind"] == "state"]


def test_setpoint_mapping_round_trips():
    cmd = Command(0, theta_in=0.1, phi_in=-0.05, v_z_in=0.6, yaw_rate=0.3)
    f = command_to_attitude_target(cmd, yaw_ned=0.4)
    roll, pitch, yaw = quaternion_to_euler(f.q)
    assert (roll, pitch, yaw) == pytest.approx((0.05, -0.1, 0.4))  # NED: roll = -phi_in, pitch = -theta_in
    assert f.body_yaw_rate == pytest.approx(-0.3) and f.type_mask == 0b011
    assert thrust_to_climb_rate(f.thrust) == pytest.approx(0.6)
    assert climb_rate_to_thrust(0.0) == 0.5 and climb_rate_to_thrust(-1.5) == 0.0 and climb_rate_to_thrust(9) == 1.0
    assert thrust_to_climb_rate(climb_rate_to_thrust(-0.7)) == pytest.approx(-0.7)


def test_flies_takeoff_waypoints_land_over_udp(mission):
    srv = MavlinkVehicleServer("udpin:127.0.0.1:0", seed=1).start()
    try:
        doc = run_fly(f"mavlink://udpout:127.0.0.1:{srv.address[1]}", mission, install_signals=False,
                      max_duration=30)
        truth = srv.truth()
        events = list(srv.vehicle.model.events)
        stats = dict(srv.vehicle.stats)
    finally:
        srv.stop()
    assert _states(doc) == STATES
    assert doc["final_state"] == "LANDED" and doc["failsafes"] == []
    assert doc["metrics"]["final_abs_error"]["x"] < 0.15 and doc["metrics"]["final_abs_error"]["z"] < 0.1
    assert doc["link_health"]["malformed"] == 0 and doc["link_health"]["packets_rx"] > 200
    assert "offboard" in events and events[-1] == "landed, disarmed"
    assert truth.position[2] < 0.05 and abs(truth.position[0] - 0.8) < 0.15
    assert stats["setpoints"] > 300 and stats["rejected"] == 0


def test_signed_flight_rejects_unsigned_commands(mission):
    srv = MavlinkVehicleServer("udpin:127.0.0.1:0", seed=2, key=KEY).start()
    injector = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    plain = new_codec(255, 190)
    sent = {"n": 0}

    def inject():  # an unsigned force-disarm while flying: must be rejected and counted, never applied
        if sent["n"] < 3 and srv.truth().position[2] > 0.8:
            sent["n"] += 1
            injector.sendto(bytes(plain.command_long_encode(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0).pack(plain)),
                            srv.address)
        return False

    try:
        doc = run_fly(f"mavlink://udpout:127.0.0.1:{srv.address[1]}", mission, install_signals=False,
                      max_duration=30, link_options={"key": KEY}, stop=inject)
        stats = dict(srv.vehicle.stats)
        sig = srv.vehicle.signing()
    finally:
        injector.close()
        srv.stop()
    assert sent["n"] == 3
    assert _states(doc) == STATES and doc["final_state"] == "LANDED"
    assert stats["rejected"] >= 3 and stats["setpoints"] > 300  # signed setpoints went through
    assert sig["good"] > 300 and "motors cut" not in srv.vehicle.model.events


def test_signed_link_rejects_an_unsigned_vehicle():
    srv = MavlinkVehicleServer("udpin:127.0.0.1:0", seed=3).start()  # no key: sends unsigned telemetry
    link = MavlinkTransport(f"mavlink://udpout:127.0.0.1:{srv.address[1]}", key=KEY, connect_timeout=3)
    try:
        link.open()  # unsigned HEARTBEAT may pass (allow-listed), so the link opens
        t_end = time.monotonic() + 0.6
        states = 0
        while time.monotonic() < t_end:
            states += link.read_state(0.05) is not None
        h = link.health()
    finally:
        link.close()
        srv.stop()
    assert states == 0  # unsigned ATTITUDE / LOCAL_POSITION_NED are all rejected
    assert h.detail["signing_rejected"] > 20 and h.malformed == 0
