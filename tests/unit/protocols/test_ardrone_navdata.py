"""Navdata codec: the three real captures, hand-checked literals, and every rejection rule."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest

from protocols.ardrone.navdata import (
    HEALTHY_STATE,
    NAVDATA_HEADER,
    NAVDATA_HEADER2,
    NAVDATA_MAX_SIZE,
    CtrlState,
    DroneState,
    EulerAngles,
    FlyingState,
    HoveringState,
    Navdata,
    NavdataDemo,
    NavdataError,
    NavdataOption,
    OptionTag,
    PhysMeasures,
    Pwm,
    RawMeasures,
    RawOption,
    Time,
    Watchdog,
    Wifi,
    ctrl_state,
    decode_navdata,
    encode_navdata,
    navdata_checksum,
    split_ctrl_state,
)

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures" / "ardrone"
NODE_HEAD = "node-ar-drone-navdata-f1b48cd4.bin"  # tag 27 = 216-byte GPS
NODE_ORIG = "node-ar-drone-navdata-86005e83.bin"  # tag 27 = 12-byte zimmu_3000
BOOTSTRAP = "arbdrone-bootstrap.bin"


def load(name: str) -> bytes:
    return (FIXTURES / name).read_bytes()


# ---- state bits and ctrl_state


def test_drone_state_has_all_32_bits() -> None:
    values = sorted(m.value for m in DroneState)
    assert values == [1 << i for i in range(32)]
    assert DroneState.COMMAND == 1 << 6
    assert DroneState.NAVDATA_DEMO == 1 << 10
    assert DroneState.NAVDATA_BOOTSTRAP == 1 << 11
    assert DroneState.COM_WATCHDOG == 1 << 30
    assert DroneState.EMERGENCY == 1 << 31


def test_ctrl_state_helpers() -> None:
    assert CtrlState.LANDED == 2 and CtrlState.FLYING == 3 and CtrlState.HOVERING == 4
    assert CtrlState.TRANS_TAKEOFF == 6 and CtrlState.TRANS_LANDING == 8
    assert ctrl_state(CtrlState.LANDED) == 0x20000 == 131072
    word = ctrl_state(CtrlState.HOVERING, HoveringState.LOST_COM)
    assert split_ctrl_state(word) == (CtrlState.HOVERING, 8)
    assert split_ctrl_state(0xBEEF0001) == (0xBEEF, 1)
    demo = NavdataDemo(ctrl_state=word)
    assert demo.major is CtrlState.HOVERING and demo.minor == HoveringState.LOST_COM
    with pytest.raises(ValueError):
        ctrl_state(1 << 16)


# ---- node-ar-drone capture, as node's own test-parseNavdata.js asserts


@pytest.fixture(params=[NODE_HEAD, NODE_ORIG])
def node_packet(request: pytest.FixtureRequest) -> Navdata:
    return decode_navdata(load(request.param), require_checksum=True)


def test_node_header_and_state(node_packet: Navdata) -> None:
    nav = node_packet
    assert nav.header == NAVDATA_HEADER
    assert nav.sequence == 300711
    assert nav.vision_flag == 1
    ones = {
        DroneState.ALTITUDE,  # altitudeControlAlgorithm
        DroneState.COMMAND,  # controlCommandAck
        DroneState.CAMERA,  # cameraReady
        DroneState.PIC_VERSION,
        DroneState.ATCODEC_THREAD_ON,
        DroneState.NAVDATA_THREAD_ON,
        DroneState.VIDEO_THREAD_ON,
        DroneState.ACQ_THREAD_ON,
        DroneState.COM_WATCHDOG,  # comWatchdogProblem
    }
    for bit in DroneState:
        assert (bit in nav.state) == (bit in ones), bit
    assert nav.state == 0x4F8000D0
    assert not nav.bootstrap


def test_node_demo_option(node_packet: Navdata) -> None:
    demo = node_packet.demo
    assert demo is not None
    assert demo.major is CtrlState.LANDED  # controlState CTRL_LANDED
    assert demo.minor == FlyingState.OK  # flyState FLYING_OK (node's labelling)
    assert demo.battery_percent == 50
    assert demo.theta / 1000 == pytest.approx(2.974)  # node: rotation.frontBack, degrees
    assert demo.phi / 1000 == pytest.approx(0.55)
    assert demo.psi / 1000 == pytest.approx(1.933)
    assert demo.altitude == 0
    assert demo.vx == 0.0585307739675045  # exact float32 values
    assert demo.vy == -0.8817979097366333
    assert demo.vz == 0
    assert demo.detection_camera_type == 3
    assert demo.drone_camera_trans == (0.0, 0.0, -243.0)


def test_node_time_option(node_packet: Navdata) -> None:
    t = node_packet.time
    assert t is not None
    assert t.raw == 0x2D4EF0B5
    assert (t.seconds, t.microseconds) == (362, 979125)
    assert t.total_us / 1000 == 362979.125  # node: time in ms


def test_node_raw_measures(node_packet: Navdata) -> None:
    raw = node_packet.option(RawMeasures)
    assert raw is not None
    assert raw.raw_accs == (2040, 2036, 2528)
    assert raw.raw_gyros == (-23, 15, 0)
    assert raw.raw_gyros_110 == (0, 0)
    assert raw.vbat_raw == 11686  # batteryMilliVolt
    assert (raw.us_debut_echo, raw.us_fin_echo) == (0, 0)
    assert raw.us_association_echo == 3758
    assert raw.us_distance_echo == 0
    assert raw.us_courbe_temps == 21423
    assert raw.us_courbe_valeur == 0
    assert raw.us_courbe_ref == 120
    assert (raw.flag_echo_ini, raw.nb_echo) == (1, 1)
    assert raw.sum_echo == 3539193
    assert raw.alt_temp_raw == 243


def test_node_phys_euler_pwm_watchdog_wifi(node_packet: Navdata) -> None:
    phys = node_packet.option(PhysMeasures)
    assert phys is not None
    assert phys.accs_temp == pytest.approx(45.3093, abs=1e-4)
    assert phys.phys_accs == pytest.approx((80.297, -33.3186, -942.528), abs=1e-3)
    euler = node_packet.option(EulerAngles)
    assert euler == EulerAngles(4866.0, 2024.0)
    pwm = node_packet.option(Pwm)
    assert pwm is not None
    assert pwm.motor == (0, 0, 0, 0) and pwm.sat_motor == (255, 255, 255, 255)
    assert pwm.current_motor == (0, 0, 0, 0)
    assert node_packet.option(Watchdog) == Watchdog(4822)
    wifi = node_packet.option(Wifi)
    assert wifi is not None
    assert wifi.raw == 0  # the SDK's uint32 reading
    assert wifi.link_quality == 1.0  # node's 1 - float32 reading


def test_node_option_list(node_packet: Navdata) -> None:
    tags = [o.tag for o in node_packet.options]
    assert tags == list(range(28))  # tags 0-27, checksum separate
    assert node_packet.checksum is not None


def test_tag_27_differs_between_captures_and_is_only_skipped() -> None:
    head = decode_navdata(load(NODE_HEAD))
    orig = decode_navdata(load(NODE_ORIG))
    gps, zimmu = head.raw_option(27), orig.raw_option(27)
    assert isinstance(gps, RawOption) and isinstance(zimmu, RawOption)
    assert len(gps.data) == 212 and len(zimmu.data) == 8  # sizes 216 and 12
    lat, lon = struct.unpack_from("<dd", gps.data)
    assert (lat, lon) == pytest.approx((34.0905016, -118.2766877))
    assert head.checksum == 46179 and orig.checksum == 36358
    assert head.demo == orig.demo


@pytest.mark.parametrize("name", [NODE_HEAD, NODE_ORIG, BOOTSTRAP])
def test_captures_re_encode_byte_for_byte(name: str) -> None:
    data = load(name)
    assert decode_navdata(data).encode() == data


def test_arbdrone_bootstrap_packet() -> None:
    nav = decode_navdata(load(BOOTSTRAP), require_checksum=True)
    assert nav.state == 0xCFCA0854
    assert nav.bootstrap  # ARbDrone's in_bootstrap? is true
    assert DroneState.EMERGENCY in nav.state
    assert DroneState.NAVDATA_DEMO not in nav.state
    assert nav.sequence == 1 and nav.vision_flag == 0
    assert nav.options == () and nav.demo is None
    assert nav.checksum == 944


def test_forum_bootstrap_literal() -> None:
    # Parrot forum thread 4546, firmware 1.7.11 (docs/ardrone-wire.md, Bootstrap)
    data = bytes.fromhex("88776655 100c804f 01000000 00000000 ffff0800 a6020000")
    nav = decode_navdata(data, require_checksum=True)
    assert nav.state == 0x4F800C10 and nav.sequence == 1 and nav.checksum == 678
    assert nav.bootstrap and DroneState.NAVDATA_DEMO in nav.state


# ---- node's negative tests, and the other rejection rules


def test_node_invalid_header_is_rejected() -> None:
    with pytest.raises(NavdataError):
        decode_navdata(bytes([1, 2, 3, 4]))
    bad = bytearray(load(NODE_HEAD))
    bad[0] ^= 0xFF
    with pytest.raises(NavdataError, match="magic"):
        decode_navdata(bytes(bad))


def test_node_corrupt_byte_23_fails_checksum() -> None:
    bad = bytearray(load(NODE_HEAD))
    bad[23] = (bad[23] + 1) % 256
    with pytest.raises(NavdataError, match="checksum"):
        decode_navdata(bytes(bad))


def test_node_checksum_cut_off() -> None:
    stripped = load(NODE_HEAD)[:-8]
    # node throws "beyond"; we accept a packet without checksum unless asked not to
    assert decode_navdata(stripped).checksum is None
    with pytest.raises(NavdataError, match="no checksum"):
        decode_navdata(stripped, require_checksum=True)


@pytest.mark.parametrize("cut", [1, 3, 5, 9, 100, 2000])
def test_truncation_mid_option_is_rejected(cut: int) -> None:
    data = load(NODE_HEAD)
    with pytest.raises(NavdataError):
        decode_navdata(data[: len(data) - cut - 8])  # inside the options


def test_truncated_header() -> None:
    with pytest.raises(NavdataError, match="truncated"):
        decode_navdata(load(BOOTSTRAP)[:15])


def test_oversized_packet() -> None:
    opt = RawOption(100, bytes(NAVDATA_MAX_SIZE))
    with pytest.raises(ValueError):
        encode_navdata(0, 1, [opt])
    packet = encode_navdata(0, 1, [RawOption(100, bytes(NAVDATA_MAX_SIZE - 28))])
    assert len(packet) == NAVDATA_MAX_SIZE
    decode_navdata(packet)
    with pytest.raises(NavdataError, match="oversized"):
        decode_navdata(packet + b"\x00")


def _with_options(blob: bytes, *, checksum: bool = True) -> bytes:
    body = struct.pack("<IIII", NAVDATA_HEADER, 0, 1, 0) + blob
    if checksum:
        body += struct.pack("<HHI", 0xFFFF, 8, navdata_checksum(body))
    return body


@pytest.mark.parametrize("size", [0, 1, 3])
def test_option_size_below_header_is_rejected(size: int) -> None:
    # size 0 would loop forever in a naive parser
    with pytest.raises(NavdataError, match="bad size"):
        decode_navdata(_with_options(struct.pack("<HH", 42, size) + b"\x00" * 8))


def test_option_beyond_packet_is_rejected() -> None:
    with pytest.raises(NavdataError, match="beyond"):
        decode_navdata(_with_options(struct.pack("<HH", 42, 200) + b"\x00" * 8))


def test_truncated_option_header() -> None:
    with pytest.raises(NavdataError):
        decode_navdata(_with_options(b"\x2a\x00", checksum=False))


def test_checksum_option_with_wrong_size() -> None:
    body = struct.pack("<IIII", NAVDATA_HEADER, 0, 1, 0)
    with pytest.raises(NavdataError, match="size"):
        decode_navdata(body + struct.pack("<HHII", 0xFFFF, 12, navdata_checksum(body), 0))


def test_bytes_after_checksum_are_rejected() -> None:
    with pytest.raises(NavdataError, match="after the checksum"):
        decode_navdata(load(BOOTSTRAP) + b"\x00\x00\x00\x00")


@pytest.mark.parametrize(("tag", "size"), [(0, 144), (0, 152), (1, 12)])
def test_demo_and_time_must_have_their_size(tag: int, size: int) -> None:
    blob = struct.pack("<HH", tag, size) + bytes(size - 4)
    with pytest.raises(NavdataError, match="bad size"):
        decode_navdata(_with_options(blob))


def test_known_extra_option_with_other_size_is_kept_raw() -> None:
    # AR.Drone 1 raw_measures were 40 bytes; a skipped option never fails
    blob = struct.pack("<HH", OptionTag.RAW_MEASURES, 40) + bytes(36)
    nav = decode_navdata(_with_options(blob))
    assert nav.option(RawMeasures) is None
    assert nav.raw_option(2) == RawOption(2, bytes(36))


def test_unknown_odd_sized_options_are_skipped() -> None:
    blob = struct.pack("<HH", 19, 65) + bytes(61) + struct.pack("<HH", 4000, 4)
    nav = decode_navdata(_with_options(blob))
    assert [o.tag for o in nav.options] == [19, 4000]


def test_header2_is_accepted() -> None:
    packet = encode_navdata(DroneState.FLY, 7, header=NAVDATA_HEADER2)
    nav = decode_navdata(packet)
    assert nav.header == NAVDATA_HEADER2 and nav.state == DroneState.FLY


def test_navdata_error_is_value_error() -> None:
    assert issubclass(NavdataError, ValueError)


# ---- encoding for the emulated drone


def test_encode_demo_packet_layout() -> None:
    demo = NavdataDemo(
        ctrl_state=ctrl_state(CtrlState.HOVERING),
        battery_percent=87,
        theta=-1500.0,
        phi=250.5,
        psi=-179000.0,
        altitude=1234,
        vx=100.0,
        vy=-20.0,
        vz=3.5,
    )
    state = HEALTHY_STATE | DroneState.FLY | DroneState.NAVDATA_DEMO
    packet = encode_navdata(state, 42, [demo])
    assert len(packet) == 16 + 148 + 8
    assert packet[:4] == b"\x88\x77\x66\x55"
    assert struct.unpack_from("<HH", packet, 16) == (0, 148)
    assert struct.unpack_from("<IIfffi", packet, 20) == (
        0x40000,
        87,
        -1500.0,
        250.5,
        -179000.0,
        1234,
    )
    assert struct.unpack_from("<HHI", packet, 164) == (0xFFFF, 8, sum(packet[:164]))
    nav = decode_navdata(packet, require_checksum=True)
    assert nav.demo == demo and nav.state == state and nav.sequence == 42


def test_encode_bootstrap_packet_is_24_bytes() -> None:
    packet = encode_navdata(DroneState.NAVDATA_BOOTSTRAP | DroneState.COM_WATCHDOG, 1)
    assert len(packet) == 24
    assert decode_navdata(packet).bootstrap


def test_encode_full_mode_packet() -> None:
    opts = [NavdataDemo(), Time.from_us(362_979_125), RawMeasures(vbat_raw=12000), Wifi()]
    nav = decode_navdata(encode_navdata(HEALTHY_STATE, 3, opts))
    assert list(nav.options) == opts
    assert nav.time is not None and nav.time.total_us == 362_979_125


def test_time_from_us_wraps_seconds() -> None:
    assert Time.from_us(2048 * 1_000_000 + 5).total_us == 5


def test_option_sizes_match_sdk() -> None:
    sizes: dict[type[NavdataOption], int] = {
        NavdataDemo: 148,
        Time: 8,
        RawMeasures: 52,
        PhysMeasures: 46,
        EulerAngles: 12,
        Pwm: 76,
        Watchdog: 8,
        Wifi: 8,
    }
    for cls, size in sizes.items():
        assert cls.size() == size, cls
        assert len(cls().encode()) == size


@pytest.mark.parametrize(
    "build",
    [
        lambda: NavdataDemo(battery_percent=-1),
        lambda: NavdataDemo(altitude=2**31),
        lambda: NavdataDemo(theta=1e39),
        lambda: NavdataDemo(drone_camera_trans=(0.0, 0.0)),
        lambda: RawMeasures(raw_accs=(70000, 0, 0)),
        lambda: RawOption(0xFFFF, b""),
        lambda: RawOption(70000, b""),
        lambda: encode_navdata(-1, 1),
        lambda: encode_navdata(0, 2**32),
        lambda: encode_navdata(0, 1, header=0x12345678),
    ],
)
def test_encoder_validation(build: object) -> None:
    with pytest.raises((ValueError, TypeError)):
        build()  # type: ignore[operator]


def test_demo_floats_are_float32_rounded() -> None:
    demo = NavdataDemo(theta=0.1)
    assert demo.theta == struct.unpack("<f", struct.pack("<f", 0.1))[0]
    assert decode_navdata(encode_navdata(0, 1, [demo])).demo == demo
