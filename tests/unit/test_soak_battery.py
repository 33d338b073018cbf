"""The soak (bench/soak.py) flies as long as it says: the SITL it starts gets a battery that outlasts
the longest flight the soak allows, and the soak judges missed periods (a command sent after its
period ended), not stage budgets. No processes, no clocks: the files and command lines it builds."""

from __future__ import annotations

import importlib.util
import tomllib
from pathlib import Path

import pytest

from flightctl.runtime.flight import read_flight_config
from sitl.config import firmware_options, load_sitl_toml
from sitl.firmware import FirmwareConfig

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def soak():
    spec = importlib.util.spec_from_file_location("bench_soak", ROOT / "bench" / "soak.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _arg(argv: list[str], flag: str) -> str:
    return argv[argv.index(flag) + 1]


@pytest.mark.parametrize("minutes", [1.0, 2.0, 30.0, 600.0])
def test_the_soaks_sitl_battery_outlasts_its_longest_flight(soak, tmp_path, minutes):
    sitl_toml, reported = soak.write_sitl_config(tmp_path)
    # the SITL is started on that file, and the fly may last --max-duration
    sitl = soak.sitl_argv(5556, 5554, 0, sitl_toml)
    assert sitl[1:3] == ["-m", "sitl.server"] and Path(_arg(sitl, "--sitl")) == sitl_toml
    fly = soak.fly_argv(5556, 5554, tmp_path / "m.toml", minutes, tmp_path / "fly.json", None)
    longest = float(_arg(fly, "--max-duration"))
    assert longest >= minutes * 60.0
    # the battery as the SITL reads that file, airborne for all of it
    fw = FirmwareConfig.from_table(firmware_options(sitl_toml))
    left = fw.battery_start_pct - fw.battery_drain_pct_s * longest
    fc = read_flight_config()
    assert fw.battery_start_pct >= fc.min_battery_pct  # pre-flight lets it start
    assert left > fc.low_battery_pct and left > fw.battery_low_pct  # no low_battery failsafe, no VBAT_LOW
    # and the soak's output says so
    assert reported["battery_start_pct"] == fw.battery_start_pct
    assert reported["battery_drain_pct_s"] == fw.battery_drain_pct_s
    assert reported["sitl_toml"] == str(sitl_toml)


def test_the_unchanged_battery_would_not_have_lasted_and_the_report_says_so(soak, tmp_path):
    _, reported = soak.write_sitl_config(tmp_path)
    shipped = FirmwareConfig.from_table(firmware_options())
    low = read_flight_config().low_battery_pct
    assert reported["unchanged"]["battery_drain_pct_s"] == shipped.battery_drain_pct_s
    assert reported["unchanged"]["low_battery_s"] == pytest.approx(
        (shipped.battery_start_pct - low) / shipped.battery_drain_pct_s, abs=0.1)


def test_the_soaks_sitl_toml_keeps_the_users_other_settings(soak, tmp_path, monkeypatch):
    user = tmp_path / "user"
    user.mkdir()
    (user / "sitl.toml").write_text(
        '[plant]\ncrosscoupling = false\nturbulence_std = [0.1, 0.0, 0.0]\n'
        'gusts = [{axis = "x", start_s = 5.0, length_s = 2.0, amplitude = 0.5}]\n'
        '[firmware]\nbattery_drain_pct_s = 0.5\nlanding_vz = 0.5\n[server]\nhost = "127.0.0.1"\n')
    monkeypatch.setenv("FLIGHTCTL_CONFIG_DIR", str(user))
    out = tmp_path / "soak"
    out.mkdir()
    sitl_toml, reported = soak.write_sitl_config(out)
    got, want = load_sitl_toml(sitl_toml), load_sitl_toml()  # load_sitl_toml checks every key
    assert reported["from"] == str(user / "sitl.toml") and reported["unchanged"]["battery_drain_pct_s"] == 0.5
    assert got["plant"] == want["plant"] and got["server"] == want["server"]
    assert got["firmware"] == {**want["firmware"], **soak.SOAK_BATTERY}


def test_toml_text_reads_back_equal(soak):
    data = {"plant": {"a": 1, "b": 0.1, "c": [1e-05, -2.5], "d": True, "e": 'say "hi"\n',
                      "g": [{"axis": "x", "start_s": 5.0}]}, "server": {"host": "::1"}}
    assert tomllib.loads(soak.toml_text(data)) == data


def test_missed_periods_are_late_commands_and_skipped_periods(soak):
    m = soak.PeriodMisses()
    assert not m.add(sent_at=0.0095, period_end=0.010, skipped=0)  # in time
    assert not m.add(sent_at=None, period_end=0.020, skipped=0)  # idle: nothing sent, nothing late
    assert m.add(sent_at=0.0312, period_end=0.030, skipped=0)  # 1.2 ms after its period ended
    assert m.add(sent_at=0.0395, period_end=0.040, skipped=2)  # sent in time, then ran over two deadlines
    assert m.summary() == {"count": 3, "late_commands": 1, "skipped_periods": 2, "steps": 4,
                           "max_late_ms": pytest.approx(1.2)}


def test_the_soak_is_judged_on_missed_periods(soak):
    assert soak.TARGETS["missed_periods"] == 0 and "overruns" not in soak.TARGETS
