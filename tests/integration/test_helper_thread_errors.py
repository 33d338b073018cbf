"""An error in a helper thread in flight lands the vehicle, with the failsafe ``stop`` naming the error, as every
ending does (docs/safety.md): a log that cannot be written any more (the disk full), a live view that fails.

The file-size limit of the process (``RLIMIT_FSIZE``, its soft limit only, restored after) stands for the
full disk: a write past it fails with EFBIG in the log writer's thread, partway through the flight. The live
view's failure is a fault put into its thread (a bug has no other way in); it serves on 127.0.0.1."""

from __future__ import annotations

import resource
import signal
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from flightctl.fly import run_fly
from flightctl.runtime.clock import LockstepClock

LIMIT = 48 * 1024  # [bytes] the log's start (the config attachments, about 10 kB) fits, its first 3 s do not


@pytest.mark.skipif(not hasattr(resource, "RLIMIT_FSIZE"), reason="no file-size limit on this platform")
def test_a_log_that_fills_the_disk_in_flight_lands_the_vehicle(tmp_path: Path) -> None:
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    old_xfsz = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails (EFBIG), no signal
    resource.setrlimit(resource.RLIMIT_FSIZE, (LIMIT, hard))
    clock = LockstepClock(0.01)
    waited: list[float] = []

    def stop() -> bool:  # 3 s into the flight the loop waits once for the writer's flush (every 1 s of wall time)
        if clock.now() >= 3.0 and not waited:
            waited.append(clock.now())
            time.sleep(1.5)
        return False

    try:
        doc = run_fly("inproc://", "square", clock=clock, install_signals=False, log=tmp_path / "flight.mcap",
                      max_duration=60.0, stop=stop)
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
        signal.signal(signal.SIGXFSZ, old_xfsz)
    stops = [e for e in doc["events"] if e["kind"] == "failsafe" and e["detail"].startswith("stop:")]
    assert doc["failsafes"] == ["stop"], doc["events"]
    assert "error in thread" in stops[0]["detail"] and "File too large" in stops[0]["detail"], stops
    assert not any("mission complete" in e["detail"] for e in doc["events"] if e["kind"] == "state")
    assert doc["final_state"] == "LANDED"
    assert "File too large" in doc["log_error"]


def test_a_live_view_that_fails_in_flight_lands_the_vehicle(monkeypatch: pytest.MonkeyPatch) -> None:
    from flightctl.logs import live

    clock = LockstepClock(0.01)
    raised = threading.Event()
    report = live.LivePublisher._report_drops

    def failing(self: Any) -> None:
        if threading.current_thread().name == "flightctl-foxglove" and clock.now() >= 6.0 and not raised.is_set():
            raised.set()
            raise RuntimeError("a bug in the live view")
        report(self)

    monkeypatch.setattr(live.LivePublisher, "_report_drops", failing)

    def stop() -> bool:  # from 6 s of flight time on, the loop waits (bounded) for the publisher's thread to fail
        if clock.now() >= 6.0 and not raised.is_set():
            raised.wait(5.0)
            time.sleep(0.1)
        return False

    doc = run_fly("inproc://", "square", clock=clock, install_signals=False, live="127.0.0.1:0", max_duration=60.0,
                  stop=stop)
    assert raised.is_set()
    assert doc["failsafes"] == ["stop"], doc["events"]
    assert any(e["kind"] == "failsafe" and "a bug in the live view" in e["detail"] for e in doc["events"])
    assert doc["final_state"] == "LANDED"
