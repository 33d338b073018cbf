"""How long an ``Autopilot(cfg)`` takes: the first of a process against the later ones; prints JSON.

A campaign builds one autopilot per run from the same configuration values (each run reads its config
anew: equal values, other objects). What an autopilot derives from those values alone (the loop models,
the estimators' filters and their DARE gains, the MPCs' prediction and QP matrices, the batched check's
stacked matrices, the FIS arrays) is cached per value within the process, so the first construction pays
for it and the later ones should not. Each construction here reads the
configuration anew, as a campaign run does (``flightctl.sim.build``, its time not counted).

``first_ms``: the first construction of the process (the FIS and MPC imports are warmed up beforehand by
an autopilot of another period, so it measures the set-up, not imports); ``later_ms``: the median of the
next ``--repeat`` constructions of the same values; ``ratio``: first over later. ``parts_ms`` splits one
later construction into its parts (the loops' estimators, MPCs, FIS and the rest)::

    python bench/autopilot_build.py [--scenario hover-perturbed] [--controller hybrid] [--repeat 20]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from dataclasses import replace
from typing import Any


def measure(scenario: str, controller: str, repeat: int) -> dict[str, Any]:
    from sitl.blas import single_threaded_blas

    single_threaded_blas()  # as the command line and the campaign workers do

    from flightctl.config import LOOPS
    from flightctl.control.estimator import LoopEstimator
    from flightctl.control.fuzzy import FuzzyCompensator
    from flightctl.control.hybrid import Autopilot
    from flightctl.control.mpc import LoopMPC
    from flightctl.scenario import load_scenario
    from flightctl.sim import build

    sc = load_scenario(scenario)

    def config() -> Any:
        return build(sc, controller)[0]

    warm = config()
    Autopilot(replace(warm, T=warm.T * 2.0))  # imports, first-call paths: other values, nothing cached for cfg
    cfg = config()
    t0 = time.perf_counter()
    Autopilot(cfg)
    first = time.perf_counter() - t0
    later = []
    for _ in range(repeat):
        cfg = config()
        t0 = time.perf_counter()
        Autopilot(cfg)
        later.append(time.perf_counter() - t0)
    ap = Autopilot(config())
    cfg = config()
    t0 = time.perf_counter()
    for loop in LOOPS:
        LoopEstimator(ap.models[loop], cfg.estimator, cfg.mpc[loop].offset_free)
    t_est = time.perf_counter() - t0
    t0 = time.perf_counter()
    for loop in LOOPS:
        LoopMPC(ap.models[loop], cfg.mpc[loop])
    t_mpc = time.perf_counter() - t0
    t0 = time.perf_counter()
    FuzzyCompensator(cfg.fuzzy)
    t_fis = time.perf_counter() - t0
    t0 = time.perf_counter()
    Autopilot(cfg)
    t_all = time.perf_counter() - t0
    med = statistics.median(later)
    return {
        "scenario": scenario, "controller": controller, "repeat": repeat,
        "first_ms": round(first * 1e3, 3), "later_ms": round(med * 1e3, 3),
        "later_min_ms": round(min(later) * 1e3, 3), "ratio": round(first / med, 2),
        "parts_ms": {"estimators": round(t_est * 1e3, 3), "mpcs": round(t_mpc * 1e3, 3),
                     "fis": round(t_fis * 1e3, 3),
                     "rest": round(max(0.0, t_all - t_est - t_mpc - t_fis) * 1e3, 3)},
        "load_average": list(os.getloadavg()),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="hover-perturbed")
    ap.add_argument("--controller", default="hybrid")
    ap.add_argument("--repeat", type=int, default=20)
    a = ap.parse_args()
    print(json.dumps(measure(a.scenario, a.controller, a.repeat), indent=2))


if __name__ == "__main__":
    main()
