"""Safety over the GCS face, many periods at a time: a pymavlink ground station on a real UDP socket of
127.0.0.1 scripts commands by simulated time while ``run_fly`` flies inproc:// in lockstep.

Kill (force-disarm 21196, DO_FLIGHTTERMINATION), the pre-flight checks on ARM and TAKEOFF, repeated
flights in one session, failsafes told to the ground station, the geofence on offboard setpoints.
"""

from __future__ import annotations

import socket
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

from pymavlink import mavutil

from flightctl.fly import _inproc_options, run_fly
from flightctl.links.inproc import InprocTransport
from flightctl.runtime.clock import LockstepClock
from flightctl.runtime.flight import read_flight_config

M = mavutil.mavlink


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Vehicle(InprocTransport):
    """The in-process vehicle, recording its flight actions; ``battery`` [%] is what it reports."""

    def __init__(self, battery: float = 90.0, silent: Callable[[float], bool] | None = None) -> None:
        super().__init__("inproc://", **_inproc_options(0.01))
        self.battery = battery
        self.silent = silent
        self.actions: list[tuple[float, str]] = []
        self.x_max = 0.0

    def _send(self, cmd):  # type: ignore[no-untyped-def]
        super()._send(cmd)
        self.x_max = max(self.x_max, self.plant.truth().position[0])

    def _read_state(self, timeout):  # type: ignore[no-untyped-def]
        if self.silent is not None and self.silent(self.plant.t):
            return None
        return replace(super()._read_state(timeout), battery_pct=self.battery)

    def _action(self, name):  # type: ignore[no-untyped-def]
        self.actions.append((self.plant.t, name))
        super()._action(name)


@dataclass
class Script:
    """Ground-station steps by simulated time: ``at(t, fn)`` runs ``fn(gcs)`` once t is reached."""

    steps: list[tuple[float, Callable[[Gcs], Any]]] = field(default_factory=list)
    end: float = 60.0

    def at(self, t: float, fn: Callable[[Gcs], Any]) -> Script:
        self.steps.append((t, fn))
        self.steps.sort(key=lambda s: s[0])
        return self


class Gcs:
    """A pymavlink ground station: heartbeats every simulated second, everything it hears recorded."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, dialect="common")
        self.acks: list[tuple[float, int, int]] = []  # (t, command, result)
        self.texts: list[tuple[float, int, str]] = []  # (t, severity, text)
        self.last: dict[str, Any] = {}
        self.t = 0.0
        self._hb = -1.0

    def pump(self, t: float) -> None:
        self.t = t
        while (msg := self.conn.recv_match(blocking=False)) is not None:
            kind = msg.get_type()
            self.last[kind] = msg
            if kind == "COMMAND_ACK":
                self.acks.append((t, msg.command, msg.result))
            elif kind == "STATUSTEXT":
                self.texts.append((t, msg.severity, msg.text))
        if t - self._hb >= 1.0 and "HEARTBEAT" in self.last:
            self._hb = t
            self.conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def command(self, cmd: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(1, 1, cmd, 0, *p)

    def ack(self, cmd: int) -> int | None:
        """The result of the last ACK of ``cmd``."""
        results = [r for _t, c, r in self.acks if c == cmd]
        return results[-1] if results else None

    def said(self, part: str) -> list[tuple[float, int, str]]:
        return [x for x in self.texts if part.lower() in x[2].lower()]


def fly(vehicle: Vehicle, script: Script, cfg: Any = None) -> tuple[dict[str, Any], Gcs]:
    port = _free_port()
    gcs = Gcs(port)
    clk = LockstepClock(0.01)
    todo = list(script.steps)

    def stop() -> bool:
        t = clk.now()
        gcs.pump(t)
        while todo and todo[0][0] <= t:
            todo.pop(0)[1](gcs)
        return t >= script.end

    try:
        doc = run_fly(vehicle, None, gcs=f"udpout:127.0.0.1:{port}", clock=clk, install_signals=False,
                      stop=stop, max_duration=script.end + 30.0, flight_cfg=cfg or read_flight_config())
        gcs.pump(clk.now())
    finally:
        gcs.conn.close()
    return doc, gcs


def arm(g: Gcs) -> None:
    g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)


def takeoff(g: Gcs) -> None:
    g.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), 0, 0, 1.0)


def land(g: Gcs) -> None:
    g.command(M.MAV_CMD_NAV_LAND)


def test_force_disarm_in_the_air_stops_the_motors():
    v = Vehicle()
    doc, g = fly(v, Script(end=20.0).at(1.0, arm).at(1.5, takeoff)
                 .at(8.0, lambda g: g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)))
    assert g.ack(M.MAV_CMD_COMPONENT_ARM_DISARM) == M.MAV_RESULT_ACCEPTED
    assert any(name == "emergency" for _t, name in v.actions)
    assert v.emergency_cut and not v.flying
    assert doc["final_state"] == "EMERGENCY"
    assert "kill" in doc["failsafes"]
    assert any("ground station" in e["detail"] and e["kind"] == "failsafe" for e in doc["events"])
    assert any(sev == M.MAV_SEVERITY_EMERGENCY for _t, sev, _text in g.said("kill"))


def test_flight_termination_stops_the_motors():
    v = Vehicle()
    doc, g = fly(v, Script(end=20.0).at(1.0, arm).at(1.5, takeoff)
                 .at(8.0, lambda g: g.command(M.MAV_CMD_DO_FLIGHTTERMINATION, 1)))
    assert g.ack(M.MAV_CMD_DO_FLIGHTTERMINATION) == M.MAV_RESULT_ACCEPTED
    assert v.emergency_cut
    assert doc["final_state"] == "EMERGENCY"


def test_a_plain_disarm_in_the_air_stays_denied():
    v = Vehicle()
    doc, g = fly(v, Script(end=14.0).at(1.0, arm).at(1.5, takeoff)
                 .at(8.0, lambda g: g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0)).at(10.0, land))
    assert g.ack(M.MAV_CMD_COMPONENT_ARM_DISARM) == M.MAV_RESULT_DENIED
    assert not v.emergency_cut and doc["final_state"] == "LANDED"


def test_low_battery_refuses_arm_and_takeoff_with_the_check_named():
    v = Vehicle(battery=10.0)
    doc, g = fly(v, Script(end=4.0).at(1.0, arm).at(2.0, takeoff))
    results = [r for _t, c, r in g.acks if c in (M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_NAV_TAKEOFF)]
    assert results and all(r == M.MAV_RESULT_DENIED for r in results)
    texts = g.said("preflight fail: battery 10 %")
    assert texts, g.texts
    assert not any(name == "takeoff" for _t, name in v.actions)


def test_arm_with_no_vehicle_state_is_denied_and_the_battery_is_unknown():
    v = Vehicle(silent=lambda t: True)
    doc, g = fly(v, Script(end=3.0).at(1.0, arm))
    assert g.ack(M.MAV_CMD_COMPONENT_ARM_DISARM) == M.MAV_RESULT_DENIED
    assert g.said("preflight fail")
    status = g.last["SYS_STATUS"]
    assert status.battery_remaining == -1
    assert not status.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
    assert not status.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_3D_GYRO  # nothing heard from it


def test_a_healthy_vehicle_on_the_ground_is_armable_on_sys_status():
    v = Vehicle()
    doc, g = fly(v, Script(end=3.0))
    health = g.last["SYS_STATUS"].onboard_control_sensors_health
    assert health & M.MAV_SYS_STATUS_PREARM_CHECK and health & M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    assert g.last["SYS_STATUS"].battery_remaining == 90


def test_two_flights_in_one_session():
    v = Vehicle()
    s = Script(end=40.0).at(1.0, arm).at(1.5, takeoff).at(8.0, land)
    s.at(20.0, arm).at(20.5, takeoff).at(28.0, land)
    doc, g = fly(v, s)
    takeoffs = [t for t, name in v.actions if name == "takeoff"]
    assert len(takeoffs) == 2, (v.actions, g.texts)
    assert [r for _t, c, r in g.acks if c == M.MAV_CMD_NAV_TAKEOFF] == [M.MAV_RESULT_ACCEPTED] * 2
    ups = [e for e in doc["events"] if e["kind"] == "state" and "LANDED -> TAKING_OFF" in e["detail"]]
    assert len(ups) == 2
    assert doc["final_state"] == "LANDED"


def test_an_arm_without_take_off_disarms_after_the_documented_time():
    v = Vehicle()
    doc, g = fly(v, Script(end=16.0).at(1.0, arm))
    disarmed = [e for e in doc["events"] if e["kind"] == "armed" and "disarmed" in e["detail"]]
    assert disarmed, doc["events"]
    assert disarmed[0]["t"] >= 1.0 + 5.0
    assert disarmed[0]["t"] == __import__("pytest").approx(1.0 + read_flight_config().arm_timeout, abs=0.2)


def test_a_link_loss_hover_is_told_to_the_ground_station_with_its_reason():
    v = Vehicle(silent=lambda t: 8.0 <= t < 9.0)
    doc, g = fly(v, Script(end=16.0).at(1.0, arm).at(1.5, takeoff).at(12.0, land))
    assert "link_lost_hover" in doc["failsafes"]
    warn = g.said("no vehicle state")
    assert warn and all(sev == M.MAV_SEVERITY_WARNING for _t, sev, _x in warn)


def test_low_battery_in_the_air_is_critical_on_the_ground_station():
    v = Vehicle()

    def drain(g: Gcs) -> None:
        v.battery = 10.0

    doc, g = fly(v, Script(end=16.0).at(1.0, arm).at(1.5, takeoff).at(8.0, drain))
    assert "low_battery" in doc["failsafes"]
    crit = g.said("battery")
    assert any(sev == M.MAV_SEVERITY_CRITICAL for _t, sev, _x in crit), g.texts


def test_an_offboard_setpoint_beyond_the_fence_is_held_at_the_fence():
    v = Vehicle()
    fence = read_flight_config().geofence
    far = fence.max_distance + 3.0

    def setpoint(g: Gcs) -> None:
        # NED: x north = paper x; 1 m up
        g.conn.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b1001_1111_1000,
                                                      far, 0.0, -1.0, 0, 0, 0, 0, 0, 0, 0.0, 0)

    s = Script(end=40.0).at(1.0, arm).at(1.5, takeoff)
    for k in range(0, 200):
        s.at(8.0 + 0.1 * k, setpoint)
    s.at(30.0, land)
    doc, g = fly(v, s)
    assert v.x_max <= fence.max_distance + 0.3
    assert v.x_max >= fence.max_distance - 1.5  # it flew toward the setpoint, up to the fence
    told = g.said("fence")
    assert 1 <= len(told) <= 2, g.texts
