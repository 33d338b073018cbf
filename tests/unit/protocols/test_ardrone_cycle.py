"""ClientSession cycles: one datagram per cycle, REF repeated until navdata confirms it, CONFIG
retried under loss; the emulated drone (DroneSession) on the other side, bytes in memory."""

from __future__ import annotations

import random

from protocols.ardrone.at import MAX_DATAGRAM, Comwdg, Config, Led, Pcmd, PcmdFlag, Ref, parse_datagram
from protocols.ardrone.client import REARM_CYCLES, ClientSession
from protocols.ardrone.drone import DroneSession
from protocols.ardrone.events import (
    ConfigAck,
    Emergency,
    RefConfirmed,
    RefTimeout,
    SequenceRejected,
    Takeoff,
)
from protocols.ardrone.navdata import HEALTHY_STATE, CtrlState, DroneState, NavdataDemo, ctrl_state

LANDED = NavdataDemo(ctrl_state=ctrl_state(CtrlState.LANDED), battery_percent=90)
HOVER = NavdataDemo(ctrl_state=ctrl_state(CtrlState.HOVERING), battery_percent=90)
LANDING = NavdataDemo(ctrl_state=ctrl_state(CtrlState.TRANS_LANDING), battery_percent=90)
PCMD = Pcmd(0, PcmdFlag.PROGRESSIVE, 0.1, -0.1, 0.0, 0.0)


def drain(session: ClientSession | DroneSession) -> list[object]:
    out: list[object] = []
    while (ev := session.next_event()) is not None:
        out.append(ev)
    return out


class Link:
    """Client and drone; the AT datagrams can be lost or held back and delivered later (reordered)."""

    def __init__(self, client: ClientSession | None = None) -> None:
        self.client = client or ClientSession()
        self.drone = DroneSession()
        self.t = 0
        self.client_events: list[object] = []
        self.drone_events: list[object] = []
        self.sent: list[bytes] = []
        self.drone.receive_wakeup(self.client.wakeup(0), 0)

    def deliver(self, datagrams: list[bytes]) -> None:
        for d in datagrams:
            self.drone.receive_at(d, self.t)
        self.drone_events += drain(self.drone)

    def navdata(self, demo: NavdataDemo = LANDED, state: DroneState | int = HEALTHY_STATE) -> None:
        self.client.receive_navdata(self.drone.navdata(demo, self.t, state=state), self.t)
        self.client_events += drain(self.client)

    def cycle(self, cmds: list[object] | None = None, dt: int = 20_000, deliver: bool = True) -> list[bytes]:
        self.t += dt
        out = self.client.cycle([PCMD] if cmds is None else cmds, self.t)  # type: ignore[list-item]
        self.sent += out
        if deliver:
            self.deliver(out)
        return out

    def bootstrap(self) -> None:
        for _ in range(20):
            self.navdata()
            self.cycle([])
            if self.client.ready and not self.drone.ack:
                drain(self.drone)
                self.drone_events.clear()
                self.client_events.clear()
                return
        raise AssertionError("bootstrap did not complete")


def test_a_cycle_is_one_datagram_with_consecutive_sequence_numbers() -> None:
    link = Link()
    link.bootstrap()
    assert link.client.request_ref("takeoff", link.t)
    link.t += 200_000
    link.navdata()  # nothing sent for 200 ms: the drone sets state bit 30 and the client owes a COMWDG
    assert DroneState.COM_WATCHDOG in link.client.last_navdata.state
    out = link.cycle()
    assert len(out) == 1
    cmds = parse_datagram(out[0])
    assert [type(c) for c in cmds] == [Comwdg, Ref, Pcmd]
    seqs = [c.seq for c in cmds]
    assert seqs == list(range(seqs[0], seqs[0] + 3))
    assert Takeoff() in link.drone_events and not any(isinstance(e, SequenceRejected) for e in link.drone_events)


def test_a_cycle_past_1024_bytes_splits_and_keeps_the_order() -> None:
    link = Link()
    link.bootstrap()
    cmds = [Led(0, 1, 2.0, 1)] * 80
    out = link.cycle(cmds)
    assert len(out) > 1 and all(len(d) <= MAX_DATAGRAM for d in out)
    seqs = [c.seq for d in out for c in parse_datagram(d)]
    assert seqs == list(range(seqs[0], seqs[0] + 80))


def test_takeoff_ref_goes_out_every_cycle_until_navdata_shows_flying() -> None:
    link = Link()
    link.bootstrap()
    link.client.request_ref("takeoff", link.t)
    for _ in range(4):  # the drone has not taken off yet (navdata still landed)
        link.cycle()
        link.navdata()
    assert link.client.ref_pending == "takeoff"
    link.cycle()
    link.navdata(HOVER, HEALTHY_STATE | DroneState.FLY)
    confirmed = [e for e in link.client_events if isinstance(e, RefConfirmed)]
    assert confirmed == [RefConfirmed("takeoff", 5, 100_000)]
    assert link.client.ref_pending is None and link.client.ref_sent == 5
    after = link.cycle()
    assert [type(c) for c in parse_datagram(after[0])] == [Pcmd]  # confirmed: no more REFs
    assert link.drone_events.count(Takeoff()) == 1  # a level: the drone acts on the first one only


def test_ref_survives_loss_and_reordering() -> None:
    link = Link()
    link.bootstrap()
    link.client.request_ref("takeoff", link.t)
    first = link.cycle(deliver=False)  # lost
    second = link.cycle(deliver=False)
    third = link.cycle(deliver=False)
    link.deliver(third)  # the newest cycle overtakes the others; they arrive stale
    link.deliver(second)
    link.deliver(first)
    assert link.drone.takeoff_requested
    assert link.drone_events.count(Takeoff()) == 1
    assert sum(isinstance(e, SequenceRejected) for e in link.drone_events) == 4  # REF+PCMD twice


def test_ref_times_out_and_stops() -> None:
    link = Link(ClientSession(ref_timeout_us=200_000))
    link.bootstrap()
    link.client.request_ref("takeoff", link.t)
    for _ in range(12):
        link.cycle(deliver=False)
        link.navdata()
    timeouts = [e for e in link.client_events if isinstance(e, RefTimeout)]
    assert len(timeouts) == 1 and timeouts[0].goal == "takeoff" and timeouts[0].cycles == 9
    assert link.client.ref_pending is None
    assert not any(isinstance(c, Ref) for c in parse_datagram(link.cycle()[0]))


def test_land_is_confirmed_by_the_landing_state() -> None:
    link = Link()
    link.bootstrap()
    link.client.request_ref("land", link.t)
    link.cycle()
    link.navdata(HOVER, HEALTHY_STATE | DroneState.FLY)
    assert link.client.ref_pending == "land"
    link.cycle()
    link.navdata(LANDING, HEALTHY_STATE | DroneState.FLY)  # still airborne, but landing
    assert [e for e in link.client_events if isinstance(e, RefConfirmed)] == [RefConfirmed("land", 2, 40_000)]


def test_emergency_bit_is_held_up_until_confirmed_then_down_so_it_toggles_once() -> None:
    link = Link()
    link.bootstrap()
    link.client.request_ref("takeoff", link.t)
    link.cycle()
    link.navdata(HOVER, HEALTHY_STATE | DroneState.FLY)
    assert link.client.request_ref("emergency", link.t)
    link.cycle(deliver=False)  # the first emergency REF is lost: the next one is the rising edge
    for _ in range(3):
        link.cycle()
        link.navdata(HOVER, HEALTHY_STATE | DroneState.FLY)
    link.cycle()
    link.navdata(LANDED, HEALTHY_STATE | DroneState.EMERGENCY)
    assert link.drone_events.count(Emergency()) == 1
    assert link.client.ref_pending is None
    refs = [c for _ in range(REARM_CYCLES + 2) for d in link.cycle() for c in parse_datagram(d) if isinstance(c, Ref)]
    assert refs == [Ref(refs[0].seq + 2 * i) for i in range(REARM_CYCLES)]  # bit 8 down, then no REF
    # already in emergency: a second emergency would toggle it off, so nothing is sent
    assert not link.client.request_ref("emergency", link.t)
    assert link.client.request_ref("reset", link.t)
    link.cycle()
    link.navdata(LANDED, HEALTHY_STATE)
    assert link.drone_events.count(Emergency()) == 2
    assert [e.goal for e in link.client_events if isinstance(e, RefConfirmed)] == ["takeoff", "emergency", "reset"]


def _toggle_at_once(first: str, second: str, start: DroneState) -> Link:
    """``first`` (a bit-8 REF) confirmed, then ``second`` (the other one) asked for in the same period, before
    a cycle went out (the loop reacts to the navdata that confirmed the first): both must toggle."""
    link = Link()
    link.bootstrap()
    started_in_emergency = DroneState.EMERGENCY in start

    def state() -> DroneState:  # the emulated drone's emergency bit: toggled by each Emergency it fired
        toggled = link.drone_events.count(Emergency()) % 2 == 1
        return HEALTHY_STATE | DroneState.EMERGENCY if toggled != started_in_emergency else HEALTHY_STATE

    link.navdata(LANDED, state())
    assert link.client.request_ref(first, link.t)  # type: ignore[arg-type]
    link.cycle()
    link.navdata(LANDED, state())
    assert link.client.ref_pending is None
    assert link.client.request_ref(second, link.t)  # type: ignore[arg-type]
    for _ in range(REARM_CYCLES + 3):
        link.cycle()
        link.navdata(LANDED, state())
    return link


def test_a_second_toggle_asked_for_at_once_still_gets_its_rising_edge() -> None:
    # an emergency confirmed, a reset at once: bit 8 goes down before it goes up again
    link = _toggle_at_once("emergency", "reset", HEALTHY_STATE)
    assert link.drone_events.count(Emergency()) == 2, link.drone_events
    assert [e.goal for e in link.client_events if isinstance(e, RefConfirmed)] == ["emergency", "reset"]
    # a reset confirmed (the drone was in emergency), a kill at once: the motors are cut
    link = _toggle_at_once("reset", "emergency", HEALTHY_STATE | DroneState.EMERGENCY)
    assert link.drone_events.count(Emergency()) == 2, link.drone_events
    assert [e.goal for e in link.client_events if isinstance(e, RefConfirmed)] == ["reset", "emergency"]
    refs = [c.emergency for d in link.sent for c in parse_datagram(d) if isinstance(c, Ref)]
    assert refs[:2] == [True, False]  # the reset's REF, then bit 8 down before the kill's


def test_poll_holds_owed_commands_for_the_next_cycle() -> None:
    link = Link(ClientSession(hold_us=25_000))
    link.bootstrap()
    link.cycle()
    link.client.request_ref("takeoff", link.t)
    assert link.client.poll(link.t + 10_000) == []  # a cycle is expected soon: the REF waits for it
    out = link.client.poll(link.t + 25_000)  # no cycle came: the REF goes by itself
    assert [type(c) for c in parse_datagram(out[0])] == [Ref]


def test_config_is_retried_until_acknowledged_under_loss() -> None:
    rng = random.Random(7)
    link = Link(ClientSession(ack_timeout_us=100_000, config_retries=30))
    link.bootstrap()
    link.client.set_config("control:altitude_max", "3000", link.t)
    for _ in range(300):
        link.t += 20_000
        out = link.client.poll(link.t)
        link.deliver([d for d in out if rng.random() >= 0.5])  # half the AT datagrams are lost
        if rng.random() >= 0.5:  # and half the navdata
            link.navdata()
        if not link.client.configs_pending:
            break
    assert ConfigAck("control:altitude_max", "3000") in link.client_events
    assert link.client.configs_pending == 0 and link.client.config_retries > 0
    assert link.drone.config["control:altitude_max"] == "3000" and not link.drone.ack


def test_bootstrap_survives_loss_of_the_first_navdata_and_the_mode_config() -> None:
    link = Link(ClientSession(ack_timeout_us=100_000))
    link.t += 70_000
    link.drone.navdata(LANDED, link.t)  # the first bootstrap packet is lost
    link.navdata()
    for _ in range(3):  # the navdata_demo CONFIG is lost three times
        link.cycle([], dt=110_000, deliver=False)
        link.navdata()
    assert not link.client.ready and link.client.config_retries >= 2
    for _ in range(10):
        link.cycle([], dt=110_000)
        link.navdata()
    assert link.client.ready
    assert any(isinstance(c, Config) for d in link.sent for c in parse_datagram(d))
