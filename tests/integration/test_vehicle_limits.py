"""The controller flies the AR.Drone within its own limits: each shipped mission (hover, square, sine) flown
by ``fly`` through the real driver against the SITL drone on 127.0.0.1, judged by the SITL's truth log. The
MPCs plan with the drone's configured ``euler_angle_max`` and ``control_vz_max`` (not the paper's printed
25 m/s), the firmware flies its own take-off and the controller takes over from the measured climb: no leg
overshoots its altitude by more than 10 %, the take-off included."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from helpers import ardrone_uri, sitl_drone

from flightctl.fly import run_fly
from flightctl.logs.review import align_truth, read_log, read_truth
from flightctl.mission import SineLeg, load_mission

MISSIONS = ("hover", "square", "sine")
TAKEOFF_ALT = 1.0  # [m] flight.toml [takeoff] altitude: the hold between the take-off and the mission


def leg_overshoots(flight: Path, truth: Path, mission: str) -> list[dict[str, Any]]:
    """Per leg (the take-off and its hold, then each mission leg): its altitude, and how far the true
    altitude went past it in the direction of the step into it (up for a climb or a level leg, down for a
    descent) [m and % of the altitude]."""
    log = read_log(flight)
    al = align_truth(log, read_truth(truth))
    states = log.messages["/state"]
    t = np.array([float(s["t"]) for s in states])
    fs = [s.get("flight_state") for s in states]
    t_takeoff = t[fs.index("TAKING_OFF")]
    t_mission = t[fs.index("MISSION")]
    t_end = max(ti for ti, f in zip(t, fs, strict=True) if f == "MISSION")
    ms = load_mission(mission)
    legs = [("take-off", t_takeoff, t_mission, TAKEOFF_ALT, 0.0)]
    previous = TAKEOFF_ALT
    for i, (leg, start) in enumerate(zip(ms.legs, ms.starts, strict=True)):
        z, dur = (leg.center[2], leg.duration_s) if isinstance(leg, SineLeg) else (leg.z, leg.hold_s)
        legs.append((f"leg {i + 1}", t_mission + start, min(t_mission + start + dur, t_end + 1e-6), z, previous))
        previous = z
    out = []
    for name, a, b, z, z_before in legs:
        zz = al.truth_at(t[(t >= a) & (t < b)])[:, 2]
        zz = zz[np.isfinite(zz)]
        assert zz.size > 50, name
        over = max(0.0, float(zz.max() - z) if z >= z_before else float(z - zz.min()))
        out.append({"leg": name, "z": z, "overshoot_m": over, "overshoot_pct": 100.0 * over / z})
    return out


@pytest.mark.parametrize("mission", MISSIONS)
def test_no_leg_overshoots_its_altitude(mission: str, tmp_path: Path) -> None:
    flight, truth = tmp_path / "flight.mcap", tmp_path / "truth.mcap"
    with sitl_drone(truth_log=truth) as srv:
        doc = run_fly(ardrone_uri(srv), mission, install_signals=False, max_duration=90.0, log=flight)
    assert doc["final_state"] == "LANDED" and doc["failsafes"] == []
    legs = leg_overshoots(flight, truth, mission)
    assert len(legs) == len(load_mission(mission).legs) + 1
    worst = max(legs, key=lambda leg: leg["overshoot_pct"])
    assert worst["overshoot_pct"] <= 10.0, legs
    limits = [e["detail"] for e in doc["events"] if e["kind"] == "vehicle_limits"]
    assert limits == ["pitch u_max 0.5236 -> 0.52 rad; roll u_max 1.047 -> 0.52 rad; vertical u_max 25 -> 1 m/s"]
    # and the MPCs asked for nothing the drone would clip (the fuzzy feed-forward rides on top of v_z_in)
    cmds = [c for c in read_log(flight).messages["/command"] if not c.get("hover")]
    assert cmds
    assert max(abs(float(c["theta_in"])) for c in cmds) <= 0.52 + 1e-9
    assert max(abs(float(c["phi_in"])) for c in cmds) <= 0.52 + 1e-9
    assert max(abs(float(c["v_z_in"]) - float(c.get("u_F") or 0.0)) for c in cmds) <= 1.0 + 1e-9
