"""The source's yaw: on by default with ``mavlink://`` (``?yaw=0`` turns it off), carried by the accepted
fixes, and handed with its age to a heading listener (the autopilot's ``set_heading_fixes``) on each poll."""

from __future__ import annotations

import math
import socket
import time

import pytest

from flightctl.position import PositionSourceError, open_position
from flightctl.position.mavlink import MavlinkPositionSource, parse_position_uri
from protocols.mavlink import new_codec
from protocols.mocap import MocapConfig, MocapStream, PositionFix, encode_odometry


def test_the_yaw_option_is_on_by_default_and_turns_off() -> None:
    assert parse_position_uri("mavlink://udpin:127.0.0.1:14560")[1].yaw is True
    assert parse_position_uri("mavlink://udpin:127.0.0.1:14560?yaw=1")[1].yaw is True
    assert parse_position_uri("mavlink://udpin:127.0.0.1:14560?yaw=0&sigma=0.005")[1].yaw is False
    assert parse_position_uri("mavlink://udpin:127.0.0.1:14560?yaw=off")[1].yaw is False
    with pytest.raises(PositionSourceError, match="yaw='maybe'"):
        open_position("mavlink://udpin:127.0.0.1:1?yaw=maybe")


@pytest.mark.parametrize("use_yaw", [True, False])
def test_a_stream_passes_the_yaw_on_only_when_asked(use_yaw: bool) -> None:
    stream = MocapStream(MocapConfig(yaw=use_yaw, clock="monotonic"))
    acc = stream.offer(PositionFix("ODOMETRY", 1_000_000, (0.1, 0.2, 1.0), yaw=0.3), recv=1.01, wall=0.0)
    assert acc is not None
    assert acc.yaw == (0.3 if use_yaw else None)


def _poll_until(src: MavlinkPositionSource, n: int, timeout: float = 2.0) -> list:
    got: list = []
    end = time.monotonic() + timeout
    while len(got) < n and time.monotonic() < end:
        got += src.poll()
        time.sleep(0.002)
    return got


@pytest.mark.parametrize("query", ["", "?yaw=0"])
def test_each_poll_hands_the_yaws_and_their_ages_to_the_listeners(query: str) -> None:
    src = open_position(f"mavlink://udpin:127.0.0.1:0{query}")
    assert isinstance(src, MavlinkPositionSource)
    heard: list[list[tuple[float, float]]] = []
    src.add_heading_listener(heard.append)
    with src, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        c = new_codec(1, 197)
        now_us = time.monotonic_ns() // 1000
        tx.sendto(encode_odometry(c, now_us - 20_000, (0.5, 0.0, 1.0), (0.0, 0.0, 0.4)), src.address)
        tx.sendto(encode_odometry(c, now_us - 10_000, (0.5, 0.0, 1.0), (0.0, 0.0, -0.2)), src.address)
        got = _poll_until(src, 2)
    assert len(got) == 2
    if query:
        assert heard == [] and all(f.yaw is None for f in got)
        return
    yaws = [y for batch in heard for y in batch]
    assert [y for y, _ in yaws] == pytest.approx([0.4, -0.2], abs=1e-6)  # paper frame, counter-clockwise
    for (_, age), f in zip(yaws, got, strict=True):
        assert 0.0 < age - f.age < 0.5 and age >= 0.01  # counted from the poll, the pose's own time
    assert math.isclose(got[0].yaw, 0.4, abs_tol=1e-6)
