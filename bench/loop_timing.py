"""Loop timing at 100 Hz against the SITL drone over loopback UDP, JSON on stdout.

Runs the one loop with the wall clock for ``--duration`` seconds of hover mission (default 30 s)
through the real AR.Drone driver against ``python -m sitl.server`` (a separate process, as in a
real deployment), and side by side the same loop over ``inproc://`` (no UDP) as the baseline.
Reports period jitter (lateness after each deadline) p50/p99/max, overruns, and the per-stage time
split. Targets: p99 jitter < 1 ms, zero overruns.
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from flightctl.fly import run_fly
from flightctl.messages import STAGES
from flightctl.metrics import percentile_summary


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _mission(duration: float) -> Path:
    f = Path(tempfile.mkdtemp()) / "bench-hover.toml"
    f.write_text(f'[mission]\nname = "bench-hover"\n[[leg]]\nx = 0.0\ny = 0.0\nz = 1.0\nhold_s = {duration}\n')
    return f


def _case(doc: dict[str, Any], log: Any) -> dict[str, Any]:
    return {"jitter_us": doc["loop"]["jitter_us"], "overruns": doc["loop"]["overruns"],
            "steps": doc["loop"]["steps"], "compute_us": doc["loop"]["compute_us"],
            "final_state": doc["final_state"], "stage_us": log}


def _fly(uri: str, mission: Path, duration: float) -> dict[str, Any]:
    stages: dict[str, list[float]] = {s: [] for s in STAGES}
    import flightctl.fly as fly_mod

    orig = fly_mod.Loop.step

    def step(self: Any) -> Any:
        rec = orig(self)
        for s in STAGES:
            stages[s].append(rec.stage_us[s])
        return rec

    fly_mod.Loop.step = step  # type: ignore[method-assign]
    try:
        doc = run_fly(uri, mission, install_signals=False, max_duration=duration + 30.0)
    finally:
        fly_mod.Loop.step = orig  # type: ignore[method-assign]
    split = {s: percentile_summary(v) for s, v in stages.items() if v}
    return _case(doc, split)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=30.0, help="hover time [s]")
    args = ap.parse_args()
    mission = _mission(args.duration)
    at, nav = _free_port(), _free_port()
    sitl = subprocess.Popen([sys.executable, "-m", "sitl.server", "--ardrone", "--host", "127.0.0.1",
                             "--at-port", str(at), "--navdata-port", str(nav)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        time.sleep(0.5)
        ardrone = _fly(f"ardrone://127.0.0.1?at={at}&navdata={nav}", mission, args.duration)
    finally:
        sitl.terminate()
        sitl.wait(timeout=5)
    inproc = _fly("inproc://", mission, args.duration)
    out = {
        "rate_hz": 100.0,
        "hover_s": args.duration,
        "cases": {"ardrone_sitl_udp": ardrone, "inproc_wallclock": inproc},
        "ratios": {"jitter_p99_udp_over_inproc": ardrone["jitter_us"]["p99"] / max(inproc["jitter_us"]["p99"], 1e-3)},
        "targets": {"jitter_p99_us": 1000, "overruns": 0},
    }
    json.dump(out, sys.stdout, indent=1)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
