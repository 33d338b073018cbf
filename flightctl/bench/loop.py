"""The loop's own cost beside the controller's: an in-process ``flightctl sim`` per step against its estimate +
control p50 (``sim_step_over_compute``), what a campaign run pays per step.

``run(quick)`` flies ``flightctl.sim.run_sim("setpoints")`` (hybrid, linear plant, its 45 s; ``quick``: 15 s)
after one short warm-up run in the same process (the imports and the FIS lookup cells a first run fills), and
reports the best of ``repeats`` runs: the wall time of the whole call (build + run + metrics) per step, the
loop's ``compute_us`` p50 (estimate + control) of the same run and their ratio (target <= 1.5).

``sim_step_over_compute_free_plant`` (case ``sim_step_free_plant``, :func:`free_plant`): the same flight with a
plant that costs nothing, the reads of a recorded flight handed back in order: the best the ratio can be with
this loop, link and controller.
"""

from __future__ import annotations

import math
import time
from typing import Any

SCENARIO = "setpoints"


def run(quick: bool = False, repeats: int | None = None) -> dict[str, Any]:
    from flightctl.sim import run_sim

    duration = 15.0 if quick else None
    reps = repeats or (3 if quick else 5)
    run_sim(SCENARIO, controller="hybrid", duration=2.0)  # imports, first-run caches
    best: dict[str, float] = {"ratio": math.inf}
    for _ in range(reps):
        t0 = time.perf_counter()
        r = run_sim(SCENARIO, controller="hybrid", duration=duration)
        wall = time.perf_counter() - t0
        st = r.loop.stats
        per_step = wall / st.steps * 1e6
        compute = st.compute_us.quantile(50)
        if per_step / compute < best["ratio"]:
            best = {"ratio": per_step / compute, "wall_per_step_us": per_step, "compute_p50_us": compute,
                    "steps": float(st.steps)}
    free = free_plant(duration if duration is not None else r.result["duration_s"], reps)
    return {"cases": {"sim_step": {"scenario": SCENARIO, "repeats": reps, **{k: round(v, 2) for k, v in best.items()}},
                      "sim_step_free_plant": {"scenario": SCENARIO, "repeats": reps,
                                              **{k: round(v, 2) for k, v in free.items()}}},
            "ratios": {"sim_step_over_compute": round(best["ratio"], 3),
                       "sim_step_over_compute_free_plant": round(free["ratio"], 3)}}


class _RecordedPlant:
    """A real plant whose every ``measure_and_truth_values()`` is kept (the values a flight read, in order)."""

    def __init__(self, plant: Any) -> None:
        self.plant = plant
        self.values: list[tuple[list[float], list[float]]] = []

    def __getattr__(self, name: str) -> Any:
        return getattr(self.plant, name)

    def measure_and_truth_values(self) -> tuple[list[float], list[float]]:
        v = self.plant.measure_and_truth_values()
        self.values.append(v)
        return v


class _ReplayedPlant:
    """Hands back a recorded flight's reads in order; ``step`` only moves the time (no dynamics, no noise)."""

    def __init__(self, values: list[tuple[list[float], list[float]]]) -> None:
        self.values = values
        self.i = 0
        self.t = 0.0

    def measure_and_truth_values(self) -> tuple[list[float], list[float]]:
        return self.values[self.i]

    def step(self, theta_in: float, phi_in: float, v_z_in: float, yaw_rate: float, dt: float) -> None:
        self.i += 1
        self.t += dt

    def truth(self) -> Any:
        from sitl.plant.linear import truth_of

        return truth_of(self.values[self.i][1])


def free_plant(duration: float, repeats: int) -> dict[str, float]:
    """The ``run_sim`` flight of :data:`SCENARIO` (its loop, autopilot, reference and trace, built as ``run_sim``
    builds them, over ``inproc://``) on a plant that hands back, read by read, what the real plant gave in a
    recorded flight of the same scenario and seed, its step only moving the time: the same states reach the
    same controller (the two flights' trace rows are equal), so the controller's cost is the same and the
    plant's is nothing. Best of ``repeats`` by wall time per step: ``wall_per_step_us`` (build + run),
    ``compute_p50_us`` and ``ratio`` (their quotient), and ``real_plant_compute_p50_us``: the recorded
    (real-plant) flight's estimate + control p50."""
    from flightctl.control.hybrid import Autopilot
    from flightctl.links.inproc import InprocTransport
    from flightctl.runtime.clock import LockstepClock
    from flightctl.runtime.loop import Budgets, Loop
    from flightctl.sim import SimTrace, _load_scenario, build

    sc = _load_scenario(SCENARIO)

    def fly(plant_of: Any) -> tuple[float, Any, SimTrace, Any]:
        cfg, lin, _ = build(sc, "hybrid", None, None, None, "linear")
        plant = plant_of(lin)
        trace = SimTrace()
        t0 = time.perf_counter()
        with InprocTransport("inproc://", plant=plant, period=cfg.T) as link:
            loop = Loop(link, Autopilot(cfg), LockstepClock(cfg.T), sc.reference, budgets=Budgets(send=float("inf")),
                        preview=sc.preview, on_step=trace.add, max_link_errors=3)
            loop.run(duration)
        return time.perf_counter() - t0, loop.stats, trace, plant

    _, real_stats, real_trace, rec = fly(_RecordedPlant)
    best: dict[str, float] | None = None
    for _ in range(repeats):
        wall, st, trace, _ = fly(lambda lin: _ReplayedPlant(rec.values))
        if trace._rows != real_trace._rows:
            raise RuntimeError("the replayed flight differs from the recorded one")
        row = {"wall_per_step_us": wall / st.steps * 1e6, "compute_p50_us": st.compute_us.quantile(50),
               "real_plant_compute_p50_us": real_stats.compute_us.quantile(50)}
        row["ratio"] = row["wall_per_step_us"] / row["compute_p50_us"]
        if best is None or row["wall_per_step_us"] < best["wall_per_step_us"]:
            best = row
    assert best is not None
    return best
