"""The square mission over a bad Wi-Fi link: ``ardrone://`` against the SITL drone, impaired (real time, JSON).

Each flight is the square mission (the shipped `square` mission: four 1.5 m legs, 5 s each, about
26 s from take-off to touch-down) at the 100 Hz loop: the real driver against
:class:`sitl.server.ArdroneServer` on 127.0.0.1, with the link impaired in both directions
(``--impair`` of ``flightctl sitl``, seeded), and the SITL's truth log beside the flight log. The
grid is loss {0, 10, 30 %} x delay {0, 20, 80 ms} x jitter {0, 10 ms} x outages {none, 0.3 s every
5 s}, 3 seeds each (108 flights). Per cell:

* ``took_off``: flights whose take-off reached the air (TAKING_OFF -> HOVERING);
* ``final_states``, ``failsafes``: counts over the flights (failsafe kinds as the fly JSON names them);
* ``true_rmse`` [m]: the reference minus the SITL's true position during MISSION (``truth_metrics``
  of ``log summary --truth``), mean and worst over the seeds, per axis;
* ``estimate_error`` [m]: the estimate minus the truth, mean ``rmse`` per axis;
* ``at_rejected``: AT commands the drone dropped as stale (an older sequence number than one seen);
* ``overruns``: loop periods that ran late (the machine, not the link: check them before trusting a cell).

The summary checks the two targets: at 10 % loss, 20 +- 10 ms and 0.3 s outages every 5 s, every
take-off succeeds, every flight lands, no failsafe that lands fires, and the true RMSE of each axis
stays within 1.5x the clean cell's + 5 cm; at 30 % loss and 80 ms delay, every flight lands and
every failsafe taken is one of the failsafe table in the README.

    python bench/wifi.py --jobs 2 --out wifi.json     # the grid, two flights at a time
    python bench/wifi.py --quick                      # the clean cell and the two target cells, seed 1
    python bench/wifi.py --table wifi.json            # the markdown table of a result

``--flights F.jsonl`` appends each flight as it ends and skips the flights already in it, so an
interrupted grid resumes. ``--keep DIR`` keeps the flight and truth logs of every flight that took a
failsafe or did not land (read them with ``flightctl log summary F --truth T``).
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import re
import shutil
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

MISSION = "square.toml"
LOSS = (0.0, 0.1, 0.3)
DELAY_MS = (0.0, 20.0, 80.0)
JITTER_MS = (0.0, 10.0)
OUTAGE = ("", "0.3s/5s")
SEEDS = (1, 2, 3)
AXES = ("x", "y", "z")


@dataclass(frozen=True)
class Cell:
    """One impairment of the grid (both directions)."""

    loss: float
    delay_ms: float
    jitter_ms: float
    outage: str  # "" = none, else the ``outage=`` value of the spec

    def spec(self) -> str | None:
        parts = []
        if self.loss:
            parts.append(f"loss={self.loss:g}")
        if self.delay_ms:
            parts.append(f"delay={self.delay_ms:g}ms")
        if self.jitter_ms:
            parts.append(f"jitter={self.jitter_ms:g}ms")
        if self.outage:
            parts.append(f"outage={self.outage}")
        return ",".join(parts) or None

    def name(self) -> str:
        return self.spec() or "clean"


CLEAN = Cell(0.0, 0.0, 0.0, "")
TARGET_WIFI = Cell(0.1, 20.0, 10.0, "0.3s/5s")
"""The first target: 10 % loss, 20 +- 10 ms delay, 0.3 s outages every 5 s."""


def grid() -> list[Cell]:
    return [Cell(lo, d, j, o) for lo in LOSS for d in DELAY_MS for j in JITTER_MS for o in OUTAGE]


def is_bad_link(c: Cell) -> bool:
    """The second target's cells: 30 % loss and 80 ms delay (any jitter, any outages)."""
    return c.loss == 0.3 and c.delay_ms == 80.0


def land_failsafes() -> frozenset[str]:
    """The failsafe kinds whose action is to land (from the supervisor's transition table)."""
    from flightctl.runtime.flight import TRANSITIONS, Do

    return frozenset(t.failsafe for t in TRANSITIONS if t.failsafe and t.do == Do.LAND)


def documented_failsafes(readme: Path | None = None) -> frozenset[str]:
    """The kinds in the README's failsafe table ("recorded as" column)."""
    path = readme or Path(__file__).resolve().parents[1] / "README.md"
    text = path.read_text()
    start = text.index("### Failsafes")
    block = text[start:text.index("\n\n", text.index("| trigger", start))]
    kinds: set[str] = set()
    for row in block.splitlines()[2:]:
        cols = [c.strip() for c in row.strip().strip("|").split("|")]
        kinds.update(re.findall(r"`([a-z_]+)`", cols[-1]))
    return frozenset(kinds)


def fly_one(cell: Cell, seed: int, max_duration: float = 90.0, keep: str | None = None) -> dict[str, Any]:
    """One flight of the square mission over ``cell``'s link; the row of the JSON's ``flights``.

    ``keep``: a folder where the flight and truth logs of a flight that took a failsafe or did not
    land are copied (``<cell>-s<seed>.flight.mcap``, ``.truth.mcap``), for ``flightctl log``."""
    from flightctl.config import configs_dir
    from flightctl.fly import run_fly
    from flightctl.logs.review import summary
    from sitl.server import ArdroneServer

    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="wifibench-") as tmp:
        truth, flight = Path(tmp) / "truth.mcap", Path(tmp) / "flight.mcap"
        srv = ArdroneServer(host="127.0.0.1", at_port=0, navdata_port=0, seed=seed,
                            impair=cell.spec(), impair_seed=seed, truth_log=truth)
        srv.start()
        try:
            uri = f"ardrone://127.0.0.1?at={srv.at_address[1]}&navdata={srv.navdata_address[1]}"
            doc = run_fly(uri, configs_dir() / "missions" / MISSION, install_signals=False,
                          max_duration=max_duration, log=flight)
        finally:
            srv.stop(timeout=3)
        stats = srv.stats
        imp = srv.impairment_stats()
        rev = summary(flight, truth=truth)
        if keep is not None and (doc["failsafes"] or doc["final_state"] != "LANDED"):
            dest = Path(keep)
            dest.mkdir(parents=True, exist_ok=True)
            stem = re.sub(r"[^A-Za-z0-9.=_-]+", "_", cell.name()) + f"-s{seed}"
            shutil.copyfile(flight, dest / f"{stem}.flight.mcap")
            shutil.copyfile(truth, dest / f"{stem}.truth.mcap")
    events = [e for e in doc.get("events", []) if e.get("kind") != "setpoint"]
    took_off = any(e.get("kind") == "state" and str(e.get("detail", "")).startswith("TAKING_OFF -> HOVERING")
                   for e in events)
    tm = rev.get("truth_metrics", {}).get("rmse", {})
    ee = rev.get("estimate_error", {}).get("rmse", {})
    return {
        **asdict(cell), "cell": cell.name(), "seed": seed,
        "took_off": took_off, "final_state": doc["final_state"], "failsafes": list(doc["failsafes"]),
        "true_rmse": {ax: _r(tm.get(ax)) for ax in AXES},
        "estimate_error": {ax: _r(ee.get(ax)) for ax in AXES},
        "at_rejected": int(stats.get("at_rejected", 0)), "at_commands": int(stats.get("at_commands", 0)),
        "impairment": _impairment(imp),
        "overruns": int(doc["loop"]["overruns"]), "steps": int(doc["loop"]["steps"]),
        "duration_s": doc.get("duration_s"), "wall_s": round(time.monotonic() - t0, 1),
        "link_health": doc.get("link_health"), "time_in_state_s": doc.get("time_in_state_s"),
        "events": events,
    }


def _impairment(imp: dict[str, Any] | None) -> dict[str, Any] | None:
    """What the link did, per direction (``up``: AT commands, ``down``: navdata), and the outages."""
    if imp is None:
        return None
    keys = ("submitted", "lost", "lost_outage", "reordered", "duplicated")
    return {d: {k: imp[d][k] for k in keys} for d in ("up", "down")} | {"outages": imp["outages"]}


def _r(v: Any) -> float | None:
    return None if v is None or not math.isfinite(float(v)) else round(float(v), 4)


def _mean(vals: Iterable[float | None]) -> float | None:
    xs = [v for v in vals if v is not None]
    return round(sum(xs) / len(xs), 4) if xs else None


def _max(vals: Iterable[float | None]) -> float | None:
    xs = [v for v in vals if v is not None]
    return round(max(xs), 4) if xs else None


def cell_summary(cell: Cell, rows: list[dict[str, Any]]) -> dict[str, Any]:
    return {
        **asdict(cell), "cell": cell.name(), "flights": len(rows), "seeds": sorted(r["seed"] for r in rows),
        "took_off": sum(r["took_off"] for r in rows),
        "takeoff_rate": round(sum(r["took_off"] for r in rows) / len(rows), 3) if rows else None,
        "final_states": dict(Counter(r["final_state"] for r in rows)),
        "failsafes": dict(Counter(k for r in rows for k in r["failsafes"])),
        "true_rmse": {ax: _mean(r["true_rmse"][ax] for r in rows) for ax in AXES},
        "true_rmse_max": {ax: _max(r["true_rmse"][ax] for r in rows) for ax in AXES},
        "estimate_error": {ax: _mean(r["estimate_error"][ax] for r in rows) for ax in AXES},
        "at_rejected": sum(r["at_rejected"] for r in rows), "at_commands": sum(r["at_commands"] for r in rows),
        "overruns": sum(r["overruns"] for r in rows), "overruns_max": max((r["overruns"] for r in rows), default=0),
        "steps": sum(r["steps"] for r in rows),
    }


def check_targets(cells: dict[str, dict[str, Any]], flights: list[dict[str, Any]]) -> dict[str, Any]:
    """The two targets, each with ``ok`` (None when its cells were not flown) and what failed."""
    landers, documented = land_failsafes(), documented_failsafes()
    out: dict[str, Any] = {}
    wifi = [f for f in flights if f["cell"] == TARGET_WIFI.name()]
    clean = cells.get(CLEAN.name())
    if wifi:
        why: list[str] = []
        for f in wifi:
            tag = f"seed {f['seed']}"
            if not f["took_off"]:
                why.append(f"{tag}: take-off did not reach the air")
            if f["final_state"] != "LANDED":
                why.append(f"{tag}: ended {f['final_state']}")
            why += [f"{tag}: land failsafe {k}" for k in f["failsafes"] if k in landers]
        bound: dict[str, float | None] = {}
        if clean is not None:
            got = cells[TARGET_WIFI.name()]["true_rmse"]
            for ax in AXES:
                ref = clean["true_rmse"][ax]
                bound[ax] = None if ref is None else round(1.5 * ref + 0.05, 4)
                if ref is None or got[ax] is None or got[ax] > 1.5 * ref + 0.05:
                    why.append(f"true RMSE {ax} {got[ax]} m > 1.5 x clean {ref} m + 0.05 m")
        else:
            why.append("no clean cell to compare the true RMSE with")
        out["wifi_10pct_20ms_outages"] = {"cell": TARGET_WIFI.name(), "flights": len(wifi), "ok": not why,
                                          "rmse_bound": bound, "failed": why}
    else:
        out["wifi_10pct_20ms_outages"] = {"cell": TARGET_WIFI.name(), "flights": 0, "ok": None, "failed": []}
    bad = [f for f in flights if f["loss"] == 0.3 and f["delay_ms"] == 80.0]
    why = []
    for f in bad:
        tag = f"{f['cell']} seed {f['seed']}"
        if f["final_state"] != "LANDED":
            why.append(f"{tag}: ended {f['final_state']}")
        why += [f"{tag}: undocumented failsafe {k}" for k in f["failsafes"] if k not in documented]
    out["loss30_delay80"] = {"cells": sorted({f["cell"] for f in bad}), "flights": len(bad),
                             "ok": (not why) if bad else None,
                             "failsafes": dict(Counter(k for f in bad for k in f["failsafes"])), "failed": why}
    return out


def build(flights: list[dict[str, Any]], command: str, started: str, jobs: int) -> dict[str, Any]:
    order = {c.name(): i for i, c in enumerate(grid())}
    by_cell: dict[str, list[dict[str, Any]]] = {}
    for f in flights:
        by_cell.setdefault(f["cell"], []).append(f)
    cells = {}
    for name in sorted(by_cell, key=lambda n: order.get(n, len(order))):
        rows = sorted(by_cell[name], key=lambda r: r["seed"])
        r0 = rows[0]
        cells[name] = cell_summary(Cell(r0["loss"], r0["delay_ms"], r0["jitter_ms"], r0["outage"]), rows)
    n = len(flights)
    summary = {
        "flights": n, "cells": len(cells),
        "took_off": sum(f["took_off"] for f in flights),
        "final_states": dict(Counter(f["final_state"] for f in flights)),
        "failsafes": dict(Counter(k for f in flights for k in f["failsafes"])),
        "overruns": sum(f["overruns"] for f in flights), "steps": sum(f["steps"] for f in flights),
        "flights_with_overruns": sum(f["overruns"] > 0 for f in flights),
        "targets": check_targets(cells, flights),
    }
    return {"date": started, "command": command, "mission": MISSION, "jobs": jobs,
            "summary": summary, "cells": list(cells.values()), "flights": sorted(
                flights, key=lambda f: (order.get(f["cell"], len(order)), f["seed"]))}


def _outage(spec: str) -> str:
    """``"0.3s/5s"`` -> ``"0.3 s every 5 s"``; ``""`` -> ``"none"``."""
    m = re.fullmatch(r"([0-9.]+)s/([0-9.]+)s", spec)
    return "none" if not spec else f"{m.group(1)} s every {m.group(2)} s" if m else spec


def _fmt(v: float | None, scale: float = 100.0) -> str:
    return "–" if v is None else f"{v * scale:.1f}"


def table(doc: dict[str, Any]) -> str:
    """The markdown table of a result: one row per cell (RMSE and errors in cm)."""
    head = ("| loss | delay | jitter | outages | took off | final | failsafes | true RMSE x / y / z [cm] "
            "| estimate error x / y / z [cm] | stale AT | overruns |\n|" + "---|" * 11)
    lines = [head]
    for c in doc["cells"]:
        fs = ", ".join(f"{k} x{n}" for k, n in sorted(c["failsafes"].items())) or "–"
        final = ", ".join(f"{k} {n}" for k, n in sorted(c["final_states"].items()))
        rm = " / ".join(_fmt(c["true_rmse"][ax]) for ax in AXES)
        ee = " / ".join(_fmt(c["estimate_error"][ax]) for ax in AXES)
        lines.append(f"| {c['loss'] * 100:g} % | {c['delay_ms']:g} ms | {c['jitter_ms']:g} ms "
                     f"| {_outage(c['outage'])} "
                     f"| {c['took_off']}/{c['flights']} | {final} | {fs} | {rm} | {ee} "
                     f"| {c['at_rejected']} / {c['at_commands']} | {c['overruns']} |")
    tg = doc["summary"]["targets"]
    for key, t in tg.items():
        verdict = {True: "met", False: "NOT met", None: "not flown"}[t["ok"]]
        extra = f" ({'; '.join(t['failed'])})" if t["failed"] else ""
        lines.append(f"\nTarget `{key}`: {verdict} over {t['flights']} flights{extra}.")
    return "\n".join(lines)


def _key(cell: str, seed: int) -> tuple[str, int]:
    return cell, seed


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    p.add_argument("--quick", action="store_true", help="the clean cell and the two target cells, seed 1")
    p.add_argument("--seeds", type=int, nargs="+", default=None)
    p.add_argument("--cell", action="append", default=[], metavar="SPEC",
                   help="fly only these cells (their names, e.g. clean or loss=0.1,delay=20ms,...)")
    p.add_argument("--jobs", type=int, default=1, help="flights at a time, each in its own process")
    p.add_argument("--flights", default=None, metavar="F.jsonl", help="append each flight; skip those in it")
    p.add_argument("--keep", default=None, metavar="DIR", help="keep the logs of flights with a failsafe")
    p.add_argument("--out", default="-")
    p.add_argument("--table", default=None, metavar="RESULT.json", help="print the markdown table of a result")
    a = p.parse_args(argv)
    if a.table:
        print(table(json.loads(Path(a.table).read_text())))
        return 0
    if a.quick:
        cells = [CLEAN, TARGET_WIFI, Cell(0.3, 80.0, 0.0, "")]
        seeds = a.seeds or [1]
    else:
        cells = grid()
        seeds = a.seeds or list(SEEDS)
    if a.cell:
        known = {c.name(): c for c in grid() + cells}
        cells = [known[n] for n in a.cell]
    started = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    command = "python bench/wifi.py " + " ".join(argv if argv is not None else sys.argv[1:])
    done: dict[tuple[str, int], dict[str, Any]] = {}
    sink = None
    if a.flights:
        fp = Path(a.flights)
        if fp.exists():
            for line in fp.read_text().splitlines():
                if line.strip():
                    r = json.loads(line)
                    done[_key(r["cell"], r["seed"])] = r
        sink = fp.open("a")
    todo = [(c, s) for c in cells for s in seeds if _key(c.name(), s) not in done]
    wanted = {_key(c.name(), s) for c in cells for s in seeds}
    t0 = time.monotonic()

    def record(r: dict[str, Any]) -> None:
        done[_key(r["cell"], r["seed"])] = r
        if sink is not None:
            sink.write(json.dumps(r) + "\n")
            sink.flush()
        print(f"[{len(done)}/{len(wanted)} {time.monotonic() - t0:.0f} s] {r['cell']} seed {r['seed']}: "
              f"took_off={r['took_off']} {r['final_state']} failsafes={r['failsafes']} rmse={r['true_rmse']} "
              f"est={r['estimate_error']} stale={r['at_rejected']} overruns={r['overruns']} ({r['wall_s']} s)",
              file=sys.stderr, flush=True)

    try:
        if a.jobs <= 1:
            for c, s in todo:
                record(fly_one(c, s, keep=a.keep))
        else:
            ctx = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(max_workers=a.jobs, mp_context=ctx, max_tasks_per_child=1) as pool:
                futs = [pool.submit(fly_one, c, s, keep=a.keep) for c, s in todo]
                for fut in as_completed(futs):
                    record(fut.result())
    finally:
        if sink is not None:
            sink.close()
    doc = build([r for k, r in done.items() if k in wanted], command, started, a.jobs)
    text = json.dumps(doc, indent=1)
    if a.out == "-":
        print(text)
    else:
        Path(a.out).write_text(text + "\n")
        print(table(doc), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
