"""MAVLink over a lossy radio link, on real UDP on 127.0.0.1: ``fly --link mavlink://`` against the
SITL's MAVLink vehicle with its socket impaired (sitl.impair), and a pymavlink ground station against
the GCS face with the face's socket impaired. Both still do their job; the impairment counts show
that datagrams were really lost and delayed."""

from __future__ import annotations

import ast
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from flightctl.fly import run_fly
from flightctl.gcs import Arm, GcsFace, GcsServer, Takeoff, Telemetry
from sitl.mavlink_vehicle import MavlinkVehicleServer

MISSION = """
[mission]
name = "short"
[[leg]]
x = 0.5
y = 0.0
z = 1.0
hold_s = 2.0
"""
HOME = (47.397742, 8.545594, 488.0)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_fly_mavlink_through_a_lossy_delayed_radio_link(tmp_path: Path) -> None:
    mission = tmp_path / "short.toml"
    mission.write_text(MISSION)
    srv = MavlinkVehicleServer("udpin:127.0.0.1:0", seed=1, impair="loss=0.1,delay=20ms").start()
    try:
        t0 = time.monotonic()
        doc = run_fly(f"mavlink://udpout:127.0.0.1:{srv.address[1]}", mission, install_signals=False,
                      max_duration=30, log=None)
        elapsed = time.monotonic() - t0
        truth = srv.truth()
        stats = srv.impairment_stats()
    finally:
        srv.stop()
    assert doc["final_state"] == "LANDED", doc["events"]
    assert [e for e in doc["failsafes"] if "land" in str(e)] == []
    assert truth.position[2] < 0.05
    assert elapsed < 40
    assert stats is not None
    for direction in ("up", "down"):
        d = stats[direction]
        assert isinstance(d, dict)
        assert d["lost"] > 0 and d["delayed"] > 0 and d["delivered"] > 100  # really lossy, really delayed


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


def test_ground_station_arms_over_an_impaired_face_socket(mavutil: Any) -> None:
    """A GCS resends an unanswered command (QGC: every 1.5 s up to 3 times; here 0.3 s, up to 10 tries,
    with the confirmation field counting up): arm and take-off are ACKed through 25 % loss each way."""
    mav = mavutil.mavlink
    port = free_udp_port()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
    server = GcsServer(f"udpout:127.0.0.1:{port}", GcsFace(), impair="loss=0.25,delay=20ms,jitter=5ms",
                       impair_seed=7)
    t0 = time.monotonic()
    tel = Telemetry(t_us=0, home=HOME, battery_pct=80.0, battery_v=11.4)
    requests: list[object] = []

    def step() -> None:
        nonlocal tel
        now_us = int((time.monotonic() - t0) * 1e6)
        tel = replace(tel, t_us=now_us)
        for req in server.poll(now_us, tel):
            requests.append(req)
            if isinstance(req, Arm):
                tel = replace(tel, armed=req.arm)
            elif isinstance(req, Takeoff):
                tel = replace(tel, flight_state="TAKING_OFF", landed=False)

    def command_with_retries(command: int, *params: float) -> tuple[Any, int]:
        for attempt in range(10):
            gcs.mav.command_long_send(1, 1, command, attempt, *params)
            end = time.monotonic() + 0.3
            while time.monotonic() < end:
                step()
                while (m := gcs.recv_match(blocking=False)) is not None:
                    if m.get_type() == "COMMAND_ACK" and m.command == command:
                        return m, attempt + 1
                time.sleep(0.002)
        raise AssertionError(f"no COMMAND_ACK for {command} in 10 tries")

    try:
        end = time.monotonic() + 5.0
        hb = None
        while hb is None and time.monotonic() < end:
            step()
            gcs.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            hb = gcs.recv_match(type="HEARTBEAT", blocking=False)
            time.sleep(0.01)
        assert hb is not None and hb.get_srcSystem() == 1
        ack, _ = command_with_retries(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0, 0, 0, 0, 0, 0)
        assert ack.result == mav.MAV_RESULT_ACCEPTED and Arm(True) in requests
        ack, _ = command_with_retries(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.0)
        assert ack.result == mav.MAV_RESULT_ACCEPTED and Takeoff(1.0) in requests
        # the face keeps streaming through the loss: heartbeats still arrive
        end = time.monotonic() + 5.0
        beats = 0
        while time.monotonic() < end and beats < 2:
            step()
            while (m := gcs.recv_match(blocking=False)) is not None:
                beats += m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1
            time.sleep(0.005)
        assert beats >= 2  # 1 Hz, 25 % loss: 2 of about 5 in 5 s
        stats = server.impairment_stats()
    finally:
        server.close()
        gcs.close()
    assert stats is not None
    up, down = stats["up"], stats["down"]
    assert isinstance(up, dict) and isinstance(down, dict)
    assert up["lost"] + down["lost"] > 0 and down["delayed"] > 0 and stats["spec"] == "loss=0.25,delay=20ms,jitter=5ms"


def test_mavlink_vehicle_reports_the_impairment_at_exit() -> None:
    port = free_udp_port()
    proc = subprocess.Popen([sys.executable, "-m", "sitl.mavlink_vehicle", f"udpin:127.0.0.1:{port}",
                             "--impair", "loss=0.5,delay=5ms", "--seed", "3"],
                            stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stderr is not None
        line = proc.stderr.readline()
        assert "link impaired: loss=0.5,delay=5ms" in line
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for _ in range(40):
                s.sendto(b"\xfd\x00", ("127.0.0.1", port))  # not MAVLink: counted by the link all the same
                time.sleep(0.005)
        time.sleep(0.1)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
    assert proc.returncode == 0
    report = [ln for ln in err.splitlines() if ln.startswith("sitl: impairment ")]
    assert len(report) == 1
    stats = ast.literal_eval(report[0].removeprefix("sitl: impairment "))
    assert stats["spec"] == "loss=0.5,delay=5ms" and stats["seed"] == 3
    assert stats["up"]["submitted"] == 40 and 0 < stats["up"]["lost"] < 40
    assert stats["up"]["delivered"] == 40 - stats["up"]["lost"]
