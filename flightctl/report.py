"""Output formatting: the JSON document of a command, its error document and the human tables.

With ``--json -`` stdout carries exactly one JSON document and every human line goes to stderr; with
``--json FILE`` the document is written to FILE and the human text to stdout. Non-finite floats become
``null`` (standard JSON). The command line, ``fly``, ``sim``, ``bench`` and ``log`` format through here.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any, TextIO

import numpy as np


def json_safe(obj: object) -> object:
    """NaN/inf -> None and numpy scalars -> Python numbers, so that the JSON output is standard."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    if isinstance(obj, np.floating):
        return json_safe(float(obj))
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def human_stream(json_to: str | None) -> TextIO:
    """Where human lines go: stderr when the JSON document goes to stdout (``-``), else stdout."""
    return sys.stderr if json_to == "-" else sys.stdout


def emit(doc: dict[str, Any], human: str, json_to: str | None = None) -> None:
    """Print ``human``; write ``doc`` as JSON to stdout (``json_to == "-"``) or to the file ``json_to``."""
    print(human, file=human_stream(json_to))
    if json_to == "-":
        json.dump(json_safe(doc), sys.stdout, indent=1)
        sys.stdout.write("\n")
    elif json_to:
        Path(json_to).write_text(json.dumps(json_safe(doc), indent=1))


def error_doc(kind: str, message: str, json_to: str | None = None) -> None:
    """With ``--json -`` a consumer still gets one JSON document: the error."""
    if json_to == "-":
        json.dump({"error": {"kind": kind, "message": message}}, sys.stdout)
        sys.stdout.write("\n")


def metrics_table(result: dict[str, Any]) -> str:
    """The tracking metrics (x, y, z columns) and the loop line of a sim, fly or log-summary document."""
    m = result["metrics"]
    lines = [f"{'metric':<18}{'x':>10}{'y':>10}{'z':>10}"]
    for key, axes in m.items():
        vals = []
        for ax in "xyz":
            v = axes[ax]
            vals.append(f"{v:>10.4f}" if v is not None and v == v else f"{'n/a':>10}")
        lines.append(f"{key:<18}" + "".join(vals))
    lp = result["loop"]
    lines.append(
        f"loop: {lp['steps']} steps, {lp['overruns']} overruns, {lp['fallbacks']} fallbacks, "
        f"compute p50 {lp['compute_us']['p50']:.0f} us p99 {lp['compute_us']['p99']:.0f} us "
        f"max {lp['compute_us']['max']:.0f} us"
    )
    return "\n".join(lines)


def sim_summary(result: dict[str, Any], figure: str) -> str:
    """Header line of a ``sim`` run (scenario, figure, controller, plant, seed, duration) and its metrics."""
    return (f"scenario {result['scenario']} ({figure}) controller {result['controller']} "
            f"plant {result['plant']} seed {result['seed']} {result['duration_s']:.1f} s\n" + metrics_table(result))


def fly_summary(doc: dict[str, Any]) -> str:
    """The human summary of a ``fly`` document: tracking, jitter, states, failsafes, link, events."""
    lines = [f"flight over {doc['link']}: mission {doc['mission']}, final state {doc['final_state']}, "
             f"{doc['duration_s']:.1f} s", "tracking during the mission:", metrics_table(doc)]
    lines.append(f"jitter p50 {doc['loop']['jitter_us']['p50']:.0f} us p99 {doc['loop']['jitter_us']['p99']:.0f} us; "
                 f"time in state {doc['time_in_state_s']}")
    lines.append(f"failsafes: {doc['failsafes'] or 'none'}; link {doc['link_health']}")
    for e in doc["events"]:
        lines.append(f"  {e['t']:7.2f} s  {e['kind']:<16} {e['detail']}")
    return "\n".join(lines)


def bench_table(doc: dict[str, Any]) -> str:
    """The ``bench`` cases (p50/p99/max us, n) and ratios."""
    lines = [f"{'case':<28}{'p50 us':>10}{'p99 us':>10}{'max us':>10}{'n':>8}"]
    for name, c in doc["cases"].items():
        lines.append(f"{name:<28}{c['p50_us']:>10.1f}{c['p99_us']:>10.1f}{c['max_us']:>10.1f}{c['n']:>8}")
    lines.append("ratios: " + ", ".join(f"{k}={v:.2f}" for k, v in doc["ratios"].items()))
    return "\n".join(lines)


__all__ = ["bench_table", "emit", "error_doc", "fly_summary", "human_stream", "json_safe", "metrics_table",
           "sim_summary"]
