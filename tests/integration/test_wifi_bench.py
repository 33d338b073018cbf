"""The Wi-Fi benchmark's first target, one flight: `bench/wifi.py` flies the square mission over
``ardrone://`` against the SITL drone on 127.0.0.1 at 10 % loss, 20 +- 10 ms delay and 0.3 s outages
every 5 s (both directions, seeded), and the flight takes off, lands and takes no failsafe that lands.
Timing-free assertions only (the true RMSE bound is the benchmark's, not this test's)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from flightctl.runtime.flight import TRANSITIONS, Do

ROOT = Path(__file__).resolve().parents[2]
CELL = "loss=0.1,delay=20ms,jitter=10ms,outage=0.3s/5s"


def test_square_over_lossy_delayed_link_with_outages_takes_off_and_lands(tmp_path):
    out = tmp_path / "wifi.json"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run([sys.executable, str(ROOT / "bench" / "wifi.py"), "--cell", CELL, "--seeds", "1",
                           "--out", str(out)], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    doc = json.loads(out.read_text())
    (flight,) = doc["flights"]
    assert flight["cell"] == CELL and flight["seed"] == 1
    # the link really was bad: datagrams lost both ways, outages, navdata overtaking itself
    imp = flight["impairment"]
    assert imp["up"]["lost"] > 0 and imp["down"]["lost"] > 0
    assert imp["up"]["lost_outage"] > 0 and imp["outages"] >= 3
    assert imp["down"]["reordered"] > 0
    # the target: take-off reaches the air, the flight lands, no failsafe that lands fires
    landers = {t.failsafe for t in TRANSITIONS if t.failsafe and t.do == Do.LAND}
    assert "link_lost_land" in landers and "takeoff_timeout" in landers
    assert flight["took_off"], flight["events"]
    assert flight["final_state"] == "LANDED", flight["events"]
    assert not landers & set(flight["failsafes"]), flight["failsafes"]
    assert any("mission complete" in e["detail"] for e in flight["events"]), flight["events"]
    target = doc["summary"]["targets"]["wifi_10pct_20ms_outages"]
    assert target["flights"] == 1
    assert not [w for w in target["failed"] if "RMSE" not in w and "clean" not in w], target["failed"]
