"""McapLogger: round trip of a sim, schemas, metadata/attachments, drops, idempotent close.

The writer thread is watched through what it waits on, never timed: a test waits for the state it means
(the thread holding a record, the queue written out) with a generous bound that only a hang hits."""

from __future__ import annotations

import base64
import math
import threading
import time
from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace

import jsonschema
import pytest

from flightctl.logs.review import read_log
from flightctl.logs.schemas import CHANNELS
from flightctl.logs.writer import McapLogger
from flightctl.sim import run_sim

ROOT = Path(__file__).resolve().parents[3]
PAPER_TOML = ROOT / "flightctl" / "configs" / "paper.toml"


HANG_S = 60.0
"""Bound of every wait on the writer thread: reached only when it hangs (a loaded machine takes seconds)."""


def _eq(a: float | None, b: float) -> bool:
    return (a is None and not math.isfinite(b)) or (a is not None and a == b)


def _wait_for(cond: Callable[[], bool], what: str) -> None:
    end = time.monotonic() + HANG_S
    while not cond():
        if time.monotonic() > end:
            pytest.fail(f"not within {HANG_S:g} s: {what}")
        time.sleep(0.005)




@pytest.fixture(scope="module")
def sim_log(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list, object, McapLogger]:
    path = tmp_path_factory.mktemp("log") / "hover.mcap"
    recs: list = []
    lg = McapLogger(path, metadata={"seed": "0", "link": "inproc://", "config": {"paper": {"T": 0.01}}},
                    attachments={"paper.toml": PAPER_TOML.read_bytes()}, period_s=0.01,
                    raw=True, fuzzy_gain=0.5)

    def cb(rec: object) -> None:
        recs.append(rec)
        lg.on_step(rec)

    run = run_sim("hover", duration=3, on_step=cb)
    lg.event(1.0, "state", "HOVERING -> MISSION")
    lg.params(1.5, "fuzzy_gain", 0.7)
    lg.raw_datagram(2.0, "tx", b"AT*REF=1,290718208\r")
    lg.close(run.result)
    return path, recs, run, lg


def test_round_trip_every_channel(sim_log: tuple) -> None:
    path, recs, run, lg = sim_log
    log = read_log(path)
    assert log.complete and not log.warnings
    assert lg.stats.dropped == 0
    n = len(recs)
    assert n == 300
    for topic in ("/state", "/setpoint", "/command", "/fuzzy", "/mpc", "/timing", "/pose", "/pose/truth"):
        assert len(log.messages[topic]) == n, topic
    for rec, st, sp, cmd, fz, mpc, tm in zip(recs, log.messages["/state"], log.messages["/setpoint"],
                                             log.messages["/command"], log.messages["/fuzzy"],
                                             log.messages["/mpc"], log.messages["/timing"], strict=True):
        assert st["t"] == rec.t == sp["t"] == cmd["t"]
        assert [st["estimate"][k] for k in "xyz"] == list(rec.estimate)
        m = rec.measured
        assert [st["measured"]["position"][k] for k in "xyz"] == list(m.position)
        assert [st["measured"]["velocity"][k] for k in "xyz"] == list(m.velocity)
        assert [st["measured"]["attitude"][k] for k in ("roll", "pitch", "yaw")] == list(m.attitude)
        assert [st["truth"]["position"][k] for k in "xyz"] == list(rec.truth.position)
        assert [st["truth"]["velocity"][k] for k in "xyz"] == list(rec.truth.velocity)
        assert st["truth"]["gamma"] == rec.truth.gamma
        assert (sp["x"], sp["y"], sp["z"], sp["yaw"]) == (rec.setpoint.x, rec.setpoint.y, rec.setpoint.z,
                                                          rec.setpoint.yaw)
        c = rec.command
        for k in ("theta_in", "phi_in", "v_z_in", "yaw_rate", "u_F"):
            assert _eq(cmd[k], getattr(c, k)), k
        assert cmd["hover"] == c.hover and cmd["controller"] == rec.result.controller
        assert (fz["p"], fz["r"]) == tuple(rec.result.fuzzy_inputs) and fz["u_F"] == c.u_F
        for s in rec.result.loops:
            d = mpc["loops"][s.loop]
            assert (d["status"], d["iterations"], d["solve_us"], d["fallback"]) == (s.status, s.iterations,
                                                                                      s.solve_us, s.fallback)
        assert tm["stage_us"] == rec.stage_us and tm["overrun"] == rec.overrun
        assert tm["lateness_us"] == rec.lateness_s * 1e6
    # the sim's own trace agrees with the logged truth
    assert [tuple(s["truth"]["position"][k] for k in "xyz") for s in log.messages["/state"]] == run.trace.pos
    assert sum(1 for m in log.messages["/timing"] if m["overrun"]) == run.result["loop"]["overruns"]
    # events, params, raw
    kinds = [(e["kind"], e["detail"]) for e in log.messages["/events"]]
    assert ("state", "HOVERING -> MISSION") in kinds and ("param", "fuzzy_gain = 0.7") in kinds
    assert log.messages["/params"] == [{"t": 1.5, "name": "fuzzy_gain", "value": 0.7}]
    raw = log.messages["/link/raw"][0]
    assert base64.b64decode(raw["data_b64"]) == b"AT*REF=1,290718208\r" and raw["direction"] == "tx"
    assert log.messages["/fuzzy"][0]["G_F"] == 0.5
    # log_time = start + t
    start = int(log.metadata["flightctl"]["start_unix_ns"])
    assert log.log_time_ns["/state"][10] == start + round(recs[10].t * 1e9)


def test_metadata_and_attachments(sim_log: tuple) -> None:
    path, _, run, _ = sim_log
    log = read_log(path)
    info = log.metadata["flightctl"]
    assert info["version"] and info["host"] and info["seed"] == "0" and info["link"] == "inproc://"
    assert info["compression"] == "zstd"  # zstandard is a dependency
    assert "git_revision" in info
    assert log.meta_json("config", "paper") == {"T": 0.01}
    assert log.attachments["paper.toml"] == PAPER_TOML.read_bytes()
    assert log.meta_json("result", "metrics")["rmse"] == run.result["metrics"]["rmse"]
    assert log.metadata["log_stats"]["dropped"] == "0"


def test_schemas_validate_messages(sim_log: tuple) -> None:
    path, *_ = sim_log
    log = read_log(path)
    assert set(log.schemas) == set(CHANNELS)
    for topic, msgs in log.messages.items():
        name, schema = log.schemas[topic]
        assert name == CHANNELS[topic][0]
        jsonschema.Draft202012Validator.check_schema(schema)
        v = jsonschema.Draft202012Validator(schema)
        for m in msgs:
            v.validate(m)
    assert log.schemas["/pose"][0] == "foxglove.PoseInFrame"


def test_full_queue_drops_and_never_blocks(tmp_path: Path) -> None:
    recs: list = []
    run_sim("hover", duration=0.1, on_step=recs.append)
    lg = McapLogger(tmp_path / "d.mcap", metadata={}, queue_size=5, flush_interval_s=0.2)
    gate = threading.Event()
    stuck = threading.Event()
    orig = lg._drain  # noqa: SLF001

    def stalled(yield_gil: bool) -> None:  # a writer thread stuck on a slow disk
        stuck.set()
        gate.wait(HANG_S)
        orig(yield_gil)

    lg._drain = stalled  # type: ignore[method-assign]  # noqa: SLF001
    try:
        _wait_for(stuck.is_set, "the writer thread stuck in its drain")
        for r in recs * 5:
            lg.on_step(r)  # returns with the writer stuck: a full queue drops, it never waits for room
        assert not gate.is_set()
    finally:
        gate.set()
    lg.close()
    assert lg.stats.dropped == 5 * len(recs) - 5 and lg.stats.steps == 5
    log = read_log(tmp_path / "d.mcap")
    drops = [e for e in log.messages["/events"] if e["kind"] == "log_drop"]
    assert drops and f"{lg.stats.dropped} so far" in drops[-1]["detail"]
    assert log.metadata["log_stats"]["dropped"] == str(lg.stats.dropped)


def test_close_is_idempotent_and_context_manager(tmp_path: Path) -> None:
    with McapLogger(tmp_path / "c.mcap", metadata={"seed": "1"}) as lg:
        lg.event(0.0, "state", "LANDED -> TAKING_OFF")
    lg.close()
    lg.close({"x": 1})
    lg.on_step(object())  # after close: ignored
    log = read_log(tmp_path / "c.mcap")
    assert log.complete and log.messages["/events"][0]["detail"] == "LANDED -> TAKING_OFF"
    assert "result" not in log.metadata


def _followed(clock: object) -> SimpleNamespace:
    """What the writer follows of a loop: its events and clock (no supervisor, no autopilot)."""
    from flightctl.runtime.loop import EventLog

    return SimpleNamespace(stats=SimpleNamespace(events=EventLog()), clock=clock, supervisor=None, autopilot=None)


def test_navdata_sequence_and_the_wall_clock_origin_are_recorded(tmp_path: Path) -> None:
    from dataclasses import replace

    from flightctl.runtime.clock import WallClock

    recs: list = []
    run_sim("hover", duration=0.05, on_step=recs.append)
    clock = WallClock(0.01)
    lg = McapLogger(tmp_path / "s.mcap", metadata={}, fsync=False)
    lg.attach(_followed(clock))
    for i, r in enumerate(recs):
        lg.on_step(replace(r, measured=replace(r.measured, seq=100 + i)) if i % 2 else r)
    lg.close()
    log = read_log(tmp_path / "s.mcap")
    seqs = [s["measured"]["seq"] for s in log.messages["/state"]]
    assert seqs == [100 + i if i % 2 else None for i in range(len(recs))]
    assert float(log.metadata["clock"]["monotonic_t0_s"]) == clock.t0  # the loop's t = 0 on the monotonic clock


def _paced_logger(tmp_path: Path, clock: object) -> McapLogger:
    lg = McapLogger(tmp_path / "g.mcap", metadata={}, fsync=False)
    lg.attach(_followed(clock))
    return lg


def test_the_writer_works_only_while_a_paced_loop_sleeps(tmp_path: Path) -> None:
    from flightctl.runtime.clock import WallClock

    recs: list = []
    run_sim("hover", duration=0.05, on_step=recs.append)
    clock = WallClock(0.01)  # its sleeps are announced on clock.asleep (here by hand: the loop is not running)
    asleep = clock.asleep
    lg = _paced_logger(tmp_path, clock)
    lg.GATE_WAIT_S = 10 * HANG_S  # a loop awake for long: the writer keeps waiting for its sleep
    declined = threading.Event()
    room = asleep.room

    def watched_room(need_s: float) -> bool:  # the writer's look at the loop's sleep left
        ok = room(need_s)
        if need_s == lg.RECORD_ROOM_S and asleep.asleep and not ok:
            declined.set()
        return ok

    asleep.room = watched_room  # type: ignore[method-assign]
    try:
        for r in recs:
            lg.on_step(r)
        _wait_for(lambda: asleep.waiting >= 1, "the writer waiting for the loop to sleep")
        assert lg.stats.steps == 0  # it holds a record and waits: the loop is awake
        asleep.begin(time.monotonic() + 0.0002)  # asleep, but waking too soon to build a record in
        _wait_for(declined.is_set, "the writer seeing the loop asleep with too little time left")
        assert lg.stats.steps == 0
        asleep.end()
        asleep.begin(time.monotonic() + 10 * HANG_S)  # a long sleep: everything goes out
        _wait_for(lambda: lg.stats.steps == len(recs), "every record written while the loop sleeps")
    finally:
        asleep.begin(time.monotonic() + 10 * HANG_S)
        lg.close()
        asleep.end()
    assert len(read_log(tmp_path / "g.mcap").messages["/state"]) == len(recs)


def test_a_loop_that_never_sleeps_does_not_hold_the_log_back(tmp_path: Path) -> None:
    from flightctl.runtime.clock import WallClock

    recs: list = []
    run_sim("hover", duration=0.05, on_step=recs.append)
    clock = WallClock(0.01)
    lg = _paced_logger(tmp_path, clock)  # no sleep announced: late every step, or not stepping
    for r in recs:
        lg.on_step(r)
    # after GATE_WAIT_S without a sleep of the loop it writes the whole queue anyway
    _wait_for(lambda: lg.stats.steps == len(recs), "the queue written behind a loop that never sleeps")
    assert clock.asleep.sleeps == 0
    lg.close()
    assert len(read_log(tmp_path / "g.mcap").messages["/state"]) == len(recs)
