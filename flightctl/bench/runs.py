"""Campaign throughput of one core: whole seeded closed-loop runs (``flightctl.sim.run_sim``, build
included) per second on the linear and the nonlinear plant, and their ratio. A campaign on N workers
runs about N times this (``bench/campaign.py`` measures the executor itself)."""

from __future__ import annotations

import time
from typing import Any

from flightctl.sim import run_sim

SCENARIO = "hover"


def runs_per_s(plant: str, n: int, duration: float) -> float:
    run_sim(SCENARIO, plant=plant, duration=duration, seed=0)  # first-run caches
    t0 = time.perf_counter()
    for seed in range(1, n + 1):
        run_sim(SCENARIO, plant=plant, duration=duration, seed=seed)
    return n / (time.perf_counter() - t0)


def run(quick: bool = False) -> dict[str, Any]:
    n, duration = (3, 2.0) if quick else (10, 5.0)
    lin = runs_per_s("linear", n, duration)
    nl = runs_per_s("nonlinear", n, duration)
    return {"scenario": SCENARIO, "runs": n, "duration_s": duration,
            "ratios": {"linear_runs_per_s": lin, "nonlinear_runs_per_s": nl,
                       "linear_over_nonlinear_runs_per_s": lin / nl}}
