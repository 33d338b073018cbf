"""Clocks for the one loop: lockstep (simulated time, never sleeps) and wall (monotonic deadlines).

Both hand out deadlines on an absolute grid ``t0 + k * period`` so that the loop never drifts.
"""

from __future__ import annotations

import threading
import time
from abc import ABC, abstractmethod


class Clock(ABC):
    def __init__(self, period: float) -> None:
        self.period = period
        self.k = 0

    @abstractmethod
    def now(self) -> float:
        """Seconds since the loop started (simulated or monotonic)."""

    @abstractmethod
    def wait_next(self) -> float:
        """Block until the next period starts; returns how late [s] it started (>= 0)."""


class LockstepClock(Clock):
    """Simulated time advanced one period per iteration; the plant advances in ``send``."""

    def now(self) -> float:
        return self.k * self.period

    def wait_next(self) -> float:
        self.k += 1
        return 0.0


class WallClock(Clock):
    """Monotonic-clock deadlines; a late iteration is reported, never caught up by bursting.

    ``idle`` is set while the loop sleeps between steps, until ``wake_at`` (monotonic [s]), and cleared
    when it wakes: the threads that work for the loop (the log writer) do their Python work then, so a
    step that lets go of the GIL (a socket call, a solve) never waits for them to hand it back.
    """

    SPIN_S = 0.001
    """The last part of each wait is spent polling the clock instead of sleeping [s]: a sleep may
    wake late by about this much, a poll does not."""

    def __init__(self, period: float) -> None:
        super().__init__(period)
        self.t0 = time.monotonic()
        self.idle = threading.Event()
        self.wake_at = 0.0

    def restart(self) -> None:
        """Start the deadline grid now (after a slow link open, say)."""
        self.t0 = time.monotonic()
        self.k = 0

    def now(self) -> float:
        return time.monotonic() - self.t0

    def wait_next(self) -> float:
        self.k += 1
        deadline = self.t0 + self.k * self.period
        now = time.monotonic()
        if now < deadline:
            remaining = deadline - now
            if remaining > 2 * self.SPIN_S:
                self.wake_at = deadline - self.SPIN_S
                self.idle.set()
                try:
                    time.sleep(remaining - self.SPIN_S)
                finally:
                    self.idle.clear()
            while time.monotonic() < deadline:
                pass
            return time.monotonic() - deadline
        late = now - deadline
        if late > self.period:  # skip missed slots instead of bursting to catch up
            self.k += int(late // self.period)
        return late
