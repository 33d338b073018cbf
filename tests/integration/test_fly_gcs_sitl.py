"""The pymavlink ground station flies ``fly --link sitl://`` (the lockstep SITL over real UDP).

``run_fly("sitl://127.0.0.1:PORT", None, gcs=...)`` paced by the wall clock; the lockstep server keeps
simulated time equal to controller time. The ground station sees the heartbeat, lists and sets
parameters, arms, takes off, moves the setpoint with SET_POSITION_TARGET_LOCAL_NED, lands and sees the
disarm; with signing on an unsigned arm is rejected and a signed one accepted. 127.0.0.1 only.
"""

import socket
import threading
import time

import pytest
from helpers import wait_until
from pymavlink import mavutil

from flightctl.fly import run_fly
from sitl.lockstep import LockstepServer

MAV = mavutil.mavlink
KEY = bytes(range(1, 33))


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _rig(key_file=None):
    srv = LockstepServer(port=0).start()
    port = free_port()
    gs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, dialect="common")
    done = threading.Event()
    result = {}

    def fly():
        try:
            result["doc"] = run_fly(srv.uri, None, gcs=f"udpout:127.0.0.1:{port}", install_signals=False,
                                    max_duration=90.0, stop=done.is_set, mavlink_key=key_file)
        except BaseException as exc:  # surfaced by the test
            result["error"] = exc

    th = threading.Thread(target=fly, daemon=True)
    th.start()
    return srv, gs, done, result, th


@pytest.fixture()
def rig():
    srv, gs, done, result, th = _rig()
    try:
        yield gs, result, done, srv
    finally:
        done.set()
        th.join(timeout=20)
        gs.close()
        srv.stop()
    assert not th.is_alive()
    assert "error" not in result, result.get("error")


@pytest.fixture()
def signed_rig(tmp_path):
    key_file = tmp_path / "key"
    key_file.write_text(KEY.hex() + "\n")
    key_file.chmod(0o600)
    srv, gs, done, result, th = _rig(key_file)
    try:
        yield gs, result, done, srv
    finally:
        done.set()
        th.join(timeout=20)
        gs.close()
        srv.stop()
    assert not th.is_alive()
    assert "error" not in result, result.get("error")


def wait(gs, pred, timeout, types=None):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        gs.mav.heartbeat_send(MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        m = gs.recv_match(type=types, blocking=True, timeout=0.2)
        if m is not None and pred(m):
            return m
    raise AssertionError(f"timed out waiting for {types}")


def command(gs, cmd, *params, timeout=2.0):
    p = list(params) + [0.0] * (7 - len(params))
    gs.mav.command_long_send(1, 1, cmd, 0, *p)
    return wait(gs, lambda m: m.command == cmd, timeout, "COMMAND_ACK")


def params(gs, timeout=5.0):
    gs.mav.param_request_list_send(1, 1)
    got = {}
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = gs.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
        if m is not None:
            got[m.param_id] = m.param_value
            if len(got) == m.param_count:
                return got
    raise AssertionError(f"only {len(got)} parameters")


def test_ground_station_flies_the_lockstep_sitl(rig):
    gs, result, done, srv = rig
    hb = wait(gs, lambda m: m.get_srcSystem() == 1, 5.0, "HEARTBEAT")
    assert hb.type == MAV.MAV_TYPE_QUADROTOR and not hb.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED
    table = params(gs)
    assert {"FUZZY_GAIN", "MPC_X_N", "MPC_X_UMAX", "MPC_Z_PMAX"} <= set(table)
    gs.mav.param_set_send(1, 1, b"MPC_X_UMAX", 0.4, MAV.MAV_PARAM_TYPE_REAL32)
    m = wait(gs, lambda m: m.param_id == "MPC_X_UMAX", 2.0, "PARAM_VALUE")
    assert m.param_value == pytest.approx(0.4)
    assert command(gs, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == MAV.MAV_RESULT_ACCEPTED
    wait(gs, lambda m: m.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED, 3.0, "HEARTBEAT")
    assert command(gs, MAV.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.0).result == MAV.MAV_RESULT_ACCEPTED
    wait(gs, lambda m: -m.z > 0.9, 10.0, "LOCAL_POSITION_NED")
    mask = 0b110111111000  # position only
    end = time.monotonic() + 12.0
    reached = False
    while time.monotonic() < end and not reached:
        gs.mav.set_position_target_local_ned_send(0, 1, 1, MAV.MAV_FRAME_LOCAL_NED, mask,
                                                  1.0, 0.5, -1.0, 0, 0, 0, 0, 0, 0, 0, 0)
        m = gs.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=0.1)
        reached = m is not None and abs(m.x - 1.0) < 0.1 and abs(m.y - 0.5) < 0.1
        gs.mav.heartbeat_send(MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    assert reached
    assert command(gs, MAV.MAV_CMD_NAV_LAND).result == MAV.MAV_RESULT_ACCEPTED
    wait(gs, lambda m: m.landed_state == MAV.MAV_LANDED_STATE_ON_GROUND, 15.0, "EXTENDED_SYS_STATE")
    wait(gs, lambda m: not m.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED, 5.0, "HEARTBEAT")
    assert srv.stats["steps"] > 100  # the SITL did the stepping, in lockstep
    assert srv.stats["out_of_sequence"] == 0
    done.set()
    wait_until(lambda: "doc" in result or "error" in result, 10.0, "flightctl fly to end after the stop")
    doc = result.get("doc")
    assert doc is not None, result.get("error")
    assert doc["link"].startswith("sitl://") and doc["final_state"] == "LANDED"
    assert any(e["kind"] == "param" and e["detail"].startswith("MPC_X_UMAX = 0.4") for e in doc["events"])
    assert any(e["kind"] == "security" and "unauthenticated" in e["detail"] for e in doc["events"])


def test_with_signing_an_unsigned_arm_is_rejected_and_a_signed_one_accepted(signed_rig):
    gs, result, done, srv = signed_rig
    wait(gs, lambda m: m.get_srcSystem() == 1, 5.0, "HEARTBEAT")  # our unsigned heartbeats still pass
    gs.mav.command_long_send(1, 1, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    with pytest.raises(AssertionError):
        wait(gs, lambda m: m.command == MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1.5, "COMMAND_ACK")
    hb = wait(gs, lambda m: m.get_srcSystem() == 1, 3.0, "HEARTBEAT")
    assert not hb.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED
    gs.setup_signing(KEY, sign_outgoing=True)
    ack = command(gs, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == MAV.MAV_RESULT_ACCEPTED and ack.get_signed()
    wait(gs, lambda m: m.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED, 3.0, "HEARTBEAT")
    done.set()
