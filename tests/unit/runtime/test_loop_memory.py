"""The loop and `fly` hold constant memory however long they run: LoopStats keeps sketches and
counters (no per-step lists), the events are bounded, and fly's JSON keeps its keys."""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest

from flightctl.config import paper_config
from flightctl.control.hybrid import Autopilot, read_autopilot_config
from flightctl.fly import _inproc_options, run_fly
from flightctl.links.inproc import InprocTransport
from flightctl.messages import Event
from flightctl.metrics import tracking_metrics
from flightctl.runtime.clock import LockstepClock
from flightctl.runtime.flight import FlightSupervisor, read_flight_config
from flightctl.runtime.loop import Budgets, EventLog, Loop

T = 0.01


def _ground_wait_loop() -> tuple[Loop, InprocTransport]:
    """`fly --gcs` with no ground station: the loop waits on the ground, step after step."""
    ap = Autopilot(read_autopilot_config(paper_config(), "pd", T=T))
    link = InprocTransport("inproc://", **_inproc_options(T))
    sup = FlightSupervisor(read_flight_config(), None, autonomous_takeoff=False, gcs_mode=True)
    clk = LockstepClock(T)
    link.open()
    loop = Loop(link, ap, clk, sup, Budgets(send=math.inf), supervisor=sup)
    sup.start(clk.now())
    return loop, link


def test_loop_stats_memory_does_not_grow_with_steps():
    loop, link = _ground_wait_loop()
    try:
        for _ in range(2000):  # warm-up: caches, lazily built tables
            loop.step()
        tracemalloc.start()
        try:
            for _ in range(2000):
                loop.step()
            base = tracemalloc.get_traced_memory()[0]
            for _ in range(20_000):
                loop.step()
            grown = tracemalloc.get_traced_memory()[0] - base
        finally:
            tracemalloc.stop()
    finally:
        link.close()
    assert loop.stats.steps == 24_000 and loop.stats.compute_us.count == 24_000
    # per-step lists would hold ~190 bytes a step (six floats and their slots): 3.8 MB over 20k steps
    assert grown < 64_000, f"{grown} bytes grown over 20000 steps"
    s = loop.stats.summary()
    assert set(s) == {"steps", "overruns", "fallbacks", "missed_reads", "compute_us"}
    assert set(s["compute_us"]) == {"p50", "p99", "max"}  # type: ignore[arg-type]


def _ev(i: int) -> Event:
    return Event(float(i), "k", str(i))


def test_event_log_keeps_head_and_tail_and_counts_the_rest():
    log = EventLog(head=3, tail=2)
    for i in range(3):
        log.append(_ev(i))
    assert [e.detail for e in log] == ["0", "1", "2"] and log.omitted == 0 and len(log) == 3
    assert [d["detail"] for d in log.as_dicts()] == ["0", "1", "2"]
    for i in range(3, 10):
        log.append(_ev(i))
    assert log.total == 10 and len(log) == 5 and log.omitted == 5
    assert [e.detail for e in log] == ["0", "1", "2", "8", "9"]
    d = log.as_dicts()
    assert [x["kind"] for x in d] == ["k", "k", "k", "events_omitted", "k", "k"]
    assert d[3]["detail"].startswith("5 events")  # type: ignore[union-attr]
    assert set(d[0]) == {"t", "kind", "detail"}
    # what a follower (the log writer) reads after having seen the first n
    assert [e.detail for e in log.since(1)] == ["1", "2", "8", "9"]
    assert [e.detail for e in log.since(8)] == ["8", "9"]
    assert [e.detail for e in log.since(9)] == ["9"] and log.since(10) == []
    assert log[-1].detail == "9" and log[0].detail == "0"


def test_event_log_memory_is_bounded():
    log = EventLog(head=100, tail=100)
    for i in range(100_000):
        log.append(_ev(i))
    assert len(log) == 200 and log.total == 100_000


MISSION = """
[mission]
name = "two-legs"
[[leg]]
x = 0.5
y = 0.0
z = 1.0
hold_s = 3.0
[[leg]]
x = 0.5
y = 0.4
z = 1.2
hold_s = 3.0
"""

FLY_KEYS = {"scenario", "mission", "controller", "plant", "seed", "duration_s", "link", "final_state", "metrics",
            "loop", "time_in_state_s", "failsafes", "events", "link_health"}
LOOP_KEYS = {"steps", "overruns", "fallbacks", "missed_reads", "compute_us", "rate_hz", "send_errors", "jitter_us"}


def test_fly_json_keys_events_and_streamed_metrics(tmp_path, monkeypatch):
    """A whole `fly` over inproc:// (lockstep clock): the JSON keeps its keys, lists every state
    transition, and its metrics equal the batch metrics over the samples it streamed."""
    import flightctl.fly as fly_mod

    seen: list[tuple[float, tuple[float, ...], tuple[float, ...]]] = []

    class Recording(fly_mod.TrackingAccumulator):  # a spy on the real accumulator: keeps what it was fed
        def add(self, t, ref, pos):
            seen.append((t, tuple(ref), tuple(pos)))
            super().add(t, ref, pos)

    monkeypatch.setattr(fly_mod, "TrackingAccumulator", Recording)
    m = tmp_path / "two.toml"
    m.write_text(MISSION)
    doc = run_fly("inproc://", m, clock=LockstepClock(T), install_signals=False, max_duration=60.0)
    assert set(doc) == FLY_KEYS and set(doc["loop"]) == LOOP_KEYS
    assert set(doc["loop"]["jitter_us"]) == {"p50", "p99", "max"} and doc["loop"]["jitter_us"]["max"] == 0.0
    assert doc["final_state"] == "LANDED"
    states = [e["detail"].split(" (")[0] for e in doc["events"] if e["kind"] == "state"]
    assert states == ["LANDED -> TAKING_OFF", "TAKING_OFF -> HOVERING", "HOVERING -> MISSION",
                      "MISSION -> LANDING", "LANDING -> LANDED"]
    assert len(seen) == pytest.approx(600, abs=2)  # the mission's 6 s at 100 Hz
    t = np.array([s[0] for s in seen])
    ref = np.array([s[1] for s in seen])
    pos = np.array([s[2] for s in seen])
    batch = tracking_metrics(t, ref, pos, T)
    for k, per_axis in batch.items():
        for ax, v in per_axis.items():
            got = doc["metrics"][k][ax]
            assert (math.isnan(v) and math.isnan(got)) or math.isclose(got, v, rel_tol=1e-9, abs_tol=1e-12), (k, ax)


def test_steady_interpreter_freezes_setup_and_restores():
    import gc
    import sys

    from flightctl.fly import SWITCH_INTERVAL_S, steady_interpreter

    before = sys.getswitchinterval()
    keep = [[i] for i in range(1000)]  # setup objects: frozen, never scanned by a collection in flight
    with steady_interpreter():
        assert gc.get_freeze_count() >= len(keep)
        assert sys.getswitchinterval() == pytest.approx(SWITCH_INTERVAL_S)
    assert gc.get_freeze_count() == 0 and sys.getswitchinterval() == before


def test_sim_trace_arrays_are_the_lists_as_float_arrays():
    from flightctl.sim import SimTrace, run_sim

    r = run_sim("setpoints", controller="pd", duration=0.5)
    arr = r.trace.arrays()
    for k, v in arr.items():
        ref = np.asarray(getattr(r.trace, k), dtype=float)
        assert v.shape == ref.shape and v.dtype == ref.dtype and v.tobytes() == ref.tobytes(), k
    assert all(v.shape == (0,) for v in SimTrace().arrays().values())


def test_loop_stats_show_every_step_while_the_timings_are_buffered():
    """The loop hands its timings over in batches, but whoever reads the sketches mid-flight (a status line,
    the ground station) sees every step up to the last one, and the last compute time without a flush."""
    from flightctl.control.hybrid import Autopilot
    from flightctl.links.inproc import InprocTransport
    from flightctl.runtime.clock import LockstepClock
    from flightctl.runtime.loop import Loop, LoopStats
    from flightctl.sim import _load_scenario, build

    sc = _load_scenario("hover")
    cfg, lin, _ = build(sc, "hybrid", None, None, None, "linear")
    with InprocTransport("inproc://", plant=lin, period=cfg.T) as link:
        loop = Loop(link, Autopilot(cfg), LockstepClock(cfg.T), sc.reference)
        n = LoopStats.TIMING_BATCH + 7  # one batch folded in, seven steps pending
        for k in range(1, n + 1):
            rec = loop.step()
            if k in (1, 5, n):
                st = loop.stats
                assert st.last_compute_us == rec.stage_us["estimate"] + rec.stage_us["control"]
                assert st.compute_us.count == k and st.jitter_us.count == k
                assert all(h.count == k for h in st.stage_us.values())
                assert st.stage_us["read"].last == rec.stage_us["read"]
                assert st.compute_us.max >= st.last_compute_us > 0.0


def test_sim_trace_leaves_out_the_truth_of_steps_without_one():
    """A step recorded without a true state (a link with none) has its row in t, ref, meas and cmd, none in the
    true columns: the columns stay what the steps that had them saw."""
    from flightctl.messages import Command, Setpoint
    from flightctl.runtime.loop import StepRecord
    from flightctl.sim import SimTrace
    from sitl.plant.linear import PlantState

    n = 6
    trace = SimTrace()
    for k in range(n):
        truth = None if k == 2 else PlantState(0.01 * k, (float(k), 2.0, 3.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                                               -0.1 * k, (0.0, 0.0, 0.0))
        trace.add(StepRecord(0.01 * k, Setpoint(0, 0.0, 0.0, 1.0), None, (0.0, 0.0, 0.0), None,
                             Command(0, 0.1, 0.2, 0.3, u_F=0.01 * k), {}, 0.0, False, truth))
    a = trace.arrays()
    assert len(trace) == n and a["t"].shape == (n,) and a["cmd"].shape == (n, 3) and np.isnan(a["meas"]).all()
    assert a["pos"].shape == (n - 1, 3) and a["gamma"].shape == (n - 1,) and a["att"].shape == (n - 1, 3)
    assert a["pos"][:, 0].tolist() == [float(k) for k in range(n) if k != 2]
    assert trace.pos == [(float(k), 2.0, 3.0) for k in range(n) if k != 2]
    assert a["u_F"].tolist() == [0.01 * k for k in range(n)]
    assert a["gamma"].tolist() == [-0.1 * k for k in range(n) if k != 2]
