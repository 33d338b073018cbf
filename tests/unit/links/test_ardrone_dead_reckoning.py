"""The AR.Drone driver's dead reckoning is timed by the drone's clock (navdata sequence x period), not by
arrival: a gap of lost packets is bridged with the trapezoid of the velocities around it, jitter and
bursts change nothing, a sequence restart integrates nothing and an overtaken packet is dropped.

The driver's own session and event pump take the bytes (bootstrapped in memory against the emulated
drone's :class:`DroneSession`); the packets after the bootstrap are encoded here, sequence and arrival
time chosen by each test."""

from __future__ import annotations

import random

import pytest

from flightctl.links.ardrone import ArdroneTransport
from flightctl.messages import VehicleState
from protocols.ardrone.drone import DroneSession
from protocols.ardrone.link import DEMO_PERIOD_US, FULL_PERIOD_US
from protocols.ardrone.navdata import HEALTHY_STATE, CtrlState, DroneState, NavdataDemo, ctrl_state, encode_navdata

PERIOD_S = FULL_PERIOD_US / 1e6
LANDED = NavdataDemo(ctrl_state=ctrl_state(CtrlState.LANDED), battery_percent=90)


class Drone:
    """The driver with its session bootstrapped; :meth:`feed` hands it one packet as the socket would."""

    def __init__(self, demo: bool = False, start: int = 1000, **vehicle: object) -> None:
        self.link = ArdroneTransport("ardrone://127.0.0.1", vehicle={"ftrim": False, "link_delay_ms": "off",
                                                                     "navdata_demo": demo, **vehicle})
        self.period_us = DEMO_PERIOD_US if demo else FULL_PERIOD_US
        self.t = 0
        self.bootstrap(DroneSession())
        self.feed(start - 1, 0, flying=False)  # on the ground just before ``start``: the reference

    def bootstrap(self, drone: DroneSession) -> None:
        s = self.link.session
        drone.receive_wakeup(s.wakeup(self.t), self.t)
        for _ in range(40):
            self.t += 30_000
            for d in s.tick(self.t):
                drone.receive_at(d, self.t)
            while drone.next_event() is not None:
                pass
            s.receive_navdata(drone.navdata(LANDED, self.t, state=HEALTHY_STATE), self.t)
            self.link._events()
            if s.ready and not drone.ack:
                return
        raise AssertionError("bootstrap did not complete")

    def feed(self, seq: int, t_us: int, v: tuple[float, float] = (0.0, 0.0), *, flying: bool = True,
             watchdog: bool = False) -> VehicleState | None:
        """One packet of sequence ``seq`` arriving at ``t_us``, world velocity ``v`` [m/s] (psi 0); the
        state it gives (None if it gave none)."""
        state = HEALTHY_STATE | (DroneState.FLY if flying else 0) | (DroneState.COM_WATCHDOG if watchdog else 0)
        if self.link.navdata_demo:
            state |= DroneState.NAVDATA_DEMO
        major = CtrlState.HOVERING if flying else CtrlState.LANDED
        demo = NavdataDemo(ctrl_state=ctrl_state(major), battery_percent=80, altitude=1000 if flying else 0,
                           vx=v[0] * 1000.0, vy=-v[1] * 1000.0)  # navdata vy points right
        self.link._newest = None
        self.link.session.receive_navdata(encode_navdata(state, seq, [demo]), t_us)
        self.link._events()
        return self.link._newest

    def fly(self, seqs: range, v: tuple[float, float], t0_us: int, jitter_us: int = 0,
            rng: random.Random | None = None) -> VehicleState:
        """Packets ``seqs`` sent every period from ``t0_us``, each late by up to ``jitter_us``."""
        st = None
        for i, seq in enumerate(seqs):
            late = 0 if rng is None else rng.randrange(0, jitter_us + 1)
            st = self.feed(seq, t0_us + i * self.period_us + late, v) or st
        assert st is not None
        return st


def xy(st: VehicleState) -> tuple[float, float]:
    return st.position[0], st.position[1]


def test_constant_velocity_across_a_lost_0_7_s_gives_the_distance_flown() -> None:
    d = Drone()
    v = (0.3, -0.4)
    x0, y0 = xy(d.feed(1000, 10_000_000, v))  # type: ignore[arg-type]
    before = d.fly(range(1001, 1101), v, 10_005_000)  # 0.5 s
    assert xy(before) == pytest.approx((x0 + 0.15, y0 - 0.2), abs=1e-9)
    # 0.7 s of packets lost (an outage): the next one is 141 periods on, 0.705 s
    after = d.feed(1241, 10_500_000 + 705_000, v)
    assert after is not None
    assert xy(after) == pytest.approx((x0 + 0.3 * 1.205, y0 - 0.4 * 1.205), abs=1e-9)
    h = d.link.health().detail
    assert h["dr_gaps_bridged"] == 1 and h["dr_longest_gap_ms"] == 705 and h["dr_gaps_not_bridged"] == 0
    assert d.link.drain_events() == []


def test_a_gap_under_constant_acceleration_is_exact_with_the_trapezoid() -> None:
    d = Drone()
    d.feed(1000, 0, (0.0, 0.0))  # in the air, at rest
    st = d.feed(1140, 700_000, (0.7, 0.0))  # 0.7 s at 1 m/s^2 from rest: 0.245 m
    assert st is not None and xy(st) == pytest.approx((0.245, 0.0), abs=1e-9)


def test_jittered_arrivals_of_regular_sequences_give_the_regular_position() -> None:
    def flight(jitter_us: int, burst: bool) -> tuple[float, float]:
        d = Drone()
        rng = random.Random(7)
        st = d.feed(1000, 0, (0.0, 0.0))
        for k in range(1, 400):  # accelerating sideways: every step's length matters
            v = (0.2, 0.002 * k)
            t = k * FULL_PERIOD_US + rng.randrange(0, jitter_us + 1)
            if burst and 100 <= k < 200:
                t = 200 * FULL_PERIOD_US + (k - 100) * 10  # queued through a stall, drained in 1 ms
            st = d.feed(1000 + k, t, v) or st
        assert st is not None
        return xy(st)

    regular = flight(0, burst=False)
    assert regular[1] == pytest.approx(sum(0.5 * (0.002 * (k - 1) + 0.002 * k) * PERIOD_S for k in range(1, 400)))
    assert flight(20_000, burst=False) == pytest.approx(regular, abs=1e-12)
    assert flight(3_000, burst=True) == pytest.approx(regular, abs=1e-12)


def test_demo_mode_steps_by_its_own_period() -> None:
    d = Drone(demo=True, start=100)
    x0 = d.feed(100, 0, (0.6, 0.0)).position[0]  # type: ignore[union-attr]
    d.fly(range(101, 116), (0.6, 0.0), DEMO_PERIOD_US)  # 15 packets, 1 s
    st = d.feed(120, 21 * DEMO_PERIOD_US, (0.6, 0.0))  # 4 lost
    assert st is not None and st.position[0] == pytest.approx(x0 + 0.6 * 20 * DEMO_PERIOD_US / 1e6, abs=1e-9)


def test_a_sequence_restart_integrates_nothing() -> None:
    d = Drone(start=50_000)
    d.fly(range(50_000, 50_200), (0.5, 0.0), 1_000_000)
    x0 = d.link._xy[0]
    # the drone counts from 1 again (here while the session resynchronises on the watchdog bit)
    st = d.feed(3, 2_005_000, (0.5, 0.0), watchdog=True)
    assert st is not None and st.seq == 3 and st.position[0] == x0  # the newest state, nothing integrated
    st = d.feed(4, 2_010_000, (0.5, 0.0))
    assert st is not None and st.position[0] == pytest.approx(x0 + 0.5 * PERIOD_S, abs=1e-12)
    assert d.link.health().detail["dr_restarts"] == 1


def test_a_reboot_into_bootstrap_integrates_nothing_across_it() -> None:
    d = Drone(start=50_000)
    d.fly(range(50_000, 50_200), (0.5, 0.0), 1_000_000)
    x0 = d.link._xy[0]
    d.t = 3_000_000
    drone = DroneSession()
    d.bootstrap(drone)  # the drone rebooted (it counts from 1): bootstrap packets, the mode CONFIG again
    assert d.link.session.ready and drone.navdata_sequence < 50
    assert d.link._newest is not None and d.link._newest.position[0] == x0  # nothing integrated through it
    seq = drone.navdata_sequence + 1
    first = d.feed(seq, d.t + 5_000, (0.5, 0.0))  # airborne again one period later
    second = d.feed(seq + 1, d.t + 10_000, (0.5, 0.0))
    assert first is not None and second is not None
    assert first.position[0] == pytest.approx(x0 + 0.25 * PERIOD_S, abs=1e-12)  # from rest on the ground
    assert second.position[0] == pytest.approx(x0 + 0.75 * PERIOD_S, abs=1e-12)
    assert d.link.health().detail["dr_restarts"] == 0 and d.link.drain_events() == []


def test_an_overtaken_or_duplicated_packet_moves_nothing_back() -> None:
    d = Drone()
    v = (0.4, 0.1)
    x0, y0 = xy(d.fly(range(1000, 1100), v, 0))
    # after an outage the drone sets the watchdog bit and the session lets older packets through
    a = d.feed(1240, 1_200_000, v, watchdog=True)
    b = d.feed(1242, 1_205_000, v, watchdog=True)
    stale0 = d.link.health().stale
    assert d.feed(1241, 1_206_000, (-3.0, -3.0), watchdog=True) is None  # overtaken on the way: dropped
    assert d.feed(1242, 1_207_000, v, watchdog=True) is None  # a duplicate
    assert d.link.health().stale == stale0 + 2
    assert d.link.last_navdata is not None and d.link.last_navdata.sequence == 1242
    c = d.feed(1243, 1_210_000, v, watchdog=True)
    assert a is not None and b is not None and c is not None
    assert [s.seq for s in (a, b, c)] == [1240, 1242, 1243]
    assert a.position[0] < b.position[0] < c.position[0]
    assert xy(c) == pytest.approx((x0 + 0.4 * 144 * PERIOD_S, y0 + 0.1 * 144 * PERIOD_S), abs=1e-9)


def test_a_gap_longer_than_the_bound_is_not_integrated_and_is_reported() -> None:
    d = Drone(dr_max_gap_s=1.0)
    d.fly(range(1000, 1100), (0.5, 0.0), 0)
    x0 = d.link._xy[0]
    st = d.feed(1400, 2_000_000, (0.5, 0.0))  # 1.5 s
    assert st is not None and st.position[0] == x0
    assert d.link.health().detail["dr_gaps_not_bridged"] == 1
    events = d.link.drain_events()
    assert events == [("link", "dead reckoning not carried across a navdata gap of 1.50 s "
                               "(over dr_max_gap_s = 1 s): x, y held")]
    st = d.feed(1401, 2_005_000, (0.5, 0.0))  # and it goes on from there
    assert st is not None and st.position[0] == pytest.approx(x0 + 0.5 * PERIOD_S, abs=1e-12)
    # the default bound is the flight's land_timeout: 5 s
    d5 = Drone()
    x0 = d5.feed(1000, 0, (0.5, 0.0)).position[0]  # type: ignore[union-attr]
    st = d5.feed(1000 + 980, 4_900_000, (0.5, 0.0))
    assert st is not None and st.position[0] == pytest.approx(x0 + 0.5 * 4.9, abs=1e-9)


def test_nothing_is_integrated_on_the_ground() -> None:
    d = Drone()
    d.feed(1000, 0, (0.5, 0.0), flying=False)  # (a drone on the ground reads about 0; this one does not)
    st = d.feed(1100, 500_000, (0.5, 0.0), flying=False)
    assert st is not None and xy(st) == (0.0, 0.0)
    st = d.feed(1101, 505_000, (0.5, 0.0))  # the first airborne packet: one period from the last on the ground
    assert st is not None and st.position[0] == pytest.approx(0.5 * PERIOD_S, abs=1e-12)


@pytest.mark.parametrize("bad", [0.0, -1.0, 61.0, float("nan"), "soon"])
def test_dr_max_gap_s_is_checked(bad: object) -> None:
    from flightctl.links.base import LinkError

    with pytest.raises(LinkError, match="dr_max_gap_s|bad vehicle config"):
        ArdroneTransport("ardrone://127.0.0.1", vehicle={"dr_max_gap_s": bad})
