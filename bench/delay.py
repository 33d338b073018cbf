"""Navdata mode and delay compensation over ``ardrone://`` against the SITL drone (real time, JSON).

Each flight is the square mission (configs/missions/square.toml) at the 100 Hz loop, the real driver
against :class:`sitl.server.ArdroneServer` on 127.0.0.1, with the link impaired in both directions
(``delay=..ms``). Tracking is judged against the SITL's truth, not the estimate:

* ``rmse`` [m]: reference minus true position during MISSION (the ``metrics`` of ``fly``, whose
  trace takes the link's truth when it has one), per axis and the horizontal norm ``xy``;
* ``est_rmse`` [m]: estimated minus true position at the same step (the compensated estimate is
  the state when this step's command lands, so under delay it leads the truth by the uplink delay);
* ``est_lead_rmse`` [m]: estimated position minus the true one one uplink delay later, when the
  step's command starts to act: the error of the state the controller acts on;
* ``overshoot_pct``: the largest overshoot of a leg's step, per axis.

    python bench/delay.py --mode [--seeds 1 2 3]        # navdata demo (15 Hz) vs full (200 Hz)
    python bench/delay.py --delay [--delays 0 20 80]    # compensation on vs off per delay

Compensation "off" is the link's ``link_delay_ms = "off"``: the states carry no delay, so the
estimator has nothing to predict over (the same as ``[estimator] delay_compensation = false``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from flightctl.config import configs_dir
from flightctl.fly import run_fly
from flightctl.links.ardrone import ArdroneTransport, load_vehicle
from flightctl.logs.review import read_log
from flightctl.messages import Truth
from sitl.server import ArdroneServer


class _TruthArdrone(ArdroneTransport):
    """The AR.Drone driver whose ``truth()`` is the SITL server's (for judging only)."""

    def __init__(self, uri: str, server: ArdroneServer, **options: Any) -> None:
        super().__init__(uri, **options)
        self._server = server

    def truth(self) -> Truth | None:
        return self._server.truth()


def fly_once(seed: int, *, demo: bool, delay_ms: float, compensate: bool, jitter_ms: float = 0.0) -> dict[str, Any]:
    impair = f"delay={delay_ms:g}ms" + (f",jitter={jitter_ms:g}ms" if jitter_ms else "") if delay_ms else None
    srv = ArdroneServer(host="127.0.0.1", at_port=0, navdata_port=0, seed=seed, impair=impair)
    srv.start()
    try:
        vehicle = load_vehicle()
        vehicle["navdata_demo"] = demo
        vehicle["link_delay_ms"] = "auto" if compensate else "off"
        uri = f"ardrone://127.0.0.1?at={srv.at_address[1]}&navdata={srv.navdata_address[1]}"
        link = _TruthArdrone(uri, srv, vehicle=vehicle)
        with tempfile.TemporaryDirectory() as tmp:
            log = Path(tmp) / "f.mcap"
            doc = run_fly(link, configs_dir() / "missions" / "square.toml", install_signals=False,
                          max_duration=60.0, log=log)
            est, tru = [], []
            for d in read_log(log).messages.get("/state", []):
                if d.get("flight_state") != "MISSION" or d.get("truth") is None:
                    continue
                est.append(_xyz(d["estimate"]))
                tru.append(_xyz(d["truth"]["position"]))
        delay_est = link.link_delay
    finally:
        srv.stop(timeout=3)
    rm = doc["metrics"]["rmse"]
    e, tr = np.array(est).reshape(-1, 3), np.array(tru).reshape(-1, 3)
    ok = np.all(np.isfinite(e), axis=1)
    e, tr = e[ok], tr[ok]
    lead = int(round(delay_ms / 10.0))  # the uplink delay in loop periods (100 Hz)
    ahead = e[: len(e) - lead] - tr[lead:] if len(e) > lead else np.zeros((0, 3))
    est_rmse = {ax: _rms(e[:, i] - tr[:, i]) for i, ax in enumerate("xyz")}
    lead_rmse = {ax: _rms(ahead[:, i]) for i, ax in enumerate("xyz")}
    over = doc["metrics"].get("overshoot_pct", {})
    return {
        "seed": seed, "navdata": "demo" if demo else "full", "delay_ms": delay_ms, "compensation": compensate,
        "final_state": doc["final_state"], "failsafes": doc["failsafes"],
        "rmse": {**{k: round(v, 4) for k, v in rm.items()}, "xy": round(math.hypot(rm["x"], rm["y"]), 4)},
        "est_rmse": {k: round(v, 4) for k, v in est_rmse.items()},
        "est_lead_rmse": {k: round(v, 4) for k, v in lead_rmse.items()},
        "overshoot_pct": {k: round(float(v), 1) for k, v in over.items()},
        "link_delay_estimate_ms": round(delay_est * 1000.0, 1),
    }


def _xyz(v: Any) -> list[float]:
    vals = [v[k] for k in ("x", "y", "z")] if isinstance(v, dict) else list(v)
    return [math.nan if a is None else float(a) for a in vals]


def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(a * a))) if a.size else float("nan")


def _mean(rows: list[dict[str, Any]], key: str, ax: str) -> float:
    return round(float(np.mean([r[key][ax] for r in rows])), 4)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mode", action="store_true", help="navdata demo vs full (no delay)")
    p.add_argument("--delay", action="store_true", help="compensation on vs off per delay (full navdata)")
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    p.add_argument("--delays", type=float, nargs="+", default=[0.0, 20.0, 80.0])
    p.add_argument("--navdata", choices=("full", "demo"), default="full", help="mode for --delay")
    p.add_argument("--out", default="-")
    a = p.parse_args(argv)
    rows: list[dict[str, Any]] = []
    cells: list[tuple[bool, float, bool]] = []
    if a.mode:
        cells += [(True, 0.0, True), (False, 0.0, True)]
    if a.delay:
        cells += [(a.navdata == "demo", d, c) for d in a.delays for c in (False, True)]
    summary = []
    for demo, delay, comp in cells:
        group = []
        for seed in a.seeds:
            t0 = time.monotonic()
            r = fly_once(seed, demo=demo, delay_ms=delay, compensate=comp)
            print(f"{r['navdata']} delay={delay:g}ms comp={comp} seed={seed}: {r['final_state']} rmse={r['rmse']} "
                  f"est={r['est_rmse']} lead={r['est_lead_rmse']} over={r['overshoot_pct']} "
                  f"delay_est={r['link_delay_estimate_ms']}ms ({time.monotonic() - t0:.0f} s)",
                  file=sys.stderr, flush=True)
            group.append(r)
        rows += group
        summary.append({"navdata": group[0]["navdata"], "delay_ms": delay, "compensation": comp,
                        "landed": sum(r["final_state"] == "LANDED" for r in group), "flights": len(group),
                        "rmse": {ax: _mean(group, "rmse", ax) for ax in ("x", "y", "z", "xy")},
                        "est_rmse": {ax: _mean(group, "est_rmse", ax) for ax in "xyz"},
                        "est_lead_rmse": {ax: _mean(group, "est_lead_rmse", ax) for ax in "xyz"},
                        "overshoot_pct": {ax: _mean(group, "overshoot_pct", ax) for ax in "xyz"}})
    out = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
           "command": "python bench/delay.py " + " ".join(argv if argv is not None else sys.argv[1:]),
           "summary": summary, "flights": rows}
    text = json.dumps(out, indent=1)
    if a.out == "-":
        print(text)
    else:
        Path(a.out).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
