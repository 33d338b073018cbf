"""``fly --position tags://bottom`` with the bottom camera covered mid-flight (the SITL's ``cover`` video fault:
a uniform dark picture, the frames keep coming), against the SITL drone on 127.0.0.1 (real UDP for AT and
navdata, real TCP for the video), no mocap, the navdata velocity biased. The same mission flown with a mocap
(``mavlink://``) that is lost over the same stretches is the reference: what the covered camera does to the
flight must be what a lost mocap does.

A lost source makes the fusion dead reckon on the navdata velocity (a ``position_dropout`` event after 0.2 s
without a fix), and take the fixes back when they return (``position_recovered`` with the gap, the correction
slewed in). Shorter than ``[failsafe] position_timeout`` it is no failsafe: the mission goes on and lands (a
longer loss holds, then lands: tests/integration/test_position_lost.py). Two covers: a short one (0.8 s) and a
long one (2.5 s: dead reckoning on the velocity with the bias the fusion learnt, a few centimetres of drift; 15 cm
at this bias without that state), flown with a position_timeout of 4 s, so a
recovery a busy machine delays (the test allows up to 1 s) still counts as dead reckoned through."""

from __future__ import annotations

import re
import socket
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from flightctl.fly import run_fly
from flightctl.logs.review import align_truth, read_log, read_truth
from flightctl.runtime.flight import read_flight_config
from sitl.camera.stream import VideoFaults
from sitl.server import ArdroneServer, MocapSender

BIAS = (0.05, -0.03)
SHORT, LONG = (5.0, 0.8), (7.0, 2.5)  # [s after the take-off], [s]: inside the hover (from ~2.5-3.5 s to >= 12 s)
COVER = f"cover={SHORT[0]}:{SHORT[1]}:bottom,cover={LONG[0]}:{LONG[1]}:bottom"
MISSION = '[mission]\nname = "covered"\n[[leg]]\nx = 0.25\ny = 0.25\nz = 1.0\nhold_s = 9.5\n'
_GAP = re.compile(r"after ([0-9.]+) s")
CFG = replace(read_flight_config(), position_timeout=LONG[1] + 1.5)  # the covers are dead reckoned through


class LostMocap(MocapSender):
    """The SITL's mocap bridge, silent over ``windows`` (start [s after the take-off], duration [s]) as the
    ``cover`` fault's: the poses sampled there are dropped."""

    def __init__(self, connstr: str, srv_ref: dict[str, ArdroneServer], windows: tuple[tuple[float, float, str], ...],
                 **kw: Any) -> None:
        super().__init__(connstr, **kw)
        self.srv_ref = srv_ref
        self.windows = windows
        self.t_takeoff: int | None = None

    def step(self, now: int, truth: Any) -> None:  # under the server's lock
        srv = self.srv_ref.get("srv")
        if self.t_takeoff is None and srv is not None and srv.firmware.airborne:
            self.t_takeoff = now
        since = None if self.t_takeoff is None else (now - self.t_takeoff) / 1e6
        self.dropout = 1.0 if since is not None and any(a <= since < a + d for a, d, _ in self.windows) else 0.0
        super().step(now, truth)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def fly_losing_position(d: Path, source: str, cover: str, mission: str, cfg: Any, max_duration: float,
                        log: bool = False) -> tuple[dict[str, Any], ArdroneServer]:
    """``fly`` over the SITL drone on 127.0.0.1 with ``--position tags://bottom`` (``source`` "tags": its bottom
    camera covered as the ``cover`` video fault says) or a mocap over ``mavlink://`` (``source`` "mocap": lost over
    the same windows); ``log``: the flight's and the SITL's truth log in ``d`` (flight.mcap, truth.mcap). Returns
    the flight's JSON and the (stopped) SITL."""
    d.mkdir(parents=True, exist_ok=True)
    m = d / "m.toml"
    m.write_text(mission)
    kw: dict[str, Any] = {"truth_log": d / "truth.mcap"} if log else {}
    ref: dict[str, ArdroneServer] = {}
    if source == "tags":
        kw.update(video=True, video_port=0, video_faults=cover)
    else:
        port = _free_udp_port()
        kw["mocap"] = LostMocap(f"udpout:127.0.0.1:{port}", ref, VideoFaults.parse(cover).cover, rate=100.0,
                                noise=0.002, latency=0.02, seed=3)
    srv = ArdroneServer(host="127.0.0.1", at_port=0, navdata_port=0, seed=1, velocity_bias=BIAS, **kw)
    ref["srv"] = srv
    srv.start()
    t0 = time.monotonic()
    try:
        uri = f"ardrone://127.0.0.1?at={srv.at_address[1]}&navdata={srv.navdata_address[1]}"
        if source == "tags":
            uri += f"&video_port={srv.video_address[1]}"
            position = "tags://bottom"
        else:
            position = f"mavlink://udpin:127.0.0.1:{port}"
        doc = run_fly(uri, m, flight_cfg=cfg, install_signals=False, max_duration=max_duration,
                      log=d / "flight.mcap" if log else None, position=position)
    finally:
        srv.stop(timeout=3)
    assert time.monotonic() - t0 < 80.0
    return doc, srv


def _fly(d: Path, source: str) -> dict[str, Any]:
    doc, srv = fly_losing_position(d, source, COVER, MISSION, CFG, 40.0, log=True)
    return {"doc": doc, "video": dict(srv.video.stats) if srv.video is not None else None,
            "errors": _errors(d / "flight.mcap", d / "truth.mcap")}


def _errors(flight: Path, truth: Path) -> dict[str, Any]:
    """The estimate minus the truth [m, horizontal] per MISSION step, with the step times [s]."""
    log, tr = read_log(flight), read_truth(truth)
    al = align_truth(log, tr)
    rows = [s for s in log.messages["/state"] if s.get("flight_state") == "MISSION" and s.get("estimate")]
    t = np.array([float(s["t"]) for s in rows])
    est = np.array([[float(s["estimate"][k]) for k in ("x", "y", "z")] for s in rows])
    err = np.linalg.norm((est - al.truth_at(t))[:, :2], axis=1)
    ok = np.isfinite(err)
    return {"t": t[ok], "err": err[ok]}


def _takeoff(doc: dict[str, Any]) -> float:
    """The flight's time [s] of its take-off command (the SITL counts the covers from it)."""
    return next(e["t"] for e in doc["events"] if e["kind"] == "state" and "-> TAKING_OFF" in e["detail"])


def _state_at(doc: dict[str, Any], to: str) -> float:
    return next(e["t"] for e in doc["events"] if e["kind"] == "state" and f"-> {to}" in e["detail"])


def _covered_events(doc: dict[str, Any]) -> list[tuple[str, float]]:
    """The position events from just before the first cover to the landing: (kind, the gap [s] a recovery
    reports)."""
    t0, t1 = _takeoff(doc) + SHORT[0] - 0.5, _state_at(doc, "LANDING")
    out: list[tuple[str, float]] = []
    for e in doc["events"]:
        if t0 <= e["t"] < t1 and e["kind"] in ("position_dropout", "position_recovered"):
            g = _GAP.search(e["detail"]) if e["kind"] == "position_recovered" else None
            out.append((e["kind"], float(g.group(1)) if g else 0.0))
    return out


def _gaps(doc: dict[str, Any]) -> list[float]:
    return [g for k, g in _covered_events(doc) if k == "position_recovered"]


def _in_window(r: dict[str, Any], a: float, b: float) -> np.ndarray:
    """The horizontal estimate errors from ``a`` to ``b`` s after the take-off."""
    t, e = r["errors"]["t"] - _takeoff(r["doc"]), r["errors"]["err"]
    return e[(t >= a) & (t < b)]


@pytest.fixture(scope="module")
def flights(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[str, Any]]:
    d = tmp_path_factory.mktemp("covered")
    return {"tags": _fly(d / "tags", "tags"), "mocap": _fly(d / "mocap", "mocap")}


def test_the_covered_camera_dead_reckons_and_recovers_like_a_lost_mocap(flights: dict[str, dict[str, Any]]) -> None:
    for name, r in flights.items():
        doc = r["doc"]
        assert doc["final_state"] == "LANDED", (name, doc["events"])
        # hovering at 1 m before the first cover, and still when the second ends
        assert _state_at(doc, "MISSION") < _takeoff(doc) + SHORT[0] - 0.5, (name, doc["events"])
        assert _state_at(doc, "LANDING") > _takeoff(doc) + LONG[0] + LONG[1], (name, doc["events"])
        ev = _covered_events(doc)
        kinds = [k for k, _ in ev]
        # dead reckoning, then the fixes back, for each cover (alternating; a pause of a busy machine may add
        # a short pair)
        assert kinds[:1] == ["position_dropout"], (name, ev)
        assert all(a != b for a, b in zip(kinds, kinds[1:], strict=False)), (name, ev)
        gaps = _gaps(doc)
        short = [g for g in gaps if SHORT[1] - 0.3 < g < SHORT[1] + 1.0]
        long = [g for g in gaps if LONG[1] - 0.3 < g < LONG[1] + 1.0]
        assert len(short) >= 1 and len(long) == 1 and max(gaps) == long[0], (name, gaps)
        h = doc["position_health"]
        assert h["dropouts"] >= 2 and h["gaps"] >= 2 and h["max_gap_s"] > LONG[1] - 0.3, (name, h)
    # the same failsafes (none: a loss shorter than position_timeout is dead reckoned through) and the same ending
    t, m = flights["tags"]["doc"], flights["mocap"]["doc"]
    assert t["failsafes"] == m["failsafes"] == [], (t["failsafes"], m["failsafes"])
    assert t["final_state"] == m["final_state"]
    assert abs(max(_gaps(t)) - max(_gaps(m))) < 0.6, (_gaps(t), _gaps(m))


def test_the_covered_frames_come_and_count_as_no_tags(flights: dict[str, dict[str, Any]]) -> None:
    r = flights["tags"]
    v = r["video"]
    assert v is not None and v["covered"] > 0.5 * 30 * (SHORT[1] + LONG[1]) and v["errors"] == 0, v
    h = r["doc"]["position_health"]
    assert h["decode_errors"] == 0 and h["decoder_resets"] == 0, h  # a dark picture decodes like any other
    assert h["rejected"]["no_tags"] > 0.5 * 30 * (SHORT[1] + LONG[1]), h
    assert h["accepted"] > 100, h


def test_while_covered_dead_reckoning_holds_and_the_estimate_is_on_the_truth_after(
        flights: dict[str, dict[str, Any]]) -> None:
    """The fusion learns the navdata velocity's bias from the fixes before a cover, so dead reckoning
    through it drifts centimetres at most (without that state: the bias times the gap, ~15 cm here)."""
    for name, r in flights.items():
        t = r["errors"]["t"]
        assert t.size > 300, name
        before = _in_window(r, SHORT[0] - 0.5, SHORT[0])
        covered = _in_window(r, LONG[0], LONG[0] + LONG[1])
        after = _in_window(r, LONG[0] + LONG[1] + 1.5, _state_at(r["doc"], "LANDING") - _takeoff(r["doc"]))
        assert before.size and covered.size and after.size, name
        assert float(np.median(before)) < 0.1, (name, np.median(before))  # (converged after the climb)
        peak = float(covered.max())
        assert peak < 0.08, (name, peak)  # 0.15 m with the bias not taken out of the velocity
        assert float(np.median(after)) < 0.05, (name, np.median(after), peak)
    peaks = {n: float(_in_window(r, LONG[0], LONG[0] + LONG[1]).max()) for n, r in flights.items()}
    assert abs(peaks["tags"] - peaks["mocap"]) < 0.06, peaks  # the same dead reckoning
