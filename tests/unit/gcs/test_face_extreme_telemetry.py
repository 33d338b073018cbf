"""A diverging estimate must not take the face (and with it the loop) down: telemetry beyond float32,
infinite or NaN is made representable and flagged, and every stream still goes out."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as m

from flightctl.gcs import GcsFace, Telemetry
from flightctl.messages import FlightState
from protocols.mavlink import new_codec, parse_datagram

EXTREMES = [1e39, -1e39, 1e300, math.inf, -math.inf, math.nan, 3.5e38]


@pytest.mark.parametrize("v", EXTREMES)
def test_every_stream_goes_out_whatever_the_telemetry_holds(v: float) -> None:
    face = GcsFace()
    tel = Telemetry(t_us=0, flight_state=FlightState.HOVERING, armed=True, position=(v, 0.5, v),
                    velocity=(v, v, 0.0), attitude=(0.1, v, v), battery_pct=v, battery_v=v, load_pct=v,
                    setpoint=(v, v, v), home=(47.0, 8.0, 400.0), landed=False)
    rx = new_codec(255, 190)
    names: set[str] = set()
    for k in range(30):  # 3 s of ticks: every stream is due at least once
        for data, _addr in face.tick(k * 100_000, tel):
            msgs, bad = parse_datagram(rx, data)
            assert bad == 0
            names.update(msg.get_type() for msg in msgs)
    for name in ("HEARTBEAT", "SYS_STATUS", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "ATTITUDE",
                 "BATTERY_STATUS", "POSITION_TARGET_LOCAL_NED"):
        assert name in names
    if not (math.isfinite(v) and abs(v) < 3.4e38):
        assert face.counters.unrepresentable > 0  # flagged, not hidden


def test_a_representable_value_is_sent_as_it_is() -> None:
    face = GcsFace()
    tel = Telemetry(t_us=0, position=(1.5, -0.25, 1.0))
    rx = new_codec(255, 190)
    out = []
    for data, _ in face.tick(0, tel):
        out += parse_datagram(rx, data)[0]
    pos = next(msg for msg in out if isinstance(msg, m.MAVLink_local_position_ned_message))
    assert (pos.x, pos.y, pos.z) == (1.5, 0.25, -1.0)  # NED
    assert face.counters.unrepresentable == 0
