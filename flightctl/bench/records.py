"""Benchmark records: dated, machine-tagged JSON files in the repository's ``bench/results/``, and the table of
their named ratios that the documentation's performance page shows (``docs/hooks/reference.py``).

A record is ``{"bench", "command", "date" (UTC, ISO 8601), "machine" {"tag", "python", "cpu_count",
"platform"}, "load_average" [1, 5, 15 min], "ratios" {...}, "doc" (the benchmark's own JSON)}``, written to
``bench/results/<date>-<tag>-<bench>.json`` (one per bench, machine and day: a later run that day replaces
it). The machine tag is ``FLIGHTCTL_BENCH_MACHINE`` when set, else ``<arch>-<n>cpu``.
"""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path
from typing import Any

_ROOT = Path(__file__).resolve().parents[2]
RESULTS = (_ROOT if (_ROOT / "pyproject.toml").exists() else Path.cwd()) / "bench" / "results"
"""The checkout's ``bench/results`` (an installed package: the working directory's)."""

NAMED_RATIOS: dict[str, tuple[str, str]] = {
    "sim_step_over_compute": ("in-process sim wall per step / its estimate + control p50", "<= 1.5"),
    "lockstep_over_inproc": ("lockstep over sitl:// UDP speed / in-process speed", ">= 0.8"),
    "nonlinear_over_linear_sim": ("closed-loop sim speed, nonlinear plant / linear plant", ">= 0.8"),
    "step_over_explicit": ("hybrid_step_daqp p50 / explicit_gain p50", "<= 3"),
    "step_p99_over_p50": ("hybrid_step_daqp p99 / its p50", "<= 3"),
    "sim_step_over_compute_free_plant": ("`sim_step_over_compute` on a plant that costs nothing (a recorded flight's "
                                         "reads replayed)", "- (the best the first ratio can be)"),
    "replayed_over_inproc": ("`lockstep_over_inproc` with a SITL that costs nothing (its recorded answers "
                             "replayed)", "- (the best the second ratio can be)"),
}
"""The ratios the performance page shows: name -> (what, target)."""


def machine_tag() -> str:
    return os.environ.get("FLIGHTCTL_BENCH_MACHINE") or f"{platform.machine()}-{os.cpu_count()}cpu"


def write_record(bench: str, command: str, doc: dict[str, Any], ratios: dict[str, Any] | None = None,
                 folder: Path | None = None) -> Path:
    """Write ``doc`` as today's record of ``bench`` on this machine; returns its path."""
    folder = folder or RESULTS
    folder.mkdir(parents=True, exist_ok=True)
    now = time.gmtime()
    tag = machine_tag()
    rec = {"bench": bench, "command": command, "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", now),
           "machine": {"tag": tag, "python": platform.python_version(), "cpu_count": os.cpu_count(),
                       "platform": platform.platform()},
           "load_average": [round(x, 2) for x in os.getloadavg()],
           "ratios": ratios if ratios is not None else doc.get("ratios", {}), "doc": doc}
    path = folder / f"{time.strftime('%Y-%m-%d', now)}-{tag}-{bench}.json"
    path.write_text(json.dumps(rec, indent=1, sort_keys=True, default=str) + "\n")
    return path


def read_records(folder: Path | None = None) -> list[dict[str, Any]]:
    """Every record in ``folder`` (default ``bench/results``), oldest first; unreadable files are skipped."""
    out = []
    for p in sorted((folder or RESULTS).glob("*.json")):
        try:
            rec = json.loads(p.read_text())
        except (OSError, ValueError):
            continue
        if isinstance(rec, dict) and isinstance(rec.get("ratios"), dict):
            rec["file"] = p.name
            out.append(rec)
    return sorted(out, key=lambda r: str(r.get("date", "")))


def ratios_markdown(folder: Path | None = None) -> str:
    """The table of the named ratios, the latest record of each per machine, with command, date and load."""
    latest: dict[tuple[str, str], dict[str, Any]] = {}
    for rec in read_records(folder):
        for name, value in rec["ratios"].items():
            if name in NAMED_RATIOS and isinstance(value, int | float):
                latest[(name, rec["machine"].get("tag", "?"))] = {**rec, "value": value}
    if not latest:
        return "No records yet: run `flightctl bench --record` (they are written to `bench/results/`)."
    lines = ["| ratio | what | value | target | command | date (UTC) | machine | load average |",
             "|---|---|---|---|---|---|---|---|"]
    order = list(NAMED_RATIOS)
    for (name, tag), r in sorted(latest.items(), key=lambda kv: (order.index(kv[0][0]), kv[0][1])):
        what, target = NAMED_RATIOS[name]
        load = ", ".join(f"{x:g}" for x in r.get("load_average", []))
        lines.append(f"| `{name}` | {what} | {r['value']:.3g} | {target} | `{r.get('command', '')}` | "
                     f"{str(r.get('date', ''))[:16].replace('T', ' ')} | `{tag}` | {load} |")
    return "\n".join(lines)
