"""External position (mocap) against dead reckoning: the square mission over ardrone:// against the SITL
drone with an optical-flow velocity bias, judged by the SITL's truth log. Prints JSON.

Each case runs the three programs a user would run, on 127.0.0.1::

    flightctl sitl --ardrone --at-port A --navdata-port N --seed 1 --velocity-bias 0.05,-0.03 --truth-log T.mcap
                   [--mocap udpout:127.0.0.1:P --mocap-rate 100 --mocap-noise 0.002 --mocap-latency 0.02
                    --mocap-dropout D]
    flightctl fly --link 'ardrone://127.0.0.1?at=A&navdata=N' --mission square --log F.mcap --json FLY.json
                  [--position mavlink://udpin:127.0.0.1:P]
    flightctl log summary F.mcap --truth T.mcap --json SUMMARY.json

and reports ``estimate_error`` (estimate minus truth, every MISSION step): RMSE per axis and its 3-D norm
``rmse_3d`` = sqrt(rmse_x^2 + rmse_y^2 + rmse_z^2), against the targets (mocap <= 0.05 m, mocap with
10 % loss <= 0.08 m), the tracking RMSE against the truth, the fly's overruns, and the fusion's health
(fixes fused, gated and slewed, those older than its history, the mocap yaw's heading fixes and the
heading offset it found). Cases: ``dead_reckoning`` (no --position), ``mocap``, ``mocap_loss10``.

    python bench/mocap.py [--cases dead_reckoning,mocap,mocap_loss10] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
CASES: dict[str, dict[str, Any]] = {
    "dead_reckoning": {"mocap": False, "dropout": 0.0, "target": None},
    "mocap": {"mocap": True, "dropout": 0.0, "target": 0.05},
    "mocap_loss10": {"mocap": True, "dropout": 0.1, "target": 0.08},
}
BIAS = "0.05,-0.03"


def _port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _flightctl(*args: str) -> list[str]:
    return [sys.executable, "-m", "flightctl.cli", *args]


def run_case(name: str, d: Path) -> dict[str, Any]:
    case = CASES[name]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
    at, nav, mport = _port(), _port(), _port()
    truth, flight, fly_json, summ = (d / f"{name}-truth.mcap", d / f"{name}.mcap", d / f"{name}-fly.json",
                                     d / f"{name}-summary.json")
    sitl = ["sitl", "--ardrone", "--at-port", str(at), "--navdata-port", str(nav), "--seed", "1",
            "--velocity-bias", BIAS, "--truth-log", str(truth)]
    fly = ["fly", "--link", f"ardrone://127.0.0.1?at={at}&navdata={nav}", "--mission", "square", "--log", str(flight),
           "--json", str(fly_json), "--max-duration", "90"]
    if case["mocap"]:
        sitl += ["--mocap", f"udpout:127.0.0.1:{mport}", "--mocap-rate", "100", "--mocap-noise", "0.002",
                 "--mocap-latency", "0.02", "--mocap-dropout", str(case["dropout"])]
        fly += ["--position", f"mavlink://udpin:127.0.0.1:{mport}"]
    proc = subprocess.Popen(_flightctl(*sitl), env=env, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)
    try:
        assert proc.stderr is not None
        line = proc.stderr.readline()  # "sitl: AR.Drone on ..." once the sockets are bound
        if "AR.Drone on" not in line:
            raise RuntimeError(f"sitl did not start: {line}")
        subprocess.run(_flightctl(*fly), env=env, cwd=ROOT, check=True, timeout=180, stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL)
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
    subprocess.run(_flightctl("log", "summary", str(flight), "--truth", str(truth), "--json", str(summ)), env=env,
                   cwd=ROOT, check=True, timeout=120, stdout=subprocess.DEVNULL)
    s = json.loads(summ.read_text())
    fd = json.loads(fly_json.read_text())
    ee = s["estimate_error"]
    rmse = {ax: round(float(ee["rmse"][ax]), 4) for ax in "xyz"}
    r3 = round(math.sqrt(sum(v * v for v in rmse.values())), 4)
    out: dict[str, Any] = {
        "commands": [" ".join(["flightctl", *sitl]), " ".join(["flightctl", *fly]),
                     f"flightctl log summary {flight} --truth {truth}"],
        "final_state": fd["final_state"],
        "estimate_rmse_m": rmse, "estimate_max_m": {ax: round(float(ee["max"][ax]), 4) for ax in "xyz"},
        "rmse_3d_m": r3, "steps": ee["steps"],
        "target_m": case["target"], "pass": None if case["target"] is None else r3 <= case["target"],
        "tracking_rmse_truth_m": {ax: round(float(v), 4) for ax, v in s["truth_metrics"]["rmse"].items()},
        "overruns": fd["loop"]["overruns"],
    }
    if "position_health" in fd:
        h = fd["position_health"]
        out["position_health"] = {k: h[k] for k in ("accepted", "rate_hz", "age_p50_s", "gaps", "max_gap_s", "rejected",
                                                    "fused", "gated", "slewed", "dropouts", "gate_resets",
                                                    "older_than_history", "heading_fixes", "heading_offset_rad")
                                  if k in h}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--keep", metavar="DIR", help="keep the logs in DIR")
    args = ap.parse_args(argv)
    names = [c for c in args.cases.split(",") if c]
    for n in names:
        if n not in CASES:
            ap.error(f"unknown case {n!r}; known: {', '.join(CASES)}")
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(args.keep) if args.keep else Path(tmp)
        d.mkdir(parents=True, exist_ok=True)
        results = {n: run_case(n, d) for n in names}
    doc = {"bench": "mocap", "mission": "square", "velocity_bias": BIAS,
           "mocap": {"rate_hz": 100, "noise_m": 0.002, "latency_s": 0.02}, "cases": results,
           "duration_s": round(time.monotonic() - t0, 1)}
    print(json.dumps(doc, indent=2))
    return 0 if all(r["pass"] in (None, True) for r in results.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
