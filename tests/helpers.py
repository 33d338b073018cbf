"""What several test files share: waiting on a condition, bounded, instead of sleeping and hoping; the
SITL AR.Drone on free loopback ports and its link URI.

Import as ``from helpers import wait_until`` (pytest puts ``tests/`` on the path for its conftest).
"""

from __future__ import annotations

import contextlib
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

from flightctl.links.base import Transport
from flightctl.messages import HOVER_COMMAND, Command, VehicleState
from sitl.server import ArdroneServer

T = TypeVar("T")

POLL_S = 0.005
"""How often :func:`wait_until` asks again [s]: short beside every timeout the tests use."""


def wait_until(predicate: Callable[[], T], timeout: float, what: str, poll: float = POLL_S) -> T:
    """Ask ``predicate()`` every ``poll`` s until it returns a true value, and return that value.

    Asked once more at the deadline, so a condition that became true while the caller was descheduled
    still counts. Not true within ``timeout`` s -> ``AssertionError`` naming ``what`` (say what was
    awaited: "the SITL to take the last step", not "condition") and the last value seen.
    """
    if not timeout > 0.0:
        raise ValueError(f"timeout must be > 0 s, not {timeout}")
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() >= deadline:
            value = predicate()
            if value:
                return value
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what} (last: {value!r})")
        time.sleep(poll)


@contextlib.contextmanager
def sitl_drone(seed: int = 1, **options: Any) -> Iterator[ArdroneServer]:
    """The SITL AR.Drone on free ports of 127.0.0.1 (``options``: :class:`ArdroneServer`'s, e.g.
    ``impair=``), running for the ``with`` block and stopped after it (bounded: 3 s)."""
    srv = ArdroneServer(host="127.0.0.1", at_port=0, navdata_port=0, seed=seed, **options)
    srv.start()
    try:
        yield srv
    finally:
        srv.stop(timeout=3)


@contextlib.contextmanager
def sitl_drone_process(*args: str) -> Iterator[tuple[subprocess.Popen[str], str]]:
    """``python -m sitl.server --ardrone --host 127.0.0.1 ARGS`` in a child process, with the first line it writes
    (its ports); asked to stop (SIGTERM) after the ``with`` block, which then checks that it exited cleanly
    (killed after 5 s otherwise)."""
    p = subprocess.Popen([sys.executable, "-m", "sitl.server", "--ardrone", "--host", "127.0.0.1", *args],
                         stderr=subprocess.PIPE, text=True)
    try:
        assert p.stderr is not None
        yield p, p.stderr.readline()
        p.send_signal(signal.SIGTERM)
        assert p.wait(timeout=5) == 0
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(5)


def ardrone_uri(srv: ArdroneServer, tail: str = "") -> str:
    """``ardrone://`` to the SITL drone ``srv`` (``tail``: appended to the navdata option, e.g. ``,demo``)."""
    return f"ardrone://127.0.0.1?at={srv.at_address[1]}&navdata={srv.navdata_address[1]}{tail}"


def run_until(link: Transport, seconds: float, until: Callable[[VehicleState], bool], what: str,
              cmd: Command | None = HOVER_COMMAND) -> VehicleState:
    """Read ``link`` (and send ``cmd``, unless None) every ~20 ms until ``until(state)``, and return that
    state; AssertionError naming ``what`` and the last state after ``seconds``."""
    last = None
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        st = link.read_state(0.02)
        if st is not None:
            last = st
            if until(st):
                return st
        if cmd is not None:
            link.send(cmd)
    raise AssertionError(f"timed out after {seconds:g} s waiting for {what} (last state: {last})")
