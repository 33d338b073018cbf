"""ClientSession and DroneSession: bootstrap over in-memory bytes, CONFIG handshake, watchdogs."""

from __future__ import annotations

from pathlib import Path

import pytest

from protocols.ardrone.at import (
    AtCommand,
    Comwdg,
    Config,
    ConfigIds,
    Ctrl,
    CtrlMode,
    Led,
    Pcmd,
    PcmdFlag,
    PcmdMag,
    Ref,
    parse_datagram,
)
from protocols.ardrone.client import ClientSession, ClientState
from protocols.ardrone.drone import DroneSession
from protocols.ardrone.events import (
    BootstrapComplete,
    Calibrate,
    ComLost,
    ComLostLanding,
    CommandReceived,
    ComRestored,
    ConfigAck,
    ConfigRequested,
    ConfigSet,
    ConfigTimeout,
    CtrlAck,
    Emergency,
    FlatTrim,
    Land,
    Malformed,
    Move,
    NavdataReceived,
    NavdataRequested,
    NavdataTimeout,
    SequenceRejected,
    Takeoff,
    WatchdogReset,
    WatchdogSet,
)
from protocols.ardrone.link import NAVDATA_REQUEST, NavdataMode
from protocols.ardrone.navdata import (
    HEALTHY_STATE,
    CtrlState,
    DroneState,
    NavdataDemo,
    OptionTag,
    RawMeasures,
    RawOption,
    Time,
    Wifi,
    ctrl_state,
    decode_navdata,
    encode_navdata,
)

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures" / "ardrone"
LANDED = NavdataDemo(ctrl_state=ctrl_state(CtrlState.LANDED), battery_percent=90)


def drain(session: ClientSession | DroneSession) -> list[object]:
    out: list[object] = []
    while (ev := session.next_event()) is not None:
        out.append(ev)
    return out


def kinds(events: list[object]) -> list[type]:
    return [type(e) for e in events]


class Pair:
    """A client and an emulated drone exchanging bytes in memory (h11's ConnectionPair)."""

    def __init__(self, client: ClientSession | None = None, drone: DroneSession | None = None):
        self.client = client or ClientSession()
        self.drone = drone or DroneSession()
        self.t = 0
        self.deliver_at = True
        self.sent: list[bytes] = []
        self.client_events: list[object] = []
        self.drone_events: list[object] = []

    def at(self, datagrams: list[bytes]) -> None:
        for d in datagrams:
            self.sent.append(d)
            if self.deliver_at:
                self.drone.receive_at(d, self.t)
        self.drone_events += drain(self.drone)

    def wakeup(self) -> None:
        self.drone.receive_wakeup(self.client.wakeup(self.t), self.t)
        self.drone_events += drain(self.drone)

    def step(self, dt: int = 30_000, state: DroneState = HEALTHY_STATE) -> None:
        self.t += dt
        self.at(self.client.tick(self.t))
        self.client.receive_navdata(self.drone.navdata(LANDED, self.t, state=state), self.t)
        self.client_events += drain(self.client)
        self.drone_events += drain(self.drone)

    def bootstrap(self) -> None:
        self.wakeup()
        for _ in range(10):
            self.step()
            if self.client.ready and not self.drone.ack:
                return
        raise AssertionError("bootstrap did not complete")

    def sent_commands(self) -> list[AtCommand]:
        return [c for d in self.sent for c in parse_datagram(d)]


# ---- bootstrap


def test_full_bootstrap_in_memory() -> None:
    p = Pair()
    assert p.client.state is ClientState.IDLE and p.drone.mode is NavdataMode.BOOTSTRAP
    p.wakeup()
    assert kinds(p.drone_events) == [NavdataRequested]
    assert p.drone.streaming

    p.step()  # drone streams bootstrap navdata; client queues navdata_demo
    first = p.client_events[0]
    assert isinstance(first, NavdataReceived) and first.navdata.bootstrap
    assert p.client.state is ClientState.BOOTSTRAPPING

    p.step()  # CONFIG goes out, drone switches to demo and sets bit 6
    assert p.sent[0] == b'AT*CONFIG=1,"general:navdata_demo","TRUE"\r'
    assert p.drone.mode is NavdataMode.DEMO and p.drone.ack
    assert ConfigAck("general:navdata_demo", "TRUE") in p.client_events
    assert p.client.ready
    done = [e for e in p.client_events if isinstance(e, BootstrapComplete)]
    assert done == [BootstrapComplete(True, p.t)]

    p.step()  # CTRL 5 clears the ACK bit
    assert p.sent[1].startswith(b"AT*CTRL=2,5,0\r")
    assert not p.drone.ack
    nav = p.client.last_navdata
    assert nav is not None and nav.demo == LANDED
    assert DroneState.NAVDATA_DEMO in nav.state and not nav.bootstrap
    assert p.client.mode is NavdataMode.DEMO
    assert ConfigSet("general:navdata_demo", "TRUE") in p.drone_events
    assert CtrlAck() in p.drone_events


def test_bootstrap_full_mode() -> None:
    p = Pair(ClientSession(demo=False))
    p.bootstrap()
    assert p.drone.mode is NavdataMode.FULL and p.drone.navdata_period_us == 5_000
    assert b'"general:navdata_demo","FALSE"' in p.sent[0]
    nav = p.client.last_navdata
    assert nav is not None and nav.time is not None and nav.demo is not None
    assert DroneState.NAVDATA_DEMO not in nav.state


def test_bootstrap_against_a_drone_already_in_demo_mode() -> None:
    drone = DroneSession()
    drone.receive_at(b'AT*CONFIG=1,"general:navdata_demo","TRUE"\rAT*CTRL=2,5,0\r', 0)
    p = Pair(drone=drone)
    p.bootstrap()  # the client sends navdata_demo anyway, and it is acked
    assert p.client.ready
    assert any(isinstance(c, Config) for c in p.sent_commands())


def test_stale_ack_bit_is_cleared_before_the_first_config() -> None:
    drone = DroneSession()
    drone.receive_at(b'AT*CONFIG=1,"general:navdata_demo","TRUE"\r', 0)  # no CTRL 5
    assert drone.ack  # bit 6 persists, as on the forum thread's drone
    p = Pair(drone=drone)
    p.bootstrap()
    cmds = [c for c in p.sent_commands() if isinstance(c, (Ctrl, Config))]
    assert isinstance(cmds[0], Ctrl) and cmds[0].mode == CtrlMode.ACK
    assert isinstance(cmds[1], Config)
    assert p.client.ready


def test_config_ids_precede_each_config_in_the_same_datagram() -> None:
    ids = ("1234abcd", "00000000", "00000000")
    p = Pair(ClientSession(config_ids=ids))
    p.bootstrap()
    assert p.sent[0] == (
        b'AT*CONFIG_IDS=1,"1234abcd","00000000","00000000"\r'
        b'AT*CONFIG=2,"general:navdata_demo","TRUE"\r'
    )
    assert any(
        isinstance(e, CommandReceived) and isinstance(e.command, ConfigIds) for e in p.drone_events
    )


def test_client_bootstraps_again_after_a_drone_reboot() -> None:
    p = Pair()
    p.bootstrap()
    p.client_events.clear()
    p.drone = DroneSession()  # rebooted: bootstrap mode, navdata seq from 1 again
    p.wakeup()
    p.step()
    assert p.client.state is ClientState.BOOTSTRAPPING
    for _ in range(4):
        p.step()
    assert p.client.ready and p.drone.mode is NavdataMode.DEMO
    assert kinds(p.client_events).count(BootstrapComplete) == 1


def test_pyardrone_style_client_stays_in_bootstrap() -> None:
    drone = DroneSession()
    drone.receive_wakeup(NAVDATA_REQUEST, 0)
    drone.receive_at(b"AT*COMWDG=1\r", 0)
    packet = drone.navdata(LANDED, 10_000)
    assert len(packet) == 24  # header + checksum only
    assert decode_navdata(packet).bootstrap


# ---- CONFIG handshake


def test_configs_are_serialised_on_the_ack_handshake() -> None:
    p = Pair()
    p.bootstrap()
    p.client_events.clear()
    n = len(p.sent)
    out = p.client.set_config("control:altitude_max", "3000", p.t)
    out += p.client.set_config("control:outdoor", "FALSE", p.t)
    p.at(out)
    assert [c for d in out for c in parse_datagram(d) if isinstance(c, Config)] == [
        Config(p.client.last_seq, "control:altitude_max", "3000")
    ]
    for _ in range(6):
        p.step()
    acks = [e for e in p.client_events if isinstance(e, ConfigAck)]
    assert acks == [
        ConfigAck("control:altitude_max", "3000"),
        ConfigAck("control:outdoor", "FALSE"),
    ]
    assert p.drone.config["control:outdoor"] == "FALSE"
    assert p.client.configs_pending == 0 and not p.drone.ack
    configs = [c for d in p.sent[n:] for c in parse_datagram(d) if isinstance(c, (Config, Ctrl))]
    assert [type(c) for c in configs] == [Config, Ctrl, Config, Ctrl]


def test_send_routes_config_through_the_handshake() -> None:
    p = Pair()
    p.bootstrap()
    p.at(p.client.send(Config(0, "video:video_channel", "1"), p.t))
    for _ in range(3):
        p.step()
    assert ConfigAck("video:video_channel", "1") in p.client_events


def test_bootstrap_config_is_retried_forever() -> None:
    p = Pair()
    p.deliver_at = False  # AT datagrams are lost
    p.wakeup()
    for _ in range(200):  # 6 s
        p.step()
    configs = [c for c in p.sent_commands() if isinstance(c, Config)]
    assert len(configs) >= 10
    assert not any(isinstance(e, ConfigTimeout) for e in p.client_events)
    assert p.client.state is ClientState.BOOTSTRAPPING
    p.deliver_at = True
    for _ in range(40):
        p.step()
    assert p.client.ready


def test_other_configs_time_out_after_retries() -> None:
    p = Pair(ClientSession(config_retries=3, ack_timeout_us=100_000))
    p.bootstrap()
    p.deliver_at = False
    p.at(p.client.set_config("control:flight_anim", "3,2", p.t))
    for _ in range(20):
        p.step()
    sent = [
        c for c in p.sent_commands() if isinstance(c, Config) and c.key == "control:flight_anim"
    ]
    assert len(sent) == 3
    assert ConfigTimeout("control:flight_anim", "3,2") in p.client_events
    assert p.client.configs_pending == 0


# ---- AT sending


def test_sequence_numbers_strictly_increase() -> None:
    p = Pair()
    p.bootstrap()
    for i in range(20):
        p.at(p.client.send(Pcmd(0, PcmdFlag.PROGRESSIVE, 0.1 * (i % 10), 0, 0, 0), p.t))
        p.step(10_000)
    seqs = [c.seq for c in p.sent_commands()]
    assert seqs == list(range(1, len(seqs) + 1))
    assert p.drone.commands_rejected == 0


def test_send_renumbers_and_validates() -> None:
    c = ClientSession()
    (d,) = c.send(Ref(999, takeoff=True), 0)
    assert d == b"AT*REF=1,290718208\r"
    (d,) = c.send_all([Pcmd(5), Comwdg(5)], 1)
    assert d == b"AT*PCMD=2,0,0,0,0,0\rAT*COMWDG=3\r"
    with pytest.raises(ValueError):
        c.send(Pcmd(0, PcmdFlag.PROGRESSIVE, 1.5), 2)
    with pytest.raises(ValueError):
        c.set_config("bad", 'quote"', 2)


def test_comwdg_answers_the_watchdog_bit() -> None:
    p = Pair()
    p.bootstrap()
    assert any(isinstance(e, WatchdogSet) for e in p.client_events)  # set at boot
    assert any(isinstance(e, WatchdogReset) for e in p.drone_events)
    assert not p.drone.com_watchdog
    nav = p.client.last_navdata
    assert nav is not None and DroneState.COM_WATCHDOG not in nav.state


def test_keepalive_is_sent_when_idle() -> None:
    c = ClientSession(keepalive_us=40_000)
    assert c.tick(1_000_000) == []  # nothing ever sent: no keep-alive
    c.send(Ref(0), 0)
    assert c.tick(39_999) == []
    assert c.tick(40_000) == [b"AT*COMWDG=2\r"]
    assert c.tick(60_000) == []


def test_keepalive_keeps_the_drone_watchdog_clear() -> None:
    p = Pair()
    p.bootstrap()
    p.drone_events.clear()
    for _ in range(100):  # 1 s of 10 ms ticks with no user command
        p.step(10_000)
    assert not p.drone.com_watchdog and not p.drone.com_lost
    assert not any(isinstance(e, ComLost) for e in p.drone_events)


# ---- client navdata handling


def packet(seq: int, state: DroneState = HEALTHY_STATE) -> bytes:
    return encode_navdata(state | DroneState.NAVDATA_DEMO, seq, [LANDED])


def test_out_of_order_navdata_is_dropped() -> None:
    c = ClientSession()
    c.receive_navdata(packet(5), 0)
    c.receive_navdata(packet(4), 1_000)
    c.receive_navdata(packet(5), 2_000)
    c.receive_navdata(packet(6), 3_000)
    seqs = [e.navdata.sequence for e in drain(c) if isinstance(e, NavdataReceived)]
    assert seqs == [5, 6] and c.navdata_dropped == 2
    c.receive_navdata(packet(2, HEALTHY_STATE | DroneState.COM_WATCHDOG), 4_000)  # SDK resync
    c.receive_navdata(packet(1), 2_000_000)  # after a receive timeout
    assert c.navdata_received == 4


def test_malformed_navdata_becomes_an_event() -> None:
    c = ClientSession()
    c.receive_navdata(b"\x01\x02\x03", 0)
    c.receive_navdata(packet(1)[:-8], 0)  # checksum required by default
    events = drain(c)
    assert kinds(events) == [Malformed, Malformed]
    assert c.malformed == 2 and c.state is ClientState.IDLE
    lenient = ClientSession(require_checksum=False)
    lenient.receive_navdata(packet(1)[:-8], 0)
    assert kinds(drain(lenient))[0] is NavdataReceived


def test_navdata_timeout_and_wakeup_due() -> None:
    c = ClientSession(navdata_timeout_us=1_000_000, wakeup_interval_us=500_000)
    assert c.wakeup_due(0)
    assert c.wakeup(0) == b"\x01\x00\x00\x00"
    assert not c.wakeup_due(499_999) and c.wakeup_due(500_000)
    c.receive_navdata(packet(1), 100_000)
    assert not c.wakeup_due(500_000)
    c.tick(1_099_999)
    assert NavdataTimeout not in kinds(drain(c))
    c.tick(1_100_000)
    assert drain(c)[-1] == NavdataTimeout(1_000_000)
    c.tick(1_200_000)
    assert drain(c) == []  # reported once per silence
    assert c.wakeup_due(1_200_000)


@pytest.mark.parametrize(
    "name",
    [
        "node-ar-drone-navdata-f1b48cd4.bin",
        "node-ar-drone-navdata-86005e83.bin",
        "arbdrone-bootstrap.bin",
    ],
)
def test_client_accepts_real_captures(name: str) -> None:
    c = ClientSession()
    c.receive_navdata((FIXTURES / name).read_bytes(), 0)
    assert isinstance(drain(c)[0], NavdataReceived)
    assert c.state is ClientState.BOOTSTRAPPING
    assert c.configs_pending == 1


# ---- drone: watchdogs (docs/ardrone-wire.md, Timing and watchdogs)


def nav_state(d: DroneSession, t: int) -> DroneState:
    return decode_navdata(d.navdata(LANDED, t)).state


def test_drone_watchdog_bit_timing() -> None:
    d = DroneSession()
    assert DroneState.COM_WATCHDOG in nav_state(d, 0)  # set at boot
    d.receive_at(b"AT*COMWDG=1\r", 0)
    assert DroneState.COM_WATCHDOG not in nav_state(d, 50_000)  # not *more* than 50 ms yet
    assert DroneState.COM_WATCHDOG in nav_state(d, 50_001)
    d.receive_at(b"AT*REF=2,0\r", 60_000)
    assert DroneState.COM_WATCHDOG in nav_state(d, 60_000)  # only COMWDG clears it
    d.receive_at(b"AT*COMWDG=3\r", 70_000)
    assert DroneState.COM_WATCHDOG not in nav_state(d, 70_000)
    d.receive_at(b"AT*REF=4,0\r", 110_000)  # traffic every 40 ms keeps it clear
    assert DroneState.COM_WATCHDOG not in nav_state(d, 150_000)


def test_drone_com_lost_hover_then_land() -> None:
    d = DroneSession()
    d.receive_at(b"AT*REF=1,290718208\r", 0)
    drain(d)
    d.tick(1_999_999)
    assert drain(d) == [] and not d.com_lost
    d.tick(2_000_000)
    assert drain(d) == [ComLost(2_000_000)]
    assert DroneState.COM_LOST in nav_state(d, 2_100_000)
    d.tick(3_999_999)
    assert drain(d) == []
    d.tick(4_000_000)  # general:com_watchdog = 2 s more
    assert drain(d) == [ComLostLanding(4_000_000)]
    d.tick(9_000_000)
    assert drain(d) == []
    d.receive_at(b"AT*PCMD=2,0,0,0,0,0\r", 10_000_000)
    events = drain(d)
    assert events[0] == ComRestored(10_000_000)
    assert isinstance(events[1], Move)
    assert DroneState.COM_LOST not in nav_state(d, 10_000_000)


def test_drone_general_com_watchdog_sets_landing_delay() -> None:
    d = DroneSession()
    d.receive_at(b'AT*CONFIG=1,"general:com_watchdog","5"\r', 0)
    assert d.com_watchdog_us == 5_000_000
    drain(d)
    d.tick(6_999_999)
    assert kinds(drain(d)) == [ComLost]
    d.tick(7_000_000)
    assert kinds(drain(d)) == [ComLostLanding]


def test_drone_no_link_loss_before_any_command() -> None:
    d = DroneSession()
    d.receive_wakeup(b"\x01", 0)
    d.tick(60_000_000)
    assert kinds(drain(d)) == [NavdataRequested]
    assert not d.com_lost


def test_late_datagram_reports_loss_and_restore() -> None:
    d = DroneSession()
    d.receive_at(b"AT*COMWDG=1", 0)
    d.receive_at(b"AT*COMWDG=2", 3_000_000)  # nobody called tick in between
    assert kinds(drain(d)) == [WatchdogReset, ComLost, ComRestored, WatchdogReset]


# ---- drone: commands


def test_ref_is_latched_takeoff_and_land_fire_on_changes() -> None:
    d = DroneSession()
    for seq in range(1, 6):  # node resends REF every 30 ms
        d.receive_at(f"AT*REF={seq},512\r".encode(), seq * 30_000)
    assert kinds(drain(d)) == [Takeoff]
    assert d.takeoff_requested
    d.receive_at(b"AT*REF=6,290717696\rAT*REF=7,290717696\r", 200_000)
    assert kinds(drain(d)) == [Land]
    assert not d.takeoff_requested
    assert d.last_ref == Ref(7)


def test_emergency_fires_on_each_rising_edge_of_bit_8() -> None:
    d = DroneSession()
    d.receive_at(b"AT*REF=1,256\rAT*REF=2,256\rAT*REF=3,256\r", 0)
    assert kinds(drain(d)) == [Emergency]
    d.receive_at(b"AT*REF=4,290717696\rAT*REF=5,290717952\r", 100_000)
    assert kinds(drain(d)) == [Emergency]


def test_pcmd_becomes_move() -> None:
    d = DroneSession()
    d.receive_at(b"AT*PCMD=1,0,1056964608,0,0,0\r", 0)  # flag 0: hover, values ignored
    (hover,) = drain(d)
    assert isinstance(hover, Move) and hover.hover
    assert (hover.roll, hover.pitch, hover.gaz, hover.yaw) == (0.0, 0.0, 0.0, 0.0)
    d.receive_at(b"AT*PCMD=2,3,1073741824,-1085485875,1056964608,0\r", 0)
    (move,) = drain(d)
    assert isinstance(move, Move) and not move.hover and move.combined_yaw
    assert move.roll == 1.0  # 2.0 clamped
    assert move.pitch == pytest.approx(-0.8) and move.gaz == 0.5
    assert move.psi is None and move.command.roll == 2.0
    d.receive_at(PcmdMag(3, PcmdFlag.PROGRESSIVE | PcmdFlag.ABSOLUTE_CONTROL, psi=0.5).encode(), 0)
    (mag,) = drain(d)
    assert isinstance(mag, Move) and mag.absolute_control and mag.psi == 0.5
    assert d.last_move == mag


def test_other_commands_become_events() -> None:
    d = DroneSession()
    d.receive_at(
        b"AT*FTRIM=1,\rAT*CALIB=2,0\rAT*CTRL=3,4,0\rAT*LED=4,3,1073741824,2\r"
        b"AT*ANIM=5,6,5000\rAT*PMODE=6,2\rAT*MISC=7,2,20,2000,3000\r",
        0,
    )
    events = drain(d)
    assert events[:3] == [FlatTrim(), Calibrate(0), ConfigRequested(4)]
    others = [e.command for e in events[3:] if isinstance(e, CommandReceived)]
    assert [type(c).__name__ for c in others] == ["Led", "Anim", "Unknown", "Unknown"]
    assert others[0] == Led(4, 3, 2.0, 2)


def test_drone_ack_bit_follows_config_and_ctrl5_only() -> None:
    d = DroneSession()
    d.receive_at(b'AT*CONFIG=1,"control:altitude_max","3000"\r', 0)
    assert DroneState.COMMAND in nav_state(d, 0)
    d.receive_at(b"AT*CTRL=2,0\r", 0)  # dev guide's AT*CTRL=0 is not an ACK
    assert DroneState.COMMAND in nav_state(d, 0)
    d.receive_at(b"AT*CTRL=3,5,0\r", 0)
    assert DroneState.COMMAND not in nav_state(d, 0)
    assert kinds(drain(d)) == [ConfigSet, CommandReceived, CtrlAck]


def test_drone_sequence_rules() -> None:
    d = DroneSession()
    d.receive_at(b"AT*CTRL=0,5,0\r", 0)  # node-ar-drone's first packet, seq 0
    assert kinds(drain(d)) == [CtrlAck]
    d.receive_at(b"AT*REF=5,512\rAT*REF=4,0\r", 0)
    events = drain(d)
    assert kinds(events) == [Takeoff, SequenceRejected]
    assert events[1] == SequenceRejected(Ref(4, base_bits=0), 5)
    d.receive_at(b"AT*REF=1,0\r", 0)  # seq 1 resets
    assert kinds(drain(d)) == [Land]
    assert d.commands_accepted == 3 and d.commands_rejected == 1


def test_drone_salvages_good_commands_of_a_bad_datagram() -> None:
    d = DroneSession()
    d.receive_at(b"AT*REF=1,512\rgarbage\r\xff\xfe\rAT*FTRIM=2,", 0)
    assert kinds(drain(d)) == [Takeoff, Malformed, Malformed, FlatTrim]
    assert d.malformed == 2


def test_drone_rejects_oversized_datagram_whole() -> None:
    d = DroneSession()
    d.receive_at(b"AT*REF=1,512\r" + b"AT*COMWDG=2\r" * 90, 0)
    assert kinds(drain(d)) == [Malformed]
    assert not d.takeoff_requested
    d.receive_at(b"", 0)
    d.receive_at(b"\r\n", 0)
    assert kinds(drain(d)) == [Malformed, Malformed]
    d.tick(10_000_000)
    assert drain(d) == []  # malformed traffic does not start the link-loss clock


@pytest.mark.parametrize("payload", [b"\x01\x00\x00\x00", b"\x01", b"", b"anything"])
def test_drone_accepts_any_navdata_request(payload: bytes) -> None:
    d = DroneSession()
    d.receive_wakeup(payload, 0)
    assert drain(d) == [NavdataRequested(payload)]
    assert d.streaming


# ---- drone: navdata output


def test_drone_owns_its_state_bits() -> None:
    d = DroneSession()
    d.receive_at(b'AT*CONFIG=1,"general:navdata_demo","TRUE"\rAT*CTRL=2,5,0\rAT*COMWDG=3\r', 0)
    forged = HEALTHY_STATE | DroneState.FLY | DroneState.COMMAND | DroneState.NAVDATA_BOOTSTRAP
    nav = decode_navdata(d.navdata(LANDED, 0, state=forged), require_checksum=True)
    assert DroneState.FLY in nav.state and DroneState.NAVDATA_DEMO in nav.state
    assert DroneState.COMMAND not in nav.state and not nav.bootstrap
    assert DroneState.COM_WATCHDOG not in nav.state


def test_drone_navdata_sequence_starts_at_one_and_increases() -> None:
    d = DroneSession()
    seqs = [decode_navdata(d.navdata(LANDED, t)).sequence for t in range(0, 100_000, 10_000)]
    assert seqs == list(range(1, 11)) and d.navdata_sequence == 10


def test_drone_demo_mode_honours_navdata_options() -> None:
    d = DroneSession()
    mask = (1 << OptionTag.DEMO) | (1 << OptionTag.TIME) | (1 << OptionTag.RAW_MEASURES)
    d.receive_at(
        b'AT*CONFIG=1,"general:navdata_demo","TRUE"\r'
        + f'AT*CONFIG=2,"general:navdata_options","{mask}"\r'.encode(),
        0,
    )
    extra = [RawMeasures(vbat_raw=11686), Wifi()]
    nav = decode_navdata(d.navdata(LANDED, 1_500_000, options=extra))
    assert [o.tag for o in nav.options] == [0, 1, 2]
    assert nav.time == Time.from_us(1_500_000)
    assert d.navdata_period_us == 66_667


def test_drone_refuses_tag_27_and_duplicates() -> None:
    d = DroneSession()
    with pytest.raises(ValueError):
        d.navdata(LANDED, 0, options=[RawOption(27, bytes(8))])
    with pytest.raises(ValueError):
        d.navdata(LANDED, 0, options=[Time()])
