"""``Transport.flat_trim`` and ``Transport.link_lost``: read-only, None / False on the links without them,
and on the links that have them what the link tracks (the AR.Drone's FTRIM at open, its session's navdata
timeout; a MAVLink vehicle's HEARTBEAT age; a lockstep step never answered).

The AR.Drone, MAVLink and lockstep cases talk to the SITL on 127.0.0.1 (free ports); every server is stopped,
bounded in time, when its test ends.
"""

from __future__ import annotations

import time

import pytest
from helpers import ardrone_uri, sitl_drone, wait_until

from flightctl import links
from flightctl.links.ardrone import ArdroneTransport
from flightctl.links.base import LinkError, Transport
from flightctl.links.can import CanTransport
from flightctl.links.inproc import InprocTransport
from flightctl.links.mavlink import MavlinkTransport
from flightctl.links.sitl import SitlTransport
from flightctl.messages import Command, VehicleState
from protocols.ardrone.navdata import CtrlState, DroneState, NavdataDemo, ctrl_state, encode_navdata
from protocols.mavlink import mavlink2
from sitl.config import linear_plant_params
from sitl.lockstep import LockstepServer
from sitl.mavlink_vehicle import MavlinkVehicleServer
from sitl.plant.linear import LinearPlant

M = mavlink2
HOVER = Command(0, 0.0, 0.0, 0.0, hover=True)


class Bare(Transport):
    """A link with nothing but the hooks: the base class's defaults."""

    scheme = "bare"

    def _open_link(self) -> None:
        pass

    def _close_link(self) -> None:
        pass

    def _read_state(self, timeout: float) -> VehicleState | None:
        return None

    def _send(self, cmd: Command) -> None:
        pass


def _inproc() -> InprocTransport:
    plant = LinearPlant(linear_plant_params(options={}), seed=0)
    plant.reset((0.0, 0.0, 0.0))
    return InprocTransport(plant=plant, flying=False)


def test_the_defaults_no_flat_trim_and_never_lost() -> None:
    link = Bare("bare://")
    assert link.flat_trim is None and link.link_lost is False
    with link:
        assert link.flat_trim is None and link.link_lost is False


@pytest.mark.parametrize("make", [
    lambda: _inproc(),
    lambda: CanTransport("can://virtual/flightctl-props"),
    lambda: MavlinkTransport("mavlink://udpout:127.0.0.1:9"),
    lambda: SitlTransport("sitl://127.0.0.1:9"),
], ids=["inproc", "can", "mavlink", "sitl"])
def test_links_without_a_flat_trim_say_none_and_not_lost_before_open(make) -> None:
    link = make()
    assert link.flat_trim is None and link.link_lost is False


@pytest.mark.parametrize("scheme", sorted(links.REGISTRY.names()))
def test_both_are_read_only_properties_on_every_link(scheme: str) -> None:
    cls = links.REGISTRY[scheme]
    for name in ("flat_trim", "link_lost"):
        prop = getattr(cls, name)
        assert isinstance(prop, property) and prop.fset is None, (scheme, name)


def test_setting_them_is_refused() -> None:
    link = ArdroneTransport("ardrone://127.0.0.1?at=9&navdata=9")
    with pytest.raises(AttributeError):
        link.flat_trim = True  # type: ignore[misc]
    with pytest.raises(AttributeError):
        link.link_lost = True  # type: ignore[misc]


# ---- ardrone: flat trim ----------------------------------------------------------------------------


class Recorder:
    """Stands in for the AT socket: keeps what is sent."""

    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def send(self, data: bytes) -> int:
        self.sent.append(bytes(data))
        return len(data)


def _navdata(state: DroneState, major: CtrlState, seq: int = 1) -> bytes:
    demo = NavdataDemo(ctrl_state=ctrl_state(major, 0), battery_percent=80)
    return encode_navdata(state | DroneState.NAVDATA_DEMO, seq, [demo])


@pytest.mark.parametrize(("state", "major", "sent"), [
    (DroneState(0), CtrlState.LANDED, True),
    (DroneState.EMERGENCY, CtrlState.DEFAULT, True),  # motors cut, on the ground
    (DroneState.FLY, CtrlState.HOVERING, False),
    (DroneState(0), CtrlState.TRANS_TAKEOFF, False),  # FLY not yet set, but going up
])
def test_ardrone_flat_trim_only_while_the_navdata_shows_the_drone_on_the_ground(state: DroneState, major: CtrlState,
                                                                               sent: bool) -> None:
    link = ArdroneTransport("ardrone://127.0.0.1?at=9&navdata=9")
    assert link.flat_trim is False
    link.session.receive_navdata(_navdata(state, major), 1_000)
    at = Recorder()
    link._at = at  # type: ignore[assignment]
    link._flat_trim_on_ground()  # what open() does after the configuration
    assert link.flat_trim is sent
    assert (b"AT*FTRIM=" in b"".join(at.sent)) is sent
    events = link.drain_events()
    assert events == ([] if sent else [("link", "AT*FTRIM not sent: the drone does not report itself on the ground")])


def test_ardrone_flat_trim_without_any_navdata_is_not_sent() -> None:
    link = ArdroneTransport("ardrone://127.0.0.1?at=9&navdata=9")
    link._flat_trim_on_ground()
    assert link.flat_trim is False


def test_ardrone_flat_trim_at_open_against_the_sitl_and_off_by_the_vehicle_key() -> None:
    with sitl_drone(seed=1) as srv:
        with ArdroneTransport(ardrone_uri(srv), connect_timeout=3.0) as link:
            assert link.flat_trim is True
            wait_until(lambda: srv.firmware.ftrims == 1, 2.0, "the drone to take the FTRIM")
        with ArdroneTransport(ardrone_uri(srv), connect_timeout=3.0, vehicle={"ftrim": False}) as off:
            assert off.flat_trim is False and off.drain_events() == []
            off.read_state(0.2)
        with srv.lock:
            assert srv.firmware.ftrims == 1


# ---- ardrone: link lost ----------------------------------------------------------------------------


def test_ardrone_link_lost_follows_the_sessions_navdata_timeout() -> None:
    with sitl_drone(seed=2) as srv:
        link = ArdroneTransport(ardrone_uri(srv), connect_timeout=3.0)
        assert link.link_lost is False
        with link:
            assert link.read_state(1.0) is not None and link.link_lost is False
            srv.navdata_enabled = False
            t0 = time.monotonic()
            seen_at = None
            while time.monotonic() - t0 < 2.0:
                link.read_state(0.05)
                link.send(HOVER)
                if link.link_lost:
                    seen_at = time.monotonic() - t0
                    break
            assert seen_at is not None and 0.9 <= seen_at <= 1.5, seen_at  # the session's 1 s, not sooner
            assert link.health().detail["link_lost"] == 1
            srv.navdata_enabled = True
            wait_until(lambda: link.read_state(0.05) is not None and not link.link_lost, 3.0, "the stream to resume")
            srv.navdata_enabled = False
            t_end = time.monotonic() + 1.3
            while time.monotonic() < t_end:
                link.read_state(0.05)
            assert link.link_lost
        assert link.link_lost is False  # closed: no verdict


# ---- mavlink: link lost ----------------------------------------------------------------------------


def test_mavlink_link_lost_when_no_heartbeat_for_its_timeout() -> None:
    srv = MavlinkVehicleServer("udpin:127.0.0.1:0", seed=1).start()
    try:
        link = MavlinkTransport(f"mavlink://udpout:127.0.0.1:{srv.address[1]}?heartbeat_timeout=0.6",
                                connect_timeout=3)
        assert link.heartbeat_timeout == 0.6 and link.link_lost is False
        with link:
            assert link.read_state(1.0) is not None and link.link_lost is False
            with srv.lock:
                srv.vehicle.intervals[M.MAVLINK_MSG_ID_HEARTBEAT] = 100_000  # 10 Hz: clearly heard
            wait_until(lambda: link.read_state(0.05) is not None and not link.link_lost, 1.0, "heartbeats")
            with srv.lock:
                srv.vehicle.intervals[M.MAVLINK_MSG_ID_HEARTBEAT] = -1  # heartbeats stop, the rest flows on
            t0 = time.monotonic()
            states = 0
            while not link.link_lost and time.monotonic() - t0 < 2.0:
                states += link.read_state(0.05) is not None
            assert link.link_lost and 0.5 <= time.monotonic() - t0 <= 1.0
            assert states > 10  # positions kept coming: the verdict is the heartbeat's
            with srv.lock:
                srv.vehicle.intervals[M.MAVLINK_MSG_ID_HEARTBEAT] = 1_000_000
            wait_until(lambda: link.read_state(0.05) is not None and not link.link_lost, 2.0, "a heartbeat again")
        assert link.link_lost is False
    finally:
        srv.stop()


@pytest.mark.parametrize("value", ["0", "-1", "nan", "x"])
def test_mavlink_heartbeat_timeout_must_be_positive(value: str) -> None:
    with pytest.raises(LinkError):
        MavlinkTransport(f"mavlink://udpout:127.0.0.1:9?heartbeat_timeout={value}")


# ---- sitl (lockstep): link lost --------------------------------------------------------------------


def test_sitl_link_lost_after_a_step_goes_unanswered() -> None:
    srv = LockstepServer(port=0).start()
    try:
        with SitlTransport(srv.uri, timeout=0.3, retry=0.1) as link:
            link.send(HOVER)
            assert link.read_state(1.0) is not None and link.link_lost is False
            srv.stop(timeout=3)
            link.send(HOVER)
            with pytest.raises(LinkError, match="no answer"):
                link.read_state(1.0)
            assert link.link_lost is True
            assert link.read_state(0.1) is None and link.link_lost is True
        assert link.link_lost is False
    finally:
        srv.stop(timeout=3)
