"""realtime_thread: SCHED_FIFO and CPU affinity for the loop thread and its helpers, restored after."""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from typing import Any

import pytest

from flightctl.runtime.realtime import Scheduling, realtime_thread

pytestmark = pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="Linux scheduling calls")


def in_thread(fn: Callable[[], Any]) -> Any:
    """Run ``fn`` in a fresh thread (the policy is per thread: the test runner's stays untouched)."""
    out: dict[str, Any] = {}

    def run() -> None:
        try:
            out["value"] = fn()
        except BaseException as exc:  # noqa: BLE001 - re-raised in the caller
            out["error"] = exc

    t = threading.Thread(target=run)
    t.start()
    t.join(10.0)
    if "error" in out:
        raise out["error"]
    return out["value"]


def fifo_permitted() -> bool:
    def probe() -> bool:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        except OSError:
            return False
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        return True

    return bool(in_thread(probe))


def test_priority_zero_leaves_the_thread_as_it_was() -> None:
    def body() -> tuple[Scheduling, int, int]:
        before = os.sched_getscheduler(0)
        with realtime_thread(0) as s:
            inside = os.sched_getscheduler(0)
        return s, before, inside

    s, before, inside = in_thread(body)
    assert s.policy == "normal" and s.priority == 0 and not s.reason
    assert inside == before
    assert s.as_dict() == {"policy": "normal", "priority": 0, "cpus": list(s.cpus), "helper_threads": 0}


def test_fifo_for_the_block_then_the_old_policy_again() -> None:
    if not fifo_permitted():
        pytest.skip("SCHED_FIFO not permitted here")

    def body() -> tuple[Scheduling, int, int, int, int]:
        before = os.sched_getscheduler(0)
        with realtime_thread(15) as s:
            inside, prio = os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
        return s, before, inside, prio, os.sched_getscheduler(0)

    s, before, inside, prio, after = in_thread(body)
    assert (s.policy, s.priority, s.reason) == ("fifo", 15, "")
    assert inside == os.SCHED_FIFO and prio == 15
    assert after == before


def test_helpers_run_one_below_the_loop_and_on_its_cpu_then_as_before() -> None:
    if not fifo_permitted():
        pytest.skip("SCHED_FIFO not permitted here")
    stop = threading.Event()
    helper = threading.Thread(target=stop.wait, args=(10.0,))
    helper.start()
    try:
        tid = helper.native_id
        assert tid is not None
        cpus_before = os.sched_getaffinity(tid)
        cpu = max(cpus_before)

        def body() -> tuple[Scheduling, int, int, set[int]]:
            with realtime_thread(15, cpu, [tid, None]) as s:
                return s, os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority, os.sched_getaffinity(tid)

        s, policy, prio, cpus = in_thread(body)
        assert s.helpers == 1 and s.cpus == (cpu,)
        assert policy == os.SCHED_FIFO and prio == 14 and cpus == {cpu}
        assert os.sched_getscheduler(tid) == os.SCHED_OTHER and os.sched_getaffinity(tid) == cpus_before
    finally:
        stop.set()
        helper.join(5.0)


def test_a_cpu_the_machine_does_not_have_is_refused_with_a_reason() -> None:
    def body() -> tuple[Scheduling, set[int], set[int]]:
        before = os.sched_getaffinity(0)
        with realtime_thread(0, 4095) as s:
            inside = os.sched_getaffinity(0)
        return s, before, inside

    s, before, inside = in_thread(body)
    assert "CPU 4095 refused" in s.reason and inside == before and set(s.cpus) == before


def test_a_priority_outside_1_to_99_is_an_error() -> None:
    with pytest.raises(ValueError, match="outside 0..99"), realtime_thread(100):
        pass
