"""GcsFace inbound dispatch: every handled message is answered when addressed to us and ignored when
addressed to another vehicle or component; flight states are ``FlightState`` values."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as m

from flightctl.gcs import GcsFace, ParamSpec, Telemetry
from flightctl.messages import FlightState
from protocols.mavlink import Px4Main, encode_custom_mode, new_codec

GCS_ADDR = ("127.0.0.1", 14550)
SETPOINT_MASK = 0b1001_1111_1000  # position and yaw used


# message builders: (codec, target system, target component) -> message
Build = Callable[[Any, int, int], Any]
ADDRESSED: dict[str, Build] = {
    "COMMAND_LONG": lambda c, s, k: c.command_long_encode(s, k, m.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0),
    "COMMAND_INT": lambda c, s, k: c.command_int_encode(s, k, m.MAV_FRAME_LOCAL_NED, m.MAV_CMD_NAV_LAND, 0, 0,
                                                        0, 0, 0, 0, 0, 0, 0),
    "SET_POSITION_TARGET_LOCAL_NED": lambda c, s, k: c.set_position_target_local_ned_encode(
        0, s, k, m.MAV_FRAME_LOCAL_NED, SETPOINT_MASK, 0.5, 0.0, -1.0, 0, 0, 0, 0, 0, 0, 0.0, 0.0),
    "PARAM_REQUEST_LIST": lambda c, s, k: c.param_request_list_encode(s, k),
    "PARAM_REQUEST_READ": lambda c, s, k: c.param_request_read_encode(s, k, b"FUZZY_GAIN", -1),
    "PARAM_SET": lambda c, s, k: c.param_set_encode(s, k, b"FUZZY_GAIN", 1.5, m.MAV_PARAM_TYPE_REAL32),
    "MISSION_REQUEST_LIST": lambda c, s, k: c.mission_request_list_encode(s, k, 0),
    "MISSION_COUNT": lambda c, s, k: c.mission_count_encode(s, k, 0, 0),
    "MISSION_CLEAR_ALL": lambda c, s, k: c.mission_clear_all_encode(s, k, 0),
    "FILE_TRANSFER_PROTOCOL": lambda c, s, k: c.file_transfer_protocol_encode(0, s, k, [1, 0, 0, 4] + [0] * 247),
    "SETUP_SIGNING": lambda c, s, k: c.setup_signing_encode(s, k, list(range(1, 33)), 1),
}
SET_MODE: Build = lambda c, s, k: c.set_mode_encode(  # noqa: E731 - addressed to a system only
    s, m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, encode_custom_mode(int(Px4Main.POSCTL), 0))


def effect(build: Build, target: tuple[int, int]) -> tuple[Any, ...]:
    """What one message does to a fresh face: (datagrams sent, requests, setpoints seen, signing on)."""
    face = GcsFace({"FUZZY_GAIN": ParamSpec(1.0, 0.0, 2.0)}, announce_states=False)
    tel = Telemetry(t_us=0, flight_state=FlightState.HOVERING, landed=False)
    face.tick(0, tel)  # the streams due at 0 go out now, none is due again at 1 us
    codec = new_codec(255, 190)
    face.receive(build(codec, *target).pack(codec), 1, GCS_ADDR)
    out = face.tick(1, tel)
    reqs = []
    while (r := face.next_request()) is not None:
        reqs.append(r)
    return len(out), reqs, face.counters.setpoints, face.signing


NOTHING = (0, [], 0, False)


@pytest.mark.parametrize("name", sorted(ADDRESSED))
def test_addressed_messages_are_ours_only_when_addressed_to_us(name: str) -> None:
    build = ADDRESSED[name]
    assert effect(build, (1, 1)) != NOTHING
    assert effect(build, (0, 0)) == effect(build, (1, 1))  # a broadcast is ours
    assert effect(build, (2, 1)) == NOTHING  # another vehicle
    assert effect(build, (1, 100)) == NOTHING  # another component of ours


def test_set_mode_is_addressed_to_the_system() -> None:
    assert effect(SET_MODE, (1, 100)) != NOTHING  # SET_MODE has no target component
    assert effect(SET_MODE, (2, 1)) == NOTHING


@pytest.mark.parametrize("build", [
    lambda c, s, k: c.timesync_encode(0, 42),
    lambda c, s, k: c.ping_encode(7, 1, 0, 0),
], ids=["TIMESYNC", "PING"])
def test_unaddressed_requests_are_answered(build: Build) -> None:
    assert effect(build, (2, 100)) != NOTHING


def test_a_message_without_a_handler_is_ignored() -> None:
    assert effect(lambda c, s, k: c.system_time_encode(0, 0), (1, 1)) == NOTHING


def test_telemetry_flight_state_is_the_enum() -> None:
    assert Telemetry(t_us=0).flight_state is FlightState.LANDED
    assert Telemetry(t_us=0, flight_state="MISSION").flight_state is FlightState.MISSION  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        Telemetry(t_us=0, flight_state="AIRBORNE")  # type: ignore[arg-type]


def test_state_announcement_uses_the_state_names() -> None:
    face = GcsFace()
    face.tick(0, Telemetry(t_us=0, flight_state=FlightState.TAKING_OFF, armed=True, landed=False))
    codec = new_codec(255, 190)
    out = face.tick(1, Telemetry(t_us=1, flight_state=FlightState.HOVERING, armed=True, landed=False))
    texts = [msg.text for data, _ in out for msg in [codec.parse_char(data)] if msg.get_type() == "STATUSTEXT"]
    assert texts == ["Flight state TAKING_OFF -> HOVERING"]
