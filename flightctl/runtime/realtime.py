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

The threads that work for the loop in the same interpreter (the log writer, the live view:
``helpers``) are placed with the loop only when the loop really runs under ``SCHED_FIFO``
(:func:`helper_scheduling`, the decision): then they get ``SCHED_FIFO`` one step below the loop, and
the loop's CPU when it has one. They hold the GIL while they build a message; a normal-priority
thread preempted by another process at that moment would keep the loop waiting for the GIL until the
kernel gives it the CPU back (a priority inversion the GIL cannot see). Below the loop they never
delay it by the scheduler, above every normal task they never hold the GIL for longer than their own
work, and on the loop's CPU they run only while it sleeps. A loop at FIFO priority 1 has no FIFO
priority below it: its helpers stay at normal scheduling (never the loop's own priority). A loop
whose FIFO request was refused leaves its helpers as they were: confined to its CPU at normal
priority they would only be time-sliced against it.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

__all__ = ["HelperScheduling", "Scheduling", "helper_scheduling", "realtime_thread"]


@dataclass(frozen=True)
class Scheduling:
    """How the loop thread was scheduled: ``policy`` "fifo" or "normal", the FIFO ``priority`` (0 when
    normal), the ``cpus`` it may run on, and ``reason`` when a wanted setting could not be had."""

    policy: str
    priority: int
    cpus: tuple[int, ...]
    reason: str = ""
    helpers: int = 0  # helper threads whose scheduling was changed (see helper_scheduling)

    def as_dict(self) -> dict[str, object]:
        d: dict[str, object] = {"policy": self.policy, "priority": self.priority, "cpus": list(self.cpus),
                                "helper_threads": self.helpers}
        if self.reason:
            d["reason"] = self.reason
        return d


@dataclass(frozen=True)
class HelperScheduling:
    """Where the loop's helper threads run: ``policy`` "fifo" (at ``priority``), "other" (normal
    scheduling) or None (left as they are); ``cpu``: the one CPU they are confined to, None to leave
    their CPUs as they are."""

    policy: str | None
    priority: int = 0
    cpu: int | None = None

    @property
    def changes(self) -> bool:
        return self.policy is not None or self.cpu is not None


def helper_scheduling(policy: str, priority: int, cpu: int | None) -> HelperScheduling:
    """The helpers' scheduling for a loop thread granted ``policy`` ("fifo" or "normal") at
    ``priority`` on ``cpu`` (the one CPU it was given, None when it runs on any).

    Only a loop under FIFO moves its helpers: one priority below its own (a loop at priority 1: normal
    scheduling, strictly below it), and onto its CPU, where below it they run only while it sleeps.
    Otherwise they are left as they were (at normal priority on the loop's CPU the kernel would
    time-slice them against the loop)."""
    if policy != "fifo" or priority < 1:
        return HelperScheduling(None)
    if priority >= 2:
        return HelperScheduling("fifo", priority - 1, cpu)
    return HelperScheduling("other", 0, cpu)


def _cpus() -> tuple[int, ...]:
    if hasattr(os, "sched_getaffinity"):
        return tuple(sorted(os.sched_getaffinity(0)))
    return ()


@contextlib.contextmanager
def realtime_thread(priority: int = 0, cpu: int | None = None,
                    helpers: Iterable[int | None] = ()) -> Iterator[Scheduling]:
    """Run the calling thread under ``SCHED_FIFO`` at ``priority`` (1..99; 0: leave it normal) and, if
    ``cpu`` is given, on that CPU only, for the ``with`` block; both are restored on exit. ``helpers``:
    the native ids (``threading.Thread.native_id``) of threads working for the loop, scheduled as
    :func:`helper_scheduling` decides from what the loop was granted, and restored after it.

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
    plan = helper_scheduling(policy, prio, cpu if old_cpus is not None else None)
    raised: list[tuple[int, int, os.sched_param]] = []
    moved: list[tuple[int, set[int]]] = []
    changed: set[int] = set()
    tids = [t for t in helpers if t is not None] if plan.changes else []
    for tid in tids:
        if plan.policy is not None:
            try:
                was = (os.sched_getscheduler(tid), os.sched_getparam(tid))
                new_policy = os.SCHED_FIFO if plan.policy == "fifo" else os.SCHED_OTHER
                if was[0] != new_policy or was[1].sched_priority != plan.priority:
                    os.sched_setscheduler(tid, new_policy, os.sched_param(plan.priority))
                    raised.append((tid, *was))
                    changed.add(tid)
            except OSError:  # the thread has ended, or no permission: it stays as it was
                pass
        if plan.cpu is not None:
            try:
                was_cpus = os.sched_getaffinity(tid)
                os.sched_setaffinity(tid, {plan.cpu})
                moved.append((tid, was_cpus))
                changed.add(tid)
            except (OSError, ValueError):
                pass
    try:
        yield Scheduling(policy, prio, _cpus(), "; ".join(reasons), len(changed))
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
