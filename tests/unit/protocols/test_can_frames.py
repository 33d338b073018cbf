"""protocols/can.py: the CAN frame map round-trips, and bad frames raise typed errors."""

import can
import pytest

from protocols.can import (
    Action,
    CanChecksumError,
    CanDlcError,
    CanRangeError,
    CanUnknownIdError,
    CommandFrame,
    ControllerHeartbeat,
    FrameId,
    HeartbeatFlags,
    Phase,
    StateFrame,
    StatusFlags,
    StatusFrame,
    crc8,
    decode,
    encode,
    seq_newer,
)


def test_crc8_check_value():
    assert crc8(b"123456789") == 0x4B  # CRC-8/SAE-J1850 catalogue check value


def test_command_round_trip_and_layout():
    msg = encode(CommandFrame(0.1234, -0.05, 0.7, -1.0))
    assert msg.arbitration_id == 0x100 and not msg.is_extended_id and msg.dlc == 8
    assert bytes(msg.data[:2]) == (1234).to_bytes(2, "little", signed=True)
    f = decode(msg)
    assert isinstance(f, CommandFrame)
    assert f.theta_in == pytest.approx(0.1234) and f.phi_in == pytest.approx(-0.05)
    assert f.v_z_in == pytest.approx(0.7) and f.yaw_rate == pytest.approx(-1.0)


@pytest.mark.parametrize("frame", [
    ControllerHeartbeat(7, HeartbeatFlags.HOVER, Action.TAKEOFF, 3, 1.25),
    StateFrame(FrameId.POSITION, (1.234, -0.5, 2.0), 200),
    StateFrame(FrameId.VELOCITY, (0.012, -0.3, 0.0), 0),
    StateFrame(FrameId.ATTITUDE, (0.01, -0.02, 3.0), 255),
    StatusFrame(9, Phase.CONTROL, StatusFlags.ARMED | StatusFlags.COMMAND_FRESH, 87, 3),
])
def test_round_trip(frame):
    back = decode(encode(frame))
    assert type(back) is type(frame)
    if isinstance(frame, StateFrame):
        assert back.seq == frame.seq and back.frame_id == frame.frame_id
        assert back.values == pytest.approx(frame.values, abs=1e-3)
    elif isinstance(frame, ControllerHeartbeat):
        assert (back.seq, back.flags, back.action, back.action_seq) == (7, HeartbeatFlags.HOVER, Action.TAKEOFF, 3)
        assert back.takeoff_alt == pytest.approx(1.25)
    else:
        assert back == frame


def test_ranges_are_enforced_on_encode():
    with pytest.raises(CanRangeError):
        encode(CommandFrame(4.0, 0.0, 0.0, 0.0))
    with pytest.raises(CanRangeError):
        encode(CommandFrame(float("nan"), 0.0, 0.0, 0.0))
    with pytest.raises(CanRangeError):
        encode(StateFrame(FrameId.POSITION, (40.0, 0.0, 0.0), 1))
    # yaw is wrapped, not rejected
    assert decode(encode(StateFrame(FrameId.ATTITUDE, (0.0, 0.0, 7.0), 1))).values[2] == pytest.approx(7.0 - 6.2832,
                                                                                                      abs=1e-3)


def test_bad_frames_raise_typed_errors():
    good = encode(StateFrame(FrameId.POSITION, (1.0, 2.0, 3.0), 5))
    short = can.Message(arbitration_id=0x200, data=bytes(good.data[:5]), is_extended_id=False)
    with pytest.raises(CanDlcError):
        decode(short)
    flipped = bytearray(good.data)
    flipped[0] ^= 0x01
    with pytest.raises(CanChecksumError):
        decode(can.Message(arbitration_id=0x200, data=bytes(flipped), is_extended_id=False))
    # the same bytes under another id fail the CRC too (the id is covered)
    with pytest.raises(CanChecksumError):
        decode(can.Message(arbitration_id=0x201, data=bytes(good.data), is_extended_id=False))
    with pytest.raises(CanUnknownIdError):
        decode(can.Message(arbitration_id=0x300, data=bytes(8), is_extended_id=False))
    with pytest.raises(CanUnknownIdError):
        decode(can.Message(arbitration_id=0x100, data=bytes(8), is_extended_id=True))
    with pytest.raises(CanDlcError):
        decode(can.Message(arbitration_id=0x100, data=bytes(7), is_extended_id=False))


def test_sequence_arithmetic():
    assert seq_newer(0, None)
    assert seq_newer(1, 0) and seq_newer(0, 255) and seq_newer(100, 0)
    assert not seq_newer(5, 5) and not seq_newer(4, 5) and not seq_newer(200, 50)
