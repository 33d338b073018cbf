"""Random and mutated bytes into every MAVLink receive path never crash (hypothesis).

Paths (their sans-IO entry points): the ground-station face (``GcsFace.receive`` + ``tick``, with and
without signing), the MAVLink vehicle link (``MavlinkTransport._feed``, datagram and stream mode), the
SITL's MAVLink vehicle (``MavlinkVehicle.receive`` + ``tick``), the lockstep SITL server
(``LockstepServer.handle``) and the ``sitl://`` client (``protocols.hil.decode`` and
``SitlTransport._receive`` over a socketpair: only ``LinkError`` may come out, for a SITL error text).

Inputs: random bytes; well-formed frames (right CRC, so they reach the handlers) of the messages each
side handles with random field values (NaN, inf, huge ints); those frames mutated (bit flips,
truncation, splices, duplication); signed frames with good, wrong and forged keys.
"""

from __future__ import annotations

import math
import socket
import time
from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flightctl.gcs import GcsFace, Telemetry
from flightctl.links.base import LinkError
from flightctl.links.mavlink import MavlinkTransport
from flightctl.links.sitl import SitlTransport
from protocols import hil
from protocols.mavlink import new_codec
from protocols.mavlink_signing import enable_signing
from sitl.config import linear_plant_params
from sitl.lockstep import LockstepServer
from sitl.mavlink_vehicle import MavlinkVehicle
from sitl.plant.linear import LinearPlant
from sitl.vehicle_model import VehicleModel

KEY = bytes(range(1, 33))
ADDR = ("127.0.0.1", 14550)
PLANT_PARAMS = linear_plant_params()
SETTINGS = settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                            HealthCheck.function_scoped_fixture])

floats = st.one_of(st.floats(width=32, allow_nan=True, allow_infinity=True),
                   st.sampled_from([0.0, 1.0, -1.0, math.nan, math.inf, -math.inf, 1e30, 21196.0]))
u8 = st.integers(0, 255)
u16 = st.integers(0, 0xFFFF)
u32 = st.integers(0, 0xFFFF_FFFF)
u64 = st.integers(0, 2**64 - 1)
commands = st.one_of(st.sampled_from([400, 22, 21, 176, 511, 510, 512, 520, 410, 246, 300, 0, 65535]), u16)
name16 = st.one_of(st.sampled_from([b"FUZZY_GAIN", b"MPC_X_N", b"NAV_DLL_ACT", b"", b"\xff" * 16]),
                   st.binary(max_size=16))


def _msgs(c: Any) -> st.SearchStrategy[Any]:
    """Messages with random fields, of the types the receivers handle."""
    return st.one_of(
        st.builds(lambda *a: c.command_long_encode(*a), u8, u8, commands, u8, *[floats] * 7),
        st.builds(lambda *a: c.command_int_encode(*a), u8, u8, u8, commands, u8, u8, *[floats] * 4,
                  st.integers(-(2**31), 2**31 - 1), st.integers(-(2**31), 2**31 - 1), floats),
        st.builds(lambda tb, ts, tc, fr, mask, *f: c.set_position_target_local_ned_encode(tb, ts, tc, fr, mask, *f),
                  u32, u8, u8, u8, u16, *[floats] * 11),
        st.builds(lambda *a: c.set_attitude_target_encode(*a), u32, u8, u8, u8,
                  st.lists(floats, min_size=4, max_size=4), floats, floats, floats, floats),
        st.builds(lambda *a: c.param_set_encode(*a), u8, u8, name16, floats, u8),
        st.builds(lambda *a: c.param_request_read_encode(*a), u8, u8, name16, st.integers(-32768, 32767)),
        st.builds(lambda *a: c.param_request_list_encode(*a), u8, u8),
        st.builds(lambda *a: c.set_mode_encode(*a), u8, u8, u32),
        st.builds(lambda *a: c.mission_request_list_encode(*a), u8, u8, u8),
        st.builds(lambda *a: c.mission_count_encode(*a), u8, u8, u16, u8),
        st.builds(lambda *a: c.mission_clear_all_encode(*a), u8, u8, u8),
        st.builds(lambda *a: c.timesync_encode(*a), st.integers(-(2**63), 2**63 - 1), st.integers(-(2**63), 2**63 - 1)),
        st.builds(lambda *a: c.ping_encode(*a), u64, u32, u8, u8),
        st.builds(lambda *a: c.file_transfer_protocol_encode(*a), u8, u8, u8, st.lists(u8, min_size=251, max_size=251)),
        st.builds(lambda *a: c.setup_signing_encode(*a), u8, u8, st.lists(u8, min_size=32, max_size=32), u64),
        st.builds(lambda *a: c.heartbeat_encode(*a), u8, u8, u8, u32, u8, u8),
        st.builds(lambda *a: c.command_ack_encode(*a), commands, u8, u8, st.integers(-(2**31), 2**31 - 1), u8, u8),
        st.builds(lambda *a: c.attitude_encode(*a), u32, *[floats] * 6),
        st.builds(lambda *a: c.local_position_ned_encode(*a), u32, *[floats] * 6),
        st.builds(lambda *a: c.extended_sys_state_encode(*a), u8, u8),
        st.builds(lambda *a: c.sys_status_encode(*a), u32, u32, u32, u16, u16, st.integers(-32768, 32767),
                  st.integers(-128, 127), u16, u16, u16, u16, u16, u16),
        st.builds(lambda *a: c.statustext_encode(*a), u8, st.binary(max_size=50), u16, u8),
        st.builds(lambda *a: c.hil_actuator_controls_encode(*a), u64, st.lists(floats, min_size=16, max_size=16),
                  u8, u64),
        st.builds(lambda *a: c.hil_state_quaternion_encode(*a), u64, st.lists(floats, min_size=4, max_size=4),
                  *[floats] * 3, *[st.integers(-(2**31), 2**31 - 1)] * 3, *[st.integers(-32768, 32767)] * 3,
                  u16, u16, *[st.integers(-32768, 32767)] * 3),
        st.builds(lambda *a: c.tunnel_encode(*a), u8, u8, st.sampled_from([hil.PT_SETUP, hil.PT_CMD64,
                                                                           hil.PT_STATE64, hil.PT_TRUTH64, 0, 65535]),
                  st.integers(0, 255), st.lists(u8, min_size=128, max_size=128)),
    )


def _codec(kind: int) -> Any:
    c = new_codec(255, 190)
    if kind == 1:
        enable_signing(c, KEY, timestamp_fn=lambda: int(time.time() * 1e5))
    elif kind == 2:
        enable_signing(c, bytes(32 * [7]), timestamp_fn=lambda: 2**47)  # wrong key, forged far-future time
    return c


@st.composite
def frames(draw: Any) -> bytes:
    c = _codec(draw(st.integers(0, 2)))
    msg = draw(_msgs(c))
    return bytes(msg.pack(c))


@st.composite
def setups(draw: Any) -> bytes:
    json_vals = st.recursive(st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6),
                                       st.floats(allow_nan=False, allow_infinity=False), st.text(max_size=8)),
                             lambda ch: st.lists(ch, max_size=4) | st.dictionaries(st.text(max_size=6), ch, max_size=4),
                             max_leaves=8)
    keys = st.sampled_from(["v", "plant", "model", "options", "initial", "seed", "period", "flying", "standard"])
    doc = draw(st.dictionaries(keys, json_vals, max_size=5))
    if "plant" in doc and doc["plant"] == "nonlinear":
        doc["plant"] = "linear"  # keep examples fast; the nonlinear plant parses the same setup keys
    return hil.encode_setup(new_codec(255, 190), doc)


@st.composite
def mutated(draw: Any, base: st.SearchStrategy[bytes]) -> bytes:
    data = bytearray(draw(base))
    for _ in range(draw(st.integers(0, 6))):
        op = draw(st.integers(0, 4))
        if not data:
            break
        i = draw(st.integers(0, len(data) - 1))
        if op == 0:
            data[i] ^= 1 << draw(st.integers(0, 7))
        elif op == 1:
            del data[i:]
        elif op == 2:
            data[i:i] = draw(st.binary(max_size=8))
        elif op == 3:
            data += data[i:]
        else:
            data[i] = draw(u8)
    return bytes(data)


def datagrams() -> st.SearchStrategy[bytes]:
    good = st.one_of(frames(), setups())
    joined = st.lists(good, min_size=1, max_size=4).map(b"".join)
    return st.one_of(st.binary(max_size=600), joined, mutated(joined),
                     st.binary(max_size=64).map(lambda b: b"\xfd" + b),
                     st.binary(max_size=64).map(lambda b: b"\xfe" + b))


TELEMETRY = [Telemetry(t_us=0), Telemetry(t_us=0, armed=True, flight_state="HOVERING", landed=False, offboard=True,
                                          position=(math.nan, 1e30, -math.inf), battery_pct=math.nan,
                                          battery_v=1e9, load_pct=math.inf, setpoint=(1.0, 2.0, math.nan))]


@SETTINGS
@given(st.lists(datagrams(), min_size=1, max_size=6), st.booleans(), st.integers(0, 1))
def test_gcs_face_never_crashes(dgrams: list[bytes], signed: bool, which: int) -> None:
    face = GcsFace()
    if signed:
        face.enable_signing(KEY)
    now = 0
    for d in dgrams:
        now += 37_000
        face.receive(d, now, ADDR)
        face.tick(now, TELEMETRY[which])
        while face.next_request() is not None:
            pass
    assert face.counters.extra.get("handler_error:MAVLink_command_long_message", 0) == 0


def _mavlink_transport(signed: bool) -> MavlinkTransport:
    return MavlinkTransport("mavlink://udpin:127.0.0.1:14560", **({"key": KEY} if signed else {}))


@SETTINGS
@given(st.lists(datagrams(), min_size=1, max_size=6), st.booleans(), st.booleans())
def test_mavlink_link_receive_never_crashes(dgrams: list[bytes], signed: bool, stream: bool) -> None:
    t = _mavlink_transport(signed)
    for d in dgrams:
        t._feed(d, stream=stream)
    t.health()


@SETTINGS
@given(st.lists(datagrams(), min_size=1, max_size=6), st.booleans())
def test_sitl_mavlink_vehicle_receive_never_crashes(dgrams: list[bytes], signed: bool) -> None:
    v = MavlinkVehicle(VehicleModel(LinearPlant(PLANT_PARAMS)), key=KEY if signed else None,
                       timestamp_fn=lambda: int(time.time() * 1e5))
    now = 0
    for d in dgrams:
        now += 20_000
        v.receive(d, now)
        v.tick(now)


def _good_step(srv: LockstepServer) -> bytes | None:
    s = srv.session
    if s is None:
        return None
    return hil.encode_command(new_codec(255, 190), s.t_us, (0.01, 0.0, 0.1, 0.0))


@SETTINGS
@given(st.lists(datagrams(), min_size=1, max_size=6), st.booleans())
def test_lockstep_server_handle_never_crashes(dgrams: list[bytes], with_setup: bool) -> None:
    srv = LockstepServer(port=0)  # never started: handle() is the sans-socket entry point
    if with_setup:
        assert srv.handle(hil.encode_setup(new_codec(255, 190), {"v": 1}), ADDR)
    for d in dgrams:
        srv.handle(d, ADDR)
        srv.handle(d, ("127.0.0.1", 1))
    good = _good_step(srv)
    if good is not None:  # the session still steps after the garbage
        reply = srv.handle(good, ADDR)
        assert reply is not None


@SETTINGS
@given(st.lists(datagrams(), min_size=1, max_size=6), st.booleans())
def test_sitl_client_decode_never_crashes(dgrams: list[bytes], exact: bool) -> None:
    codec = new_codec(1, 1)
    for d in dgrams:
        hil.decode(codec, d, exact=exact)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(datagrams(), min_size=1, max_size=4), st.booleans())
def test_sitl_client_receive_path_only_raises_link_error(dgrams: list[bytes], exact: bool) -> None:
    t = SitlTransport("sitl://127.0.0.1:9", exact="1" if exact else "0")
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    try:
        a.setblocking(False)  # as the transport's own socket
        t._sock = a
        for d in dgrams:
            if d:
                b.send(d[:60000])
            try:
                t._receive(time.monotonic() + 0.002, after_us=None)
            except LinkError as exc:
                assert "SITL says" in str(exc)
    finally:
        t._sock = None
        a.close()
        b.close()
