"""Loop step time with and without MCAP logging, side by side; prints JSON.

Two settings, each without and with ``McapLogger.on_step``:

* ``paced``: the hover scenario paced to real time at the sim period (what ``fly`` does: the writer thread
  works while the loop sleeps). Step time = read + estimate + control + send [us] of the loop plus the
  ``on_step`` call; lateness = how late each period started.
* ``unpaced``: ``run_sim`` lockstep, as fast as possible (the writer thread competes with the loop for the
  GIL the whole time): wall time per step.

Target: < 10 % added median step time. ``--quick`` for a short run.
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from flightctl.metrics import percentile_summary


def _pct(a: list[float]) -> dict[str, float]:
    return percentile_summary(a, (50, 90, 99), mean=True)


def paced(duration: float, log_path: Path | None) -> dict[str, Any]:
    from flightctl.logs.writer import McapLogger
    from flightctl.sim import run_sim

    lg = McapLogger(log_path, metadata={"bench": "log_overhead"}, period_s=0.01) if log_path else None
    step_us: list[float] = []
    cb_us: list[float] = []
    late_us: list[float] = []
    t0: list[float] = []

    def cb(rec: Any) -> None:
        a = time.perf_counter()
        if lg is not None:
            lg.on_step(rec)
        b = time.perf_counter()
        cb_us.append((b - a) * 1e6)
        step_us.append(sum(rec.stage_us.values()) + (b - a) * 1e6)
        if not t0:
            t0.append(time.monotonic() - rec.t)
        now = time.monotonic()
        delay = t0[0] + rec.t + 0.01 - now
        late_us.append(max(0.0, -delay) * 1e6)
        if delay > 0:
            time.sleep(delay)

    run_sim("hover", duration=duration, on_step=cb)
    out: dict[str, Any] = {"steps": len(step_us), "step_us": _pct(step_us), "on_step_us": _pct(cb_us),
                           "lateness_us": _pct(late_us)}
    if lg is not None:
        lg.close()
        out["log"] = lg.stats.as_dict() | {"bytes": log_path.stat().st_size if log_path else 0}
    return out


def unpaced(duration: float, log_path: Path | None, repeats: int) -> dict[str, Any]:
    from flightctl.logs.writer import McapLogger
    from flightctl.sim import run_sim

    per_step: list[float] = []
    for _ in range(repeats):
        lg = McapLogger(log_path, metadata={"bench": "log_overhead"}, period_s=0.01) if log_path else None
        a = time.perf_counter()
        run = run_sim("hover", duration=duration, on_step=lg.on_step if lg else None)
        b = time.perf_counter()
        if lg is not None:
            lg.close()
        per_step.append((b - a) / run.loop.stats.steps * 1e6)
    return {"repeats": repeats, "wall_us_per_step": _pct(per_step)}


def run(quick: bool = False) -> dict[str, Any]:
    from flightctl.logs.writer import pick_compression

    dur = 3.0 if quick else 10.0
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "bench.mcap"
        unpaced(1.0, None, 1)  # warm up imports and caches
        base_p = paced(dur, None)
        log_p = paced(dur, p)
        base_u = unpaced(dur, None, 3 if quick else 5)
        log_u = unpaced(dur, p, 3 if quick else 5)
    added_paced = log_p["step_us"]["p50"] / base_p["step_us"]["p50"] - 1.0
    added_unpaced = log_u["wall_us_per_step"]["p50"] / base_u["wall_us_per_step"]["p50"] - 1.0
    return {
        "compression": pick_compression().name.lower(),
        "paced": {"without_log": base_p, "with_log": log_p, "added_median_pct": 100.0 * added_paced},
        "unpaced": {"without_log": base_u, "with_log": log_u, "added_median_pct": 100.0 * added_unpaced},
        "target_added_median_pct": 10.0,
        "pass": bool(added_paced < 0.10),
    }


if __name__ == "__main__":
    json.dump(run(quick="--quick" in sys.argv), sys.stdout, indent=1)
    sys.stdout.write("\n")
