"""flightctl's ardrone:// driver against the SITL's emulated AR.Drone, over real UDP on 127.0.0.1.

Every server binds ephemeral ports on 127.0.0.1 and is stopped in a fixture/finally; nothing is ever
sent to the real drone's address.
"""

import socket
import struct
import time
from collections.abc import Callable, Iterator

import pytest
from helpers import ardrone_uri, sitl_drone_process, wait_until

from flightctl.links.ardrone import ArdroneTransport
from flightctl.messages import Command, VehicleState
from protocols.ardrone.navdata import CtrlState, DroneState, Navdata, NavdataDemo, decode_navdata, encode_navdata
from sitl.firmware import FirmwareConfig, Phase
from sitl.server import ArdroneServer

HOVER = Command(0, 0.0, 0.0, 0.0, hover=True)


def start_server(**fw) -> ArdroneServer:
    return ArdroneServer("127.0.0.1", 0, 0, firmware=FirmwareConfig(**fw) if fw else None, seed=3).start()



@pytest.fixture
def server() -> Iterator[ArdroneServer]:
    srv = start_server()
    try:
        yield srv
    finally:
        srv.stop()


def opened_link(server: ArdroneServer) -> Iterator[ArdroneTransport]:
    """The driver, bootstrapped against ``server``; closed afterwards (the body of ``link``)."""
    lk = ArdroneTransport(ardrone_uri(server), connect_timeout=3.0)
    lk.open()
    try:
        yield lk
    finally:
        lk.close()


@pytest.fixture
def link(server: ArdroneServer) -> Iterator[ArdroneTransport]:
    yield from opened_link(server)


def fly_for(lk: ArdroneTransport, seconds: float, cmd: Command = HOVER, until=None) -> VehicleState | None:
    """Run a 30 ms read/send loop; return the last state (stop early when ``until(state)``)."""
    last = None
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        st = lk.read_state(0.03)
        if st is not None:
            last = st
            if until is not None and until(st):
                return st
        lk.send(cmd)
    return last


def take_off(lk: ArdroneTransport) -> VehicleState:
    lk.takeoff()
    st = fly_for(lk, 8.0, until=lambda s: s.position[2] >= 0.9 and not s.landed)
    assert st is not None and st.position[2] >= 0.9, st
    return st


def test_bootstrap_configures_and_trims(server: ArdroneServer, link: ArdroneTransport):
    assert link.session.ready
    # FTRIM is the last datagram of open(): the server thread takes it in its own time
    wait_until(lambda: server.firmware.ftrims > 0, 2.0, "the drone to take the FTRIM")
    with server.lock:
        fw = server.firmware
        assert (fw.euler_angle_max, fw.control_vz_max, fw.altitude_max) == (0.52, 1000.0, 3000.0)
        assert fw.control_yaw == pytest.approx(1.745)
        assert fw.ftrims == 1 and fw.phase is Phase.LANDED
    st = link.read_state(1.0)
    assert st is not None and st.landed and not st.flying and st.position[2] == 0.0
    assert bool(st.flags & DroneState.NAVDATA_DEMO) == link.navdata_demo  # full navdata by default
    assert not st.flags & DroneState.NAVDATA_BOOTSTRAP


def test_takeoff_forward_land(server: ArdroneServer, link: ArdroneTransport):
    st = take_off(link)
    assert st.flying and 0.9 <= st.position[2] <= 1.2
    x0 = st.position[0]
    st = fly_for(link, 1.5, Command(0, theta_in=0.1, phi_in=0.0, v_z_in=0.0))
    assert st is not None and st.position[0] - x0 > 0.3 and st.velocity[0] > 0.3  # +x in flightctl's frame
    assert abs(st.position[1]) < 0.1 and st.attitude[1] > 0.05
    assert server.truth().position[0] > 0.3
    link.land()
    st = fly_for(link, 6.0, until=lambda s: s.landed)
    assert st is not None and st.landed and not st.flying
    assert server.truth().position[2] == 0.0
    h = link.health()
    assert h.malformed == 0 and h.foreign == 0 and h.packets_rx > 50


def test_emergency_cuts_motors(server: ArdroneServer, link: ArdroneTransport):
    link.takeoff()
    fly_for(link, 5.0, until=lambda s: s.position[2] > 0.4)
    link.emergency()
    st = fly_for(link, 1.0, until=lambda s: s.emergency)
    assert st is not None and st.emergency and not st.flying and st.flags & DroneState.EMERGENCY
    assert server.truth().position[2] == 0.0
    with server.lock:
        assert server.firmware.phase is Phase.EMERGENCY
    link.emergency()  # already cut: must not toggle it back
    fly_for(link, 0.3)
    with server.lock:
        assert server.firmware.phase is Phase.EMERGENCY


class Observer:
    """A second navdata subscriber on 127.0.0.1 (the SITL streams to every requester)."""

    def __init__(self, srv: ArdroneServer) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.5)
        self.sock.sendto(b"\x01", srv.navdata_address)

    def latest(self, wait: float = 0.15) -> Navdata:
        end, nav = time.monotonic() + wait, None
        while nav is None or time.monotonic() < end:
            nav = decode_navdata(self.sock.recv(4096), require_checksum=True)
        return nav

    def close(self) -> None:
        self.sock.close()


def test_at_silence_sets_com_watchdog_then_hovers_then_lands():
    srv = start_server(com_lost_us=600_000, com_watchdog_s=0.6)
    obs = None
    try:
        with ArdroneTransport(ardrone_uri(srv)) as lk:
            take_off(lk)
            fly_for(lk, 0.5, Command(0, theta_in=0.05, phi_in=0.0, v_z_in=0.0))
            obs = Observer(srv)
            t0 = time.monotonic()  # from here: AT silence (the link is not used)
            nav = obs.latest(0.2)
            assert DroneState.COM_WATCHDOG in nav.state  # > 50 ms without AT
            assert nav.demo is not None and nav.demo.major == CtrlState.FLYING

            def in_state(*majors: CtrlState, minor: int | None = None) -> Callable[[], Navdata | None]:
                def seen() -> Navdata | None:
                    n = obs.latest(0.02)
                    ok = n.demo is not None and n.demo.major in majors and minor in (None, n.demo.minor)
                    return n if ok else None
                return seen

            nav = wait_until(in_state(CtrlState.HOVERING, minor=8), 3.0, "navdata to show HOVERING / LOST_COM")
            assert time.monotonic() - t0 > 0.55  # the com-lost timer's 0.6 s, not at once
            assert DroneState.COM_LOST in nav.state

            def pcmd_forgotten() -> bool:
                with srv.lock:  # the firmware's next plant step after LOST_COM holds zero attitude
                    return srv.firmware.inputs.theta_in == 0.0

            wait_until(pcmd_forgotten, 1.0, "the drone to drop the last PCMD after LOST_COM")
            wait_until(in_state(CtrlState.TRANS_LANDING, CtrlState.LANDED), 3.0, "navdata to show landing")
            assert time.monotonic() - t0 > 1.15  # 0.6 s more of com-lost hover first
    finally:
        if obs is not None:
            obs.close()
        srv.stop()


def test_link_loss_read_state_returns_none(server: ArdroneServer, link: ArdroneTransport):
    assert link.read_state(1.0) is not None
    server.navdata_enabled = False  # from the server's next packet on; one it was sending may still come
    link.read_state(0.1)  # takes that one, if any (on 127.0.0.1 it is there within microseconds)
    last = link.health().last_rx_us
    t_end = time.monotonic() + 1.3
    results = []
    while time.monotonic() < t_end:
        results.append(link.read_state(0.1))
        link.send(HOVER)
    assert results and all(r is None for r in results)
    h = link.health()
    assert h.last_rx_us == last and h.detail["navdata_timeouts"] >= 1 and h.detail["link_lost"] == 1
    server.navdata_enabled = True
    assert fly_for(link, 2.0, until=lambda s: True) is not None  # wake-up re-sent, stream resumes
    assert link.health().detail["link_lost"] == 0


def test_malformed_datagrams_both_sides(server: ArdroneServer, link: ArdroneTransport):
    take_off(link)
    junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for payload in (b"\xff" * 100, b"AT*PCMD=", b"AT*REF=1,2,3,4\r", b"hello\r\n", b"\x00" * 2000):
            junk.sendto(payload, server.at_address)
        junk.sendto(b"\x88\x77\x66\x55" + b"\x00" * 200, server.navdata_address)  # not a request
        bad_cks = bytearray(encode_navdata(0, 10**6, []))
        bad_cks[5] ^= 0x01  # state word changed after the checksum was computed
        for payload in (b"", b"\x88\x77\x66\x55garbage", b"\x00" * 40, bytes(bad_cks)):
            server.send_raw_navdata(payload)
        st = fly_for(link, 1.0)
    finally:
        junk.close()
    assert st is not None and st.flying and st.position[2] > 0.8
    assert link.health().malformed >= 4
    stats = server.stats
    assert stats["at_malformed"] >= 4 and stats["navdata_malformed"] == 1 and stats["loop_errors"] == 0
    with server.lock:
        assert server.firmware.phase in (Phase.HOVERING, Phase.FLYING)


def test_foreign_navdata_is_dropped_and_counted(server: ArdroneServer, link: ArdroneTransport):
    assert link.read_state(1.0) is not None
    evil = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    evil.bind(("127.0.0.1", 0))
    try:
        fake = encode_navdata(
            DroneState.EMERGENCY | DroneState.NAVDATA_DEMO, 10**8, [NavdataDemo(altitude=9999, battery_percent=1)]
        )
        for _ in range(5):
            evil.sendto(fake, link.local_navdata_address)
        states = [link.read_state(0.1) for _ in range(5)]
    finally:
        evil.close()
    assert link.health().foreign == 5
    assert all(s is None or (not s.emergency and s.position[2] < 1.0) for s in states)


def _ref_pcmd_loop(sock, at, seq, cmds, seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for c in cmds:
            sock.sendto(c % seq if b"%d" in c else c, at)
            seq += 1
        time.sleep(0.03)
    return seq


def test_third_party_client_raw_at_strings(server: ArdroneServer):
    """A node-ar-drone style client: single-byte request, seq from 0, bare REF values, raw floats."""
    at = server.at_address
    nav = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    nav.bind(("127.0.0.1", 0))
    nav.settimeout(0.5)
    try:
        nav.sendto(b"\x01", server.navdata_address)
        data, src = nav.recvfrom(4096)
        assert src == server.navdata_address  # replies come from the navdata port
        boot = decode_navdata(data, require_checksum=True)
        assert boot.bootstrap and boot.sequence >= 1 and len(data) == 24
        cmd.sendto(b'AT*CTRL=0,5,0\rAT*CONFIG=1,"general:navdata_demo","TRUE"\r', at)
        wait_until(lambda: DroneState.COMMAND in decode_navdata(nav.recv(4096)).state, 2.0,
                   "the CONFIG's ACK bit in navdata")  # as a real client waits before it clears it
        cmd.sendto(b"AT*CTRL=2,5,0\r", at)
        cmd.sendto(b"AT*REF=3,290718208\r", at)  # take off (constant bits set)
        seq = _ref_pcmd_loop(cmd, at, 4, [b"AT*REF=%d,512\r", b"AT*PCMD=%d,0,0,0,0,0\r"], 4.5)  # node: bare 512
        seq = _ref_pcmd_loop(cmd, at, seq, [b"AT*REF=%d,512\r", b"AT*PCMD=%d,1,0,-1085485875,0,0\r"], 1.0)
        nav.setblocking(False)
        while True:  # drop what queued up while we were sending
            try:
                nav.recv(4096)
            except BlockingIOError:
                break
        nav.settimeout(0.5)
        last = None
        for _ in range(3):
            last = decode_navdata(nav.recv(4096), require_checksum=True)
        assert last is not None and last.demo is not None
        assert DroneState.NAVDATA_DEMO in last.state and DroneState.FLY in last.state
        assert last.demo.major == CtrlState.FLYING and last.demo.vx > 200.0  # forward, mm/s
        assert last.demo.theta < -1000.0  # nose down, millidegrees
        assert last.demo.altitude > 800
        seqs = [decode_navdata(nav.recv(4096)).sequence for _ in range(5)]
        assert seqs == sorted(seqs)
        _ref_pcmd_loop(cmd, at, seq, [b"AT*REF=%d,0\r", b"AT*PCMD=%d,0,0,0,0,0\r"], 0.1)
        with server.lock:
            assert server.firmware.phase in (Phase.LANDING, Phase.LANDED)
    finally:
        nav.close()
        cmd.close()


def test_bootstrap_timeout_is_a_clear_link_error():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))  # a port nobody answers on
    port = s.getsockname()[1]
    try:
        lk = ArdroneTransport(f"ardrone://127.0.0.1?at={port}&navdata={port}", connect_timeout=0.5)
        t0 = time.monotonic()
        with pytest.raises(Exception, match="no AR.Drone navdata bootstrap"):
            lk.open()
        assert time.monotonic() - t0 < 2.0
    finally:
        s.close()


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_server_main_runs_and_exits_cleanly_on_sigterm():
    at, navp = _free_port(), _free_port()
    with sitl_drone_process("--at-port", str(at), "--navdata-port", str(navp)) as (_, line):
        assert "AR.Drone" in line, line
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.settimeout(2.0)
            s.sendto(struct.pack("<i", 1), ("127.0.0.1", navp))
            assert decode_navdata(s.recv(4096)).bootstrap
