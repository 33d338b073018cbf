"""The SITL's battery from a user's config folder, end to end: a ``sitl.toml`` there with ``[firmware]
battery_start_pct = 10`` makes every face report 10 % (the AR.Drone's navdata ``vbat_flying_percentage``
over ardrone://, SYS_STATUS and BATTERY_STATUS ``battery_remaining`` over mavlink://, CAN STATUS
``battery_pct`` over can://), on the ground it stays there, and in the air it drains at
``battery_drain_pct_s``; a value outside its range stops every SITL program with one line naming the file,
the key and the range (exit status 2).

Real UDP on 127.0.0.1 (free ports) or a private python-can ``virtual`` channel; every server is stopped,
bounded in time, when its test ends; every program run is bounded by a timeout.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
import uuid
from pathlib import Path
from typing import Any

import pytest
from helpers import ardrone_uri, run_until, sitl_drone, wait_until

from flightctl.links.ardrone import ArdroneTransport
from flightctl.links.base import Transport
from flightctl.links.can import CanTransport
from flightctl.links.mavlink import MavlinkTransport
from flightctl.messages import HOVER_COMMAND, Command, VehicleState
from sitl.can_vehicle import CanVehicleServer
from sitl.config import CONFIG_DIR_ENV
from sitl.mavlink_vehicle import MavlinkVehicleServer

START_PCT = 10.0
DRAIN_PCT_S = 1.5
"""[%/s] fast, so that a few seconds in the air show it through the faces' whole-percent fields."""
AIRBORNE_S = 3.0
HOVER = HOVER_COMMAND
RUN_TIMEOUT_S = 60.0


@pytest.fixture()
def config_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A user's config folder whose ``sitl.toml`` sets the battery only (every other key: its default)."""
    d = tmp_path / "cfg"
    d.mkdir()
    (d / "sitl.toml").write_text(f"[firmware]\nbattery_start_pct = {START_PCT:g}\n"
                                 f"battery_drain_pct_s = {DRAIN_PCT_S:g}\n")
    monkeypatch.setenv(CONFIG_DIR_ENV, str(d))
    return d


def airborne_battery(link: Transport, srv: Any) -> tuple[list[tuple[float, float]], list[float]]:
    """For AIRBORNE_S: the vehicle model's (time [s], battery [%]) in the air, and what the link reported."""
    samples: list[tuple[float, float]] = []
    reported: list[float] = []
    end = time.monotonic() + AIRBORNE_S
    while time.monotonic() < end:
        st = link.read_state(0.02)
        if st is not None:
            reported.append(st.battery_pct)
            with srv.lock:
                md = srv.vehicle.model
                assert md.airborne and md._t_us is not None
                samples.append((md._t_us / 1e6, md.battery_pct))
    return samples, reported


def airborne(s: VehicleState) -> bool:
    return s.flying and not s.landed and s.position[2] > 0.5


def states_for(link: Transport, seconds: float, cmd: Command | None = HOVER) -> list[VehicleState]:
    out = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        st = link.read_state(0.02)
        if st is not None:
            out.append(st)
        if cmd is not None:
            link.send(cmd)
    return out


def assert_drains(samples: list[tuple[float, float]], reported: list[float]) -> None:
    """``samples``: the SITL's own (time [s], charge [%]) pairs taken in the air; ``reported``: what the face
    said over the same stretch. The charge falls at DRAIN_PCT_S; the face reports it in whole percent."""
    (t0, b0), (t1, b1) = samples[0], samples[-1]
    assert t1 - t0 > 0.5 * AIRBORNE_S
    assert (b0 - b1) / (t1 - t0) == pytest.approx(DRAIN_PCT_S, rel=0.02)
    assert reported[0] >= round(b0) - 1 and reported[-1] <= round(b1) + 1
    assert reported[0] - reported[-1] >= DRAIN_PCT_S * (t1 - t0) - 2  # whole percent at each end
    assert all(a >= b for a, b in zip(reported, reported[1:], strict=False))  # never up


# ---- ardrone:// ------------------------------------------------------------------------------------


def test_ardrone_navdata_battery_from_the_config_folder_and_its_drain(config_dir: Path) -> None:
    with sitl_drone(seed=1) as srv:  # no firmware= given: the SITL reads the user's sitl.toml
        assert srv.firmware.cfg.battery_start_pct == START_PCT
        with ArdroneTransport(ardrone_uri(srv), connect_timeout=3.0) as link:
            ground = states_for(link, 0.5)
            assert ground and all(s.landed and s.battery_pct == START_PCT for s in ground)
            nav = link.last_navdata
            assert nav is not None and nav.demo is not None and nav.demo.battery_percent == 10
            with srv.lock:
                assert srv.firmware.battery_pct == START_PCT  # no drain on the ground
            link.takeoff()
            run_until(link, 8.0, airborne, "the drone to climb")
            samples, reported = [], []
            end = time.monotonic() + AIRBORNE_S
            while time.monotonic() < end:
                st = link.read_state(0.02)
                if st is not None:
                    assert st.flying
                    reported.append(st.battery_pct)
                    with srv.lock:
                        fw = srv.firmware
                        assert fw.time_us is not None
                        samples.append((fw.time_us / 1e6, fw.battery_pct))
                link.send(HOVER)
            assert_drains(samples, reported)
            assert link.last_navdata is not None and link.last_navdata.demo is not None
            assert link.last_navdata.demo.battery_percent == round(reported[-1])


# ---- mavlink:// ------------------------------------------------------------------------------------


def test_mavlink_sys_status_and_battery_status_from_the_config_folder_and_their_drain(config_dir: Path) -> None:
    srv = MavlinkVehicleServer("udpin:127.0.0.1:0", seed=1).start()
    try:
        with MavlinkTransport(f"mavlink://udpout:127.0.0.1:{srv.address[1]}", connect_timeout=3) as link:
            # SYS_STATUS and BATTERY_STATUS come at 2 Hz each: both within a second
            wait_until(lambda: link.read_state(0.05) is not None and link._sys_battery is not None
                       and link._battery is not None, 3.0, "SYS_STATUS and BATTERY_STATUS")
            assert link._sys_battery == START_PCT and link._battery == START_PCT  # battery_remaining, each
            ground = states_for(link, 0.6, cmd=None)
            assert ground and all(s.landed and s.battery_pct == START_PCT for s in ground)
            link.arm()
            link.takeoff()
            run_until(link, 8.0, airborne, "the vehicle's own take-off", cmd=None)
            samples, reported = airborne_battery(link, srv)
            assert_drains(samples, reported)
            assert link._sys_battery is not None and abs(link._sys_battery - reported[-1]) <= 1
    finally:
        srv.stop()


# ---- can:// ----------------------------------------------------------------------------------------


def test_can_status_battery_from_the_config_folder_and_its_drain(config_dir: Path) -> None:
    channel = f"flightctl-battery-{uuid.uuid4().hex[:8]}"
    srv = CanVehicleServer(f"virtual/{channel}", seed=1).start()
    try:
        with CanTransport(f"can://virtual/{channel}") as link:
            ground = states_for(link, 0.5, cmd=None)
            assert ground and all(s.landed and s.battery_pct == START_PCT for s in ground)
            assert link.last_status is not None and link.last_status.battery_pct == 10
            link.takeoff()
            run_until(link, 8.0, airborne, "the vehicle's own take-off", cmd=None)
            samples, reported = airborne_battery(link, srv)
            assert_drains(samples, reported)
    finally:
        srv.stop()


# ---- a bad value: one line, exit 2 -------------------------------------------------------------------


def _bad_config_dir(tmp_path: Path, line: str) -> Path:
    d = tmp_path / "bad"
    d.mkdir(exist_ok=True)
    (d / "sitl.toml").write_text(f"[firmware]\n{line}\n")
    return d


PROGRAMS = {
    "ardrone": [sys.executable, "-m", "sitl.server", "--ardrone", "--at-port", "0", "--navdata-port", "0"],
    "ardrone-nonlinear": [sys.executable, "-m", "sitl.server", "--ardrone", "--plant", "nonlinear", "--at-port", "0",
                          "--navdata-port", "0"],
    "mavlink": [sys.executable, "-m", "sitl.mavlink_vehicle", "udpin:127.0.0.1:0"],
    "can": [sys.executable, "-m", "sitl.can_vehicle", "--can", "virtual/flightctl-never-used"],
    "lockstep": [sys.executable, "-m", "sitl.lockstep", "--port", "0"],
    # flightctl --config-dir DIR sitl ...: the folder named on the command line, not in the environment
    "flightctl sitl": [sys.executable, "-c", "import sys; from flightctl.cli import main; sys.exit(main())",
                       "--config-dir", "{dir}", "sitl", "--ardrone", "--at-port", "0", "--navdata-port", "0"],
}


@pytest.mark.parametrize("program", sorted(PROGRAMS))
@pytest.mark.parametrize(("line", "key", "problem"), [
    ("battery_start_pct = 150", "firmware.battery_start_pct", "150 outside [0, 100]"),
    ("battery_drain_pct_s = -0.5", "firmware.battery_drain_pct_s", "-0.5 outside [0, 10]"),
])
def test_a_battery_value_outside_its_range_is_one_line_and_exit_2(tmp_path: Path, program: str, line: str, key: str,
                                                                  problem: str) -> None:
    d = _bad_config_dir(tmp_path, line)
    argv = [a.replace("{dir}", str(d)) for a in PROGRAMS[program]]
    env = {k: v for k, v in os.environ.items() if k != CONFIG_DIR_ENV}
    if "--config-dir" not in argv:
        env[CONFIG_DIR_ENV] = str(d)
    proc = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=RUN_TIMEOUT_S,
                          check=False)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1, proc.stderr
    assert lines[0].endswith(f"{d / 'sitl.toml'}: {key}: {problem}"), lines[0]


def test_the_sitl_option_names_the_file_it_was_given(tmp_path: Path) -> None:
    bad = tmp_path / "mine.toml"
    bad.write_text("[firmware]\nbattery_start_pct = 'full'\n")
    proc = subprocess.run([sys.executable, "-m", "sitl.mavlink_vehicle", "udpin:127.0.0.1:0", "--sitl", str(bad)],
                          capture_output=True, text=True, timeout=RUN_TIMEOUT_S, check=False)
    assert proc.returncode == 2
    assert proc.stderr.strip() == (f"sitl: {bad}: firmware.battery_start_pct: must be a number in [0, 100], "
                                   "not 'full'")
