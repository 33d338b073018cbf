"""The template of ``Transport``: what the base class does around a link's hooks (the contract suite in
tests/contract checks the same rules on every real link; this one counts the hook calls)."""

import math

import pytest

from flightctl.links.base import LinkError, Transport
from flightctl.messages import Command, VehicleState


class Recording(Transport):
    """A link whose hooks record their calls; ``fail_open`` makes the first open fail."""

    scheme = "rec"

    def __init__(self, uri="rec://", fail_open=False, **options):
        super().__init__(uri, **options)
        self.calls: list[str] = []
        self.fail_open = fail_open

    def _open_link(self):
        self.calls.append("open")
        if self.fail_open:
            self.fail_open = False
            raise LinkError(f"{self.uri}: nobody there")

    def _close_link(self):
        self.calls.append("close")

    def _read_state(self, timeout):
        self.calls.append(f"read {timeout}")
        return VehicleState(7, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))

    def _send(self, cmd):
        self.calls.append("send")

    def _action(self, name):
        self.calls.append(name)


def test_hooks_run_once_per_lifecycle_step():
    link = Recording()
    link.open()
    link.open()
    link.close()
    link.close()
    assert link.calls == ["open", "close"]
    never = Recording()
    never.close()
    assert never.calls == []  # closing a link never opened runs no hook


def test_a_failed_open_leaves_the_link_closed_and_retryable():
    link = Recording(fail_open=True)
    with pytest.raises(LinkError, match="nobody there"):
        link.open()
    assert not link.is_open and not link.health().connected
    with pytest.raises(LinkError, match="not open"):
        link.read_state(0.1)
    link.open()
    assert link.is_open and link.calls == ["open", "open"]
    link.close()


def test_reads_clamp_the_timeout_and_count():
    with Recording() as link:
        assert link.read_state(-1.0) is not None
        h = link.health()
    assert link.calls[1] == "read 0.0" and h.packets_rx == 1 and h.last_rx_us == 7


def test_flight_actions_reach_the_hook_by_name_on_an_open_link_only():
    link = Recording()
    with pytest.raises(LinkError):
        link.takeoff()
    with link:
        link.arm()
        link.takeoff()
        link.land()
        link.emergency()
    assert link.calls == ["open", "arm", "takeoff", "land", "emergency", "close"]


def test_non_finite_commands_never_reach_the_hook():
    with Recording() as link:
        for v in (math.nan, math.inf):
            with pytest.raises(LinkError, match="rec://: non-finite command"):
                link.send(Command(0, 0.0, 0.0, v))
        link.send(Command(0, 0.0, 0.0, 0.5))
        h = link.health()
    assert link.calls.count("send") == 1 and h.packets_tx == 1 and h.detail["bad_commands"] == 2


def test_defaults_a_link_need_not_write():
    link = Recording()
    assert link.truth() is None and link.autonomous_takeoff is False
    with pytest.raises(LinkError, match="takes rec:// URIs, got 'inproc://'"):
        Recording("inproc://")
