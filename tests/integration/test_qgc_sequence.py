"""QGroundControl's connect sequence, replayed with pymavlink: every step gets an answer or a quick
UNSUPPORTED within 0.5 s, so QGC's progress bar never waits out a retry timer.

What QGC sends (``mavlink/qgroundcontrol:src/Vehicle/InitialConnectStateMachine.cc`` and the managers
it drives; see docs/mavlink-vehicle.md), as system 255 component 190:

1. REQUEST_MESSAGE(AUTOPILOT_VERSION) to component 1 (and MAV_CMD_REQUEST_PROTOCOL_VERSION).
2. Standard modes: REQUEST_MESSAGE(AVAILABLE_MODES = 435, p2 = mode index 1) (``StandardModes::requestMode``).
3. Component information: REQUEST_MESSAGE(COMPONENT_METADATA = 397), then the deprecated
   COMPONENT_INFORMATION (395) (``RequestMetaDataTypeStateMachine``), then MAVFTP downloads.
4. PARAM_REQUEST_LIST, then PARAM_REQUEST_READ by index for any it missed.
5. MISSION_REQUEST_LIST for the mission, then the fence and the rally points (types 0, 1, 2), then
   MISSION_ACK.
6. While connected: HOME_POSITION requests, SET_MESSAGE_INTERVAL, REQUEST_DATA_STREAM (legacy,
   for ArduPilot), TIMESYNC, SYSTEM_TIME, camera/flight-information probes.

The vehicle is ``flightctl fly`` over inproc:// with ``--gcs udpout:127.0.0.1:PORT`` (QGC listens on
its UDP port). One vehicle for the whole module; each step is its own test.
"""

from __future__ import annotations

import math
import socket
import threading
import time
from collections.abc import Callable
from typing import Any

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mav

from flightctl.fly import run_fly

QGC_SYSID, QGC_COMPID = 255, mav.MAV_COMP_ID_MISSIONPLANNER  # 190
DEADLINE_S = 0.5  # MAVSDK/QGC retry after 0.5 s without an answer
MSG_AVAILABLE_MODES = 435
MSG_COMPONENT_METADATA = 397
MSG_COMPONENT_INFORMATION = 395
MSG_CURRENT_EVENT_SEQUENCE = 411
FTP_NAK, FTP_ACK = 129, 128


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Qgc:
    """A pymavlink ground station with QGC's identity that times each request's first answer."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=QGC_SYSID,
                                               source_component=QGC_COMPID, dialect="common")
        self._last_hb = 0.0

    @property
    def mav(self) -> Any:
        # pymavlink swaps its encoder for a MAVLink 2 one when the first v2 frame arrives: always use
        # the current one, so requests go out as MAVLink 2 with their extension fields (mission_type)
        return self.conn.mav

    def heartbeat(self, force: bool = False) -> None:
        now = time.monotonic()
        if force or now - self._last_hb >= 0.5:
            self._last_hb = now
            self.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE)

    def drain(self) -> None:
        while self.conn.recv_match(blocking=False) is not None:
            pass

    def wait(self, pred: Callable[[Any], bool], timeout: float, types: Any = None) -> tuple[Any, float] | None:
        """(message, seconds) for the first vehicle message matching ``pred`` within ``timeout``, else None."""
        t0 = time.monotonic()
        end = t0 + timeout
        while (left := end - time.monotonic()) > 0:
            self.heartbeat()
            m = self.conn.recv_match(type=types, blocking=True, timeout=min(0.05, left))
            if m is None or m.get_type() == "BAD_DATA":
                continue
            if m.get_srcSystem() == 1 and m.get_srcComponent() == 1 and pred(m):
                return m, time.monotonic() - t0
        return None

    def command(self, cmd: int, *params: float, target_component: int = 1) -> tuple[Any, float]:
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        self.drain()
        self.mav.command_long_send(1, target_component, cmd, 0, *p)
        got = self.wait(lambda m: m.command == cmd, DEADLINE_S, "COMMAND_ACK")
        assert got is not None, f"no COMMAND_ACK for command {cmd} within {DEADLINE_S} s"
        ack, dt = got
        assert ack.target_system == QGC_SYSID and ack.target_component == QGC_COMPID, "ACK not addressed to QGC"
        return ack, dt

    def request_message(self, msg_id: int, p2: float = 0.0) -> tuple[Any, float]:
        return self.command(mav.MAV_CMD_REQUEST_MESSAGE, msg_id, p2)

    def close(self) -> None:
        self.conn.close()


@pytest.fixture(scope="module")
def qgc():
    port = free_port()
    gs = Qgc(port)
    done = threading.Event()
    result: dict[str, Any] = {}

    def fly() -> None:
        try:
            result["doc"] = run_fly("inproc://", None, gcs=f"udpout:127.0.0.1:{port}", install_signals=False,
                                    max_duration=55.0, stop=done.is_set)
        except BaseException as exc:
            result["error"] = exc

    th = threading.Thread(target=fly, name="flightctl-fly", daemon=True)
    th.start()
    try:
        gs.heartbeat(force=True)
        hb = gs.wait(lambda m: True, 10.0, "HEARTBEAT")
        assert hb is not None, "no vehicle HEARTBEAT from 1:1"
        assert gs.conn.WIRE_PROTOCOL_VERSION == "2.0"
        yield gs
    finally:
        done.set()
        th.join(timeout=20)
        gs.close()
    assert not th.is_alive(), "flightctl fly did not stop"
    assert "error" not in result, result.get("error")


ANSWERED = (mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_UNSUPPORTED, mav.MAV_RESULT_DENIED, mav.MAV_RESULT_FAILED)


# -- what MultiVehicleManager checks before it creates a vehicle ----------------------------------------


def test_heartbeat_identity(qgc):
    got = qgc.wait(lambda m: True, 2.0, "HEARTBEAT")
    assert got is not None
    hb = got[0]
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == mav.MAV_COMP_ID_AUTOPILOT1
    assert hb.type == mav.MAV_TYPE_QUADROTOR
    assert hb.autopilot == mav.MAV_AUTOPILOT_GENERIC
    assert hb.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.system_status == mav.MAV_STATE_STANDBY
    assert hb.get_msgbuf()[0] == 0xFD  # MAVLink 2 frames: QGC switches its link to v2


# -- 1. autopilot version ---------------------------------------------------------------------------


def test_request_autopilot_version(qgc):
    qgc.drain()
    qgc.mav.command_long_send(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                              0, 0, 0, 0, 0, 0)
    t0 = time.monotonic()
    ack = av = None
    while time.monotonic() - t0 < DEADLINE_S and (ack is None or av is None):
        got = qgc.wait(lambda m: m.get_type() in ("COMMAND_ACK", "AUTOPILOT_VERSION"), DEADLINE_S,
                       ["COMMAND_ACK", "AUTOPILOT_VERSION"])
        if got is None:
            break
        m = got[0]
        if m.get_type() == "COMMAND_ACK" and m.command == mav.MAV_CMD_REQUEST_MESSAGE:
            ack = m
        elif m.get_type() == "AUTOPILOT_VERSION":
            av = m
    assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED
    assert av is not None, "ACCEPTED but no AUTOPILOT_VERSION within 0.5 s"
    for cap in ("MAVLINK2", "PARAM_FLOAT", "COMMAND_INT", "SET_POSITION_TARGET_LOCAL_NED"):
        assert av.capabilities & getattr(mav, f"MAV_PROTOCOL_CAPABILITY_{cap}"), cap
    assert not av.capabilities & mav.MAV_PROTOCOL_CAPABILITY_FTP, "FTP advertised but not implemented"
    assert av.flight_sw_version != 0
    assert av.uid != 0


def test_request_autopilot_capabilities_fallback(qgc):
    ack, _ = qgc.command(mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)
    assert ack.result == mav.MAV_RESULT_ACCEPTED
    assert qgc.wait(lambda m: True, DEADLINE_S, "AUTOPILOT_VERSION") is not None


def test_request_protocol_version(qgc):
    ack, _ = qgc.command(mav.MAV_CMD_REQUEST_PROTOCOL_VERSION, 1)
    # PROTOCOL_VERSION is optional; a quick UNSUPPORTED makes QGC settle on MAVLink 2 from the frames
    assert ack.result in (mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_UNSUPPORTED)


# -- 2./3. standard modes and component information: not implemented -> quick UNSUPPORTED ------------


@pytest.mark.parametrize("msg_id, p2, name", [
    (MSG_AVAILABLE_MODES, 1, "AVAILABLE_MODES"),
    (MSG_COMPONENT_METADATA, 0, "COMPONENT_METADATA"),
    (MSG_COMPONENT_INFORMATION, 0, "COMPONENT_INFORMATION"),
    (MSG_CURRENT_EVENT_SEQUENCE, 0, "CURRENT_EVENT_SEQUENCE"),
    (mav.MAVLINK_MSG_ID_CAMERA_INFORMATION, 0, "CAMERA_INFORMATION"),
    (mav.MAVLINK_MSG_ID_FLIGHT_INFORMATION, 0, "FLIGHT_INFORMATION"),
    (mav.MAVLINK_MSG_ID_STORAGE_INFORMATION, 0, "STORAGE_INFORMATION"),
])
def test_unknown_request_message_is_unsupported(qgc, msg_id, p2, name):
    ack, dt = qgc.request_message(msg_id, p2)
    assert ack.result == mav.MAV_RESULT_UNSUPPORTED, (name, ack.result)
    assert dt < DEADLINE_S


def test_ftp_probe_is_nakked_at_once(qgc):
    """QGC's component-metadata download and MAVProxy's @PARAM/param.pck go over MAVFTP: a NAK, now."""
    for seq, opcode, path in ((7, 4, b"@PARAM/param.pck"), (8, 3, b"/"), (9, 2, b""), (10, 4, b"/general.json")):
        payload = (seq.to_bytes(2, "little") + bytes([0, opcode, len(path), 0, 0, 0]) + (0).to_bytes(4, "little")
                   + path)
        payload += bytes(251 - len(payload))
        qgc.drain()
        qgc.mav.file_transfer_protocol_send(0, 1, 1, list(payload))
        got = qgc.wait(lambda m: m.target_system == QGC_SYSID, DEADLINE_S, "FILE_TRANSFER_PROTOCOL")
        assert got is not None, f"no FTP answer to opcode {opcode} within {DEADLINE_S} s"
        rep = bytes(got[0].payload)
        assert int.from_bytes(rep[0:2], "little") == seq + 1
        assert rep[3] == FTP_NAK and rep[5] == opcode


# -- 4. parameters ------------------------------------------------------------------------------------


def test_param_request_list_downloads_every_index(qgc):
    qgc.drain()
    qgc.mav.param_request_list_send(1, 1)
    first = qgc.wait(lambda m: True, DEADLINE_S, "PARAM_VALUE")
    assert first is not None, f"no PARAM_VALUE within {DEADLINE_S} s of PARAM_REQUEST_LIST"
    count = first[0].param_count
    assert count > 0
    seen = {first[0].param_index: first[0]}
    end = time.monotonic() + 2.0
    while len(seen) < count and time.monotonic() < end:
        got = qgc.wait(lambda m: True, 0.2, "PARAM_VALUE")
        if got is not None:
            assert got[0].param_count == count
            seen[got[0].param_index] = got[0]
    assert sorted(seen) == list(range(count))
    for p in seen.values():
        assert p.param_type == mav.MAV_PARAM_TYPE_REAL32
        assert math.isfinite(p.param_value)
    assert {"FUZZY_GAIN", "COM_OF_LOSS_T"} <= {p.param_id for p in seen.values()}


def test_param_request_read_by_index_and_name(qgc):
    qgc.drain()
    qgc.mav.param_request_read_send(1, 1, b"", 0)
    got = qgc.wait(lambda m: m.param_index == 0, DEADLINE_S, "PARAM_VALUE")
    assert got is not None
    name = got[0].param_id
    qgc.drain()
    qgc.mav.param_request_read_send(1, 1, name.encode(), -1)
    got = qgc.wait(lambda m: m.param_id == name, DEADLINE_S, "PARAM_VALUE")
    assert got is not None and got[0].param_index == 0


# -- 5. mission, fence, rally ---------------------------------------------------------------------------


@pytest.mark.parametrize("mission_type", [mav.MAV_MISSION_TYPE_MISSION, mav.MAV_MISSION_TYPE_FENCE,
                                          mav.MAV_MISSION_TYPE_RALLY])
def test_mission_request_list_answers_count_zero(qgc, mission_type):
    qgc.drain()
    qgc.mav.mission_request_list_send(1, 1, mission_type)
    got = qgc.wait(lambda m: m.mission_type == mission_type, DEADLINE_S, "MISSION_COUNT")
    assert got is not None, f"no MISSION_COUNT for mission_type {mission_type} within {DEADLINE_S} s"
    mc = got[0]
    assert mc.count == 0
    assert mc.target_system == QGC_SYSID and mc.target_component == QGC_COMPID
    # QGC closes an empty download with MISSION_ACK; the vehicle must take it silently
    qgc.mav.mission_ack_send(1, 1, mav.MAV_MISSION_ACCEPTED, mission_type)
    assert qgc.wait(lambda m: True, 1.5, "HEARTBEAT") is not None


def test_mission_clear_all_is_acked(qgc):
    qgc.drain()
    qgc.mav.mission_clear_all_send(1, 1, mav.MAV_MISSION_TYPE_ALL)
    got = qgc.wait(lambda m: True, DEADLINE_S, "MISSION_ACK")
    assert got is not None and got[0].type == mav.MAV_MISSION_ACCEPTED


# -- 6. while connected ---------------------------------------------------------------------------------


def test_home_position_on_request(qgc):
    ack, _ = qgc.command(mav.MAV_CMD_GET_HOME_POSITION)
    assert ack.result == mav.MAV_RESULT_ACCEPTED
    assert qgc.wait(lambda m: True, DEADLINE_S, "HOME_POSITION") is not None
    ack, _ = qgc.request_message(mav.MAVLINK_MSG_ID_HOME_POSITION)
    assert ack.result == mav.MAV_RESULT_ACCEPTED
    got = qgc.wait(lambda m: True, DEADLINE_S, "HOME_POSITION")
    assert got is not None
    assert got[0].latitude == pytest.approx(473977420, abs=10)


def test_set_and_get_message_interval(qgc):
    ack, _ = qgc.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 200_000)
    assert ack.result == mav.MAV_RESULT_ACCEPTED
    ack, _ = qgc.command(mav.MAV_CMD_GET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)
    assert ack.result == mav.MAV_RESULT_ACCEPTED
    got = qgc.wait(lambda m: m.message_id == mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, DEADLINE_S,
                   "MESSAGE_INTERVAL")
    assert got is not None and got[0].interval_us == 200_000
    # back to the default; an id the vehicle cannot produce is UNSUPPORTED, not silence
    assert qgc.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 0)[0].result \
        == mav.MAV_RESULT_ACCEPTED
    ack, _ = qgc.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_CAMERA_INFORMATION, 1e6)
    assert ack.result == mav.MAV_RESULT_UNSUPPORTED


def test_legacy_request_data_stream_does_not_disturb_streams(qgc):
    qgc.mav.request_data_stream_send(1, 1, mav.MAV_DATA_STREAM_ALL, 4, 1)
    for t in ("HEARTBEAT", "SYS_STATUS", "ATTITUDE", "GLOBAL_POSITION_INT", "EXTENDED_SYS_STATE"):
        assert qgc.wait(lambda m: True, 1.5, t) is not None, t


def test_timesync_and_system_time(qgc):
    qgc.drain()
    ts1 = 123_456_789_000
    qgc.mav.system_time_send(int(time.time() * 1e6), 0)
    qgc.mav.timesync_send(0, ts1)
    got = qgc.wait(lambda m: m.ts1 == ts1 and m.tc1 != 0, DEADLINE_S, "TIMESYNC")
    assert got is not None


@pytest.mark.parametrize("cmd", [mav.MAV_CMD_REQUEST_CAMERA_INFORMATION, mav.MAV_CMD_REQUEST_FLIGHT_INFORMATION,
                                 mav.MAV_CMD_PREFLIGHT_CALIBRATION, mav.MAV_CMD_DO_SET_SERVO])
def test_unknown_command_long_is_unsupported(qgc, cmd):
    ack, dt = qgc.command(cmd, 1)
    assert ack.result == mav.MAV_RESULT_UNSUPPORTED
    assert dt < DEADLINE_S


def test_unknown_command_int_is_unsupported(qgc):
    qgc.drain()
    qgc.mav.command_int_send(1, 1, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_CMD_DO_REPOSITION, 0, 0,
                             -1, 0, 0, math.nan, 473977420, 85455940, 2.0)
    got = qgc.wait(lambda m: m.command == mav.MAV_CMD_DO_REPOSITION, DEADLINE_S, "COMMAND_ACK")
    assert got is not None
    assert got[0].result in ANSWERED


def test_retried_request_is_answered_again(qgc):
    """QGC retries after a lost ACK: the retry gets its own ACK."""
    first, _ = qgc.request_message(mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    again, _ = qgc.request_message(mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert first.result == again.result == mav.MAV_RESULT_ACCEPTED
