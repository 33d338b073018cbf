"""The MAVLink mission protocol's geofence (MAV_MISSION_TYPE_FENCE): upload, download and clear as
QGroundControl's GeoFence editor does them, the zones in the paper frame, and missions checked
against the fence.

As in test_mission_protocol.py the ground station is a real pymavlink codec: every message is packed
and parsed back.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as m
from test_mission_protocol import HOME, MS, Gcs, local, upload

from flightctl.gcs.mission_protocol import (
    FenceCleared,
    FenceUploaded,
    MissionCleared,
    MissionItem,
    MissionUploaded,
    Rejected,
    fence_zones,
    item_step,
)
from flightctl.geofence import CircleZone, Geofence, PolygonZone
from protocols.mavlink import local_ned_to_global

FENCE = m.MAV_MISSION_TYPE_FENCE
RALLY = m.MAV_MISSION_TYPE_RALLY
INC_VERTEX = m.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
EXC_VERTEX = m.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
INC_CIRCLE = m.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
EXC_CIRCLE = m.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
RETURN_POINT = m.MAV_CMD_NAV_FENCE_RETURN_POINT
DEG_E7 = 0.012  # [m] what a MISSION_ITEM_INT's 1e-7 degree can carry here (1.1 cm of latitude): the tolerance


def latlon(north: float, east: float) -> tuple[float, float]:
    """The latitude, longitude [deg] ``north``, ``east`` [m] of HOME."""
    lat, lon, _ = local_ned_to_global((north, east, 0.0), HOME)
    return lat, lon


def fence_item(seq: int, cmd: int, north: float, east: float, p1: float = 0.0, frame: int = m.MAV_FRAME_GLOBAL,
               z: float = 0.0) -> m.MAVLink_mission_item_int_message:
    """A fence item as QGroundControl sends it: a MISSION_ITEM_INT, lat/lon in 1e-7 degrees, mission type
    FENCE, param1 the vertex count or the radius."""
    lat, lon = latlon(north, east)
    return m.MAVLink_mission_item_int_message(1, 1, seq, frame, cmd, 0, 1, p1, 0.0, 0.0, 0.0, round(lat * 1e7),
                                              round(lon * 1e7), z, FENCE)


SQUARE_NE = [(10.0, 10.0), (10.0, -10.0), (-10.0, -10.0), (-10.0, 10.0)]  # (north, east) [m]
QGC_FENCE = [
    *(fence_item(i, INC_VERTEX, n, e, p1=4) for i, (n, e) in enumerate(SQUARE_NE)),  # a 20 m square around home
    fence_item(4, EXC_CIRCLE, 5.0, -3.0, p1=2.0),  # a 2 m circle 5 m north, 3 m west: out of bounds
    fence_item(5, RETURN_POINT, 0.0, 0.0, frame=m.MAV_FRAME_GLOBAL_RELATIVE_ALT, z=2.0),
]


def upload_fence(g: Gcs, items: list[m.MAVLink_message], t0: int = 0, flying: bool = False,
                 ) -> list[m.MAVLink_message]:
    """A clean FENCE upload; returns everything the vehicle sent last."""
    sent = g.send(g.mav.mission_count_encode(1, 1, len(items), FENCE), t0, flying=flying)
    for i, item in enumerate(items):
        assert [(r.get_type(), r.seq, r.mission_type) for r in sent] == [("MISSION_REQUEST_INT", i, FENCE)], sent
        sent = g.send(item, t0 + (i + 1) * 10 * MS, flying=flying)
    return sent


def test_qgc_fence_upload_then_download_returns_the_same_items() -> None:
    g = Gcs()
    (ack,) = upload_fence(g, QGC_FENCE)
    assert (ack.get_type(), ack.type, ack.mission_type, ack.target_system) == ("MISSION_ACK", 0, FENCE, 255)
    (ev,) = g.proto.take_events()
    assert isinstance(ev, FenceUploaded) and len(ev.items) == 6
    poly, circle = ev.zones
    assert isinstance(poly, PolygonZone) and poly.inclusion
    assert isinstance(circle, CircleZone) and not circle.inclusion
    assert g.proto.fence_zones == ev.zones and g.texts == ["Fence uploaded: 2 zones"]
    assert g.proto.items == () and g.proto.counters.fence_uploads == 1  # the mission is not touched
    # download: the count, then every item as it came, of mission type FENCE
    (count,) = g.send(g.mav.mission_request_list_encode(1, 1, FENCE), 0)
    assert (count.get_type(), count.count, count.mission_type, count.target_system) == ("MISSION_COUNT", 6, FENCE,
                                                                                       255)
    for sent in QGC_FENCE:
        (got,) = g.send(g.mav.mission_request_int_encode(1, 1, sent.seq, FENCE), 0)
        assert (got.get_type(), got.mission_type, got.current) == ("MISSION_ITEM_INT", FENCE, 0)
        for f in ("seq", "frame", "command", "x", "y", "autocontinue"):
            assert getattr(got, f) == getattr(sent, f), f
        for f in ("param1", "param2", "param3", "param4", "z"):
            assert getattr(got, f) == pytest.approx(getattr(sent, f)), f
    (flt,) = g.send(g.mav.mission_request_encode(1, 1, 1, FENCE), 0)  # the float form
    lat, lon = latlon(*SQUARE_NE[1])
    assert (flt.get_type(), flt.mission_type, flt.command, flt.param1) == ("MISSION_ITEM", FENCE, INC_VERTEX, 4.0)
    assert (flt.x, flt.y) == (pytest.approx(lat, abs=1e-5), pytest.approx(lon, abs=1e-5))
    (bad,) = g.send(g.mav.mission_request_int_encode(1, 1, 6, FENCE), 0)
    assert (bad.get_type(), bad.type, bad.mission_type) == ("MISSION_ACK", m.MAV_MISSION_INVALID_SEQUENCE, FENCE)
    (count,) = g.send(g.mav.mission_request_list_encode(1, 1, 0), 0)  # the mission's download is its own
    assert (count.count, count.mission_type) == (0, 0)
    (bad,) = g.send(g.mav.mission_request_int_encode(1, 1, 0, 0), 0)
    assert (bad.type, bad.mission_type) == (m.MAV_MISSION_INVALID_SEQUENCE, 0)
    assert g.send(g.mav.mission_ack_encode(1, 1, 0, FENCE), 0) == []  # the closing ACK is taken silently


def test_zones_in_the_paper_frame_north_is_x_east_is_minus_y() -> None:
    # a triangle: home, 10 m north, 10 m east; a circle 10 m east
    ne = [(0.0, 0.0), (10.0, 0.0), (0.0, 10.0)]
    want = [(0.0, 0.0), (10.0, 0.0), (0.0, -10.0)]  # paper: x north, y west
    exact = [MissionItem(i, m.MAV_FRAME_GLOBAL, INC_VERTEX, param1=3, x=latlon(n, e)[0], y=latlon(n, e)[1])
             for i, (n, e) in enumerate(ne)]
    exact.append(MissionItem(3, m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, EXC_CIRCLE, param1=1.5, x=latlon(0, 10)[0],
                             y=latlon(0, 10)[1]))
    zones = fence_zones(exact, HOME)
    assert not isinstance(zones, Rejected)
    tri, circle = zones
    assert isinstance(tri, PolygonZone) and isinstance(circle, CircleZone)
    for (x, y), (wx, wy) in zip(tri.vertices, want, strict=True):
        assert (x, y) == (pytest.approx(wx, abs=1e-3), pytest.approx(wy, abs=1e-3))
    assert (circle.x, circle.y, circle.radius) == (pytest.approx(0.0, abs=1e-3), pytest.approx(-10.0, abs=1e-3), 1.5)
    # through the wire: in 1e-7 degrees (global frames), in 1e-4 m (LOCAL_NED: x north, y east)
    for frame, tol in ((m.MAV_FRAME_GLOBAL, DEG_E7), (m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, DEG_E7),
                       (m.MAV_FRAME_LOCAL_NED, 1e-3)):
        g = Gcs()
        if frame == m.MAV_FRAME_LOCAL_NED:
            items = [local(i, INC_VERTEX, n, e, 0.0, p1=3, mission_type=FENCE) for i, (n, e) in enumerate(ne)]
        else:
            items = [fence_item(i, INC_VERTEX, n, e, p1=3, frame=frame) for i, (n, e) in enumerate(ne)]
        (ack,) = upload_fence(g, items)
        assert ack.type == m.MAV_MISSION_ACCEPTED, g.texts
        (ev,) = g.proto.take_events()
        assert isinstance(ev, FenceUploaded)
        (poly,) = ev.zones
        assert isinstance(poly, PolygonZone)
        for (x, y), (wx, wy) in zip(poly.vertices, want, strict=True):
            assert (x, y) == (pytest.approx(wx, abs=tol), pytest.approx(wy, abs=tol)), frame


@pytest.mark.parametrize(("items", "result", "why"), [
    # a polygon of 4 that ends after 3: the next item breaks it
    ([fence_item(i, INC_VERTEX, n, e, p1=4) for i, (n, e) in enumerate(SQUARE_NE[:3])]
     + [fence_item(3, EXC_CIRCLE, 5, 0, p1=1)],
     m.MAV_MISSION_INVALID_PARAM1, "Fence item 3: the polygon from item 0 has 3 of its 4 vertices"),
    ([fence_item(i, INC_VERTEX, n, e, p1=4) for i, (n, e) in enumerate(SQUARE_NE[:3])]
     + [fence_item(3, INC_VERTEX, 5, 0, p1=3)],  # another count
     m.MAV_MISSION_INVALID_PARAM1, "Fence item 3: the polygon from item 0 has 3 of its 4 vertices"),
    ([fence_item(i, INC_VERTEX, n, e, p1=4) for i, (n, e) in enumerate(SQUARE_NE[:3])]
     + [fence_item(3, EXC_VERTEX, 5, 0, p1=4)],  # another command
     m.MAV_MISSION_INVALID_PARAM1, "Fence item 3: the polygon from item 0 has 3 of its 4 vertices"),
    ([fence_item(i, INC_VERTEX, n, e, p1=4) for i, (n, e) in enumerate(SQUARE_NE[:3])],  # the upload ends first
     m.MAV_MISSION_INVALID_PARAM1, "Fence item 2: the polygon from item 0 has 3 of its 4 vertices"),
    ([fence_item(0, INC_VERTEX, 0, 0, p1=2), fence_item(1, INC_VERTEX, 5, 0, p1=2)],
     m.MAV_MISSION_INVALID_PARAM1, "Fence item 0: polygon vertex count 2 (param1): a whole number, at least 3"),
    ([fence_item(i, INC_VERTEX, n, e, p1=3.5) for i, (n, e) in enumerate(SQUARE_NE[:3])],
     m.MAV_MISSION_INVALID_PARAM1, "Fence item 0: polygon vertex count 3.5 (param1)"),
    ([fence_item(0, INC_CIRCLE, 0, 0, p1=0.0)], m.MAV_MISSION_INVALID_PARAM1, "Fence item 0: circle radius 0 m"),
    ([fence_item(0, INC_CIRCLE, 0, 0, p1=math.nan)], m.MAV_MISSION_INVALID_PARAM1,
     "Fence item 0: circle radius nan m (param1): must be > 0"),
    ([fence_item(0, INC_CIRCLE, 0, 0, p1=5), fence_item(1, m.MAV_CMD_NAV_WAYPOINT, 0, 0)],
     m.MAV_MISSION_UNSUPPORTED, "Fence item 1: command 16 not supported in a fence"),
    ([fence_item(0, INC_CIRCLE, 0, 0, p1=5, frame=m.MAV_FRAME_BODY_FRD)],
     m.MAV_MISSION_UNSUPPORTED_FRAME, "Fence item 0: frame 12 not supported"),
])
def test_a_bad_fence_item_rejects_the_whole_upload_naming_it(items: list[m.MAVLink_message], result: int,
                                                             why: str) -> None:
    g = Gcs()
    g.proto.fence = Geofence(max_distance=10.0, max_altitude=3.0)
    upload_fence(g, QGC_FENCE)  # the fence in use
    g.proto.take_events()
    before, in_use = g.proto.fence_items, g.proto.fence
    sent = g.send(g.mav.mission_count_encode(1, 1, len(items), FENCE), 1_000 * MS)
    for i, item in enumerate(items):  # up to the item that is refused
        (req,) = sent
        assert (req.get_type(), req.seq) == ("MISSION_REQUEST_INT", i), (sent, g.texts)
        sent = g.send(item, (1_010 + i) * MS)
        if sent[0].get_type() == "MISSION_ACK":
            break
    (ack,) = sent
    assert (ack.get_type(), ack.type, ack.mission_type) == ("MISSION_ACK", result, FENCE)
    assert g.texts[-1].startswith(why) and g.texts[-1].endswith(": upload rejected"), g.texts[-1]
    assert g.proto.fence_items == before and g.proto.take_events() == []  # nothing half-loaded
    assert g.proto.fence is in_use
    assert g.proto.fence.zones == g.proto.fence_zones and len(g.proto.fence_zones) == 2
    assert not g.proto.uploading and g.tick(5_000 * MS) == []  # the upload is over
    (count,) = g.send(g.mav.mission_request_list_encode(1, 1, FENCE), 6_000 * MS)
    assert count.count == len(QGC_FENCE)


def test_fence_clear_all_fence_all_and_an_empty_upload() -> None:
    g = Gcs()
    g.proto.fence = Geofence(max_distance=10.0, max_altitude=3.0, action="land")
    upload(g, [local(0, m.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, -1.0)])  # a mission too
    upload_fence(g, QGC_FENCE, t0=100 * MS)
    g.proto.take_events()
    (ack,) = g.send(g.mav.mission_clear_all_encode(1, 1, FENCE), 200 * MS)
    assert (ack.type, ack.mission_type) == (m.MAV_MISSION_ACCEPTED, FENCE)
    assert g.proto.take_events() == [FenceCleared()] and g.texts[-1] == "Fence cleared"
    assert g.proto.fence_items == () and g.proto.fence_zones == ()
    assert g.proto.fence == Geofence(max_distance=10.0, max_altitude=3.0, action="land")  # only the zones go
    assert len(g.proto.items) == 1  # the mission stays
    (count,) = g.send(g.mav.mission_request_list_encode(1, 1, FENCE), 0)
    assert count.count == 0
    # an empty FENCE upload clears it as well
    upload_fence(g, QGC_FENCE, t0=300 * MS)
    g.proto.take_events()
    (ack,) = g.send(g.mav.mission_count_encode(1, 1, 0, FENCE), 400 * MS)
    assert (ack.type, ack.mission_type) == (m.MAV_MISSION_ACCEPTED, FENCE)
    assert g.proto.take_events() == [FenceCleared()] and g.proto.fence_items == () and not g.proto.fence.zones
    # ALL clears both; a MISSION clear leaves the fence
    upload_fence(g, QGC_FENCE, t0=500 * MS)
    g.send(g.mav.mission_clear_all_encode(1, 1, 0), 600 * MS)
    assert len(g.proto.fence_items) == 6 and len(g.proto.fence.zones) == 2
    g.proto.take_events()
    (ack,) = g.send(g.mav.mission_clear_all_encode(1, 1, m.MAV_MISSION_TYPE_ALL), 700 * MS, flying=True)
    assert ack.type == m.MAV_MISSION_DENIED and len(g.proto.fence_items) == 6  # flying a mission: nothing cleared
    (ack,) = g.send(g.mav.mission_clear_all_encode(1, 1, m.MAV_MISSION_TYPE_ALL), 800 * MS)
    assert (ack.type, ack.mission_type) == (m.MAV_MISSION_ACCEPTED, m.MAV_MISSION_TYPE_ALL)
    assert g.proto.take_events() == [MissionCleared(), FenceCleared()] and g.proto.fence_items == ()
    # a fence clear while a mission is flown is allowed
    upload_fence(g, QGC_FENCE, t0=900 * MS)
    (ack,) = g.send(g.mav.mission_clear_all_encode(1, 1, FENCE), 1_000 * MS, flying=True)
    assert ack.type == m.MAV_MISSION_ACCEPTED and g.proto.fence_items == ()


def test_fence_upload_lost_request_is_sent_again_then_a_stalled_upload_is_cancelled() -> None:
    g = Gcs()
    upload_fence(g, QGC_FENCE)  # the fence in use
    g.proto.take_events()
    (req,) = g.send(g.mav.mission_count_encode(1, 1, 2, FENCE), 1_000 * MS)
    assert (req.get_type(), req.seq, req.mission_type) == ("MISSION_REQUEST_INT", 0, FENCE)
    assert g.tick(1_400 * MS) == []  # not yet
    (again,) = g.tick(1_501 * MS)  # the request (or its answer) was lost: asked again
    assert (again.get_type(), again.seq, again.mission_type) == ("MISSION_REQUEST_INT", 0, FENCE)
    circle = fence_item(0, INC_CIRCLE, 0.0, 0.0, p1=8.0)
    (nxt,) = g.send(circle, 1_600 * MS)
    assert (nxt.seq, nxt.mission_type) == (1, FENCE)
    assert g.send(circle, 1_610 * MS) == []  # a duplicate (the answer to the re-sent request)
    assert g.send(local(1, m.MAV_CMD_NAV_WAYPOINT, 0.0, 0.0, -1.0), 1_620 * MS) == []  # a mission item: not this
    for k in range(1, 4):  # retries 3 times, 0.5 s apart
        (r,) = g.tick((1_600 + 500 * k + 1) * MS)
        assert (r.get_type(), r.seq, r.mission_type) == ("MISSION_REQUEST_INT", 1, FENCE)
    (ack,) = g.tick((1_600 + 2_000 + 2) * MS)
    assert (ack.get_type(), ack.type, ack.mission_type) == ("MISSION_ACK", m.MAV_MISSION_OPERATION_CANCELLED, FENCE)
    assert g.texts[-1] == "Fence upload timed out waiting for item 1: cancelled"
    assert g.tick(10_000 * MS) == [] and not g.proto.uploading
    assert len(g.proto.fence_items) == 6 and g.proto.take_events() == []  # nothing half-loaded
    assert g.proto.counters.requests_resent == 4 and g.proto.counters.duplicates == 1


def test_fence_lost_final_ack_is_answered_again() -> None:
    g = Gcs()
    upload_fence(g, QGC_FENCE)
    (ack,) = g.send(QGC_FENCE[-1], 100 * MS)  # the ground station did not get the ACK: sends the last item again
    assert (ack.get_type(), ack.type, ack.mission_type) == ("MISSION_ACK", m.MAV_MISSION_ACCEPTED, FENCE)
    assert g.send(QGC_FENCE[-1], 5_000 * MS) == []  # long after: ignored
    assert len(g.proto.take_events()) == 1  # loaded once


def test_fence_upload_allowed_while_flying_a_mission_another_sender_denied() -> None:
    g = Gcs()
    (ack,) = upload_fence(g, QGC_FENCE, flying=True)
    assert ack.type == m.MAV_MISSION_ACCEPTED and len(g.proto.fence_zones) == 2
    g.send(g.mav.mission_count_encode(1, 1, 2, FENCE), 0)
    (ack,) = g.send(g.mav.mission_count_encode(1, 1, 2, FENCE), MS, src=(250, 1))
    assert (ack.type, ack.mission_type, ack.target_system) == (m.MAV_MISSION_DENIED, FENCE, 250)
    assert g.texts[-1] == "Fence upload refused: another upload is in progress"
    g.send(g.mav.mission_ack_encode(1, 1, m.MAV_MISSION_OPERATION_CANCELLED, 0), 2 * MS)  # not this upload's type
    assert g.proto.uploading
    g.send(g.mav.mission_ack_encode(1, 1, m.MAV_MISSION_OPERATION_CANCELLED, FENCE), 3 * MS)  # the GCS gives up
    assert not g.proto.uploading
    (ack,) = g.send(g.mav.mission_count_encode(1, 1, 65, FENCE), 4 * MS)
    assert (ack.type, ack.mission_type) == (m.MAV_MISSION_NO_SPACE, FENCE)


def test_mission_items_are_checked_against_the_fence() -> None:
    g = Gcs()
    g.proto.fence = Geofence(max_distance=10.0, max_altitude=2.0)
    (ack,) = upload_fence(g, [fence_item(0, INC_CIRCLE, 0.0, 0.0, p1=2.5),  # 2.5 m around home
                              fence_item(1, EXC_CIRCLE, 1.5, 0.0, p1=0.5)])  # not 1.5 m north
    assert ack.type == m.MAV_MISSION_ACCEPTED
    (ev,) = g.proto.take_events()
    assert isinstance(ev, FenceUploaded)
    assert g.proto.fence == Geofence(max_distance=10.0, max_altitude=2.0, zones=ev.zones)
    inside = [local(0, m.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, -1.0),
              local(1, m.MAV_CMD_NAV_WAYPOINT, 0.5, 1.5, -1.5),
              local(2, m.MAV_CMD_NAV_LOITER_TIME, -1.0, -1.0, -1.0, p1=2.0),
              local(3, m.MAV_CMD_NAV_LAND, 0.5, 1.5, 0.0)]
    (ack,) = upload(g, inside, t0=100 * MS)
    assert ack.type == m.MAV_MISSION_ACCEPTED, g.texts
    assert [type(e) for e in g.proto.take_events()] == [MissionUploaded]
    here = m.MAVLink_mission_item_int_message(1, 1, 1, m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, m.MAV_CMD_NAV_LAND, 0, 1,
                                              0, 0, 0, math.nan, 0, 0, 0.0, 0)  # land here: not checked
    assert upload(g, [inside[0], here], t0=200 * MS)[0].type == m.MAV_MISSION_ACCEPTED
    g.proto.take_events()
    for k, (bad, why) in enumerate([
        (local(1, m.MAV_CMD_NAV_WAYPOINT, 2.0, 2.0, -1.0), "inclusion circle 1"),  # 2.83 m from home
        (local(1, m.MAV_CMD_NAV_WAYPOINT, 1.5, 0.2, -1.0), "exclusion circle 1"),
        (local(1, m.MAV_CMD_NAV_LOITER_TIME, 1.5, 0.0, -1.0, p1=1.0), "exclusion circle 1"),
        (local(1, m.MAV_CMD_NAV_LAND, 1.5, -0.2, 0.0), "exclusion circle 1"),
        (local(1, m.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, -2.5), "max_altitude 2.0 m"),
    ]):
        t0 = (1_000 + 100 * k) * MS
        g.send(g.mav.mission_count_encode(1, 1, 3, 0), t0)
        g.send(inside[0], t0 + 10 * MS)
        (ack,) = g.send(bad, t0 + 20 * MS)
        assert (ack.get_type(), ack.type, ack.mission_type) == ("MISSION_ACK", m.MAV_MISSION_DENIED, 0)
        assert g.texts[-1] == f"Mission item 1: outside the geofence ({why}): upload rejected"
        assert len(g.proto.items) == 2 and g.proto.take_events() == []  # nothing half-loaded
    # the same through item_step; a disabled fence lets everything through
    far = MissionItem(4, m.MAV_FRAME_LOCAL_NED, m.MAV_CMD_NAV_WAYPOINT, x=2.0, y=2.0, z=-1.0)
    rej = item_step(far, HOME, fence=g.proto.fence)
    assert rej == Rejected(m.MAV_MISSION_DENIED, "Mission item 4: outside the geofence (inclusion circle 1)")
    assert not isinstance(item_step(far, HOME, fence=Geofence(max_distance=1.0, enabled=False)), Rejected)
    # the fence cleared: the mission is checked against max_distance / max_altitude only
    g.send(g.mav.mission_clear_all_encode(1, 1, FENCE), 5_000 * MS)
    assert not isinstance(item_step(far, HOME, fence=g.proto.fence), Rejected)


def test_uploaded_zones_alone_check_missions_when_no_fence_is_set() -> None:
    g = Gcs()
    assert g.proto.fence is None
    upload_fence(g, [fence_item(0, EXC_CIRCLE, 0.0, 2.0, p1=1.0)])  # not 2 m east
    assert g.proto.fence is None  # the runtime's to set
    g.send(g.mav.mission_count_encode(1, 1, 1, 0), 100 * MS)
    (ack,) = g.send(local(0, m.MAV_CMD_NAV_WAYPOINT, 0.0, 2.0, -1.0), 110 * MS)
    assert ack.type == m.MAV_MISSION_DENIED and "(exclusion circle 1)" in g.texts[-1]
    g.send(g.mav.mission_clear_all_encode(1, 1, FENCE), 200 * MS)
    (ack,) = upload(g, [local(0, m.MAV_CMD_NAV_WAYPOINT, 0.0, 2.0, -1.0)], t0=300 * MS)
    assert ack.type == m.MAV_MISSION_ACCEPTED


def test_rally_is_still_unsupported() -> None:
    g = Gcs()
    (ack,) = g.send(g.mav.mission_count_encode(1, 1, 2, RALLY), 0)
    assert (ack.type, ack.mission_type) == (m.MAV_MISSION_UNSUPPORTED, RALLY) and not g.proto.uploading
    assert g.texts == ["Rally upload refused: not supported (no rally points)"]
    (ack,) = g.send(g.mav.mission_count_encode(1, 1, 0, RALLY), 0)
    assert (ack.type, ack.mission_type) == (m.MAV_MISSION_ACCEPTED, RALLY)
    (count,) = g.send(g.mav.mission_request_list_encode(1, 1, RALLY), 0)
    assert (count.count, count.mission_type) == (0, RALLY)
    (ack,) = g.send(g.mav.mission_clear_all_encode(1, 1, RALLY), 0)
    assert ack.type == m.MAV_MISSION_ACCEPTED and g.proto.take_events() == []


def test_a_pymavlink_fence_point_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """MAVProxy's fence loader (pymavlink ``mavwp.MissionItemProtocol_Fence``): a return point, then an
    inclusion polygon of the points between the first and the last."""
    from pymavlink import mavutil, mavwp

    monkeypatch.setenv("MAVLINK20", "1")  # its loader needs MAVLink 2 (read when it loads) ...
    monkeypatch.setattr(mavutil, "mavlink", m)  # ... and builds its items with mavutil's dialect
    pts = [(0.0, 0.0), (6.0, 6.0), (6.0, -6.0), (-6.0, -6.0), (-6.0, 6.0), (6.0, 6.0)]  # (north, east) [m]
    path = tmp_path / "fence.txt"
    path.write_text("".join(f"{lat:.7f} {lon:.7f}\n" for lat, lon in (latlon(n, e) for n, e in pts)))
    loader = mavwp.MissionItemProtocol_Fence(1, 1)
    loader.load(str(path))
    items = [m.MAVLink_mission_item_int_message(1, 1, seq, w.frame, w.command, w.current, w.autocontinue, w.param1,
                                                w.param2, w.param3, w.param4, w.x, w.y, w.z, FENCE)
             for seq, w in enumerate(loader.wpoints)]
    assert [i.command for i in items] == [RETURN_POINT] + [INC_VERTEX] * 4
    g = Gcs()
    (ack,) = upload_fence(g, items)
    assert ack.type == m.MAV_MISSION_ACCEPTED, g.texts
    (poly,) = g.proto.fence_zones
    assert isinstance(poly, PolygonZone) and poly.inclusion
    for (x, y), (n, e) in zip(poly.vertices, pts[1:5], strict=True):
        assert (x, y) == (pytest.approx(n, abs=DEG_E7), pytest.approx(-e, abs=DEG_E7))
    assert Geofence(zones=g.proto.fence_zones).breach((7.0, 0.0, 1.0)) == "inclusion polygon 1"
