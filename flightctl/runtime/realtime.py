"""Real-time scheduling of the loop thread: SCHED_FIFO and a CPU of its own, restored afterwards.

On a shared machine the kernel's fair scheduler lets any other runnable task (a ground station, a
browser, the SITL drone on the same cores) take the CPU from the loop in the middle of a step: the
step then overruns its budget by whatever that task's time slice was. A thread under ``SCHED_FIFO``
is never preempted by normal tasks; it runs as soon as it wakes, until it sleeps again. The loop
sleeps most of each period, so it takes little from the others (and Linux keeps 5 % of every second
for normal tasks whatever real-time threads do: ``/proc/sys/kernel/sched_rt_runtime_us``).

``SCHED_FIFO`` needs ``CAP_SYS_NICE`` (root) or an ``rtprio`` limit (``ulimit -r``,
``/etc/security/limits.conf``). Without it the loop runs at normal priority and :class:`Scheduling`
says why: a flight never fails for want of a priority.

Both calls act on the calling thread only (Linux applies the policy and the affinity per thread, and
``pid 0`` is the caller), and threads it starts afterwards inherit them: enter the context after the
log writer and the links have started their threads.

The threads that work for the loop in the same interpreter (the log writer, the live view) get
``SCHED_FIFO`` one step below the loop (``helpers``). They hold the GIL while they build a message;
a normal-priority thread preempted by another process at that moment would keep the loop waiting
for the GIL until the kernel gives it the CPU back (a priority inversion the GIL cannot see). Below
the loop they never delay it by the scheduler, and above every normal task they never hold the GIL
for longer than their own work.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

__all__ = ["Scheduling", "realtime_thread"]


@dataclass(frozen=True)
class Scheduling:
    """How the loop thread was scheduled: ``policy`` "fifo" or "normal", the FIFO ``priority`` (0 when
    normal), the ``cpus`` it may run on, and ``reason`` when a wanted setting could not be had."""

    policy: str
    priority: int
    cpus: tuple[int, ...]
    reason: str = ""
    helpers: int = 0  # helper threads raised to priority - 1

    def as_dict(self) -> dict[str, object]:
        d: dict[str, object] = {"policy": self.policy, "priority": self.priority, "cpus": list(self.cpus),
                                "helper_threads": self.helpers}
        if self.reason:
            d["reason"] = self.reason
        return d


def _cpus() -> tuple[int, ...]:
    if hasattr(os, "sched_getaffinity"):
        return tuple(sorted(os.sched_getaffinity(0)))
    return ()


@contextlib.contextmanager
def realtime_thread(priority: int = 0, cpu: int | None = None,
                    helpers: Iterable[int | None] = ()) -> Iterator[Scheduling]:
    """Run the calling thread under ``SCHED_FIFO`` at ``priority`` (1..99; 0: leave it normal) and, if
    ``cpu`` is given, on that CPU only, for the ``with`` block; both are restored on exit. ``helpers``:
    the native ids (``threading.Thread.native_id``) of threads working for the loop, run under
    ``SCHED_FIFO`` at ``priority - 1`` (at least 1) while the loop is, and restored after it.

    Yields the :class:`Scheduling` obtained. A refusal (no permission, no such CPU, not Linux) leaves
    that setting as it was and is told in ``reason``, never raised.
    """
    if not 0 <= priority <= 99:
        raise ValueError(f"real-time priority {priority} outside 0..99")
    reasons: list[str] = []
    old_policy: tuple[int, os.sched_param] | None = None
    old_cpus: set[int] | None = None
    policy, prio = "normal", 0
    if cpu is not None:
        if not hasattr(os, "sched_setaffinity"):
            reasons.append("CPU affinity is not available on this system")
        else:
            old_cpus = os.sched_getaffinity(0)
            try:
                os.sched_setaffinity(0, {cpu})
            except (OSError, ValueError) as exc:
                old_cpus = None
                reasons.append(f"CPU {cpu} refused ({exc}); running on CPUs {sorted(os.sched_getaffinity(0))}")
    if priority > 0:
        if not hasattr(os, "sched_setscheduler"):
            reasons.append("SCHED_FIFO is not available on this system")
        else:
            saved = (os.sched_getscheduler(0), os.sched_getparam(0))
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
                old_policy = saved
                policy, prio = "fifo", priority
            except PermissionError:
                reasons.append("SCHED_FIFO not permitted (needs CAP_SYS_NICE, root, or an rtprio limit: "
                               "ulimit -r); running at normal priority")
            except OSError as exc:
                reasons.append(f"SCHED_FIFO refused ({exc}); running at normal priority")
    raised: list[tuple[int, int, os.sched_param]] = []
    moved: list[tuple[int, set[int]]] = []
    for tid in (t for t in helpers if t is not None):
        if policy == "fifo":
            try:
                was = (os.sched_getscheduler(tid), os.sched_getparam(tid))
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(max(1, priority - 1)))
                raised.append((tid, *was))
            except OSError:  # the thread has ended, or no permission: it stays as it was
                pass
        # on the loop's CPU and below its priority, a helper only runs while the loop sleeps
        if old_cpus is not None and cpu is not None:
            try:
                was_cpus = os.sched_getaffinity(tid)
                os.sched_setaffinity(tid, {cpu})
                moved.append((tid, was_cpus))
            except (OSError, ValueError):
                pass
    try:
        yield Scheduling(policy, prio, _cpus(), "; ".join(reasons), len(raised))
    finally:
        for tid, pol, param in raised:
            with contextlib.suppress(OSError):
                os.sched_setscheduler(tid, pol, param)
        for tid, was_cpus in moved:
            with contextlib.suppress(OSError, ValueError):
                os.sched_setaffinity(tid, was_cpus)
        if old_policy is not None:
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, old_policy[0], old_policy[1])
        if old_cpus is not None:
            with contextlib.suppress(OSError):
                os.sched_setaffinity(0, old_cpus)
