"""Ground truth beside a real flight: `fly` over ardrone:// against the SITL drone on 127.0.0.1 with its truth
log, then `log summary --truth` lines the two files up (by clock and by navdata sequence) and judges the
flight against the truth; `--velocity-bias` makes the dead reckoning drift and the estimate error shows it."""

from __future__ import annotations

import inspect
import json
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from flightctl.cli import main as cli_main
from flightctl.fly import run_fly
from flightctl.logs.review import LogError, align_truth, read_log, read_truth, summary
from sitl.server import ArdroneServer
from sitl.truthlog import TruthLogger

MISSION = """
[mission]
name = "short"
[[leg]]
x = 0.8
y = 0.0
z = 1.0
hold_s = 4.0
[[leg]]
x = 0.8
y = 0.6
z = 1.0
hold_s = 4.0
"""


def _fly(d: Path, name: str, bias: tuple[float, float] | None) -> dict[str, Any]:
    d.mkdir(parents=True, exist_ok=True)
    m = d / "short.toml"
    m.write_text(MISSION)
    srv = ArdroneServer(at_port=0, navdata_port=0, seed=1, truth_log=d / f"{name}-truth.mcap", velocity_bias=bias)
    srv.start()
    try:
        uri = f"ardrone://127.0.0.1?at={srv.at_address[1]}&navdata={srv.navdata_address[1]}"
        doc = run_fly(uri, m, install_signals=False, max_duration=40.0, log=d / f"{name}.mcap")
    finally:
        srv.stop(timeout=3)
    assert doc["final_state"] == "LANDED"
    return {"flight": d / f"{name}.mcap", "truth": d / f"{name}-truth.mcap", "doc": doc}


@pytest.fixture(scope="module")
def clean(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    return _fly(tmp_path_factory.mktemp("truth"), "clean", None)


@pytest.fixture(scope="module")
def biased(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    return _fly(tmp_path_factory.mktemp("truth"), "biased", (0.05, 0.0))


def test_flight_log_and_truth_log_align(clean: dict[str, Any]) -> None:
    s = summary(clean["flight"], truth=clean["truth"])
    al = s["truth_alignment"]
    assert al["method"] == "clock"
    assert al["steps"] > 100 and al["steps_in_truth"] == al["steps"]
    # every packet used was sent (the truth log may miss a record or two of the last moments at close)
    assert al["seq_steps"] > 100 and al["seq_matched"] >= al["seq_steps"] - 3
    assert 0.0 <= al["navdata_age_at_step_ms"]["p50"] < 50.0 and al["navdata_age_at_step_ms"]["max"] < 200.0
    assert set(s["truth_metrics"]) == set(s["metrics"])
    for key, axes in s["truth_metrics"].items():
        assert set(axes) == set(s["metrics"][key])
    # a clean link and no bias: the flight's own view of its tracking is close to the truth's
    for ax in "xyz":
        assert abs(s["truth_metrics"]["rmse"][ax] - s["metrics"]["rmse"][ax]) < 0.05
    # the navdata sequence alone gives the same alignment as the clock
    log = read_log(clean["flight"])
    truth = read_truth(clean["truth"])
    by_clock = align_truth(log, truth)
    del log.metadata["clock"]
    by_seq = align_truth(log, truth)
    assert by_seq.method == "navdata_seq" and abs(by_seq.t0_s - by_clock.t0_s) < 0.02
    # the truth log saw the whole flight: it landed, and the 100 Hz samples carry the navdata sequence
    rows = truth.messages["/truth"]
    assert rows[-1]["position"]["z"] < 0.05 and max(r["position"]["z"] for r in rows) > 0.9
    dt = np.diff([r["t_us"] for r in rows])
    assert np.median(dt) == pytest.approx(10_000, abs=2_500)
    seqs = [r["navdata_seq"] for r in rows if r["navdata_seq"] is not None]
    assert seqs == sorted(seqs) and seqs[-1] >= max(m["seq"] for m in truth.messages["/truth/navdata"]) - 20
    phases = [e["detail"] for e in truth.messages["/truth/events"] if e["kind"] == "phase"]
    assert phases[0] == "landed -> takeoff" and phases[-1].endswith("-> landed")


def test_estimate_error_small_when_clean_and_grows_with_velocity_bias(clean: dict[str, Any],
                                                                     biased: dict[str, Any]) -> None:
    c = summary(clean["flight"], truth=clean["truth"])
    b = summary(biased["flight"], truth=biased["truth"])
    ce, be = c["estimate_error"], b["estimate_error"]
    assert ce["steps"] > 500 and be["steps"] > 500  # every MISSION step (the estimate runs between packets)
    # clean: centimetres (a few more if the machine stalls the loop for a few hundred ms mid-manoeuvre)
    assert ce["rmse"]["x"] < 0.06 and ce["rmse"]["y"] < 0.06 and ce["rmse"]["z"] < 0.1
    # 0.05 m/s forward bias for ~12 s airborne: the dead reckoning drifts forward by decimetres
    assert be["rmse"]["x"] > max(0.1, 2 * ce["rmse"]["x"]) and be["mean"]["x"] > 0.1
    assert b["measured_error"]["mean"]["x"] > 0.15 > 0.05 > abs(c["measured_error"]["mean"]["x"])
    assert abs(b["measured_error"]["mean"]["y"]) < 0.05  # the bias is along x only
    # the flight's own (measured) view of its tracking hides the drift; the truth shows it
    c_gap = c["truth_metrics"]["rmse"]["x"] - c["metrics"]["rmse"]["x"]
    b_gap = b["truth_metrics"]["rmse"]["x"] - b["metrics"]["rmse"]["x"]
    assert abs(c_gap) < 0.03 and b_gap > c_gap + 0.02
    # another flight's truth log: the sequence numbers repeat (every SITL run counts from 1), the packets do not
    with pytest.raises(LogError, match="do not overlap"):
        summary(biased["flight"], truth=clean["truth"])


def test_log_cli_summary_and_plot_with_truth_and_a_truncated_truth_log(clean: dict[str, Any],
                                                                       tmp_path: Path) -> None:
    out = tmp_path / "s.json"
    assert cli_main(["log", "summary", str(clean["flight"]), "--truth", str(clean["truth"]), "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert {"truth_metrics", "estimate_error", "measured_error", "truth_alignment"} <= set(doc)
    assert set(doc["estimate_error"]["rmse"]) == set(doc["estimate_error"]["max"]) == {"x", "y", "z"}
    pngs = tmp_path / "png"
    assert cli_main(["log", "plot", str(clean["flight"]), "--truth", str(clean["truth"]), "--out", str(pngs)]) == 0
    assert (pngs / "clean_tracking.png").stat().st_size > 10_000
    data = clean["truth"].read_bytes()
    cut = tmp_path / "cut-truth.mcap"
    cut.write_bytes(data[: len(data) // 2])
    s = summary(clean["flight"], truth=cut)
    assert any(w.startswith("truth log:") for w in s["warnings"])
    assert 0 < s["truth_alignment"]["steps_in_truth"] < s["truth_alignment"]["steps"]
    assert s["estimate_error"]["steps"] > 0
    assert cli_main(["log", "summary", str(clean["flight"]), "--truth", str(clean["flight"])]) == 2  # not a truth log


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_sitl_cli_truth_log_impair_and_velocity_bias_end_to_end(tmp_path: Path) -> None:
    at, nav = _free_udp_port(), _free_udp_port()
    truth = tmp_path / "truth.mcap"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(Path(__file__).parents[2]),
                                                                     os.environ.get("PYTHONPATH")]))}
    proc = subprocess.Popen(
        [sys.executable, "-m", "flightctl.cli", "sitl", "--ardrone", "--at-port", str(at), "--navdata-port", str(nav),
         "--seed", "3", "--truth-log", str(truth), "--impair", "loss=0.02,dup=0.05,delay=5ms",
         "--velocity-bias", "0.03,0"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
    try:
        assert proc.stderr is not None
        line = proc.stderr.readline()
        assert "sitl: AR.Drone on" in line and "link impaired: loss=0.02,dup=0.05,delay=5ms" in line
        assert "velocity bias 0.03,0 m/s" in line and "truth log" in line
        m = tmp_path / "short.toml"
        m.write_text(MISSION.replace("hold_s = 4.0", "hold_s = 2.0"))
        doc = run_fly(f"ardrone://127.0.0.1?at={at}&navdata={nav}", m, install_signals=False, max_duration=30.0,
                      log=tmp_path / "f.mcap")
        assert doc["final_state"] == "LANDED"
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=15)
        err = proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
    assert rc == 0
    assert "sitl: stopped" in err and "sitl: impairment" in err
    t = read_truth(truth)
    assert t.complete  # SIGINT reached the SITL through `flightctl sitl`: the truth log was closed
    final = t.messages["/truth/impairment"][-1]
    assert final["final"] and final["spec"] == "loss=0.02,dup=0.05,delay=5ms"
    assert final["up"]["lost"] + final["down"]["lost"] > 0 and final["down"]["duplicated"] > 0
    assert t.metadata["sitl"]["velocity_bias"] == "0.03,0"
    out = subprocess.run([sys.executable, "-m", "flightctl.cli", "log", "summary", str(tmp_path / "f.mcap"),
                          "--truth", str(truth), "--json", "-"], capture_output=True, text=True, timeout=120, env=env)
    assert out.returncode == 0, out.stderr
    s = json.loads(out.stdout)
    assert s["truth_alignment"]["seq_matched"] > 50 and s["estimate_error"]["mean"]["x"] > 0.0


HANG_S = 60.0
"""Bound of every wait on the SITL: reached only when it hangs (a loaded machine takes seconds)."""


@dataclass(frozen=True)
class _Chunk:
    first_ns: int  # log time of its first and last message (the SITL's clock, shifted to the wall clock)
    last_ns: int
    truth_seqs: tuple[int, ...]  # MCAP sequence numbers of its /truth messages


def _whole_chunks(path: Path) -> list[_Chunk]:
    """The chunks with messages that ``path`` holds whole, in file order: a file being written (or cut by
    a kill) is read up to the last record that is all there."""
    from mcap.records import Channel, Chunk, Message
    from mcap.stream_reader import StreamReader, breakup_chunk

    out: list[_Chunk] = []
    truth_ids: set[int] = set()
    with path.open("rb") as fh:
        try:
            for rec in StreamReader(fh, emit_chunks=True).records:
                if not isinstance(rec, Chunk):
                    continue
                inner = breakup_chunk(rec, validate_crc=True)
                truth_ids |= {r.id for r in inner if isinstance(r, Channel) and r.topic == "/truth"}
                msgs = [r for r in inner if isinstance(r, Message)]
                if msgs:
                    out.append(_Chunk(rec.message_start_time, rec.message_end_time,
                                      tuple(m.sequence for m in msgs if m.channel_id in truth_ids)))
        except Exception:  # noqa: BLE001 - the record being written (or the one the kill cut)
            pass
    return out


def test_a_sigkilled_sitl_loses_at_most_its_open_chunk(tmp_path: Path) -> None:
    """What a kill loses is judged by the file's own records, not by the test's clock: everything flushed
    before the kill is still there and nothing is missing before the end; the closed chunks show the
    writer flushing every flush interval of the records' time, so the open chunk the kill loses holds at
    most about one interval of records."""
    interval = inspect.signature(TruthLogger).parameters["flush_interval_s"].default
    truth = tmp_path / "truth.mcap"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(Path(__file__).parents[2]),
                                                                     os.environ.get("PYTHONPATH")]))}
    proc = subprocess.Popen([sys.executable, "-m", "sitl.server", "--ardrone", "--at-port", str(_free_udp_port()),
                             "--navdata-port", str(_free_udp_port()), "--truth-log", str(truth)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
    try:
        assert proc.stderr is not None and "sitl: AR.Drone on" in proc.stderr.readline()
        end = time.monotonic() + HANG_S
        while len(before := _whole_chunks(truth)) < 4:  # a few flushes on disk
            assert time.monotonic() < end, f"the truth log flushed {len(before)} chunks within {HANG_S:g} s"
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=HANG_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
    t = read_truth(truth)
    assert not t.complete and t.warnings
    after = _whole_chunks(truth)
    assert after[:len(before)] == before  # what was flushed before the kill is all there
    seqs = [s for c in after for s in c.truth_seqs]
    assert seqs == list(range(len(seqs))) and len(t.messages["/truth"]) == len(seqs)  # nothing missing
    assert [r["t_us"] for r in t.messages["/truth"]] == sorted({r["t_us"] for r in t.messages["/truth"]})
    spans = [(c.last_ns - c.first_ns) / 1e9 for c in after]
    # each chunk closes one flush interval after the one before it: the middle ones hold about one interval
    # (the writer looks every 50 ms; up to twice the interval on a machine that holds its thread up), the
    # first one less (the SITL started after the file was opened)
    assert all(s <= 2 * interval for s in spans), spans
    assert all(s >= 0.9 * interval for s in spans[1:]), spans
