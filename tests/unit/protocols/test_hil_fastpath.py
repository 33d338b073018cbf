"""The struct fast path of protocols.hil: real MAVLink 2 both ways, identical to the pymavlink path.

The path is the codec's option: ``new_codec(fastpath=False)`` encodes and decodes with pymavlink only."""

import math
import random
import struct

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from protocols import hil
from protocols.mavlink import (
    euler_to_quaternion,
    local_ned_to_global,
    new_codec,
    paper_to_ned_attitude,
    paper_to_ned_vector,
)
from protocols.mavlink_signing import enable_signing

CTL = (0.1234567890123, -0.0987654321987, 0.333333333333333, 1e-9 + 0.5)
MEAS = hil.HilState(1.23, (0.1, -0.2, 1.1), (0.01, 0.02, -0.03), (0.05, -0.04, 3.5), hil.STATUS_FLYING)
TRUTH = hil.HilTruth(1.23, (0.11, -0.21, 1.09), (0.015, 0.025, -0.035), (0.051, -0.041, 3.49), -0.01, (0.3, 0.0, -0.1))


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
        c = new_codec(3, 7, fastpath=fast)
        c.seq = seq
        out.append((fn(c), c.seq))
    return out


def _frames_of(data):
    """Split unsigned MAVLink 2 frames: [(msgid, frame bytes)]."""
    out, i = [], 0
    while i < len(data):
        assert data[i] == 0xFD and data[i + 2] == 0
        end = i + 12 + data[i + 1]
        out.append((data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16, data[i:end]))
        i = end
    return out


@pytest.mark.parametrize("name", sorted(ENCODERS))
def test_fast_frames_carry_the_mavlink_crc(name):
    """Each frame's checksum is X.25 (pymavlink's x25crc) over header, payload and the message's
    CRC_EXTRA, as the MAVLink 2 serialization spec defines it (the fast path computes it with fastcrc, or
    crc_hqx on bit-reversed bytes without it)."""
    data = ENCODERS[name](new_codec(2, 9))
    frames = _frames_of(data)
    assert frames
    for msgid, frame in frames:
        crc = mavlink2.x25crc(frame[1:-2])
        crc.accumulate(bytes((mavlink2.mavlink_map[msgid].crc_extra,)))
        assert int.from_bytes(frame[-2:], "little") == crc.crc
    assert mavlink2.x25crc(b"123456789").crc == 0x6F91  # the CRC-16/MCRF4XX check value: the reference is X.25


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
    data = ENCODERS[name](new_codec(fastpath=False))  # pymavlink-packed bytes into the fast parser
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


# -- the per-step encoders and decoders against the code they replaced -------------------------------

SPECIAL = (0.0, -0.0, 1e-300, -2.5, 3.0 * math.pi, -7.0 * math.pi, math.pi, -math.pi, 400.0, -400.0, 1e6, math.nan,
           math.inf, -math.inf)


def _reference_state(codec, meas, truth, standard=True):
    """encode_state as it was before the fast path: the protocols.mavlink frame helpers, pymavlink's
    encoders and ``pack``, one frame after the other."""
    def i16(v):
        return max(-32768, min(32767, round(v))) if math.isfinite(v) else 0

    def f32(v):
        return v if math.isfinite(v) and abs(v) < 3.0e38 else float("nan")

    def tunnel(pt, data):
        return codec.tunnel_encode(0, 0, pt, len(data), data + bytes(128 - len(data)))

    t_us = round(meas.t * 1e6)
    q = euler_to_quaternion(*paper_to_ned_attitude(truth.attitude))
    vn = paper_to_ned_vector(truth.velocity)
    lat, lon, alt = local_ned_to_global(paper_to_ned_vector(truth.position), (0.0, 0.0, 0.0))
    msgs = [codec.hil_state_quaternion_encode(t_us, list(q), 0.0, 0.0, 0.0, int(round(lat * 1e7)),
                                              int(round(lon * 1e7)), int(round(alt * 1e3)), i16(vn[0] * 100),
                                              i16(vn[1] * 100), i16(vn[2] * 100), 0, 0, 0, 0, 0)]
    if standard:
        t_ms = (t_us // 1000) & 0xFFFFFFFF
        mp, mv = paper_to_ned_vector(meas.position), paper_to_ned_vector(meas.velocity)
        msgs.append(codec.local_position_ned_encode(t_ms, *(f32(v) for v in mp + mv)))
        msgs.append(codec.attitude_encode(t_ms, *(f32(v) for v in paper_to_ned_attitude(meas.attitude)), 0.0, 0.0,
                                          0.0))
        landed = (mavlink2.MAV_LANDED_STATE_LANDING if meas.status & hil.STATUS_LANDING
                  else mavlink2.MAV_LANDED_STATE_ON_GROUND if meas.status & hil.STATUS_LANDED
                  else mavlink2.MAV_LANDED_STATE_IN_AIR)
        msgs.append(codec.extended_sys_state_encode(mavlink2.MAV_VTOL_STATE_UNDEFINED, landed))
    msgs.append(tunnel(hil.PT_STATE64, struct.pack("<10dB", meas.t, *meas.position, *meas.velocity,
                                                    *meas.attitude, meas.status & 0xFF)))
    msgs.append(tunnel(hil.PT_TRUTH64, struct.pack("<14d", truth.t, *truth.position, *truth.velocity,
                                                    *truth.attitude, truth.gamma, *truth.wind)))
    out = b""
    for m in msgs:
        out += bytes(m.pack(codec))
        codec.seq = (codec.seq + 1) & 0xFF
    return out


def _random_pair(rng, special=False):
    def val(scale):
        return rng.choice(SPECIAL) if special and rng.random() < 0.3 else rng.gauss(0, scale)

    t = rng.randrange(0, 2**33) * 1e-6
    meas = hil.HilState(t, *(tuple(val(5) for _ in range(3)) for _ in range(3)), rng.choice([1, 2, 5, 9, 12]))
    truth = hil.HilTruth(t, *(tuple(val(5) for _ in range(3)) for _ in range(3)), val(1),
                         tuple(val(1) for _ in range(3)))
    return meas, truth


@pytest.mark.parametrize("standard", [True, False])
def test_state_bytes_equal_the_encoder_they_replaced(standard):
    """HIL_STATE_QUATERNION's fields computed inline (quaternion, lat/lon/alt, clamped cm/s), the same
    integers and float32s as the protocols.mavlink helpers gave, on random and special values."""
    rng = random.Random(11)
    checked = 0
    for k in range(600):
        meas, truth = _random_pair(rng, special=k % 2 == 1)
        fast, ref = new_codec(2, 3), new_codec(2, 3)
        fast.seq = ref.seq = k % 256
        try:
            expected = _reference_state(ref, meas, truth, standard)
        except (ValueError, OverflowError, struct.error) as exc:  # lat/lon of inf/nan: both refuse
            with pytest.raises(type(exc)):
                hil.encode_state(fast, meas, truth, standard)
            continue
        assert hil.encode_state(fast, meas, truth, standard) == expected and fast.seq == ref.seq
        checked += 1
    assert checked > 400


def test_a_codec_without_the_fast_path_decodes_with_pymavlink_only():
    """``fastpath=False`` is honoured per codec, side by side with a fast one in the same process:
    pymavlink's parser (which counts what it parses on the codec) runs on the slow codec only."""
    good = hil.encode_command(new_codec(), 7, CTL)  # two frames
    slow, fast = new_codec(fastpath=False), new_codec()
    assert hil.decode(slow, good) == hil.decode(fast, good)
    assert (slow.total_packets_received, fast.total_packets_received) == (2, 0)


def test_live_struct_packs_what_the_full_payload_packs():
    s = hil._live_struct(hil._HAC, {"time_usec": 1, "controls": 2})
    assert s.format == "<Q8x2f"  # flags are padding, the 14 other controls and mode cut off
    full = hil._HAC.payload((5, [1.5, -2.0] + [0.0] * 14, 0, 0))
    assert full.startswith(s.pack(5, 1.5, -2.0)) and full[s.size:] == bytes(len(full) - s.size)
    with pytest.raises(ValueError, match="no fields"):
        hil._live_struct(hil._HAC, {"no_such_field": 1})


def _general(data, exact):
    """decode()'s general fast path (records + _assemble) on the same frames."""
    out = hil.Decoded()
    hil._assemble(out, hil._records_fast(hil.scan(data)), exact)
    return out


@pytest.mark.parametrize("exact", [True, False])
def test_step_datagrams_take_the_shortcut_and_mean_the_same(exact):
    rng = random.Random(9)
    c = new_codec()
    for _ in range(100):
        ctl = tuple(rng.uniform(-3, 3) for _ in range(4))
        cmd = hil.encode_command(c, rng.randrange(2**40), ctl, rng.randrange(16) | 1, rng.choice([0, 128]))
        meas, truth = _random_pair(rng)
        reply = hil.encode_state(c, meas, truth, standard=False)
        for data in (cmd, reply):
            frames = hil.scan(data)
            assert hil._decode_step(frames, exact) is not None  # the shortcut is taken...
            got = hil.decode(c, data, exact)
            assert got == _general(data, exact) == hil.decode_pymavlink(c, data, exact)  # ...to the same result
    z3 = (0.0, 0.0, 0.0)
    zero = hil.encode_state(c, hil.HilState(0.0, z3, z3, z3), hil.HilTruth(0.0, z3, z3, z3))
    assert hil.decode(c, zero, exact) == hil.decode_pymavlink(c, zero, exact)  # truncated zero payloads


def _tunnel_frame(c, pt, data, declared=None):
    n = len(data) if declared is None else declared
    return hil._frame(c, hil._TUN, hil._TUN.payload((0, 0, pt, n, data)))


def test_other_frame_sequences_take_the_general_way():
    c = new_codec()
    cmd = hil.encode_command(c, 7, CTL)
    hac = hil.encode_command(c, 7, CTL, exact=False)
    reply = hil.encode_state(c, MEAS, TRUTH, standard=False)
    hsq = reply[:12 + reply[1]]  # its first frame, HIL_STATE_QUATERNION
    st64 = struct.pack("<10dB", MEAS.t, *MEAS.position, *MEAS.velocity, *MEAS.attitude, 1)
    tr64 = struct.pack("<14d", 1.0, *range(13))
    cases = [
        hac + _tunnel_frame(c, hil.PT_STATE64, st64),  # a companion of another type
        hac + _tunnel_frame(c, hil.PT_CMD64, struct.pack("<3d", 1.0, 2.0, 3.0)),  # too short: bad
        hac + _tunnel_frame(c, hil.PT_CMD64, struct.pack("<4d", *CTL), declared=31),  # declared length wrong
        _tunnel_frame(c, hil.PT_CMD64, struct.pack("<4d", *CTL)) + hac,  # swapped
        hac + hac,
        hac,
        hsq + _tunnel_frame(c, hil.PT_TRUTH64, tr64) + _tunnel_frame(c, hil.PT_STATE64, st64),  # swapped
        hsq + _tunnel_frame(c, hil.PT_STATE64, st64) + _tunnel_frame(c, hil.PT_STATE64, st64),
        hsq + _tunnel_frame(c, hil.PT_STATE64, st64[:-1]) + _tunnel_frame(c, hil.PT_TRUTH64, tr64),
        hsq + _tunnel_frame(c, hil.PT_STATE64, st64) + _tunnel_frame(c, hil.PT_CMD64, tr64[:32]),
        cmd + _tunnel_frame(c, hil.PT_SETUP, b"\x00\x01{}"),  # three frames, not a reply
        hsq + cmd,
    ]
    for data in cases:
        frames = hil.scan(data)
        assert frames is not None
        for exact in (True, False):
            assert hil._decode_step(frames, exact) is None
            assert hil.decode(c, data, exact) == hil.decode_pymavlink(c, data, exact)


def _flat_reply(d):
    """What decode_reply_values returns, from decode()'s HilState and HilTruth."""
    s, t = d.state, d.truth
    return ((s.t, *s.position, *s.velocity, *s.attitude, s.status),
            (t.t, *t.position, *t.velocity, *t.attitude, t.gamma, *t.wind))


def test_flat_step_decoders_read_what_decode_reads():
    rng = random.Random(11)
    c = new_codec()
    z3 = (0.0, 0.0, 0.0)
    pairs = [_random_pair(rng) for _ in range(100)] + [(hil.HilState(0.0, z3, z3, z3), hil.HilTruth(0.0, z3, z3, z3))]
    for meas, truth in pairs:
        reply = hil.encode_state(c, meas, truth, standard=False)
        got = hil.decode_reply_values(c, reply)
        assert got is not None and got == _flat_reply(hil.decode(c, reply))
        ctl = tuple(rng.uniform(-3, 3) for _ in range(4))
        cmd = hil.encode_command(c, rng.randrange(2**40), ctl, rng.randrange(16) | 1, rng.choice([0, 128]))
        d = hil.decode(c, cmd).command
        assert hil.decode_command_values(c, cmd) == (d.time_usec, d.controls, d.flags, d.mode)


def test_flat_step_decoders_leave_everything_else_to_decode():
    c = new_codec()
    cmd = hil.encode_command(c, 7, CTL)
    reply = hil.encode_state(c, MEAS, TRUTH, standard=False)
    full = hil.encode_state(c, MEAS, TRUTH)  # with the standard messages
    flipped = bytearray(reply)
    flipped[20] ^= 0x01  # a bad CRC
    for data in (cmd, full, bytes(flipped), reply[:-1], reply + b"\x00", b"", cmd + cmd,
                 hil.encode_command(c, 7, CTL, exact=False), hil.encode_setup(c, {"seed": 1})):
        assert hil.decode_reply_values(c, data) is None
    for data in (reply, full, cmd[:-1], cmd + b"\x01", hil.encode_command(c, 7, CTL, exact=False), b""):
        assert hil.decode_command_values(c, data) is None
    slow = new_codec(fastpath=False)
    assert hil.decode_reply_values(slow, reply) is None and hil.decode_command_values(slow, cmd) is None
    signed = new_codec()
    enable_signing(signed, b"k" * 32)
    assert hil.decode_reply_values(signed, reply) is None and hil.decode_command_values(signed, cmd) is None


def test_flat_step_decoders_agree_with_decode_on_damaged_datagrams():
    """Flipped bits, cut or extended datagrams and changed lengths: a flat decoder returns what ``decode``
    reads from the same bytes, or None (then ``decode`` judges them); it never reads something else."""
    rng = random.Random(5)
    c = new_codec()
    z3 = (0.0, 0.0, 0.0)
    cmds = [hil.encode_command(c, 7, CTL), hil.encode_command(c, 0, (0.0, 0.0, 0.0, 0.0), mode=128),
            hil.encode_command(c, 2**40, (1.0, 0.0, 0.0, 0.0), hil.FLAG_LOCKSTEP | hil.EVT_TAKEOFF)]
    replies = [hil.encode_state(c, MEAS, TRUTH, False),
               hil.encode_state(c, hil.HilState(0.0, z3, z3, z3), hil.HilTruth(0.0, z3, z3, z3), False),
               hil.encode_state(c, hil.HilState(0.0, z3, z3, z3, 0), hil.HilTruth(0.0, z3, z3, z3), False)]
    for data in cmds + replies:  # undamaged, every one is read (cut payloads zero-extended)
        assert hil.decode_command_values(c, data) is not None or hil.decode_reply_values(c, data) is not None
    accepted = 0
    for _ in range(3000):
        b = bytearray(rng.choice(cmds + replies))
        how = rng.randrange(4)
        if how == 0:
            for _ in range(rng.randrange(1, 3)):
                b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
        elif how == 1:
            del b[rng.randrange(len(b)):]
        elif how == 2:
            b += bytes(rng.randrange(256) for _ in range(rng.randrange(1, 4)))
        else:  # a length byte changed: frames end elsewhere
            i = rng.choice([1, 12 + b[1] + 1]) if len(b) > 13 + b[1] else 1
            b[i] = rng.randrange(256)
        data = bytes(b)
        d = hil.decode(c, data)
        got = hil.decode_command_values(c, data)
        if got is not None:
            accepted += 1
            assert d.command is not None and not d.bad and d.state is None and d.truth is None
            assert got == (d.command.time_usec, d.command.controls, d.command.flags, d.command.mode)
        got = hil.decode_reply_values(c, data)
        if got is not None:
            accepted += 1
            assert d.state is not None and not d.bad and d.command is None
            assert got == _flat_reply(d)
    assert accepted > 0  # some damage leaves a valid datagram (an extension the frames do not count is not one)


def test_the_crc_without_fastcrc_is_the_same_crc():
    """The fallback (binascii.crc_hqx on bit-reversed bytes) equals pymavlink's X.25 and the C CRC the fast
    path uses, from the start and continued from a given register."""
    rng = random.Random(2)
    for n in (0, 1, 2, 17, 64, 255):
        data = bytes(rng.randrange(256) for _ in range(n))
        ref = mavlink2.x25crc(data).crc
        assert hil._crc16_hqx(data) == hil._crc16(data) == ref
        extra = bytes((rng.randrange(256),))
        assert hil._crc16_hqx(extra, ref) == hil._crc16(extra, ref) == mavlink2.x25crc(data + extra).crc


def test_cm_s_clamps_as_i16():
    """HIL_STATE_QUATERNION's int16 velocities: the one-call form gives _i16's integer for every value."""
    rng = random.Random(4)
    values = [0.0, -0.0, 0.5, 1.5, -2.5, 32767.0, 32767.4, 32767.5, 32768.0, 1e300, -32768.0, -32768.5, -32769.0,
              -1e300, math.inf, -math.inf, math.nan] + [rng.uniform(-40000.0, 40000.0) for _ in range(2000)]
    for v in values:
        assert hil._cm_s(v) == hil._i16(v), v
