"""The AR.Drone driver's dead reckoning through a Wi-Fi outage: the SITL drone on 127.0.0.1, its link
jittered (20 +- 10 ms, so reordered) and cut for 0.7 s by a forced outage while the drone flies
sideways; the driver's y against the SITL's true position before and after the outage. The same
through a stall of the SITL's loop (its process stopped while the plant flies on)."""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable
from typing import Any

from helpers import ardrone_uri, sitl_drone

from flightctl.links.ardrone import ArdroneTransport
from flightctl.messages import HOVER_COMMAND, Command, VehicleState
from sitl.server import ArdroneServer

OUTAGE_S = 0.7
STALL_S = 0.6
SIDEWAYS = Command(0, theta_in=0.0, phi_in=0.12, v_z_in=0.0)  # roll left: accelerate toward +y


def drone(seed: int) -> contextlib.AbstractContextManager[ArdroneServer]:
    return sitl_drone(impair="delay=20ms,jitter=10ms", impair_seed=seed)


def step(link: ArdroneTransport, srv: ArdroneServer, cmd: Command) -> tuple[VehicleState, tuple[float, float]] | None:
    """One turn of a 100 Hz loop: the newest state (if any) with the true x, y beside it, then the command."""
    st = link.read_state(0.01)
    truth = srv.truth().position if st is not None else None
    link.send(cmd)
    if st is None or truth is None:
        return None
    return st, (truth[0], truth[1])


def error_y(link: ArdroneTransport, srv: ArdroneServer, cmd: Command, n: int) -> float:
    """The estimate's y minus the truth's, the mean over the next ``n`` states."""
    errs: list[float] = []
    end = time.monotonic() + 10.0
    while len(errs) < n and time.monotonic() < end:
        got = step(link, srv, cmd)
        if got is not None:
            st, truth = got
            errs.append(st.position[1] - truth[1])
    assert len(errs) == n, "navdata stopped"
    return sum(errs) / n


def outage(srv: ArdroneServer) -> None:
    with srv.lock:
        srv.impairment.outages.force(srv.now_us(), OUTAGE_S)  # type: ignore[union-attr]


def stall(srv: ArdroneServer) -> None:
    def hold() -> None:
        with srv.lock:  # the SITL's loop waits for it: no navdata, no AT handled; the plant catches up after
            time.sleep(STALL_S)

    threading.Thread(target=hold, daemon=True).start()


def fly_through(seed: int, cut: Callable[[ArdroneServer], None]) -> dict[str, Any]:
    """Take off, fly sideways, ``cut`` (an outage or a stall) at 0.4 m/s, fly on, land: the estimate's y
    error before and after, the distance flown meanwhile, the link's counters and events."""
    with drone(seed) as srv:
        link = ArdroneTransport(ardrone_uri(srv),
                                vehicle={"ftrim": False})
        link.open()
        try:
            return _fly(srv, link, cut)
        finally:
            link.close()


def _fly(srv: ArdroneServer, link: ArdroneTransport, cut: Callable[[ArdroneServer], None]) -> dict[str, Any]:
    link.takeoff()
    end = time.monotonic() + 8.0
    while time.monotonic() < end and not ((got := step(link, srv, HOVER_COMMAND)) and got[0].position[2] > 0.6):
        pass
    assert time.monotonic() < end, f"no take-off: {link.drain_events()}"
    # sideways until the drone moves at 0.4 m/s or more, by the truth (not by the clock)
    end = time.monotonic() + 6.0
    while srv.truth().velocity[1] < 0.4:
        assert time.monotonic() < end, "not moving sideways"
        step(link, srv, SIDEWAYS)
    before = error_y(link, srv, SIDEWAYS, 20)
    y0 = srv.truth().position[1]
    seq0 = link.last_navdata.sequence if link.last_navdata is not None else 0
    cut(srv)
    # through it (no commands reach the drone: it flies on with the last one), until the navdata
    # sequence shows the periods of the cut went by
    end = time.monotonic() + 5.0
    while not (link.last_navdata is not None and link.last_navdata.sequence > seq0 + 100):
        assert time.monotonic() < end, "navdata did not come back"
        step(link, srv, SIDEWAYS)
    after = error_y(link, srv, SIDEWAYS, 20)
    flown = srv.truth().position[1] - y0
    for _ in range(100):
        step(link, srv, HOVER_COMMAND)
    link.land()
    outages = srv.impairment_stats()["outages"]  # type: ignore[index]
    return {"before": before, "after": after, "flown": flown, "outages": outages,
            "detail": link.health().detail, "events": link.drain_events()}


def test_an_outage_while_flying_sideways_leaves_the_dead_reckoning_on_the_truth() -> None:
    r = fly_through(3, outage)
    assert r["outages"] == 1
    assert r["flown"] > 0.4 * OUTAGE_S  # the drone moved sideways through the outage
    # the distance flown during the outage was carried across it: a centimetre or two (the lag of a
    # faster drone behind a 20 ms link), where leaving the gap out loses all of it (about 0.48 m here)
    assert abs(r["after"] - r["before"]) < 0.08, r
    d = r["detail"]
    assert d["dr_gaps_bridged"] >= 1 and d["dr_longest_gap_ms"] >= 600, d
    assert d["dr_gaps_not_bridged"] == 0 and not any("dead reckoning" in e for _, e in r["events"]), r["events"]


def test_a_stall_of_the_sitl_while_flying_sideways_leaves_the_dead_reckoning_on_the_truth() -> None:
    # the SITL's sequence counts the periods its loop missed, as a drone's does: the gap is bridged
    r = fly_through(4, stall)
    assert r["outages"] == 0 and r["flown"] > 0.4 * STALL_S
    assert abs(r["after"] - r["before"]) < 0.08, r
    assert r["detail"]["dr_gaps_bridged"] >= 1 and r["detail"]["dr_longest_gap_ms"] >= 500, r["detail"]
