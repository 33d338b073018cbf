"""The loop's step time with and without the live Foxglove view, in one run; prints JSON.

One run of the hover scenario paced to the wall clock (``sim --realtime``: the loop sleeps between periods,
as in ``fly``) with a :class:`~flightctl.logs.live.LivePublisher` that a viewer (a separate process speaking
the Foxglove WebSocket protocol, subscribed to every channel) reads. The loop feeds the publisher in every
other block of 50 steps, so the load of the machine falls on both sides alike.

Step time = read + estimate + control + send [us] of each loop step, plus the ``on_step`` call of the
publisher (its whole cost on the loop's thread). Target: the p99 rises by at most 50 us. On a machine
that other work keeps busy the p99 is set by preemption; the JSON gives the load average beside it.
``--quick`` for a short run, ``--json F`` to write the document to a file as well.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from flightctl.metrics import percentile_summary

TARGET_P99_RISE_US = 50.0


def _pct(a: list[float]) -> dict[str, float]:
    return percentile_summary(a, (50, 90, 99), mean=True)


def viewer(url: str, seconds: float) -> None:
    """A viewer: subscribe to every advertised channel and read (and decode the header of) every frame."""
    import websockets

    async def main() -> None:
        async with websockets.connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None) as ws:
            chans: list[int] = []
            end = time.monotonic() + seconds
            frames = 0
            subscribed = False
            while time.monotonic() < end:
                try:
                    data = await asyncio.wait_for(ws.recv(), 0.5)
                except TimeoutError:
                    continue
                except websockets.exceptions.ConnectionClosed:
                    break
                if isinstance(data, str):
                    msg = json.loads(data)
                    if msg.get("op") == "advertise":
                        chans += [c["id"] for c in msg["channels"]]
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                            {"id": i, "channelId": c} for i, c in enumerate(chans)]}))
                        subscribed = True
                elif subscribed and data[0] == 1:
                    frames += 1
            print(json.dumps({"frames": frames}))

    asyncio.run(main())


def measure(duration: float, block: int = 50, viewer_nice: int = 0) -> dict[str, Any]:
    """One realtime hover run with the publisher serving a viewer; the loop feeds the publisher in every
    other block of ``block`` steps. The first step of each block is left out (its stages ran while the
    publisher was still busy with the previous block, or idle)."""
    from flightctl.logs.live import LivePublisher
    from flightctl.sim import run_sim

    pub = LivePublisher("127.0.0.1:0", period_s=0.01)
    proc = subprocess.Popen([sys.executable, __file__, "--viewer", pub.url, str(duration + 20.0)],
                            stdout=subprocess.PIPE, text=True,
                            preexec_fn=(lambda: os.nice(viewer_nice)) if viewer_nice else None)
    deadline = time.monotonic() + 15.0
    while pub.server.listener.subscriptions < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    step_us: dict[str, list[float]] = {"off": [], "on": []}
    on_step_us: list[float] = []
    k = [0]

    def cb(rec: Any) -> None:
        i = k[0]
        k[0] += 1
        on = (i // block) % 2 == 1
        a = time.perf_counter()
        if on:
            pub.on_step(rec)
        b = time.perf_counter()
        if i % block:
            step_us["on" if on else "off"].append(sum(rec.stage_us.values()) + (b - a) * 1e6)
            if on:
                on_step_us.append((b - a) * 1e6)

    try:
        run_sim("hover", duration=duration, on_step=cb, realtime=True)
    finally:
        health = pub.close()
        try:
            stdout, _ = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            stdout, _ = proc.communicate(timeout=5)
    lines = (stdout or "").strip().splitlines()
    return {"step_us": step_us, "on_step_us": on_step_us, "health": health,
            "viewer": json.loads(lines[-1]) if lines else None}


def run(quick: bool = False) -> dict[str, Any]:
    duration = 20.0 if quick else 60.0
    block = 50
    load0 = os.getloadavg()[0]
    m = measure(duration, block)
    off, on = _pct(m["step_us"]["off"]), _pct(m["step_us"]["on"])
    rise = on["p99"] - off["p99"]
    return {
        "bench": "foxglove_overhead",
        "setting": f"hover, realtime at 100 Hz for {duration:g} s, a viewer subscribed to every channel; the "
                   f"publisher fed in every other block of {block} steps",
        "without": {"step_us": off, "steps": len(m["step_us"]["off"])},
        "with": {"step_us": on, "on_step_us": _pct(m["on_step_us"]), "steps": len(m["step_us"]["on"])},
        "p99_rise_us": rise,
        "target_p99_rise_us": TARGET_P99_RISE_US,
        "pass": rise <= TARGET_P99_RISE_US,
        "load_average_1m": [round(load0, 2), round(os.getloadavg()[0], 2)],  # before, after (2 cores?)
        "cpus": os.cpu_count(),
        "live": m["health"],
        "viewer": m["viewer"],
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--json", metavar="F")
    p.add_argument("--viewer", nargs=2, metavar=("URL", "SECONDS"), help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.viewer:
        viewer(args.viewer[0], float(args.viewer[1]))
        return 0
    doc = run(quick=args.quick)
    text = json.dumps(doc, indent=2)
    print(text)
    if args.json:
        Path(args.json).write_text(text + "\n")
    return 0 if doc["pass"] else 1


if __name__ == "__main__":
    sys.exit(main())
