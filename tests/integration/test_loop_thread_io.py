"""The loop thread does no file I/O and sends on no socket but its own during a flight with the
ground-station face and MAVLink signing on: the signing state is saved by a thread of its own, a
live MPC parameter is built by the bridge's worker and swapped in between two steps.

An audit hook (``sys.addaudithook``) watches the thread that runs ``run_fly`` (its loop runs on the
calling thread) from the first period to the bridge's close: ``open`` (also ``os.open``, so
``tempfile.mkstemp``), renames, and ``socket.sendto`` on any socket but the GCS server's (its
non-blocking sends of the face's output are the loop's by design, like the link's). ``os.fsync`` has
no audit event: it is wrapped. Audit hooks cannot be removed: the hook is a no-op once the test ends.
"""

from __future__ import annotations

import os
import socket
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

import flightctl.gcs.bridge as bridge_mod
from flightctl.fly import run_fly
from flightctl.runtime.clock import LockstepClock
from flightctl.signing import load_state, state_path
from protocols.mavlink import new_codec
from protocols.mavlink_signing import enable_signing, signing_timestamp

KEY = bytes(range(1, 33))
MISSION = """
[mission]
name = "loop-thread-io"
[[leg]]
x = 0.3
y = 0.0
z = 1.0
hold_s = {hold_s}
"""
WATCHED = ("open", "os.rename", "os.replace", "os.remove", "tempfile.mkstemp", "os.fsync", "socket.sendto")


class _Watch:
    """What the watched thread did while ``on``; one hook for the whole process (never removed)."""

    def __init__(self) -> None:
        self.on = False
        self.ident = -1
        self.allowed_sockets: set[int] = set()
        self.seen: list[tuple[str, str]] = []

    def hook(self, event: str, args: tuple[Any, ...]) -> None:
        if not self.on or event not in WATCHED or threading.get_ident() != self.ident:
            return
        if event == "socket.sendto" and id(args[0]) in self.allowed_sockets:
            return
        self.seen.append((event, repr(args)[:200]))


_WATCH: list[_Watch] = []


def _hook(event: str, args: tuple[Any, ...]) -> None:
    if _WATCH:
        _WATCH[-1].hook(event, args)


@pytest.fixture
def watch(monkeypatch: pytest.MonkeyPatch) -> Iterator[_Watch]:
    if not getattr(sys, "_flightctl_loop_io_hook", False):
        sys.addaudithook(_hook)
        sys._flightctl_loop_io_hook = True  # type: ignore[attr-defined]
    w = _Watch()
    real_fsync = os.fsync

    def fsync(fd: int) -> None:
        w.hook("os.fsync", (fd,))
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    _WATCH.append(w)
    try:
        yield w
    finally:
        w.on = False
        _WATCH.clear()  # the hook stays installed and does nothing from now on


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.parametrize("paced", [False, True], ids=["lockstep", "wall-clock"])
def test_the_loop_thread_does_no_file_io_and_sends_only_on_its_own_sockets(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, watch: _Watch, paced: bool) -> None:
    """In lockstep (12 s of hold, in a few wall seconds) and behind the wall clock (4 s of hold, in
    real time: the helpers then work in the loop's sleeps, the loop runs as ``fly`` runs it)."""
    key_path = tmp_path / "gcs.key"
    key_path.write_text(KEY.hex() + "\n")
    key_path.chmod(0o600)
    mission = tmp_path / "m.toml"
    mission.write_text(MISSION.format(hold_s=4.0 if paced else 12.0))
    port = _free_port()

    real_server = bridge_mod.GcsServer

    class Server(real_server):  # type: ignore[misc, valid-type]
        """The bridge's GCS server; its socket is the one the loop may send on."""

        def __init__(self, *a: Any, **kw: Any) -> None:
            super().__init__(*a, **kw)
            watch.allowed_sockets.add(id(self._sock))

    monkeypatch.setattr(bridge_mod, "GcsServer", Server)
    builds: list[int] = []
    real_mpc = bridge_mod.LoopMPC

    class Mpc(real_mpc):  # type: ignore[misc, valid-type]
        def __init__(self, *a: Any, **kw: Any) -> None:
            builds.append(threading.get_ident())
            super().__init__(*a, **kw)

    monkeypatch.setattr(bridge_mod, "LoopMPC", Mpc)
    real_close = bridge_mod.GcsBridge.close

    def close(self: Any) -> None:  # the flight is over: the final save on close may write
        watch.on = False
        real_close(self)

    monkeypatch.setattr(bridge_mod.GcsBridge, "close", close)

    gs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gs.bind(("127.0.0.1", 0))
    codec = new_codec(255, 190)
    enable_signing(codec, KEY, timestamp_fn=lambda: signing_timestamp(time.time()))
    periods = [0]

    def stop() -> bool:  # called on the loop thread after every period
        periods[0] += 1
        if periods[0] == 1:
            watch.ident = threading.get_ident()
            watch.on = True
        elif periods[0] in (300, 301):  # the ground station (this test) speaks: not the loop's doing
            watch.on = False
            hb = codec.heartbeat_encode(6, 8, 0, 0, 0)
            ps = codec.param_set_encode(1, 1, b"MPC_X_N", 12.0, 9)  # MAV_PARAM_TYPE_REAL32
            gs.sendto((hb if periods[0] == 300 else ps).pack(codec), ("127.0.0.1", port))
            watch.on = True
        return False

    try:
        doc = run_fly("inproc://", mission, clock=None if paced else LockstepClock(0.01), install_signals=False,
                      gcs=f"udpin:127.0.0.1:{port}", mavlink_key=key_path, log=tmp_path / "f.mcap",
                      stop=stop, max_duration=120.0)
    finally:
        gs.close()
    assert periods[0] > 700 and doc["final_state"] == "LANDED"
    assert watch.seen == [], f"the loop thread did I/O: {watch.seen[:5]}"
    details = [e["detail"] for e in doc["events"] if e["kind"] == "param"]
    assert "MPC_X_N = 12 applied" in details, details
    assert builds and watch.ident not in builds, "the MPC was built on the loop thread"
    saved = load_state(state_path(key_path))
    assert saved.timestamp > 0 and saved.streams  # saved (by its own thread, and on close)
