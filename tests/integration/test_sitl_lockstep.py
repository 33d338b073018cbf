"""sitl:// over real UDP on 127.0.0.1: one loop, one plant -> the same numbers as inproc://."""

import inspect
import json
import math
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from flightctl.links import open_link
from flightctl.links.base import LinkError
from flightctl.links.sitl import SitlTransport, sim_setup
from flightctl.messages import Command
from flightctl.sim import run_sim
from protocols import hil
from protocols.mavlink import new_codec
from sitl.lockstep import LockstepServer

DURATION = 5.0


@pytest.fixture
def server():
    srv = LockstepServer(port=0).start()
    try:
        yield srv
    finally:
        srv.stop()


def _over_sitl(name, uri, plant="linear", **link_options):
    """``run_sim(name, link=uri)`` once sim.py takes a link; until then the same loop built here."""
    if "link" in inspect.signature(run_sim).parameters and not link_options:
        return run_sim(name, plant=plant, duration=DURATION, link=uri)
    from flightctl.control.hybrid import Autopilot
    from flightctl.metrics import tracking_metrics
    from flightctl.runtime.clock import LockstepClock
    from flightctl.runtime.loop import Budgets, Loop
    from flightctl.scenario import load_scenario
    from flightctl.sim import SimTrace, build

    sc = load_scenario(name)
    cfg, _, merged = build(sc, None, None, None, None, plant)
    link = SitlTransport(uri, period=cfg.T, setup=sim_setup(plant, merged, dict(sc.plant), sc.initial, sc.seed, cfg.T),
                         **link_options)
    trace = SimTrace()
    with link:
        loop = Loop(link, Autopilot(cfg), LockstepClock(cfg.T), sc.reference, budgets=Budgets(send=float("inf")),
                    preview=sc.preview, on_step=trace.add)
        stats = loop.run(DURATION)
    arr = trace.arrays()
    result = {"metrics": tracking_metrics(arr["t"], arr["ref"], arr["pos"], cfg.T), "loop": stats.summary(),
              "events": [{"t": e.t, "kind": e.kind, "detail": e.detail} for e in stats.events]}

    class Run:
        pass

    run = Run()
    run.result, run.trace = result, trace
    return run


@pytest.mark.parametrize("name", ["hover", "setpoints"])
def test_sitl_gives_the_same_numbers_as_inproc(server, name):
    ref = run_sim(name, duration=DURATION)
    got = _over_sitl(name, server.uri)
    a, b = ref.trace.arrays(), got.trace.arrays()
    why = f"events {got.result['events']}, server {server.stats}"  # what to look at if this ever differs
    for key in ("t", "pos", "vel", "meas", "att", "cmd", "gamma"):
        np.testing.assert_array_equal(a[key], b[key], err_msg=f"{key}; {why}")  # bit for bit
    assert json.dumps(ref.result["metrics"], sort_keys=True) == json.dumps(got.result["metrics"], sort_keys=True)
    assert got.result["loop"]["steps"] == round(DURATION / 0.01) and got.result["events"] == []
    assert server.stats["steps"] == round(DURATION / 0.01) and server.stats["malformed"] == 0


def test_float32_only_link_stays_within_1e5_relative(server):
    """Without the float64 companions the controller sees float32 numbers: close, not identical."""
    ref = run_sim("setpoints", duration=DURATION).result["metrics"]
    got = _over_sitl("setpoints", server.uri, exact=False).result["metrics"]
    for key, per_axis in ref.items():
        for ax, v in per_axis.items():
            w = got[key][ax]
            if v is None or w is None or math.isnan(v):
                assert v is w or (math.isnan(v) and math.isnan(w)), (key, ax, v, w)
            else:
                assert abs(w - v) <= 1e-5 * max(abs(v), 1e-9) + 1e-12, (key, ax, v, w)


def test_registry_opens_sitl(server):
    link = open_link(server.uri, period=0.01, setup={"initial": [0.0, 0.0, 1.0], "options": {}})
    assert isinstance(link, SitlTransport)
    with link:
        s0 = link.read_state(0.01)
        link.send(Command(0, 0.0, 0.0, 0.0))
        s1 = link.read_state(0.01)
    assert (s0.t_us, s1.t_us) == (0, 10_000) and s1.flying and not s1.landed


def test_lost_server_is_a_link_error_within_the_timeout(server):
    link = SitlTransport(server.uri + "?timeout=0.3&retry=0.1", setup={"initial": [0.0, 0.0, 1.0]})
    with link:
        link.read_state(0.0)
        link.send(Command(0, 0.0, 0.0, 0.0))
        assert link.read_state(0.0).t_us == 10_000  # answered
        server.stop()
        t0 = time.monotonic()
        link.send(Command(0, 0.0, 0.0, 0.0))  # returns at once: the answer is read_state's to wait for
        assert time.monotonic() - t0 < 0.05
        with pytest.raises(LinkError, match="no answer"):
            link.read_state(0.0)  # waits the link's timeout (lockstep), not the loop's 0 s
        assert 0.25 < time.monotonic() - t0 < 0.6
        assert link.read_state(0.01) is None  # no stale state after a lost step: the failsafes see the loss
        h = link.health()
        assert h.detail["timeouts"] == 1 and h.detail["retries"] >= 1


def test_no_server_at_all_fails_open_quickly():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    link = SitlTransport(f"sitl://127.0.0.1:{port}?timeout=0.3")
    t0 = time.monotonic()
    with pytest.raises(LinkError):
        link.open()
    assert time.monotonic() - t0 < 0.8
    link.close()


def test_loop_survives_a_lost_server(server):
    from flightctl.control.hybrid import Autopilot
    from flightctl.runtime.clock import LockstepClock
    from flightctl.runtime.loop import Budgets, Loop
    from flightctl.scenario import load_scenario
    from flightctl.sim import build

    sc = load_scenario("hover")
    cfg, _, merged = build(sc)
    link = SitlTransport(server.uri + "?timeout=0.1&retry=0.05",
                         setup=sim_setup("linear", merged, dict(sc.plant), sc.initial, sc.seed, cfg.T))
    with link:
        loop = Loop(link, Autopilot(cfg), LockstepClock(cfg.T), sc.reference, budgets=Budgets(send=float("inf")))
        loop.run(0.1)
        server.stop()
        loop.run(0.05)
    assert loop.stats.missed_reads >= 4 and loop.read_errors >= 4 and loop.send_errors == 0
    assert any(e.kind == "link_error" and "no answer" in e.detail for e in loop.stats.events)


def test_server_counts_malformed_datagrams(server):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for junk in (b"", b"\x00" * 10, b"\xfd\xff" + bytes(300), b"hello sitl"):
            s.sendto(junk, server.address)
        deadline = time.monotonic() + 2.0
        while server.stats["malformed"] < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
    assert server.stats["malformed"] >= 3 and server.running


def test_client_counts_malformed_datagrams():
    """A fake SITL answers the setup with garbage first, then a valid state: counted, then accepted."""
    fake = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    fake.bind(("127.0.0.1", 0))
    fake.settimeout(2.0)
    codec = new_codec()

    def serve():
        try:
            _, addr = fake.recvfrom(65535)
            fake.sendto(b"\xfd\x20\x00\x00garbage-garbage", addr)
            meas = hil.HilState(0.0, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
            fake.sendto(hil.encode_state(codec, meas, hil.HilTruth(0.0, meas.position, meas.velocity, meas.attitude)),
                        addr)
        except OSError:
            pass

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    try:
        link = SitlTransport(f"sitl://127.0.0.1:{fake.getsockname()[1]}?timeout=1.0")
        with link:
            assert link.read_state(0.0).position == (0.0, 0.0, 1.0)
            assert link.health().malformed >= 1
    finally:
        th.join(2.0)
        fake.close()


def test_server_stop_is_bounded_and_idempotent():
    srv = LockstepServer(port=0).start()
    try:
        link = SitlTransport(srv.uri, setup={"initial": [0.0, 0.0, 1.0]})
        link.open()
        link.send(Command(0, 0.0, 0.0, 0.0))
        t0 = time.monotonic()
        srv.stop()
        assert time.monotonic() - t0 < 1.0 and not srv.running
        srv.stop()
        link.close()
        link.close()
    finally:
        srv.stop()


def test_bad_setup_is_reported_by_the_sitl(server):
    link = SitlTransport(server.uri, setup={"options": {"no_such_option": 1}})
    with pytest.raises(LinkError, match="SITL says"):
        link.open()


def test_command_line_server_flies():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen([sys.executable, "-m", "sitl.lockstep", "--port", str(port), "--seed", "3"],
                            stderr=subprocess.PIPE, text=True)
    try:
        assert "lockstep" in proc.stderr.readline()
        with SitlTransport(f"sitl://127.0.0.1:{port}?timeout=2", setup={"initial": [0.0, 0.0, 1.0]}) as link:
            for _ in range(10):
                link.read_state(0.0)
                link.send(Command(0, 0.0, 0.0, 0.0))
            assert link.read_state(0.0).t_us == 100_000
    finally:
        proc.terminate()
        try:
            assert proc.wait(5) == 0
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(5)


def test_sim_over_a_dead_sitl_stops_with_a_link_error_not_a_hang(server):
    from flightctl.links.base import LinkError
    from flightctl.sim import run_sim

    def kill_at_1s(rec):
        if rec.t >= 1.0 and server.running:
            server.stop()

    t0 = time.monotonic()
    with pytest.raises(LinkError, match="link errors in a row"):
        run_sim("hover", duration=60.0, link=server.uri, on_step=kill_at_1s)
    assert time.monotonic() - t0 < 15.0  # three 1 s timeouts, not 59 of them


def test_polling_server_in_this_thread_serves_and_stops_from_another_thread():
    """serve() (the command line's way) runs the loop in the calling thread; stop() from elsewhere
    ends it within its bound. The server polls (spin_s > 0); the client polls too: spin=auto sees the
    second thread and does not."""
    srv = LockstepServer(port=0, spin_s=0.002)
    bound = threading.Event()
    th = threading.Thread(target=srv.serve, args=(bound.set,), daemon=True)
    th.start()
    try:
        assert bound.wait(2.0)
        link = SitlTransport(srv.uri, setup={"initial": [0.0, 0.0, 1.0]})
        assert link.spin_auto
        with link:
            for _ in range(20):
                link.read_state(0.0)
                link.send(Command(0, 0.0, 0.0, 0.0))
            assert link.read_state(0.0).t_us == 200_000
        assert srv.stats["steps"] == 20
    finally:
        t0 = time.monotonic()
        srv.stop()
        th.join(2.0)
        assert not th.is_alive() and time.monotonic() - t0 < 1.0


def test_spin_option_is_checked():
    assert SitlTransport("sitl://127.0.0.1:1?spin=0").spin == 0.0
    assert SitlTransport("sitl://127.0.0.1:1?spin=0.001").spin == 0.001
    for bad in ("fast", "-1", "5"):  # not a number; < 0; > timeout (1 s)
        with pytest.raises(LinkError, match="spin"):
            SitlTransport(f"sitl://127.0.0.1:1?spin={bad}")
    with pytest.raises(ValueError, match="spin_s"):
        LockstepServer(port=0, spin_s=-0.1)


def test_command_line_rejects_a_bad_spin():
    r = subprocess.run([sys.executable, "-m", "sitl.lockstep", "--port", "0", "--spin", "-1"],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "--spin" in r.stderr


def test_an_action_taken_while_a_step_is_in_flight_goes_with_the_next_step(server):
    with SitlTransport(server.uri, setup={"initial": [0.0, 0.0, 0.0], "flying": False}) as link:
        assert not link.read_state(0.0).flying
        link.send(Command(0, 0.0, 0.0, 0.0))  # in flight, without the take-off
        link.takeoff()  # between send and read: the answer to the first step must not swallow it
        assert not link.read_state(0.0).flying
        link.send(Command(0, 0.0, 0.0, 0.5))
        assert link.read_state(0.0).flying
