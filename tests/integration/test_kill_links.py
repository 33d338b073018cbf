"""The kill (``Transport.emergency()``) on every link, against its SITL face: each vehicle is flown into the
air, killed there, and its own state (and, for the AR.Drone, the SITL's truth log) says the motors stopped
and it lies on the ground.

Real UDP on 127.0.0.1 (free ports) or a private python-can ``virtual`` channel; every server is stopped,
bounded in time, when its test ends.
"""

from __future__ import annotations

import time
import uuid
from pathlib import Path

import pytest
from helpers import ardrone_uri, run_until, sitl_drone, wait_until

from flightctl.links.ardrone import ArdroneTransport
from flightctl.links.can import CanTransport
from flightctl.links.mavlink import MavlinkTransport
from flightctl.links.sitl import SitlTransport
from flightctl.logs.review import read_truth
from flightctl.messages import HOVER_COMMAND, Command, VehicleState
from protocols import hil
from protocols.ardrone.navdata import DroneState
from protocols.can import Phase as CanPhase
from protocols.mavlink import mavlink2
from sitl.can_vehicle import CanVehicleServer
from sitl.firmware import Phase
from sitl.lockstep import LockstepServer
from sitl.mavlink_vehicle import MavlinkVehicleServer
from sitl.vehicle_model import VehiclePhase

M = mavlink2
HOVER = HOVER_COMMAND
AIRBORNE_M = 0.6
"""[m] the height a vehicle is killed at (every face's take-off goes to about 1 m)."""


def airborne(s: VehicleState) -> bool:
    return s.flying and not s.landed and s.position[2] > AIRBORNE_M


def killed(s: VehicleState) -> bool:
    """The vehicle's state after a kill: in emergency, on the ground, motors not running."""
    return s.emergency and s.landed and not s.flying and s.position[2] < 0.05


# ---- ardrone:// ---------------------------------------------------------------------------------------


def test_ardrone_kill_in_the_air_cuts_the_motors_and_the_truth_log_shows_it(tmp_path: Path) -> None:
    truth_path = tmp_path / "truth.mcap"
    with sitl_drone(seed=1, truth_log=truth_path) as srv:
        with ArdroneTransport(ardrone_uri(srv), connect_timeout=3.0) as link:
            assert link.flat_trim is True  # sent at open, on the ground
            link.takeoff()
            run_until(link, 8.0, airborne, "the drone to climb")
            with srv.lock:
                assert srv.firmware.airborne and srv.truth().position[2] > AIRBORNE_M - 0.2  # (the state is noisy)
            link.emergency()
            st = run_until(link, 2.0, killed, "the navdata to show the motors cut")
            assert st.flags & DroneState.EMERGENCY and not st.flags & DroneState.FLY
            with srv.lock:
                assert srv.firmware.phase is Phase.EMERGENCY and not srv.firmware.airborne
                assert srv.truth().position[2] == 0.0  # the plant on the ground below where it was
            assert any("emergency REF confirmed" in d for _, d in link.drain_events())
            end = time.monotonic() + 0.3  # it stays cut: hover PCMDs do not start the motors again
            while time.monotonic() < end:
                s = link.read_state(0.02)
                assert s is None or killed(s), s
                link.send(HOVER)
    rows = read_truth(truth_path).messages["/truth"]
    first_cut = next(i for i, r in enumerate(rows) if r["phase"] == "emergency")
    before, after = rows[:first_cut], rows[first_cut:]
    flying = [r for r in before if r["motors"]]
    assert flying and max(r["position"]["z"] for r in flying) > AIRBORNE_M - 0.2  # killed in the air
    assert all(r["phase"] in ("takeoff", "hovering", "flying") for r in flying)
    assert len(after) >= 20  # 100 Hz: the 0.3 s and more after the kill
    assert all(r["phase"] == "emergency" and r["motors"] is False for r in after)
    assert all(r["position"]["z"] == 0.0 for r in after)


def test_ardrone_reopened_in_the_air_sends_no_flat_trim_and_still_kills() -> None:
    with sitl_drone(seed=2) as srv:
        with ArdroneTransport(ardrone_uri(srv), connect_timeout=3.0) as first:
            first.takeoff()
            run_until(first, 8.0, airborne, "the drone to climb")
        # the drone hovers on (its AT watchdog lands it only after com_lost + com_watchdog, 4 s)
        with ArdroneTransport(ardrone_uri(srv), connect_timeout=3.0) as link:
            assert link.flat_trim is False
            assert ("link", "AT*FTRIM not sent: the drone does not report itself on the ground") in link.drain_events()
            with srv.lock:
                assert srv.firmware.airborne and srv.firmware.ftrims == 1  # the first link's only
            link.emergency()
            run_until(link, 2.0, killed, "the navdata to show the motors cut")
            with srv.lock:
                assert srv.firmware.phase is Phase.EMERGENCY and srv.truth().position[2] == 0.0


# ---- mavlink:// -------------------------------------------------------------------------------------


def test_mavlink_kill_in_the_air_terminates_the_flight() -> None:
    srv = MavlinkVehicleServer("udpin:127.0.0.1:0", seed=1).start()
    uri = f"mavlink://udpout:127.0.0.1:{srv.address[1]}"
    try:
        with MavlinkTransport(uri, connect_timeout=3) as link:
            assert not link.terminated and link.system_status == M.MAV_STATE_STANDBY
            link.arm()
            link.takeoff()
            run_until(link, 8.0, airborne, "the vehicle's own take-off", cmd=None)
            link.drain_events()
            link.emergency()
            assert link.terminated  # the link's own word at once
            assert link.drain_events() == [
                ("link", "emergency: DO_FLIGHTTERMINATION ACCEPTED, force disarm ACCEPTED")]
            # the vehicle's word: HEARTBEAT (1 Hz) system_status, disarmed, on the ground
            st = run_until(link, 3.0, lambda s: killed(s) and not link.armed
                           and link.system_status == M.MAV_STATE_FLIGHT_TERMINATION,
                           "the vehicle to report flight termination", cmd=None)
            assert link.landed_state == M.MAV_LANDED_STATE_ON_GROUND and st.emergency
            with srv.lock:
                md = srv.vehicle.model
                assert md.phase == VehiclePhase.EMERGENCY and not md.armed and not md.airborne
                assert md.plant.position[2] == 0.0
                assert any(e.startswith("flight termination (") for e in md.events) and "motors cut" in md.events
            link.arm()  # latched: the vehicle refuses to arm until it restarts
            assert "DENIED" in link.last_command_error
            assert link.terminated  # emergency() was before this arm(), but the vehicle still says so
        # a new link, which never killed anything, sees the termination in the vehicle's own telemetry
        with MavlinkTransport(uri, connect_timeout=3) as fresh:
            st = run_until(fresh, 3.0, lambda s: s.emergency, "the vehicle's termination", cmd=None)
            assert fresh.system_status == M.MAV_STATE_FLIGHT_TERMINATION and killed(st)
    finally:
        srv.stop()


# ---- can:// -----------------------------------------------------------------------------------------


@pytest.fixture()
def channel() -> str:
    return f"flightctl-kill-{uuid.uuid4().hex[:8]}"  # a private virtual channel per test


def test_can_kill_in_the_air_cuts_the_motors(channel: str) -> None:
    srv = CanVehicleServer(f"virtual/{channel}", seed=1).start()
    try:
        with CanTransport(f"can://virtual/{channel}") as link:
            link.takeoff()
            run_until(link, 8.0, airborne, "the vehicle's own take-off", cmd=None)
            link.emergency()
            st = run_until(link, 2.0, lambda s: killed(s) and link.last_status is not None
                           and link.last_status.phase == CanPhase.EMERGENCY,
                           "STATUS phase EMERGENCY", cmd=None)
            assert link.action_acked and st.flags >> 8 == int(CanPhase.EMERGENCY)
            with srv.lock:
                md = srv.vehicle.model
                assert md.phase == VehiclePhase.EMERGENCY and not md.armed and md.plant.position[2] == 0.0
        with CanTransport(f"can://virtual/{channel}") as fresh:  # the vehicle's own word: STATUS phase
            st = run_until(fresh, 2.0, lambda s: True, "a state", cmd=None)
            assert killed(st)
            fresh.takeoff()  # latched: no take-off
            run_until(fresh, 1.0, lambda s: fresh.action_acked, "the take-off request's echo", cmd=None)
            st = run_until(fresh, 1.0, lambda s: True, "a state", cmd=None)
            assert killed(st)
            with srv.lock:
                assert srv.vehicle.model.phase == VehiclePhase.EMERGENCY
    finally:
        srv.stop()


# ---- sitl:// (lockstep) ----------------------------------------------------------------------------


def test_sitl_kill_in_the_air_cuts_the_motors_and_puts_the_plant_down() -> None:
    srv = LockstepServer(port=0).start()
    try:
        with SitlTransport(srv.uri, timeout=2.0) as link:
            st = link.read_state(1.0)
            assert st is not None and st.landed
            link.takeoff()
            climb = Command(0, 0.0, 0.0, 0.8, 0.0)  # the controller flies the climb on this link
            for _ in range(400):
                link.send(climb)
                st = link.read_state(1.0)
                if st is not None and airborne(st):
                    break
            assert st is not None and airborne(st), st
            x, y = link.truth().position[:2]
            link.emergency()
            link.send(climb)  # the kill rides on the next step
            st = link.read_state(1.0)
            assert st is not None and killed(st) and st.flags & hil.STATUS_EMERGENCY
            truth = link.truth()
            assert truth.position[2] == 0.0 and truth.position[:2] == pytest.approx((x, y), abs=0.05)
            assert tuple(truth.velocity) == (0.0, 0.0, 0.0)
            link.takeoff()  # refused after the kill, whatever is commanded
            for _ in range(50):
                link.send(climb)
                st = link.read_state(1.0)
                assert st is not None and killed(st)
            assert link.truth().position[2] == 0.0
        with srv.lock:
            assert srv.session is not None and srv.session.emergency and not srv.session.flying
    finally:
        srv.stop()


def test_every_kill_is_latched_in_the_vehicle_state_on_the_ground_too() -> None:
    """A kill on the ground (motors off already) is still the vehicle's emergency: nothing to cut, the
    state says emergency, the take-off is refused (the MAVLink face, as PX4's termination latches)."""
    srv = MavlinkVehicleServer("udpin:127.0.0.1:0", seed=3).start()
    try:
        with MavlinkTransport(f"mavlink://udpout:127.0.0.1:{srv.address[1]}", connect_timeout=3) as link:
            link.emergency()
            run_until(link, 3.0, lambda s: link.system_status == M.MAV_STATE_FLIGHT_TERMINATION and killed(s),
                      "flight termination on the ground", cmd=None)
            with srv.lock:
                assert "motors cut" not in srv.vehicle.model.events  # nothing ran
            link.arm()
            link.takeoff()
            wait_until(lambda: link.read_state(0.05) is not None and srv.truth().position[2] == 0.0, 3.0,
                       "a state with the vehicle still down")
            with srv.lock:
                assert srv.vehicle.model.phase == VehiclePhase.EMERGENCY
    finally:
        srv.stop()
