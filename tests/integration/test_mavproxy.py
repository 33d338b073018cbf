"""A stock MAVProxy connects to flightctl, arms it, takes off, lands, and sees it disarm.

MAVProxy is pinned in the Makefile (``MAVProxy==1.8.75``). It runs headless as a
subprocess: no console, no map, HOME and the working directory in a temporary folder (so no
~/.mavinit.scr and no stray logs). Commands are typed on its stdin once it has printed
"Detected vehicle": ``--cmd=`` with ``--master=udpin:`` loses the commands, because they run before
MAVProxy knows the peer (see docs/mavlink-vehicle.md). MAVProxy listens (``udpin:``); flightctl
sends to it with ``--gcs udpout:127.0.0.1:PORT``. MAVProxy forwards the vehicle's traffic to
``--out``, where a pymavlink observer checks the vehicle really climbed. Skipped when MAVProxy is
not installed.
"""

from __future__ import annotations

import os
import queue
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil

from flightctl.fly import run_fly

pytest.importorskip("MAVProxy", reason="MAVProxy not installed (pip install --no-deps MAVProxy==1.8.75)")

TEST_BUDGET_S = 55.0


def mavproxy_exe() -> str | None:
    cand = Path(sys.executable).with_name("mavproxy.py")
    if cand.exists():
        return str(cand)
    return shutil.which("mavproxy.py")


pytestmark = pytest.mark.skipif(mavproxy_exe() is None, reason="mavproxy.py script not found next to python")


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class MavProxy:
    """mavproxy.py as a subprocess: lines of its stdout in a queue, commands on its stdin."""

    def __init__(self, master: str, out: str, workdir: Path) -> None:
        env = dict(os.environ, HOME=str(workdir), PYTHONUNBUFFERED="1")
        env.pop("DISPLAY", None)
        cmd = [sys.executable, mavproxy_exe() or "mavproxy.py", f"--master={master}", f"--out={out}",
               "--state-basedir", str(workdir), "--source-system=255"]
        self.proc = subprocess.Popen(cmd, cwd=workdir, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, bufsize=1, start_new_session=True)
        self.lines: queue.Queue[str] = queue.Queue()
        self.transcript: list[str] = []
        self._reader = threading.Thread(target=self._read, name="mavproxy-stdout", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))

    def send(self, line: str) -> None:
        assert self.proc.stdin is not None
        self.transcript.append(f">>> {line}")
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def expect(self, text: str, timeout: float) -> str:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                line = self.lines.get(timeout=max(0.01, min(0.2, end - time.monotonic())))
            except queue.Empty:
                if self.proc.poll() is not None and self.lines.empty():
                    break
                continue
            self.transcript.append(line)
            if text in line:
                return line
        tail = "\n".join(self.transcript[-40:])
        raise AssertionError(f"MAVProxy did not print {text!r} within {timeout} s; last output:\n{tail}")

    def stop(self) -> None:
        if self.proc.poll() is None:
            try:
                self.send("exit")
            except (BrokenPipeError, OSError):
                pass
            try:
                self.proc.wait(timeout=3)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGTERM)  # its own session: only MAVProxy and its children
                try:
                    self.proc.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    os.killpg(self.proc.pid, signal.SIGKILL)
                    self.proc.wait(timeout=5)
        self._reader.join(timeout=2)


def observe(obs: Any, pred: Any, timeout: float, types: str) -> Any:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = obs.recv_match(type=types, blocking=True, timeout=0.2)
        if m is not None and m.get_srcSystem() == 1 and pred(m):
            return m
    raise AssertionError(f"observer: timed out waiting for {types}")


def test_mavproxy_arms_takes_off_and_lands(tmp_path):
    port, obs_port = free_port(), free_port()
    obs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{obs_port}", source_system=254, dialect="common")
    mp = MavProxy(f"udpin:127.0.0.1:{port}", f"udpout:127.0.0.1:{obs_port}", tmp_path)
    done = threading.Event()
    result: dict[str, Any] = {}

    def fly() -> None:
        try:
            result["doc"] = run_fly("inproc://", None, gcs=f"udpout:127.0.0.1:{port}", install_signals=False,
                                    max_duration=TEST_BUDGET_S, stop=done.is_set)
        except BaseException as exc:
            result["error"] = exc

    th = threading.Thread(target=fly, name="flightctl-fly", daemon=True)
    t0 = time.monotonic()
    th.start()
    try:
        mp.expect("Detected vehicle 1:1", 15.0)
        # MAVProxy probes MAVFTP for @PARAM/param.pck first; the face NAKs at once, so it falls back
        # to PARAM_REQUEST_LIST quickly instead of waiting out its FTP timeout
        mp.expect("Received", 10.0)  # "Received N parameters"
        hb = observe(obs, lambda m: True, 5.0, "HEARTBEAT")
        assert hb.type == mavutil.mavlink.MAV_TYPE_QUADROTOR
        assert hb.get_srcComponent() == 1
        assert not hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED

        mp.send("arm throttle")
        mp.expect("COMPONENT_ARM_DISARM: ACCEPTED", 5.0)
        mp.expect("ARMED", 5.0)
        observe(obs, lambda m: m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 3.0, "HEARTBEAT")

        mp.send("takeoff 1.0")
        mp.expect("NAV_TAKEOFF: ACCEPTED", 5.0)
        observe(obs, lambda m: -m.z > 0.9, 12.0, "LOCAL_POSITION_NED")
        observe(obs, lambda m: m.relative_alt > 900, 3.0, "GLOBAL_POSITION_INT")

        mp.send("long NAV_LAND")
        mp.expect("NAV_LAND: ACCEPTED", 5.0)
        observe(obs, lambda m: m.landed_state == mavutil.mavlink.MAV_LANDED_STATE_ON_GROUND, 15.0,
                "EXTENDED_SYS_STATE")
        mp.expect("DISARMED", 8.0)

        # anything MAVProxy sends that the face does not do gets a quick UNSUPPORTED, not silence
        mp.send("long DO_SET_SERVO 1 1500")
        mp.expect("DO_SET_SERVO: UNSUPPORTED", 3.0)
        assert time.monotonic() - t0 < TEST_BUDGET_S
    finally:
        done.set()
        mp.stop()
        print("\n".join(mp.transcript))  # shown by pytest when the test fails
        th.join(timeout=20)
        obs.close()
    assert not th.is_alive(), "flightctl fly did not stop"
    assert "error" not in result, result.get("error")
    assert result["doc"]["final_state"] == "LANDED"


def test_mavproxy_loads_lists_and_flies_a_waypoint_file(tmp_path):
    """`wp load` of a QGC WPL 110 file (global, relative altitude, around home), `wp list`, then
    arm and AUTO: the vehicle takes off, flies to the waypoint, lands there and disarms.

    MAVProxy names modes by ArduCopter's numbers for a non-PX4 autopilot (its `AUTO` is 3, which in
    PX4's layout is POSCTL), so the script selects PX4's AUTO main mode by number: `mode 4`, which
    PX4 and flightctl read as AUTO.MISSION.
    """
    import math

    lat0, lon0 = 47.397742, 8.545594  # configs/flight.toml [gcs] home
    north = 0.5
    lat = lat0 + math.degrees(north / 6378137.0)
    wp = tmp_path / "mission.txt"
    wp.write_text(
        "QGC WPL 110\n"
        f"0\t1\t3\t22\t0\t0\t0\t0\t{lat0:.8f}\t{lon0:.8f}\t1.000000\t1\n"
        f"1\t0\t3\t16\t0.5\t0.15\t0\t0\t{lat:.8f}\t{lon0:.8f}\t1.000000\t1\n"
        f"2\t0\t3\t21\t0\t0\t0\t0\t{lat:.8f}\t{lon0:.8f}\t0.000000\t1\n"
    )
    port, obs_port = free_port(), free_port()
    obs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{obs_port}", source_system=254, dialect="common")
    mp = MavProxy(f"udpin:127.0.0.1:{port}", f"udpout:127.0.0.1:{obs_port}", tmp_path)
    done = threading.Event()
    result: dict[str, Any] = {}

    def fly() -> None:
        try:
            result["doc"] = run_fly("inproc://", None, gcs=f"udpout:127.0.0.1:{port}", install_signals=False,
                                    max_duration=TEST_BUDGET_S, stop=done.is_set)
        except BaseException as exc:
            result["error"] = exc

    th = threading.Thread(target=fly, name="flightctl-fly", daemon=True)
    t0 = time.monotonic()
    th.start()
    try:
        mp.expect("Detected vehicle 1:1", 15.0)
        mp.expect("Received", 10.0)
        mp.send(f"wp load {wp}")
        mp.expect("Loaded 3 waypoints", 5.0)
        mp.expect("Sent all 3 waypoints", 10.0)
        mp.send("wp list")
        mp.expect("Requesting 3 waypoints", 5.0)
        mp.expect("22 3 47.3977420", 5.0)  # "command frame lat lon alt ...": the items as they were loaded
        mp.expect("16 3 47.39774", 2.0)
        mp.expect("21 3 47.39774", 2.0)
        mp.send("arm throttle")
        mp.expect("ARMED", 5.0)
        mp.send("mode 4")
        observe(obs, lambda m: m.custom_mode == 4 << 16 | 4 << 24, 12.0, "HEARTBEAT")  # AUTO.MISSION airborne
        observe(obs, lambda m: m.seq == 2, 20.0, "MISSION_ITEM_REACHED")
        observe(obs, lambda m: m.landed_state == mavutil.mavlink.MAV_LANDED_STATE_ON_GROUND, 15.0,
                "EXTENDED_SYS_STATE")
        pos = observe(obs, lambda m: True, 2.0, "LOCAL_POSITION_NED")
        assert math.hypot(pos.x - north, pos.y) < 0.25, (pos.x, pos.y)
        mp.expect("DISARMED", 8.0)
        assert time.monotonic() - t0 < TEST_BUDGET_S
    finally:
        done.set()
        mp.stop()
        print("\n".join(mp.transcript))
        th.join(timeout=20)
        obs.close()
    assert not th.is_alive(), "flightctl fly did not stop"
    assert "error" not in result, result.get("error")
    assert result["doc"]["final_state"] == "LANDED"
