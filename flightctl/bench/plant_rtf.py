"""Real-time factor of the nonlinear plant (2 kHz Heun + 500 Hz firmware) and the linear plant: alone, closed loop.

``run(quick)`` returns ``{"cases": {...}, "ratios": {"nonlinear_rtf": x, "linear_rtf": y,
"nonlinear_sim_rtf": ..., "linear_sim_rtf": ...}}``; ``quick`` runs shorter. RTF = simulated seconds /
wall seconds (best of 3).

* plant alone (``nonlinear_rtf``, ``linear_rtf``): each plant stepped at the controller period
  (0.01 s) with a slowly varying command, so the nonlinear one does 20 substeps per call;
* closed loop (``*_sim_rtf``): ``flightctl.sim.run_sim`` of the ``crosscoupling`` scenario (hybrid
  MPC + FIS autopilot, 3 Kalman filters + 3 QPs + FIS per 10 ms step) on each plant, wall time of the
  whole call (build + run + metrics), its duration cut to ``sim_s`` seconds.

``kernel`` says which path the nonlinear plant took: ``"compiled"`` (numba, see
:mod:`sitl.plant.nonlinear_kernel`) or ``"plain"`` (plain-float Python). ``run(quick, baseline=True)``
also times the plain-float path (``SITL_NUMBA=0``, the implementation before the compiled kernel) in the
same process, alternating with the default path, and adds ``*_baseline`` cases and the speed-ups.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from flightctl.config import configs_dir
from flightctl.sim import run_sim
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


def _sim_rtf(plant: str, sim_s: float, scenario: str = "crosscoupling", repeats: int = 3) -> float:
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        run_sim(scenario, controller="hybrid", plant=plant, duration=sim_s)
        best = min(best, time.perf_counter() - t0)
    return sim_s / best


@contextmanager
def _plain_float(on: bool) -> Iterator[None]:
    """Within: nonlinear plants built take the plain-float path (``SITL_NUMBA=0``) when ``on``."""
    old = os.environ.get("SITL_NUMBA")
    if on:
        os.environ["SITL_NUMBA"] = "0"
    try:
        yield
    finally:
        if on:
            if old is None:
                os.environ.pop("SITL_NUMBA", None)
            else:
                os.environ["SITL_NUMBA"] = old


def _nonlinear_plant() -> NonlinearPlant:
    cfg = configs_dir()
    return NonlinearPlant(load_nonlinear_params(cfg / "ardrone2_physics.toml", cfg / "paper.toml"))


def _alternate(measure: Callable[[bool], float], rounds: int) -> tuple[list[float], list[float]]:
    """``measure(plain)`` for the default and the plain-float path, alternating, ``rounds`` times each."""
    fast: list[float] = []
    plain: list[float] = []
    for _ in range(rounds):
        for is_plain, out in ((False, fast), (True, plain)):
            with _plain_float(is_plain):
                out.append(measure(is_plain))
    return fast, plain


def run(quick: bool = False, baseline: bool = False) -> dict[str, Any]:
    cfg = configs_dir()
    sim_s = 2.0 if quick else 10.0
    nl = _nonlinear_plant()
    lin = LinearPlant(load_params(cfg / "paper.toml"))
    kernel = "compiled" if nl._kernel is not None else "plain"
    r_nl = _rtf(nl, sim_s)
    r_lin = _rtf(lin, sim_s)
    loop_s = 5.0 if quick else 30.0
    s_nl = _sim_rtf("nonlinear", loop_s, repeats=1 if quick else 3)
    s_lin = _sim_rtf("linear", loop_s, repeats=1 if quick else 3)
    extra: dict[str, Any] = {}
    ratios_extra: dict[str, float] = {}
    if baseline:
        rounds = 2 if quick else 3
        a_fast, a_plain = _alternate(lambda plain: _rtf(_nonlinear_plant(), sim_s, repeats=1), rounds)
        c_fast, c_plain = _alternate(lambda plain: _sim_rtf("nonlinear", loop_s, repeats=1), rounds)
        extra = {
            "nonlinear_plant_alternating": {"default_rtf": [round(v, 1) for v in a_fast],
                                            "plain_rtf": [round(v, 1) for v in a_plain], "sim_s": sim_s},
            "nonlinear_sim_alternating": {"default_rtf": [round(v, 1) for v in c_fast],
                                          "plain_rtf": [round(v, 1) for v in c_plain], "sim_s": loop_s},
        }
        ratios_extra = {"nonlinear_rtf_baseline": round(max(a_plain), 2),
                        "nonlinear_sim_rtf_baseline": round(max(c_plain), 2),
                        "nonlinear_speedup": round(max(a_fast) / max(a_plain), 2),
                        "nonlinear_sim_speedup": round(max(c_fast) / max(c_plain), 2)}
    return {
        "cases": {
            "nonlinear_plant": {"rtf": round(r_nl, 2), "kernel": kernel, "plant_rate_hz": 2000.0,
                                "firmware_rate_hz": nl.params.fw_rate_hz, "step_dt_s": 0.01, "sim_s": sim_s},
            "linear_plant": {"rtf": round(r_lin, 2), "step_dt_s": 0.01, "sim_s": sim_s},
            "nonlinear_sim": {"rtf": round(s_nl, 2), "scenario": "crosscoupling", "controller": "hybrid",
                              "sim_s": loop_s},
            "linear_sim": {"rtf": round(s_lin, 2), "scenario": "crosscoupling", "controller": "hybrid",
                           "sim_s": loop_s},
            **extra,
        },
        "ratios": {"nonlinear_rtf": round(r_nl, 2), "linear_rtf": round(r_lin, 2),
                   "nonlinear_sim_rtf": round(s_nl, 2), "linear_sim_rtf": round(s_lin, 2),
                   "nonlinear_over_linear_sim": round(s_nl / s_lin, 3), **ratios_extra},
    }

