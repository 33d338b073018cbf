"""GcsFace against bytes from a second pymavlink dialect instance playing the ground station (no sockets)."""

from __future__ import annotations

import math
import os
import random

import pytest
from pymavlink.dialects.v20 import common as m

from flightctl.gcs import (
    Arm,
    GcsFace,
    Kill,
    Land,
    ParamSet,
    ParamSpec,
    SetMode,
    SetPosition,
    Takeoff,
    Telemetry,
)
from protocols.mavlink import (
    MODE_NAMES,
    Px4AutoSub,
    Px4Main,
    decode_custom_mode,
    encode_custom_mode,
    euler_to_quaternion,
    local_ned_to_global,
    mode_from_name,
    ned_to_paper_attitude,
    ned_to_paper_vector,
    new_codec,
    paper_to_ned_attitude,
    paper_to_ned_vector,
    parse_datagram,
)

GCS_ADDR = ("127.0.0.1", 14550)
OTHER_ADDR = ("127.0.0.1", 14551)
HOME = (48.8566, 2.3522, 35.0)
PARAMS = {
    "FUZZY_GAIN": ParamSpec(1.0, 0.0, 5.0),
    "MPC_X_N": ParamSpec(10, 2, 50, integer=True),
    "MPC_X_Q": ParamSpec(1.0, 0.0, 100.0),
    "COM_OF_LOSS_T": ParamSpec(1.0, 0.1, 60.0),
    "COM_DL_LOSS_T": ParamSpec(10.0, 1.0, 120.0),
    "NAV_DLL_ACT": ParamSpec(0, 0, 3, integer=True),
}


def tel(**kw: object) -> Telemetry:
    base: dict[str, object] = {"t_us": 0, "home": HOME}
    base.update(kw)
    return Telemetry(**base)  # type: ignore[arg-type]


ARMED = {"armed": True}
HOVER = {"armed": True, "flight_state": "HOVERING", "landed": False, "position": (0.0, 0.0, 1.0)}


class Gcs:
    """A ground station: its own dialect instance, wired to a face by hand."""

    def __init__(self, face: GcsFace, sysid: int = 255, compid: int = 190, addr: tuple[str, int] = GCS_ADDR):
        self.face = face
        self.mav = new_codec(sysid, compid)
        self.addr = addr
        self.sysid, self.compid = sysid, compid

    def send(self, msg: m.MAVLink_message, now_us: int) -> None:
        self.face.receive(msg.pack(self.mav), now_us, self.addr)

    def command(self, cmd: int, *params: float, now_us: int = 0, target: tuple[int, int] = (1, 1),
                confirmation: int = 0) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.send(self.mav.command_long_encode(target[0], target[1], cmd, confirmation, *p), now_us)

    def decode(self, out: list[tuple[bytes, object]]) -> list[tuple[m.MAVLink_message, object]]:
        res: list[tuple[m.MAVLink_message, object]] = []
        for data, addr in out:
            msgs, bad = parse_datagram(self.mav, data)
            assert bad == 0
            res.extend((msg, addr) for msg in msgs)
        return res

    def tick(self, now_us: int, telemetry: Telemetry) -> list[tuple[m.MAVLink_message, object]]:
        return self.decode(self.face.tick(now_us, telemetry))


def of_type(msgs: list[tuple[m.MAVLink_message, object]], name: str) -> list[tuple[m.MAVLink_message, object]]:
    return [(msg, a) for msg, a in msgs if msg.get_type() == name]


def requests(face: GcsFace) -> list[object]:
    out: list[object] = []
    while (r := face.next_request()) is not None:
        out.append(r)
    return out


@pytest.fixture
def face() -> GcsFace:
    return GcsFace(dict(PARAMS))


@pytest.fixture
def gcs(face: GcsFace) -> Gcs:
    return Gcs(face)


# ------------------------------------------------------------------------------------- protocols.mavlink


def test_custom_mode_round_trip_px4_layout() -> None:
    assert encode_custom_mode(Px4Main.AUTO, Px4AutoSub.LOITER) == (4 << 16) | (3 << 24)
    assert encode_custom_mode(Px4Main.OFFBOARD) == 6 << 16
    for main in range(256):
        for sub in (0, 1, 6, 255):
            assert decode_custom_mode(encode_custom_mode(main, sub)) == (main, sub)
    for (main, sub), name in MODE_NAMES.items():
        assert mode_from_name(name) == (main, sub)
    with pytest.raises(ValueError):
        encode_custom_mode(256)


def test_ned_conversions() -> None:
    assert paper_to_ned_vector((1.0, 2.0, 3.0)) == (1.0, -2.0, -3.0)
    rnd = random.Random(4)
    for _ in range(100):
        v = (rnd.uniform(-9, 9), rnd.uniform(-9, 9), rnd.uniform(-9, 9))
        assert ned_to_paper_vector(paper_to_ned_vector(v)) == pytest.approx(v)
        a = (rnd.uniform(-1, 1), rnd.uniform(-1, 1), rnd.uniform(-3.1, 3.1))
        assert ned_to_paper_attitude(paper_to_ned_attitude(a)) == pytest.approx(a)
    # paper theta > 0 is nose down (moves +x): NED pitch < 0; phi > 0 moves left: NED roll < 0;
    # psi > 0 counter-clockwise: NED yaw < 0
    assert paper_to_ned_attitude((0.1, 0.2, 0.3)) == pytest.approx((-0.1, -0.2, -0.3))
    assert paper_to_ned_attitude((0.0, 0.0, math.pi))[2] == pytest.approx(-math.pi)
    w, x, y, z = euler_to_quaternion(0.0, 0.0, math.pi / 2)
    assert (w, x, y, z) == pytest.approx((math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)))
    lat, lon, alt = local_ned_to_global((111.32, 0.0, -2.0), HOME)
    assert lat - HOME[0] == pytest.approx(0.001, rel=1e-3) and lon == HOME[1] and alt == pytest.approx(37.0)
    lat, lon, _ = local_ned_to_global((0.0, 10.0, 0.0), HOME)
    assert lat == HOME[0] and lon > HOME[1]


def test_parse_datagram_never_raises_and_resets() -> None:
    mav = new_codec(255, 190)
    rnd = random.Random(1)
    good = mav.heartbeat_encode(6, 8, 0, 0, 0, 3).pack(mav)
    for _ in range(300):
        junk = bytes(rnd.randrange(256) for _ in range(rnd.randrange(1, 300)))
        parse_datagram(mav, junk)
        msgs, bad = parse_datagram(mav, good)  # garbage before must not swallow the next datagram
        assert [x.get_type() for x in msgs] == ["HEARTBEAT"] and bad == 0
    msgs, bad = parse_datagram(mav, b"\xfd\x30\x00")
    assert msgs == [] and bad == 1


# ------------------------------------------------------------------------------------------ heartbeat


def test_heartbeat_contents(face: GcsFace, gcs: Gcs) -> None:
    out = gcs.tick(0, tel())
    (hb, addr), = of_type(out, "HEARTBEAT")
    assert addr is None  # streams go to the default peer
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    assert hb.type == m.MAV_TYPE_QUADROTOR and hb.autopilot == m.MAV_AUTOPILOT_GENERIC
    assert hb.base_mode == m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert decode_custom_mode(hb.custom_mode) == (Px4Main.AUTO, Px4AutoSub.LOITER)
    assert hb.system_status == m.MAV_STATE_STANDBY
    assert hb.get_header().mlen > 0 and hb.get_msgbuf()[0] == 0xFD  # MAVLink 2

    cases = [
        (dict(armed=True, flight_state="TAKING_OFF", landed=False), (4, 2), m.MAV_STATE_ACTIVE),
        (dict(HOVER), (4, 3), m.MAV_STATE_ACTIVE),
        (dict(HOVER, flight_state="MISSION"), (4, 4), m.MAV_STATE_ACTIVE),
        (dict(HOVER, flight_state="LANDING"), (4, 6), m.MAV_STATE_ACTIVE),
        (dict(HOVER, flight_state="EMERGENCY"), (4, 6), m.MAV_STATE_EMERGENCY),
        (dict(HOVER, offboard=True), (6, 0), m.MAV_STATE_ACTIVE),
    ]
    t = 0
    for kw, mode, status in cases:
        t += 1_000_000
        (hb, _), = of_type(gcs.tick(t, tel(**kw)), "HEARTBEAT")
        assert decode_custom_mode(hb.custom_mode) == mode, kw
        assert hb.system_status == status
        assert hb.base_mode & m.MAV_MODE_FLAG_SAFETY_ARMED


def test_stream_rates_and_set_message_interval(face: GcsFace, gcs: Gcs) -> None:
    counts: dict[str, int] = {}
    for k in range(100):  # 2 s at 50 Hz
        for msg, _ in gcs.tick(k * 20_000, tel(**HOVER, setpoint=(1.0, 0.0, 1.0))):
            counts[msg.get_type()] = counts.get(msg.get_type(), 0) + 1
    assert counts["HEARTBEAT"] == 2
    assert counts["ATTITUDE"] == 40 and counts["LOCAL_POSITION_NED"] == 40
    assert counts["SYS_STATUS"] == 4 and counts["EXTENDED_SYS_STATE"] == 2
    assert counts["GLOBAL_POSITION_INT"] == 20 and counts["POSITION_TARGET_LOCAL_NED"] == 20
    assert counts["BATTERY_STATUS"] == 2 and counts["HOME_POSITION"] == 1
    assert "AUTOPILOT_VERSION" not in counts

    t0 = 2_000_000
    gcs.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, m.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 100_000, now_us=t0)
    gcs.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, m.MAVLINK_MSG_ID_ATTITUDE, -1, now_us=t0)
    gcs.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 100_000, now_us=t0)
    gcs.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, m.MAVLINK_MSG_ID_ATTITUDE, -5, now_us=t0)
    out = gcs.tick(t0, tel(**HOVER))
    assert [a.result for a, _ in of_type(out, "COMMAND_ACK")] == [
        m.MAV_RESULT_ACCEPTED, m.MAV_RESULT_ACCEPTED, m.MAV_RESULT_UNSUPPORTED, m.MAV_RESULT_DENIED,
    ]
    counts = {}
    for k in range(1, 51):
        for msg, _ in gcs.tick(t0 + k * 20_000, tel(**HOVER)):
            counts[msg.get_type()] = counts.get(msg.get_type(), 0) + 1
    assert counts["EXTENDED_SYS_STATE"] == 10 and "ATTITUDE" not in counts
    gcs.command(m.MAV_CMD_GET_MESSAGE_INTERVAL, m.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, now_us=t0 + 2_000_000)
    out = gcs.tick(t0 + 2_000_000, tel(**HOVER))
    (mi, _), = of_type(out, "MESSAGE_INTERVAL")
    assert mi.interval_us == 100_000


def test_telemetry_streams_are_ned(face: GcsFace, gcs: Gcs) -> None:
    t = tel(**dict(HOVER, position=(1.0, 2.0, 1.5), velocity=(0.5, -0.25, 0.1), attitude=(0.1, 0.2, 0.3)),
            battery_pct=55.0, battery_v=11.1, load_pct=42.0)
    out = gcs.tick(0, t)
    (lp, _), = of_type(out, "LOCAL_POSITION_NED")
    assert (lp.x, lp.y, lp.z) == pytest.approx((1.0, -2.0, -1.5))
    assert (lp.vx, lp.vy, lp.vz) == pytest.approx((0.5, 0.25, -0.1))
    (att, _), = of_type(out, "ATTITUDE")
    assert (att.roll, att.pitch, att.yaw) == pytest.approx((-0.1, -0.2, -0.3))
    (gp, _), = of_type(out, "GLOBAL_POSITION_INT")
    assert gp.relative_alt == 1500 and gp.alt == 36500
    assert gp.lat > HOME[0] * 1e7 and gp.lon < HOME[1] * 1e7  # north and west (y left = west)
    (home, _), = of_type(out, "HOME_POSITION")
    assert (home.latitude, home.longitude, home.altitude) == (488566000, 23522000, 35000)
    (ss, _), = of_type(out, "SYS_STATUS")
    assert ss.load == 420 and ss.voltage_battery == 11100 and ss.battery_remaining == 55
    assert ss.onboard_control_sensors_health & m.MAV_SYS_STATUS_PREARM_CHECK
    (bs, _), = of_type(out, "BATTERY_STATUS")
    assert bs.voltages[0] == 11100 and bs.battery_remaining == 55
    (es, _), = of_type(out, "EXTENDED_SYS_STATE")
    assert es.landed_state == m.MAV_LANDED_STATE_IN_AIR
    out = gcs.tick(5_000_000, tel(can_arm=False))
    (ss, _), = of_type(out, "SYS_STATUS")
    assert not ss.onboard_control_sensors_health & m.MAV_SYS_STATUS_PREARM_CHECK
    (es, _), = of_type(out, "EXTENDED_SYS_STATE")
    assert es.landed_state == m.MAV_LANDED_STATE_ON_GROUND


# ------------------------------------------------------------------------------------------- commands


@pytest.mark.parametrize(
    ("cmd", "params", "telemetry", "result", "expected"),
    [
        (m.MAV_CMD_COMPONENT_ARM_DISARM, (1,), {}, m.MAV_RESULT_ACCEPTED, Arm(True)),
        (m.MAV_CMD_COMPONENT_ARM_DISARM, (1, 21196), {}, m.MAV_RESULT_ACCEPTED, Arm(True)),
        (m.MAV_CMD_COMPONENT_ARM_DISARM, (1,), {"can_arm": False}, m.MAV_RESULT_DENIED, None),
        (m.MAV_CMD_COMPONENT_ARM_DISARM, (0,), ARMED, m.MAV_RESULT_ACCEPTED, Arm(False)),
        (m.MAV_CMD_COMPONENT_ARM_DISARM, (0,), HOVER, m.MAV_RESULT_DENIED, None),
        (m.MAV_CMD_COMPONENT_ARM_DISARM, (0, 21196), HOVER, m.MAV_RESULT_ACCEPTED,
         Kill("the ground station (force disarm)")),
        (m.MAV_CMD_COMPONENT_ARM_DISARM, (0, 21196), ARMED, m.MAV_RESULT_ACCEPTED, Arm(False, force=True)),
        (m.MAV_CMD_DO_FLIGHTTERMINATION, (1,), HOVER, m.MAV_RESULT_ACCEPTED,
         Kill("the ground station (flight termination)")),
        (m.MAV_CMD_DO_FLIGHTTERMINATION, (0,), HOVER, m.MAV_RESULT_FAILED, None),
        (m.MAV_CMD_COMPONENT_ARM_DISARM, (3,), {}, m.MAV_RESULT_DENIED, None),
        (m.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, 1.5), ARMED, m.MAV_RESULT_ACCEPTED, Takeoff(1.5)),
        (m.MAV_CMD_NAV_TAKEOFF, (math.nan,) * 7, ARMED, m.MAV_RESULT_ACCEPTED, Takeoff(None)),
        (m.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, 3.0), ARMED, m.MAV_RESULT_ACCEPTED, Takeoff(3.0)),
        (m.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, 1.5), {}, m.MAV_RESULT_DENIED, None),
        (m.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, 0.2), ARMED, m.MAV_RESULT_DENIED, None),
        (m.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, 3.5), ARMED, m.MAV_RESULT_DENIED, None),
        (m.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, 1.5), HOVER, m.MAV_RESULT_DENIED, None),
        (m.MAV_CMD_NAV_LAND, (0, 0, 0, math.nan), HOVER, m.MAV_RESULT_ACCEPTED, Land()),
        (m.MAV_CMD_DO_SET_MODE, (1, 4, 3), HOVER, m.MAV_RESULT_ACCEPTED, SetMode(4, 3)),
        (m.MAV_CMD_DO_SET_MODE, (129, 3, 0), HOVER, m.MAV_RESULT_ACCEPTED, SetMode(3, 0)),
        (m.MAV_CMD_DO_SET_MODE, (1, 4, 6), HOVER, m.MAV_RESULT_ACCEPTED, SetMode(4, 6)),
        (m.MAV_CMD_DO_SET_MODE, (1, 4, 4), HOVER, m.MAV_RESULT_DENIED, None),  # no mission loaded
        (m.MAV_CMD_DO_SET_MODE, (1, 4, 4), dict(HOVER, mission_loaded=True), m.MAV_RESULT_ACCEPTED, SetMode(4, 4)),
        (m.MAV_CMD_DO_SET_MODE, (1, 6, 0), HOVER, m.MAV_RESULT_DENIED, None),  # no setpoint stream
        (m.MAV_CMD_DO_SET_MODE, (1, 1, 0), HOVER, m.MAV_RESULT_DENIED, None),  # MANUAL
        (m.MAV_CMD_DO_SET_MODE, (0, 4, 3), HOVER, m.MAV_RESULT_DENIED, None),  # no custom flag
        (m.MAV_CMD_DO_SET_MODE, (1, 4, 2), {}, m.MAV_RESULT_DENIED, None),  # takeoff while disarmed
        (m.MAV_CMD_DO_REPOSITION, (), HOVER, m.MAV_RESULT_UNSUPPORTED, None),
        (m.MAV_CMD_PREFLIGHT_CALIBRATION, (), {}, m.MAV_RESULT_UNSUPPORTED, None),
        (m.MAV_CMD_REQUEST_MESSAGE, (m.MAVLINK_MSG_ID_GPS_RAW_INT,), {}, m.MAV_RESULT_UNSUPPORTED, None),
        (m.MAV_CMD_SET_MESSAGE_INTERVAL, (245, 1e6), {}, m.MAV_RESULT_ACCEPTED, None),
        (m.MAV_CMD_GET_HOME_POSITION, (), {}, m.MAV_RESULT_ACCEPTED, None),
        (12345, (), {}, m.MAV_RESULT_UNSUPPORTED, None),
    ],
)
def test_every_command_acked_to_sender_in_one_tick(
    face: GcsFace, cmd: int, params: tuple[float, ...], telemetry: dict, result: int, expected: object
) -> None:
    gcs = Gcs(face, sysid=245, compid=190, addr=OTHER_ADDR)  # MAVSDK's identity
    face.tick(0, tel(**telemetry))
    gcs.command(cmd, *params, now_us=10_000)
    out = gcs.tick(20_000, tel(**telemetry))
    acks = of_type(out, "COMMAND_ACK")
    assert len(acks) == 1
    ack, addr = acks[0]
    assert (ack.command, ack.result) == (cmd, result)
    assert (ack.target_system, ack.target_component) == (245, 190) and addr == OTHER_ADDR
    assert requests(face) == ([expected] if expected is not None else [])


def test_command_int_and_broadcast_target(face: GcsFace, gcs: Gcs) -> None:
    face.tick(0, tel(**ARMED))
    frame = m.MAV_FRAME_GLOBAL
    gcs.send(gcs.mav.command_int_encode(1, 1, frame, m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 0, HOME[2] + 2), 1)
    out = gcs.tick(10, tel(**ARMED))
    assert [a.result for a, _ in of_type(out, "COMMAND_ACK")] == [m.MAV_RESULT_ACCEPTED]
    (req,) = requests(face)
    assert isinstance(req, Takeoff) and req.altitude == pytest.approx(2.0)
    gcs.command(m.MAV_CMD_NAV_LAND, target=(0, 0), now_us=20)  # broadcast: ours
    gcs.command(m.MAV_CMD_NAV_LAND, target=(2, 1), now_us=20)  # another vehicle: not ours
    gcs.command(m.MAV_CMD_NAV_LAND, target=(1, 100), now_us=20)  # another component: not ours
    out = gcs.tick(30, tel(**HOVER))
    assert len(of_type(out, "COMMAND_ACK")) == 1 and requests(face) == [Land()]


def test_retries_are_idempotent(face: GcsFace, gcs: Gcs) -> None:
    face.tick(0, tel())
    for k in range(3):  # resent after 0.5 s when the ACK was lost, the confirmation counting the resends
        gcs.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1, now_us=k * 500_000, confirmation=k)
        out = gcs.tick(k * 500_000 + 1000, tel())
        assert [a.result for a, _ in of_type(out, "COMMAND_ACK")] == [m.MAV_RESULT_ACCEPTED]
    assert requests(face) == [Arm(True)]
    assert face.counters.retries == 2
    # a different command in between: the next arm is a new command
    gcs.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 0, now_us=1_600_000)
    gcs.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1, now_us=1_700_000)
    gcs.tick(1_800_000, tel())
    assert requests(face) == [Arm(False), Arm(True)]


def test_a_first_transmission_is_judged_again_not_answered_from_the_last(face: GcsFace, gcs: Gcs) -> None:
    # COMMAND_LONG.confirmation 0 is a first transmission: an arm denied by the pre-arm checks, then the same
    # arm sent anew once they pass, is judged again (a resend, confirmation > 0, gets the first answer)
    face.tick(0, tel(can_arm=False))
    gcs.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1, now_us=10_000)
    out = gcs.tick(20_000, tel(can_arm=False))
    assert [a.result for a, _ in of_type(out, "COMMAND_ACK")] == [m.MAV_RESULT_DENIED]
    gcs.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1, now_us=300_000, confirmation=1)  # a resend of it
    out = gcs.tick(310_000, tel())
    assert [a.result for a, _ in of_type(out, "COMMAND_ACK")] == [m.MAV_RESULT_DENIED]
    gcs.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1, now_us=600_000)  # a new one
    out = gcs.tick(610_000, tel())
    assert [a.result for a, _ in of_type(out, "COMMAND_ACK")] == [m.MAV_RESULT_ACCEPTED]
    assert requests(face) == [Arm(True)]


def test_request_message_answers(face: GcsFace, gcs: Gcs) -> None:
    face.tick(0, tel())
    gcs.command(m.MAV_CMD_REQUEST_MESSAGE, m.MAVLINK_MSG_ID_AUTOPILOT_VERSION, now_us=1)
    gcs.command(m.MAV_CMD_REQUEST_MESSAGE, m.MAVLINK_MSG_ID_HOME_POSITION, now_us=1)
    gcs.command(m.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1, now_us=1)
    out = gcs.tick(10, tel())
    assert [msg.get_type() for msg, _ in out] == [
        "COMMAND_ACK", "AUTOPILOT_VERSION", "COMMAND_ACK", "HOME_POSITION", "COMMAND_ACK", "AUTOPILOT_VERSION",
    ]
    assert all(a == GCS_ADDR for _, a in out)
    av = out[1][0]
    caps = av.capabilities
    for bit in ("MAVLINK2", "PARAM_FLOAT", "COMMAND_INT", "SET_POSITION_TARGET_LOCAL_NED"):
        assert caps & getattr(m, "MAV_PROTOCOL_CAPABILITY_" + bit), bit
    assert not caps & m.MAV_PROTOCOL_CAPABILITY_FTP
    assert out[3][0].latitude == 488566000


def test_mission_ftp_timesync_ping(face: GcsFace, gcs: Gcs) -> None:
    face.tick(0, tel())
    for mt in (0, 1, 2):
        gcs.send(gcs.mav.mission_request_list_encode(1, 1, mt), 1)
    gcs.send(gcs.mav.mission_count_encode(1, 1, 3, 0), 1)  # an upload begins: item 0 is requested
    gcs.send(gcs.mav.mission_count_encode(1, 1, 3, 2), 1)  # no rally points: refused, never silently
    gcs.send(gcs.mav.mission_clear_all_encode(1, 1, 0), 1)
    gcs.send(gcs.mav.timesync_encode(0, 123456), 1)
    gcs.send(gcs.mav.ping_encode(777, 5, 0, 0), 1)
    ftp_req = bytes([1, 0, 0, 4]) + bytes(247)  # OpenFileRO
    gcs.send(gcs.mav.file_transfer_protocol_encode(0, 1, 1, list(ftp_req)), 1)
    out = gcs.tick(5_000, tel())
    counts = of_type(out, "MISSION_COUNT")
    assert [(c.count, c.mission_type, c.target_system, c.target_component) for c, _ in counts] == [
        (0, 0, 255, 190), (0, 1, 255, 190), (0, 2, 255, 190),
    ]
    (req, _), = of_type(out, "MISSION_REQUEST_INT")
    assert (req.seq, req.mission_type, req.target_system) == (0, 0, 255)
    acks = [(a.type, a.mission_type) for a, _ in of_type(out, "MISSION_ACK")]
    assert acks == [(m.MAV_MISSION_UNSUPPORTED, 2), (m.MAV_MISSION_ACCEPTED, 0)]
    assert not face.mission.uploading  # MISSION_CLEAR_ALL ended the upload
    (ts, _), = of_type(out, "TIMESYNC")
    assert ts.ts1 == 123456 and ts.tc1 == 1_000  # our clock at arrival, in ns
    (ping, _), = of_type(out, "PING")
    assert (ping.seq, ping.time_usec, ping.target_system) == (5, 777, 255)
    (ftp, addr), = of_type(out, "FILE_TRANSFER_PROTOCOL")
    assert addr == GCS_ADDR and ftp.payload[3] == 129 and ftp.payload[5] == 4  # NAK of OpenFileRO


# ------------------------------------------------------------------------------------------ parameters


def test_param_list_read(face: GcsFace, gcs: Gcs) -> None:
    face.tick(0, tel())
    gcs.send(gcs.mav.param_request_list_encode(1, 1), 1)
    out = gcs.tick(10, tel())
    values = of_type(out, "PARAM_VALUE")
    assert [v.param_id for v, _ in values] == list(PARAMS)
    assert {v.param_count for v, _ in values} == {len(PARAMS)}
    assert [v.param_index for v, _ in values] == list(range(len(PARAMS)))
    assert all(v.param_type == m.MAV_PARAM_TYPE_REAL32 and a == GCS_ADDR for v, a in values)
    gcs.send(gcs.mav.param_request_read_encode(1, 1, b"MPC_X_N", -1), 20)
    gcs.send(gcs.mav.param_request_read_encode(1, 1, b"", 0), 20)
    gcs.send(gcs.mav.param_request_read_encode(1, 1, b"NOPE", -1), 20)
    out = gcs.tick(30, tel())
    assert [(v.param_id, v.param_value, v.param_index) for v, _ in of_type(out, "PARAM_VALUE")] == [
        ("MPC_X_N", 10.0, 1), ("FUZZY_GAIN", 1.0, 0),
    ]
    assert any("NOPE" in s.text for s, _ in of_type(out, "STATUSTEXT"))


def test_param_set_with_range_check(face: GcsFace, gcs: Gcs) -> None:
    face.tick(0, tel())
    real32 = m.MAV_PARAM_TYPE_REAL32
    gcs.send(gcs.mav.param_set_encode(1, 1, b"FUZZY_GAIN", 2.5, real32), 1)
    out = gcs.tick(10, tel())
    (pv, addr), = of_type(out, "PARAM_VALUE")
    assert (pv.param_id, pv.param_value, addr) == ("FUZZY_GAIN", 2.5, GCS_ADDR)
    assert requests(face) == [ParamSet("FUZZY_GAIN", 2.5)] and face.param("FUZZY_GAIN") == 2.5

    for name, value in ((b"FUZZY_GAIN", 9.0), (b"FUZZY_GAIN", math.nan), (b"MPC_X_N", 1.0), (b"MPC_X_N", 10.5)):
        gcs.send(gcs.mav.param_set_encode(1, 1, name, value, real32), 20)
        out = gcs.tick(30, tel())
        (pv, _), = of_type(out, "PARAM_VALUE")
        assert pv.param_value == face.param(name.decode())  # unchanged, echoed
        assert of_type(out, "STATUSTEXT"), name
        assert requests(face) == []
    assert face.param("FUZZY_GAIN") == 2.5 and face.param("MPC_X_N") == 10

    gcs.send(gcs.mav.param_set_encode(1, 1, b"MPC_X_N", 20.0, real32), 40)
    gcs.send(gcs.mav.param_set_encode(1, 1, b"MPC_X_N", 20.0, real32), 40)  # a retry: no second request
    gcs.send(gcs.mav.param_set_encode(1, 1, b"COM_OF_LOSS_T", 0.1, real32), 40)  # float32(0.1) at the bound
    out = gcs.tick(50, tel())
    assert len(of_type(out, "PARAM_VALUE")) == 3
    assert requests(face) == [ParamSet("MPC_X_N", 20.0), ParamSet("COM_OF_LOSS_T", pytest.approx(0.1))]  # type: ignore[arg-type]

    face.update_param("FUZZY_GAIN", 1.25)
    (pv, addr), = of_type(gcs.tick(60, tel()), "PARAM_VALUE")
    assert pv.param_value == 1.25 and addr is None


# ------------------------------------------------------------------------------------------- setpoints


def sp(gcs: Gcs, x: float, y: float, z: float, mask: int = 0b1001_1111_1000, yaw: float = 0.0,
       frame: int = m.MAV_FRAME_LOCAL_NED) -> m.MAVLink_message:
    return gcs.mav.set_position_target_local_ned_encode(0, 1, 1, frame, mask, x, y, z, 9, 9, 9, 9, 9, 9, yaw, 9)


def test_set_position_target_frame_and_type_mask(face: GcsFace, gcs: Gcs) -> None:
    face.tick(0, tel(**HOVER))
    gcs.send(sp(gcs, 1.0, 2.0, -1.5, yaw=0.5), 1)  # north 1, east 2, up 1.5
    gcs.send(sp(gcs, 1.0, 2.0, -1.5, mask=0b1001_1111_1000 | (1 << 10)), 2)  # yaw ignored
    gcs.send(sp(gcs, 1.0, 2.0, -1.5, mask=0b1101_1100_0111), 3)  # velocity only: rejected
    gcs.send(sp(gcs, 1.0, 2.0, -1.5, frame=m.MAV_FRAME_BODY_NED), 4)  # unsupported frame
    gcs.send(sp(gcs, 1.0, 2.0, 1.0), 5)  # below ground
    gcs.send(sp(gcs, 1.0, 2.0, -10.0), 6)  # above max altitude
    gcs.send(sp(gcs, math.nan, 2.0, -1.0), 7)
    out = gcs.tick(10, tel(**HOVER))
    assert requests(face) == [SetPosition(1.0, -2.0, 1.5, -0.5), SetPosition(1.0, -2.0, 1.5, None)]
    assert face.counters.setpoints_rejected == 5
    assert of_type(out, "STATUSTEXT")  # reasons (rate limited)


def test_offboard_mode_needs_fresh_stream_and_goes_stale(face: GcsFace, gcs: Gcs) -> None:
    assert not face.offboard_stale(0) and not face.offboard_active(0)
    face.tick(0, tel(**HOVER))
    gcs.send(sp(gcs, 0.0, 0.0, -1.0), 100_000)
    gcs.command(m.MAV_CMD_DO_SET_MODE, 1, 6, 0, now_us=100_000)
    out = gcs.tick(100_000, tel(**HOVER))
    assert [a.result for a, _ in of_type(out, "COMMAND_ACK")] == [m.MAV_RESULT_ACCEPTED]
    assert requests(face)[-1] == SetMode(6, 0)
    t = 100_000
    for _ in range(10):  # 20 Hz stream keeps it fresh
        t += 50_000
        gcs.send(sp(gcs, 0.0, 0.0, -1.0), t)
        out = gcs.tick(t, tel(**HOVER))
        assert not face.offboard_stale(t)
    (hb, _), = of_type(gcs.tick(t + 900_000, tel(**HOVER)), "HEARTBEAT")
    assert decode_custom_mode(hb.custom_mode) == (6, 0)
    assert not face.offboard_stale(t + 1_000_000)
    assert face.offboard_stale(t + 1_000_001)
    (hb, _), = of_type(gcs.tick(t + 2_000_000, tel(**HOVER)), "HEARTBEAT")
    assert decode_custom_mode(hb.custom_mode) == (4, 3)  # fell back to hold; never OFFBOARD on a stale stream
    assert not face.offboard_selected
    face.reset_offboard()
    assert not face.offboard_stale(t + 5_000_000)


def test_offboard_on_the_ground_is_denied_and_never_shown(face: GcsFace, gcs: Gcs) -> None:
    # MAVSDK's offboard example on the ground: armed, a fresh stream, DO_SET_MODE OFFBOARD. The setpoints are
    # flown from a hover only, so the mode is DENIED (told why) and the HEARTBEAT never shows it
    on_ground = {"armed": True, "flight_state": "LANDED", "landed": True}
    face.tick(0, tel(**on_ground))
    t = 0
    for k in range(4):
        t = 100_000 + k * 50_000
        gcs.send(sp(gcs, 0.0, 0.0, -1.0), t)
    gcs.command(m.MAV_CMD_DO_SET_MODE, 1, 6, 0, now_us=t)
    out = gcs.tick(t, tel(**on_ground))
    assert [a.result for a, _ in of_type(out, "COMMAND_ACK")] == [m.MAV_RESULT_DENIED]
    assert [msg.text for msg, _ in of_type(out, "STATUSTEXT")] == ["Offboard denied: take off first"]
    for k in range(1, 30):
        gcs.send(sp(gcs, 0.0, 0.0, -1.0), t + k * 50_000)
        for hb, _ in of_type(gcs.tick(t + k * 50_000, tel(**on_ground)), "HEARTBEAT"):
            assert decode_custom_mode(hb.custom_mode) != (6, 0)


def test_offboard_timeout_follows_param(face: GcsFace, gcs: Gcs) -> None:
    face.tick(0, tel())
    gcs.send(gcs.mav.param_set_encode(1, 1, b"COM_OF_LOSS_T", 3.0, m.MAV_PARAM_TYPE_REAL32), 0)
    gcs.send(sp(gcs, 0.0, 0.0, -1.0), 0)
    gcs.tick(0, tel())
    assert not face.offboard_stale(2_900_000) and face.offboard_stale(3_000_001)


def test_default_gcs_ids_are_qgc_and_mavsdk() -> None:
    assert GcsFace().gcs_sysids == frozenset({255, 245})


def test_gcs_loss_keyed_to_gcs_sysid() -> None:
    face = GcsFace(gcs_sysid=255)
    gcs = Gcs(face, sysid=255, compid=190)
    other = Gcs(face, sysid=245, compid=190, addr=OTHER_ADDR)
    assert not face.gcs_lost(100_000_000)  # never seen: not lost
    gcs.send(gcs.mav.heartbeat_encode(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3), 1_000_000)
    assert face.gcs_seen
    for k in range(20):  # another client's heartbeats must not mask the loss
        other.send(other.mav.heartbeat_encode(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3), k * 1_000_000)
    assert not face.gcs_lost(11_000_000)
    assert face.gcs_lost(11_000_001)
    gcs.send(gcs.mav.heartbeat_encode(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3), 12_000_000)
    assert not face.gcs_lost(12_500_000)
    custom = GcsFace({"COM_DL_LOSS_T": ParamSpec(2.0, 1.0, 60.0)}, gcs_sysid=245)
    Gcs(custom, sysid=245).send(other.mav.heartbeat_encode(6, 8, 0, 0, 0, 3), 0)
    assert custom.gcs_lost(2_000_001) and not custom.gcs_lost(2_000_000)


# ------------------------------------------------------------------------------------------ STATUSTEXT


def test_statustext_queue_chunks_and_state_announcements(face: GcsFace, gcs: Gcs) -> None:
    face.tick(0, tel())
    face.statustext(4, "short")
    face.statustext(2, "x" * 120)
    out = gcs.tick(1, tel())
    texts = of_type(out, "STATUSTEXT")
    assert [(s.severity, s.text, s.id, s.chunk_seq) for s, _ in texts] == [
        (4, "short", 0, 0), (2, "x" * 50, 1, 0), (2, "x" * 50, 1, 1), (2, "x" * 20, 1, 2),
    ]
    assert all(a is None for _, a in texts)
    out = gcs.tick(2, tel(**ARMED))
    assert [s.text for s, _ in of_type(out, "STATUSTEXT")] == ["Armed"]
    out = gcs.tick(3, tel(**dict(ARMED, flight_state="TAKING_OFF", landed=False)))
    assert [s.text for s, _ in of_type(out, "STATUSTEXT")] == ["Flight state LANDED -> TAKING_OFF"]


def test_random_bytes_never_crash(face: GcsFace, gcs: Gcs) -> None:
    rnd = random.Random(7)
    frames = [
        gcs.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(gcs.mav),
        sp(gcs, 0, 0, -1).pack(gcs.mav),
        gcs.mav.param_set_encode(1, 1, b"FUZZY_GAIN", 1.0, 9).pack(gcs.mav),
    ]
    for k in range(500):
        if k % 3:
            data = os.urandom(rnd.randrange(0, 280))
        else:  # a valid frame with a flipped byte
            b = bytearray(rnd.choice(frames))
            b[rnd.randrange(len(b))] ^= 0xFF
            data = bytes(b)
        face.receive(data, k, GCS_ADDR)
        face.tick(k, tel())
    gcs.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1, now_us=10_000_000)
    out = gcs.tick(10_000_001, tel())
    assert [a.result for a, _ in of_type(out, "COMMAND_ACK")] == [m.MAV_RESULT_ACCEPTED]
