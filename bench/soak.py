"""Soak: a long `fly` over ``ardrone://`` against the SITL drone; does the process hold constant memory?

Flies the square mission (1.5 m, 5 s per corner) lap after lap for ``--minutes`` (default 30;
``--quick``: 1 minute) through the real AR.Drone driver against ``python -m sitl.server --ardrone``
on free ports, each in its own process, exactly as ``flightctl fly`` runs (MCAP log on, unless
``--no-log``). Samples the resident set size of the fly process every second and reports, as JSON
on stdout:

* ``rss_mb``: at the start (``--warmup`` s into the flight), at the end (last sample before landing),
  the maximum, and ``growth`` = end - start; ``rss_minutes``: one sample per minute;
* ``loop``: steps, overruns, jitter p50/p99/max [us] (the fly JSON's own figures);
* ``overrun_causes``: every overrun step told apart by what stole its time: ``gc`` (the garbage
  collector ran >= 0.5 ms inside it), ``preempted`` (the loop thread lost the CPU: an involuntary
  context switch - the machine), ``waited`` (it blocked: the GIL held by the log writer, a lock),
  ``none_seen``; ``overrun_steps``: the first 10 of them, with their stage times;
* ``gc``: collections per generation during the flight (from its first step) and the longest
  pauses; ``frozen_at_start``: objects in the permanent generation when the loop started.

Targets: RSS growth <= 5 MB, 0 overruns, jitter p99 <= 0.5 ms.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

TARGETS = {"rss_growth_mb": 5.0, "overruns": 0, "jitter_p99_us": 500.0}
SQUARE = ((1.5, 0.0, 1.0), (1.5, 1.5, 1.0), (0.0, 1.5, 1.2), (0.0, 0.0, 1.0))
HOLD_S = 5.0


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def square_legs(minutes: float) -> str:
    """The square mission repeated for ``minutes`` (whole laps, at least one)."""
    laps = max(1, round(minutes * 60.0 / (len(SQUARE) * HOLD_S)))
    lines = ['[mission]', 'name = "soak-square"', f'description = "square mission, {laps} laps"']
    for _ in range(laps):
        for x, y, z in SQUARE:
            lines += ["[[leg]]", f"x = {x}", f"y = {y}", f"z = {z}", f"hold_s = {HOLD_S}"]
    return "\n".join(lines) + "\n"


def _rss_mb(pid: int) -> float | None:
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


# ---- the fly process ------------------------------------------------------------------------------
def child(diag_path: str, fly_argv: list[str]) -> int:
    """Run ``flightctl fly`` in this process, watching every loop step for overruns and GC pauses."""
    import gc
    import resource

    import flightctl.fly as fly_mod
    from flightctl.cli import main as cli_main

    gc_state = {"t0": 0.0, "in_step_ms": 0.0, "flying": 0.0, "frozen": 0.0}
    pauses: list[tuple[float, int, float]] = []  # (duration ms, generation, when) of the longest
    counts = [0, 0, 0]

    def on_gc(phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            gc_state["t0"] = time.perf_counter()
            return
        if not gc_state["flying"]:  # count the collections of the flight, not of the imports and setup
            return
        ms = (time.perf_counter() - gc_state["t0"]) * 1e3
        gen = int(info.get("generation", 0))
        counts[gen] += 1
        gc_state["in_step_ms"] += ms
        if len(pauses) < 20 or ms > pauses[-1][0]:
            pauses.append((ms, gen, time.monotonic()))
            pauses.sort(reverse=True)
            del pauses[20:]

    gc.callbacks.append(on_gc)
    overruns: list[dict[str, Any]] = []
    causes = {"gc": 0, "preempted": 0, "waited": 0, "none_seen": 0}
    orig = fly_mod.Loop.step
    who = resource.RUSAGE_THREAD  # the loop thread's own switches, not the log writer's

    def step(self: Any) -> Any:
        if not gc_state["flying"]:
            gc_state["flying"] = 1.0
            gc_state["frozen"] = float(gc.get_freeze_count())
        gc_state["in_step_ms"] = 0.0
        r0 = resource.getrusage(who)
        rec = orig(self)
        if rec.overrun:
            r1 = resource.getrusage(who)
            inv, vol = r1.ru_nivcsw - r0.ru_nivcsw, r1.ru_nvcsw - r0.ru_nvcsw
            # what stole the time: a collection, the scheduler (involuntary switch: another process
            # or thread had the CPU), or a wait (voluntary switch: the GIL, a lock, the socket)
            cause = ("gc" if gc_state["in_step_ms"] >= 0.5 else "preempted" if inv
                     else "waited" if vol else "none_seen")
            causes[cause] += 1
            if len(overruns) < 10:
                b = self.budgets
                overruns.append({
                    "t": round(rec.t, 3), "cause": cause,
                    "stages_over": [s for s, v in rec.stage_us.items() if v > getattr(b, s)],
                    "stage_us": {s: round(v, 1) for s, v in rec.stage_us.items()},
                    "gc_ms": round(gc_state["in_step_ms"], 3), "involuntary_switches": inv,
                    "voluntary_switches": vol})
        return rec

    fly_mod.Loop.step = step  # type: ignore[method-assign]
    try:
        rc = cli_main(fly_argv)
    finally:
        fly_mod.Loop.step = orig  # type: ignore[method-assign]
        gc.callbacks.remove(on_gc)
        ru = resource.getrusage(resource.RUSAGE_SELF)
        Path(diag_path).write_text(json.dumps({
            "overrun_causes": causes, "overrun_steps": overruns,
            "gc": {"collections": {f"gen{g}": c for g, c in enumerate(counts)},
                   "longest_pauses_ms": [{"ms": round(ms, 3), "generation": g} for ms, g, _ in pauses[:10]],
                   "frozen_at_start": int(gc_state["frozen"]), "thresholds": list(gc.get_threshold())},
            "involuntary_switches": ru.ru_nivcsw, "voluntary_switches": ru.ru_nvcsw}))
    return rc


def _per_minute(samples: list[tuple[float, float]]) -> list[float]:
    out, nxt = [], 0.0
    for t, r in samples:
        if t >= nxt:
            out.append(round(r, 2))
            nxt += 60.0
    return out


# ---- the driver -----------------------------------------------------------------------------------
def soak(minutes: float, warmup: float = 20.0, log: bool = True, seed: int = 0) -> dict[str, Any]:
    work = Path(tempfile.mkdtemp(prefix="flightctl-soak-"))
    mission = work / "soak-square.toml"
    mission.write_text(square_legs(minutes))
    at, nav = _free_port(), _free_port()
    env = dict(os.environ)
    sitl = subprocess.Popen([sys.executable, "-m", "sitl.server", "--ardrone", "--host", "127.0.0.1",
                             "--at-port", str(at), "--navdata-port", str(nav), "--seed", str(seed)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    fly_json, diag = work / "fly.json", work / "diag.json"
    argv = ["fly", "--link", f"ardrone://127.0.0.1?at={at}&navdata={nav}", "--mission", str(mission),
            "--max-duration", str(minutes * 60.0 + 120.0), "--json", str(fly_json)]
    argv += ["--log", str(work / "soak.mcap")] if log else ["--no-log"]
    samples: list[tuple[float, float]] = []
    try:
        time.sleep(0.5)
        t0 = time.monotonic()
        fly = subprocess.Popen([sys.executable, __file__, "--child", str(diag), "--", *argv],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
        try:
            while fly.poll() is None:
                rss = _rss_mb(fly.pid)
                if rss is not None:
                    samples.append((time.monotonic() - t0, rss))
                time.sleep(1.0)
        except BaseException:
            fly.terminate()
            fly.wait(timeout=30)
            raise
        rc = fly.returncode
    finally:
        sitl.terminate()
        try:
            sitl.wait(timeout=5)
        except subprocess.TimeoutExpired:
            sitl.kill()
            sitl.wait(timeout=5)
    doc = json.loads(fly_json.read_text()) if fly_json.exists() else {}
    dg = json.loads(diag.read_text()) if diag.exists() else {}
    flight = [(t, r) for t, r in samples if t >= warmup] or samples
    lp = doc.get("loop", {})
    start = flight[0][1] if flight else float("nan")
    # the end of the mission: the last sample before the landing began (the log close allocates)
    end = flight[-3][1] if len(flight) > 3 else (flight[-1][1] if flight else float("nan"))
    out = {
        "minutes": minutes, "log": log, "rc": rc, "final_state": doc.get("final_state"),
        "failsafes": doc.get("failsafes"),
        "rss_mb": {"start": round(start, 2), "end": round(end, 2),
                   "max": round(max((r for _, r in flight), default=float("nan")), 2),
                   "growth": round(end - start, 2)},
        "rss_minutes": _per_minute(samples),
        "loop": {"steps": lp.get("steps"), "overruns": lp.get("overruns"), "missed_reads": lp.get("missed_reads"),
                 "jitter_us": lp.get("jitter_us"), "compute_us": lp.get("compute_us")},
        "time_in_state_s": doc.get("time_in_state_s"),
        **dg,
        "load_average": list(os.getloadavg()),
        "cpus": os.cpu_count(),
    }
    jit = (lp.get("jitter_us") or {}).get("p99", float("inf"))
    out["targets"] = TARGETS
    out["met"] = {"rss_growth_mb": out["rss_mb"]["growth"] <= TARGETS["rss_growth_mb"],
                  "overruns": lp.get("overruns") == TARGETS["overruns"],
                  "jitter_p99_us": jit <= TARGETS["jitter_p99_us"]}
    return out


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["--child"]:
        return child(argv[1], argv[3:])
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=30.0, help="flight time [min] (default 30)")
    ap.add_argument("--quick", action="store_true", help="1 minute (smoke run)")
    ap.add_argument("--warmup", type=float, default=20.0, help="RSS baseline this many seconds in [s]")
    ap.add_argument("--no-log", action="store_true", help="fly without the MCAP log")
    ap.add_argument("--json", metavar="FILE|-", default="-")
    args = ap.parse_args(argv)
    minutes = 1.0 if args.quick else args.minutes
    out = soak(minutes, warmup=min(args.warmup, minutes * 60.0 / 3), log=not args.no_log)
    text = json.dumps(out, indent=1)
    if args.json == "-":
        sys.stdout.write(text + "\n")
    else:
        Path(args.json).write_text(text + "\n")
    return 0 if all(out["met"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
