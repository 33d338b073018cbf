"""Missions from a pymavlink ground station, end to end over UDP on 127.0.0.1.

flightctl flies inproc:// (the linear SITL plant) on the wall clock with its GCS face sending to
the ground station's port. The scripts upload, download and fly short missions, and walk the edge
cases of the protocol on the wire: a lost request, a duplicate item, a stalled upload, a rejected
item, an upload while the mission is being flown, and a ``--mission`` offered for download.
"""

from __future__ import annotations

import math
import socket
import threading
import time
from typing import Any

import pytest
from helpers import wait_until
from pymavlink import mavutil

from flightctl.fly import run_fly

mav = mavutil.mavlink
BUDGET_S = 45.0


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Station:
    """A pymavlink ground station (system 255) that keeps its heartbeat going while it waits."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                               source_component=190, dialect="common")
        self.mav = self.conn.mav
        self.seen: list[Any] = []  # every MISSION_ITEM_REACHED and STATUSTEXT so far
        self._hb = 0.0
        self.silent = False  # True: the ground station's heartbeat stops (a lost GCS)

    def heartbeat(self) -> None:
        if not self.silent and time.monotonic() - self._hb > 0.5:
            self._hb = time.monotonic()
            self.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def wait(self, types: str | list[str], pred: Any = lambda m: True, timeout: float = 2.0) -> Any:
        end = time.monotonic() + timeout
        want = [types] if isinstance(types, str) else types
        while time.monotonic() < end:
            self.heartbeat()
            msg = self.conn.recv_match(blocking=True, timeout=0.05)
            if msg is None or msg.get_srcSystem() != 1:
                continue
            if msg.get_type() in ("MISSION_ITEM_REACHED", "STATUSTEXT"):
                self.seen.append(msg)
            if msg.get_type() in want and pred(msg):
                return msg
        raise AssertionError(f"timed out after {timeout} s waiting for {want}")

    def quiet(self, types: str, seconds: float) -> list[Any]:
        """Everything of ``types`` that arrives within ``seconds``."""
        got = []
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.heartbeat()
            msg = self.conn.recv_match(blocking=True, timeout=0.05)
            if msg is not None and msg.get_srcSystem() == 1:
                if msg.get_type() in ("MISSION_ITEM_REACHED", "STATUSTEXT"):
                    self.seen.append(msg)
                if msg.get_type() == types:
                    got.append(msg)
        return got

    def command(self, cmd: int, *params: float) -> Any:
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(1, 1, cmd, 0, *p)
        return self.wait("COMMAND_ACK", lambda m: m.command == cmd)

    def upload(self, items: list[tuple[int, float, float, float, float, float]]) -> Any:
        """Upload (command, p1, p2, x, y, z) items in LOCAL_NED; returns the MISSION_ACK."""
        self.mav.mission_count_send(1, 1, len(items), 0)
        while True:
            msg = self.wait(["MISSION_REQUEST_INT", "MISSION_ACK"])
            if msg.get_type() == "MISSION_ACK":
                return msg
            self.send_item(msg.seq, *items[msg.seq])

    def send_item(self, seq: int, cmd: int, p1: float, p2: float, x: float, y: float, z: float) -> None:
        self.mav.mission_item_int_send(1, 1, seq, mav.MAV_FRAME_LOCAL_NED, cmd, 0, 1, p1, p2, 0, math.nan,
                                       round(x * 1e4), round(y * 1e4), z, 0)

    def wait_reached(self, seq: int, timeout: float) -> None:
        """MISSION_ITEM_REACHED for ``seq``, now or already seen."""
        if seq not in self.reached():
            self.wait("MISSION_ITEM_REACHED", lambda m: m.seq == seq, timeout)

    def texts(self) -> list[str]:
        return [m.text for m in self.seen if m.get_type() == "STATUSTEXT"]

    def reached(self) -> list[int]:
        return [m.seq for m in self.seen if m.get_type() == "MISSION_ITEM_REACHED"]


@pytest.fixture()
def station(request: pytest.FixtureRequest):
    mission = getattr(request, "param", None)
    port = free_port()
    st = Station(port)
    done = threading.Event()
    result: dict[str, Any] = {}

    def fly() -> None:
        try:
            result["doc"] = run_fly("inproc://", mission, gcs=f"udpout:127.0.0.1:{port}", install_signals=False,
                                    max_duration=BUDGET_S, stop=done.is_set)
        except BaseException as exc:  # surfaced by the test
            result["error"] = exc

    th = threading.Thread(target=fly, name="flightctl-fly", daemon=True)
    th.start()
    try:
        st.wait("HEARTBEAT", timeout=5.0)
        yield st, result, done
    finally:
        done.set()
        th.join(timeout=20)
        st.conn.close()
    assert not th.is_alive(), "flightctl fly did not stop"
    assert "error" not in result, result.get("error")


N, E = 0.6, 0.3  # the mission's landing point, NED [m]
FLIGHT = [
    (mav.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 0.0, 0.0, -1.0),
    (mav.MAV_CMD_NAV_WAYPOINT, 0.5, 0.15, N, E, -1.0),  # hold 0.5 s, acceptance radius 0.15 m
    (mav.MAV_CMD_NAV_LAND, 0.0, 0.0, N, E, 0.0),
]


def test_upload_fly_pause_resume_and_land_at_the_last_item(station) -> None:
    st, result, done = station
    try:
        fly_the_mission(st, result, done)
    finally:
        print("STATUSTEXT:", st.texts(), "reached:", st.reached())


def fly_the_mission(st: Station, result: dict[str, Any], done: threading.Event) -> None:
    t0 = time.monotonic()
    ack = st.upload(FLIGHT)
    assert ack.type == mav.MAV_MISSION_ACCEPTED
    cur = st.wait("MISSION_CURRENT", lambda m: m.total == 3, 3.0)
    assert cur.mission_state == mav.MISSION_STATE_NOT_STARTED
    # AUTO.MISSION on the ground needs arming; armed, it takes off to the NAV_TAKEOFF height
    assert st.command(mav.MAV_CMD_DO_SET_MODE, 1, 4, 4).result == mav.MAV_RESULT_DENIED
    assert st.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mav.MAV_RESULT_ACCEPTED
    st.wait("HEARTBEAT", lambda m: m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED, 3.0)
    assert st.command(mav.MAV_CMD_MISSION_START, 0, 0).result == mav.MAV_RESULT_ACCEPTED
    st.wait("HEARTBEAT", lambda m: m.custom_mode == 4 << 16 | 4 << 24, 10.0)  # AUTO.MISSION once airborne
    st.wait_reached(0, 5.0)
    # an upload while the mission is flown is refused; the mission goes on
    st.mav.mission_count_send(1, 1, 1, 0)
    assert st.wait("MISSION_ACK").type == mav.MAV_MISSION_DENIED
    # pause (AUTO.LOITER) holds; resume (AUTO.MISSION) goes on from the current item
    assert st.command(mav.MAV_CMD_DO_SET_MODE, 1, 4, 3).result == mav.MAV_RESULT_ACCEPTED
    st.wait("HEARTBEAT", lambda m: m.custom_mode == 4 << 16 | 3 << 24, 2.0)
    held = st.wait("MISSION_CURRENT", timeout=2.0)
    assert (held.seq, held.mission_state) == (1, mav.MISSION_STATE_PAUSED)
    assert st.command(mav.MAV_CMD_DO_SET_MODE, 1, 4, 4).result == mav.MAV_RESULT_ACCEPTED
    st.wait_reached(2, 20.0)  # arrived above the landing point
    st.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == mav.MAV_LANDED_STATE_ON_GROUND, 15.0)
    pos = st.wait("LOCAL_POSITION_NED", timeout=2.0)
    assert math.hypot(pos.x - N, pos.y - E) < 0.25, (pos.x, pos.y)
    st.wait("HEARTBEAT", lambda m: not m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED, 5.0)
    assert st.reached() == [0, 1, 2]
    assert time.monotonic() - t0 < BUDGET_S
    done.set()
    doc = wait_until(lambda: result.get("doc") or result.get("error"), 15.0, "flightctl fly to end")
    assert doc["final_state"] == "LANDED"
    assert any(e["kind"] == "mission" and "uploaded" in e["detail"] for e in doc["events"])
    assert any(e["kind"] == "state" and "MISSION -> LANDING (mission complete)" in e["detail"] for e in doc["events"])


def test_protocol_edge_cases_on_the_wire(station) -> None:
    st, _result, _done = station
    # a lost request: nothing answered, it comes again after 0.5 s; a duplicate item is ignored
    st.mav.mission_count_send(1, 1, 2, 0)
    first = st.wait("MISSION_REQUEST_INT", lambda m: m.seq == 0)
    t_first = time.monotonic()
    again = st.wait("MISSION_REQUEST_INT", lambda m: m.seq == 0, 1.5)
    assert 0.3 < time.monotonic() - t_first < 1.2 and again.seq == first.seq
    st.send_item(0, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, -1.0)
    st.send_item(0, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, -1.0)  # a duplicate
    reqs = st.quiet("MISSION_REQUEST_INT", 0.3)
    assert [r.seq for r in reqs] == [1]  # one request for item 1, none for the duplicate
    # a rejected item ends the upload with its own code and says why; the old (empty) mission stays
    st.send_item(1, mav.MAV_CMD_NAV_WAYPOINT, 0, 0, 4.0, 0, -1.0)
    ack = st.wait("MISSION_ACK")
    assert ack.type == mav.MAV_MISSION_INVALID_PARAM5_X
    st.wait("STATUSTEXT", lambda m: "Mission item 1: x 4.00 m outside" in m.text, 2.0)
    st.mav.mission_request_list_send(1, 1, 0)
    assert st.wait("MISSION_COUNT").count == 0
    # a stalled upload is cancelled with an ACK after its retries (5 x 0.5 s)
    st.mav.mission_count_send(1, 1, 3, 0)
    t_stall = time.monotonic()
    ack = st.wait("MISSION_ACK", timeout=5.0)
    assert ack.type == mav.MAV_MISSION_OPERATION_CANCELLED and 2.5 < time.monotonic() - t_stall < 4.5
    # a rally-point upload is refused, never silently
    st.mav.mission_count_send(1, 1, 4, mav.MAV_MISSION_TYPE_RALLY)
    ack = st.wait("MISSION_ACK")
    assert (ack.type, ack.mission_type) == (mav.MAV_MISSION_UNSUPPORTED, mav.MAV_MISSION_TYPE_RALLY)
    # a good upload then a download round trip, item by item
    assert st.upload(FLIGHT).type == mav.MAV_MISSION_ACCEPTED
    st.mav.mission_request_list_send(1, 1, 0)
    assert st.wait("MISSION_COUNT").count == 3
    for seq, (cmd, p1, p2, x, y, z) in enumerate(FLIGHT):
        st.mav.mission_request_int_send(1, 1, seq, 0)
        item = st.wait("MISSION_ITEM_INT", lambda m, s=seq: m.seq == s)
        assert (item.command, item.frame, item.x, item.y) == (cmd, mav.MAV_FRAME_LOCAL_NED, round(x * 1e4),
                                                               round(y * 1e4))
        assert (item.param1, item.param2, item.z) == (pytest.approx(p1), pytest.approx(p2), pytest.approx(z))
    st.mav.mission_ack_send(1, 1, 0, 0)
    # MISSION_SET_CURRENT answers with MISSION_CURRENT; clear all empties the mission
    st.mav.mission_set_current_send(1, 1, 2)
    st.wait("MISSION_CURRENT", lambda m: m.seq == 2, 2.0)
    st.mav.mission_clear_all_send(1, 1, 0)
    assert st.wait("MISSION_ACK").type == mav.MAV_MISSION_ACCEPTED
    st.wait("MISSION_CURRENT", lambda m: m.mission_state == mav.MISSION_STATE_NO_MISSION, 2.0)


@pytest.mark.parametrize("station", ["square"], indirect=True)
def test_a_mission_given_at_start_is_offered_for_download(station) -> None:
    st, _result, _done = station
    st.mav.mission_request_list_send(1, 1, 0)
    count = st.wait("MISSION_COUNT").count
    assert count >= 3
    st.mav.mission_request_int_send(1, 1, 0, 0)
    assert st.wait("MISSION_ITEM_INT", lambda m: m.seq == 0).command == mav.MAV_CMD_NAV_TAKEOFF
    st.mav.mission_request_int_send(1, 1, count - 1, 0)
    assert st.wait("MISSION_ITEM_INT", lambda m: m.seq == count - 1).command == mav.MAV_CMD_NAV_LAND


def test_the_mission_goes_on_after_gcs_loss_with_nav_dll_act_0(station) -> None:
    st, result, done = station
    for name, value in (("COM_DL_LOSS_T", 1.0), ("NAV_DLL_ACT", 0.0)):
        st.mav.param_set_send(1, 1, name.encode(), value, mav.MAV_PARAM_TYPE_REAL32)
        assert st.wait("PARAM_VALUE", lambda m, n=name: m.param_id == n).param_value == value
    mission = [FLIGHT[0], (mav.MAV_CMD_NAV_WAYPOINT, 2.5, 0.15, N, E, -1.0), FLIGHT[2]]
    assert st.upload(mission).type == mav.MAV_MISSION_ACCEPTED
    assert st.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mav.MAV_RESULT_ACCEPTED
    st.wait("HEARTBEAT", lambda m: m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED, 3.0)
    assert st.command(mav.MAV_CMD_DO_SET_MODE, 1, 4, 0).result == mav.MAV_RESULT_ACCEPTED  # AUTO: the mission
    st.wait_reached(0, 12.0)
    st.silent = True  # the ground station goes quiet for 2 s: lost after COM_DL_LOSS_T = 1 s
    st.quiet("HEARTBEAT", 2.0)
    st.silent = False
    st.wait_reached(2, 20.0)
    st.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == mav.MAV_LANDED_STATE_ON_GROUND, 15.0)
    done.set()
    doc = wait_until(lambda: result.get("doc") or result.get("error"), 15.0, "flightctl fly to end")
    assert "gcs_lost_continue" in doc["failsafes"]
    assert not [e for e in doc["events"] if e["kind"] == "state" and "MISSION -> HOVERING" in e["detail"]]
    assert doc["final_state"] == "LANDED"
