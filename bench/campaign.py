"""Campaign throughput and overhead, 1 and 2 workers side by side in one run; prints JSON.

For each executor (in process, then a LocalCluster of 1 and of 2 worker processes, started and warmed up
before the clock starts) the same runs go through the campaign path (batches out, rows back, every row
written to the results table) and we report:

* ``runs_per_s``: runs over the wall time from the first task out to the last row written;
* ``overhead_pct``: (wall x workers - the runs' own time) / the runs' own time, i.e. what scheduling,
  transfer and result writing cost beside the runs (<= 5 % is the goal);
* ``speedup_vs_1``: runs/s over the runs/s of 1 worker (>= 1.6 on 2 cores is the goal).

The machine's load average is reported beside them, and ``plain_processes``: the same runs in 1 and in
2 plain processes without any campaign machinery, i.e. the speed-up the cores give at that moment. Other
processes on the same cores lower both speed-ups alike; the campaign's share of the loss is the gap
between them. ``--quick`` runs fewer, shorter runs; ``--plant nonlinear`` flies the
6-DOF plant; ``--runs N``, ``--duration S`` set the work, ``--batch N`` the runs per task.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from flightctl.campaign.executor import Executor
from flightctl.campaign.results import ResultStore, schema
from flightctl.campaign.runner import auto_batch, batches
from flightctl.campaign.spec import expand, load_campaign
from flightctl.campaign.worker import execute_batch


def _warm(ex: Executor) -> None:
    """Imports and first-run caches on every worker before the clock starts."""
    if ex.in_process or ex._client is None:
        return
    ex._client.run(lambda: __import__("flightctl.campaign.worker") and None)


def measure(cfg: Path, workers: int, out: Path, batch: int | None = None) -> dict[str, Any]:
    c = load_campaign(cfg)
    runs = expand(c)
    with Executor(workers=workers) as ex:
        _warm(ex)
        warm = expand(c)[:max(1, workers)]
        list(ex.imap_unordered(execute_batch, [[r] for r in warm]))  # one run per worker: first-run caches
        store = ResultStore(out, schema(c))
        size = batch or auto_batch(len(runs), max(1, workers))
        t0 = time.perf_counter()
        run_s = 0.0
        for _, rows in ex.imap_unordered(execute_batch, batches(runs, size)):
            for row in rows:
                store.add(row)
                run_s += row["wall_s"]
        store.close()
        wall = time.perf_counter() - t0
    n_proc = max(1, workers)
    return {"workers": workers, "kind": "in-process" if workers == 0 else "local-cluster", "runs": len(runs),
            "batch": size, "wall_s": wall, "runs_per_s": len(runs) / wall, "run_time_s": run_s,
            "overhead_pct": (wall * n_proc - run_s) / run_s * 100.0}


def _plain_runs(args: tuple[str, int]) -> float:
    """``n`` runs in a plain process, no campaign machinery: the machine's own parallel capacity."""
    cfg, n = args
    runs = expand(load_campaign(cfg))[:n]
    t0 = time.perf_counter()
    execute_batch(runs)
    return time.perf_counter() - t0


def machine_speedup(cfg: Path, n: int) -> dict[str, float]:
    """Runs/s of 2 plain processes over 1 (what the cores give right now, other load included)."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    with ctx.Pool(2) as pool:
        pool.map(_plain_runs, [(str(cfg), 1)] * 2)  # imports and caches
        t0 = time.perf_counter()
        pool.map(_plain_runs, [(str(cfg), n)])
        one = time.perf_counter() - t0
        t0 = time.perf_counter()
        pool.map(_plain_runs, [(str(cfg), n // 2), (str(cfg), n - n // 2)])
        two = time.perf_counter() - t0
    return {"one_process_s": one, "two_processes_s": two, "speedup": one / two}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--quick", action="store_true")
    p.add_argument("--runs", type=int)
    p.add_argument("--duration", type=float)
    p.add_argument("--plant", default="linear", choices=("linear", "nonlinear"))
    p.add_argument("--workers", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--batch", type=int, help="runs per task (default: the campaign's automatic choice)")
    args = p.parse_args(argv)
    n = args.runs or (16 if args.quick else 120)
    dur = args.duration or (2.0 if args.quick else 5.0)
    scenario = "altitude-hold-nonlinear" if args.plant == "nonlinear" else "hover-perturbed"
    with tempfile.TemporaryDirectory(prefix="campaign-bench-") as tmp:
        cfg = Path(tmp) / "bench.toml"
        cfg.write_text(f'[campaign]\nname = "bench"\nscenario = "{scenario}"\nplant = "{args.plant}"\n'
                       f"duration_s = {dur}\nseeds = {n}\n")
        rows = [measure(cfg, w, Path(tmp) / f"out-{w}", args.batch) for w in args.workers]
        plain = machine_speedup(cfg, n)
    base = next((r for r in rows if r["workers"] == 1), None)
    for r in rows:
        r["speedup_vs_1"] = r["runs_per_s"] / base["runs_per_s"] if base else None
    doc = {"bench": "campaign", "plant": args.plant, "scenario": scenario, "duration_s": dur, "runs": n,
           "cpus": os.cpu_count(), "load_average": list(os.getloadavg()), "executors": rows,
           "plain_processes": plain,
           "goals": {"overhead_pct_max": 5.0, "speedup_2_workers_min": 1.6}}
    json.dump(doc, sys.stdout, indent=1)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
