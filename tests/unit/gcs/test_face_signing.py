"""The ground-station face with MAVLink 2 signing: signed requests work, unsigned ones are dropped."""

import time

from pymavlink.dialects.v20 import common as m

from flightctl.gcs import Arm, GcsFace, Telemetry
from protocols.mavlink import new_codec, parse_datagram
from protocols.mavlink_signing import enable_signing, signing_timestamp

KEY = bytes(range(1, 33))
ADDR = ("127.0.0.1", 14550)


def wall() -> int:
    return signing_timestamp(time.time())


def arm_cmd(codec):
    return codec.command_long_encode(1, 1, m.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(codec)


def test_signed_arm_is_accepted_and_unsigned_arm_is_rejected_and_counted():
    face = GcsFace(signing_clock=wall)
    face.enable_signing(KEY)
    unsigned = new_codec(255, 190)
    face.receive(arm_cmd(unsigned), 0, ADDR)
    face.tick(0, Telemetry(t_us=0))
    assert face.next_request() is None
    assert face.signing_rejected() >= 1
    signed = new_codec(255, 190)
    enable_signing(signed, KEY, timestamp_fn=wall)
    face.receive(arm_cmd(signed), 1000, ADDR)
    out = face.tick(1000, Telemetry(t_us=1000))
    assert isinstance(face.next_request(), Arm)
    # what the face sends is signed: a codec with the key accepts it, the ack is there
    msgs = [msg for data, _ in out for msg in parse_datagram(signed, data)[0]]
    acks = [x for x in msgs if x.get_type() == "COMMAND_ACK"]
    assert acks and acks[0].result == m.MAV_RESULT_ACCEPTED
    assert all(x.get_signed() for x in msgs)


def test_wrong_key_is_rejected():
    face = GcsFace(signing_clock=wall)
    face.enable_signing(KEY)
    other = new_codec(255, 190)
    enable_signing(other, bytes(32 * [7]), timestamp_fn=wall)
    face.receive(arm_cmd(other), 0, ADDR)
    face.tick(0, Telemetry(t_us=0))
    assert face.next_request() is None and face.signing_rejected() >= 1
