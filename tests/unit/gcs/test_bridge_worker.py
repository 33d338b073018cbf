"""The bridge's work that does not belong on the loop thread: a live MPC parameter is built by the
bridge's worker thread and swapped in between two steps (with a ``param ... applied`` event); a key
installed by SETUP_SIGNING is written by that worker. Behind a paced (wall) clock ``bridge.step`` never
waits for it; behind a lockstep clock it does, so a simulated flight stays deterministic."""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import pytest
from helpers import wait_until
from pymavlink.dialects.v20 import common as m

import flightctl.gcs.bridge as bridge_mod
from flightctl.config import paper_config
from flightctl.control.hybrid import Autopilot, read_autopilot_config
from flightctl.control.mpc import LoopMPC
from flightctl.fly import _inproc_options
from flightctl.gcs.bridge import GcsBridge
from flightctl.links.inproc import InprocTransport
from flightctl.runtime.clock import Clock, LockstepClock, WallClock
from flightctl.runtime.flight import FlightSupervisor, read_flight_config
from flightctl.runtime.loop import Budgets, Loop
from protocols.mavlink import new_codec
from protocols.mavlink_signing import enable_signing, signing_timestamp

T = 0.01
KEY = bytes(range(1, 33))
KEY2 = bytes(range(101, 133))
ADDR = ("127.0.0.1", 14550)


class _Rig:
    def __init__(self, clock: Clock, key: bytes | None = None, key_path: Any = None) -> None:
        self.ap = Autopilot(read_autopilot_config(paper_config(), "hybrid", T=T))
        self.link = InprocTransport("inproc://", **_inproc_options(T))
        self.sup = FlightSupervisor(read_flight_config(), None, autonomous_takeoff=False, gcs_mode=True)
        self.clock = clock
        self.link.open()
        self.loop = Loop(self.link, self.ap, clock, self.sup, Budgets(send=math.inf), supervisor=self.sup)
        self.bridge = GcsBridge("udpin:127.0.0.1:0", self.sup, self.ap, self.loop, signing_key=key,
                                key_path=key_path)
        self.sup.start(clock.now())
        self.codec = new_codec(255, 190)
        if key is not None:
            enable_signing(self.codec, key, timestamp_fn=lambda: signing_timestamp(time.time()))

    def send(self, msg: Any) -> None:
        self.bridge.face.receive(msg.pack(self.codec), round(self.clock.now() * 1e6), ADDR)

    def param_set(self, name: str, value: float) -> None:
        self.send(self.codec.param_set_encode(1, 1, name.encode(), value, m.MAV_PARAM_TYPE_REAL32))

    def step(self) -> None:
        """The bridge's turn between two steps (the loop's own step is not needed for it)."""
        self.bridge.step(self.clock.now())

    def applied(self) -> list[str]:
        return [e.detail for e in self.loop.stats.events if e.kind == "param" and e.detail.endswith(" applied")]

    def close(self) -> None:
        self.bridge.close()
        self.link.close()


@pytest.fixture
def slow_mpc(monkeypatch: pytest.MonkeyPatch) -> tuple[threading.Event, list[int]]:
    """LoopMPC as the bridge builds it, held until ``release`` is set; the threads it was built on."""
    release = threading.Event()
    built_on: list[int] = []

    class SlowMpc(LoopMPC):
        def __init__(self, *a: Any, **kw: Any) -> None:
            built_on.append(threading.get_ident())
            release.wait(5.0)
            super().__init__(*a, **kw)

    monkeypatch.setattr(bridge_mod, "LoopMPC", SlowMpc)
    return release, built_on


def test_a_live_mpc_parameter_is_built_off_the_loop_and_swapped_in_between_steps(slow_mpc) -> None:  # type: ignore[no-untyped-def]
    release, built_on = slow_mpc
    rig = _Rig(WallClock(T))
    try:
        old = rig.ap.mpcs["pitch"]
        rig.param_set("MPC_X_N", 12)
        rig.step()  # takes the request; the build waits in the worker: the step does not
        assert rig.ap.mpcs["pitch"] is old and rig.applied() == []
        assert rig.bridge.face.param("MPC_X_N") == 12  # acknowledged to the ground station at once
        for _ in range(3):
            rig.step()
        assert rig.ap.mpcs["pitch"] is old
        release.set()

        def swapped() -> bool:
            rig.step()
            return rig.ap.mpcs["pitch"] is not old

        wait_until(swapped, 10.0, "the new pitch MPC to be swapped in by a bridge step")
        new = rig.ap.mpcs["pitch"]
        assert new.cfg.N == 12 and new.cfg.Q == old.cfg.Q
        assert rig.applied() == ["MPC_X_N = 12 applied"]
        assert built_on and threading.get_ident() not in built_on
        for _ in range(3):
            rig.loop.step()  # the loop flies on with it
    finally:
        release.set()
        rig.close()


def test_changes_of_one_axis_made_while_it_is_built_all_reach_the_mpc(slow_mpc) -> None:  # type: ignore[no-untyped-def]
    release, _ = slow_mpc
    rig = _Rig(WallClock(T))
    try:
        old = rig.ap.mpcs["pitch"]
        rig.param_set("MPC_X_N", 12)
        rig.step()
        rig.param_set("MPC_X_Q", 5.0)
        rig.step()
        release.set()

        def both() -> bool:
            rig.step()
            cfg = rig.ap.mpcs["pitch"].cfg
            return cfg.N == 12 and cfg.Q == pytest.approx(5.0)

        wait_until(both, 10.0, "both pitch changes to be in the MPC")
        assert rig.ap.mpcs["pitch"].cfg.u_max == old.cfg.u_max
        assert rig.applied() == ["MPC_X_N = 12 applied", "MPC_X_Q = 5 applied"]
    finally:
        release.set()
        rig.close()


def test_in_lockstep_the_step_that_takes_the_request_applies_it(slow_mpc) -> None:  # type: ignore[no-untyped-def]
    release, built_on = slow_mpc
    release.set()
    rig = _Rig(LockstepClock(T))
    try:
        rig.param_set("MPC_Z_N", 8)
        rig.step()
        assert rig.ap.mpcs["vertical"].cfg.N == 8 and rig.applied() == ["MPC_Z_N = 8 applied"]
        assert built_on and threading.get_ident() not in built_on
    finally:
        rig.close()


def test_a_new_signing_key_is_written_off_the_loop_thread(tmp_path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    import flightctl.signing as signing

    written_on: list[int] = []
    real = signing.save_key

    def save_key(path: Any, key: bytes) -> None:
        written_on.append(threading.get_ident())
        real(path, key)

    monkeypatch.setattr(signing, "save_key", save_key)
    key_path = tmp_path / "key"
    key_path.write_text(KEY.hex() + "\n")
    rig = _Rig(WallClock(T), KEY, key_path)
    try:
        rig.send(rig.codec.setup_signing_encode(1, 1, list(KEY2), 0))
        rig.step()

        def told() -> bool:
            rig.step()
            return any(e.kind == "security" and "new key written" in e.detail for e in rig.loop.stats.events)

        wait_until(told, 10.0, "the new key to be written and told")
        assert signing.load_key(key_path) == KEY2
        assert written_on and threading.get_ident() not in written_on
    finally:
        rig.close()
