"""The SITL truth log: schemas that validate, crash tolerance, the server's 100 Hz record and its CLI flags."""

from __future__ import annotations

import socket
import time
from pathlib import Path

import jsonschema
import pytest
from helpers import wait_until

from flightctl.logs.review import LogError, read_truth
from protocols.ardrone.navdata import decode_navdata
from sitl.server import TRUTH_PERIOD_US, ArdroneServer, main, parse_velocity_bias
from sitl.truthlog import CHANNELS, TruthLogger


class _State:
    position = (1.0, 2.0, 3.0)
    velocity = (0.1, 0.2, float("nan"))
    attitude = (0.01, 0.02, 0.03)
    wind = (0.5, 0.0, 0.0)
    gamma = 0.0


class _Cmd:
    theta_in, phi_in, v_z_in, yaw_rate = 0.1, -0.1, 0.2, 0.0


def _write(path: Path, n: int = 300, close: bool = True, **kw: object) -> TruthLogger:
    tl = TruthLogger(path, chunk_size=4096, fsync=False, **kw)  # type: ignore[arg-type]
    for i in range(n):
        t = 1_000_000 + i * TRUTH_PERIOD_US
        tl.truth(t, _State(), _Cmd(), "flying", i // 2 or None, t - 3000 if i > 1 else None)
        if i % 2 == 0:
            tl.navdata(t, i // 2 + 1, t - 1000, 1)
        if i % 100 == 0:
            tl.impairment(t, {"spec": "loss=0.1", "seed": 0, "outages": 0, "up": {"lost": i}, "down": {"lost": 0}})
    tl.event(2_000_000, "phase", "hovering -> flying")
    if close:
        tl.close({"stats": {"navdata_tx": 150}})
    return tl


def test_every_message_validates_against_its_channel_schema(tmp_path: Path) -> None:
    p = tmp_path / "t.mcap"
    _write(p)
    log = read_truth(p)
    assert log.complete and not log.warnings
    assert set(log.schemas) == set(CHANNELS)
    for topic, (name, schema) in log.schemas.items():
        assert name == CHANNELS[topic][0]
        jsonschema.Draft202012Validator.check_schema(schema)
        msgs = log.messages[topic]
        assert msgs, topic
        for m in msgs:
            jsonschema.validate(m, schema)
    truth = log.messages["/truth"]
    assert len(truth) == 300 and truth[0]["velocity"]["z"] is None  # NaN -> null
    assert truth[1]["t"] - truth[0]["t"] == pytest.approx(0.01)
    assert log.metadata["sitl"]["clock"] == "monotonic_us" and log.meta_json("result", "stats") == {"navdata_tx": 150}
    # MCAP log_time is the wall clock: within a day of now
    assert abs(log.log_time_ns["/truth"][0] - time.time_ns()) < 86_400 * 10**9


def test_a_truncated_truth_log_still_reads(tmp_path: Path) -> None:
    p = tmp_path / "t.mcap"
    _write(p, n=2000)
    whole = read_truth(p)
    data = p.read_bytes()
    for frac in (0.3, 0.6, 0.95):
        cut = tmp_path / f"cut{frac}.mcap"
        cut.write_bytes(data[: int(len(data) * frac)])
        log = read_truth(cut)
        assert not log.complete and log.warnings
        n = len(log.messages["/truth"])
        assert 0 < n <= len(whole.messages["/truth"])
        if frac < 0.9:  # the chunks themselves are cut, not just the summary section
            assert n < len(whole.messages["/truth"])
        assert [m["t_us"] for m in log.messages["/truth"]] == [m["t_us"] for m in whole.messages["/truth"][:n]]


def test_an_unclosed_truth_log_loses_at_most_the_flush_interval(tmp_path: Path) -> None:
    p = tmp_path / "t.mcap"
    tl = TruthLogger(p, flush_interval_s=0.2, fsync=False)
    for i in range(50):
        tl.truth(i * TRUTH_PERIOD_US, _State(), _Cmd(), "landed", None, None)

    def flushed() -> bool:
        try:
            return len(read_truth(p).messages.get("/truth", [])) == 50
        except LogError:  # nothing flushed yet: no channel in the file
            return False

    wait_until(flushed, 3.0, "a flushed chunk")
    tl.close()


def test_a_flight_log_is_not_a_truth_log(tmp_path: Path) -> None:
    from flightctl.logs.writer import McapLogger

    p = tmp_path / "f.mcap"
    McapLogger(p, fsync=False).close()
    with pytest.raises(LogError, match="not a SITL truth log"):
        read_truth(p)


def test_server_records_truth_at_100_hz_with_navdata_sequence_and_impairment(tmp_path: Path) -> None:
    p = tmp_path / "truth.mcap"
    srv = ArdroneServer(at_port=0, navdata_port=0, seed=2, truth_log=p, impair="dup=0.5", velocity_bias=(0.02, 0.0))
    srv.start()
    cli = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    cli.bind(("127.0.0.1", 0))
    cli.settimeout(0.2)
    seqs: list[int] = []
    try:
        assert srv.firmware.cfg.velocity_bias_x == 0.02
        cli.sendto(b"\x01\x00\x00\x00", srv.navdata_address)
        end = time.monotonic() + 1.2
        while time.monotonic() < end:
            try:
                seqs.append(decode_navdata(cli.recv(4096)).sequence)
            except TimeoutError:
                cli.sendto(b"\x01\x00\x00\x00", srv.navdata_address)
    finally:
        cli.close()
        srv.stop()
    assert srv.truth_log is None  # closed by stop()
    log = read_truth(p)
    assert log.complete
    truth = log.messages["/truth"]
    dt = [b["t_us"] - a["t_us"] for a, b in zip(truth, truth[1:], strict=False)]
    assert len(truth) >= 80 and sorted(dt)[len(dt) // 2] == pytest.approx(TRUTH_PERIOD_US, abs=2500)
    sent = {m["seq"] for m in log.messages["/truth/navdata"]}
    assert seqs and set(seqs) <= sent  # every packet received was recorded as sent
    assert {m["navdata_seq"] for m in truth} - {None} <= sent
    imp = log.messages["/truth/impairment"]
    assert imp[-1]["final"] and imp[-1]["down"]["duplicated"] > 0 and imp[-1]["spec"] == "dup=0.5"
    assert any(e["kind"] == "subscribers" for e in log.messages["/truth/events"])
    assert log.metadata["sitl"]["velocity_bias"] == "0.02,0"


def test_velocity_bias_argument() -> None:
    assert parse_velocity_bias("0.03, -0.01") == (0.03, -0.01)
    for bad in ("0.03", "a,b", "1,2,3", "nan,0"):
        with pytest.raises(ValueError, match="velocity-bias"):
            parse_velocity_bias(bad)
    with pytest.raises(SystemExit):
        main(["--ardrone", "--velocity-bias", "fast"])


def test_an_unwritable_truth_log_fails_start_and_frees_the_ports(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("")
    srv = ArdroneServer(at_port=0, navdata_port=0, truth_log=tmp_path / "file" / "truth.mcap")
    with pytest.raises(OSError):
        srv.start()
    assert srv.truth_log is None
    with pytest.raises(RuntimeError, match="not started"):
        _ = srv.at_address
    srv.stop()  # still idempotent
