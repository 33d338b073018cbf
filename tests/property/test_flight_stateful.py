"""A ground-station flight as a hypothesis state machine: the supervisor (flightctl.runtime.flight), a
real :class:`Loop` and autopilot over the in-process link, in lockstep, driven like ``run_fly --gcs``.

Each period is what ``run_fly`` does: ``loop.step()``, then what ``GcsBridge.step`` sets (the offboard
stream's and the heartbeat's loss flags, NAV_DLL_ACT). The ground station's requests go to the
supervisor methods ``GcsBridge.decide`` calls, between two periods. Every rule then runs a bounded
number of periods (0 for a request that comes in the same gap as the next one).

Rules: tick; arm; disarm; kill (force-disarm, flight termination); take-off (an altitude, or
AUTO.TAKEOFF's default); land; hold (AUTO.LOITER, POSCTL); upload a mission of one or two
waypoints inside the fence (perhaps ending in a landing); start it; an offboard setpoint (inside or
outside the geofence); the offboard stream stale/fresh; the GCS heartbeat lost/back; NAV_DLL_ACT;
the vehicle silent (link loss) and heard again; the battery dropping; a stop request (a signal);
a fence upload (an inclusion circle around home) or its clearing.

Invariants:

* every refusal has a reason: a gcs_* request refused (non-empty return) told the pilot (a notice
  with a text; an offboard setpoint's refusal is told by the bridge, as GcsBridge.decide does);
* every accept is what happens: an arm leaves the supervisor armed, a take-off from the ground
  TAKING_OFF, a kill EMERGENCY with the motors cut, a land in the air LANDING, ...;
* the motors are stopped (``link.emergency()``) only by a kill; the supervisor is armed in the air;
* after a stop request no take-off is commanded (FAILSAFES' stop: "before take-off: stay on the ground");
* no event kind other than "state" appears more than twice in any 1 s of simulated time in which
  only ticks ran (nothing is logged every period in a steady state);
* in the air, the vehicle's true position stays inside the geofence in force (0.5 m tolerance),
  once it has been inside it (a fence uploaded around a vehicle outside it is entered first);
* the end (a stop, then periods until the supervisor is done, at most land_wait + land_timeout +
  5 s): landed (LANDED, the vehicle on the ground) or killed (EMERGENCY, motors cut), or, with the
  vehicle silent to the end, given up while landing with the vehicle on the ground; then the link
  is closed, and nothing was ever sent or commanded on a link that was not open.
"""

from __future__ import annotations

import math
import sys
from dataclasses import replace
from typing import Any

from hypothesis import settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, precondition, rule

from flightctl.config import paper_config
from flightctl.control.hybrid import Autopilot, read_autopilot_config
from flightctl.fly import _inproc_options
from flightctl.geofence import CircleZone
from flightctl.links.base import FlightAction
from flightctl.links.inproc import InprocTransport
from flightctl.messages import Command, FlightState, Setpoint, Severity, VehicleState
from flightctl.runtime.clock import LockstepClock
from flightctl.runtime.flight import (
    FENCE_MARGIN,
    FLYING,
    IN_AIR,
    FlightSupervisor,
    read_flight_config,
)
from flightctl.runtime.loop import Budgets, Loop
from flightctl.runtime.plan import PlanReference, PlanStep, StepKind

T = 0.01
FENCE_TOLERANCE = 0.5  # [m] how far past the geofence the vehicle's true position may be
QUIET_WINDOW = 1.0  # [s] in a steady state (ticks only) an event kind appears at most twice in this long
MAX_PER_WINDOW = 2
KILL_AFTER = 12  # a kill (a stop disarmed on the ground) ends the run: only after this many requests (room to fly)
END_SLACK = 5.0  # [s] the end may take land_wait + land_timeout + this long

S = FlightState
PAPER = paper_config()


class Vehicle(InprocTransport):
    """The in-process vehicle: records every flight action and send with whether the link was open;
    the machine sets what it reports (``battery``) and whether it is heard (``silent``)."""

    def __init__(self) -> None:
        super().__init__("inproc://", **_inproc_options(T))
        self.battery = 90.0
        self.silent = False
        self.in_kill = False  # set by the machine around a ground-station kill
        self.actions: list[tuple[float, FlightAction, bool, bool]] = []  # (t, name, open, in a kill)
        self.sends: list[tuple[float, bool]] = []  # (t, open)

    def _read_state(self, timeout: float) -> VehicleState | None:
        if self.silent:
            return None
        state = super()._read_state(timeout)
        return None if state is None else replace(state, battery_pct=self.battery)

    def _do_action(self, name: FlightAction) -> None:
        self.actions.append((self.plant.t, name, self.is_open, self.in_kill))
        super()._do_action(name)

    def send(self, cmd: Command) -> None:
        self.sends.append((self.plant.t, self.is_open))
        super().send(cmd)


periods = st.integers(min_value=1, max_value=300)
gap = st.just(0) | st.integers(min_value=0, max_value=100)  # 0: the next request comes in the same gap
coord = st.floats(min_value=-5.0, max_value=5.0, allow_nan=False)
waypoint = st.tuples(st.floats(-2.0, 2.0), st.floats(-2.0, 2.0), st.floats(0.5, 2.0))
circle = st.builds(lambda x, y, r: CircleZone(x, y, r, inclusion=True),
                   st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(0.8, 4.0))


class GroundStationFlight(RuleBasedStateMachine):
    # ---- set-up and the periods --------------------------------------------------------------------
    @initialize(action=st.sampled_from(("hold", "land")))
    def start(self, action: str) -> None:
        fc = read_flight_config()
        self.fc = replace(fc, geofence=replace(fc.geofence, action=action))
        autopilot = Autopilot(read_autopilot_config(PAPER, "hybrid", T=T))
        autopilot.fis.precompute()
        self.link = Vehicle()
        self.sup = FlightSupervisor(self.fc, None, autonomous_takeoff=self.link.autonomous_takeoff,
                                    gcs_mode=True)
        self.clock = LockstepClock(T)
        self.budgets = Budgets(self.fc.budget_read_us, self.fc.budget_estimate_us, self.fc.budget_control_us,
                               self.fc.budget_send_us)
        self.notices: list[tuple[float, Severity, str]] = []
        self.sup.listeners.append(lambda sev, text: self.notices.append((self.clock.now(), sev, text)))
        self.link.open()
        self.loop = Loop(self.link, autopilot, self.clock, self.sup, self.budgets, supervisor=self.sup,
                         read_timeout=0.0)
        self.acted: list[float] = []  # when a rule other than tick acted
        self.kills_accepted = 0
        self.actions_at_stop: int | None = None  # how many flight actions the link had at the first stop
        self.stream_stale = False  # the ground station stopped streaming setpoints
        self.gcs_lost = False
        self.dll_action = self.sup.dll_action
        self._fence = self.sup.geofence
        self._fence_pending = False  # the fence in force has not had the vehicle inside yet
        self.sup.start(self.clock.now())

    def _periods(self, n: int) -> None:
        """``n`` periods of run_fly's loop (the loop's step, then the bridge's flags), fewer once done."""
        sup = self.sup
        for _ in range(n):
            if sup.done:
                return
            self.loop.step()
            # GcsBridge.step: a stale stream the runtime no longer follows is forgotten
            stale = self.stream_stale
            if stale and not sup.offboard:
                self.stream_stale = stale = False
            sup.offboard_stale = stale
            sup.gcs_lost = self.gcs_lost
            sup.dll_action = self.dll_action
            self._watch_fence()

    def _watch_fence(self) -> None:
        sup, link = self.sup, self.link
        fence = sup.geofence
        if fence is not self._fence:
            self._fence, self._fence_pending = fence, True
        p = link.truth().position
        if self._fence_pending and fence.breach(p) is None:
            self._fence_pending = False
        if link.flying and sup.state in IN_AIR and not self._fence_pending:
            where = fence.breach(p, -FENCE_TOLERANCE)
            assert where is None, (f"t={self.clock.now():.2f} s {sup.state.value}: true position "
                                   f"({p[0]:+.2f}, {p[1]:+.2f}, {p[2]:+.2f}) m breaks {where} by more than "
                                   f"{FENCE_TOLERANCE} m ({fence.describe()})")

    def _act(self) -> float:
        t = self.clock.now()
        self.acted.append(t)
        return t

    def _request(self, what: str, fn: Any) -> str:
        """A ground-station request through the supervisor: a refusal must have told the pilot why."""
        before = len(self.notices)
        why = fn()
        if why:
            told = self.notices[before:]
            assert told, f"{what} refused ({why!r}) and nothing was told"
            assert all(text.strip() for _t, _sev, text in told), f"{what} refused with an empty notice: {told}"
        return why

    # ---- rules -------------------------------------------------------------------------------------
    @rule(n=periods)
    def tick(self, n: int) -> None:
        self._periods(n)

    @precondition(lambda self: not self.sup.done)
    @rule(n=gap)
    def arm(self, n: int) -> None:
        t = self._act()
        why = self._request("Arm", lambda: self.sup.gcs_arm(t, True))
        if not why:
            assert self.sup.armed
        self._periods(n)

    @precondition(lambda self: not self.sup.done)
    @rule(n=gap)
    def disarm(self, n: int) -> None:
        t = self._act()
        why = self._request("Disarm", lambda: self.sup.gcs_arm(t, False))
        if not why:
            assert not self.sup.armed and self.sup.state == S.LANDED
        self._periods(n)

    @precondition(lambda self: not self.sup.done and len(self.acted) >= KILL_AFTER
                  and (self.sup.armed or self.sup.state != S.LANDED))
    @rule(who=st.sampled_from(("ARM_DISARM 21196", "DO_FLIGHTTERMINATION")), n=gap)
    def kill(self, who: str, n: int) -> None:
        t = self._act()
        self.link.in_kill = True
        try:
            why = self._request("Kill", lambda: self.sup.kill(t, who))
        finally:
            self.link.in_kill = False
        if not why:
            self.kills_accepted += 1
            assert self.sup.state == S.EMERGENCY and self.link.emergency_cut and not self.sup.armed
        self._periods(n)

    @precondition(lambda self: not self.sup.done)
    @rule(alt=st.none() | st.floats(0.3, 2.0), n=periods)
    def arm_and_takeoff(self, alt: float | None, n: int) -> None:
        """What a ground station's take-off button sends: ARM, then NAV_TAKEOFF."""
        self.arm(0)
        self.takeoff(alt, n)

    @precondition(lambda self: not self.sup.done)
    @rule(alt=st.none() | st.floats(0.3, 2.0), n=gap)
    def takeoff(self, alt: float | None, n: int) -> None:
        t = self._act()
        was = self.sup.state
        takeoffs = self._actions("takeoff")
        why = self._request("Takeoff", lambda: self.sup.gcs_takeoff(t, alt))
        if not why:
            if was == S.LANDED:
                assert self.sup.state == S.TAKING_OFF, self.sup.state
                assert self._actions("takeoff") == takeoffs + 1
                assert self.sup.takeoff_alt == (self.fc.takeoff_altitude if alt is None else alt)
            else:
                assert was in (S.TAKING_OFF, S.HOVERING) and self.sup.state == was
        self._periods(n)

    @precondition(lambda self: not self.sup.done)
    @rule(n=gap)
    def land(self, n: int) -> None:
        t = self._act()
        was = self.sup.state
        self.sup.gcs_land(t)
        if was in FLYING or was == S.LANDING:
            assert self.sup.state == S.LANDING, self.sup.state
            assert not self.sup.offboard
        self._periods(n)

    @precondition(lambda self: not self.sup.done)
    @rule(mode=st.sampled_from(("AUTO.LOITER", "POSCTL")), n=gap)
    def hold(self, mode: str, n: int) -> None:
        t = self._act()
        was = self.sup.state
        self.sup.gcs_hold(t, f"mode {mode}")
        if was == S.MISSION:
            assert self.sup.state == S.HOVERING
        else:
            assert self.sup.state == was
        assert not self.sup.offboard
        self._periods(n)

    @precondition(lambda self: not self.sup.done)
    @rule(points=st.lists(waypoint, min_size=1, max_size=2), lands=st.booleans(),
          hold_s=st.sampled_from((0.0, 0.5)), n=gap)
    def upload_mission(self, points: list[tuple[float, float, float]], lands: bool, hold_s: float, n: int) -> None:
        t = self._act()
        fence = self.sup.geofence
        steps = []
        for i, p in enumerate(points):
            (x, y, z), _ = fence.limit(p, FENCE_MARGIN)  # the items are inside the fence in force
            steps.append(PlanStep(i + 1, StepKind.WAYPOINT, x, y, z, hold_s=hold_s))
        if lands:
            steps.append(PlanStep(len(steps) + 1, StepKind.LAND, steps[-1].x, steps[-1].y))
        plan = PlanReference("uploaded", steps)
        was = self.sup.state
        why = self._request("Mission upload", lambda: self.sup.gcs_set_mission(t, plan))
        if not why:
            assert self.sup.mission is plan
        else:
            assert was == S.MISSION
        self._periods(n)

    @precondition(lambda self: not self.sup.done)
    @rule(n=gap)
    def start_mission(self, n: int) -> None:
        t = self._act()
        was = self.sup.state
        why = self._request("Mission start", lambda: self.sup.gcs_start_mission(t))
        if not why:
            expected = {S.HOVERING: S.MISSION, S.MISSION: S.MISSION, S.LANDED: S.TAKING_OFF,
                        S.TAKING_OFF: S.TAKING_OFF}
            assert self.sup.state == expected[was], (was, self.sup.state)
        self._periods(n)

    @precondition(lambda self: not self.sup.done)
    @rule(x=coord, y=coord, z=st.floats(0.2, 3.5), yaw=st.none() | st.floats(-math.pi, math.pi), n=gap)
    def setpoint(self, x: float, y: float, z: float, yaw: float | None, n: int) -> None:
        t = self._act()
        sup = self.sup
        # GcsBridge.decide(SetPosition): the yaw kept when none is given; a refusal told by the bridge
        keep = yaw if yaw is not None else (sup.hold.yaw if sup.hold is not None else 0.0)
        sp = Setpoint(round(t * 1e6), x, y, z, keep)

        def request() -> str:
            why = sup.gcs_setpoint(t, sp)
            if why:
                self.notices.append((t, Severity.INFO, why))  # the bridge's face.statustext(INFO, why)
            return why

        was = sup.state
        why = self._request("Setpoint", request)
        if not why:
            assert was in (S.HOVERING, S.MISSION) and sup.state == S.HOVERING and sup.offboard
            assert sup.hold is not None
            held = (sup.hold.x, sup.hold.y, sup.hold.z)
            assert sup.geofence.breach(held) is None, f"setpoint held at {held}, outside the geofence"
        self.stream_stale = False  # a setpoint is the stream
        self._periods(n)

    @precondition(lambda self: not self.sup.done)
    @rule(stale=st.booleans(), n=gap)
    def offboard_stream(self, stale: bool, n: int) -> None:
        self._act()
        self.stream_stale = stale
        self._periods(n)

    @precondition(lambda self: not self.sup.done)
    @rule(lost=st.booleans(), n=gap)
    def gcs_heartbeat(self, lost: bool, n: int) -> None:
        self._act()
        self.gcs_lost = lost
        self._periods(n)

    @precondition(lambda self: not self.sup.done)
    @rule(value=st.sampled_from((0, 1, 2)), n=gap)
    def nav_dll_act(self, value: int, n: int) -> None:
        self._act()
        self.dll_action = value
        self._periods(n)

    @precondition(lambda self: not self.sup.done)
    @rule(silent=st.booleans(), n=gap)
    def link_silence(self, silent: bool, n: int) -> None:
        self._act()
        self.link.silent = silent
        self._periods(n)

    @precondition(lambda self: not self.sup.done and self.sup.state in IN_AIR)
    @rule(pct=st.floats(0.0, 29.0), n=gap)
    def battery_drop(self, pct: float, n: int) -> None:
        self._act()
        self.link.battery = min(self.link.battery, pct)
        self._periods(n)

    @precondition(lambda self: not self.sup.done and (self.sup.state != S.LANDED or self.sup.armed
                                                       or len(self.acted) >= KILL_AFTER))
    @rule(sig=st.sampled_from(("SIGINT", "SIGTERM", "SIGHUP")), n=gap)
    def signal_stop(self, sig: str, n: int) -> None:
        self._act()
        self._stop(f"signal {sig}")
        self._periods(n)

    @precondition(lambda self: not self.sup.done)
    @rule(zone=st.none() | circle, n=gap)
    def upload_fence(self, zone: CircleZone | None, n: int) -> None:
        t = self._act()
        zones = () if zone is None else (zone,)
        why = self._request("Fence upload", lambda: self.sup.gcs_set_fence(t, zones))
        if not why:
            assert self.sup.geofence.zones == zones
        self._periods(n)

    def _stop(self, why: str) -> None:
        if self.actions_at_stop is None:
            self.actions_at_stop = len(self.link.actions)
        self.sup.request_stop(why)

    # ---- invariants --------------------------------------------------------------------------------
    def _actions(self, name: str) -> int:
        return sum(1 for a in self.link.actions if a[1] == name)

    @invariant()
    def motors_stop_only_by_a_kill(self) -> None:
        cuts = [a for a in self.link.actions if a[1] == "emergency"]
        assert all(in_kill for _t, _n, _o, in_kill in cuts), f"link.emergency() outside a kill: {cuts}"
        assert not self.link.emergency_cut or self.kills_accepted, "the motors were cut without a kill"

    @invariant()
    def no_take_off_after_a_stop(self) -> None:
        """A stop lands the flight and exits, "before take-off: stay on the ground" (FAILSAFES)."""
        if self.actions_at_stop is not None:
            late = [a for a in self.link.actions[self.actions_at_stop:] if a[1] in ("arm", "takeoff")]
            assert not late, f"motors started after the stop request: {late}"

    @invariant()
    def armed_in_the_air(self) -> None:
        if self.sup.state in IN_AIR:
            assert self.sup.armed, f"{self.sup.state.value} and disarmed"

    @invariant()
    def no_event_every_period(self) -> None:
        by_kind: dict[str, list[float]] = {}
        for e in self.loop.stats.events:
            if e.kind != "state":
                by_kind.setdefault(e.kind, []).append(e.t)
        acted = self.acted
        for kind, times in by_kind.items():
            for j in range(len(times) - MAX_PER_WINDOW):
                a, b = times[j], times[j + MAX_PER_WINDOW]
                if b - a > QUIET_WINDOW + 1e-9:
                    continue
                if any(a - 1e-9 <= u <= b + 1e-9 for u in acted):
                    continue  # a rule other than tick acted in this window
                same = [(e.t, e.detail) for e in self.loop.stats.events if e.kind == kind and a <= e.t <= b]
                raise AssertionError(f"{len(same)} {kind!r} events in {b - a:.2f} s of ticks only: {same}")

    def teardown(self) -> None:
        if not hasattr(self, "link"):
            return
        if sys.exc_info()[1] is not None:  # a rule or an invariant failed (that is the report): only close
            self.link.close()
            return
        sup, link, fc = self.sup, self.link, self.fc
        try:
            self._act()
            self._stop("end of the test")
            t_end = self.clock.now() + fc.land_wait + fc.land_timeout + END_SLACK
            while not sup.done and self.clock.now() < t_end:
                self._periods(1)
            assert sup.done, f"not done {fc.land_wait + fc.land_timeout + END_SLACK:g} s after the stop " \
                             f"({sup.state.value})"
            landed = sup.state == S.LANDED and not link.flying
            killed = sup.state == S.EMERGENCY and link.emergency_cut
            # silent to the end: the land command stands and the supervisor stops waiting for it
            given_up = (sup.state == S.LANDING and link.silent and "link_lost_landing" in sup.failsafes
                        and not link.flying)
            assert landed or killed or given_up, (f"ended {sup.state.value}, vehicle flying={link.flying}, "
                                                  f"emergency_cut={link.emergency_cut}, silent={link.silent}")
        finally:
            link.close()
        assert all(open_ for _t, open_ in link.sends), "a command was sent on a closed link"
        closed = [a for a in link.actions if not a[2]]
        assert not closed, f"flight actions on a closed link: {closed}"


GroundStationFlight.TestCase.settings = settings(max_examples=60, stateful_step_count=40, deadline=None)
test_ground_station_flight = GroundStationFlight.TestCase


# ---- the shortest failing examples the machine found, replayed as they were printed -----------------
def _replay(*steps: tuple[str, dict[str, Any]]) -> None:
    state = GroundStationFlight()
    state.start(action="hold")
    try:
        for name, kwargs in steps:
            getattr(state, name)(**kwargs)
            state.motors_stop_only_by_a_kill()
            state.no_take_off_after_a_stop()
            state.armed_in_the_air()
            state.no_event_every_period()
    finally:
        state.teardown()


def test_found_no_take_off_after_a_stop() -> None:
    """A stop (a signal during the period) then ARM + NAV_TAKEOFF in the same gap: gcs_takeoff does not
    look at stop_requested, the motors start (arm, takeoff), and the next period lands again."""
    _replay(("arm", {"n": 1}), ("arm", {"n": 0}), ("signal_stop", {"n": 0, "sig": "SIGINT"}),
            ("arm_and_takeoff", {"alt": None, "n": 1}))


def test_found_touch_down_from_a_state_before_the_take_off() -> None:
    """The vehicle goes silent as it takes off; the stop lands it and the touch-down row takes the last
    state, from before the take-off (landed), for a touch-down: LANDED, done, the vehicle flying."""
    _replay(("arm", {"n": 1}), ("link_silence", {"n": 0, "silent": True}),
            ("arm_and_takeoff", {"alt": None, "n": 1}))
