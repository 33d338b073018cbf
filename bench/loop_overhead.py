"""Where an in-process sim's step goes beside the controller, JSON on stdout.

Three measurements in one process, after one warm-up flight:

* ``sim``: ``flightctl.sim.run_sim("setpoints", controller="hybrid", duration=15)`` (linear plant, in
  process), best of ``--repeats`` by wall time per step: the wall time per step, the estimate + control
  p50 and mean (the loop's ``compute_us``), the mean of each stage the loop times (``read``: the link's
  ``read_state``, ``send``: its ``send``, which steps the plant in process; ``estimate``; ``control``, with
  the reference and its preview) and ``other_us``: the rest of the step (the link's ``truth()``, the loop's
  bookkeeping, the trace, the run's set-up and metrics spread over its steps);
* ``loop_only``: the same :class:`flightctl.runtime.loop.Loop` over a link and an autopilot that do nothing
  (they hand back the values of one real step), with and without the sim's trace: the loop's own cost a step;
* ``free_plant``: the ``sim`` flight's loop, autopilot, reference and trace as ``run_sim`` builds them, over
  ``inproc://`` on a plant that hands back, read by read, the values the real plant gave in a recorded flight
  of the same scenario and seed (its step only moves the time): the same states reach the same controller,
  so this is the ``sim`` ratio with a plant that costs nothing (the ratio's floor for this loop and link).

    python bench/loop_overhead.py [--repeats 5] [--steps 20000]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from types import SimpleNamespace
from typing import Any

from sitl.blas import single_threaded_blas


def _sim(repeats: int) -> dict[str, float]:
    from flightctl.sim import run_sim

    run_sim("setpoints", controller="hybrid", duration=2.0)  # imports, first-run caches
    best: dict[str, float] | None = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        r = run_sim("setpoints", controller="hybrid", duration=15.0)
        wall = time.perf_counter() - t0
        st = r.loop.stats
        n = st.steps
        stages = {k: h.sum / h.count for k, h in st.stage_us.items()}
        row = {"wall_per_step_us": wall / n * 1e6, "compute_p50_us": st.compute_us.quantile(50),
               "compute_mean_us": st.compute_us.sum / n, **{f"{k}_mean_us": v for k, v in stages.items()}}
        row["other_us"] = row["wall_per_step_us"] - sum(stages.values())
        row["ratio"] = row["wall_per_step_us"] / row["compute_p50_us"]
        if best is None or row["wall_per_step_us"] < best["wall_per_step_us"]:
            best = row
    assert best is not None
    return {k: round(v, 2) for k, v in best.items()}


def _loop_only(steps: int, repeats: int) -> dict[str, float]:
    from flightctl.links.base import Transport
    from flightctl.runtime.clock import LockstepClock
    from flightctl.runtime.loop import Budgets, Loop, StepRecord
    from flightctl.sim import SimTrace, run_sim

    got: list[StepRecord] = []
    run_sim("setpoints", controller="hybrid", duration=0.05, on_step=got.append)
    rec = got[-1]

    class StillLink(Transport):
        """Hands back the recorded step's state and truth; sends nowhere."""

        scheme = "inproc"

        def _open_link(self) -> None:
            pass

        def _close_link(self) -> None:
            pass

        def _read_state(self, timeout: float) -> Any:
            return rec.measured

        def _send(self, cmd: Any) -> None:
            pass

        def truth(self) -> Any:
            return rec.truth

    class StillAutopilot:
        """Answers as the recorded step did, at no cost."""

        controller = "hybrid"
        horizon = 10
        initialized = True
        estimators = {k: SimpleNamespace(position=0.0) for k in ("pitch", "roll", "vertical")}

        def reset(self, meas: Any) -> None:
            pass

        def estimate(self, meas: Any) -> None:
            pass

        def predict(self) -> None:
            pass

        def control(self, sp: Any, preview: Any) -> Any:
            return rec.result

        def applied_hover(self) -> None:
            pass

    class StillReference:
        def at(self, t: float) -> Any:
            return rec.setpoint

        def preview(self, t: float, N: int, T: float) -> Any:
            return None

    out: dict[str, float] = {}
    for name, traced in (("loop_us", False), ("loop_and_trace_us", True)):
        best = float("inf")
        for _ in range(repeats):
            trace = SimTrace()
            with StillLink("inproc://") as link:
                loop = Loop(link, StillAutopilot(), LockstepClock(0.01), StillReference(),  # type: ignore[arg-type]
                            budgets=Budgets(send=float("inf")), on_step=trace.add if traced else None)
                t0 = time.perf_counter()
                for _ in range(steps):
                    loop.step()
                best = min(best, (time.perf_counter() - t0) / steps * 1e6)
        out[name] = round(best, 2)
    return out


def _free_plant(repeats: int, duration: float = 15.0) -> dict[str, float]:
    from flightctl.bench.loop import free_plant

    return {k: round(v, 2) for k, v in free_plant(duration, repeats).items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--steps", type=int, default=20000)
    args = ap.parse_args()
    single_threaded_blas()  # as the flightctl command line does
    doc = {"date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
           "load_average": [round(x, 2) for x in os.getloadavg()],
           "sim": _sim(args.repeats), "loop_only": _loop_only(args.steps, args.repeats),
           "free_plant": _free_plant(args.repeats)}
    print(json.dumps(doc, indent=1))


if __name__ == "__main__":
    main()
