"""The truth log's ``/truth`` ``phase`` and ``motors``: the phases are the emulated firmware's, every record
validates against the channel's schema, and ``motors`` is what the server says (None when not told)."""

from __future__ import annotations

from pathlib import Path

import jsonschema
import pytest

from flightctl.logs.review import read_truth
from sitl.firmware import Phase
from sitl.truthlog import CHANNELS, PHASES, TruthLogger


class _State:
    position = (0.0, 0.0, 1.0)
    velocity = (0.0, 0.0, 0.0)
    attitude = (0.0, 0.0, 0.0)


class _Cmd:
    theta_in = phi_in = v_z_in = yaw_rate = 0.0


def test_the_phases_are_the_firmware_phases() -> None:
    assert PHASES == tuple(p.value for p in Phase)
    assert CHANNELS["/truth"][1]["properties"]["phase"]["enum"] == list(PHASES)


def test_phase_and_motors_are_recorded_and_validate(tmp_path: Path) -> None:
    path = tmp_path / "t.mcap"
    tl = TruthLogger(path, chunk_size=4096, fsync=False)
    rows = [("hovering", True), ("emergency", False), ("landed", None)]
    for i, (phase, motors) in enumerate(rows):
        if motors is None:
            tl.truth(1_000_000 + i * 10_000, _State(), _Cmd(), phase, None, None)
        else:
            tl.truth(1_000_000 + i * 10_000, _State(), _Cmd(), phase, None, None, motors=motors)
    tl.close({})
    got = read_truth(path).messages["/truth"]
    assert [(r["phase"], r["motors"]) for r in got] == rows
    schema = CHANNELS["/truth"][1]
    for r in got:
        jsonschema.validate(r, schema)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({**got[0], "phase": "crashed"}, schema)
