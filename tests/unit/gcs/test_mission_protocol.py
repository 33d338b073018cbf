"""The MAVLink mission protocol, sans-IO: every edge of upload and download, then through the face.

The ground station here is a real pymavlink codec (system 255, component 190); the protocol's
messages are packed and parsed back, so what is checked is what would go on the wire.
"""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as m

from flightctl.gcs.face import GcsFace, SetMode, Telemetry
from flightctl.gcs.mission_protocol import (
    Limits,
    MissionCleared,
    MissionItem,
    MissionProtocol,
    MissionSetCurrent,
    MissionUploaded,
    Rejected,
    convert,
    item_step,
    items_from_mission,
)
from flightctl.mission import load_mission
from flightctl.runtime.plan import PlanReference, StepKind
from protocols.mavlink import EARTH_RADIUS_M, local_ned_to_global, new_codec, parse_datagram

GCS = (255, 190)
ADDR = ("127.0.0.1", 14550)
HOME = (47.397742, 8.545594, 488.0)
MS = 1000


class Gcs:
    """A ground station talking to a MissionProtocol (or a GcsFace) through real MAVLink bytes."""

    def __init__(self) -> None:
        self.mav = new_codec(*GCS)
        self.rx = new_codec(254, 1)
        self.texts: list[str] = []
        self.proto = MissionProtocol(new_codec(1, 1), lambda sev, text: self.texts.append(text),
                                     retry_s=0.5, retries=3)

    def decode(self, out: list[tuple[object, object]]) -> list[m.MAVLink_message]:
        msgs: list[m.MAVLink_message] = []
        for msg, addr in out:
            assert addr == ADDR
            got, bad = parse_datagram(self.rx, msg.pack(self.proto._tx))  # type: ignore[attr-defined]
            assert bad == 0
            msgs.extend(got)
        return msgs

    def send(self, msg: m.MAVLink_message, now_us: int, flying: bool = False, src: tuple[int, int] = GCS,
             ) -> list[m.MAVLink_message]:
        (parsed,), _ = parse_datagram(new_codec(1, 1), msg.pack(self.mav))
        return self.decode(self.proto.receive(parsed, now_us, src, ADDR, HOME, flying_mission=flying))

    def tick(self, now_us: int) -> list[m.MAVLink_message]:
        return self.decode(self.proto.tick(now_us))


def local(seq: int, cmd: int, x: float, y: float, z: float, p1: float = 0.0, p2: float = 0.0, p4: float = math.nan,
          frame: int = m.MAV_FRAME_LOCAL_NED, mission_type: int = 0) -> m.MAVLink_mission_item_int_message:
    """A MISSION_ITEM_INT in a local frame (x, y [m] as MAVLink's 1e4 integers)."""
    return m.MAVLink_mission_item_int_message(1, 1, seq, frame, cmd, 0, 1, p1, p2, 0.0, p4, round(x * 1e4),
                                              round(y * 1e4), z, mission_type)


SQUARE = [
    local(0, m.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, -1.0),
    local(1, m.MAV_CMD_NAV_WAYPOINT, 1.0, 0.5, -1.2, p1=2.0, p2=0.2, p4=90.0),
    local(2, m.MAV_CMD_DO_CHANGE_SPEED, 0.0, 0.0, 0.0, p1=1.0, p2=0.4, frame=m.MAV_FRAME_MISSION),
    local(3, m.MAV_CMD_NAV_LAND, 1.0, 0.5, 0.0),
]


def upload(g: Gcs, items: list[m.MAVLink_message], t0: int = 0) -> list[m.MAVLink_message]:
    """A clean upload; returns everything the vehicle sent."""
    sent = g.send(g.mav.mission_count_encode(1, 1, len(items), 0), t0)
    for i, item in enumerate(items):
        assert sent[-1].get_type() == "MISSION_REQUEST_INT" and sent[-1].seq == i, sent
        sent = g.send(item, t0 + (i + 1) * 10 * MS)
    return sent


def test_upload_converts_every_item_and_acks() -> None:
    g = Gcs()
    (ack,) = upload(g, SQUARE)
    assert (ack.get_type(), ack.type, ack.target_system, ack.target_component) == ("MISSION_ACK", 0, 255, 190)
    (ev,) = g.proto.take_events()
    assert isinstance(ev, MissionUploaded) and len(ev.items) == 4
    take, wp, speed, land = ev.steps
    assert (take.kind, take.z, take.x) == (StepKind.TAKEOFF, pytest.approx(1.0), None)
    assert (wp.kind, wp.x, wp.y, wp.z) == (StepKind.WAYPOINT, pytest.approx(1.0), pytest.approx(-0.5),
                                            pytest.approx(1.2))  # NED east 0.5 -> paper y -0.5
    assert (wp.hold_s, wp.radius, wp.yaw) == (2.0, pytest.approx(0.2), pytest.approx(-math.pi / 2))
    assert (speed.kind, speed.speed) == (StepKind.SPEED, pytest.approx(0.4))
    assert (land.kind, land.x, land.y, land.z) == (StepKind.LAND, pytest.approx(1.0), pytest.approx(-0.5), None)
    assert g.texts == ["Mission uploaded: 4 items"]


def test_lost_request_is_sent_again_then_a_stalled_upload_is_cancelled() -> None:
    g = Gcs()
    upload(g, SQUARE)  # the mission in use
    g.proto.take_events()
    (req,) = g.send(g.mav.mission_count_encode(1, 1, 2, 0), 1_000 * MS)
    assert (req.get_type(), req.seq) == ("MISSION_REQUEST_INT", 0)
    assert g.tick(1_400 * MS) == []  # not yet
    (again,) = g.tick(1_501 * MS)  # the request (or its answer) was lost: asked again
    assert (again.get_type(), again.seq) == ("MISSION_REQUEST_INT", 0)
    (nxt,) = g.send(SQUARE[0], 1_600 * MS)  # answered: item 1 asked, retry count starts over
    assert nxt.seq == 1
    for k in range(1, 4):  # retries 3 times, 0.5 s apart
        (r,) = g.tick((1_600 + 500 * k + 1) * MS)
        assert (r.get_type(), r.seq) == ("MISSION_REQUEST_INT", 1)
    (ack,) = g.tick((1_600 + 2_000 + 2) * MS)
    assert (ack.get_type(), ack.type) == ("MISSION_ACK", m.MAV_MISSION_OPERATION_CANCELLED)
    assert "timed out waiting for item 1" in g.texts[-1]
    assert g.tick(10_000 * MS) == [] and not g.proto.uploading
    assert len(g.proto.items) == 4 and g.proto.take_events() == []  # nothing half-loaded
    assert g.proto.counters.requests_resent == 4 and g.proto.counters.uploads_cancelled == 1


def test_duplicate_and_out_of_order_items_are_ignored() -> None:
    g = Gcs()
    g.send(g.mav.mission_count_encode(1, 1, 3, 0), 0)
    assert [r.seq for r in g.send(SQUARE[0], 10 * MS)] == [1]
    assert g.send(SQUARE[0], 20 * MS) == []  # a duplicate (answer to a re-sent request)
    assert g.send(local(2, m.MAV_CMD_NAV_WAYPOINT, 0.0, 0.0, -1.0), 30 * MS) == []  # out of order
    assert [r.seq for r in g.send(SQUARE[1], 40 * MS)] == [2]
    (ack,) = g.send(local(2, m.MAV_CMD_NAV_LAND, 1.0, 0.5, 0.0), 50 * MS)
    assert ack.type == m.MAV_MISSION_ACCEPTED
    assert g.proto.counters.duplicates == 2
    assert [i.command for i in g.proto.items] == [22, 16, 21]


def test_lost_final_ack_is_answered_again() -> None:
    g = Gcs()
    upload(g, SQUARE)
    (ack,) = g.send(SQUARE[-1], 100 * MS)  # the ground station did not get the ACK: sends the last item again
    assert (ack.get_type(), ack.type) == ("MISSION_ACK", m.MAV_MISSION_ACCEPTED)
    assert g.send(SQUARE[-1], 5_000 * MS) == []  # long after: ignored
    assert len(g.proto.take_events()) == 1  # loaded once


@pytest.mark.parametrize(("item", "result", "why"), [
    (local(1, m.MAV_CMD_NAV_WAYPOINT, 4.5, 0.0, -1.0), m.MAV_MISSION_INVALID_PARAM5_X, "x 4.50 m outside [-3, 3]"),
    (local(1, m.MAV_CMD_NAV_WAYPOINT, 0.0, 3.2, -1.0), m.MAV_MISSION_INVALID_PARAM6_Y, "y -3.20 m outside"),
    (local(1, m.MAV_CMD_NAV_WAYPOINT, 0.0, 0.0, -3.5), m.MAV_MISSION_INVALID_PARAM7, "z 3.50 m outside [0.2, 3]"),
    (local(1, m.MAV_CMD_NAV_WAYPOINT, 0.0, 0.0, math.nan), m.MAV_MISSION_INVALID_PARAM7, "z not finite"),
    (local(1, m.MAV_CMD_NAV_WAYPOINT, 0.0, 0.0, -1.0, p1=-1.0), m.MAV_MISSION_INVALID_PARAM1, "hold time -1"),
    (local(1, m.MAV_CMD_DO_CHANGE_SPEED, 0, 0, 0, p2=-3.0), m.MAV_MISSION_INVALID_PARAM2, "speed -3 m/s"),
    (local(1, m.MAV_CMD_DO_SET_SERVO, 0.0, 0.0, 0.0), m.MAV_MISSION_UNSUPPORTED, "command 183 not supported"),
    (local(1, m.MAV_CMD_NAV_WAYPOINT, 0.0, 0.0, -1.0, frame=m.MAV_FRAME_BODY_FRD), m.MAV_MISSION_UNSUPPORTED_FRAME,
     "frame 12 not supported"),
])
def test_a_bad_item_rejects_the_whole_upload(item: m.MAVLink_message, result: int, why: str) -> None:
    g = Gcs()
    upload(g, SQUARE)
    g.proto.take_events()
    before = g.proto.items
    g.send(g.mav.mission_count_encode(1, 1, 3, 0), 1_000 * MS)
    g.send(SQUARE[0], 1_010 * MS)
    (ack,) = g.send(item, 1_020 * MS)
    assert (ack.get_type(), ack.type) == ("MISSION_ACK", result)
    assert g.texts[-1].startswith("Mission item 1: ") and why in g.texts[-1], g.texts[-1]
    assert g.proto.items == before and g.proto.take_events() == []  # nothing half-loaded
    assert g.send(SQUARE[1], 1_030 * MS) == [] and g.tick(5_000 * MS) == []  # the upload is over


def test_upload_and_clear_refused_while_flying_a_mission() -> None:
    g = Gcs()
    upload(g, SQUARE)
    g.proto.take_events()
    (ack,) = g.send(g.mav.mission_count_encode(1, 1, 2, 0), 0, flying=True)
    assert ack.type == m.MAV_MISSION_DENIED and "flying a mission" in g.texts[-1]
    (ack,) = g.send(g.mav.mission_clear_all_encode(1, 1, 0), 0, flying=True)
    assert ack.type == m.MAV_MISSION_DENIED
    assert len(g.proto.items) == 4 and g.proto.take_events() == []
    # paused (hovering): the new mission replaces the old one
    (ack,) = upload(g, SQUARE[:1], t0=MS)
    assert ack.type == m.MAV_MISSION_ACCEPTED and len(g.proto.items) == 1


def test_rally_uploads_are_refused_never_silently() -> None:
    g = Gcs()  # (FENCE uploads: test_mission_protocol_fence.py)
    mt = m.MAV_MISSION_TYPE_RALLY
    (ack,) = g.send(g.mav.mission_count_encode(1, 1, 4, mt), 0)
    assert (ack.type, ack.mission_type) == (m.MAV_MISSION_UNSUPPORTED, mt)
    (ack,) = g.send(g.mav.mission_count_encode(1, 1, 0, mt), 0)
    assert (ack.type, ack.mission_type) == (m.MAV_MISSION_ACCEPTED, mt)
    (count,) = g.send(g.mav.mission_request_list_encode(1, 1, mt), 0)
    assert (count.count, count.mission_type) == (0, mt)
    assert g.texts == ["Rally upload refused: not supported (no rally points)"]


def test_another_sender_is_denied_and_too_many_items_no_space() -> None:
    g = Gcs()
    g.send(g.mav.mission_count_encode(1, 1, 2, 0), 0)
    (ack,) = g.send(g.mav.mission_count_encode(1, 1, 2, 0), MS, src=(250, 1))
    assert ack.type == m.MAV_MISSION_DENIED and ack.target_system == 250
    assert g.proto.uploading
    g.send(g.mav.mission_ack_encode(1, 1, m.MAV_MISSION_OPERATION_CANCELLED, 0), 2 * MS)  # the GCS gives up
    assert not g.proto.uploading
    (ack,) = g.send(g.mav.mission_count_encode(1, 1, 65, 0), 3 * MS)
    assert ack.type == m.MAV_MISSION_NO_SPACE


def test_download_round_trip_int_and_float() -> None:
    g = Gcs()
    upload(g, SQUARE)
    (count,) = g.send(g.mav.mission_request_list_encode(1, 1, 0), 0)
    assert (count.count, count.target_system) == (4, 255)
    for sent in SQUARE:
        (got,) = g.send(g.mav.mission_request_int_encode(1, 1, sent.seq, 0), 0)
        assert got.get_type() == "MISSION_ITEM_INT"
        for f in ("seq", "frame", "command", "x", "y", "autocontinue"):
            assert getattr(got, f) == getattr(sent, f), f
        for f in ("param1", "param2", "param4", "z"):
            a, b = getattr(got, f), getattr(sent, f)
            assert (math.isnan(a) and math.isnan(b)) or a == pytest.approx(b), f
        assert got.current == (sent.seq == 0)
    (flt,) = g.send(g.mav.mission_request_encode(1, 1, 1, 0), 0)  # the float form (MAVProxy, older GCSs)
    assert flt.get_type() == "MISSION_ITEM" and (flt.x, flt.y) == (pytest.approx(1.0), pytest.approx(0.5))
    (bad,) = g.send(g.mav.mission_request_int_encode(1, 1, 4, 0), 0)
    assert (bad.get_type(), bad.type) == ("MISSION_ACK", m.MAV_MISSION_INVALID_SEQUENCE)
    assert g.send(g.mav.mission_ack_encode(1, 1, 0, 0), 0) == []  # the closing ACK is taken silently


def test_float_items_and_the_global_frame_around_home() -> None:
    g = Gcs()
    lat, lon, _ = local_ned_to_global((1.5, -0.8, 0.0), HOME)  # 1.5 m north, 0.8 m west
    items = [
        m.MAVLink_mission_item_message(1, 1, 0, m.MAV_FRAME_GLOBAL_RELATIVE_ALT, m.MAV_CMD_NAV_WAYPOINT, 1, 1,
                                       0, 0, 0, math.nan, lat, lon, 1.5, 0),
        m.MAVLink_mission_item_int_message(1, 1, 1, m.MAV_FRAME_GLOBAL_INT, m.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0,
                                           math.nan, round(lat * 1e7), round(lon * 1e7), HOME[2] + 2.0, 0),
        local(2, m.MAV_CMD_NAV_WAYPOINT, 0.5, 1.0, 2.0, frame=m.MAV_FRAME_LOCAL_ENU),  # east 0.5, north 1, up 2
        m.MAVLink_mission_item_int_message(1, 1, 3, m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, m.MAV_CMD_NAV_LAND, 0, 1,
                                           0, 0, 0, math.nan, 0, 0, 0.0, 0),  # lat, lon 0: land here
    ]
    (ack,) = upload(g, items)
    assert ack.type == m.MAV_MISSION_ACCEPTED
    (ev,) = g.proto.take_events()
    a, b, c, land = ev.steps
    # MISSION_ITEM carries degrees as float32: about 0.4 m of resolution here (MISSION_ITEM_INT: 1 cm)
    assert (a.x, a.y, a.z) == (pytest.approx(1.5, abs=0.5), pytest.approx(0.8, abs=0.5), pytest.approx(1.5))
    assert (b.x, b.y, b.z) == (pytest.approx(1.5, abs=0.01), pytest.approx(0.8, abs=0.01), pytest.approx(2.0))
    assert (c.x, c.y, c.z) == (pytest.approx(1.0), pytest.approx(-0.5), pytest.approx(2.0))
    assert (land.kind, land.x, land.y) == (StepKind.LAND, None, None)
    far = MissionItem(0, m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, m.MAV_CMD_NAV_WAYPOINT,
                      x=HOME[0] + math.degrees(5.0 / EARTH_RADIUS_M), y=HOME[1], z=1.0)
    rej = item_step(far, HOME)
    assert isinstance(rej, Rejected) and rej.result == m.MAV_MISSION_INVALID_PARAM5_X


def test_condition_yaw_rtl_and_loiter() -> None:
    items = [MissionItem(0, m.MAV_FRAME_MISSION, m.MAV_CMD_CONDITION_YAW, param1=90.0),
             MissionItem(1, m.MAV_FRAME_MISSION, m.MAV_CMD_CONDITION_YAW, param1=30.0, param3=-1.0, param4=1.0),
             MissionItem(2, m.MAV_FRAME_LOCAL_NED, m.MAV_CMD_NAV_LOITER_TIME, param1=3.0, x=0.5, z=-1.0),
             MissionItem(3, m.MAV_FRAME_MISSION, m.MAV_CMD_NAV_RETURN_TO_LAUNCH)]
    steps = convert(items, HOME)
    assert not isinstance(steps, Rejected)
    yaw_abs, yaw_rel, loiter, rtl = steps
    assert (yaw_abs.yaw, yaw_abs.relative) == (pytest.approx(-math.pi / 2), False)  # 90 deg clockwise
    assert (yaw_rel.yaw, yaw_rel.relative) == (pytest.approx(math.radians(30.0)), True)  # 30 deg counter-clockwise
    assert (loiter.kind, loiter.hold_s, loiter.x) == (StepKind.LOITER, 3.0, 0.5)
    assert rtl.kind is StepKind.RTL
    bad = MissionItem(0, m.MAV_FRAME_LOCAL_NED, m.MAV_CMD_NAV_LOITER_TIME, param1=math.nan, z=-1.0)
    assert isinstance(item_step(bad, HOME), Rejected)
    assert isinstance(item_step(MissionItem(0, 1, 16, z=-1.0), HOME, Limits(z_min=1.5)), Rejected)


def test_clear_and_set_current() -> None:
    g = Gcs()
    upload(g, SQUARE)
    g.proto.take_events()
    assert g.send(g.mav.mission_set_current_encode(1, 1, 2), 0) == []
    assert g.proto.take_events() == [MissionSetCurrent(2)] and g.proto.current == 2
    g.send(g.mav.mission_set_current_encode(1, 1, 9), 0)
    assert g.proto.take_events() == [] and "Set current item 9 refused" in g.texts[-1]
    (ack,) = g.send(g.mav.mission_clear_all_encode(1, 1, 0), 0)
    assert ack.type == m.MAV_MISSION_ACCEPTED and g.proto.items == ()
    assert g.proto.take_events() == [MissionCleared()]


def test_a_toml_mission_is_offered_for_download() -> None:
    sq = load_mission("square")
    items = items_from_mission(sq, 1.0)
    assert [i.command for i in items] == [22] + [16] * len(sq.legs) + [21]
    g = Gcs()
    g.proto.load(items, HOME)
    (count,) = g.send(g.mav.mission_request_list_encode(1, 1, 0), 0)
    assert count.count == len(items)
    (first_wp,) = g.send(g.mav.mission_request_int_encode(1, 1, 1, 0), 0)
    leg = sq.legs[0]
    assert (first_wp.x, first_wp.y, first_wp.z) == (round(leg.x * 1e4), round(-leg.y * 1e4), pytest.approx(-leg.z))
    assert first_wp.param1 == pytest.approx(leg.hold_s)
    plan = convert(items, HOME)
    assert not isinstance(plan, Rejected) and plan[1].x == pytest.approx(leg.x)


# ---- through the face -------------------------------------------------------------------------------


def tel(**kw: object) -> Telemetry:
    base: dict[str, object] = dict(t_us=0, flight_state="HOVERING", armed=True, position=(0.0, 0.0, 1.0),
                                   landed=False, home=HOME)
    base.update(kw)
    return Telemetry(**base)  # type: ignore[arg-type]


def face_io(face: GcsFace, mav: object, msgs: list[m.MAVLink_message], now_us: int, t: Telemetry,
            ) -> list[m.MAVLink_message]:
    for msg in msgs:
        face.receive(msg.pack(mav), now_us, ADDR)
    rx = new_codec(254, 1)
    out: list[m.MAVLink_message] = []
    for data, _ in face.tick(now_us, t):
        out.extend(parse_datagram(rx, data)[0])
    return out


def test_face_upload_start_set_current_and_progress() -> None:
    face = GcsFace(mission_retry_s=0.5)
    mav = new_codec(*GCS)
    t = tel()
    face_io(face, mav, [mav.mission_count_encode(1, 1, len(SQUARE), 0)], 0, t)
    for i, item in enumerate(SQUARE):
        out = face_io(face, mav, [item], (i + 1) * 10 * MS, t)
    assert [x.type for x in out if x.get_type() == "MISSION_ACK"] == [m.MAV_MISSION_ACCEPTED]
    reqs = []
    while (r := face.next_request()) is not None:
        reqs.append(r)
    assert [type(r).__name__ for r in reqs] == ["MissionUploaded"]
    # MISSION_START from item 1 -> set current, then AUTO.MISSION; DO_SET_MISSION_CURRENT; a bad one DENIED
    t = tel(mission_loaded=True)
    out = face_io(face, mav, [mav.command_long_encode(1, 1, m.MAV_CMD_MISSION_START, 0, 1, 3, 0, 0, 0, 0, 0)],
                  100 * MS, t)
    acks = [(a.command, a.result) for a in out if a.get_type() == "COMMAND_ACK"]
    assert acks == [(m.MAV_CMD_MISSION_START, m.MAV_RESULT_ACCEPTED)]
    assert [x.seq for x in out if x.get_type() == "MISSION_CURRENT"][:1] == [1]
    assert [face.next_request(), face.next_request()] == [MissionSetCurrent(1), SetMode(4, 4)]
    out = face_io(face, mav, [mav.command_long_encode(1, 1, m.MAV_CMD_DO_SET_MISSION_CURRENT, 0, 9, 0, 0, 0, 0, 0,
                                                      0)], 2_000 * MS, t)
    assert [(a.command, a.result) for a in out if a.get_type() == "COMMAND_ACK"] == [(224, m.MAV_RESULT_DENIED)]
    # progress: MISSION_ITEM_REACHED then MISSION_CURRENT; MISSION_CURRENT is streamed at 1 Hz
    face.mission_reached(1)
    out = face_io(face, mav, [], 2_100 * MS, tel(mission_loaded=True, flight_state="MISSION", mission_seq=2))
    kinds = [x.get_type() for x in out if x.get_type().startswith("MISSION")]
    assert kinds[:2] == ["MISSION_ITEM_REACHED", "MISSION_CURRENT"]
    cur = next(x for x in out if x.get_type() == "MISSION_CURRENT")
    assert (cur.seq, cur.total, cur.mission_state) == (2, 4, m.MISSION_STATE_ACTIVE)
    streamed = [x for k in range(1, 4) for x in face_io(face, mav, [], (2_100 + 1000 * k) * MS, t)
                if x.get_type() == "MISSION_CURRENT"]
    assert len(streamed) == 3


def test_face_mission_mode_needs_arming_and_a_stalled_upload_is_cancelled_by_tick() -> None:
    face = GcsFace(mission_retry_s=0.2, mission_retries=1)
    mav = new_codec(*GCS)
    upload_face = [mav.mission_count_encode(1, 1, 1, 0)]
    face_io(face, mav, upload_face, 0, tel())
    out = face_io(face, mav, [local(0, m.MAV_CMD_NAV_WAYPOINT, 1.0, 0.0, -1.0)], 10 * MS, tel())
    assert [x.type for x in out if x.get_type() == "MISSION_ACK"] == [0]
    ground = tel(flight_state="LANDED", armed=False, landed=True, mission_loaded=True)
    out = face_io(face, mav, [mav.command_long_encode(1, 1, 176, 0, 1, 4, 4, 0, 0, 0, 0)], 20 * MS, ground)
    assert [a.result for a in out if a.get_type() == "COMMAND_ACK"] == [m.MAV_RESULT_DENIED]
    face_io(face, mav, [mav.mission_count_encode(1, 1, 2, 0)], 30 * MS, tel())
    assert [x.seq for x in face_io(face, mav, [], 231 * MS, tel()) if x.get_type() == "MISSION_REQUEST_INT"] == [0]
    out = face_io(face, mav, [], 432 * MS, tel())
    assert [x.type for x in out if x.get_type() == "MISSION_ACK"] == [m.MAV_MISSION_OPERATION_CANCELLED]
    assert len(face.mission.items) == 1


# ---- the arrival-flown reference ----------------------------------------------------------------------


def test_plan_advances_on_arrival_holds_and_caps_speed() -> None:
    steps = convert([MissionItem.from_msg(i) for i in SQUARE], HOME)
    assert not isinstance(steps, Rejected)
    plan = PlanReference("p", steps)
    plan.start(0.0, (0.0, 0.0, 0.9), 0.0)
    assert (plan.at(0.0).x, plan.at(0.0).z) == (0.0, pytest.approx(1.0))  # take-off: climb where it is
    plan.update(0.1, (0.0, 0.0, 0.95), (0, 0, 0))
    assert plan.take_reached() == [0] and plan.index == 1
    sp = plan.at(0.2)
    assert (sp.x, sp.y, sp.z, sp.yaw) == (pytest.approx(1.0), pytest.approx(-0.5), pytest.approx(1.2),
                                          pytest.approx(-math.pi / 2))
    plan.update(1.0, (0.9, -0.5, 1.2), (0, 0, 0))  # 0.1 m off, radius 0.2: arrived, holds 2 s
    assert plan.take_reached() == [1]
    plan.update(2.9, (1.0, -0.5, 1.2), (0, 0, 0))
    assert plan.index == 1
    plan.update(3.1, (1.0, -0.5, 1.2), (0, 0, 0))
    assert plan.take_reached() == [2] and plan.index == 3  # the speed item is done at once
    plan.update(3.2, (1.0, -0.5, 1.2), (0.5, 0, 0))  # above the landing point, too fast: not yet
    assert not plan.done
    plan.update(3.3, (1.0, -0.5, 1.2), (0.0, 0, 0))
    assert plan.done and plan.lands_at_end and plan.finished_at == 3.3 and plan.take_reached() == [3]
    capped = PlanReference("c", convert([MissionItem.from_msg(SQUARE[2]), MissionItem.from_msg(SQUARE[1])],
                                        HOME))  # type: ignore[arg-type]
    capped.start(0.0, (0.0, 0.0, 1.2), 0.0)
    assert capped.at(1.0).x == pytest.approx(0.4 / math.hypot(1.0, 0.5) * 1.0, abs=1e-9)  # 0.4 m along the line
    assert capped.at(10.0).x == pytest.approx(1.0)
