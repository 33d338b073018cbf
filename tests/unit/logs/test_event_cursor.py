"""New events read one way by every follower of the loop (the log writer, the live view): a cursor over
``EventLog.total``; and nothing kept per event by the message builder."""

from __future__ import annotations

import gc
import tracemalloc

from flightctl.logs.writer import FlightMessages
from flightctl.messages import Event
from flightctl.runtime.loop import EventLog


def _ev(i: int) -> Event:
    return Event(float(i), "k", str(i))


def test_a_cursor_reads_every_event_once_however_many_the_log_keeps() -> None:
    log = EventLog(head=3, tail=4)
    cur = log.cursor()
    assert cur.take() == [] and cur.seen == 0
    for i in range(2):
        log.append(_ev(i))
    assert [e.detail for e in cur.take()] == ["0", "1"] and cur.take() == []
    for i in range(2, 20):  # far past head + tail: a cursor read every few events misses none
        log.append(_ev(i))
        if i % 3 == 0:
            got = cur.take()
            assert got and got[-1].detail == str(i)
    rest = cur.take()
    assert rest[-1].detail == "19" and cur.seen == 20 == log.total and cur.missed == 0
    assert len(log) == 7  # the log itself keeps 3 + 4


def test_a_cursor_started_late_reads_only_what_came_after_and_counts_what_it_lost() -> None:
    log = EventLog(head=2, tail=2)
    for i in range(5):
        log.append(_ev(i))
    cur = log.cursor()  # attached after 5 events: reads from the 6th
    assert cur.take() == []
    for i in range(5, 10):  # five at once: only the last two are still kept
        log.append(_ev(i))
    assert [e.detail for e in cur.take()] == ["8", "9"] and cur.missed == 3 and cur.seen == 10


def test_the_message_builder_keeps_nothing_per_event() -> None:
    sent = [0]

    def emit(topic: str, t: float, doc: dict) -> None:  # type: ignore[type-arg]
        sent[0] += 1

    msgs = FlightMessages(emit, 0, {}, 0.01)
    for i in range(2000):  # warm-up
        msgs.event(i * 0.1, "tick", f"event {i}")
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        for i in range(2000, 52_000):
            msgs.event(i * 0.1, "tick", f"event {i}")
        grown = tracemalloc.get_traced_memory()[0] - base
    finally:
        tracemalloc.stop()
    assert sent[0] == 2 * 52_000  # /events and /log for each
    assert grown < 16_000, f"{grown} bytes kept over 50000 events"


def test_the_log_writer_writes_every_event_of_a_long_flight_in_bounded_memory(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """Twenty thousand events through a writer attached to the loop's event log (its step records all
    dropped, so only the event path runs): each reaches ``/events`` once, the writer keeps none."""
    from types import SimpleNamespace

    from helpers import wait_until

    from flightctl.logs.review import read_log
    from flightctl.logs.writer import McapLogger
    from flightctl.runtime.clock import LockstepClock

    events = EventLog()
    lg = McapLogger(tmp_path / "e.mcap", metadata={}, fsync=False, queue_size=0)
    lg.attach(SimpleNamespace(stats=SimpleNamespace(events=events), clock=LockstepClock(0.01), supervisor=None,
                              autopilot=None))
    n = [0]

    def steps(k: int) -> None:
        for _ in range(k):
            events.append(Event(round(n[0] * 0.01, 6), "tick", f"event {n[0]}"))
            n[0] += 1
            lg.on_step(None)
        wait_until(lambda: not lg._q, 60.0, "the writer to write the queued events")  # noqa: SLF001
        # the open chunk indexes its messages until it closes (and MCAP's summary keeps two times of
        # each chunk closed, every flush_interval_s: not per event): measure between closed chunks
        flushes = lg.stats.flushes
        wait_until(lambda: lg.stats.flushes >= flushes + 2, 60.0, "the writer to close its chunk")

    try:
        steps(2000)  # warm-up
        tracemalloc.start()
        try:
            base = _flightctl_traced()
            steps(20_000)
            grown = _flightctl_traced() - base
        finally:
            tracemalloc.stop()
    finally:
        lg.close()
    ticks = [e for e in read_log(tmp_path / "e.mcap").messages["/events"] if e["kind"] == "tick"]
    assert len(ticks) == 22_000 and ticks[-1]["detail"] == "event 21999"
    assert len({e["detail"] for e in ticks}) == 22_000
    assert grown < 16_000, f"{grown} bytes grown over 20000 events"


def _flightctl_traced() -> int:
    gc.collect()  # a reference cycle waiting for the collector is not held
    snap = tracemalloc.take_snapshot().filter_traces([tracemalloc.Filter(True, "*/flightctl/*")])
    return sum(s.size for s in snap.statistics("filename"))


def test_a_final_json_adds_only_the_events_the_writer_has_not_written(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """``close(final)``: the events the loop still keeps were written as they happened; those after the
    last step (landing, an error) and those only the JSON has (a live_drop) are added, each once."""
    from types import SimpleNamespace

    from flightctl.logs.review import read_log
    from flightctl.logs.writer import McapLogger
    from flightctl.runtime.clock import LockstepClock

    events = EventLog(head=2, tail=2)
    lg = McapLogger(tmp_path / "f.mcap", metadata={}, fsync=False)
    lg.attach(SimpleNamespace(stats=SimpleNamespace(events=events), clock=LockstepClock(0.01), supervisor=None,
                              autopilot=None))
    for i in range(6):
        events.append(_ev(i))
        lg._take_events()  # noqa: SLF001 - the event half of on_step (no step record here)
    events.append(Event(6.0, "state", "LANDING -> LANDED"))  # after the last step
    final = {"events": [*events.as_dicts(), {"t": 6.0, "kind": "live_drop", "detail": "3 step records"}]}
    lg.close(final)
    got = [(e["kind"], e["detail"]) for e in read_log(tmp_path / "f.mcap").messages["/events"]]
    assert got[:7] == [("k", str(i)) for i in range(6)] + [("state", "LANDING -> LANDED")]
    assert got[7:] == [("events_omitted", "3 events not kept in memory (the log has every one)"),
                       ("live_drop", "3 step records")]
