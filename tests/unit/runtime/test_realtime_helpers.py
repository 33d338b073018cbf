"""Where the loop's helper threads run, decided from what the loop thread was granted: placed with the
loop (its CPU, strictly below its priority) only when the loop really runs under SCHED_FIFO."""

from __future__ import annotations

import pytest

from flightctl.runtime.realtime import HelperScheduling, helper_scheduling


@pytest.mark.parametrize("cpu", [None, 1])
def test_without_fifo_the_helpers_stay_as_they_were(cpu: int | None) -> None:
    # FIFO refused (or not asked for): a helper pinned to the loop's CPU at normal priority would be
    # time-sliced against the loop, so nothing is changed, whatever CPU the loop was given
    for priority in (0, 1, 20):
        plan = helper_scheduling("normal", priority, cpu)
        assert plan == HelperScheduling(policy=None, priority=0, cpu=None)
        assert not plan.changes


def test_under_fifo_the_helpers_run_one_priority_below_the_loop_on_its_cpu() -> None:
    assert helper_scheduling("fifo", 20, 1) == HelperScheduling(policy="fifo", priority=19, cpu=1)
    assert helper_scheduling("fifo", 2, 0) == HelperScheduling(policy="fifo", priority=1, cpu=0)
    # a loop on any CPU: the helpers' CPUs are left as they are
    assert helper_scheduling("fifo", 20, None) == HelperScheduling(policy="fifo", priority=19, cpu=None)


def test_a_loop_at_fifo_priority_1_leaves_its_helpers_at_normal_scheduling() -> None:
    # there is no FIFO priority below 1: the helpers get SCHED_OTHER, never the loop's own priority
    assert helper_scheduling("fifo", 1, 1) == HelperScheduling(policy="other", priority=0, cpu=1)
    assert helper_scheduling("fifo", 1, None) == HelperScheduling(policy="other", priority=0, cpu=None)


@pytest.mark.parametrize("priority", range(1, 100))
def test_the_helpers_are_always_strictly_below_the_loop(priority: int) -> None:
    plan = helper_scheduling("fifo", priority, 0)
    assert plan.policy in ("fifo", "other")
    if plan.policy == "fifo":
        assert 1 <= plan.priority < priority


# -- the decision applied by realtime_thread (Linux scheduling calls on real threads) ----------------

import os  # noqa: E402
import threading  # noqa: E402
from collections.abc import Iterator  # noqa: E402

from flightctl.runtime.realtime import realtime_thread  # noqa: E402

linux = pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="Linux scheduling calls")


@pytest.fixture
def helper() -> Iterator[int]:
    """A parked thread standing for the log writer; its native id."""
    stop = threading.Event()
    th = threading.Thread(target=stop.wait, args=(30.0,), name="test-helper")
    th.start()
    try:
        assert th.native_id is not None
        yield th.native_id
    finally:
        stop.set()
        th.join(5.0)


def _in_thread(fn):  # type: ignore[no-untyped-def]
    """``fn()`` in a fresh thread (scheduling is per thread: the test runner's stays as it was)."""
    out: dict = {}

    def run() -> None:
        try:
            out["value"] = fn()
        except BaseException as exc:  # noqa: BLE001 - re-raised below
            out["error"] = exc

    th = threading.Thread(target=run)
    th.start()
    th.join(10.0)
    if "error" in out:
        raise out["error"]
    return out["value"]


@linux
def test_fifo_refused_with_a_cpu_leaves_the_helpers_where_they_were(helper: int, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    real = os.sched_setscheduler

    def refuse_fifo_for_the_loop(pid: int, policy: int, param: os.sched_param) -> None:
        if pid == 0 and policy == os.SCHED_FIFO:
            raise PermissionError(1, "Operation not permitted")
        real(pid, policy, param)

    monkeypatch.setattr(os, "sched_setscheduler", refuse_fifo_for_the_loop)
    cpus_before = os.sched_getaffinity(helper)
    cpu = max(cpus_before)

    def body():  # type: ignore[no-untyped-def]
        with realtime_thread(20, cpu, [helper]) as s:
            return s, os.sched_getscheduler(helper), os.sched_getaffinity(helper)

    s, policy, cpus = _in_thread(body)
    assert s.policy == "normal" and "SCHED_FIFO not permitted" in s.reason
    assert s.cpus == (cpu,)  # the loop itself got its CPU
    assert policy == os.SCHED_OTHER and cpus == cpus_before and s.helpers == 0


@linux
def test_a_fifo_priority_1_loop_never_shares_its_priority_with_a_helper(helper: int) -> None:
    if not _in_thread(_fifo_permitted):
        pytest.skip("SCHED_FIFO not permitted here")

    def body():  # type: ignore[no-untyped-def]
        with realtime_thread(1, None, [helper]) as s:
            return s, os.sched_getscheduler(0), os.sched_getscheduler(helper)

    s, loop_policy, helper_policy = _in_thread(body)
    assert s.policy == "fifo" and loop_policy == os.SCHED_FIFO
    assert helper_policy == os.SCHED_OTHER


def _fifo_permitted() -> bool:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except OSError:
        return False
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return True
