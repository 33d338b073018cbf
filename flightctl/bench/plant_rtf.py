"""Real-time factor of the nonlinear plant (2 kHz Heun + 500 Hz firmware) and the linear plant: alone, closed loop.

``run(quick)`` returns ``{"cases": {...}, "ratios": {"nonlinear_rtf": x, "linear_rtf": y,
"nonlinear_sim_rtf": ..., "linear_sim_rtf": ...}}``; ``quick`` runs shorter. RTF = simulated seconds /
wall seconds (best of 3); ``cpu_rtf`` (and ``*_rtf_cpu``) divides by the process's CPU time instead, which
a machine shared with other jobs inflates much less than the wall time.

* plant alone (``nonlinear_rtf``, ``linear_rtf``): each plant stepped at the controller period
  (0.01 s) with a slowly varying command, so the nonlinear one does 20 substeps per call;
* closed loop (``*_sim_rtf``): ``flightctl.sim.run_sim`` of the ``crosscoupling`` scenario (hybrid
  MPC + FIS autopilot, 3 Kalman filters + 3 QPs + FIS per 10 ms step) on each plant, wall time of the
  whole call (build + run + metrics), its duration cut to ``sim_s`` seconds, each plant's after the same
  flight untimed.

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

from flightctl.config import config_file
from flightctl.sim import run_sim
from sitl.plant.linear import LinearPlant, load_params
from sitl.plant.nonlinear import NonlinearPlant, load_nonlinear_params


def _rtf(plant: Any, sim_s: float, dt: float = 0.01, repeats: int = 3) -> tuple[float, float]:
    """(wall, CPU) real-time factor of ``plant`` stepped alone, best of ``repeats``."""
    best, best_cpu = math.inf, math.inf
    n = round(sim_s / dt)
    for _ in range(repeats):
        plant.reset((0.0, 0.0, 1.0))
        t0, c0 = time.perf_counter(), time.process_time()
        for k in range(n):
            t = k * dt
            plant.step(0.05 * math.sin(t), 0.05 * math.cos(0.7 * t), 0.1 * math.sin(0.5 * t), 0.0, dt)
        best, best_cpu = min(best, time.perf_counter() - t0), min(best_cpu, time.process_time() - c0)
    return sim_s / best, sim_s / max(best_cpu, 1e-9)


def _sim_rtf(plant: str, sim_s: float, scenario: str = "crosscoupling", repeats: int = 3) -> tuple[float, float]:
    """(wall, CPU) real-time factor of a closed-loop ``run_sim`` on ``plant``, best of ``repeats``, after the
    same flight untimed: the first flights of a process fill the controller's caches (set-up, the fuzzy
    lookup's cells as the flight reaches them), which would count against whichever plant flies first."""
    run_sim(scenario, controller="hybrid", plant=plant, duration=sim_s)
    best, best_cpu = math.inf, math.inf
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        run_sim(scenario, controller="hybrid", plant=plant, duration=sim_s)
        best, best_cpu = min(best, time.perf_counter() - t0), min(best_cpu, time.process_time() - c0)
    return sim_s / best, sim_s / max(best_cpu, 1e-9)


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
    return NonlinearPlant(load_nonlinear_params(config_file("ardrone2_physics.toml"), config_file("paper.toml")))


def _alternate(measure: Callable[[bool], tuple[float, float]], rounds: int) -> tuple[list[Any], list[Any]]:
    """``measure(plain)`` for the default and the plain-float path, alternating, ``rounds`` times each."""
    fast: list[Any] = []
    plain: list[Any] = []
    for _ in range(rounds):
        for is_plain, out in ((False, fast), (True, plain)):
            with _plain_float(is_plain):
                out.append(measure(is_plain))
    return fast, plain


def run(quick: bool = False, baseline: bool = False) -> dict[str, Any]:
    sim_s = 2.0 if quick else 10.0
    nl = _nonlinear_plant()
    lin = LinearPlant(load_params(config_file("paper.toml")))
    kernel = "compiled" if nl._kernel is not None else "plain"
    r_nl, r_nl_cpu = _rtf(nl, sim_s)
    r_lin, r_lin_cpu = _rtf(lin, sim_s)
    loop_s = 5.0 if quick else 30.0
    s_nl, s_nl_cpu = _sim_rtf("nonlinear", loop_s, repeats=1 if quick else 3)
    s_lin, s_lin_cpu = _sim_rtf("linear", loop_s, repeats=1 if quick else 3)
    extra: dict[str, Any] = {}
    ratios_extra: dict[str, float] = {}
    if baseline:
        rounds = 2 if quick else 3
        a_fast, a_plain = _alternate(lambda plain: _rtf(_nonlinear_plant(), sim_s, repeats=1), rounds)
        c_fast, c_plain = _alternate(lambda plain: _sim_rtf("nonlinear", loop_s, repeats=1), rounds)

        def col(rows: list[Any], k: int) -> list[float]:
            return [round(r[k], 1) for r in rows]

        extra = {
            "nonlinear_plant_alternating": {"default_rtf": col(a_fast, 0), "plain_rtf": col(a_plain, 0),
                                            "default_cpu_rtf": col(a_fast, 1), "plain_cpu_rtf": col(a_plain, 1),
                                            "sim_s": sim_s},
            "nonlinear_sim_alternating": {"default_rtf": col(c_fast, 0), "plain_rtf": col(c_plain, 0),
                                          "default_cpu_rtf": col(c_fast, 1), "plain_cpu_rtf": col(c_plain, 1),
                                          "sim_s": loop_s},
        }
        best = {k: max(r[i] for r in rows) for k, rows, i in (
            ("af", a_fast, 0), ("ap", a_plain, 0), ("cf", c_fast, 0), ("cp", c_plain, 0),
            ("afc", a_fast, 1), ("apc", a_plain, 1), ("cfc", c_fast, 1), ("cpc", c_plain, 1))}
        ratios_extra = {"nonlinear_rtf_baseline": round(best["ap"], 2),
                        "nonlinear_sim_rtf_baseline": round(best["cp"], 2),
                        "nonlinear_speedup": round(best["af"] / best["ap"], 2),
                        "nonlinear_sim_speedup": round(best["cf"] / best["cp"], 2),
                        "nonlinear_speedup_cpu": round(best["afc"] / best["apc"], 2),
                        "nonlinear_sim_speedup_cpu": round(best["cfc"] / best["cpc"], 2)}
    return {
        "cases": {
            "nonlinear_plant": {"rtf": round(r_nl, 2), "cpu_rtf": round(r_nl_cpu, 2), "kernel": kernel,
                                "plant_rate_hz": 2000.0,
                                "firmware_rate_hz": nl.params.fw_rate_hz, "step_dt_s": 0.01, "sim_s": sim_s},
            "linear_plant": {"rtf": round(r_lin, 2), "cpu_rtf": round(r_lin_cpu, 2), "step_dt_s": 0.01, "sim_s": sim_s},
            "nonlinear_sim": {"rtf": round(s_nl, 2), "cpu_rtf": round(s_nl_cpu, 2),
                              "scenario": "crosscoupling", "controller": "hybrid",
                              "sim_s": loop_s},
            "linear_sim": {"rtf": round(s_lin, 2), "cpu_rtf": round(s_lin_cpu, 2),
                           "scenario": "crosscoupling", "controller": "hybrid",
                           "sim_s": loop_s},
            **extra,
        },
        "ratios": {"nonlinear_rtf": round(r_nl, 2), "linear_rtf": round(r_lin, 2),
                   "nonlinear_sim_rtf": round(s_nl, 2), "linear_sim_rtf": round(s_lin, 2),
                   "nonlinear_over_linear_sim": round(s_nl / s_lin, 3),
                   "nonlinear_rtf_cpu": round(r_nl_cpu, 2), "nonlinear_sim_rtf_cpu": round(s_nl_cpu, 2),
                   "linear_sim_rtf_cpu": round(s_lin_cpu, 2), **ratios_extra},
    }

