"""A real pymavlink ground station (``mavutil``) against GcsServer over UDP on 127.0.0.1 only."""

from __future__ import annotations

import math
import os
import socket
import time
from collections.abc import Callable, Iterator
from dataclasses import replace
from typing import Any

import pytest

from flightctl.gcs import Arm, GcsFace, GcsServer, ParamSet, ParamSpec, SetPosition, Takeoff, Telemetry

PARAMS = {
    "FUZZY_GAIN": ParamSpec(1.0, 0.0, 5.0),
    "MPC_X_N": ParamSpec(10, 2, 50, integer=True),
    "MPC_X_Q": ParamSpec(1.0, 0.0, 100.0),
    "MPC_Y_N": ParamSpec(10, 2, 50, integer=True),
    "MPC_Y_Q": ParamSpec(1.0, 0.0, 100.0),
    "MPC_Z_N": ParamSpec(10, 2, 50, integer=True),
    "MPC_Z_Q": ParamSpec(1.0, 0.0, 100.0),
    "FS_LINK_TO": ParamSpec(0.5, 0.1, 5.0),
    "FS_LAND_TO": ParamSpec(3.0, 0.5, 30.0),
    "COM_OF_LOSS_T": ParamSpec(1.0, 0.1, 60.0),
    "NAV_DLL_ACT": ParamSpec(0, 0, 3, integer=True),
    "COM_DL_LOSS_T": ParamSpec(10.0, 1.0, 120.0),
}
HOME = (47.397742, 8.545594, 488.0)
DEADLINE_S = 8.0


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def mavutil(monkeypatch: pytest.MonkeyPatch) -> Iterator[Any]:
    """pymavlink's mavutil switched to MAVLink 2 / common for this test, restored afterwards."""
    from pymavlink import mavutil as mu

    old = mu.current_dialect
    old_env = os.environ.get("MAVLINK20")
    monkeypatch.setenv("MAVLINK20", "1")
    mu.set_dialect("common")
    try:
        yield mu
    finally:
        if old_env is None:
            os.environ.pop("MAVLINK20", None)
        mu.set_dialect(old)


class Vehicle:
    """A stand-in runtime: applies requests to the telemetry the face shows."""

    def __init__(self, server: GcsServer) -> None:
        self.server = server
        self.tel = Telemetry(t_us=0, home=HOME, battery_pct=80.0, battery_v=11.4)
        self.t0 = time.monotonic()
        self.requests: list[object] = []

    def step(self) -> None:
        now_us = int((time.monotonic() - self.t0) * 1e6)
        self.tel = replace(self.tel, t_us=now_us)
        for req in self.server.poll(now_us, self.tel):
            self.requests.append(req)
            if isinstance(req, Arm):
                self.tel = replace(self.tel, armed=req.arm)
            elif isinstance(req, Takeoff):
                self.tel = replace(self.tel, flight_state="TAKING_OFF", landed=False)
            elif isinstance(req, SetPosition):
                self.tel = replace(self.tel, setpoint=(req.x, req.y, req.z))


def pump(vehicle: Vehicle, gcs: Any, until: Callable[[Any], bool], timeout: float = DEADLINE_S) -> Any:
    """Run vehicle and ground station until ``until(msg)`` holds for a received message."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        vehicle.step()
        while (msg := gcs.recv_match(blocking=False)) is not None:
            if msg.get_type() != "BAD_DATA" and until(msg):
                return msg
        time.sleep(0.002)
    raise AssertionError("timed out waiting on the vehicle")


def is_ack(command: int) -> Callable[[Any], bool]:
    return lambda msg: msg.get_type() == "COMMAND_ACK" and msg.command == command


def test_mavutil_ground_station_udpout(mavutil: Any) -> None:
    mav = mavutil.mavlink
    port = free_udp_port()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
    server = GcsServer(f"udpout:127.0.0.1:{port}", GcsFace(dict(PARAMS)))
    try:
        vehicle = Vehicle(server)
        hb = pump(vehicle, gcs, lambda m: m.get_type() == "HEARTBEAT")
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
        assert hb.type == mav.MAV_TYPE_QUADROTOR and hb.autopilot == mav.MAV_AUTOPILOT_GENERIC
        assert hb.get_msgbuf()[0] == 0xFD  # MAVLink 2
        gcs.target_system, gcs.target_component = 1, 1
        gcs.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)

        # AUTOPILOT_VERSION on request
        gcs.mav.command_long_send(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
        ack = pump(vehicle, gcs, is_ack(mav.MAV_CMD_REQUEST_MESSAGE), 1.0)
        assert ack.result == mav.MAV_RESULT_ACCEPTED and ack.target_system == 255 and ack.target_component == 190
        av = pump(vehicle, gcs, lambda m: m.get_type() == "AUTOPILOT_VERSION", 1.0)
        assert av.capabilities & mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        assert av.capabilities & mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT

        # parameter list, then one set
        gcs.mav.param_request_list_send(1, 1)
        seen: dict[str, float] = {}

        def all_params(m: Any) -> bool:
            if m.get_type() == "PARAM_VALUE":
                assert m.param_count == len(PARAMS)
                seen[m.param_id] = m.param_value
            return len(seen) == len(PARAMS)

        pump(vehicle, gcs, all_params, 2.0)
        assert seen == {k: pytest.approx(v.value) for k, v in PARAMS.items()}
        gcs.param_set_send("FUZZY_GAIN", 2.0)
        pv = pump(vehicle, gcs, lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "FUZZY_GAIN", 1.0)
        assert pv.param_value == pytest.approx(2.0)
        assert ParamSet("FUZZY_GAIN", 2.0) in vehicle.requests

        # takeoff while disarmed is denied, within 0.5 s
        t_sent = time.monotonic()
        gcs.mav.command_long_send(1, 1, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 1.0)
        ack = pump(vehicle, gcs, is_ack(mav.MAV_CMD_NAV_TAKEOFF), 1.0)
        assert ack.result == mav.MAV_RESULT_DENIED and time.monotonic() - t_sent < 0.5

        # arm: ACK and the armed bit in the heartbeat
        gcs.mav.command_long_send(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        ack = pump(vehicle, gcs, is_ack(mav.MAV_CMD_COMPONENT_ARM_DISARM), 1.0)
        assert ack.result == mav.MAV_RESULT_ACCEPTED
        pump(vehicle, gcs, lambda m: m.get_type() == "HEARTBEAT" and m.base_mode & 128, 2.5)
        assert gcs.motors_armed()

        # takeoff with NaN altitude (the configured default)
        gcs.mav.command_long_send(1, 1, mav.MAV_CMD_NAV_TAKEOFF, 0, *([math.nan] * 7))
        ack = pump(vehicle, gcs, is_ack(mav.MAV_CMD_NAV_TAKEOFF), 1.0)
        assert ack.result == mav.MAV_RESULT_ACCEPTED
        assert Takeoff(None) in vehicle.requests
        hb = pump(vehicle, gcs, lambda m: m.get_type() == "HEARTBEAT", 2.5)
        assert (hb.custom_mode >> 16) & 0xFF == 4 and hb.custom_mode >> 24 == 2  # AUTO.TAKEOFF
        es = pump(vehicle, gcs, lambda m: m.get_type() == "EXTENDED_SYS_STATE", 2.5)
        assert es.landed_state == mav.MAV_LANDED_STATE_TAKEOFF

        # a setpoint in NED arrives in the paper frame; unknown commands are UNSUPPORTED, never silent
        gcs.mav.set_position_target_local_ned_send(0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 0b1001_1111_1000,
                                                   1.0, 0.5, -1.2, 0, 0, 0, 0, 0, 0, 0, 0)
        gcs.mav.command_long_send(1, 1, mav.MAV_CMD_DO_REPOSITION, 0, 0, 0, 0, 0, 0, 0, 0)
        ack = pump(vehicle, gcs, is_ack(mav.MAV_CMD_DO_REPOSITION), 1.0)
        assert ack.result == mav.MAV_RESULT_UNSUPPORTED
        assert SetPosition(1.0, -0.5, pytest.approx(1.2), 0.0) in vehicle.requests  # type: ignore[arg-type]
        gcs.mav.mission_request_list_send(1, 1)
        mc = pump(vehicle, gcs, lambda m: m.get_type() == "MISSION_COUNT", 1.0)
        assert mc.count == 0
    finally:
        server.close()
        gcs.close()


def test_mavutil_ground_station_udpin(mavutil: Any) -> None:
    """The server binds; the ground station speaks first; replies and streams go to it."""
    mav = mavutil.mavlink
    port = free_udp_port()
    server = GcsServer(f"udpin:127.0.0.1:{port}", GcsFace(dict(PARAMS)))
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255, source_component=190)
    try:
        vehicle = Vehicle(server)
        vehicle.step()
        assert server.peer is None  # nobody spoke yet: nothing is streamed
        gcs.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        hb = pump(vehicle, gcs, lambda m: m.get_type() == "HEARTBEAT", 3.0)
        assert hb.get_srcSystem() == 1
        assert server.face.gcs_seen
        gcs.mav.command_long_send(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        ack = pump(vehicle, gcs, is_ack(mav.MAV_CMD_COMPONENT_ARM_DISARM), 1.0)
        assert ack.result == mav.MAV_RESULT_ACCEPTED
        assert Arm(True) in vehicle.requests
    finally:
        server.close()
        gcs.close()
