"""What the ground station sees is what is flown: the MISSION_ACK of an upload, a clear, and the
MISSION_CURRENT of a set-current follow the runtime's decision (``decide``), not the protocol's."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as m
from test_mission_protocol import SQUARE, Gcs, upload

from flightctl.gcs.mission_protocol import MissionCleared, MissionEvent, MissionSetCurrent, MissionUploaded


def deciding(refuse: type | None) -> tuple[Gcs, list[MissionEvent]]:
    g = Gcs()
    seen: list[MissionEvent] = []

    def decide(ev: MissionEvent) -> str:
        seen.append(ev)
        return "flying a mission" if refuse is not None and isinstance(ev, refuse) else ""

    g.proto.decide = decide
    return g, seen


def test_an_upload_the_runtime_refuses_is_denied_and_changes_nothing() -> None:
    g, _ = deciding(None)
    assert upload(g, SQUARE)[-1].type == m.MAV_MISSION_ACCEPTED
    before = g.proto.items
    g.proto.decide = lambda ev: "flying a mission" if isinstance(ev, MissionUploaded) else ""
    ack = upload(g, SQUARE[:2], t0=10_000_000)[-1]
    assert ack.type == m.MAV_MISSION_DENIED
    assert g.proto.items == before  # the mission in use is the one the runtime flies
    assert any("flying a mission" in t for t in g.texts)


def test_an_upload_the_runtime_takes_is_accepted_after_it_took_it() -> None:
    g, seen = deciding(None)
    assert upload(g, SQUARE)[-1].type == m.MAV_MISSION_ACCEPTED
    assert [type(e) for e in seen] == [MissionUploaded] and len(g.proto.items) == len(SQUARE)
    assert g.proto.take_events() == []  # decided: nothing left queued


def test_a_refused_set_current_leaves_mission_current_where_it_was() -> None:
    g, _ = deciding(MissionSetCurrent)
    upload(g, SQUARE)
    assert g.proto.current == 0
    out = g.send(g.mav.mission_set_current_encode(1, 1, 2), 20_000_000)
    assert g.proto.current == 0 and not g.proto.request_set_current(2)
    assert not [msg for msg in out if msg.get_type() == "MISSION_CURRENT"]


def test_a_refused_clear_is_denied_and_keeps_the_mission() -> None:
    g, _ = deciding(MissionCleared)
    upload(g, SQUARE)
    out = g.send(g.mav.mission_clear_all_encode(1, 1, m.MAV_MISSION_TYPE_MISSION), 20_000_000)
    assert [a.type for a in out if a.get_type() == "MISSION_ACK"] == [m.MAV_MISSION_DENIED]
    assert len(g.proto.items) == len(SQUARE)


def test_without_a_judge_events_are_queued_as_before() -> None:
    g = Gcs()
    upload(g, SQUARE)
    assert [type(e) for e in g.proto.take_events()] == [MissionUploaded]


def test_through_the_face_a_set_current_is_shown_only_when_the_runtime_took_it() -> None:
    from test_mission_protocol import MS, face_io, tel

    from flightctl.gcs.face import GcsFace
    from protocols.mavlink import new_codec

    verdict = {"why": ""}
    face = GcsFace(mission_retry_s=0.5, decide=lambda req: verdict["why"] if isinstance(req, MissionSetCurrent)
                   else "")
    mav = new_codec(255, 190)
    face_io(face, mav, [mav.mission_count_encode(1, 1, len(SQUARE), 0)], 0, tel())
    for i, item in enumerate(SQUARE):
        face_io(face, mav, [item], (i + 1) * 10 * MS, tel())
    set2 = mav.command_long_encode(1, 1, m.MAV_CMD_DO_SET_MISSION_CURRENT, 0, 2, 0, 0, 0, 0, 0, 0)
    out = face_io(face, mav, [set2], 100 * MS, tel(mission_loaded=True))
    assert [a.result for a in out if a.get_type() == "COMMAND_ACK"] == [m.MAV_RESULT_ACCEPTED]
    assert [x.seq for x in out if x.get_type() == "MISSION_CURRENT"] == [2]
    verdict["why"] = "flying a mission"
    set3 = mav.command_long_encode(1, 1, m.MAV_CMD_DO_SET_MISSION_CURRENT, 0, 3, 0, 0, 0, 0, 0, 0)
    out = face_io(face, mav, [set3], 3_000 * MS, tel(mission_loaded=True))
    assert [a.result for a in out if a.get_type() == "COMMAND_ACK"] == [m.MAV_RESULT_DENIED]
    assert not [x for x in out if x.get_type() == "MISSION_CURRENT" and x.seq == 3]
    assert face.mission.current == 2


def test_the_answer_to_a_set_current_shows_the_new_item_after_the_ack() -> None:
    # the runtime's telemetry of this tick was taken before the request was decided (its mission_seq still the
    # old item): the MISSION_CURRENT that answers the set-current shows the item set, and comes after the ACK
    from test_mission_protocol import MS, face_io, tel

    from flightctl.gcs.face import GcsFace
    from protocols.mavlink import new_codec

    face = GcsFace(mission_retry_s=0.5, decide=lambda req: "")
    mav = new_codec(255, 190)
    face_io(face, mav, [mav.mission_count_encode(1, 1, len(SQUARE), 0)], 0, tel())
    for i, item in enumerate(SQUARE):
        face_io(face, mav, [item], (i + 1) * 10 * MS, tel())
    before = tel(mission_loaded=True, mission_seq=0)
    out = face_io(face, mav, [mav.mission_set_current_encode(1, 1, 2)], 100 * MS, before)
    assert [x.seq for x in out if x.get_type() == "MISSION_CURRENT"] == [2]
    set1 = mav.command_long_encode(1, 1, m.MAV_CMD_DO_SET_MISSION_CURRENT, 0, 1, 0, 0, 0, 0, 0, 0)
    out = face_io(face, mav, [set1], 200 * MS, tel(mission_loaded=True, mission_seq=2))
    kinds = [x.get_type() for x in out if x.get_type() in ("COMMAND_ACK", "MISSION_CURRENT")]
    assert kinds[:2] == ["COMMAND_ACK", "MISSION_CURRENT"], kinds
    assert [x.seq for x in out if x.get_type() == "MISSION_CURRENT"][0] == 1
