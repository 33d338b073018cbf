"""Soak: a long `fly` over ``ardrone://`` against the SITL drone; does the process hold constant memory?

Flies the square mission (1.5 m, 5 s per corner) lap after lap for ``--minutes`` (default 30;
``--quick``: 1 minute) through the real AR.Drone driver against ``python -m sitl.server --ardrone``
on free ports, each in its own process, exactly as ``flightctl fly`` runs (MCAP log on, unless
``--no-log``). Samples the resident set size of the fly process every second and reports, as JSON
on stdout:

* ``rss_mb``: at the start (``--warmup`` s into the flight), at the end (last sample before landing),
  the maximum, and ``growth`` = end - start; ``rss_minutes``: one sample per minute;
* ``loop``: steps, overruns, jitter p50/p99/max [us] (the fly JSON's own figures). ``overruns``
  counts steps with a stage over its budget (flight.toml ``[budgets_us]``); a stage over budget inside
  the period harms nothing, so it is reported but not judged;
* ``missed_periods``: what is judged: ``late_commands``, steps whose command went to the link
  (``Transport.send`` returned) after their 10 ms period had ended, and ``skipped_periods``, periods
  that passed with no step at all (the clock skips them rather than burst); ``count`` is their sum,
  ``max_late_ms`` the latest command; ``missed_period_causes`` and ``missed_steps`` (the first 10) tell
  those steps apart as below, plus ``started_late``: the step began later after its period began than
  its own work up to the send took (its wait woke late: the thread was not run; or the previous
  step's record took the time);
* ``sitl_battery``: the SITL's battery for the soak. The soak gives the SITL its own ``sitl.toml``
  (the one it would read, with ``[firmware] battery_start_pct = 100`` and ``battery_drain_pct_s = 0``),
  so the flight lasts ``--minutes``: at the shipped 0.12 %/s it would land in the ``low_battery``
  failsafe after about 12 minutes. It names the file and what the unchanged battery would have allowed;
* ``overrun_causes``: every overrun step told apart by what stole its time: ``gc`` (the garbage
  collector ran >= 0.5 ms inside it), ``preempted`` (the loop thread lost the CPU: an involuntary
  context switch - another task), ``waited`` (it blocked: the GIL held by the log writer, a lock),
  ``stolen`` (no switch at all, but the thread's CPU time falls >= 0.5 ms short of the wall time:
  its virtual CPU was not running it - the hypervisor's other guests, or interrupts), ``ran_long``
  (the work itself took that long); ``overrun_steps``: the first 10 of them, with their stage times,
  wall and thread CPU time, and what the log writer thread was doing meanwhile;
* ``step_work``: how long each step's work took (from its start to its wait for the next period):
  p50, ``slowdowns`` (steps >= 1.5 ms over the p50 with no context switch) per second of work;
  ``machine`` (``--probe-seconds``, before the flight): the same figures for a fixed piece of numpy
  and Python work every 10 ms in a process of its own (no flightctl, no sockets, no threads), so a
  slowdown the flight shares with the probe is the machine's;
* ``steal_ms``: time the hypervisor ran something else on each virtual CPU during the flight
  (``/proc/stat``, 10 ms resolution; 0 on bare metal);
* ``gc``: collections per generation during the flight (from its first step) and the longest
  pauses; ``frozen_at_start``: objects in the permanent generation when the loop started.

``loop.scheduling`` says how the loop thread ran (``[loop] realtime_priority`` of flight.toml, or
``--realtime-priority``); ``--baseline`` first flies the same soak at normal priority and reports it
beside the result as ``baseline``.

Targets: RSS growth <= 5 MB, 0 missed periods, jitter p99 <= 0.5 ms (``met``; exit status 1 when one
is not).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import socket
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path
from typing import Any

TARGETS = {"rss_growth_mb": 5.0, "missed_periods": 0, "jitter_p99_us": 500.0}
SQUARE = ((1.5, 0.0, 1.0), (1.5, 1.5, 1.0), (0.0, 1.5, 1.2), (0.0, 0.0, 1.0))
HOLD_S = 5.0
LANDING_MARGIN_S = 120.0
"""``fly --max-duration`` is the mission's length plus this much [s] (take-off, landing, slow laps)."""
SOAK_BATTERY = {"battery_start_pct": 100.0, "battery_drain_pct_s": 0.0}
"""The SITL's ``[firmware]`` battery for a soak: full, and not draining, whatever its length."""


def max_flight_s(minutes: float) -> float:
    """The longest a soak of ``minutes`` may fly [s] (its ``fly --max-duration``)."""
    return minutes * 60.0 + LANDING_MARGIN_S


# ---- the SITL's own sitl.toml: the battery of the soak ---------------------------------------------
_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v) if math.isfinite(v) else ("nan" if v != v else ("inf" if v > 0 else "-inf"))
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"no TOML for {type(v).__name__}")


def _toml_key(k: str) -> str:
    return k if _BARE_KEY.match(k) else json.dumps(k, ensure_ascii=False)


def toml_text(data: dict[str, Any]) -> str:
    """``data`` (top-level keys, then tables of values) as TOML text; it reads back equal."""
    head = [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    lines = head + ([""] if head else [])
    for name, table in data.items():
        if isinstance(table, dict):
            lines.append(f"[{_toml_key(name)}]")
            lines += [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in table.items()]
            lines.append("")
    text = "\n".join(lines)
    if tomllib.loads(text) != data:
        raise ValueError("sitl.toml does not read back as written")
    return text


def write_sitl_config(folder: Path) -> tuple[Path, dict[str, Any]]:
    """The SITL's ``sitl.toml`` for the soak, in ``folder``: the file the SITL would read (the user's,
    ``FLIGHTCTL_CONFIG_DIR``, or the shipped one) with its battery set to :data:`SOAK_BATTERY`.
    Returns the file and what ``sitl_battery`` reports: the soak's battery, and the file's own with how
    long it would have let the vehicle fly before the ``low_battery`` failsafe."""
    from flightctl.runtime.flight import read_flight_config
    from sitl.config import config_path, load_sitl_toml
    from sitl.firmware import FirmwareConfig

    source = config_path("sitl.toml")
    data = load_sitl_toml()
    fw_data = dict(data.get("firmware", {}))
    before = FirmwareConfig.from_table(fw_data)
    fw_data.update(SOAK_BATTERY)
    data["firmware"] = fw_data
    path = folder / "sitl.toml"
    path.write_text(f"# bench/soak.py: {source} with the soak's battery ({SOAK_BATTERY})\n" + toml_text(data))
    low = read_flight_config().low_battery_pct
    drain = before.battery_drain_pct_s
    lasts = (before.battery_start_pct - low) / drain if drain > 0 else None
    return path, {**SOAK_BATTERY, "sitl_toml": str(path), "from": str(source),
                  "unchanged": {"battery_start_pct": before.battery_start_pct, "battery_drain_pct_s": drain,
                                "low_battery_s": None if lasts is None else round(max(0.0, lasts), 1)}}


def sitl_argv(at: int, nav: int, seed: int, sitl_toml: Path) -> list[str]:
    """The SITL server's command line for a soak (AR.Drone face on 127.0.0.1, its own ``sitl.toml``)."""
    return [sys.executable, "-m", "sitl.server", "--ardrone", "--host", "127.0.0.1", "--at-port", str(at),
            "--navdata-port", str(nav), "--seed", str(seed), "--sitl", str(sitl_toml)]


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


# ---- slowdowns: work that took longer than it does, with no context switch --------------------------
BIN_MS = 0.05
SLOWDOWN_MS = 1.5
"""A slowdown: a piece of work took >= this much [ms] longer than its median, the thread switching
neither voluntarily nor involuntarily meanwhile (so the time went to nothing this process or the
guest's scheduler did: the hypervisor's other guests, or interrupts)."""


class WorkTimes:
    """Fixed-memory histograms (0.05 ms bins to 50 ms) of how long each piece of work took: all of
    them, and those with no context switch."""

    def __init__(self) -> None:
        self.all = [0] * 1001
        self.quiet = [0] * 1001
        self.total_ms = 0.0

    def add(self, ms: float, switched: bool) -> None:
        i = min(1000, int(ms / BIN_MS))
        self.all[i] += 1
        if not switched:
            self.quiet[i] += 1
        self.total_ms += ms

    def summary(self) -> dict[str, Any]:
        n = sum(self.all)
        if not n:
            return {"count": 0}
        acc, p50 = 0, 0
        for i, c in enumerate(self.all):
            acc += c
            if acc * 2 >= n:
                p50 = i
                break
        first = p50 + int(round(SLOWDOWN_MS / BIN_MS))
        slow = sum(self.quiet[first:])
        longest = max((i for i, c in enumerate(self.quiet) if c), default=0)
        exposure = self.total_ms / 1e3
        return {"count": n, "p50_ms": round(p50 * BIN_MS, 3), "exposure_s": round(exposure, 2),
                "slowdowns": slow, "per_exposure_s": round(slow / exposure, 3) if exposure else None,
                "longest_quiet_ms": round(longest * BIN_MS, 2)}


def machine_probe(seconds: float, work_ms: float) -> dict[str, Any]:
    """The machine alone: every 10 ms a fixed piece of numpy and Python work (about ``work_ms``), in a
    process of its own with one thread and no sockets, under SCHED_FIFO when permitted, like the loop.
    Its slowdowns are what the machine does to any work of that size."""
    import resource

    import numpy as np

    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(20))
        policy = "fifo"
    except (OSError, AttributeError):
        policy = "normal"
    a = np.random.default_rng(0).standard_normal((6, 6))
    x = np.ones(6)

    def unit() -> None:  # a few us: a 6x6 product and some interpreter work, like the estimator
        nonlocal x
        x = a @ x
        x = x / np.linalg.norm(x)
        acc = 0.0
        for i in range(20):
            acc += i * 0.5

    t, n = time.perf_counter(), 0
    while time.perf_counter() - t < 0.2:
        unit()
        n += 1
    per = max(1, int(n / 0.2 * work_ms / 1e3))
    who = resource.RUSAGE_THREAD
    times = WorkTimes()
    t0 = time.monotonic()
    k = 0
    while time.monotonic() < t0 + seconds:
        r0, w0 = resource.getrusage(who), time.perf_counter()
        for _ in range(per):
            unit()
        w1, r1 = time.perf_counter(), resource.getrusage(who)
        times.add((w1 - w0) * 1e3, (r1.ru_nvcsw - r0.ru_nvcsw) + (r1.ru_nivcsw - r0.ru_nivcsw) > 0)
        k += 1
        rem = t0 + k * 0.01 - time.monotonic()
        if rem > 0:
            time.sleep(rem)
    return {"seconds": seconds, "policy": policy, **times.summary()}


# ---- missed periods: a command that went out after its period ended ---------------------------------
class PeriodMisses:
    """Counts the periods a flight missed. A step runs in the period its clock woke it in and must hand
    its command to the link before that period ends; a command handed over later is ``late``. When a
    step (or what it does after sending) runs past the next deadlines, the clock skips those periods:
    no step runs in them at all (``skipped``). Times in seconds of one clock (time.monotonic)."""

    def __init__(self) -> None:
        self.steps = 0
        self.late = 0
        self.skipped = 0
        self.max_late_s = 0.0

    def add(self, sent_at: float | None, period_end: float, skipped: int) -> bool:
        """One step: when its command was sent (None: it sent none), when its period ended, and how many
        periods the clock skipped after it. True when the step missed a period."""
        self.steps += 1
        late = False
        if sent_at is not None and sent_at > period_end:
            late = True
            self.late += 1
            self.max_late_s = max(self.max_late_s, sent_at - period_end)
        self.skipped += max(0, skipped)
        return late or skipped > 0

    @property
    def count(self) -> int:
        return self.late + self.skipped

    def summary(self) -> dict[str, Any]:
        return {"count": self.count, "late_commands": self.late, "skipped_periods": self.skipped,
                "steps": self.steps, "max_late_ms": round(self.max_late_s * 1e3, 3)}


# ---- the fly process ------------------------------------------------------------------------------
def child(diag_path: str, fly_argv: list[str]) -> int:
    """Run ``flightctl fly`` in this process, watching every loop step for overruns, missed periods and
    GC pauses."""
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
    import collections
    import select as select_mod

    import flightctl.links.ardrone as ardrone_mod
    import flightctl.links.base as base_mod
    import flightctl.logs.writer as writer_mod

    def timed(fn: Any, what: str, done: Any) -> Any:
        """``fn`` calling ``done(what, start, end)`` (perf_counter [s]) after each call."""
        def wrapper(*a: Any, **k: Any) -> Any:
            w0 = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                done(what, w0, time.perf_counter())
        return wrapper

    # what the log writer thread was doing (build a step's messages, close a chunk), to tell a step it
    # overlapped; perf_counter intervals, the latest few hundred
    writer_work: collections.deque[tuple[float, float, str]] = collections.deque(maxlen=400)

    def writer_did(what: str, w0: float, w1: float) -> None:
        writer_work.append((w0, w1, what))

    orig_msgs_step, orig_flush = writer_mod.FlightMessages.step, writer_mod.McapLogger._flush
    writer_mod.FlightMessages.step = timed(orig_msgs_step, "step_messages", writer_did)  # type: ignore[method-assign]
    writer_mod.McapLogger._flush = timed(orig_flush, "chunk_flush", writer_did)  # type: ignore[method-assign]
    # the read stage of the AR.Drone link, timed by part: which one a long read spent its time in
    read_parts: dict[str, float] = {}

    def read_did(what: str, w0: float, w1: float) -> None:
        read_parts[what] = read_parts.get(what, 0.0) + (w1 - w0) * 1e3

    tr_cls = ardrone_mod.ArdroneTransport
    parts_orig = {n: getattr(tr_cls, n) for n in ("_tick", "_drain", "_on_navdata", "_events")}
    for n, f in parts_orig.items():
        setattr(tr_cls, n, timed(f, n, read_did))
    orig_select = select_mod.select
    ardrone_mod.select.select = timed(orig_select, "select", read_did)  # type: ignore[attr-defined]
    overruns: list[dict[str, Any]] = []
    missed_steps: list[dict[str, Any]] = []
    causes = {"gc": 0, "preempted": 0, "waited": 0, "stolen": 0, "ran_long": 0}
    missed_causes = dict.fromkeys((*causes, "started_late"), 0)
    misses = PeriodMisses()
    orig = fly_mod.Loop.step
    orig_wait = fly_mod.WallClock.wait_next
    orig_send = base_mod.Transport.send
    who = resource.RUSAGE_THREAD  # the loop thread's own switches, not the log writer's
    at_wait: dict[str, Any] = {}
    sent: dict[str, float] = {}  # when this step's command was handed to the link (time.monotonic)
    work = WorkTimes()  # each step's work: from its start to its wait for the next period

    def send(self: Any, cmd: Any) -> None:  # a send that raises sent nothing: no time recorded
        orig_send(self, cmd)
        sent["at"] = time.monotonic()

    def wait_next(self: Any) -> float:  # the step's work ends where its wait for the next period begins
        at_wait["ru"], at_wait["p"], at_wait["cpu"] = resource.getrusage(who), time.perf_counter(), time.thread_time()
        at_wait["period_end"] = self.t0 + (self.k + 1) * self.period  # the end of the period the step ran in
        k0 = self.k
        late = orig_wait(self)
        at_wait["skipped"] = self.k - k0 - 1  # periods the clock jumped over: no step ran in them
        return late

    def step(self: Any) -> Any:
        # how late this step begins after its period began (a wake-up that came late: the thread was not
        # run; or the previous step's record took the time)
        m0, clk = time.monotonic(), self.clock
        started_late = m0 - (clk.t0 + clk.k * clk.period) if isinstance(clk, fly_mod.WallClock) else 0.0
        if not gc_state["flying"]:
            gc_state["flying"] = 1.0
            gc_state["frozen"] = float(gc.get_freeze_count())
        gc_state["in_step_ms"] = 0.0
        h = getattr(self.transport, "_health", None)  # the AR.Drone link's counters (bench only: no copy)
        nav0 = h.detail.get("navdata_datagrams", 0) if h is not None else 0
        r0, p0, c0 = resource.getrusage(who), time.perf_counter(), time.thread_time()
        at_wait.clear()
        read_parts.clear()
        sent.clear()
        rec = orig(self)
        missed = False
        if at_wait:
            ru = at_wait["ru"]
            work.add((at_wait["p"] - p0) * 1e3, ru.ru_nvcsw != r0.ru_nvcsw or ru.ru_nivcsw != r0.ru_nivcsw)
            if "skipped" in at_wait:  # a wall-clock wait (WallClock.wait_next): the period is known
                missed = misses.add(sent.get("at"), at_wait["period_end"], at_wait["skipped"])
        if (rec.overrun or missed) and at_wait:
            r1, p1, c1 = at_wait["ru"], at_wait["p"], at_wait["cpu"]
            inv, vol = r1.ru_nivcsw - r0.ru_nivcsw, r1.ru_nvcsw - r0.ru_nvcsw
            majflt, minflt = r1.ru_majflt - r0.ru_majflt, r1.ru_minflt - r0.ru_minflt
            wall_ms, cpu_ms = (p1 - p0) * 1e3, (c1 - c0) * 1e3
            # what took the time, from the start of the step to its wait for the next period: a
            # collection; the scheduler (an involuntary switch: another task had the CPU); a wait (a
            # voluntary switch: the GIL, a lock); time the thread neither ran nor gave up its CPU for
            # (no switch, but its CPU time falls short of the wall time: the hypervisor ran another
            # guest on this virtual CPU, or interrupts were served); else the work itself ran long
            cause = ("gc" if gc_state["in_step_ms"] >= 0.5 else "preempted" if inv else "waited" if vol
                     else "stolen" if wall_ms - cpu_ms >= 0.5 else "ran_long")
            if rec.overrun:
                causes[cause] += 1
            sent_at = sent.get("at")
            # a missed period the step did not cause: it began late by more than its own work up to the send
            own_s = sent_at - m0 if sent_at is not None else wall_ms / 1e3
            missed_cause = ("started_late" if started_late >= 0.5e-3 and started_late >= own_s else cause)
            if missed:
                missed_causes[missed_cause] += 1
            if (rec.overrun and len(overruns) < 10) or (missed and len(missed_steps) < 10):
                b = self.budgets
                detail = {
                    "t": round(rec.t, 3), "cause": cause, "stage_overrun": rec.overrun,
                    "missed_period": missed, "missed_cause": missed_cause if missed else None,
                    "sent_after_period_ms": (None if sent_at is None
                                             else round((sent_at - at_wait["period_end"]) * 1e3, 3)),
                    "skipped_periods": at_wait.get("skipped", 0),
                    "started_late_ms": round(started_late * 1e3, 3),
                    "stages_over": [s for s, v in rec.stage_us.items() if v > getattr(b, s)],
                    "stage_us": {s: round(v, 1) for s, v in rec.stage_us.items()},
                    "wall_ms": round(wall_ms, 3), "thread_cpu_ms": round(cpu_ms, 3),
                    "read_parts_ms": {k: round(v, 3) for k, v in read_parts.items()},
                    "solves": [{"loop": x.loop, "status": x.status, "iterations": int(x.iterations),
                                "solve_us": round(float(x.solve_us), 1)}
                               for x in (rec.result.loops if rec.result is not None else ())],
                    "navdata_read": (h.detail.get("navdata_datagrams", 0) - nav0) if h is not None else None,
                    "gc_ms": round(gc_state["in_step_ms"], 3), "involuntary_switches": inv,
                    "voluntary_switches": vol, "page_faults": {"major": majflt, "minor": minflt},
                    "writer_overlap": [{"what": what, "ms": round((b1 - b0) * 1e3, 3),
                                        "from_step_start_ms": round((b0 - p0) * 1e3, 3)}
                                       for b0, b1, what in list(writer_work) if b1 > p0 and b0 < p1]}
                if rec.overrun and len(overruns) < 10:
                    overruns.append(detail)
                if missed and len(missed_steps) < 10:
                    missed_steps.append(detail)
        return rec

    fly_mod.Loop.step = step  # type: ignore[method-assign]
    fly_mod.WallClock.wait_next = wait_next  # type: ignore[method-assign]
    base_mod.Transport.send = send  # type: ignore[method-assign]
    try:
        rc = cli_main(fly_argv)
    finally:
        fly_mod.Loop.step = orig  # type: ignore[method-assign]
        fly_mod.WallClock.wait_next = orig_wait  # type: ignore[method-assign]
        base_mod.Transport.send = orig_send  # type: ignore[method-assign]
        for n, f in parts_orig.items():
            setattr(tr_cls, n, f)
        ardrone_mod.select.select = orig_select  # type: ignore[attr-defined]
        writer_mod.FlightMessages.step = orig_msgs_step  # type: ignore[method-assign]
        writer_mod.McapLogger._flush = orig_flush  # type: ignore[method-assign]
        gc.callbacks.remove(on_gc)
        ru = resource.getrusage(resource.RUSAGE_SELF)
        Path(diag_path).write_text(json.dumps({
            "missed_periods": misses.summary(), "missed_period_causes": missed_causes,
            "missed_steps": missed_steps,
            "overrun_causes": causes, "overrun_steps": overruns, "step_work": work.summary(),
            "gc": {"collections": {f"gen{g}": c for g, c in enumerate(counts)},
                   "longest_pauses_ms": [{"ms": round(ms, 3), "generation": g} for ms, g, _ in pauses[:10]],
                   "frozen_at_start": int(gc_state["frozen"]), "thresholds": list(gc.get_threshold())},
            "involuntary_switches": ru.ru_nivcsw, "voluntary_switches": ru.ru_nvcsw}))
    return rc


def _steal_ms() -> dict[str, float]:
    """Per-CPU steal time [ms] so far (the 8th value of the ``cpuN`` lines of /proc/stat, in USER_HZ)."""
    out: dict[str, float] = {}
    try:
        with open("/proc/stat") as fh:
            for line in fh:
                f = line.split()
                if f and f[0].startswith("cpu") and f[0] != "cpu" and len(f) > 8:
                    out[f[0]] = int(f[8]) * 1000.0 / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError):
        pass
    return out


def _per_minute(samples: list[tuple[float, float]]) -> list[float]:
    out, nxt = [], 0.0
    for t, r in samples:
        if t >= nxt:
            out.append(round(r, 2))
            nxt += 60.0
    return out


# ---- the driver -----------------------------------------------------------------------------------
def fly_argv(at: int, nav: int, mission: Path, minutes: float, fly_json: Path, log: Path | None,
             realtime_priority: int | None = None, cpu: int | None = None) -> list[str]:
    """``flightctl fly``'s arguments for a soak of ``minutes`` against the SITL on ports ``at``/``nav``."""
    argv = ["fly", "--link", f"ardrone://127.0.0.1?at={at}&navdata={nav}", "--mission", str(mission),
            "--max-duration", str(max_flight_s(minutes)), "--json", str(fly_json)]
    argv += ["--log", str(log)] if log is not None else ["--no-log"]
    if realtime_priority is not None:
        argv += ["--realtime-priority", str(realtime_priority)]
    if cpu is not None:
        argv += ["--cpu", str(cpu)]
    return argv


def soak(minutes: float, warmup: float = 20.0, log: bool = True, seed: int = 0,
         realtime_priority: int | None = None, cpu: int | None = None) -> dict[str, Any]:
    work = Path(tempfile.mkdtemp(prefix="flightctl-soak-"))
    mission = work / "soak-square.toml"
    mission.write_text(square_legs(minutes))
    at, nav = _free_port(), _free_port()
    env = dict(os.environ)
    sitl_toml, battery = write_sitl_config(work)
    sitl = subprocess.Popen(sitl_argv(at, nav, seed, sitl_toml),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    fly_json, diag = work / "fly.json", work / "diag.json"
    argv = fly_argv(at, nav, mission, minutes, fly_json, work / "soak.mcap" if log else None,
                    realtime_priority, cpu)
    samples: list[tuple[float, float]] = []
    try:
        time.sleep(0.5)
        t0 = time.monotonic()
        steal0 = _steal_ms()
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
        steal1 = _steal_ms()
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
    missed = dg.get("missed_periods", {})
    out = {
        "minutes": minutes, "log": log, "rc": rc, "final_state": doc.get("final_state"),
        "failsafes": doc.get("failsafes"), "flight_s": doc.get("duration_s"),
        "sitl_battery": battery,
        "rss_mb": {"start": round(start, 2), "end": round(end, 2),
                   "max": round(max((r for _, r in flight), default=float("nan")), 2),
                   "growth": round(end - start, 2)},
        "rss_minutes": _per_minute(samples),
        "loop": {"steps": lp.get("steps"), "overruns": lp.get("overruns"), "missed_reads": lp.get("missed_reads"),
                 "jitter_us": lp.get("jitter_us"), "compute_us": lp.get("compute_us"),
                 "scheduling": lp.get("scheduling")},
        "time_in_state_s": doc.get("time_in_state_s"),
        **dg,
        "steal_ms": {c: round(steal1.get(c, 0.0) - v, 1) for c, v in steal0.items()},
        "load_average": list(os.getloadavg()),
        "cpus": os.cpu_count(),
    }
    jit = (lp.get("jitter_us") or {}).get("p99", float("inf"))
    out["targets"] = TARGETS
    out["met"] = {"rss_growth_mb": out["rss_mb"]["growth"] <= TARGETS["rss_growth_mb"],
                  "missed_periods": missed.get("count") == TARGETS["missed_periods"],
                  "jitter_p99_us": jit <= TARGETS["jitter_p99_us"]}
    return out


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["--child"]:
        return child(argv[1], argv[3:])
    if argv[:1] == ["--probe-child"]:
        sys.stdout.write(json.dumps(machine_probe(float(argv[1]), float(argv[2]))) + "\n")
        return 0
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=30.0, help="flight time [min] (default 30)")
    ap.add_argument("--quick", action="store_true", help="1 minute (smoke run)")
    ap.add_argument("--warmup", type=float, default=20.0, help="RSS baseline this many seconds in [s]")
    ap.add_argument("--no-log", action="store_true", help="fly without the MCAP log")
    ap.add_argument("--realtime-priority", type=int, metavar="N",
                    help="the loop thread's SCHED_FIFO priority (0: normal; default flight.toml's)")
    ap.add_argument("--cpu", type=int, metavar="N", help="run the loop thread (and the log writer) on CPU N")
    ap.add_argument("--baseline", action="store_true",
                    help="first fly the same soak at normal priority, reported beside it as `baseline`")
    ap.add_argument("--probe-seconds", type=float, default=60.0,
                    help="first measure the machine alone for this long [s] (`machine`; 0: skip)")
    ap.add_argument("--json", metavar="FILE|-", default="-")
    args = ap.parse_args(argv)
    minutes = 1.0 if args.quick else args.minutes
    warmup = min(args.warmup, minutes * 60.0 / 3)
    machine = None
    if args.probe_seconds > 0:
        probe = subprocess.run([sys.executable, __file__, "--probe-child", str(args.probe_seconds), "1.0"],
                               capture_output=True, text=True, check=True, timeout=args.probe_seconds + 60)
        machine = json.loads(probe.stdout)
    base = soak(minutes, warmup=warmup, log=not args.no_log, realtime_priority=0) if args.baseline else None
    out = soak(minutes, warmup=warmup, log=not args.no_log, realtime_priority=args.realtime_priority, cpu=args.cpu)
    if base is not None:
        out["baseline"] = base
    if machine is not None:
        out["machine"] = machine
    text = json.dumps(out, indent=1)
    if args.json == "-":
        sys.stdout.write(text + "\n")
    else:
        Path(args.json).write_text(text + "\n")
    return 0 if all(out["met"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
