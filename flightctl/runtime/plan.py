"""A mission from the ground station, flown by arrival: the reference the supervisor plays in MISSION.

A TOML mission (:class:`flightctl.mission.MissionReference`) is played by the clock: each waypoint is
held for its time, whatever the vehicle does. A mission uploaded over MAVLink is played the way PX4
plays one: a step is done when the vehicle has *arrived* (inside the step's acceptance radius), then
held for its hold time, and only then does the next step start. :class:`PlanReference` is that
reference; it is a ``MissionReference`` so the supervisor flies it through the same path (``at(t)``
in MISSION, ``finished_at``), and it is advanced by :meth:`PlanReference.update` once per period
with the vehicle's position.

The steps (:class:`PlanStep`, paper frame: x fwd, y left, z up, metres, yaw in rad) are what the
MAVLink mission items become once checked and converted (``flightctl.gcs.mission_protocol``):

=========  ================================================================================
WAYPOINT   fly to (x, y, z); arrived inside ``radius``; hold ``hold_s``; yaw if given
LOITER     the same (NAV_LOITER_TIME: hold ``hold_s`` there)
TAKEOFF    climb to z above where the vehicle is (x, y: here)
LAND       fly to (x, y) (None: here) at the current height, then land: the mission ends
RTL        fly to home (0, 0) at the current height, then land: the mission ends
SPEED      from here on the setpoint moves toward each target at most ``speed`` m/s (None: no cap, the
           default; ``keep``: no change, DO_CHANGE_SPEED's -1)
YAW        from here on the yaw setpoint is ``yaw`` (``relative``: added to the current yaw)
=========  ================================================================================

SPEED and YAW steps are done at once. A mission whose last step is not LAND or RTL ends holding
at its last point (PX4 holds there too; :attr:`PlanReference.lands_at_end` is False).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

from flightctl.messages import Setpoint
from flightctl.mission import MissionReference
from protocols.units import wrap_pi

DEFAULT_RADIUS = 0.1  # [m] acceptance radius when an item gives none
LAND_RADIUS = 0.08  # [m] a landing starts only this close above its point
ARRIVE_SPEED = 0.25  # [m/s] and no faster than this (so the touch-down is where the point is)


class StepKind(StrEnum):
    WAYPOINT = "waypoint"
    LOITER = "loiter"
    TAKEOFF = "takeoff"
    LAND = "land"
    RTL = "rtl"
    SPEED = "speed"
    YAW = "yaw"


NAV_KINDS = frozenset((StepKind.WAYPOINT, StepKind.LOITER, StepKind.TAKEOFF, StepKind.LAND, StepKind.RTL))


@dataclass(frozen=True)
class PlanStep:
    """One mission step (see the module docstring); ``seq`` is the MAVLink item it came from."""

    seq: int
    kind: StepKind
    x: float | None = None
    y: float | None = None
    z: float | None = None
    yaw: float | None = None  # [rad] paper frame; None: keep
    hold_s: float = 0.0
    radius: float = DEFAULT_RADIUS
    speed: float | None = None  # SPEED: the cap [m/s]; None: no cap (the default)
    keep: bool = False  # SPEED: change nothing (DO_CHANGE_SPEED -1)
    relative: bool = False  # YAW: relative to the current yaw


class PlanReference(MissionReference):
    """Steps flown by arrival (see the module docstring). Times are the loop's seconds."""

    def __init__(self, name: str, steps: list[PlanStep] | tuple[PlanStep, ...]) -> None:
        super().__init__(name, [])
        if not steps:
            raise ValueError("a mission needs at least one step")
        self.steps = tuple(steps)
        self.index = 0  # the current step
        self.active = False
        self.started = False  # flown at least once (a pause leaves it started, not active)
        self.done = False
        self.done_at = math.inf
        self.reached: list[int] = []  # seqs reached since the last take_reached()
        self._speed: float | None = None
        self._yaw = 0.0
        self._target = (0.0, 0.0, 1.0)
        self._from = (0.0, 0.0, 1.0)
        self._t_enter = 0.0
        self._arrived_t: float | None = None
        self._entered = False

    # ---- what the supervisor and the face read
    @property
    def current_seq(self) -> int:
        """The MAVLink seq of the current step (the last one once done)."""
        return self.steps[min(self.index, len(self.steps) - 1)].seq

    @property
    def paused(self) -> bool:
        """Started, left before its end (hold, offboard, GCS loss), not flying now."""
        return self.started and not self.active and not self.done

    @property
    def finished_at(self) -> float:
        return self.done_at

    @property
    def lands_at_end(self) -> bool:
        """True when the mission ended by a LAND or RTL step (else it holds at its last point)."""
        return self.done and self.steps[min(self.index, len(self.steps) - 1)].kind in (StepKind.LAND, StepKind.RTL)

    @property
    def takes_off_to(self) -> float | None:
        """The altitude of a first TAKEOFF step, else None."""
        first = self.steps[0]
        return first.z if first.kind is StepKind.TAKEOFF else None

    def take_reached(self) -> list[int]:
        out, self.reached = self.reached, []
        return out

    # ---- driving it
    def start(self, t: float, position: tuple[float, float, float], yaw: float) -> None:
        """Fly from the current step (the first one after the end: a finished mission starts over)."""
        if self.done or self.index >= len(self.steps):
            self.index = 0
        self.done = False
        self.done_at = math.inf
        self.active = True
        self.started = True
        self.t0 = t
        self._yaw = yaw
        self._enter(t, position)

    def set_current(self, index: int, t: float, position: tuple[float, float, float]) -> None:
        """Make step ``index`` the current one (at once when active)."""
        self.index = max(0, min(index, len(self.steps) - 1))
        self.done = False
        self.done_at = math.inf
        if self.active:
            self._enter(t, position)

    def pause(self) -> None:
        self.active = False

    def index_of(self, seq: int) -> int | None:
        for i, s in enumerate(self.steps):
            if s.seq == seq:
                return i
        return None

    def update(self, t: float, position: tuple[float, float, float], velocity: tuple[float, float, float]) -> None:
        """Advance on arrival (once per period, with the vehicle's state)."""
        if not self.active or self.done:
            return
        step = self.steps[self.index]
        if self._arrived_t is None:
            radius = step.radius
            fast = False
            if step.kind in (StepKind.LAND, StepKind.RTL):
                radius = min(radius, LAND_RADIUS)
                fast = math.hypot(velocity[0], velocity[1]) > ARRIVE_SPEED
            carrot = self._carrot(t)
            if carrot != self._target or _dist(position, self._target) > radius or fast:
                return
            self._arrived_t = t
            self.reached.append(step.seq)
        if t - self._arrived_t < step.hold_s:
            return
        if step.kind in (StepKind.LAND, StepKind.RTL):
            self._finish(t)
            return
        self.index += 1
        self._enter(t, position)

    def at(self, t: float) -> Setpoint:
        x, y, z = self._carrot(t)
        return Setpoint(round(t * 1e6), x, y, z, self._yaw)

    # ---- internals
    def _finish(self, t: float) -> None:
        self.done = True
        self.done_at = t
        self.index = min(self.index, len(self.steps) - 1)

    def _enter(self, t: float, position: tuple[float, float, float]) -> None:
        """Start step ``index``: instant steps are done at once; a nav step sets the target."""
        here = position
        while self.index < len(self.steps):
            step = self.steps[self.index]
            if step.kind is StepKind.SPEED:
                if not step.keep:
                    self._speed = step.speed
            elif step.kind is StepKind.YAW:
                assert step.yaw is not None
                self._yaw = wrap_pi(self._yaw + step.yaw if step.relative else step.yaw)
            else:
                break
            self.reached.append(step.seq)
            self.index += 1
        if self.index >= len(self.steps):
            self.index = len(self.steps) - 1
            self._from = self._target = self._carrot(t) if self._entered else position
            self._finish(t)
            return
        step = self.steps[self.index]
        px, py, pz = here
        if step.kind is StepKind.TAKEOFF:
            target = (px, py, step.z if step.z is not None else pz)
        elif step.kind is StepKind.RTL:
            target = (0.0, 0.0, pz)
        else:
            target = (step.x if step.x is not None else px, step.y if step.y is not None else py,
                      step.z if step.z is not None else pz)
        if step.yaw is not None:
            self._yaw = step.yaw
        self._from = here
        self._target = target
        self._t_enter = t
        self._entered = True
        self._arrived_t = None

    def _carrot(self, t: float) -> tuple[float, float, float]:
        """The setpoint: the target, or (with a speed cap) a point moving toward it at that speed."""
        if self._speed is None or self._speed <= 0:
            return self._target
        d = _dist(self._from, self._target)
        if d <= 1e-9:
            return self._target
        s = self._speed * max(0.0, t - self._t_enter)
        if s >= d:
            return self._target
        f = s / d
        a, b = self._from, self._target
        return (a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]), a[2] + f * (b[2] - a[2]))


def _dist(a: tuple[float, float, float], b: tuple[float, float, float]) -> float:
    return math.sqrt((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2 + (a[2] - b[2]) ** 2)


__all__ = ["DEFAULT_RADIUS", "NAV_KINDS", "PlanReference", "PlanStep", "StepKind"]
