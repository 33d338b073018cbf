"""protocols/mavlink_signing.py: key bytes, signed frames accepted, unsigned/forged rejected and counted."""

import pytest

from protocols.codec import MavlinkCodec
from protocols.mavlink import mavlink2, new_codec, parse_datagram
from protocols.mavlink_signing import (
    SigningKeyError,
    disable_signing,
    enable_signing,
    parse_key,
    reject_unsigned,
    signing_counters,
    signing_timestamp,
)

KEY = bytes(range(1, 33))


def test_parse_key_hex_and_raw():
    assert parse_key(KEY.hex().upper().encode() + b"\n") == KEY
    assert parse_key(b"  0x" + KEY.hex().encode() + b"\r\n") == KEY
    assert parse_key(KEY) == KEY
    raw_spaces = b" " * 31 + b"\n"  # 32 raw bytes that strip to nothing are still 32 raw bytes
    assert parse_key(raw_spaces) == raw_spaces
    for bad in (b"abc", bytes(32), b"00" * 32, KEY[:31], KEY + b"\x00", b"g" * 64, b""):
        with pytest.raises(SigningKeyError):
            parse_key(bad)


def test_signing_needs_the_flightctl_codec():
    with pytest.raises(TypeError, match="new_codec"):
        enable_signing(mavlink2.MAVLink(None), KEY)
    c = new_codec()
    assert isinstance(c, MavlinkCodec) and c.robust_parsing and c.fastpath
    assert not new_codec(fastpath=False).fastpath


def _cmd(codec):
    return bytes(codec.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(codec))


def _pair(key_tx=KEY, key_rx=KEY, clock=lambda: 1000):
    tx, rx = new_codec(255, 190), new_codec(1, 1)
    if key_tx is not None:
        enable_signing(tx, key_tx, link_id=1, timestamp_fn=clock)
    if key_rx is not None:
        enable_signing(rx, key_rx, link_id=0, timestamp_fn=clock)
    return tx, rx


def test_signed_accepted_unsigned_and_wrong_key_rejected():
    tx, rx = _pair()
    msgs, bad = parse_datagram(rx, _cmd(tx))
    assert [m.get_type() for m in msgs] == ["COMMAND_LONG"] and bad == 0
    unsigned = new_codec(255, 190)
    msgs, bad = parse_datagram(rx, _cmd(unsigned))
    assert msgs == [] and bad == 1
    wrong, _ = _pair(key_tx=bytes(range(2, 34)))
    msgs, bad = parse_datagram(rx, _cmd(wrong))
    assert msgs == [] and bad == 1
    c = signing_counters(rx)
    assert c["good"] == 1 and c["rejected"] == 2 and c["bad"] == 1


def test_unsigned_heartbeat_may_pass_but_strict_callback_rejects():
    _, rx = _pair()
    plain = new_codec(255, 190)
    hb = bytes(plain.heartbeat_encode(6, 8, 0, 0, 0).pack(plain))
    msgs, _ = parse_datagram(rx, hb)
    assert [m.get_type() for m in msgs] == ["HEARTBEAT"]
    strict = new_codec()
    enable_signing(strict, KEY, timestamp_fn=lambda: 1000, allow_unsigned_callback=reject_unsigned)
    msgs, bad = parse_datagram(strict, hb)
    assert msgs == [] and bad == 1


def test_replay_rejected_and_forged_timestamp_does_not_lock_out():
    tx, rx = _pair()
    frame = _cmd(tx)
    assert len(parse_datagram(rx, frame)[0]) == 1
    assert parse_datagram(rx, frame)[0] == []  # byte-identical replay
    # a forged frame (same stream, huge timestamp, wrong key) must not poison the stream
    forger = new_codec(255, 190)
    enable_signing(forger, bytes(range(3, 35)), link_id=1, timestamp_fn=lambda: 10**12)
    assert parse_datagram(rx, _cmd(forger))[0] == []
    assert len(parse_datagram(rx, _cmd(tx))[0]) == 1  # genuine frames still get through


def test_a_forged_first_frame_does_not_open_its_stream():
    tx, rx = _pair(clock=lambda: 1000)
    forger = new_codec(255, 190)
    enable_signing(forger, bytes(range(3, 35)), link_id=1, timestamp_fn=lambda: 10**12)
    assert parse_datagram(rx, _cmd(forger))[0] == []
    assert rx.signing.stream_timestamps == {}  # the forged timestamp left no trace
    assert len(parse_datagram(rx, _cmd(tx))[0]) == 1
    assert rx.signing.stream_timestamps == {(1, 255, 190): tx.signing.timestamp - 1}


def test_timestamp_follows_the_clock_and_disable():
    now = {"t": 5000}
    tx, _ = _pair(clock=lambda: now["t"])
    tx_ts = []
    for _ in range(3):
        _cmd(tx)
        tx_ts.append(tx.signing.timestamp)
    assert tx_ts[0] >= 5000 and tx_ts[1] > tx_ts[0]
    now["t"] = 10**9
    assert tx.signing.timestamp == 10**9
    assert signing_timestamp(1420070400 + 1.0) == 100_000
    disable_signing(tx)
    frame = _cmd(tx)
    assert not frame[2] & mavlink2.MAVLINK_IFLAG_SIGNED
