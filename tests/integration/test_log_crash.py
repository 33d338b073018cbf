"""A sim flown in real time with logging, SIGKILLed mid-flight, leaves a log that loses at most ~1 s."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from flightctl.logs.review import read_log, summary

CHILD = textwrap.dedent("""
    import sys, time
    from flightctl.logs.writer import McapLogger
    from flightctl.sim import run_sim

    lg = McapLogger(sys.argv[1], metadata={"seed": "0"}, period_s=0.01, flush_interval_s=1.0)
    t0 = None

    def cb(rec):
        global t0
        lg.on_step(rec)
        if t0 is None:
            t0 = time.monotonic()
        delay = t0 + rec.t - time.monotonic()  # pace the lockstep sim to real time
        if delay > 0:
            time.sleep(delay)
        sys.stdout.write(f"{rec.t:.3f}\\n")
        sys.stdout.flush()

    run_sim("hover", duration=60.0, on_step=cb)
    lg.close()
""")


@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs SIGKILL")
@pytest.mark.parametrize("kill_at", [2.6, 4.3])
def test_sigkill_loses_at_most_about_one_second(tmp_path: Path, kill_at: float) -> None:
    path = tmp_path / "crash.mcap"
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    proc = subprocess.Popen([sys.executable, str(script), str(path)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    t_seen = -1.0
    deadline = time.monotonic() + 25.0
    try:
        assert proc.stdout is not None
        while t_seen < kill_at and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            t_seen = float(line)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait(10)
    assert t_seen >= kill_at, proc.stderr.read() if proc.stderr else ""
    log = read_log(path)
    assert not log.complete and log.warning
    doc = summary(path)
    t_last = doc["t_last_s"]
    lost = t_seen - t_last
    print(f"killed at t={t_seen:.3f} s, log ends at t={t_last:.3f} s: lost {lost:.3f} s")
    assert 0.0 <= lost <= 1.2
    assert doc["steps"] == round(t_last / 0.01) + 1  # nothing missing before the tail
    assert doc["metrics"]["rmse"]["z"] is not None
