"""The struct fast path of protocols.hil: real MAVLink 2 both ways, identical to the pymavlink path."""

import random
import struct

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from protocols import hil
from protocols.mavlink import new_codec
from protocols.mavlink_signing import enable_signing

CTL = (0.1234567890123, -0.0987654321987, 0.333333333333333, 1e-9 + 0.5)
MEAS = hil.HilState(1.23, (0.1, -0.2, 1.1), (0.01, 0.02, -0.03), (0.05, -0.04, 3.5), hil.STATUS_FLYING)
TRUTH = hil.HilTruth(1.23, (0.11, -0.21, 1.09), (0.015, 0.025, -0.035), (0.051, -0.041, 3.49), -0.01, (0.3, 0.0, -0.1))


@pytest.fixture(autouse=True)
def _fast():
    hil.FASTPATH = True
    yield
    hil.FASTPATH = True


ENCODERS = {
    "command": lambda c: hil.encode_command(c, 1_230_000, CTL, hil.FLAG_LOCKSTEP | hil.EVT_LAND, mode=128),
    "command32": lambda c: hil.encode_command(c, 5, CTL, exact=False),
    "zero_command": lambda c: hil.encode_command(c, 0, (0.0, 0.0, 0.0, 0.0)),
    "state": lambda c: hil.encode_state(c, MEAS, TRUTH),
    "lean_state": lambda c: hil.encode_state(c, MEAS, TRUTH, standard=False),
    "landing": lambda c: hil.encode_state(c, hil.HilState(2.0, (0.0, 0.0, 0.5), (0.0, 0.0, -0.5), (0.0, 0.0, 0.0),
                                                          hil.STATUS_FLYING | hil.STATUS_LANDING), TRUTH),
    "setup": lambda c: hil.encode_setup(c, {"plant": "linear", "blob": "x" * 700, "seed": 3}),
}


def _pair(fn, seq=250):
    out = []
    for fast in (True, False):
        hil.FASTPATH = fast
        c = new_codec(3, 7)
        c.seq = seq
        out.append((fn(c), c.seq))
    hil.FASTPATH = True
    return out


def test_crc_matches_pymavlink_and_table():
    rng = random.Random(1)
    for n in (0, 1, 2, 13, 100, 255, 300):
        data = bytes(rng.randrange(256) for _ in range(n))
        ref = mavlink2.x25crc(data).crc
        assert hil.crc16_mcrf4xx(data) == ref == hil.crc16_mcrf4xx_table(data)
    assert hil.crc16_mcrf4xx(b"123456789") == 0x6F91  # CRC-16/MCRF4XX check value


def test_crc_extra_and_layout_come_from_pymavlink():
    assert hil._HAC.crc_extra == mavlink2.MAVLink_hil_actuator_controls_message.crc_extra
    assert hil._TUN.msgid == mavlink2.MAVLINK_MSG_ID_TUNNEL
    for spec, cls in ((hil._HAC, mavlink2.MAVLink_hil_actuator_controls_message),
                      (hil._HSQ, mavlink2.MAVLink_hil_state_quaternion_message),
                      (hil._TUN, mavlink2.MAVLink_tunnel_message)):
        assert spec.size == cls.unpacker.size and spec.crc_extra == cls.crc_extra


@pytest.mark.parametrize("name", sorted(ENCODERS))
def test_fast_bytes_identical_to_pymavlink(name):
    (fast, seq_f), (slow, seq_s) = _pair(ENCODERS[name])
    assert fast == slow and seq_f == seq_s


def test_sequence_numbers_advance_per_sender():
    c = new_codec()
    data = hil.encode_state(c, MEAS, TRUTH)  # 6 frames
    assert c.seq == 6
    ref = new_codec()
    msgs = ref.parse_buffer(data)
    assert [m.get_seq() for m in msgs] == list(range(6))
    c.seq = 255
    more = hil.encode_command(c, 5, CTL)
    assert [m.get_seq() for m in new_codec().parse_buffer(more)] == [255, 0]


@pytest.mark.parametrize("name", sorted(ENCODERS))
def test_pymavlink_parses_fast_bytes(name):
    hil.FASTPATH = True
    tx = new_codec(9, 8)
    data = ENCODERS[name](tx)
    rx = new_codec()
    msgs = rx.parse_buffer(data)
    assert msgs and all(m.get_type() != "BAD_DATA" for m in msgs) and rx.buf_len() == 0
    assert all(m.get_srcSystem() == 9 and m.get_srcComponent() == 8 for m in msgs)
    if name == "command":
        hac = msgs[0]
        assert hac.get_type() == "HIL_ACTUATOR_CONTROLS" and hac.time_usec == 1_230_000 and hac.mode == 128
        assert hac.flags == hil.FLAG_LOCKSTEP | hil.EVT_LAND
        assert hac.controls == [struct.unpack("<f", struct.pack("<f", v))[0] for v in CTL] + [0.0] * 12
        tun = msgs[1]
        assert tun.payload_type == hil.PT_CMD64 and bytes(tun.payload[:tun.payload_length]) == struct.pack("<4d", *CTL)


@pytest.mark.parametrize("name", sorted(ENCODERS))
@pytest.mark.parametrize("exact", [True, False])
def test_fast_decode_equals_pymavlink_decode(name, exact):
    hil.FASTPATH = False
    data = ENCODERS[name](new_codec())  # pymavlink-packed bytes into the fast parser
    hil.FASTPATH = True
    assert hil.scan(data) is not None
    c = new_codec()
    fast, slow = hil.decode(c, data, exact=exact), hil.decode_pymavlink(c, data, exact=exact)
    assert fast == slow and fast.bad == 0


def test_random_fields_round_trip_both_ways():
    rng = random.Random(7)
    for _ in range(200):
        ctl = tuple(rng.uniform(-3, 3) for _ in range(4))
        t = rng.randrange(0, 2**40)
        flags, mode = rng.randrange(16) | 1, rng.choice([0, 128])
        (fast, _), (slow, _) = _pair(lambda c, ctl=ctl, t=t, f=flags, m=mode: hil.encode_command(c, t, ctl, f, m))
        assert fast == slow
        d = hil.decode(new_codec(), fast)
        assert d.command == hil.HilCommand(t, ctl, flags, mode, True)
        meas = hil.HilState(t * 1e-6, *(tuple(rng.gauss(0, 5) for _ in range(3)) for _ in range(3)),
                            rng.choice([1, 2, 5, 9]))
        truth = hil.HilTruth(meas.t, *(tuple(rng.gauss(0, 5) for _ in range(3)) for _ in range(3)), rng.gauss(0, 1),
                             tuple(rng.gauss(0, 1) for _ in range(3)))
        for std in (True, False):
            (fast, _), (slow, _) = _pair(lambda c, m=meas, tr=truth, s=std: hil.encode_state(c, m, tr, s))
            assert fast == slow
            for exact in (True, False):
                c = new_codec()
                assert hil.decode(c, fast, exact) == hil.decode_pymavlink(c, fast, exact)


def test_unrecognised_input_falls_back_to_pymavlink():
    c = new_codec()
    good = hil.encode_command(c, 7, CTL)
    err = hil.encode_error(c, "lockstep: no session")
    hb = bytes(c.heartbeat_encode(6, 8, 0, 0, 0).pack(c))
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    signer = new_codec()
    enable_signing(signer, bytes(range(32)))
    signed = hil.encode_command(signer, 7, CTL)
    assert signed[2] & mavlink2.MAVLINK_IFLAG_SIGNED  # the slow encoder signs
    cases = [err, hb + good, good + hb, bytes(bad_crc), good[:-3], b"\x00" + good, good + b"\x00", b"", signed,
             good[:5]]
    for data in cases:
        assert hil.scan(data) is None
        for exact in (True, False):
            a, b = hil.decode(c, data, exact), hil.decode_pymavlink(c, data, exact)
            assert (a.setup, a.command, a.state, a.truth, a.error, a.bad, a.ignored) == \
                (b.setup, b.command, b.state, b.truth, b.error, b.bad, b.ignored)
    assert hil.decode(c, err).error == "lockstep: no session"
    assert hil.decode(c, bytes(bad_crc)).bad >= 1 and hil.decode(c, bytes(bad_crc)).command.time_usec == 7


def test_codec_that_checks_signatures_never_takes_the_fast_path():
    rx = new_codec()
    enable_signing(rx, bytes(range(32)))
    data = hil.encode_command(new_codec(), 7, CTL)  # unsigned
    assert hil.decode(rx, data) == hil.decode_pymavlink(rx, data)


def test_flipped_bits_agree_with_pymavlink():
    rng = random.Random(3)
    c = new_codec()
    base = [hil.encode_command(c, 7, CTL), hil.encode_state(c, MEAS, TRUTH, False), hil.encode_state(c, MEAS, TRUTH)]
    for _ in range(400):
        b = bytearray(rng.choice(base))
        for _ in range(rng.randrange(1, 3)):
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
        data = bytes(b)
        a, s = hil.decode(c, data), hil.decode_pymavlink(c, data)
        assert (a.setup, a.command, a.state, a.truth, a.error, a.bad, a.ignored) == \
            (s.setup, s.command, s.state, s.truth, s.error, s.bad, s.ignored)
