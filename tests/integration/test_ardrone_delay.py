"""Navdata modes and delay compensation over ``ardrone://``: the real driver against the SITL drone on
127.0.0.1 with its link delayed in both directions, judged against the SITL's truth."""

import math
import time

import numpy as np
import pytest
from helpers import ardrone_uri

from flightctl.fly import run_fly
from flightctl.links.ardrone import ArdroneTransport, load_vehicle
from flightctl.links.base import LinkError
from flightctl.logs.review import read_log
from flightctl.messages import HOVER_COMMAND
from sitl.server import ArdroneServer

MISSION = """
[mission]
name = "step"
[[leg]]
x = 1.2
y = 0.0
z = 1.0
hold_s = 5.0
[[leg]]
x = 1.2
y = 1.0
z = 1.0
hold_s = 5.0
"""


class TruthArdrone(ArdroneTransport):
    """The driver, its ``truth()`` the SITL's (judging only)."""

    def __init__(self, uri, server, **options):
        super().__init__(uri, **options)
        self._server = server

    def truth(self):
        return self._server.truth()


def _server(impair=None, seed=1):
    srv = ArdroneServer(host="127.0.0.1", at_port=0, navdata_port=0, seed=seed, impair=impair)
    srv.start()
    return srv


def test_navdata_query_takes_a_port_a_mode_or_both():
    assert ArdroneTransport("ardrone://127.0.0.1?navdata=demo").navdata_demo is True
    t = ArdroneTransport("ardrone://127.0.0.1?navdata=full")
    assert t.navdata_demo is False and t.navdata_port == 5554
    t = ArdroneTransport("ardrone://127.0.0.1?navdata=5600,demo")
    assert t.navdata_demo is True and t.navdata_port == 5600
    assert ArdroneTransport("ardrone://127.0.0.1?navdata=5600").navdata_port == 5600
    assert ArdroneTransport("ardrone://127.0.0.1").navdata_demo is False  # full is the default
    assert ArdroneTransport("ardrone://127.0.0.1", vehicle={"navdata_demo": True}).navdata_demo is True
    with pytest.raises(LinkError, match="bad port"):
        ArdroneTransport("ardrone://127.0.0.1?navdata=fast")
    with pytest.raises(LinkError, match="link_delay_ms"):
        ArdroneTransport("ardrone://127.0.0.1", vehicle={"link_delay_ms": "soon"})


def _rate(mode):
    srv = _server()
    try:
        link = ArdroneTransport(ardrone_uri(srv, mode))
        with link:
            n = 0
            end = time.monotonic() + 1.0
            while time.monotonic() < end:
                if link.read_state(0.02) is not None:
                    n += 1
            rx = link.health().detail["navdata_datagrams"]
        return n, rx
    finally:
        srv.stop(timeout=3)


def test_full_mode_streams_200_hz_and_demo_15_hz():
    n_full, rx_full = _rate(",full")
    n_demo, rx_demo = _rate(",demo")
    assert n_demo <= 25 and n_full >= 60  # states per second read (a read drains every packet queued)
    assert rx_full > 5 * rx_demo


@pytest.mark.parametrize("delay_ms", [0, 80])
def test_link_delay_is_measured_and_carried_by_the_state(delay_ms):
    srv = _server(impair=f"delay={delay_ms}ms" if delay_ms else None)
    try:
        link = ArdroneTransport(ardrone_uri(srv))
        with link:
            states = [s for _ in range(100) if (s := link.read_state(0.05)) is not None]
            assert abs(link.link_delay - delay_ms / 1000.0) < 0.03  # within 30 ms: a loaded host adds its own queueing
            ages = np.array([s.age for s in states[20:]])
            assert np.all(np.array([s.command_delay for s in states[20:]]) == link.link_delay)
            assert abs(float(np.median(ages)) - delay_ms / 1000.0) < 0.03
    finally:
        srv.stop(timeout=3)


def _fly(tmp_path, compensate, delay_ms=80, seed=1):
    srv = _server(impair=f"delay={delay_ms}ms", seed=seed)
    try:
        vehicle = load_vehicle()
        vehicle["link_delay_ms"] = "auto" if compensate else "off"
        link = TruthArdrone(ardrone_uri(srv), srv, vehicle=vehicle)
        m = tmp_path / "step.toml"
        m.write_text(MISSION)
        log = tmp_path / f"f{int(compensate)}.mcap"
        doc = run_fly(link, m, install_signals=False, max_duration=40.0, log=log,
                      overrides={"estimator": {"delay_compensation": compensate}})
    finally:
        srv.stop(timeout=3)
    est, tru = [], []
    for d in read_log(log).messages["/state"]:
        if d["flight_state"] == "MISSION" and d["truth"] is not None:
            e, t = d["estimate"], d["truth"]["position"]
            est.append([e[k] for k in "xyz"] if isinstance(e, dict) else list(e))
            tru.append([t[k] for k in "xyz"] if isinstance(t, dict) else list(t))
    e, t = np.array(est), np.array(tru)
    lead = delay_ms // 10  # the state when this step's command acts: one uplink delay later
    err = e[:-lead] - t[lead:]
    err = err[np.all(np.isfinite(err), axis=1)]
    return doc, float(np.sqrt(np.mean(err[:, :2] ** 2))), doc["metrics"]["overshoot_pct"]


def test_compensation_tracks_better_at_80_ms(tmp_path):
    off, lead_off, over_off = _fly(tmp_path, compensate=False)
    on, lead_on, over_on = _fly(tmp_path, compensate=True)
    for doc in (off, on):
        assert doc["final_state"] == "LANDED" and doc["failsafes"] == []
    # the state the controller acts on is much nearer the truth when its command lands ...
    assert lead_on < 0.6 * lead_off, (lead_on, lead_off)
    # ... and the legs overshoot no more (with the offset-free target both stay within a few per cent;
    # one real-time flight each, so a point of margin)
    assert over_on["x"] + over_on["y"] <= over_off["x"] + over_off["y"] + 1.0, (over_on, over_off)
    assert math.isfinite(on["metrics"]["rmse"]["x"])


def test_an_outage_does_not_inflate_the_link_delay():
    # 10 ms each way, a 1.3 s outage: the navdata requests sent in it are lost, and the drone streams on after
    # it, so the first packet after it answers no request (it came up to a request interval after the last
    # one). The estimate stays near the one at open: a sample after a loss counts only up to 3 times the
    # estimate, a far longer one is no round trip
    srv = _server(impair="delay=10ms,outage=1.3s@2s")
    try:
        with ArdroneTransport(ardrone_uri(srv)) as link:
            at_open = link.link_delay
            end = time.monotonic() + 6.0
            while time.monotonic() < end:
                link.read_state(0.01)
                link.send(HOVER_COMMAND)
            assert link.health().detail["navdata_timeouts"] == 1
            assert 0.005 < at_open < 0.05
            assert link.link_delay <= 2.0 * at_open + 1e-9, (at_open, link.link_delay)
    finally:
        srv.stop(timeout=3)
