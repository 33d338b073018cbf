"""``fly --position`` through a stalled loop and with the mocap's heading, against the SITL drone on
127.0.0.1 (real UDP for AT, navdata and ODOMETRY; the navdata velocity biased): the loop stops for 0.3 s in
the middle of a leg while the drone flies on, and the fixes measured behind the stall still correct the
state at their own time; the mocap's yaw is taken as the heading the horizontal loops are closed in."""

from __future__ import annotations

import socket
import time
from pathlib import Path
from typing import Any

from flightctl.fly import run_fly
from flightctl.logs.review import summary
from sitl.server import ArdroneServer, MocapSender

MISSION = """
[mission]
name = "short"
[[leg]]
x = 1.2
y = 0.0
z = 1.0
hold_s = 4.0
[[leg]]
x = 1.2
y = 0.8
z = 1.0
hold_s = 3.0
"""
BIAS = (0.05, -0.03)
STALL_S = 0.3


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _fly(d: Path, query: str = "") -> dict[str, Any]:
    m = d / "short.toml"
    m.write_text(MISSION)
    port = _free_udp_port()
    mocap = MocapSender(f"udpout:127.0.0.1:{port}", rate=100.0, noise=0.002, latency=0.02, seed=3)
    srv = ArdroneServer(at_port=0, navdata_port=0, seed=1, truth_log=d / "truth.mcap", velocity_bias=BIAS, mocap=mocap)
    stalled: dict[str, float] = {}

    def stall_once() -> bool:  # called after every period: stop the loop once, mid-way along the first leg
        if not stalled and srv.truth().position[0] > 0.4:
            stalled["x"] = srv.truth().position[0]
            time.sleep(STALL_S)
            stalled["x_after"] = srv.truth().position[0]
        return False

    srv.start()
    try:
        uri = f"ardrone://127.0.0.1?at={srv.at_address[1]}&navdata={srv.navdata_address[1]}"
        doc = run_fly(uri, m, install_signals=False, max_duration=40.0, log=d / "flight.mcap",
                      position=f"mavlink://udpin:127.0.0.1:{port}{query}", stop=stall_once)
    finally:
        srv.stop(timeout=3)
    assert doc["final_state"] == "LANDED"
    return {"doc": doc, "stalled": stalled, "summary": summary(d / "flight.mcap", truth=d / "truth.mcap")}


def test_fixes_behind_a_stalled_loop_keep_the_estimate_on_the_truth(tmp_path: Path) -> None:
    r = _fly(tmp_path)
    st = r["stalled"]
    assert st and st["x_after"] - st["x"] > 0.05  # the drone flew on while the loop stood still
    ee = r["summary"]["estimate_error"]
    assert max(ee["rmse"][ax] for ax in "xyz") < 0.01, ee
    assert max(ee["max"][ax] for ax in "xy") < 0.04, ee  # 0.2 m behind the stall when it counted periods
    h = r["doc"]["position_health"]
    assert h["gate_resets"] == 0 and h["older_than_history"] <= 5, h
    assert h["heading_fixes"] > 500 and abs(h["heading_offset_rad"]) < 0.02  # the SITL's navdata heading is true
