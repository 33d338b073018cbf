"""What a worker does with a run: build controller and plant from the configs, fly it, flatten the result
into one row. A run that raises becomes a row with ``status = "failed"`` and its error. Every row records
what made it: the git revision of the code the worker runs (``git_revision``, null for an installed
flightctl without git) and the hash of the config files the run read (``config_hash``), so the rows of a
campaign resumed by other code or with other configs can be told apart.

Everything here is module level (picklable by reference), so a Dask worker imports this module once and
keeps its caches (the parsed scenarios, single-threaded BLAS) for every run it is given.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import time
import traceback
from pathlib import Path
from typing import Any

from flightctl.campaign.spec import METRIC_COLUMNS, RunSpec, split_overrides
from flightctl.config import config_file, paper_path
from flightctl.logs.writer import git_revision
from flightctl.metrics import AXES, METRIC_KEYS
from flightctl.scenario import Scenario, load_scenario


@functools.cache
def _scenario(name: str) -> Scenario:
    return load_scenario(name)


@functools.cache
def _scenario_bytes(name: str) -> bytes:
    """The scenario file as this process parsed it (:func:`_scenario` keeps the parse)."""
    return Path(_scenario(name).file).read_bytes()


@functools.cache
def code_revision() -> str | None:
    """The git revision of the code this process runs (asked once per process), None without git."""
    return git_revision()


def config_hash(run: RunSpec) -> str:
    """sha256 of the config files ``run`` reads, by content and name: ``paper.toml``, its scenario and, on
    the nonlinear plant, ``ardrone2_physics.toml`` (the same files in another folder hash the same)."""
    files = [("paper.toml", paper_path().read_bytes()), (f"scenarios/{run.scenario}", _scenario_bytes(run.scenario))]
    if run.plant == "nonlinear":
        files.append(("ardrone2_physics.toml", config_file("ardrone2_physics.toml").read_bytes()))
    h = hashlib.sha256()
    for name, data in files:
        h.update(name.encode() + b"\0" + len(data).to_bytes(8, "big") + data)
    return h.hexdigest()


@functools.cache
def _worker_setup() -> None:
    from sitl.blas import single_threaded_blas

    single_threaded_blas()  # one BLAS thread per worker process: the cores go to the runs


def encode(value: Any) -> Any:
    """A factor value as its column holds it (lists and tables as canonical JSON)."""
    if isinstance(value, list | dict | tuple):
        return json.dumps(value, sort_keys=True, separators=(",", ":"))
    return value


def base_row(run: RunSpec) -> dict[str, Any]:
    row: dict[str, Any] = {"run_id": run.run_id, "scenario": run.scenario, "controller": run.controller,
                           "plant": run.plant, "seed": run.seed, "sample": run.sample}
    for key, value in run.factors:
        row[key] = encode(value)
    return row


def execute_run(run: RunSpec) -> dict[str, Any]:
    """Fly one run; never raises (an exception becomes a failed row)."""
    from flightctl.sim import run_sim

    _worker_setup()
    row = base_row(run)
    t0 = time.perf_counter()
    try:
        over, plant_over = split_overrides(run.factors)
        res = run_sim(_scenario(run.scenario), controller=run.controller, plant=run.plant,
                      duration=run.duration_s, seed=run.seed, overrides=over or None,
                      plant_overrides=plant_over or None).result
        met = res["metrics"]
        for k in METRIC_KEYS:
            for ax in AXES:
                v = met[k][ax]
                row[f"{k}_{ax}"] = float(v) if v is not None and math.isfinite(v) else None  # null, not NaN
        row["duration_s"] = float(res["duration_s"])
        row["overruns"] = int(res["loop"]["overruns"])
        row["fallbacks"] = int(res["loop"]["fallbacks"])
        row["status"] = "ok"
        row["error"] = None
    except Exception as exc:  # noqa: BLE001 - a failed run is a result, never the end of the campaign
        for col in METRIC_COLUMNS:
            row[col] = None
        row["duration_s"] = run.duration_s
        row["overruns"] = None
        row["fallbacks"] = None
        row["status"] = "failed"
        tb = traceback.extract_tb(exc.__traceback__)
        where = f" at {tb[-1].name} ({tb[-1].filename.rsplit('/', 1)[-1]}:{tb[-1].lineno})" if tb else ""
        row["error"] = f"{type(exc).__name__}: {exc}{where}"
    row["wall_s"] = time.perf_counter() - t0
    row["git_revision"] = code_revision()
    try:
        row["config_hash"] = config_hash(run)
    except (OSError, ValueError):  # a config file gone or unreadable: the row says so by a null
        row["config_hash"] = None
    return row


def execute_batch(runs: list[RunSpec]) -> list[dict[str, Any]]:
    """A small batch of runs in one task (amortizes the per-task overhead of the scheduler)."""
    return [execute_run(r) for r in runs]
