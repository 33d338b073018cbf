"""One "the loop is asleep until T" signal (``clock.asleep``) that the loop's helpers follow: the log
writer and the live view build messages only inside a sleep the clock (or a real-time pacer) has
announced, with room left, and wait while the loop is awake."""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace
from typing import Any

import pytest
from helpers import wait_until

from flightctl.logs.writer import McapLogger
from flightctl.runtime.clock import LockstepClock, LoopSleep, WallClock
from flightctl.runtime.loop import EventLog
from flightctl.sim import run_sim


def _records(n: int) -> list[Any]:
    recs: list[Any] = []
    run_sim("hover", duration=n * 0.01, on_step=recs.append)
    return recs[:n]


def _loop(clock: Any) -> SimpleNamespace:
    return SimpleNamespace(stats=SimpleNamespace(events=EventLog()), clock=clock, supervisor=None, autopilot=None)


def _spy_builds(helper: Any, asleep: LoopSleep) -> list[bool]:
    """Wrap the helper's message builder: for each step record built, was the loop asleep with room?"""
    seen: list[bool] = []
    msgs = helper._msgs  # noqa: SLF001
    real = msgs.step

    def step(rec: Any, state: Any, gain: Any) -> None:
        seen.append(asleep.room(0.0))
        real(rec, state, gain)

    msgs.step = step
    return seen


def _three_sleeps(helpers: list[Any], clock: WallClock, recs: list[Any]) -> list[list[bool]]:
    """While the loop is awake, queue records; announce a long sleep; end it once all are built."""
    seen = [_spy_builds(h, clock.asleep) for h in helpers]
    per = len(recs) // 3
    for k in range(3):
        for r in recs[k * per:(k + 1) * per]:
            for h in helpers:
                h.on_step(r)
        # both helpers have seen the records and wait for the loop to sleep: nothing is built meanwhile
        wait_until(lambda: clock.asleep.waiting >= len(helpers), 10.0, "the helpers to wait for the loop's sleep")
        assert [len(s) for s in seen] == [k * per] * len(helpers)
        clock.asleep.begin(time.monotonic() + 30.0)
        wait_until(lambda k=k: all(len(s) == (k + 1) * per for s in seen), 10.0, "every record to be built")
        clock.asleep.end()
    return seen


def test_the_writer_and_the_live_view_build_only_in_the_announced_sleep(tmp_path) -> None:  # type: ignore[no-untyped-def]
    pytest.importorskip("foxglove")
    from flightctl.logs.live import LivePublisher

    recs = _records(15)
    clock = WallClock(0.01)
    lg = McapLogger(tmp_path / "s.mcap", metadata={}, fsync=False)
    pub = LivePublisher("127.0.0.1:0", period_s=0.01)
    try:
        for h in (lg, pub):
            h.GATE_WAIT_S = 30.0  # a loop awake for long: they keep waiting for its sleep
            h.attach(_loop(clock))
        seen = _three_sleeps([lg, pub], clock, recs)
        assert seen[0] == [True] * 15 and seen[1] == [True] * 15
    finally:
        lg.close()
        pub.close()
    assert lg.stats.steps == 15 and pub.stats.steps == 15


def test_a_sleep_too_short_for_a_record_is_left_to_the_loop(tmp_path) -> None:  # type: ignore[no-untyped-def]
    recs = _records(5)
    clock = WallClock(0.01)
    lg = McapLogger(tmp_path / "s.mcap", metadata={}, fsync=False)
    lg.GATE_WAIT_S = 30.0
    lg.attach(_loop(clock))
    try:
        for r in recs:
            lg.on_step(r)
        clock.asleep.begin(time.monotonic() + lg.RECORD_ROOM_S / 4)  # waking too soon to build one in
        wait_until(lambda: clock.asleep.waiting >= 1, 10.0, "the writer to wait for a longer sleep")
        clock.asleep.end()
        assert lg.stats.steps == 0
        clock.asleep.begin(time.monotonic() + 30.0)
        wait_until(lambda: lg.stats.steps == 5, 10.0, "the writer to write in the long sleep")
        clock.asleep.end()
    finally:
        lg.close()


def test_the_wall_clock_announces_each_sleep_and_a_lockstep_clock_never_holds_a_helper(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    clock = WallClock(0.02)
    seen: list[tuple[bool, float]] = []
    real_sleep = time.sleep

    me = threading.get_ident()

    def spy_sleep(s: float) -> None:
        if threading.get_ident() == me:  # the loop's sleep, not some other thread's
            seen.append((clock.asleep.asleep, clock.asleep.until))
        real_sleep(s)

    monkeypatch.setattr(time, "sleep", spy_sleep)
    clock.wait_next()
    monkeypatch.undo()
    assert seen and seen[0][0] and seen[0][1] == pytest.approx(clock.t0 + clock.period - clock.SPIN_S)
    assert not clock.asleep.asleep and clock.asleep.sleeps == 1 and clock.asleep.paced
    lock = LockstepClock(0.01)
    assert not lock.asleep.paced and lock.asleep.room(1.0) and lock.asleep.wait_room(1.0, 0.0)


def test_the_realtime_pacer_announces_its_sleep_on_the_same_signal() -> None:
    from flightctl.logs.live import realtime_pacer

    asleep = LockstepClock(0.01).asleep
    now = [100.0]
    during: list[tuple[bool, float]] = []

    def sleep(s: float) -> None:
        during.append((asleep.asleep, asleep.until))
        now[0] += s

    pace = realtime_pacer(0.01, clock=lambda: now[0], sleep=sleep, asleep=asleep)
    assert asleep.paced  # a paced sim: its helpers follow the pacer's sleeps
    pace(SimpleNamespace(t=0.0))
    pace(SimpleNamespace(t=0.01))
    assert [d for d, _ in during] == [True, True] and not asleep.asleep
    assert during[1][1] == pytest.approx(100.02)  # the end of step 1: when the loop wakes
