"""The tests' one bounded wait (tests/helpers.py)."""

import threading
import time

import pytest
from helpers import wait_until


def test_returns_the_true_value_as_soon_as_it_holds():
    box: list[int] = []
    timer = threading.Timer(0.05, box.append, args=(7,))
    timer.start()
    try:
        t0 = time.monotonic()
        assert wait_until(lambda: box and box[0], 2.0, "the timer to put 7 in the box") == 7
        assert time.monotonic() - t0 < 1.0
    finally:
        timer.cancel()


def test_fails_after_the_timeout_naming_what_it_waited_for():
    t0 = time.monotonic()
    with pytest.raises(AssertionError, match=r"after 0.1 s waiting for the door to open \(last: 0\)"):
        wait_until(lambda: 0, 0.1, "the door to open")
    assert 0.1 <= time.monotonic() - t0 < 1.0


def test_a_nonpositive_timeout_is_a_mistake():
    with pytest.raises(ValueError, match="timeout"):
        wait_until(lambda: True, 0.0, "nothing")
