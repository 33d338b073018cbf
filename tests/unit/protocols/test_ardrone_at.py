"""AT command codec: literal encodings from the SDK/dev guide/clients, liberal parsing, errors."""

from __future__ import annotations

import dataclasses

import pytest

from protocols.ardrone.at import (
    MAX_DATAGRAM,
    REF_CONSTANT_BITS,
    Anim,
    AtParseError,
    Calib,
    Comwdg,
    Config,
    ConfigIds,
    Ctrl,
    CtrlMode,
    Ftrim,
    Led,
    Pcmd,
    PcmdFlag,
    PcmdMag,
    Ref,
    SequenceCounter,
    SequenceFilter,
    Unknown,
    float_to_int,
    int_to_float,
    pack_datagrams,
    parse_command,
    parse_datagram,
    split_datagram,
)

# ---- float-as-int32 (docs/ardrone-wire.md, Arguments)


@pytest.mark.parametrize(
    ("x", "n"),
    [
        (-0.8, -1085485875),  # dev guide example
        (0.5, 1056964608),  # clj-drone at_test
        (0.75, 1061158912),  # robotappstore PCMD example
        (1.0, 1065353216),
        (-1.0, -1082130432),
        (0.0, 0),
        (2.0, 1073741824),  # leds_anim frequency in node's animateLeds
    ],
)
def test_float_to_int_literals(x: float, n: int) -> None:
    assert float_to_int(x) == n
    assert int_to_float(n) == pytest.approx(x, rel=1e-7)


def test_int_to_float_accepts_unsigned_form() -> None:
    assert int_to_float(-1085485875 + 2**32) == int_to_float(-1085485875)


def test_float_to_int_rejects_out_of_float32_range() -> None:
    with pytest.raises(ValueError):
        float_to_int(1e39)


# ---- REF (docs/ardrone-wire.md, AT*REF bits)


def test_ref_constants() -> None:
    assert REF_CONSTANT_BITS == 0x11540000 == 290717696
    assert Ref(1).encode() == b"AT*REF=1,290717696\r"
    assert Ref(2, takeoff=True).encode() == b"AT*REF=2,290718208\r"
    assert Ref(3, emergency=True).encode() == b"AT*REF=3,290717952\r"
    assert Ref(4, takeoff=True).value == 0x11540200


def test_ref_parse_node_bare_values() -> None:
    # node-ar-drone sends 0 / 512 / 256 without the constant bits
    land, takeoff, emergency = parse_datagram(b"AT*REF=1,0\rAT*REF=2,512\rAT*REF=3,256\r")
    assert land == Ref(1, False, False, 0)
    assert takeoff == Ref(2, True, False, 0)
    assert emergency == Ref(3, False, True, 0)
    assert takeoff.encode() == b"AT*REF=2,512\r"


def test_ref_validates_base_bits() -> None:
    with pytest.raises(ValueError):
        Ref(1, base_bits=1 << 9)
    with pytest.raises(ValueError):
        Ref(1, base_bits=-1)


def test_ref_high_bit_round_trips_as_signed() -> None:
    r = Ref.from_value(5, 0x80000000)
    assert r.encode() == b"AT*REF=5,-2147483648\r"
    assert parse_command(r.encode()) == r
    assert parse_command(b"AT*REF=5,2147483648") == r  # %u spelling


# ---- PCMD / PCMD_MAG (docs/ardrone-wire.md, AT*PCMD flag and scaling)


def test_pcmd_encoding() -> None:
    cmd = Pcmd(7, PcmdFlag.PROGRESSIVE, -0.8, 0.5, 0.0, 1.0)
    assert cmd.encode() == b"AT*PCMD=7,1,-1085485875,1056964608,0,1065353216\r"
    assert Pcmd(8).encode() == b"AT*PCMD=8,0,0,0,0,0\r"  # node/ardrone idle = hover


def test_pcmd_flags_and_hover() -> None:
    assert PcmdFlag.PROGRESSIVE == 1
    assert PcmdFlag.COMBINED_YAW == 2
    assert PcmdFlag.ABSOLUTE_CONTROL == 4
    assert not Pcmd(1).progressive
    assert (
        Pcmd(1, PcmdFlag.PROGRESSIVE | PcmdFlag.COMBINED_YAW).encode().startswith(b"AT*PCMD=1,3,")
    )


def test_pcmd_mag_encoding() -> None:
    cmd = PcmdMag(9, PcmdFlag.PROGRESSIVE | PcmdFlag.ABSOLUTE_CONTROL, 0, 0, 0, 0, 0.5, -1.0)
    assert cmd.encode() == b"AT*PCMD_MAG=9,5,0,0,0,0,1056964608,-1082130432\r"
    assert parse_command(cmd.encode()) == cmd


def test_pcmd_values_are_float32_rounded() -> None:
    cmd = Pcmd(1, PcmdFlag.PROGRESSIVE, 0.1)
    assert cmd.roll == int_to_float(float_to_int(0.1))
    assert parse_command(cmd.encode()) == cmd


def test_pcmd_rejects_non_finite() -> None:
    with pytest.raises(ValueError):
        Pcmd(1, PcmdFlag.PROGRESSIVE, float("nan"))
    with pytest.raises(ValueError):
        Pcmd(1, PcmdFlag.PROGRESSIVE, 0, float("inf"))


def test_pcmd_out_of_range_parses_as_sent() -> None:
    cmd = parse_command(b"AT*PCMD=1,1,1073741824,0,0,0")  # roll 2.0, unclamped client
    assert isinstance(cmd, Pcmd)
    assert cmd.roll == 2.0 and not cmd.in_range()


# ---- other commands, literal wire forms from at_msgs.h and docs/ardrone-wire.md


@pytest.mark.parametrize(
    ("cmd", "wire"),
    [
        (Ftrim(3), b"AT*FTRIM=3\r"),
        (Calib(4, 0), b"AT*CALIB=4,0\r"),
        (Config(605, "control:flight_anim", "3,2"), b'AT*CONFIG=605,"control:flight_anim","3,2"\r'),
        (
            Config(2, "general:navdata_demo", "TRUE"),
            b'AT*CONFIG=2,"general:navdata_demo","TRUE"\r',
        ),
        (
            ConfigIds(5, "00000000", "00000000", "00000000"),
            b'AT*CONFIG_IDS=5,"00000000","00000000","00000000"\r',
        ),
        (Ctrl(0, CtrlMode.ACK, 0), b"AT*CTRL=0,5,0\r"),  # node's first packet
        (Ctrl(6, CtrlMode.CFG_GET), b"AT*CTRL=6,4,0\r"),
        (Comwdg(1), b"AT*COMWDG=1\r"),  # pyardrone's first packet
        (Led(10, 3, 2.0, 2), b"AT*LED=10,3,1073741824,2\r"),
        (Anim(11, 6, 5000), b"AT*ANIM=11,6,5000\r"),
        (Unknown(12, "PMODE", ("2",)), b"AT*PMODE=12,2\r"),
        (Unknown(13, "MISC", ("2", "20", "2000", "3000")), b"AT*MISC=13,2,20,2000,3000\r"),
    ],
)
def test_literal_encodings_round_trip(cmd: object, wire: bytes) -> None:
    assert cmd.encode() == wire  # type: ignore[attr-defined]
    assert parse_command(wire) == cmd
    assert parse_datagram(wire) == [cmd]


def test_command_names() -> None:
    assert PcmdMag(1).name == "PCMD_MAG"
    assert ConfigIds(1).name == "CONFIG_IDS"
    assert Unknown(1, "ZAP", ('"x"',)).name == "ZAP"


def test_dataclasses_are_frozen_and_slotted() -> None:
    cmd = Ref(1)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cmd.seq = 2  # type: ignore[misc]
    assert not hasattr(cmd, "__dict__")
    assert not hasattr(Pcmd(1), "__dict__")


@pytest.mark.parametrize(
    "build",
    [
        lambda: Config(1, 'a"b', "c"),
        lambda: Config(1, "a", "line\rbreak"),
        lambda: Config(1, "a", "line\nbreak"),
        lambda: ConfigIds(1, "\ud800", "0", "0"),
        lambda: Ref(-1),
        lambda: Ref(2**32),
        lambda: Calib(1, 2**31),
        lambda: Unknown(1, "REF", ("0",)),
        lambda: Unknown(1, "lower", ()),
        lambda: Unknown(1, "X", ("a,b",)),
        lambda: Unknown(1, "X", ("",)),
    ],
)
def test_constructor_validation(build: object) -> None:
    with pytest.raises((ValueError, TypeError)):
        build()  # type: ignore[operator]


def test_bool_is_not_an_int_field() -> None:
    with pytest.raises(TypeError):
        Ref(True)  # type: ignore[arg-type]


# ---- datagrams and liberal parsing (docs/ardrone-wire.md, Framing; developer guide section 6)


def test_dev_guide_multi_command_example_with_lf() -> None:
    cmds = parse_datagram(b"AT*PCMD=21625,1,0,0,0,0\nAT*REF=21626,290717696\n")
    assert cmds == [Pcmd(21625, PcmdFlag.PROGRESSIVE), Ref(21626)]


@pytest.mark.parametrize(
    "data",
    [
        b"AT*REF=1,290718208\rAT*PCMD=2,0,0,0,0,0\r",
        b"AT*REF=1,290718208\nAT*PCMD=2,0,0,0,0,0\n",
        b"AT*REF=1,290718208\r\nAT*PCMD=2,0,0,0,0,0\r\n",
        b"AT*REF=1,290718208\rAT*PCMD=2,0,0,0,0,0",  # no final terminator
        b"at*ref=1,290718208\rat*pcmd=2,0,0,0,0,0\r",  # lower case
        b"AT*REF = 1 , 290718208\r AT*PCMD=2, 0,0 ,0,0,0 \r",  # odd spacing
        b"\r\nAT*REF=1,290718208\r\r\nAT*PCMD=2,0,0,0,0,0\r\x00",  # blank lines, NUL padding
        b"AT*REF=1,290718208,\rAT*PCMD=2,0,0,0,0,0,\r",  # trailing commas
    ],
)
def test_liberal_framing(data: bytes) -> None:
    assert parse_datagram(data) == [Ref(1, takeoff=True), Pcmd(2)]


def test_ardrone_021_trailing_comma_quirk() -> None:
    assert parse_datagram(b"AT*COMWDG=5,\rAT*FTRIM=7,\r") == [Comwdg(5), Ftrim(7)]


def test_config_strings_keep_commas_and_blanks() -> None:
    wire = b'AT*CONFIG=3,"leds:leds_anim","3,1073741824,2"\r'
    assert parse_command(wire) == Config(3, "leds:leds_anim", "3,1073741824,2")
    assert parse_command(b'AT*CONFIG=4, "custom:name" , " a b "') == Config(
        4, "custom:name", " a b "
    )


def test_config_utf8_value() -> None:
    cmd = Config(1, "network:ssid_single_player", "drône")
    assert parse_command(cmd.encode()) == cmd


def test_ctrl_with_mode_only() -> None:
    assert parse_command(b"AT*CTRL=7,5") == Ctrl(7, CtrlMode.ACK, 0)


def test_unknown_keeps_quoted_args() -> None:
    cmd = parse_command(b'AT*ZAP=3,"x,y", 2')
    assert cmd == Unknown(3, "ZAP", ('"x,y"', "2"))
    assert cmd.encode() == b'AT*ZAP=3,"x,y",2\r'


@pytest.mark.parametrize(
    "data",
    [
        b"",
        b"\r\n\r\n",
        b"AT*REF",
        b"AT*REF=",
        b"AT*REF=1",
        b"AT*REF=1,2,3",
        b"AT*REF=x,1",
        b"AT*REF=-1,0",  # negative seq
        b"AT*REF=1,99999999999",  # beyond 32 bits
        b"AT*REF=1,0x10",
        b"AT*REF=1,,0",  # empty middle argument
        b"AT*REF=1,1.5",
        "AT*REF=１,0".encode(),  # full-width digit
        b"XX*REF=1,0",
        b"AT*=1",
        b"AT*1REF=1",
        b"AT*R-F=1",
        "AT*ſTRIM=1".encode(),  # upper() would turn it into ASCII
        b"AT*FTRIM=1,2",
        b'AT*CONFIG=1,"a"',
        b"AT*CONFIG=1,a,b",
        b'AT*CONFIG=1,"a","b',  # unterminated
        b'AT*CONFIG=1,"a"x,"b"',
        b'AT*CONFIG=1,"a",b"c"',
        b"AT*PCMD=1,1,2143289344,0,0,0",  # NaN
        b"AT*PCMD=1,1,2139095040,0,0,0",  # +inf
        b"AT*PCMD=1,1,0,0,0",
        b"AT*CTRL=1",
        b"\xff\xfe\xfd",
        b"AT*REF=1,0\rgarbage\r",
        b"AT*REF=1,0" + b" " * MAX_DATAGRAM,  # over 1024 bytes
    ],
)
def test_malformed_raises_at_parse_error(data: bytes) -> None:
    with pytest.raises(AtParseError):
        parse_datagram(data)


def test_at_parse_error_is_value_error() -> None:
    assert issubclass(AtParseError, ValueError)


def test_split_datagram_salvages_good_commands() -> None:
    pieces = split_datagram(b"AT*REF=1,0\rgarbage\nAT*COMWDG=2")
    assert pieces == [b"AT*REF=1,0", b"garbage", b"AT*COMWDG=2"]
    assert parse_command(pieces[2]) == Comwdg(2)


def test_parse_command_rejects_two_commands() -> None:
    with pytest.raises(AtParseError):
        parse_command(b"AT*REF=1,0\rAT*REF=2,0")


# ---- packing


def test_pack_datagrams_splits_at_1024_bytes() -> None:
    cmds = [Pcmd(i, PcmdFlag.PROGRESSIVE, -0.8, 0.5, -0.75, 1.0) for i in range(1, 101)]
    datagrams = pack_datagrams(cmds)
    assert len(datagrams) > 1
    assert all(len(d) <= MAX_DATAGRAM for d in datagrams)
    assert b"".join(datagrams) == b"".join(c.encode() for c in cmds)
    assert [c for d in datagrams for c in parse_datagram(d)] == cmds
    assert all(d.endswith(b"\r") for d in datagrams)  # never split inside a command


def test_pack_datagrams_fills_exactly() -> None:
    one = Comwdg(10000).encode()
    assert len(one) == 16 and MAX_DATAGRAM % 16 == 0
    assert pack_datagrams([Comwdg(10000)] * 64) == [one * 64]  # exactly 1024 bytes
    assert pack_datagrams([Comwdg(10000)] * 65) == [one * 64, one]


def test_pack_datagrams_refuses_oversized_command() -> None:
    assert pack_datagrams([]) == []
    with pytest.raises(ValueError):
        pack_datagrams([Config(1, "k", "v" * MAX_DATAGRAM)])


# ---- sequence helpers (docs/ardrone-wire.md, Sequence numbers)


def test_sequence_counter() -> None:
    c = SequenceCounter()
    assert c.last == 0
    assert [c.next() for _ in range(3)] == [1, 2, 3]
    c.reset()
    assert c.next() == 1


def test_sequence_counter_wraps_to_one() -> None:
    c = SequenceCounter()
    c._last = 2**32 - 2  # white-box: jump to the end of the range
    assert c.next() == 2**32 - 1
    assert c.next() == 1


def test_sequence_filter() -> None:
    f = SequenceFilter()
    assert f.last is None
    assert f.accept(0)  # node-ar-drone starts at 0: first command accepted anyway
    assert f.accept(5)
    assert not f.accept(5)
    assert not f.accept(3)
    assert f.accept(1)  # seq 1 resets
    assert f.accept(2)
    assert f.last == 2
    f.reset()
    assert f.accept(0)
