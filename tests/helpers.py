"""What several test files share: waiting on a condition, bounded, instead of sleeping and hoping.

Import as ``from helpers import wait_until`` (pytest puts ``tests/`` on the path for its conftest).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")

POLL_S = 0.005
"""How often :func:`wait_until` asks again [s]: short beside every timeout the tests use."""


def wait_until(predicate: Callable[[], T], timeout: float, what: str, poll: float = POLL_S) -> T:
    """Ask ``predicate()`` every ``poll`` s until it returns a true value, and return that value.

    Asked once more at the deadline, so a condition that became true while the caller was descheduled
    still counts. Not true within ``timeout`` s -> ``AssertionError`` naming ``what`` (say what was
    awaited: "the SITL to take the last step", not "condition") and the last value seen.
    """
    if not timeout > 0.0:
        raise ValueError(f"timeout must be > 0 s, not {timeout}")
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() >= deadline:
            value = predicate()
            if value:
                return value
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what} (last: {value!r})")
        time.sleep(poll)
