"""Clocks for the one loop: lockstep (simulated time, never sleeps) and wall (monotonic deadlines).

Both hand out deadlines on an absolute grid ``t0 + k * period`` so that the loop never drifts.

Every clock carries the loop's :class:`LoopSleep` (``clock.asleep``): "the loop is asleep until T",
the one signal the threads that work for the loop (the log writer, the live view, the ground-station
bridge's worker) follow to do their Python work while the loop sleeps between two steps.
"""

from __future__ import annotations

import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable

__all__ = ["Clock", "LockstepClock", "LoopSleep", "WallClock"]


class LoopSleep:
    """"The loop is asleep until ``until``": announced by whatever puts the loop thread to sleep between
    two steps, read by the threads that work for the loop.

    The one that sleeps (the wall clock's wait for the next period, a real-time pacer) calls
    :meth:`begin` with the monotonic time [s] it will wake at, and :meth:`end` when it wakes. A helper
    asks :meth:`room` (is the loop asleep, with at least that much of its sleep left?) before a piece
    of work, or waits for such a sleep with :meth:`wait_room`: Python code in a second thread holds
    the GIL for up to a switch interval each time the loop lets go of it (every socket call, every
    solver call), so work done while the loop runs stretches its step; work done while it sleeps
    costs it nothing.

    ``paced``: whether anything announces sleeps at all. Behind a loop that is not paced (lockstep,
    where the loop never sleeps and its timing is not the wall clock's) there is nothing to wait for:
    :meth:`room` is always true and :meth:`wait_room` returns at once.

    ``begin`` and ``end`` are the loop's side (two attribute writes and a :class:`threading.Event`
    set or cleared: only that event's own lock, which no helper holds for longer than a wake-up);
    ``sleeps`` counts the sleeps announced, ``waiting`` the helper threads waiting for one now.
    """

    def __init__(self, paced: bool = False) -> None:
        self.paced = paced
        self.until = 0.0
        self.sleeps = 0
        self.waiting = 0
        self._waiting_lock = threading.Lock()
        self._asleep = threading.Event()

    # -- the loop's side -------------------------------------------------------------------------
    def begin(self, until: float) -> None:
        """The loop goes to sleep now, until the monotonic time ``until`` [s]."""
        self.until = until
        self.sleeps += 1
        self._asleep.set()

    def end(self) -> None:
        """The loop is awake again."""
        self._asleep.clear()

    # -- the helpers' side -----------------------------------------------------------------------
    @property
    def asleep(self) -> bool:
        """The loop sleeps now (a sleep was announced and has not ended)."""
        return self._asleep.is_set()

    def left(self) -> float:
        """Seconds of the loop's current sleep still ahead (0 while it is awake)."""
        if not self._asleep.is_set():
            return 0.0
        return max(0.0, self.until - time.monotonic())

    def room(self, need_s: float) -> bool:
        """The loop sleeps for at least ``need_s`` more seconds (always true when not ``paced``)."""
        if not self.paced:
            return True
        return self._asleep.is_set() and self.until - time.monotonic() >= need_s

    def wait_room(self, need_s: float, timeout_s: float) -> bool:
        """Wait until the loop sleeps with ``need_s`` of its sleep left; False after ``timeout_s``
        without such a sleep (a loop that does not sleep is late every step, or not stepping)."""
        if self.room(need_s):
            return True
        return self._wait(lambda: self.room(need_s), timeout_s)  # a sleep too short or ending: the next

    def wait_next(self, timeout_s: float) -> bool:
        """Wait for the loop's next sleep to begin (not the one under way); False after ``timeout_s``.
        Returns at once when not ``paced``."""
        if not self.paced:
            return True
        n = self.sleeps
        return self._wait(lambda: self.sleeps != n, timeout_s)

    def _wait(self, done: Callable[[], bool], timeout_s: float) -> bool:
        """Until ``done()``: through a sleep under way to its end (``until``), or for the next one to begin;
        False after ``timeout_s``."""
        end = time.monotonic() + timeout_s
        self._count_waiting(+1)
        try:
            while not done():
                left = end - time.monotonic()
                if left <= 0.0:
                    return False
                if self._asleep.is_set():
                    time.sleep(min(left, max(self.until - time.monotonic(), 0.0) + 1e-4))
                else:
                    self._asleep.wait(left)
            return True
        finally:
            self._count_waiting(-1)

    def _count_waiting(self, d: int) -> None:
        with self._waiting_lock:  # helpers only: the loop's side takes no lock
            self.waiting += d


class Clock(ABC):
    def __init__(self, period: float) -> None:
        self.period = period
        self.k = 0
        self.asleep = LoopSleep(paced=False)
        """When the loop sleeps between its steps (see :class:`LoopSleep`)."""

    @property
    def monotonic_origin(self) -> float | None:
        """The loop's t = 0 on the machine's monotonic clock [s] (a wall clock's), None in simulated time."""
        return None

    @abstractmethod
    def now(self) -> float:
        """Seconds since the loop started (simulated or monotonic)."""

    @abstractmethod
    def wait_next(self) -> float:
        """Block until the next period starts; returns how late [s] it started (>= 0)."""


class LockstepClock(Clock):
    """Simulated time advanced one period per iteration; the plant advances in ``send``. It never
    sleeps: its :class:`LoopSleep` is not paced (unless a real-time pacer announces its sleeps there)."""

    def now(self) -> float:
        return self.k * self.period

    def wait_next(self) -> float:
        self.k += 1
        return 0.0


class WallClock(Clock):
    """Monotonic-clock deadlines; a late iteration is reported, never caught up by bursting.

    Each wait for the next period is announced on :attr:`asleep` (until the deadline less the spin
    that ends it), so the threads that work for the loop do their Python work then.
    """

    SPIN_S = 0.001
    """The last part of each wait is spent polling the clock instead of sleeping [s]: a sleep may
    wake late by about this much, a poll does not."""

    def __init__(self, period: float) -> None:
        super().__init__(period)
        self.t0 = time.monotonic()
        self.asleep = LoopSleep(paced=True)

    @property
    def monotonic_origin(self) -> float:
        return self.t0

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
                asleep = self.asleep
                asleep.begin(deadline - self.SPIN_S)
                try:
                    time.sleep(remaining - self.SPIN_S)
                finally:
                    asleep.end()
            while time.monotonic() < deadline:
                pass
            return time.monotonic() - deadline
        late = now - deadline
        if late > self.period:  # skip missed slots instead of bursting to catch up
            self.k += int(late // self.period)
        return late
