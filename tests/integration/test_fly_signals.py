"""Signals at every moment of a real `flightctl fly` (a subprocess on 127.0.0.1): before the flight one
line and out within a second, never a traceback; while landing a second Ctrl-C keeps landing."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time

import pytest
from helpers import ardrone_uri, wait_until

from sitl.server import ArdroneServer


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _fly(uri: str, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "flightctl.cli", "fly", "--link", uri, "--mission", "hover",
                             "--no-log", *extra], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def _ends_within(proc: subprocess.Popen[str], seconds: float) -> tuple[float, str]:
    t0 = time.monotonic()
    try:
        _, err = proc.communicate(timeout=seconds + 5.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)
    return time.monotonic() - t0, err


@pytest.mark.parametrize(("sig", "name"), [(signal.SIGINT, "SIGINT"), (signal.SIGTERM, "SIGTERM"),
                                           (signal.SIGHUP, "SIGHUP")])
def test_a_signal_while_waiting_for_the_vehicle_ends_fly_at_once_in_one_line(sig: int, name: str) -> None:
    # a silent "drone": the test holds its navdata port and never answers, so fly keeps asking for
    # navdata (connect_timeout 3 s); its first request proves it is opening the link
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as navdata:
        navdata.bind(("127.0.0.1", 0))
        navdata.settimeout(60.0)
        uri = f"ardrone://127.0.0.1?at={_free_udp_port()}&navdata={navdata.getsockname()[1]}"
        proc = _fly(uri)
        try:
            navdata.recvfrom(64)
        except TimeoutError:
            proc.kill()
            raise AssertionError("fly never asked for navdata: " + proc.communicate()[1]) from None
        proc.send_signal(sig)
        took, err = _ends_within(proc, 1.0)
    assert took <= 2.0, err  # within a second, plus the interpreter's own exit on a loaded machine
    assert proc.returncode == 128 + sig, err
    assert "Traceback" not in err
    lines = [line for line in err.splitlines() if line.strip()]
    assert lines[-1] == f"flightctl: stopped by {name} while the link opened: nothing was commanded", err


def test_ctrl_c_during_start_up_is_one_line_never_a_traceback() -> None:
    uri = f"ardrone://127.0.0.1?at={_free_udp_port()}&navdata={_free_udp_port()}"
    proc = _fly(uri)
    time.sleep(0.6)  # importing and building the controller
    proc.send_signal(signal.SIGINT)
    took, err = _ends_within(proc, 1.0)
    assert took <= 2.0, err  # within a second, plus the interpreter's own exit on a loaded machine
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert len([line for line in err.splitlines() if line.strip()]) == 1, err


def test_a_second_ctrl_c_while_landing_keeps_landing(tmp_path) -> None:
    srv = ArdroneServer(host="127.0.0.1", at_port=0, navdata_port=0, seed=3)
    srv.start()
    proc = None
    try:
        out = tmp_path / "fly.json"
        proc = _fly(ardrone_uri(srv), "--json", str(out))
        wait_until(lambda: srv.truth().position[2] >= 0.8, 20.0, "the drone to take off to 0.8 m")
        proc.send_signal(signal.SIGINT)
        wait_until(lambda: srv.truth().velocity[2] < -0.1, 5.0, "the drone to start its descent")
        proc.send_signal(signal.SIGINT)  # again, while landing
        _, err = proc.communicate(timeout=30)
        assert proc.returncode == 0, err[-2000:]
        assert "SIGINT: still landing; kill from the ground station to stop the motors" in err
        doc = json.loads(out.read_text())
        assert doc["final_state"] == "LANDED" and doc["failsafes"] == ["stop"]
        assert srv.truth().position[2] < 0.05
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)
        srv.stop(timeout=3)
