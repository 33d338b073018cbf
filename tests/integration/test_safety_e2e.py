"""Safety end to end: ``run_fly(..., gcs="udpout:127.0.0.1:PORT")`` against a SITL vehicle, a pymavlink
(or MAVSDK) ground station on the other end, every datagram over real UDP on 127.0.0.1.

* The SITL AR.Drone (``sitl.server.ArdroneServer``, ``ardrone://``, real time): a kill in the air
  (force disarm 21196 or DO_FLIGHTTERMINATION: its firmware goes to "emergency", motors off, on the
  ground), the pre-flight battery check with the SITL's battery at 10 % (a FirmwareConfig, or the
  sitl.toml of a config folder), two flights in one ``fly --gcs`` session, SIGTERM to a ``flightctl fly
  --mission`` subprocess, the geofence holding an offboard setpoint beyond it, MAVSDK's ``action.kill()``.
* The lockstep SITL (``sitl://``, simulated time, scripted by the ground station's steps): the offboard
  setpoint stream lost; the geofence's ceiling holding a setpoint above it.
* The SITL MAVLink vehicle (``sitl.mavlink_vehicle.MavlinkVehicleServer``, ``mavlink://``, real time):
  a QGroundControl-style fence upload and download (MAV_MISSION_TYPE_FENCE), then an uploaded fence
  smaller than flight.toml's holding an offboard setpoint.

The ground truth is the SITL's own (``truth()`` sampled every 5 ms in a thread of the test, or the lockstep
link's truth every step), never flightctl's estimate. Every server, thread and subprocess a test starts is
stopped, bounded in time, when it ends.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import tomllib
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any, TypeVar

import pytest
from helpers import ardrone_uri, sitl_drone
from pymavlink import mavutil

from flightctl.config import config_file
from flightctl.fly import run_fly
from flightctl.links.sitl import SitlTransport
from flightctl.runtime.clock import LockstepClock
from flightctl.runtime.flight import COM_OF_LOSS_T, FENCE_MARGIN, FlightConfig, read_flight_config
from protocols.mavlink import EARTH_RADIUS_M
from sitl.config import config_path as sitl_config_path
from sitl.firmware import Phase
from sitl.lockstep import LockstepServer
from sitl.mavlink_vehicle import MavlinkVehicleServer
from sitl.server import ArdroneServer, default_plant_params

M = mavutil.mavlink
T = TypeVar("T")

FLY_BUDGET_S = 50.0
"""[s] ``max_duration`` of every ``run_fly`` here (each test flies well under it)."""
FLY_JOIN_S = 25.0
"""[s] the most a test waits for ``run_fly`` to return once told to stop (a landing: ``land_wait`` 10 s)."""
POSITION_ONLY = 0b110111111000  # SET_POSITION_TARGET_LOCAL_NED type_mask: x, y, z only
TAKEOFF_ALT = 1.0
FENCE = M.MAV_MISSION_TYPE_FENCE


@pytest.fixture(autouse=True)
def mavlink2(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """pymavlink speaks MAVLink 2 from its first frame, as QGroundControl and MAVSDK do (MAVLink 1 has no
    ``mission_type``: a FENCE upload would arrive as a mission); restored afterwards."""
    old = mavutil.current_dialect
    old_env = os.environ.get("MAVLINK20")
    monkeypatch.setenv("MAVLINK20", "1")
    mavutil.set_dialect("common")
    try:
        yield
    finally:
        if old_env is None:
            os.environ.pop("MAVLINK20", None)  # (pymavlink sets it itself when it hears MAVLink 2)
        mavutil.set_dialect(old)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# ---- the ground station -------------------------------------------------------------------------------
class Station:
    """A pymavlink ground station (system 255) on 127.0.0.1:``port``, listening for flightctl's face.

    It hears everything from system 1 and keeps the last message of each type, every COMMAND_ACK and
    every STATUSTEXT (chunks joined, with the ``clock`` time it completed). Its heartbeat goes out every
    0.5 s of ``clock`` whenever it pumps. Wall clock by default; a lockstep test passes the flight's clock
    and pumps with ``timeout=0`` from the flight's ``stop`` callback.
    """

    def __init__(self, port: int, clock: Callable[[], float] = time.monotonic) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                               source_component=190, dialect="common")
        self.clock = clock
        self.last: dict[str, Any] = {}
        self.acks: list[tuple[float, int, int]] = []  # (t, command, result)
        self.texts: list[tuple[float, int, str]] = []  # (t, severity, text)
        self._chunks: dict[int, list[str]] = {}
        self._hb = -math.inf

    @property
    def mav(self) -> Any:
        """The connection's encoder (pymavlink replaces it when it switches MAVLink versions)."""
        return self.conn.mav

    def close(self) -> None:
        self.conn.close()

    def heartbeat(self) -> None:
        now = self.clock()
        if now - self._hb >= 0.5:
            self._hb = now
            self.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def pump(self, timeout: float = 0.01) -> Any:
        """One message from flightctl, recorded (None: none within ``timeout`` s; 0: do not block)."""
        self.heartbeat()
        msg = self.conn.recv_match(blocking=timeout > 0, timeout=timeout if timeout > 0 else None)
        if msg is None or msg.get_type() == "BAD_DATA" or msg.get_srcSystem() != 1:
            return None
        kind = msg.get_type()
        self.last[kind] = msg
        if kind == "COMMAND_ACK":
            self.acks.append((self.clock(), msg.command, msg.result))
        elif kind == "STATUSTEXT":
            self._statustext(msg)
        return msg

    def pump_all(self) -> None:
        """Everything waiting, without blocking (the lockstep tests' way)."""
        self.heartbeat()
        while self.pump(0.0) is not None:
            pass

    def drain(self, seconds: float = 0.3) -> None:
        """Keep hearing for ``seconds`` (what was still on its way when the flight ended)."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.pump(0.02)

    def _statustext(self, msg: Any) -> None:
        text = msg.text
        if not msg.id:  # one message
            self.texts.append((self.clock(), msg.severity, text))
            return
        parts = self._chunks.setdefault(msg.id, [])
        parts.append(text)
        if len(text) < 50:  # the last chunk is the short (or empty, NUL) one
            self.texts.append((self.clock(), msg.severity, "".join(self._chunks.pop(msg.id))))

    def said(self, part: str) -> list[tuple[float, int, str]]:
        return [x for x in self.texts if part.lower() in x[2].lower()]

    def until(self, pred: Callable[[], T], timeout: float, what: str) -> T:
        """Pump until ``pred()`` is true (its value returned); AssertionError naming ``what`` after ``timeout`` s."""
        end = time.monotonic() + timeout
        while True:
            value = pred()
            if value:
                return value
            if time.monotonic() >= end:
                raise AssertionError(f"timed out after {timeout:g} s waiting for {what} (texts: {self.texts})")
            self.pump(0.01)

    def wait(self, kind: str | tuple[str, ...], pred: Callable[[Any], bool] = lambda m: True,
             timeout: float = 3.0) -> Any:
        kinds = (kind,) if isinstance(kind, str) else kind
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            msg = self.pump(0.02)
            if msg is not None and msg.get_type() in kinds and pred(msg):
                return msg
        raise AssertionError(f"timed out after {timeout:g} s waiting for {kinds} (texts: {self.texts})")

    def command(self, cmd: int, *params: float, timeout: float = 3.0) -> int:
        """COMMAND_LONG to flightctl; its ACK's result."""
        self.send_command(cmd, *params)
        return int(self.wait("COMMAND_ACK", lambda m: m.command == cmd, timeout).result)

    def send_command(self, cmd: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(1, 1, cmd, 0, *p)

    def setpoint(self, north: float, east: float, down: float) -> None:
        self.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, POSITION_ONLY,
                                                    north, east, down, 0, 0, 0, 0, 0, 0, 0, 0)

    def stream(self, seconds: float, send: Callable[[], None], hz: float = 10.0) -> None:
        """``send()`` at ``hz`` for ``seconds``, hearing everything meanwhile."""
        end = time.monotonic() + seconds
        nxt = 0.0
        while (now := time.monotonic()) < end:
            if now >= nxt:
                send()
                nxt = now + 1.0 / hz
            self.pump(0.005)

    # the flight, as the face announces it ("Flight state LANDED -> TAKING_OFF")
    def entered(self, state: str) -> int:
        return len(self.said(f"-> {state}"))


def arm(st: Station) -> int:
    return st.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)


def takeoff(st: Station) -> int:
    return st.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, TAKEOFF_ALT)


def land(st: Station) -> int:
    return st.command(M.MAV_CMD_NAV_LAND)


# ---- flightctl fly in a thread ------------------------------------------------------------------------
class Fly:
    """``run_fly(link, mission, gcs=udpout:127.0.0.1:port)`` on the wall clock, in a thread; ``done`` stops it."""

    def __init__(self, link: Any, port: int, mission: str | Path | None = None, cfg: FlightConfig | None = None,
                 max_duration: float = FLY_BUDGET_S) -> None:
        self.done = threading.Event()
        self.result: dict[str, Any] = {}

        def run() -> None:
            try:
                self.result["doc"] = run_fly(link, mission, gcs=f"udpout:127.0.0.1:{port}", install_signals=False,
                                             max_duration=max_duration, stop=self.done.is_set, flight_cfg=cfg)
            except BaseException as exc:  # surfaced by ended()
                self.result["error"] = exc

        self.thread = threading.Thread(target=run, name="flightctl-fly", daemon=True)
        self.thread.start()

    def ended(self, timeout: float) -> dict[str, Any]:
        """The fly JSON once ``run_fly`` has returned (by itself, or after a stop), within ``timeout`` s."""
        self.thread.join(timeout)
        assert not self.thread.is_alive(), f"flightctl fly did not end within {timeout:g} s"
        if "error" in self.result:
            raise AssertionError(f"run_fly raised {self.result['error']!r}") from self.result["error"]
        return self.result["doc"]

    def finish(self, timeout: float = FLY_JOIN_S) -> dict[str, Any]:
        self.done.set()
        return self.ended(timeout)


@contextlib.contextmanager
def gcs_session(link: Any, mission: str | Path | None = None,
                cfg: FlightConfig | None = None) -> Iterator[tuple[Station, Fly]]:
    """A ground station and ``fly --gcs`` over ``link``; yields once flightctl's heartbeat is heard.
    Afterwards ``fly`` is stopped (it lands first) and joined, bounded."""
    port = free_port()
    st = Station(port)
    fly = Fly(link, port, mission, cfg)
    try:
        st.until(lambda: "HEARTBEAT" in st.last or not fly.thread.is_alive(), 10.0, "flightctl's first HEARTBEAT")
        if "HEARTBEAT" not in st.last:
            fly.ended(1.0)  # raises run_fly's error
            raise AssertionError("flightctl fly ended before its first HEARTBEAT")
        yield st, fly
    finally:
        fly.done.set()
        fly.thread.join(FLY_JOIN_S)
        st.close()
    assert not fly.thread.is_alive(), "flightctl fly did not stop"


# ---- the SITL's truth, sampled ------------------------------------------------------------------------
Sample = tuple[tuple[float, float, float], str]  # (truth position, firmware phase or "")


class TruthWatch:
    """``sample()`` every 5 ms in a thread, for the ``with`` block: the SITL's truth, as it flew."""

    PERIOD_S = 0.005

    def __init__(self, sample: Callable[[], Sample]) -> None:
        self.sample = sample
        self.rows: list[tuple[float, float, float, float, str]] = []  # (t, x, y, z, phase)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="truth-watch", daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            (x, y, z), phase = self.sample()
            self.rows.append((time.monotonic(), x, y, z, phase))
            self._stop.wait(self.PERIOD_S)

    def __enter__(self) -> TruthWatch:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(2.0)
        assert not self._thread.is_alive(), "the truth watcher did not stop"

    def since(self, t0: float) -> list[tuple[float, float, float, float, str]]:
        return [r for r in list(self.rows) if r[0] >= t0]

    def max_xy(self, t0: float = -math.inf) -> float:
        return max((math.hypot(r[1], r[2]) for r in self.since(t0)), default=0.0)

    def max_z(self, t0: float = -math.inf) -> float:
        return max((r[3] for r in self.since(t0)), default=0.0)

    def phases(self) -> set[str]:
        return {r[4] for r in list(self.rows)}


def ardrone_sample(srv: ArdroneServer) -> Callable[[], Sample]:
    def sample() -> Sample:
        with srv.lock:
            p = srv.firmware.truth().position
            return (float(p[0]), float(p[1]), float(p[2])), srv.firmware.phase.value
    return sample


def mavlink_sample(srv: MavlinkVehicleServer) -> Callable[[], Sample]:
    def sample() -> Sample:
        p = srv.truth().position
        return (float(p[0]), float(p[1]), float(p[2])), ""
    return sample


def firmware(srv: ArdroneServer) -> tuple[Phase, bool, float]:
    """(phase, airborne, truth z) of the SITL drone, in one look."""
    with srv.lock:
        return srv.firmware.phase, srv.firmware.airborne, float(srv.firmware.truth().position[2])


def state_events(doc: dict[str, Any], part: str) -> list[dict[str, Any]]:
    return [e for e in doc["events"] if e["kind"] == "state" and part in e["detail"]]


def hovering(st: Station, srv: ArdroneServer | None, flights: int = 1, timeout: float = 12.0) -> None:
    """Wait for the ``flights``-th "-> HOVERING" (and, with ``srv``, the SITL drone's truth above 0.7 m)."""
    st.until(lambda: st.entered("HOVERING") >= flights
             and (srv is None or firmware(srv)[2] > 0.7), timeout, f"flight {flights} to hover")


def touched_down(st: Station, srv: ArdroneServer | None, flights: int = 1, timeout: float = 12.0) -> None:
    st.until(lambda: st.entered("LANDED") >= flights
             and (srv is None or firmware(srv)[0] is Phase.LANDED and firmware(srv)[2] < 0.05),
             timeout, f"flight {flights} to touch down")


def default_firmware(**changes: Any) -> Any:
    """The SITL's firmware config from configs/sitl.toml, with ``changes``."""
    return replace(default_plant_params()[1], **changes)


# ---- 1. a kill in the air -----------------------------------------------------------------------------
KILLS = {  # the ground station's two kills: (command, params, how the log names it)
    "force_disarm": (M.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, 21196.0), "force disarm"),
    "flight_termination": (M.MAV_CMD_DO_FLIGHTTERMINATION, (1.0,), "flight termination"),
}


@pytest.mark.parametrize("kill", list(KILLS))
def test_a_kill_in_the_air_stops_the_sitl_drones_motors(kill: str) -> None:
    cmd, params, named = KILLS[kill]
    with sitl_drone(seed=3) as srv, TruthWatch(ardrone_sample(srv)) as watch, \
            gcs_session(ardrone_uri(srv)) as (st, fly):
        assert arm(st) == M.MAV_RESULT_ACCEPTED
        assert takeoff(st) == M.MAV_RESULT_ACCEPTED
        hovering(st, srv)
        st.stream(0.5, lambda: None)  # hovering a moment
        t_kill = time.monotonic()
        assert st.command(cmd, *params) == M.MAV_RESULT_ACCEPTED
        st.until(lambda: firmware(srv)[0] is Phase.EMERGENCY, 3.0, "the SITL's firmware to cut the motors")
        t_cut = time.monotonic()
        doc = fly.ended(10.0)  # the kill ends the flight: no stop needed
        st.drain()
        phase, airborne, z = firmware(srv)  # after fly closed its link: still cut
        assert phase is Phase.EMERGENCY and not airborne and z == 0.0
    assert t_cut - t_kill < 3.0  # at once: the REF goes out in the next AT cycle (bounded loosely: shared CI)
    assert watch.max_z() > 0.7  # killed in the air ...
    after = watch.since(t_cut)
    assert after and all(r[4] == "emergency" and r[3] == 0.0 for r in after)  # ... and never flew again
    assert doc["final_state"] == "EMERGENCY"
    assert "kill" in doc["failsafes"]
    assert any(e["kind"] == "failsafe" and e["detail"].startswith("kill:") and named in e["detail"]
               for e in doc["events"])
    assert state_events(doc, "-> EMERGENCY")
    assert [sev for _t, sev, _x in st.said("kill")] == [M.MAV_SEVERITY_EMERGENCY], st.texts


class AtRelay:
    """The AT port between the link and the SITL drone (127.0.0.1): forwards each AT datagram, except those
    that arrive while :meth:`lose` is on (a burst of lost Wi-Fi on the uplink). Stopped after the block."""

    def __init__(self, to_port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = int(self.sock.getsockname()[1])
        self.to = ("127.0.0.1", to_port)
        self.lost_until = 0.0
        self.lost = 0
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="at-relay", daemon=True)

    def lose(self, seconds: float) -> None:
        self.lost_until = time.monotonic() + seconds

    def _run(self) -> None:
        out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            while not self._stop.is_set():
                try:
                    data = self.sock.recv(4096)
                except TimeoutError:
                    continue
                if time.monotonic() < self.lost_until:
                    self.lost += 1
                    continue
                out.sendto(data, self.to)
        finally:
            out.close()

    def __enter__(self) -> AtRelay:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self.thread.join(2.0)
        self.sock.close()


def test_a_kill_whose_first_refs_are_lost_still_stops_the_motors() -> None:
    # the uplink drops everything for 0.3 s from the kill on: the emergency REF must go on until the navdata
    # shows the motors cut, not end with the flight a few cycles later
    with sitl_drone(seed=3) as srv, AtRelay(srv.at_address[1]) as relay, \
            gcs_session(f"ardrone://127.0.0.1?at={relay.port}&navdata={srv.navdata_address[1]}") as (st, fly):
        assert arm(st) == M.MAV_RESULT_ACCEPTED
        assert takeoff(st) == M.MAV_RESULT_ACCEPTED
        hovering(st, srv)
        relay.lose(0.3)
        assert st.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 21196.0) == M.MAV_RESULT_ACCEPTED
        doc = fly.ended(10.0)
        time.sleep(0.3)
        phase, airborne, z = firmware(srv)
    assert relay.lost > 0
    assert phase is Phase.EMERGENCY and not airborne and z == 0.0, (phase, airborne, z)
    assert doc["final_state"] == "EMERGENCY" and "kill" in doc["failsafes"]
    assert any("emergency REF confirmed" in e["detail"] for e in doc["events"]), doc["events"]


# ---- 2. the pre-flight battery check, the SITL's battery at 10 % ---------------------------------------
def _battery_10(how: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> dict[str, Any]:
    """ArdroneServer options for a 10 % battery at start: a FirmwareConfig passed to the server, or
    ``[firmware] battery_start_pct`` in the sitl.toml of a user's config folder (FLIGHTCTL_CONFIG_DIR)."""
    if how == "firmware":
        return {"firmware": default_firmware(battery_start_pct=10.0)}
    shipped = sitl_config_path("sitl.toml").read_text()
    text, n = re.subn(r"(?m)^battery_start_pct\s*=\s*[0-9.]+", "battery_start_pct = 10.0", shipped)
    assert n == 1, "configs/sitl.toml has no [firmware] battery_start_pct line"
    (tmp_path / "sitl.toml").write_text(text)
    monkeypatch.setenv("FLIGHTCTL_CONFIG_DIR", str(tmp_path))  # the other files: the shipped ones
    assert default_plant_params()[1].battery_start_pct == 10.0
    return {}


@pytest.mark.parametrize("how", ["firmware", "config_dir"])
def test_a_10_percent_battery_denies_arm_and_takeoff_and_the_drone_stays_down(
        how: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    with sitl_drone(seed=4, **_battery_10(how, tmp_path, monkeypatch)) as srv, \
            TruthWatch(ardrone_sample(srv)) as watch, gcs_session(ardrone_uri(srv)) as (st, fly):
        st.wait("SYS_STATUS", lambda m: m.battery_remaining == 10, 5.0)  # the navdata's battery, fresh
        assert not st.last["SYS_STATUS"].onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
        assert arm(st) == M.MAV_RESULT_DENIED
        st.until(lambda: st.said("Preflight fail: battery 10 % < 30 %"), 2.0, "the battery check named")
        assert takeoff(st) == M.MAV_RESULT_DENIED  # not armed: refused by the face before any check
        hb = st.wait("HEARTBEAT")
        assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        # TAKEOFF's own battery check: armed at 50 %, the battery then at 10 % again
        with srv.lock:
            srv.firmware.battery_pct = 50.0
        st.wait("SYS_STATUS", lambda m: m.battery_remaining == 50, 3.0)
        assert arm(st) == M.MAV_RESULT_ACCEPTED
        with srv.lock:
            srv.firmware.battery_pct = 10.0
        st.wait("SYS_STATUS", lambda m: m.battery_remaining == 10, 3.0)
        n_before = len(st.said("Preflight fail: battery"))
        assert takeoff(st) == M.MAV_RESULT_DENIED
        st.until(lambda: len(st.said("Preflight fail: battery 10 % < 30 %")) > n_before, 2.0,
                 "the take-off's battery check named")
        st.stream(1.0, lambda: None)  # a second more: nothing moves
        doc = fly.finish()
    assert watch.max_z() == 0.0 and watch.phases() == {"landed"}  # never left the ground
    assert srv.stats["at_commands"] > 0  # (flightctl was talking to it all along)
    assert all(sev == M.MAV_SEVERITY_CRITICAL for _t, sev, _x in st.said("Preflight fail"))
    refused = [e["detail"] for e in doc["events"] if e["kind"] == "refused"]
    assert any(d.startswith("Arm:") and "battery 10 %" in d for d in refused), refused
    assert any(d.startswith("Takeoff:") and "battery 10 %" in d for d in refused), refused
    assert not state_events(doc, "LANDED -> TAKING_OFF")
    assert doc["final_state"] == "LANDED"


# ---- 3. two flights in one session --------------------------------------------------------------------
def test_two_flights_in_one_session_against_the_sitl_drone() -> None:
    cfg = read_flight_config()
    with sitl_drone(seed=5) as srv, gcs_session(ardrone_uri(srv)) as (st, fly):
        for flight in (1, 2):
            assert arm(st) == M.MAV_RESULT_ACCEPTED, (flight, st.texts)
            assert takeoff(st) == M.MAV_RESULT_ACCEPTED, (flight, st.texts)
            hovering(st, srv, flight)
            st.stream(0.5, lambda: None)
            assert land(st) == M.MAV_RESULT_ACCEPTED
            touched_down(st, srv, flight)
            if flight == 1:  # disarmed by itself land_disarm after the touch-down, before the next arm
                st.until(lambda: st.said("Disarmed: "), cfg.land_disarm + 2.0, "the auto-disarm")
                st.wait("HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 2.0)
        doc = fly.finish()
        phase, airborne, z = firmware(srv)
    takeoffs = [r for _t, c, r in st.acks if c == M.MAV_CMD_NAV_TAKEOFF]
    assert takeoffs == [M.MAV_RESULT_ACCEPTED] * 2
    assert len(state_events(doc, "LANDED -> TAKING_OFF")) == 2
    downs = state_events(doc, "LANDING -> LANDED")
    assert len(downs) == 2
    disarms = [e for e in doc["events"] if e["kind"] == "armed" and "disarmed" in e["detail"]]
    assert disarms and disarms[0]["t"] - downs[0]["t"] == pytest.approx(cfg.land_disarm, abs=0.1)
    assert doc["final_state"] == "LANDED" and doc["failsafes"] == []
    assert phase is Phase.LANDED and not airborne and z < 0.05


# ---- 4. SIGTERM to `flightctl fly --mission square --gcs` ------------------------------------------------
def test_sigterm_during_a_mission_lands_then_exits_cleanly(tmp_path: Path) -> None:
    out = tmp_path / "fly.json"
    err = tmp_path / "fly.stderr"
    port = free_port()
    st = Station(port)
    proc: subprocess.Popen[bytes] | None = None
    try:
        with sitl_drone(seed=6) as srv:
            with err.open("wb") as err_f:
                proc = subprocess.Popen(
                    [sys.executable, "-m", "flightctl.cli", "fly", "--link", ardrone_uri(srv), "--mission", "square",
                     "--gcs", f"udpout:127.0.0.1:{port}", "--no-log", "--json", str(out)],
                    stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err_f)
            st.until(lambda: firmware(srv)[2] >= 0.8, 20.0, "the drone to take off to 0.8 m")
            st.until(lambda: srv.truth().position[0] > 0.3, 20.0, "the square's first leg past x = 0.3 m")
            assert firmware(srv)[1]  # in the air, on the mission
            proc.send_signal(signal.SIGTERM)
            st.until(lambda: proc.poll() is not None, 30.0, "flightctl fly to exit after SIGTERM")
            st.drain(0.2)
            z = firmware(srv)[2]
            phase = firmware(srv)[0]
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)
        st.close()
    assert proc.returncode == 0, err.read_text()[-2000:]
    doc = json.loads(out.read_text())
    assert doc["final_state"] == "LANDED"
    assert "stop" in doc["failsafes"]
    assert any("SIGTERM" in e["detail"] for e in doc["events"] if e["kind"] == "failsafe")
    assert state_events(doc, "MISSION -> LANDING")
    assert z < 0.05 and phase is Phase.LANDED
    told = st.said("Landing: signal SIGTERM")
    assert told and told[0][1] == M.MAV_SEVERITY_NOTICE, st.texts


# ---- 5. the geofence holds an offboard setpoint beyond it ----------------------------------------------
def test_the_geofence_holds_an_offboard_setpoint_3_m_beyond_it() -> None:
    fence = read_flight_config().geofence
    far = fence.max_distance + 3.0
    with sitl_drone(seed=7) as srv, TruthWatch(ardrone_sample(srv)) as watch, \
            gcs_session(ardrone_uri(srv)) as (st, fly):
        assert arm(st) == M.MAV_RESULT_ACCEPTED
        assert takeoff(st) == M.MAV_RESULT_ACCEPTED
        hovering(st, srv)
        st.stream(6.0, lambda: st.setpoint(far, 0.0, -TAKEOFF_ALT))  # NED: north = paper x
        x_end = srv.truth().position[0]
        assert land(st) == M.MAV_RESULT_ACCEPTED
        touched_down(st, srv)
        doc = fly.finish()
    print(f"max horizontal distance {watch.max_xy():.3f} m, x at the end of the stream {x_end:.3f} m")
    assert watch.max_xy() <= fence.max_distance + FENCE_MARGIN
    assert x_end >= fence.max_distance - FENCE_MARGIN - 0.5  # it flew toward the setpoint, up to the fence
    held = st.said("Setpoint held at the geofence")
    assert len(held) == 1 and "max_distance" in held[0][2], st.texts  # told once, naming the fence
    assert any(e["kind"] == "geofence" for e in doc["events"])
    assert doc["final_state"] == "LANDED"


# ---- 6. offboard loss (lockstep SITL, simulated time) --------------------------------------------------
def fly_lockstep(steps: list[tuple[float, Callable[[Station], Any]]], end: float,
                 cfg: FlightConfig | None = None) -> tuple[dict[str, Any], Station, list[tuple[float, tuple]]]:
    """``fly --gcs`` over ``sitl://`` (the lockstep SITL on 127.0.0.1) on the lockstep clock: each period
    the ground station hears what came and runs the ``steps`` due by simulated time; the SITL's truth
    (its noise-free plant, from the link) is recorded each period. Stops at ``end`` s (landing first)."""
    srv = LockstepServer(port=0).start()
    try:
        link = SitlTransport(srv.uri, period=0.01)
        clk = LockstepClock(0.01)
        port = free_port()
        st = Station(port, clock=clk.now)
        todo = sorted(steps, key=lambda s: s[0])
        truth: list[tuple[float, tuple]] = []

        def stop() -> bool:
            t = clk.now()
            tr = link.truth()
            if tr is not None:
                truth.append((t, tuple(tr.position)))
            st.pump_all()
            while todo and todo[0][0] <= t:
                todo.pop(0)[1](st)
            return t >= end

        try:
            doc = run_fly(link, None, gcs=f"udpout:127.0.0.1:{port}", clock=clk, install_signals=False, stop=stop,
                          max_duration=end + 30.0, flight_cfg=cfg or read_flight_config())
            st.pump_all()
        finally:
            st.close()
    finally:
        srv.stop()
    return doc, st, truth


def test_an_offboard_loss_is_told_and_held_not_flown_on() -> None:
    cfg = read_flight_config()
    target = (2.5, 0.0, -TAKEOFF_ALT)  # NED: 2.5 m north, inside the fence
    last_sp = 6.5  # the last setpoint [s]: the stream stops with the vehicle on its way out there
    steps: list[tuple[float, Callable[[Station], Any]]] = [
        (1.0, lambda g: g.send_command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)),
        (1.5, lambda g: g.send_command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, TAKEOFF_ALT)),
    ]
    steps += [(6.0 + 0.1 * k, lambda g: g.setpoint(*target)) for k in range(round((last_sp - 6.0) / 0.1) + 1)]
    doc, st, truth = fly_lockstep(steps, end=24.0, cfg=cfg)
    hold = st.said("Offboard lost: holding")
    assert len(hold) == 1 and hold[0][1] == M.MAV_SEVERITY_WARNING, st.texts
    t_hold = hold[0][0]
    assert last_sp + COM_OF_LOSS_T <= t_hold <= last_sp + COM_OF_LOSS_T + 0.2
    assert "offboard_loss_hold" in doc["failsafes"]
    # held where it can stop (braking from its speed at the loss, PX4's way), never flown on to the stale
    # setpoint, and not overshot and flown back either
    x_hold = next(p[0] for t, p in truth if t >= t_hold)
    held = [p for t, p in truth if t_hold <= t <= t_hold + cfg.land_timeout - 0.1]
    print(f"x at the loss {x_hold:.3f} m, max x while holding {max(p[0] for p in held):.3f} m, "
          f"settled at {held[-1][0]:.3f} m")
    assert 0.5 < x_hold < target[0] - 0.5  # (the stream stopped with the vehicle on its way)
    assert max(p[0] for p in held) < target[0] - 0.2
    assert held[-1][0] >= x_hold  # it stops ahead of where the loss found it, never turns back
    assert max(p[0] for p in held) - held[-1][0] < 0.3 and abs(held[-1][2] - TAKEOFF_ALT) < 0.15
    # still lost land_timeout later: it lands (told), and the session ends on the ground
    landing = st.said("Offboard lost: landing")
    assert landing and landing[0][0] == pytest.approx(t_hold + cfg.land_timeout, abs=0.1), st.texts
    assert doc["failsafes"][:2] == ["offboard_loss_hold", "offboard_loss_land"]
    assert doc["final_state"] == "LANDED" and truth[-1][1][2] < 0.05


def test_the_ceiling_holds_an_offboard_setpoint_above_it() -> None:
    fence = read_flight_config().geofence
    up = fence.max_altitude + 0.3  # above the fence's ceiling, below the face's own limit (dropped there)
    steps: list[tuple[float, Callable[[Station], Any]]] = [
        (1.0, lambda g: g.send_command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)),
        (1.5, lambda g: g.send_command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, TAKEOFF_ALT)),
        (12.0, lambda g: g.send_command(M.MAV_CMD_NAV_LAND)),
    ]
    steps += [(6.0 + 0.1 * k, lambda g: g.setpoint(0.5, 0.0, -up)) for k in range(55)]
    doc, st, truth = fly_lockstep(steps, end=16.0)
    z_max = max(p[2] for _t, p in truth)
    print(f"max z {z_max:.3f} m")
    assert fence.max_altitude - FENCE_MARGIN - 0.1 <= z_max <= fence.max_altitude
    told = [x[2] for x in st.said("geofence")]
    assert told == [f"Setpoint held at the geofence (max_altitude {fence.max_altitude:.1f} m)"], st.texts
    assert doc["final_state"] == "LANDED"


# ---- 7. MAVSDK's kill --------------------------------------------------------------------------------
async def _first(agen: Any, pred: Callable[[Any], bool], timeout: float, what: str) -> Any:
    async def go() -> Any:
        async for v in agen:
            if pred(v):
                return v
        raise AssertionError(f"subscription {what} ended")

    try:
        return await asyncio.wait_for(go(), timeout)
    except TimeoutError:
        raise AssertionError(f"timed out after {timeout:g} s waiting for {what}") from None
    finally:
        await agen.aclose()


async def _mavsdk_kill(port: int, log: list[str]) -> tuple[float, float]:
    """MAVSDK flies the drone up and kills it; returns (monotonic time before, after) ``action.kill()``."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await sdk.first_autopilot(timeout_s=10.0)
        assert system is not None, "MAVSDK saw no autopilot heartbeat"
        tel, action = TelemetryAsync(system), ActionAsync(system)
        try:
            await _first(tel.subscribe_health(), lambda h: h.is_armable, 10.0, "health.is_armable")
            await action.set_takeoff_altitude(TAKEOFF_ALT)
            await action.arm()
            await action.takeoff()
            log.append("took off")
            await _first(tel.subscribe_in_air(), lambda a: a, 10.0, "in_air")
            await _first(tel.subscribe_position_velocity_ned(), lambda p: -p.position.down_m > 0.8, 10.0,
                         "the climb past 0.8 m")
            log.append("in the air")
            t_before = time.monotonic()
            await action.kill()  # ARM_DISARM(0, 21196); raises ActionError unless ACCEPTED
            t_after = time.monotonic()
            log.append("killed")
            return t_before, t_after
        finally:
            for plugin in (action, tel):
                plugin.destroy()


def test_mavsdk_kill_in_the_air_stops_the_sitl_drones_motors() -> None:
    mavsdk = pytest.importorskip("mavsdk", reason="MAVSDK-Python not installed (pip install -e '.[gcs-test]')")
    if not mavsdk.__version__.startswith("4."):
        pytest.skip(f"needs the native mavsdk 4.x binding, found {mavsdk.__version__}")
    port = free_port()
    log: list[str] = []
    with sitl_drone(seed=8) as srv, TruthWatch(ardrone_sample(srv)) as watch:
        fly = Fly(ardrone_uri(srv), port)
        try:
            try:
                t_before, t_after = asyncio.run(asyncio.wait_for(_mavsdk_kill(port, log), 40.0))
            except BaseException as exc:
                raise AssertionError(f"MAVSDK script failed after {log}: {exc!r}") from exc
            doc = fly.ended(10.0)  # the kill ends the flight
            phase, airborne, z = firmware(srv)
        finally:
            fly.done.set()
            fly.thread.join(FLY_JOIN_S)
    assert phase is Phase.EMERGENCY and not airborne and z == 0.0
    assert watch.max_z() > 0.7
    cut = [r for r in watch.rows if r[4] == "emergency"]
    assert cut and t_before - TruthWatch.PERIOD_S <= cut[0][0] <= t_after + 0.2  # cut by this kill, at once
    assert all(r[4] != "emergency" for r in watch.rows if r[0] < t_before)
    assert all(r[3] == 0.0 for r in cut)
    assert doc["final_state"] == "EMERGENCY" and "kill" in doc["failsafes"]
    assert any(e["kind"] == "failsafe" and "force disarm" in e["detail"] for e in doc["events"])


# ---- 8. QGroundControl-style fence upload and download --------------------------------------------------
def _home() -> tuple[float, float]:
    gcs = tomllib.loads(config_file("flight.toml").read_text())["gcs"]
    return float(gcs["home_lat"]), float(gcs["home_lon"])


def _latlon_e7(home: tuple[float, float], north: float, east: float) -> tuple[int, int]:
    lat = home[0] + math.degrees(north / EARTH_RADIUS_M)
    lon = home[1] + math.degrees(east / (EARTH_RADIUS_M * math.cos(math.radians(home[0]))))
    return round(lat * 1e7), round(lon * 1e7)


FenceItem = tuple[int, float, int, int]  # (command, param1, lat e7, lon e7)


def upload_fence(st: Station, items: list[FenceItem]) -> tuple[Any, list[int]]:
    """QGroundControl's fence upload: MISSION_COUNT (FENCE), each MISSION_REQUEST_INT answered with its
    MISSION_ITEM_INT (MAV_FRAME_GLOBAL); returns the MISSION_ACK and the sequence numbers asked for."""
    st.mav.mission_count_send(1, 1, len(items), FENCE)
    asked: list[int] = []
    while True:
        msg = st.wait(("MISSION_REQUEST_INT", "MISSION_ACK"), timeout=3.0)
        if msg.get_type() == "MISSION_ACK":
            return msg, asked
        assert msg.mission_type == FENCE, msg
        asked.append(msg.seq)
        cmd, p1, lat, lon = items[msg.seq]
        st.mav.mission_item_int_send(1, 1, msg.seq, M.MAV_FRAME_GLOBAL, cmd, 0, 1, p1, 0, 0, 0, lat, lon, 0.0,
                                     FENCE)


def download_fence(st: Station) -> list[Any]:
    st.mav.mission_request_list_send(1, 1, FENCE)
    count = st.wait("MISSION_COUNT", lambda m: m.mission_type == FENCE).count
    got = []
    for seq in range(count):
        st.mav.mission_request_int_send(1, 1, seq, FENCE)
        got.append(st.wait("MISSION_ITEM_INT", lambda m, s=seq: m.seq == s and m.mission_type == FENCE))
    st.mav.mission_ack_send(1, 1, M.MAV_MISSION_ACCEPTED, FENCE)
    return got


def test_fence_upload_download_and_an_uploaded_fence_holds_a_setpoint() -> None:
    home = _home()
    vertex, circle = M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
    square = [(vertex, 4.0, *_latlon_e7(home, n, e)) for n, e in ((2.5, 2.5), (2.5, -2.5), (-2.5, -2.5), (-2.5, 2.5))]
    qgc_fence: list[FenceItem] = [*square, (circle, 2.0, *_latlon_e7(home, 1.0, 0.0)),
                                  (M.MAV_CMD_NAV_FENCE_RETURN_POINT, 0.0, *_latlon_e7(home, 0.0, 0.0))]
    small: list[FenceItem] = [(circle, 1.5, *_latlon_e7(home, 0.0, 0.0))]
    radius = small[0][1]
    srv = MavlinkVehicleServer("udpin:127.0.0.1:0", seed=9).start()
    try:
        with TruthWatch(mavlink_sample(srv)) as watch, \
                gcs_session(f"mavlink://udpout:127.0.0.1:{srv.address[1]}") as (st, fly):
            ack, asked = upload_fence(st, qgc_fence)
            assert (ack.type, ack.mission_type) == (M.MAV_MISSION_ACCEPTED, FENCE)
            assert asked == list(range(len(qgc_fence)))
            st.until(lambda: st.said("Fence uploaded: 2 zones"), 2.0, "the fence upload told")
            got = download_fence(st)
            assert [(m.command, m.param1, m.x, m.y) for m in got] == [(c, p, x, y) for c, p, x, y in qgc_fence]
            assert all(m.frame == M.MAV_FRAME_GLOBAL for m in got)
            st.mav.mission_request_list_send(1, 1, M.MAV_MISSION_TYPE_MISSION)  # the mission is not the fence
            assert st.wait("MISSION_COUNT", lambda m: m.mission_type == M.MAV_MISSION_TYPE_MISSION).count == 0
            # a fence smaller than flight.toml's replaces it, and holds an offboard setpoint 2.5 m out
            ack, _ = upload_fence(st, small)
            assert (ack.type, ack.mission_type) == (M.MAV_MISSION_ACCEPTED, FENCE)
            assert [(m.command, m.param1, m.x, m.y) for m in download_fence(st)] == small
            assert arm(st) == M.MAV_RESULT_ACCEPTED, st.texts
            assert takeoff(st) == M.MAV_RESULT_ACCEPTED, st.texts
            hovering(st, None)
            t_stream = time.monotonic()
            st.stream(5.0, lambda: st.setpoint(2.5, 0.0, -TAKEOFF_ALT))
            reached = math.hypot(*srv.truth().position[:2])
            assert land(st) == M.MAV_RESULT_ACCEPTED
            touched_down(st, None)
            doc = fly.finish()
    finally:
        srv.stop()
    print(f"max horizontal distance {watch.max_xy():.3f} m (while streaming {watch.max_xy(t_stream):.3f} m), "
          f"at the end of the stream {reached:.3f} m")
    assert watch.max_xy() <= radius + FENCE_MARGIN
    assert reached >= radius - FENCE_MARGIN - 0.4  # it flew out to the uploaded fence, not beyond
    held = st.said("Setpoint held at the geofence")
    assert len(held) == 1 and "inclusion circle" in held[0][2], st.texts
    zones = [e["detail"] for e in doc["events"] if e["kind"] == "geofence" and "from the ground station" in e["detail"]]
    assert len(zones) == 2 and zones[0].startswith("2 zones") and zones[1].startswith("1 zones"), zones
    assert doc["final_state"] == "LANDED"
