"""A real pymavlink ground station flies flightctl over the GCS face: arm, take off, move, land.

Vehicle link: inproc:// (the linear SITL plant in process) paced by the wall clock, so the face,
its UDP socket and the ground station all run in real time on 127.0.0.1.
"""

import math
import socket
import threading
import time

import pytest
from helpers import wait_until
from pymavlink import mavutil

from flightctl.fly import run_fly


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture()
def gcs_and_vehicle():
    port = free_port()
    gs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, dialect="common")
    done = threading.Event()
    result = {}

    def fly():
        result["doc"] = run_fly("inproc://", None, gcs=f"udpout:127.0.0.1:{port}", install_signals=False,
                                max_duration=60.0, stop=done.is_set)

    th = threading.Thread(target=fly, daemon=True)
    th.start()
    try:
        yield gs, result, done
    finally:
        done.set()
        th.join(timeout=20)
        gs.close()
    assert not th.is_alive()


def wait(gs, pred, timeout, types=None):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        gs.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        m = gs.recv_match(type=types, blocking=True, timeout=0.2)
        if m is not None and pred(m):
            return m
    raise AssertionError(f"timed out waiting for {types}")


def command(gs, cmd, *params):
    p = list(params) + [0.0] * (7 - len(params))
    gs.mav.command_long_send(1, 1, cmd, 0, *p)
    return wait(gs, lambda m: m.command == cmd, 2.0, "COMMAND_ACK")


def test_ground_station_arms_takes_off_moves_and_lands(gcs_and_vehicle):
    gs, result, done = gcs_and_vehicle
    hb = wait(gs, lambda m: m.get_srcSystem() == 1, 5.0, "HEARTBEAT")
    assert hb.type == mavutil.mavlink.MAV_TYPE_QUADROTOR
    assert not hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    ack = command(gs, mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, math.nan)
    assert ack.result == mavutil.mavlink.MAV_RESULT_DENIED  # not armed yet
    assert command(gs, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavutil.mavlink.MAV_RESULT_ACCEPTED
    wait(gs, lambda m: m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 3.0, "HEARTBEAT")
    ack = command(gs, mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.0)
    assert ack.result == mavutil.mavlink.MAV_RESULT_ACCEPTED
    wait(gs, lambda m: -m.z > 0.9, 10.0, "LOCAL_POSITION_NED")  # NED: z down
    # offboard position setpoint 1 m forward (NED x), 0.5 m right (NED y = -paper y)
    mask = 0b110111111000  # position only
    end = time.monotonic() + 12.0
    reached = False
    while time.monotonic() < end and not reached:
        gs.mav.set_position_target_local_ned_send(0, 1, 1, mavutil.mavlink.MAV_FRAME_LOCAL_NED, mask,
                                                  1.0, 0.5, -1.0, 0, 0, 0, 0, 0, 0, 0, 0)
        m = gs.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=0.1)
        reached = m is not None and abs(m.x - 1.0) < 0.1 and abs(m.y - 0.5) < 0.1
        gs.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    assert reached
    assert command(gs, mavutil.mavlink.MAV_CMD_NAV_LAND).result == mavutil.mavlink.MAV_RESULT_ACCEPTED
    wait(gs, lambda m: m.landed_state == mavutil.mavlink.MAV_LANDED_STATE_ON_GROUND, 15.0, "EXTENDED_SYS_STATE")
    wait(gs, lambda m: not m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 5.0, "HEARTBEAT")
    done.set()
    doc = wait_until(lambda: result.get("doc"), 20.0, "flightctl fly to end after the stop")
    assert doc["final_state"] == "LANDED"


def test_param_set_changes_the_live_fuzzy_gain(gcs_and_vehicle):
    gs, result, done = gcs_and_vehicle
    wait(gs, lambda m: m.get_srcSystem() == 1, 5.0, "HEARTBEAT")
    gs.mav.param_set_send(1, 1, b"FUZZY_GAIN", 0.5, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
    m = wait(gs, lambda m: m.param_id == "FUZZY_GAIN", 2.0, "PARAM_VALUE")
    assert m.param_value == pytest.approx(0.5)
    gs.mav.param_set_send(1, 1, b"FUZZY_GAIN", 7.0, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)  # out of range
    m = wait(gs, lambda m: m.param_id == "FUZZY_GAIN", 2.0, "PARAM_VALUE")
    assert m.param_value == pytest.approx(0.5)
    done.set()
    doc = wait_until(lambda: result.get("doc"), 10.0, "flightctl fly to end after the stop")
    assert any(e["kind"] == "param" and "FUZZY_GAIN = 0.5" in e["detail"] for e in doc["events"])
