"""How a flight ends, over many periods of inproc:// in lockstep: every ending lands before the link
closes, a land is repeated until the vehicle confirms it, a stop before the first state ends at once."""

from __future__ import annotations

from dataclasses import replace

import pytest

from flightctl.fly import _inproc_options, run_fly
from flightctl.links.inproc import InprocTransport
from flightctl.messages import FlightState
from flightctl.runtime.clock import LockstepClock
from flightctl.runtime.flight import read_flight_config


class Recording(InprocTransport):
    """The in-process vehicle, recording every flight action and whether the link was open for it."""

    def __init__(self, uri: str = "inproc://", **kw: object) -> None:
        super().__init__(uri, **_inproc_options(0.01), **kw)
        self.actions: list[tuple[float, str, bool]] = []
        self.sent_after_close = 0
        self.landed_at_close: bool | None = None

    def _action(self, name):  # type: ignore[no-untyped-def]
        self.actions.append((self.plant.t, name, self.is_open))
        super()._action(name)

    def _send(self, cmd):  # type: ignore[no-untyped-def]
        super()._send(cmd)

    def _close_link(self) -> None:
        self.landed_at_close = not self.flying
        super()._close_link()


def _fly(link, mission="square", **kw):
    kw.setdefault("flight_cfg", read_flight_config())
    kw.setdefault("clock", LockstepClock(0.01))
    return run_fly(link, mission, install_signals=False, **kw)


class TruthRaisesAt(Recording):
    """A bug in the loop at ``t_fail`` s: the step raises (``truth()`` is read by every step)."""

    t_fail = 6.0

    def truth(self):  # type: ignore[no-untyped-def]
        if self.plant.t >= self.t_fail and self.flying:
            raise RuntimeError("bug in the loop")
        return super().truth()


def test_an_exception_in_the_loop_lands_before_the_link_closes():
    link = TruthRaisesAt()
    with pytest.raises(RuntimeError, match="bug in the loop"):
        _fly(link)
    lands = [a for a in link.actions if a[1] == "land"]
    assert lands, "no land was commanded"
    assert all(open_ for _t, _name, open_ in lands), "land was sent on a closed link"
    assert link.landed_at_close, "the link closed with the vehicle still flying"


def test_an_exception_in_a_helper_thread_lands():
    import threading

    link = Recording()
    fired = {}

    def stop() -> bool:
        if link.plant.t >= 6.0 and "thread" not in fired:
            fired["thread"] = True
            th = threading.Thread(target=lambda: 1 / 0, name="helper")
            th.start()
            th.join()
        return False

    doc = _fly(link, stop=stop, max_duration=60.0)
    assert doc["final_state"] == "LANDED"
    assert any("ZeroDivisionError" in e["detail"] for e in doc["events"])
    t_land = next(t for t, name, _ in link.actions if name == "land")
    assert t_land < 7.0  # at once, not at the end of the mission
    assert link.landed_at_close


def test_max_duration_lands_and_waits_for_touch_down():
    link = Recording()
    doc = _fly(link, max_duration=8.0)
    assert doc["final_state"] == "LANDED"
    assert link.landed_at_close


class NoStateUntil(Recording):
    """The vehicle says nothing until ``t_first`` s (a drone still booting, a Wi-Fi not joined)."""

    t_first = 30.0

    def _read_state(self, timeout):  # type: ignore[no-untyped-def]
        return None if self.plant.t < self.t_first else super()._read_state(timeout)


def test_a_stop_before_the_first_vehicle_state_ends_within_a_second():
    link = NoStateUntil()
    clock = LockstepClock(0.01)  # on the ground nothing is sent: the loop's clock is the time
    asked = {}

    def stop() -> bool:
        if clock.now() >= 0.5:
            asked.setdefault("t", clock.now())
            return True
        return False

    doc = _fly(link, stop=stop, clock=clock)
    assert doc["final_state"] == "LANDED"
    assert doc["duration_s"] <= asked["t"] + 1.0
    assert not any(name == "takeoff" for _t, name, _ in link.actions)


class LandLostOnce(Recording):
    """The first land request never reaches the vehicle (a lost REF the link gave up on)."""

    def _action(self, name):  # type: ignore[no-untyped-def]
        if name == "land" and not any(n == "land (lost)" for _t, n, _o in self.actions):
            self.actions.append((self.plant.t, "land (lost)", self.is_open))
            return
        super()._action(name)


def test_an_unconfirmed_land_is_asked_again_until_landed():
    link = LandLostOnce()
    doc = _fly(link, max_duration=120.0)
    assert doc["final_state"] == "LANDED"
    assert not link.flying
    assert sum(1 for _t, n, _o in link.actions if n == "land") >= 1


def test_land_wait_is_an_event_once_not_every_period():
    class NeverLands(Recording):
        def _action(self, name):  # type: ignore[no-untyped-def]
            self.actions.append((self.plant.t, name, self.is_open))
            if name != "land":
                InprocTransport._action(self, name)

    cfg = replace(read_flight_config(), land_wait=2.0)
    link = NeverLands()
    doc = _fly(link, mission="hover", flight_cfg=cfg, max_duration=40.0)
    waits = [e for e in doc["events"] if e["kind"] == "land_wait"]
    assert len(waits) <= 2, waits[:5]
    # never "done" while flying without a land command in force: land was asked again and again
    assert sum(1 for _t, n, _o in link.actions if n == "land") >= 3


def test_second_stop_while_landing_keeps_landing():
    link = Recording()
    n = {"asks": 0}

    def stop() -> bool:
        if link.plant.t >= 5.0:
            n["asks"] += 1
            return True
        return False

    doc = _fly(link, stop=stop)
    assert doc["final_state"] == FlightState.LANDED.value
    assert not any(name == "emergency" for _t, name, _ in link.actions)
