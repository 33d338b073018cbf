"""The position-lost failsafe end to end: ``fly --position tags://bottom`` against the SITL drone on 127.0.0.1
(real UDP for AT and navdata, real TCP for the video) with the bottom camera covered for good mid-flight (the
SITL's ``cover`` video fault), and the same flight with a mocap (``mavlink://``) lost at the same moment.

The fusion dead reckons 0.2 s after the last fix (``position_dropout``); ``position_timeout`` later the
supervisor holds on the estimate and the mission stops (``position_lost_hold``), ``land_timeout`` more and it
lands (``position_lost_land``): LANDED at the end. Small thresholds (1 s, 1.5 s) keep the flights short; the
times are the loop's clock, compared with each other only (never against the wall clock)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
from test_tags_covered import fly_losing_position

from flightctl.runtime.flight import read_flight_config

COVER = (5.0, 30.0)  # [s after the take-off], [s]: from inside the hover to past the touch-down
MISSION = '[mission]\nname = "lost"\n[[leg]]\nx = 0.25\ny = 0.25\nz = 1.0\nhold_s = 15.0\n'
CFG = replace(read_flight_config(), position_timeout=1.0, land_timeout=1.5)
SLACK = 0.05  # [s] the periods between the fusion's dropout, its event and the supervisor seeing it


def _fly(d: Path, source: str) -> dict[str, Any]:
    return fly_losing_position(d, source, f"cover={COVER[0]}:{COVER[1]}:bottom", MISSION, CFG, 30.0)[0]


def _t(doc: dict[str, Any], kind: str, text: str) -> list[float]:
    return [e["t"] for e in doc["events"] if e["kind"] == kind and text in e["detail"]]


def _after(doc: dict[str, Any], failsafe: str) -> str:
    """The state change recorded right after the failsafe ``failsafe`` ("" when the next event is another)."""
    ev = doc["events"]
    i = next(i for i, e in enumerate(ev) if e["kind"] == "failsafe" and e["detail"].startswith(failsafe + ":"))
    nxt = ev[i + 1] if i + 1 < len(ev) else {"kind": ""}
    return str(nxt["detail"]) if nxt["kind"] == "state" else ""


@pytest.fixture(scope="module")
def flights(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[str, Any]]:
    d = tmp_path_factory.mktemp("lost")
    return {"tags": _fly(d / "tags", "tags"), "mocap": _fly(d / "mocap", "mocap")}


@pytest.mark.parametrize("source", ["tags", "mocap"])
def test_a_source_lost_for_good_holds_then_lands(flights: dict[str, dict[str, Any]], source: str) -> None:
    doc = flights[source]
    ev = doc["events"]
    assert doc["final_state"] == "LANDED", ev
    assert doc["failsafes"] == ["position_lost_hold", "position_lost_land"], ev
    takeoff = _t(doc, "state", "-> TAKING_OFF")[0]
    hold = _t(doc, "failsafe", "position_lost_hold")[0]
    land = _t(doc, "failsafe", "position_lost_land")[0]
    # the first fix came in the climb or the hover (tags: none on the ground), the cover ended it
    dropout = [t for t in _t(doc, "position_dropout", "") if t >= takeoff + COVER[0] - 0.5]
    assert dropout and dropout[0] < hold, ev
    assert not [t for t in _t(doc, "position_recovered", "") if dropout[0] < t < land], ev
    # position_timeout of dead reckoning, then land_timeout more (the loop's clock)
    assert hold - dropout[0] >= CFG.position_timeout - SLACK, (dropout[0], hold)
    assert land - hold >= CFG.land_timeout - SLACK, (hold, land)
    # each failsafe with its state change, in the same period (from the mission; or from the hover before it)
    assert _after(doc, "position_lost_hold") in ("MISSION -> HOVERING (position lost)", ""), ev
    assert _after(doc, "position_lost_land") == "HOVERING -> LANDING (position lost)", ev
    assert not [t for t in _t(doc, "state", "-> MISSION") if t > hold], ev  # the mission did not resume
    assert _t(doc, "state", "LANDING -> LANDED (touch-down)"), ev


def test_the_covered_camera_fails_safe_like_a_lost_mocap(flights: dict[str, dict[str, Any]]) -> None:
    t, m = flights["tags"], flights["mocap"]
    assert t["failsafes"] == m["failsafes"] and t["final_state"] == m["final_state"] == "LANDED"
