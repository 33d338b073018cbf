"""Real-time factor of the nonlinear plant (2 kHz Heun + 500 Hz firmware) and the linear plant, each alone.

Prints JSON ``{"cases": {...}, "ratios": {"nonlinear_rtf": x, "linear_rtf": y}}``; ``--quick`` runs
shorter. Both plants are stepped at the controller period (0.01 s) with a slowly varying command, so
the nonlinear one does 20 substeps per call; RTF = simulated seconds / wall seconds (best of 3).
"""

from __future__ import annotations

import json
import math
import sys
import time
from typing import Any

from flightctl.config import configs_dir
from sitl.plant.linear import LinearPlant, load_params
from sitl.plant.nonlinear import NonlinearPlant, load_nonlinear_params


def _rtf(plant: Any, sim_s: float, dt: float = 0.01, repeats: int = 3) -> float:
    best = math.inf
    n = round(sim_s / dt)
    for _ in range(repeats):
        plant.reset((0.0, 0.0, 1.0))
        t0 = time.perf_counter()
        for k in range(n):
            t = k * dt
            plant.step(0.05 * math.sin(t), 0.05 * math.cos(0.7 * t), 0.1 * math.sin(0.5 * t), 0.0, dt)
        best = min(best, time.perf_counter() - t0)
    return sim_s / best


def run(quick: bool = False) -> dict[str, Any]:
    cfg = configs_dir()
    sim_s = 2.0 if quick else 10.0
    nl = NonlinearPlant(load_nonlinear_params(cfg / "ardrone2_physics.toml", cfg / "paper.toml"))
    lin = LinearPlant(load_params(cfg / "paper.toml"))
    r_nl = _rtf(nl, sim_s)
    r_lin = _rtf(lin, sim_s)
    return {
        "cases": {
            "nonlinear_plant": {"rtf": round(r_nl, 2), "plant_rate_hz": 2000.0,
                                "firmware_rate_hz": nl.params.fw_rate_hz, "step_dt_s": 0.01, "sim_s": sim_s},
            "linear_plant": {"rtf": round(r_lin, 2), "step_dt_s": 0.01, "sim_s": sim_s},
        },
        "ratios": {"nonlinear_rtf": round(r_nl, 2), "linear_rtf": round(r_lin, 2)},
    }


if __name__ == "__main__":
    json.dump(run(quick="--quick" in sys.argv), sys.stdout, indent=1)
    sys.stdout.write("\n")
