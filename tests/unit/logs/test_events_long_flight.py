"""Ten simulated minutes of ``fly`` over inproc:// in lockstep with ten link events a second: the live
view forwards every one of them, and the memory the process holds does not grow with their number
(the loop keeps the first and the last of them, the live view a count). Memory is traced over the
last minute (600 events: tracing every allocation makes the steps five times slower); the log
writer's side of the same is ``test_event_cursor``'s."""

from __future__ import annotations

import collections
import gc
import tracemalloc
from pathlib import Path
from typing import Any

import pytest
from helpers import wait_until

from flightctl.fly import _inproc_options, run_fly
from flightctl.links.inproc import InprocTransport
from flightctl.runtime.clock import LockstepClock

T = 0.01
MISSION = """
[mission]
name = "ten-minutes"
[[leg]]
x = 0.3
y = 0.0
z = 1.0
hold_s = 585.0
"""
KEPT = 100  # the loop's event log keeps its first and last KEPT events (its bound: test_loop_memory)
TRACE_FROM = 50_500  # tracing starts; by MEASURE_FROM the kept tail is made of traced events only, so
MEASURE_FROM = 52_000  # one replaced in the window counts as freed: the memory then is the baseline ...
MEASURE_TO = 58_000  # ... and the window ends: 60 simulated seconds, 600 events
TRACED = ("*/flightctl/*", "*/tests/*")  # allocations made by flightctl (and this test), not by mcap's chunk index


class TickingLink(InprocTransport):
    """inproc:// whose ``drain_events()`` reports one event of its own every 10th period (10 events/s)."""

    def __init__(self) -> None:
        super().__init__("inproc://", **_inproc_options(T))
        self.periods = 0
        self.injected = 0

    def drain_events(self) -> list[tuple[str, str]]:
        out = super().drain_events()
        self.periods += 1
        if self.periods % 10 == 0:
            self.injected += 1
            out = [*out, ("tick", f"link event {self.injected}")]
        return out


def _count_events(helper: Any) -> collections.Counter[str]:
    kinds: collections.Counter[str] = collections.Counter()
    msgs = helper._msgs  # noqa: SLF001
    real = msgs.event

    def event(t: float, kind: str, detail: str) -> None:
        kinds[kind] += 1
        real(t, kind, detail)

    msgs.event = event
    return kinds


def _traced() -> int:
    """What flightctl holds now of what it allocated since tracing began (garbage collected first: a
    reference cycle waiting for the collector is not held)."""
    gc.collect()
    snap = tracemalloc.take_snapshot().filter_traces([tracemalloc.Filter(True, p) for p in TRACED])
    return sum(s.size for s in snap.statistics("filename"))


def test_ten_minutes_of_ten_events_a_second_reach_the_live_view_in_bounded_memory(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("foxglove")
    import flightctl.runtime.loop as loop_mod
    from flightctl.logs.live import LivePublisher

    # a shorter kept tail than the default 1000 events: the traced window need only outlast it
    monkeypatch.setattr(loop_mod.EventLog.__init__, "__defaults__", (KEPT, KEPT))
    pub = LivePublisher("127.0.0.1:0", period_s=T)
    live_kinds = _count_events(pub)
    mission = tmp_path / "m.toml"
    mission.write_text(MISSION)
    link = TickingLink()
    periods = [0]
    memory: dict[str, int] = {}

    def settled() -> None:
        """The live view has caught up with the loop (lockstep: the loop may wait for it); a record its
        full queue dropped counts as handled (events are never dropped)."""
        wait_until(lambda: pub.stats.steps + pub.stats.dropped >= periods[0] and not pub._q, 120.0,  # noqa: SLF001
                   "the live view to catch up with the loop (its queue empty: what waits there is not growth)")

    def stop() -> bool:  # on the loop thread after every period
        periods[0] += 1
        if periods[0] == TRACE_FROM:
            tracemalloc.start()
        elif periods[0] == MEASURE_FROM:
            settled()
            memory["events_at_start"] = link.injected
            memory["start"] = _traced()
        elif periods[0] == MEASURE_TO:
            settled()
            memory["end"] = _traced()
            memory["events_at_end"] = link.injected
            tracemalloc.stop()
        return False

    try:
        doc = run_fly(link, mission, clock=LockstepClock(T), install_signals=False, live=pub, stop=stop,
                      max_duration=700.0)
    finally:
        if tracemalloc.is_tracing():
            tracemalloc.stop()
    assert doc["final_state"] == "LANDED" and periods[0] > MEASURE_TO
    assert link.injected >= 5900  # ten simulated minutes at ten a second
    assert live_kinds["tick"] == link.injected, "the live view missed link events"
    # the live view's own count: every event of the loop (not its own live_drop notices)
    assert doc["loop"]["foxglove"]["events"] == sum(n for k, n in live_kinds.items() if k != "live_drop")
    grown = memory["end"] - memory["start"]
    n = memory["events_at_end"] - memory["events_at_start"]
    assert n == (MEASURE_TO - MEASURE_FROM) // 10
    # a per-event set or list would hold ~100 bytes an event: 60 kB over these 600 (a few hundred
    # bytes is the loop's own bookkeeping: histogram bins, the tracking sums)
    assert grown < 8_000, f"{grown} bytes grown over {n} events"
