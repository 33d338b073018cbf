"""``MavlinkTransport.emergency()``: flight termination and force disarm sent back to back, both ACKs
awaited, one link event saying what came back; a vehicle that refuses one still gets the other, and one
that answers nothing costs at most ``ack_timeout * retries``.

Against the SITL's MAVLink vehicle on 127.0.0.1 (a free port), stopped, bounded in time, when each test ends.
"""

from __future__ import annotations

import time
from typing import Any

from flightctl.links.mavlink import MavlinkTransport
from protocols.mavlink import mavlink2
from sitl.mavlink_vehicle import MavlinkVehicleServer
from sitl.vehicle_model import VehiclePhase

M = mavlink2


def _uri(srv: MavlinkVehicleServer) -> str:
    return f"mavlink://udpout:127.0.0.1:{srv.address[1]}"


def test_both_kill_commands_are_sent_and_answered() -> None:
    srv = MavlinkVehicleServer("udpin:127.0.0.1:0", seed=1).start()
    try:
        with MavlinkTransport(_uri(srv), connect_timeout=3) as link:
            end = time.monotonic() + 0.5  # the stream requests of open() answered first
            while time.monotonic() < end:
                link.read_state(0.05)
            with srv.lock:
                before = dict(srv.vehicle.stats)
            link.emergency()
            assert link.drain_events() == [("link", "emergency: DO_FLIGHTTERMINATION ACCEPTED, force disarm ACCEPTED")]
            assert link.terminated and link.health().detail["command_failures"] == 0
            with srv.lock:
                assert srv.vehicle.stats["commands"] - before["commands"] == 2
                assert srv.vehicle.model.phase == VehiclePhase.EMERGENCY
    finally:
        srv.stop()


def test_a_vehicle_without_flight_termination_is_still_force_disarmed() -> None:
    srv = MavlinkVehicleServer("udpin:127.0.0.1:0", seed=2).start()
    veh = srv.vehicle
    real = veh._command

    def no_termination(m: Any, now_us: int) -> int:  # an autopilot that does not know command 185
        if int(m.command) == M.MAV_CMD_DO_FLIGHTTERMINATION:
            return int(M.MAV_RESULT_UNSUPPORTED)
        return real(m, now_us)

    veh._command = no_termination  # type: ignore[method-assign]
    try:
        with MavlinkTransport(_uri(srv), connect_timeout=3) as link:
            link.arm()
            with srv.lock:
                assert veh.model.armed
            link.emergency()
            assert link.drain_events() == [
                ("link", "emergency: DO_FLIGHTTERMINATION UNSUPPORTED, force disarm ACCEPTED")]
            assert "UNSUPPORTED" in link.last_command_error and link.terminated
            with srv.lock:
                assert not veh.model.armed and veh.model.phase == VehiclePhase.LANDED
    finally:
        srv.stop()


def test_an_unanswered_kill_is_reported_and_bounded() -> None:
    srv = MavlinkVehicleServer("udpin:127.0.0.1:0", seed=3).start()
    try:
        link = MavlinkTransport(_uri(srv), connect_timeout=3, ack_timeout=0.1, retries=2)
        with link:
            end = time.monotonic() + 0.5  # the stream requests of open() answered first
            while time.monotonic() < end:
                link.read_state(0.05)
            failures = link.health().detail["command_failures"]
            srv.stop()  # nobody answers from now on
            t0 = time.monotonic()
            link.emergency()
            elapsed = time.monotonic() - t0
            assert 0.15 <= elapsed <= 0.6, elapsed  # both retried in parallel: one ack_timeout * retries
            assert link.drain_events() == [("link", "emergency: DO_FLIGHTTERMINATION no COMMAND_ACK, "
                                                    "force disarm no COMMAND_ACK")]
            assert link.health().detail["command_failures"] - failures == 2 and link.terminated
            st = link.read_state(0.05)
            assert st is None
    finally:
        srv.stop()
