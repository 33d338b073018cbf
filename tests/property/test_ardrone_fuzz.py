"""Property tests for the AR.Drone codecs and sessions (hypothesis).

* round trips: every AT command, packed datagrams and liberal re-spellings; navdata packets
  with every option type;
* fuzz: random and mutated bytes fed to ``parse_datagram`` / ``decode_navdata`` only ever raise
  ``AtParseError`` / ``NavdataError``, and the sessions never raise on peer bytes;
* a lossy bootstrap always completes once the link comes back.
"""

from __future__ import annotations

import re
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocols.ardrone.at import (
    Anim,
    AtCommand,
    AtParseError,
    Calib,
    Comwdg,
    Config,
    ConfigIds,
    Ctrl,
    Ftrim,
    Led,
    Pcmd,
    PcmdFlag,
    PcmdMag,
    Ref,
    Unknown,
    pack_datagrams,
    parse_datagram,
)
from protocols.ardrone.client import ClientSession
from protocols.ardrone.drone import DroneSession
from protocols.ardrone.navdata import (
    NAVDATA_HEADER,
    NAVDATA_HEADER2,
    EulerAngles,
    NavdataDemo,
    NavdataError,
    NavdataOption,
    PhysMeasures,
    Pwm,
    RawMeasures,
    RawOption,
    Time,
    Watchdog,
    Wifi,
    decode_navdata,
    encode_navdata,
    navdata_checksum,
)

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures" / "ardrone"
CAPTURES = [p.read_bytes() for p in sorted(FIXTURES.glob("*.bin"))]

FAST = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
SLOW = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# ---- strategies: AT commands

u32 = st.integers(0, 2**32 - 1)
i32 = st.integers(-(2**31), 2**31 - 1)
seqs = u32
unit = st.floats(-1.0, 1.0, width=32)
f32_finite = st.floats(width=32, allow_nan=False, allow_infinity=False)
at_text = st.text(st.characters(codec="utf-8", exclude_characters='"\r\n'), max_size=24)
flags = st.integers(0, 7).map(PcmdFlag) | u32.map(PcmdFlag)
KNOWN = {"REF", "PCMD", "PCMD_MAG", "FTRIM", "CALIB", "CONFIG", "CONFIG_IDS", "CTRL", "COMWDG"}
KNOWN |= {"LED", "ANIM"}
unknown_names = st.from_regex(re.compile(r"[A-Z][A-Z0-9_]{0,10}"), fullmatch=True).filter(
    lambda n: n not in KNOWN
)
raw_token = st.text(
    st.characters(codec="utf-8", exclude_characters='",\r\n'),
    min_size=1,
    max_size=10,
).filter(lambda s: s == s.strip(" \t\x00") and s != "")
raw_args = st.lists(raw_token | at_text.map(lambda s: f'"{s}"'), max_size=4).map(tuple)

commands: st.SearchStrategy[AtCommand] = st.one_of(
    st.builds(Ref, seqs, st.booleans(), st.booleans(), u32.map(lambda v: v & ~0x300)),
    st.builds(Pcmd, seqs, flags, f32_finite, f32_finite, f32_finite, f32_finite),
    st.builds(Pcmd, seqs, flags, unit, unit, unit, unit),
    st.builds(PcmdMag, seqs, flags, unit, unit, unit, unit, unit, unit),
    st.builds(Ftrim, seqs),
    st.builds(Calib, seqs, i32),
    st.builds(Config, seqs, at_text, at_text),
    st.builds(ConfigIds, seqs, at_text, at_text, at_text),
    st.builds(Ctrl, seqs, i32, i32),
    st.builds(Comwdg, seqs),
    st.builds(Led, seqs, i32, f32_finite, i32),
    st.builds(Anim, seqs, i32, i32),
    st.builds(Unknown, seqs, unknown_names, raw_args),
)


@FAST
@given(commands)
def test_every_command_round_trips(cmd: AtCommand) -> None:
    wire = cmd.encode()
    assert wire.endswith(b"\r")
    assert parse_datagram(wire) == [cmd]


@FAST
@given(st.lists(commands, max_size=80))
def test_packed_datagrams_round_trip(cmds: list[AtCommand]) -> None:
    datagrams = pack_datagrams(cmds)
    assert all(len(d) <= 1024 for d in datagrams)
    assert [c for d in datagrams for c in parse_datagram(d)] == cmds


@FAST
@given(
    st.lists(commands, min_size=1, max_size=8),
    st.lists(st.sampled_from([b"\r", b"\n", b"\r\n"]), min_size=8, max_size=8),
    st.booleans(),
    st.booleans(),
)
def test_liberal_spellings_parse_the_same(
    cmds: list[AtCommand], terms: list[bytes], drop_last: bool, lower: bool
) -> None:
    parts = []
    for cmd, term in zip(cmds, terms, strict=False):
        body = cmd.encode()[:-1]
        if lower:
            name, eq, rest = body.partition(b"=")
            body = name.lower() + eq + rest
        parts.append(body + term)
    if drop_last:
        parts[-1] = parts[-1].rstrip(b"\r\n")
    data = b"".join(parts)
    if len(data) <= 1024:
        assert parse_datagram(data) == cmds


# ---- strategies: navdata

f32_nav = st.floats(width=32, allow_nan=False)  # infinities compare equal, NaN would not


def floats_n(n: int) -> st.SearchStrategy[tuple[float, ...]]:
    return st.tuples(*[f32_nav] * n)


def ints_n(lo: int, hi: int, n: int) -> st.SearchStrategy[tuple[int, ...]]:
    return st.tuples(*[st.integers(lo, hi)] * n)


u16 = st.integers(0, 0xFFFF)
i16 = st.integers(-0x8000, 0x7FFF)
demos = st.builds(
    NavdataDemo,
    ctrl_state=u32,
    battery_percent=u32,
    theta=f32_nav,
    phi=f32_nav,
    psi=f32_nav,
    altitude=i32,
    vx=f32_nav,
    vy=f32_nav,
    vz=f32_nav,
    num_frames=u32,
    detection_camera_rot=floats_n(9),
    detection_camera_trans=floats_n(3),
    detection_tag_index=u32,
    detection_camera_type=u32,
    drone_camera_rot=floats_n(9),
    drone_camera_trans=floats_n(3),
)
TYPED_TAGS = {0, 1, 2, 3, 5, 9, 17, 26}
options: st.SearchStrategy[NavdataOption] = st.one_of(
    demos,
    st.builds(Time, u32),
    st.builds(
        RawMeasures,
        raw_accs=ints_n(0, 0xFFFF, 3),
        raw_gyros=ints_n(-0x8000, 0x7FFF, 3),
        raw_gyros_110=ints_n(-0x8000, 0x7FFF, 2),
        vbat_raw=u32,
        us_association_echo=u16,
        sum_echo=u32,
        alt_temp_raw=i32,
        gradient=i16,
    ),
    st.builds(
        PhysMeasures,
        accs_temp=f32_nav,
        gyro_temp=u16,
        phys_accs=floats_n(3),
        phys_gyros=floats_n(3),
        alim3v3=u32,
    ),
    st.builds(EulerAngles, f32_nav, f32_nav),
    st.builds(
        Pwm,
        motor=ints_n(0, 255, 4),
        sat_motor=ints_n(0, 255, 4),
        vz_ref=f32_nav,
        u_yaw=i32,
        current_motor=ints_n(0, 0xFFFF, 4),
    ),
    st.builds(Watchdog, u32),
    st.builds(Wifi, u32),
    st.builds(
        RawOption,
        st.integers(0, 0xFFFE).filter(lambda t: t not in TYPED_TAGS),
        st.binary(max_size=64),
    ),
)


@FAST
@given(
    u32,
    u32,
    u32,
    st.lists(options, max_size=8),
    st.sampled_from([NAVDATA_HEADER, NAVDATA_HEADER2]),
    st.booleans(),
)
def test_navdata_round_trips(
    state: int, seq: int, vision: int, opts: list[NavdataOption], header: int, cks: bool
) -> None:
    packet = encode_navdata(state, seq, opts, vision_flag=vision, header=header, checksum=cks)
    nav = decode_navdata(packet, require_checksum=cks)
    assert (int(nav.state), nav.sequence, nav.vision_flag, nav.header) == (
        state,
        seq,
        vision,
        header,
    )
    assert list(nav.options) == opts
    assert (nav.checksum is not None) == cks
    assert nav.encode(checksum=cks) == packet


# ---- fuzz: only the typed errors escape


def mutate(data: bytes, draw: st.DrawFn) -> bytes:
    buf = bytearray(data)
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["flip", "set", "insert", "delete", "truncate", "dup"]))
        if not buf and op != "insert":
            op = "insert"
        i = draw(st.integers(0, max(len(buf) - 1, 0)))
        if op == "flip":
            buf[i] ^= 1 << draw(st.integers(0, 7))
        elif op == "set":
            buf[i] = draw(st.sampled_from([0, 0x0D, 0x0A, 0x22, 0x2C, 0x3D, 0x2A, 0xFF, 0x80]))
        elif op == "insert":
            buf[i:i] = draw(st.binary(min_size=1, max_size=8))
        elif op == "delete":
            del buf[i : i + draw(st.integers(1, 16))]
        elif op == "truncate":
            del buf[i:]
        else:
            buf[i:i] = buf[i : i + draw(st.integers(1, 32))]
    return bytes(buf)


@st.composite
def mutated_datagrams(draw: st.DrawFn) -> bytes:
    cmds = draw(st.lists(commands, min_size=1, max_size=6))
    return mutate(b"".join(c.encode() for c in cmds), draw)


at_alphabet = st.text(st.sampled_from(list('AT*REFPCMD_CONFIGTRL=,-+0123456789" \r\n\t\x00a')))


def _parse_only_raises_at_parse_error(data: bytes) -> None:
    try:
        cmds = parse_datagram(data)
    except AtParseError:
        return
    for cmd in cmds:  # whatever parsed is a valid command that re-encodes
        assert parse_datagram(cmd.encode()) == [cmd]


@FAST
@given(st.binary(max_size=1100) | at_alphabet.map(str.encode) | mutated_datagrams())
def test_parse_datagram_only_raises_at_parse_error(data: bytes) -> None:
    _parse_only_raises_at_parse_error(data)


@st.composite
def mutated_packets(draw: st.DrawFn) -> bytes:
    if draw(st.booleans()):
        base = draw(st.sampled_from(CAPTURES))
    else:
        base = encode_navdata(draw(u32), draw(u32), draw(st.lists(options, max_size=4)))
    data = mutate(base, draw)
    if draw(st.booleans()) and len(data) >= 24:  # re-seal so the option walk is exercised
        data = data[:-4] + navdata_checksum(data[:-8]).to_bytes(4, "little")
    return data


def _decode_only_raises_navdata_error(data: bytes) -> None:
    try:
        decode_navdata(data)
    except NavdataError:
        pass


@FAST
@given(st.binary(max_size=300) | st.binary(min_size=4090, max_size=4100) | mutated_packets())
def test_decode_navdata_only_raises_navdata_error(data: bytes) -> None:
    _decode_only_raises_navdata_error(data)


@FAST
@given(st.binary(max_size=64))
def test_header_prefixed_garbage(tail: bytes) -> None:
    _decode_only_raises_navdata_error(b"\x88\x77\x66\x55" + bytes(12) + tail)


@SLOW
@given(st.lists(st.binary(max_size=200) | mutated_datagrams(), max_size=10))
def test_drone_session_never_raises_on_at_bytes(datagrams: list[bytes]) -> None:
    d = DroneSession()
    for i, data in enumerate(datagrams):
        d.receive_at(data, i * 20_000)
        while d.next_event() is not None:
            pass
    d.navdata(NavdataDemo(), len(datagrams) * 20_000)


@SLOW
@given(st.lists(st.binary(max_size=200) | mutated_packets(), max_size=10))
def test_client_session_never_raises_on_navdata_bytes(packets: list[bytes]) -> None:
    c = ClientSession()
    for i, data in enumerate(packets):
        c.receive_navdata(data, i * 10_000)
        c.tick(i * 10_000)
        while c.next_event() is not None:
            pass


# ---- lossy bootstrap


@SLOW
@given(st.lists(st.booleans(), max_size=60), st.lists(st.booleans(), max_size=60))
def test_lossy_bootstrap_completes_once_the_link_recovers(
    at_loss: list[bool], nav_loss: list[bool]
) -> None:
    client, drone = ClientSession(), DroneSession()
    sent: list[bytes] = []
    t = 0
    drone.receive_wakeup(client.wakeup(t), t)
    for step in range(len(at_loss) + 60):
        t += 20_000
        lose_at = step < len(at_loss) and at_loss[step]
        lose_nav = step < len(nav_loss) and nav_loss[step]
        for d in client.tick(t):
            sent.append(d)
            if not lose_at:
                drone.receive_at(d, t)
        packet = drone.navdata(NavdataDemo(), t)
        if not lose_nav:
            client.receive_navdata(packet, t)
        if client.wakeup_due(t):
            drone.receive_wakeup(client.wakeup(t), t)
        while client.next_event() is not None:
            pass
        while drone.next_event() is not None:
            pass
        if step >= len(at_loss) and client.ready and not drone.ack:
            break
    assert client.ready and not drone.ack
    seqs = [c.seq for d in sent for c in parse_datagram(d)]
    assert seqs == sorted(set(seqs))
