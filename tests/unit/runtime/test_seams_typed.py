"""The seams between the loop and what follows or drives it are declared, so mypy checks them: the
loop's supervisor, what the log writer and the live view follow of the loop, what the ground-station
bridge needs of the autopilot and the loop. A caller handing over the wrong object is a type error."""

from __future__ import annotations

import re
import textwrap
from pathlib import Path

import pytest

api = pytest.importorskip("mypy.api")

ROOT = Path(__file__).resolve().parents[3]

WRONG = textwrap.dedent('''
    from flightctl.control.hybrid import Autopilot
    from flightctl.gcs.bridge import GcsBridge
    from flightctl.links.base import Transport
    from flightctl.logs.live import LivePublisher
    from flightctl.logs.writer import McapLogger
    from flightctl.reference import Reference
    from flightctl.runtime.clock import Clock
    from flightctl.runtime.flight import FlightSupervisor
    from flightctl.runtime.loop import Loop


    class NoState:
        def attach(self, loop: Loop) -> None: ...


    def wrong(tr: Transport, ap: Autopilot, clk: Clock, ref: Reference, sup: FlightSupervisor,
              loop: Loop, lg: McapLogger, pub: LivePublisher) -> None:
        Loop(tr, ap, clk, ref, supervisor=NoState())  # SUPERVISOR
        lg.attach(object())  # WRITER
        pub.attach(ap)  # LIVE
        GcsBridge("udpin:127.0.0.1:0", sup, object(), loop)  # BRIDGE_AUTOPILOT
        GcsBridge("udpin:127.0.0.1:0", sup, ap, object())  # BRIDGE_LOOP


    def right(tr: Transport, ap: Autopilot, clk: Clock, ref: Reference, sup: FlightSupervisor,
              loop: Loop, lg: McapLogger, pub: LivePublisher) -> None:
        lp = Loop(tr, ap, clk, ref, supervisor=sup)
        lg.attach(lp)
        pub.attach(lp)
        GcsBridge("udpin:127.0.0.1:0", sup, ap, lp)
''')


def test_mypy_rejects_the_wrong_object_at_each_seam_and_accepts_the_real_ones(tmp_path: Path) -> None:
    src = tmp_path / "seams.py"
    src.write_text(WRONG)
    out, err, _ = api.run(["--config-file", str(ROOT / "pyproject.toml"), "--cache-dir", str(tmp_path / "cache"),
                           "--no-incremental", "--follow-imports", "silent", str(src)])
    lines = WRONG.splitlines()
    errors = {}
    for m in re.finditer(r"seams\.py:(\d+): error: (.*)", out):
        errors.setdefault(int(m.group(1)), []).append(m.group(2))
    marked = {tag: i + 1 for i, line in enumerate(lines) for tag in re.findall(r"# ([A-Z_]+)$", line)}
    assert set(marked) == {"SUPERVISOR", "WRITER", "LIVE", "BRIDGE_AUTOPILOT", "BRIDGE_LOOP"}
    missing = [tag for tag, n in marked.items() if n not in errors]
    assert not missing, f"mypy accepts the wrong object at {missing}:\n{out}{err}"
    stray = {n: e for n, e in errors.items() if n not in marked.values()}
    assert not stray, f"mypy rejects the real objects: {stray}"
