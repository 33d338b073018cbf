"""The signing state saved by a thread of its own: the loop hands it the newest state (last state
wins, one waiting at most), the thread writes it; closing writes the last one."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import pytest
from helpers import wait_until

import flightctl.signing as signing
from flightctl.signing import SigningStateStore, load_state
from protocols.mavlink_signing import SigningState


@pytest.fixture
def writes(monkeypatch: pytest.MonkeyPatch) -> tuple[list[tuple[int, int]], threading.Event]:
    """Every state file write as (thread, timestamp written); writes wait while ``hold`` is clear."""
    done: list[tuple[int, int]] = []
    hold = threading.Event()
    hold.set()
    real = signing.save_state

    def save_state(path: Any, state: SigningState) -> None:
        hold.wait(10.0)
        real(path, state)
        done.append((threading.get_ident(), state.timestamp))

    monkeypatch.setattr(signing, "save_state", save_state)
    return done, hold


def test_a_posted_state_is_written_by_the_store_thread(tmp_path: Path, writes) -> None:  # type: ignore[no-untyped-def]
    done, _ = writes
    store = SigningStateStore(tmp_path / "k.timestamp", 5.0)
    store.start()
    try:
        assert store.due(0.0)
        store.post(SigningState(10, {(0, 255, 190): 7}), 0.0)
        assert not store.due(1.0) and store.due(5.0)  # at most every min_interval_s
        wait_until(lambda: done, 5.0, "the store thread to write the state")
        assert done[0][0] != threading.get_ident()
        assert load_state(tmp_path / "k.timestamp") == SigningState(10, {(0, 255, 190): 7})
    finally:
        store.close()


def test_the_last_state_wins_while_a_write_is_under_way(tmp_path: Path, writes) -> None:  # type: ignore[no-untyped-def]
    done, hold = writes
    hold.clear()  # a slow disk: the first write takes its time
    store = SigningStateStore(tmp_path / "k.timestamp", 0.0)
    store.start()
    try:
        store.post(SigningState(1), 0.0)
        wait_until(lambda: store.writing, 5.0, "the store thread to start the first write")
        for ts in range(2, 50):  # the loop keeps posting: one state waits, the newest
            store.post(SigningState(ts), float(ts))
        hold.set()
        wait_until(lambda: len(done) >= 2, 5.0, "the store thread to write the newest state")
        assert [ts for _, ts in done] == [1, 49]
    finally:
        store.close()
    assert load_state(tmp_path / "k.timestamp").timestamp == 49


def test_close_writes_the_last_state_on_the_callers_thread(tmp_path: Path, writes) -> None:  # type: ignore[no-untyped-def]
    done, _ = writes
    store = SigningStateStore(tmp_path / "k.timestamp", 5.0)
    store.start()
    store.post(SigningState(3), 0.0)
    store.close(SigningState(8, {(0, 1, 1): 4}))
    assert load_state(tmp_path / "k.timestamp") == SigningState(8, {(0, 1, 1): 4})
    assert done[-1] == (threading.get_ident(), 8)
    store.close()  # idempotent
    with pytest.raises(RuntimeError):
        store.post(SigningState(9), 1.0)  # closed
