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
