"""The SITL's programs refuse an address they cannot use with one line and exit 2, like every other bad option:
a port already taken, a port out of range, a MAVLink address of the wrong shape, a CAN interface that does not
exist. Each runs as its own process (as ``flightctl sitl`` starts it), on 127.0.0.1, bounded in time."""

from __future__ import annotations

import socket
import subprocess
import sys

import pytest


def _refused(*argv: str) -> str:
    p = subprocess.run([sys.executable, "-m", *argv], capture_output=True, text=True, timeout=30)
    assert p.returncode == 2, (p.returncode, p.stderr)
    assert "Traceback" not in p.stderr, p.stderr
    lines = [line for line in p.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, p.stderr
    return lines[0]


def test_a_busy_at_port_is_one_line() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        line = _refused("sitl.server", "--ardrone", "--host", "127.0.0.1", "--at-port", str(port),
                        "--navdata-port", "0")
    assert line.startswith("sitl: ") and str(port) in line and "in use" in line


@pytest.mark.parametrize("argv", [
    ("sitl.server", "--ardrone", "--host", "127.0.0.1", "--at-port", "99999", "--navdata-port", "0"),
    ("sitl.lockstep", "--host", "127.0.0.1", "--port", "99999"),
    ("sitl.mavlink_vehicle", "udpout:127.0.0.1:99999"),
])
def test_a_port_out_of_range_is_one_line(argv: tuple[str, ...]) -> None:
    line = _refused(*argv)
    assert "99999" in line


def test_a_can_interface_that_does_not_exist_is_one_line() -> None:
    line = _refused("sitl.can_vehicle", "--can", "bogus/x")
    assert "bogus" in line
