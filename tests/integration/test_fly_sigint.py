"""Ctrl-C during a real `flightctl fly` (a subprocess over UDP to the SITL drone): land, then exit cleanly."""

import json
import signal
import subprocess
import sys
import time

from sitl.server import ArdroneServer


def test_sigint_lands_then_exits_cleanly(tmp_path):
    srv = ArdroneServer(host="127.0.0.1", at_port=0, navdata_port=0, seed=2)
    srv.start()
    proc = None
    try:
        uri = f"ardrone://127.0.0.1?at={srv.at_address[1]}&navdata={srv.navdata_address[1]}"
        out = tmp_path / "fly.json"
        proc = subprocess.Popen([sys.executable, "-m", "flightctl.cli", "fly", "--link", uri, "--mission", "square",
                                 "--no-log", "--json", str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                text=True)
        end = time.monotonic() + 20
        while srv.truth().position[2] < 0.8 and time.monotonic() < end:
            time.sleep(0.1)
        assert srv.truth().position[2] >= 0.8, "never took off"
        time.sleep(2.0)  # into the mission
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
        assert proc.returncode == 0, err[-2000:]
        doc = json.loads(out.read_text())
        assert doc["final_state"] == "LANDED"
        assert "stop" in doc["failsafes"]
        assert any("SIGINT" in e["detail"] for e in doc["events"])
        assert srv.truth().position[2] < 0.05
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)
        srv.stop(timeout=3)
