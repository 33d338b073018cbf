"""``fly --position mavlink://`` against the SITL drone's mocap on 127.0.0.1: real UDP both ways (AT and
navdata to the drone, ODOMETRY from its mocap bridge), the navdata velocity biased so dead reckoning
drifts; the truth log judges the fused estimate. And ``flightctl sitl --ardrone --mocap`` as a program."""

from __future__ import annotations

import io
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from flightctl.fly import run_fly
from flightctl.logs.review import read_log, summary
from protocols.mavlink import new_codec, parse_datagram
from protocols.mocap import decode_position
from sitl.server import ArdroneServer, MocapSender

MISSION = """
[mission]
name = "short"
[[leg]]
x = 0.8
y = 0.0
z = 1.0
hold_s = 3.0
[[leg]]
x = 0.8
y = 0.6
z = 1.0
hold_s = 3.0
"""
BIAS = (0.05, -0.03)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _fly(d: Path, dropout: float) -> dict[str, Any]:
    status = io.StringIO()
    m = d / "short.toml"
    m.write_text(MISSION)
    port = _free_udp_port()
    mocap = MocapSender(f"udpout:127.0.0.1:{port}", rate=100.0, noise=0.002, latency=0.02, dropout=dropout, seed=3)
    srv = ArdroneServer(at_port=0, navdata_port=0, seed=1, truth_log=d / "truth.mcap", velocity_bias=BIAS, mocap=mocap)
    srv.start()
    t0 = time.monotonic()
    try:
        uri = f"ardrone://127.0.0.1?at={srv.at_address[1]}&navdata={srv.navdata_address[1]}"
        doc = run_fly(uri, m, install_signals=False, max_duration=40.0, log=d / "flight.mcap",
                      position=f"mavlink://udpin:127.0.0.1:{port}", status=status)
    finally:
        srv.stop(timeout=3)
    assert time.monotonic() - t0 < 60.0
    assert doc["final_state"] == "LANDED"
    return {"doc": doc, "status": status.getvalue(), "mocap": dict(mocap.stats),
            "summary": summary(d / "flight.mcap", truth=d / "truth.mcap"),
            "log": d / "flight.mcap"}


@pytest.fixture(scope="module")
def clean(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    return _fly(tmp_path_factory.mktemp("mocap"), 0.0)


def test_the_status_line_shows_the_fused_position_not_the_dead_reckoned_one(clean: dict[str, Any]) -> None:
    states = {round(m["t"], 2): m for m in read_log(clean["log"]).messages["/state"]}
    line = re.compile(r"\[\s*([\d.]+) s\] (\w+)\s+pos \(([-+\d.]+), ([-+\d.]+), ([-+\d.]+)\) m")
    shown = [(float(g[0]), g[1], tuple(float(v) for v in g[2:])) for g in line.findall(clean["status"])]
    flown = [(t, pos) for t, state, pos in shown if state == "MISSION" and round(t, 2) in states]
    assert flown, clean["status"]
    drifted = 0.0
    for t, pos in flown:
        st = states[round(t, 2)]
        est = (st["estimate"]["x"], st["estimate"]["y"], st["estimate"]["z"])
        assert pos == pytest.approx(est, abs=0.006), (t, pos, est)
        meas = st["measured"]["position"] if st.get("measured") else None
        if meas is not None:
            drifted = max(drifted, abs(meas["x"] - est[0]), abs(meas["y"] - est[1]))
    assert drifted > 0.02  # the link's own x, y drifted with the velocity's bias: not what is shown


def test_fused_estimate_matches_the_truth_despite_the_velocity_bias(clean: dict[str, Any]) -> None:
    ee = clean["summary"]["estimate_error"]
    assert ee["steps"] > 400
    for ax in "xyz":
        assert ee["rmse"][ax] < 0.03, ee  # dead reckoning drifts decimetres here (test_truth_log)
    h = clean["doc"]["position_health"]
    assert h["uri"].startswith("mavlink://udpin:127.0.0.1:") and h["clock"] == "monotonic"
    assert h["accepted"] > 500 and h["fused"] > 500 and h["rate_hz"] > 50
    assert 0.015 <= h["age_p50_s"] < 0.1  # the 20 ms latency, measured from the message's own time
    assert h["accepted"] <= clean["mocap"]["sent"]


def test_position_health_and_events_are_in_the_log(clean: dict[str, Any]) -> None:
    log = read_log(clean["log"])
    logged = json.loads(log.metadata["result"]["position_health"])
    assert logged == clean["doc"]["position_health"]
    assert {"rate_hz", "age_s", "gaps", "rejected", "gated"} <= set(logged)
    health_events = [e for e in log.messages["/events"] if e["kind"] == "position_health"]
    assert health_events and " Hz, age " in health_events[-1]["detail"]


def test_with_ten_percent_mocap_loss(tmp_path: Path) -> None:
    r = _fly(tmp_path, 0.1)
    ee = r["summary"]["estimate_error"]
    assert max(ee["rmse"][ax] for ax in "xyz") < 0.04, ee
    assert r["mocap"]["dropped"] > 0.05 * r["mocap"]["sampled"]
    h = r["doc"]["position_health"]
    assert h["accepted"] < r["mocap"]["sampled"] and h["rate_hz"] > 40


def test_sitl_cli_mocap_sends_odometry(tmp_path: Path) -> None:
    at, nav, port = _free_udp_port(), _free_udp_port(), _free_udp_port()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(Path(__file__).parents[2]),
                                                                     os.environ.get("PYTHONPATH")]))}
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
        rx.bind(("127.0.0.1", port))
        rx.settimeout(10.0)
        proc = subprocess.Popen(
            [sys.executable, "-m", "flightctl.cli", "sitl", "--ardrone", "--at-port", str(at), "--navdata-port",
             str(nav), "--mocap", f"udpout:127.0.0.1:{port}", "--mocap-rate", "50", "--mocap-noise", "0.001",
             "--mocap-latency", "0.03", "--mocap-dropout", "0.2", "--seed", "2"],
            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            fixes = []
            t_end = time.monotonic() + 10.0
            while len(fixes) < 30 and time.monotonic() < t_end:
                data, _ = rx.recvfrom(2048)
                recv_us = time.monotonic_ns() // 1000
                for m in parse_datagram(new_codec(), data)[0]:
                    f = decode_position(m)
                    assert f is not None and f.kind == "ODOMETRY"
                    fixes.append((f, recv_us))
        finally:
            proc.send_signal(signal.SIGINT)
            try:
                _, err = proc.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                _, err = proc.communicate()
    assert proc.returncode == 0, err
    assert len(fixes) >= 30
    for f, recv_us in fixes:  # landed at the origin, stamped with the shared monotonic clock 30 ms back
        assert abs(f.position[0]) < 0.01 and abs(f.position[1]) < 0.01 and abs(f.position[2]) < 0.01
        assert f.sigma == pytest.approx((0.001,) * 3, rel=1e-4)
        assert 0.025 <= (recv_us - f.t_source_us) * 1e-6 < 0.5
    dt = [(b[0].t_source_us - a[0].t_source_us) * 1e-6 for a, b in zip(fixes, fixes[1:], strict=False)]
    assert min(dt) >= 0.015 and max(dt) >= 0.035  # 50 Hz, with a pose left out now and then
    assert "mocap ODOMETRY to udpout" in err and "mocap {'sampled'" in err


def test_gcs_face_reports_the_fused_position(tmp_path: Path) -> None:
    import threading

    from pymavlink import mavutil

    m = tmp_path / "short.toml"
    m.write_text(MISSION)
    port, gport = _free_udp_port(), _free_udp_port()
    gs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gport}", source_system=255, dialect="common")
    last: dict[str, Any] = {}
    stop = threading.Event()

    named: dict[str, float] = {}

    def listen() -> None:
        while not stop.is_set():
            msg = gs.recv_match(type=["LOCAL_POSITION_NED", "NAMED_VALUE_FLOAT"], blocking=True, timeout=0.1)
            if msg is None:
                continue
            if msg.get_type() == "NAMED_VALUE_FLOAT":
                named[msg.name.rstrip("\x00")] = msg.value
                continue
            last["msg"] = msg
            last["n"] = last.get("n", 0) + 1

    mocap = MocapSender(f"udpout:127.0.0.1:{port}", rate=100.0, noise=0.001, latency=0.02, seed=4)
    srv = ArdroneServer(at_port=0, navdata_port=0, seed=1, truth_log=tmp_path / "truth.mcap", velocity_bias=BIAS,
                        mocap=mocap)
    th = threading.Thread(target=listen, daemon=True)
    srv.start()
    th.start()
    try:
        uri = f"ardrone://127.0.0.1?at={srv.at_address[1]}&navdata={srv.navdata_address[1]}"
        doc = run_fly(uri, m, install_signals=False, max_duration=40.0, log=tmp_path / "flight.mcap",
                      gcs=f"udpout:127.0.0.1:{gport}", position=f"mavlink://udpin:127.0.0.1:{port}")
        truth = srv.truth()
    finally:
        stop.set()
        th.join(timeout=5)
        srv.stop(timeout=3)
        gs.close()
    assert doc["final_state"] == "LANDED" and last.get("n", 0) > 20
    lp = last["msg"]  # NED: x = x, y = -y
    assert abs(lp.x - truth.position[0]) < 0.05 and abs(-lp.y - truth.position[1]) < 0.05
    # the link's own dead reckoning drifted away from where the face says the vehicle is
    s = summary(tmp_path / "flight.mcap", truth=tmp_path / "truth.mcap")
    assert s["measured_error"]["mean"]["x"] > 0.15
    # the source's health reaches the ground station as named values (1 Hz)
    assert set(named) >= {"POS_RATE", "POS_AGE", "POS_GAPS", "POS_REJECT", "POS_DR"}, named
    assert named["POS_RATE"] > 50 and 0.0 <= named["POS_AGE"] < 0.2 and named["POS_DR"] == 0.0


class OffsetMocap(MocapSender):
    """A mocap whose origin is not where the drone stands: every pose shifted by ``offset`` [m]."""

    def __init__(self, *args: Any, offset: tuple[float, float, float], **kw: Any) -> None:
        super().__init__(*args, **kw)
        self.offset = offset

    def step(self, now: float, truth: Any) -> Any:
        from dataclasses import replace

        p, o = truth.position, self.offset
        return super().step(now, replace(truth, position=(p[0] + o[0], p[1] + o[1], p[2] + o[2])))


def test_a_start_outside_the_geofence_by_the_mocap_is_refused() -> None:
    # the drone stands 3.6 m from the mocap's origin, beyond the 3 m fence: its odometry says (0, 0, 0), the
    # fixes say outside, and the fence is in the mocap's frame: no take-off
    port = _free_udp_port()
    mocap = OffsetMocap(f"udpout:127.0.0.1:{port}", rate=100.0, noise=0.002, seed=3, offset=(3.6, 0.0, 0.0))
    srv = ArdroneServer(at_port=0, navdata_port=0, seed=1, mocap=mocap)
    srv.start()
    try:
        uri = f"ardrone://127.0.0.1?at={srv.at_address[1]}&navdata={srv.navdata_address[1]}"
        doc = run_fly(uri, "hover", install_signals=False, max_duration=15.0,
                      position=f"mavlink://udpin:127.0.0.1:{port}")
        with srv.lock:
            flew = srv.firmware.airborne
    finally:
        srv.stop(timeout=3)
    assert doc["failsafes"] == ["preflight"], doc["events"]
    assert any(e["kind"] == "failsafe" and "outside the geofence" in e["detail"] for e in doc["events"]), doc["events"]
    assert not [e for e in doc["events"] if e["kind"] == "state" and "TAKING_OFF" in e["detail"]]
    assert not flew and doc["final_state"] == "LANDED"
