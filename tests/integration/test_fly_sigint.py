"""Ctrl-C during a real `flightctl fly` (a subprocess over UDP to the SITL drone): land, then exit cleanly."""

import json
import signal
import subprocess
import sys

from helpers import ardrone_uri, wait_until

from sitl.server import ArdroneServer


def test_sigint_lands_then_exits_cleanly(tmp_path):
    srv = ArdroneServer(host="127.0.0.1", at_port=0, navdata_port=0, seed=2)
    srv.start()
    proc = None
    try:
        uri = ardrone_uri(srv)
        out = tmp_path / "fly.json"
        proc = subprocess.Popen([sys.executable, "-m", "flightctl.cli", "fly", "--link", uri, "--mission", "square",
                                 "--no-log", "--json", str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                text=True)
        wait_until(lambda: srv.truth().position[2] >= 0.8, 20.0, "the drone to take off to 0.8 m")
        # into the mission: on its first leg, toward x = 1.5 m
        wait_until(lambda: srv.truth().position[0] > 0.3, 20.0, "the square mission to fly the drone past x = 0.3 m")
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
