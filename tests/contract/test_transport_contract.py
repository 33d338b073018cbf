"""The link contract (``flightctl.links.base``), the same cases against every registered link and its
real peer (``conftest.PEERS``). What is particular to one link stays in that link's own tests."""

from __future__ import annotations

import math
import time

import pytest

from flightctl import links
from flightctl.links.base import LinkError, Transport
from flightctl.messages import HOVER_COMMAND, Command, VehicleState

BOUND_S = 5.0
"""Generous wall-clock bound for "returns, does not hang" (a 2-core machine under load)."""


def _first_state(link: Transport, within: float = BOUND_S) -> VehicleState:
    """The first state the open link reads, polled; fails after ``within`` s."""
    end = time.monotonic() + within
    while time.monotonic() < end:
        st = link.read_state(0.1)
        if st is not None:
            return st
    pytest.fail(f"{link.uri}: no vehicle state within {within:g} s")


def test_every_registered_scheme_builds_its_class(peer):
    cls = links.link_class(peer.uri)
    assert issubclass(cls, Transport) and cls.scheme == peer.scheme
    link = peer.link()
    assert type(link) is cls and link.uri == peer.uri and not link.is_open


def test_read_send_and_actions_before_open_raise(peer):
    link = peer.link()
    with pytest.raises(LinkError, match="not open"):
        link.read_state(0.0)
    with pytest.raises(LinkError, match="not open"):
        link.send(HOVER_COMMAND)
    for action in (link.arm, link.takeoff, link.land, link.emergency):
        with pytest.raises(LinkError, match="not open"):
            action()
    h = link.health()
    assert not h.connected and h.packets_tx == 0 and h.packets_rx == 0


def test_open_twice_is_one_open(peer):
    link = peer.link()
    try:
        link.open()
        link.open()
        assert link.is_open and link.health().connected
        _first_state(link)
    finally:
        link.close()


def test_close_twice_and_closed_is_final(peer):
    never = peer.link()
    never.close()
    never.close()  # a link never opened closes, twice
    assert not never.is_open
    link = peer.link()
    link.open()
    link.close()
    link.close()
    assert not link.is_open and not link.health().connected
    with pytest.raises(LinkError):
        link.read_state(0.0)
    with pytest.raises(LinkError):
        link.send(HOVER_COMMAND)
    with pytest.raises(LinkError, match="closed"):
        link.open()  # a closed link does not reopen: make a new one


def test_context_manager_opens_and_closes(peer):
    with peer.link() as link:
        assert isinstance(link, Transport) and link.is_open
        _first_state(link)
    assert not link.is_open
    with pytest.raises(LinkError):
        link.read_state(0.0)
    with pytest.raises(ZeroDivisionError), peer.link() as failing:
        assert failing.is_open
        1 / 0  # noqa: B018 - an exception inside the block propagates, the link closes all the same
    assert not failing.is_open


def test_read_state_returns_within_its_timeout(peer):
    with peer.link() as link:
        _first_state(link)
        for timeout in (0.0, 0.05, 0.2):
            t0 = time.monotonic()
            st = link.read_state(timeout)
            assert time.monotonic() - t0 < timeout + BOUND_S
            assert st is None or isinstance(st, VehicleState)


def test_read_state_when_nothing_arrives(peer):
    """Vehicle links: once the vehicle is silent, a read waits its timeout and gives None. Lockstep
    links: a step whose answer never comes is a LinkError within the link's own timeout."""
    if peer.quiet is None:
        pytest.skip(f"{peer.scheme}://: the plant is in this process, nothing can go silent")
    with peer.link() as link:
        _first_state(link)
        peer.quiet()
        if peer.lockstep:
            link.send(HOVER_COMMAND)
            t0 = time.monotonic()
            with pytest.raises(LinkError):
                link.read_state(0.0)
            assert time.monotonic() - t0 < BOUND_S
            return
        timeout = 0.2
        for _ in range(50):  # what was in flight before the silence may still come in
            t0 = time.monotonic()
            st = link.read_state(timeout)
            elapsed = time.monotonic() - t0
            assert elapsed < timeout + BOUND_S
            if st is None:
                assert elapsed >= timeout / 2  # it did wait for the vehicle
                return
        pytest.fail(f"{peer.uri}: states kept coming after the vehicle went silent")


def test_lockstep_time_moves_only_with_send(peer):
    if not peer.lockstep:
        pytest.skip(f"{peer.scheme}:// runs in real time")
    with peer.link() as link:
        a = _first_state(link)
        b = link.read_state(0.0)
        assert b is not None and b.t_us == a.t_us  # no send, no time
        link.send(HOVER_COMMAND)
        c = link.read_state(0.0)
        assert c is not None and c.t_us > a.t_us


def test_health_is_a_copy(peer):
    with peer.link() as link:
        _first_state(link)
        h = link.health()
        before = (h.packets_rx, h.packets_tx, h.malformed, dict(h.detail))
        assert h.packets_rx >= 1 and h.connected
        h.packets_rx += 1000
        h.packets_tx += 1000
        h.malformed += 1000
        h.connected = False
        h.detail["invented"] = 1
        for k in list(h.detail):
            h.detail[k] += 7
        again = link.health()
        assert again is not h and again.detail is not h.detail
        assert (again.packets_rx, again.packets_tx, again.malformed, again.detail) == before
        assert again.connected


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_command_is_rejected_and_not_sent(peer, bad):
    with peer.link() as link:
        first = _first_state(link)
        tx = link.health().packets_tx
        for i in range(4):
            vals = [0.0, 0.0, 0.0, 0.0]
            vals[i] = bad
            with pytest.raises(LinkError, match="non-finite"):
                link.send(Command(first.t_us, vals[0], vals[1], vals[2], vals[3]))
        h = link.health()
        assert h.packets_tx == tx and h.detail["bad_commands"] == 4
        if peer.lockstep:  # nothing reached the plant: time did not move
            st = link.read_state(0.0)
            assert st is not None and st.t_us == first.t_us
        link.send(Command(first.t_us, 0.01, 0.0, 0.0))  # the link is still usable
        assert link.health().packets_tx == tx + 1


def _bad_uris(peer) -> list[str]:
    s = peer.scheme
    return [f"{s}://127.0.0.1:99999", f"{s}://[::1", *peer.bad_uris]


def test_bad_uri_raises_link_error_naming_it(peer):
    for uri in _bad_uris(peer):
        with pytest.raises(LinkError) as exc:
            peer.link(uri)
        assert uri in str(exc.value), f"{uri!r} not named in: {exc.value}"
    cls = links.link_class(peer.uri)
    with pytest.raises(LinkError) as exc:
        cls("no-such-scheme://127.0.0.1")  # the class refuses another scheme's URI
    assert "no-such-scheme://127.0.0.1" in str(exc.value)


def test_unknown_scheme_raises_link_error_naming_it_and_the_known():
    with pytest.raises(LinkError) as exc:
        links.open_link("carrier-pigeon://loft")
    msg = str(exc.value)
    assert "carrier-pigeon://loft" in msg and all(s in msg for s in links.REGISTRY)


def test_truth_and_autonomous_takeoff_are_declared(peer):
    link = peer.link()
    assert isinstance(type(link).autonomous_takeoff, bool)
    with link:
        _first_state(link)
        tr = link.truth()
        if not peer.simulated:
            assert tr is None  # a vehicle has no ground truth
            return
        assert tr is not None
        for vec in (tr.position, tr.velocity, tr.attitude, tr.wind):
            assert len(vec) == 3 and all(math.isfinite(v) for v in vec)
        assert math.isfinite(tr.gamma) and math.isfinite(tr.t)


TAKEOFF_CYCLES = 50
"""Read/send cycles given to the vehicle to answer a take-off (a vehicle that needs arming never does)."""


def test_link_events_are_pairs_of_strings_oldest_first_and_drained_once(peer):
    link = peer.link()
    assert link.drain_events() == []  # nothing to report before open
    with link:
        _first_state(link)
        link.drain_events()  # what the open reported
        # two events through the hook every link reports by, then whatever the take-off makes the link say
        told = [("link", "contract: first"), ("link", "contract: second")]
        for kind, detail in told:
            link._event(kind, detail)  # noqa: SLF001
        link.takeoff()
        for _ in range(TAKEOFF_CYCLES):
            st = link.read_state(0.02)
            link.send(HOVER_COMMAND)
            if st is not None and st.flying:
                break
        events = link.drain_events()
        assert isinstance(events, list) and events[:2] == told  # oldest first, none lost
        assert all(isinstance(e, tuple) and len(e) == 2 for e in events)
        assert all(isinstance(k, str) and k and isinstance(d, str) and d for k, d in events)
        assert link.drain_events() == []  # drained: the same event is never reported twice
