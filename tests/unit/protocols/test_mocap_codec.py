"""External position messages: each message type and frame converted into the paper frame (x forward =
north, y left, z up), the covariance or quality used, the message's own time mapped onto the local clock,
and stale, out-of-order, non-finite and failed messages rejected and counted. Real pymavlink frames: every
message is packed and parsed back before it is decoded."""

from __future__ import annotations

import math

import pytest

from protocols.mavlink import mavlink2, new_codec, parse_datagram
from protocols.mocap import (
    MocapConfig,
    MocapRejectError,
    MocapStream,
    PositionFix,
    decode_position,
    encode_odometry,
)
from protocols.units import (
    enu_to_paper,
    enu_yaw_to_ned,
    euler_to_quaternion,
    ned_euler_to_paper,
    ned_to_paper,
    paper_euler_to_ned,
    paper_to_enu,
    paper_to_ned,
)

NAN21 = [math.nan] * 21


def _wire(msg: mavlink2.MAVLink_message) -> mavlink2.MAVLink_message:
    tx = new_codec(1, 197)
    msgs, bad = parse_datagram(new_codec(), bytes(msg.pack(tx)))
    assert bad == 0 and len(msgs) == 1
    return msgs[0]


def _cov(vx: float, vy: float, vz: float) -> list[float]:
    c = [0.0] * 21
    c[0], c[6], c[11] = vx, vy, vz
    return c


def _odometry(frame: int, xyz=(1.0, 2.0, 3.0), q=(1.0, 0.0, 0.0, 0.0), cov=NAN21, quality=0, t_us=1_000_000):
    c = new_codec()
    return _wire(c.odometry_encode(t_us, frame, 12, *xyz, list(q), 0, 0, 0, 0, 0, 0, list(cov), NAN21, 0, 0, quality))


def test_units_frame_maps_and_their_inverses() -> None:
    v = (1.0, 2.0, 3.0)
    assert ned_to_paper(v) == (1.0, -2.0, -3.0) and paper_to_ned(ned_to_paper(v)) == v
    assert enu_to_paper(v) == (2.0, -1.0, 3.0) and paper_to_enu(enu_to_paper(v)) == v
    # the same point seen in NED and in ENU lands on the same paper point
    p = (0.7, -0.4, 1.1)
    assert enu_to_paper(paper_to_enu(p)) == pytest.approx(ned_to_paper(paper_to_ned(p)))
    n, e, d = paper_to_ned(p)
    assert enu_to_paper((e, n, -d)) == pytest.approx(p)
    assert ned_euler_to_paper(*paper_euler_to_ned(0.1, -0.2, 0.3)) == pytest.approx((0.1, -0.2, 0.3))
    assert enu_yaw_to_ned(math.pi / 2) == pytest.approx(0.0)  # facing north
    assert enu_yaw_to_ned(0.0) == pytest.approx(math.pi / 2)  # facing east: NED yaw +90 deg


@pytest.mark.parametrize("frame", [1, 20, 14, 16, 18])
def test_odometry_ned_like_frames(frame: int) -> None:
    f = decode_position(_odometry(frame, q=euler_to_quaternion(0.0, 0.0, 0.5)))
    assert f is not None and f.kind == "ODOMETRY" and f.frame == frame
    assert f.position == pytest.approx((1.0, -2.0, -3.0))
    assert f.yaw == pytest.approx(-0.5, abs=1e-6)  # NED yaw clockwise, paper psi counter-clockwise
    assert f.sigma is None and f.t_source_us == 1_000_000


@pytest.mark.parametrize("frame", [4, 15, 17, 19])
def test_odometry_enu_frames(frame: int) -> None:
    # an ENU quaternion facing north (yaw pi/2 from east) is the paper's psi = 0
    f = decode_position(_odometry(frame, q=euler_to_quaternion(0.0, 0.0, math.pi / 2), cov=_cov(0.01, 0.04, 0.09)))
    assert f is not None and f.position == pytest.approx((2.0, -1.0, 3.0))
    assert f.yaw == pytest.approx(0.0, abs=1e-6)
    assert f.sigma == pytest.approx((0.2, 0.1, 0.3))  # x and y variances swap with the axes


def test_odometry_flu_frame_is_the_paper_frame() -> None:
    f = decode_position(_odometry(21, q=euler_to_quaternion(0.0, 0.0, 0.3)))
    assert f is not None and f.position == pytest.approx((1.0, 2.0, 3.0)) and f.yaw == pytest.approx(0.3, abs=1e-6)


@pytest.mark.parametrize("frame", [0, 8, 12, 5])
def test_odometry_in_a_global_or_body_frame_is_rejected(frame: int) -> None:
    with pytest.raises(MocapRejectError) as exc:
        decode_position(_odometry(frame))
    assert exc.value.reason == "frame"


def test_odometry_covariance_and_quality() -> None:
    f = decode_position(_odometry(1, cov=_cov(0.0004, 0.0009, 0.0016), quality=50))
    assert f is not None and f.sigma == pytest.approx((0.02, 0.03, 0.04)) and f.quality == 50
    with pytest.raises(MocapRejectError) as exc:
        decode_position(_odometry(1, quality=-1))
    assert exc.value.reason == "failed"
    s = MocapStream(MocapConfig(sigma=0.01))
    a = s.offer(decode_position(_odometry(1, quality=50)), recv=1.01, wall=1e9)  # no covariance: 100/q x default
    assert a is not None and a.sigma == pytest.approx((0.02, 0.02, 0.02))


def test_vision_position_estimate_is_local_ned() -> None:
    c = new_codec()
    m = _wire(c.vision_position_estimate_encode(2_500_000, 1.0, 2.0, 3.0, 0.0, 0.0, 0.25, _cov(0.0001, 0.0001, 0.0004)))
    f = decode_position(m)
    assert f is not None and f.kind == "VISION_POSITION_ESTIMATE" and f.t_source_us == 2_500_000
    assert f.position == pytest.approx((1.0, -2.0, -3.0)) and f.yaw == pytest.approx(-0.25)
    assert f.sigma == pytest.approx((0.01, 0.01, 0.02))


def test_att_pos_mocap_is_local_ned() -> None:
    c = new_codec()
    q = euler_to_quaternion(0.0, 0.0, -0.4)
    m = _wire(c.att_pos_mocap_encode(3_000_000, list(q), -0.5, 1.5, -1.0, NAN21))
    f = decode_position(m)
    assert f is not None and f.kind == "ATT_POS_MOCAP"
    assert f.position == pytest.approx((-0.5, -1.5, 1.0)) and f.yaw == pytest.approx(0.4, abs=1e-6)
    assert f.sigma is None


def test_other_messages_are_not_positions_and_non_finite_ones_are_rejected() -> None:
    c = new_codec()
    assert decode_position(_wire(c.heartbeat_encode(18, 8, 0, 0, 0))) is None
    with pytest.raises(MocapRejectError) as exc:
        decode_position(_wire(c.att_pos_mocap_encode(1, [1.0, 0, 0, 0], math.nan, 0.0, 0.0, NAN21)))
    assert exc.value.reason == "non_finite"
    with pytest.raises(MocapRejectError):
        decode_position(_odometry(1, xyz=(0.0, math.inf, 0.0)))


def test_encode_odometry_round_trip() -> None:
    c = new_codec()
    data = encode_odometry(c, 123_456, (0.3, -0.2, 1.1), (0.01, -0.02, 0.6), (0.1, 0.2, -0.1), sigma=0.005)
    msgs, bad = parse_datagram(new_codec(), data)
    assert bad == 0 and msgs[0].get_type() == "ODOMETRY" and msgs[0].frame_id == 1
    f = decode_position(msgs[0])
    assert f is not None and f.position == pytest.approx((0.3, -0.2, 1.1))
    assert f.yaw == pytest.approx(0.6, abs=1e-6) and f.sigma == pytest.approx((0.005,) * 3, rel=1e-5)
    f2 = decode_position(parse_datagram(new_codec(), encode_odometry(c, 1, (0.0, 0.0, 0.0)))[0][0])
    assert f2 is not None and f2.sigma is None


def _fix(t_us: int, pos=(0.0, 0.0, 1.0)) -> PositionFix:
    return PositionFix("ODOMETRY", t_us, pos)


def test_stream_monotonic_clock_age_and_rejections() -> None:
    s = MocapStream(MocapConfig(max_age=0.1))
    a = s.offer(_fix(10_000_000), recv=10.02, wall=1.7e9)
    assert s.clock == "monotonic" and a is not None and a.age == pytest.approx(0.02) and a.t_local == 10.0
    assert s.offer(_fix(10_000_000), recv=10.03, wall=1.7e9) is None  # the same time again
    assert s.offer(_fix(9_990_000), recv=10.03, wall=1.7e9) is None  # older than the last accepted
    assert s.offer(_fix(9_000_000 + 1_000_000 - 1), recv=10.2, wall=1.7e9) is None  # out of order
    assert s.offer(_fix(10_050_000), recv=10.2, wall=1.7e9) is None  # 150 ms old: stale
    assert s.offer(_fix(10_300_000), recv=10.2, wall=1.7e9) is None  # 100 ms in the future
    assert s.offer(_fix(10_190_000, (math.nan, 0.0, 0.0)), recv=10.2, wall=1.7e9) is None
    assert s.offer(_fix(10_190_000), recv=10.2, wall=1.7e9) is not None
    h = s.health(10.2)
    assert h["rejected"] == {"non_finite": 1, "frame": 0, "failed": 0, "stale": 1, "out_of_order": 3, "future": 1}
    assert h["received"] == 8 and h["accepted"] == 2 and h["rate_hz"] == 2.0
    assert h["gaps"] == 1 and h["max_gap_s"] == pytest.approx(0.18) and h["age_s"] == pytest.approx(0.01)


def test_stream_wall_clock() -> None:
    s = MocapStream()
    wall0 = 1_765_000_000.0
    a = s.offer(_fix(round((wall0 - 0.03) * 1e6)), recv=50.0, wall=wall0)
    assert s.clock == "wall" and a is not None and a.age == pytest.approx(0.03, abs=1e-6)


def test_stream_offset_clock_follows_the_least_delayed_message() -> None:
    s = MocapStream(MocapConfig(latency=0.005))
    # the sender's clock is 1000 s behind: the first message took 30 ms, the second only 10 ms
    a = s.offer(_fix(round((100.0 - 1000.0 + 5000.0) * 1e6)), recv=5100.03, wall=1e9)
    assert s.clock == "offset" and a is not None and a.age == pytest.approx(0.005, abs=1e-6)
    b = s.offer(_fix(round((100.01 - 1000.0 + 5000.0) * 1e6)), recv=5100.02, wall=1e9)
    assert b is not None and b.age == pytest.approx(0.005, abs=1e-6)
    c = s.offer(_fix(round((100.02 - 1000.0 + 5000.0) * 1e6)), recv=5100.05, wall=1e9)
    assert c is not None and c.age == pytest.approx(0.025, abs=1e-6)  # 20 ms later than the best


def test_stream_config_is_checked() -> None:
    with pytest.raises(ValueError, match="clock"):
        MocapConfig(clock="gps")
    with pytest.raises(ValueError, match="sigma"):
        MocapConfig(sigma=0.0)
