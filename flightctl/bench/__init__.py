"""``flightctl bench`` / ``make bench``: the benchmarks, one module each, merged into one JSON document.

* :mod:`flightctl.bench.control`: the control step against its baselines (the ``cases``);
* :mod:`flightctl.bench.plant_rtf`: real-time factors of the nonlinear and linear plants, alone and in
  a closed loop (``nonlinear_rtf``, ``linear_rtf``, ``*_sim_rtf``);
* :mod:`flightctl.bench.sitl_rtf`: real-time factor of a lockstep flight over ``sitl://`` against
  ``inproc://`` (``sitl_udp_rtf``, ``inproc_rtf``), this process and the SITL pinned to two CPUs when it may
  use two (``run(pin=True)``; ``cases["sitl_udp"]["pinned"]``);
* :mod:`flightctl.bench.runs`: whole seeded runs per second on each plant (``linear_runs_per_s``,
  ``nonlinear_runs_per_s`` and their ratio), what a campaign worker does;
* :mod:`flightctl.bench.loop`: an in-process sim's wall time per step over its estimate + control p50
  (``sim_step_over_compute``).

The ratios the performance page shows by name (:data:`flightctl.bench.records.NAMED_RATIOS`):
``sim_step_over_compute``, ``lockstep_over_inproc``, ``nonlinear_over_linear_sim`` (with numba as installed),
``step_over_explicit`` and ``step_p99_over_p50``; ``flightctl bench --record`` writes the run to
``bench/results/`` (:mod:`flightctl.bench.records`).

Each module has ``run(quick) -> dict``; the scripts in the repository's ``bench/`` print one of them.
"""

from __future__ import annotations

import math
import os
import platform
import sys
from typing import Any

TARGETS_US = {"hybrid_step_p50": 200, "hybrid_step_p99": 1000, "qp_p50": 60, "fis_lookup": 2}


def run_bench(quick: bool = False) -> dict[str, Any]:
    """The control-step cases, with the real-time factors of the plants and the SITL in ``ratios``."""
    from flightctl.bench import control, loop, plant_rtf, runs, sitl_rtf

    doc = control.run(quick)
    ratios: dict[str, float] = dict(doc["ratios"])
    try:
        for mod in (loop, plant_rtf, sitl_rtf, runs):
            # the lockstep flight with its two processes on two CPUs of their own (where there are two): the
            # scheduler may otherwise put both polling ends on one CPU, which doubles a step whatever the code
            rtf = sitl_rtf.run(quick, pin=True) if mod is sitl_rtf else mod.run(quick)
            ratios.update({k: v for k, v in rtf.get("ratios", {}).items() if isinstance(v, int | float)})
    except Exception as exc:  # noqa: BLE001 - the control bench stands on its own
        ratios["plant_rtf_error"] = float("nan")
        print(f"bench: plant RTF skipped: {exc}", file=sys.stderr)
    return {
        "machine": {"python": platform.python_version(), "cpu_count": os.cpu_count(),
                    "platform": platform.platform(), "machine": platform.machine()},
        "load_average": [round(x, 2) for x in os.getloadavg()],
        "targets_us": TARGETS_US,
        "cases": doc["cases"],
        "ratios": {k: (v if math.isfinite(v) else None) for k, v in ratios.items()},
    }


__all__ = ["run_bench"]
