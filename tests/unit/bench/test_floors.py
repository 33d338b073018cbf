"""The benchmarks' floors: the in-process flight on a replayed plant and the lockstep flight against a replayed
SITL are the very flights they stand in for (same states, same metrics), at a fraction of the cost."""

from __future__ import annotations

import json

from flightctl.bench import loop, sitl_rtf
from flightctl.sim import run_sim


def test_the_free_plant_flight_is_the_recorded_one() -> None:
    got = loop.free_plant(1.0, 1)  # raises when the replayed trace differs from the real one
    assert got["compute_p50_us"] > 0.0 and got["ratio"] > 1.0
    assert got["real_plant_compute_p50_us"] > 0.0


def test_the_replayed_sitl_answers_the_flight_as_the_sitl_did() -> None:
    rtf, run = sitl_rtf._replayed(1.0, 2, None)  # twice: the setup starts the answers over
    assert rtf > 0.0
    ref = run_sim(sitl_rtf.SCENARIO, controller="hybrid", plant="linear", duration=1.0)
    assert json.dumps(run.result["metrics"], sort_keys=True) == json.dumps(ref.result["metrics"], sort_keys=True)
    assert run.loop.stats.steps == ref.loop.stats.steps == 100
