"""An unknown config key is an error naming the file, the dotted key and the nearest valid key, in
every file the product reads and on the command line; every shipped config still loads."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import pytest

from flightctl.cli import main
from flightctl.config import (
    ConfigError,
    Section,
    check_paper_overrides,
    configs_dir,
    paper_config,
    paper_data,
    paper_path,
    unknown_key,
)
from flightctl.control.hybrid import CONTROLLERS, read_autopilot_config
from flightctl.links.ardrone import load_vehicle
from flightctl.mission import load_mission
from flightctl.runtime.flight import read_flight_config
from flightctl.scenario import deep_merge, list_scenarios, load_scenario
from flightctl.sim import build


def _copy_with(tmp_path: Path, name: str, old: str, new: str) -> Path:
    src = configs_dir() / name
    text = src.read_text()
    assert old in text, f"{old!r} not in {src}"
    out = tmp_path / Path(name).name
    out.write_text(text.replace(old, new, 1))
    return out


def test_message_names_file_key_and_nearest_valid_key() -> None:
    err = unknown_key("f.toml", "fuzzy.gian", ("gain", "n_mfs", "theta_ref"))
    assert str(err) == "f.toml: fuzzy.gian: unknown key; did you mean fuzzy.gain?"
    assert (err.file, err.key) == ("f.toml", "fuzzy.gian")
    far = unknown_key("f.toml", "zzz", ("model", "mpc"))
    assert str(far) == "f.toml: zzz: unknown key; valid keys: model, mpc"


def test_flight_toml_misspelt_failsafe_key_is_an_error(tmp_path: Path) -> None:
    bad = _copy_with(tmp_path, "flight.toml", "land_timeout = 5.0", "land_timout = 5.0")
    with pytest.raises(ConfigError) as exc:
        read_flight_config(bad)
    assert str(exc.value) == f"{bad}: failsafe.land_timout: unknown key; did you mean failsafe.land_timeout?"


def test_flight_toml_unknown_table_is_an_error(tmp_path: Path) -> None:
    bad = _copy_with(tmp_path, "flight.toml", "[yaw]", "[yaww]")
    with pytest.raises(ConfigError, match=r"yaww: unknown key; did you mean yaw\?"):
        read_flight_config(bad)


def test_paper_key_misspelt_in_a_reader_table_is_an_error() -> None:
    for table, key, near in (("fuzzy", "gian", "gain"), ("mpc", "solvr", "solver"), ("estimator", "sigma_q", None),
                             ("model", "TT", "T")):
        data = paper_data()
        data[table][key] = 1.0
        with pytest.raises(ConfigError) as exc:
            read_autopilot_config(Section(data, "p.toml"))
        assert exc.value.key == f"{table}.{key}" and exc.value.file == "p.toml"
        if near is not None:
            assert f"did you mean {table}.{near}?" in str(exc.value)
    data = paper_data()
    data["mpc"]["pitch"]["QQ"] = 3.0
    with pytest.raises(ConfigError, match=r"p.toml: mpc.pitch.QQ: unknown key; did you mean mpc.pitch.Q\?"):
        read_autopilot_config(Section(data, "p.toml"))


def test_overrides_must_name_a_paper_key() -> None:
    check_paper_overrides({"fuzzy": {"gain": 0.7}, "mpc": {"pitch": {"N": 5}}, "estimator": {"sigma_p": 0.1}}, "x")
    with pytest.raises(ConfigError, match=r"^x: fuzy: unknown key; did you mean fuzzy\?$"):
        check_paper_overrides({"fuzy": {"gain": 0.7}}, "x")
    with pytest.raises(ConfigError, match=r"^x: fuzzy.gain: is a value, not a table$"):
        check_paper_overrides({"fuzzy": {"gain": {"x": 1}}}, "x")


def test_set_unknown_key_fails_with_exit_2_and_a_json_error(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["sim", "--scenario", "hover", "--duration", "0.1", "--set", "fuzzy.gian=0.7", "--json", "-"])
    out, err = capsys.readouterr()
    assert rc == 2
    assert json.loads(out) == {"error": {"kind": "config", "message":
                                         "<command line>: fuzzy.gian: unknown key; did you mean fuzzy.gain?"}}
    assert "did you mean fuzzy.gain?" in err


@pytest.mark.parametrize(("item", "message"), [
    ("plant.pole_shfit=-0.2", "<command line>: plant.pole_shfit: unknown key; did you mean plant.pole_shift?"),
    ("mpc.pitch.NN=5", "<command line>: mpc.pitch.NN: unknown key; did you mean mpc.pitch.N?"),
    ("fuzzy..gain=1", "<command line>: fuzzy..gain: --set takes a dotted KEY (e.g. fuzzy.gain)"),
])
def test_set_keys_are_checked(item: str, message: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "--scenario", "hover", "--duration", "0.1", "--set", item, "--json", "-"]) == 2
    assert json.loads(capsys.readouterr().out)["error"]["message"] == message


def test_set_known_keys_still_apply(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "--scenario", "hover", "--duration", "0.1", "--set", "fuzzy.gain=0.7",
                 "--set", "plant.pole_shift=0.1", "--json", "-"]) == 0
    assert json.loads(capsys.readouterr().out)["fuzzy_gain"] == 0.7


def test_scenario_override_misspelt_is_an_error(tmp_path: Path) -> None:
    bad = _copy_with(tmp_path, "scenarios/disturbance.toml", "[overrides.fuzzy]\ngain = 0.7",
                     "[overrides.fuzzy]\ngian = 0.7")
    with pytest.raises(ConfigError) as exc:
        load_scenario(bad)
    assert str(exc.value) == f"{bad}: overrides.fuzzy.gian: unknown key; did you mean overrides.fuzzy.gain?"


@pytest.mark.parametrize(("old", "new", "key", "near"), [
    ("duration_s = 30.0", "duration = 30.0", "scenario.duration", "scenario.duration_s"),
    ("position_noise = [0.1, 0.1, 0.1]", "positon_noise = [0.1, 0.1, 0.1]", "plant.positon_noise",
     "plant.position_noise"),
    ("[[setpoint]]\nt = 0.0", "[[setpoint]]\ntime = 0.0", "setpoint[0].time", None),
    ("[overrides.estimator]", "[overides.estimator]", "overides", "overrides"),
])
def test_scenario_keys_are_checked(tmp_path: Path, old: str, new: str, key: str, near: str | None) -> None:
    bad = _copy_with(tmp_path, "scenarios/hover.toml", old, new)
    with pytest.raises(ConfigError) as exc:
        load_scenario(bad)
    assert exc.value.file == str(bad) and exc.value.key == key
    if near is not None:
        assert str(exc.value).endswith(f"did you mean {near}?")


def test_mission_keys_are_checked(tmp_path: Path) -> None:
    bad = _copy_with(tmp_path, "missions/square.toml", "hold_s = 5.0", "hold = 5.0")
    with pytest.raises(ConfigError, match=r"leg\[0\].hold: unknown key; did you mean leg\[0\].hold_s\?"):
        load_mission(bad)
    sine = _copy_with(tmp_path, "missions/sine.toml", 'kind = "sine"', 'kind = "sine"\nhold_s = 2.0')
    with pytest.raises(ConfigError, match=r"hold_s: unknown key"):
        load_mission(sine)


def test_ardrone2_toml_keys_are_checked(tmp_path: Path) -> None:
    bad = _copy_with(tmp_path, "ardrone2.toml", "euler_angle_max = 0.52", "euler_angle_mx = 0.52")
    with pytest.raises(ConfigError) as exc:
        load_vehicle(str(bad))
    assert str(exc.value) == f"{bad}: ardrone.euler_angle_mx: unknown key; did you mean ardrone.euler_angle_max?"


def test_every_shipped_config_loads() -> None:
    root = paper_config()
    assert set(root.keys()) >= {"model", "mpc", "fuzzy", "pd", "estimator"}
    for controller in CONTROLLERS:
        read_autopilot_config(root, controller)
    for name in list_scenarios():
        sc = load_scenario(name)
        read_autopilot_config(Section(deep_merge(paper_data(), sc.overrides), paper_path()), sc.controller)
        build(sc)
        if name in ("altitude-hold-nonlinear", "crosscoupling"):
            build(sc, plant="nonlinear")
    for m in sorted((configs_dir() / "missions").glob("*.toml")):
        assert load_mission(m).legs
    read_flight_config()
    assert load_vehicle()["euler_angle_max"] == pytest.approx(0.52)


def test_every_paper_reader_accepts_the_shipped_file() -> None:
    from flightctl.analysis.noise import fuzzy_from_config, read_setups
    from flightctl.analysis.paper_models import poles_study

    read_setups()
    fuzzy_from_config(paper_config())
    doc: Any = poles_study(horizons=range(10, 11))[0]
    assert "paper_N10" in doc
    rob = paper_config().sub("robustness").check_keys("pole_shift", "W_a_num", "W_a_den")
    assert rob.numbers("W_a_den")


def test_a_copied_paper_toml_with_a_stray_table_is_an_error(tmp_path: Path) -> None:
    from flightctl.config import PAPER_TABLES, load_toml

    p = tmp_path / "paper.toml"
    shutil.copy(paper_path(), p)
    p.write_text(p.read_text() + "\n[fuzy]\ngain = 1.0\n")
    with pytest.raises(ConfigError, match=r"fuzy: unknown key; did you mean fuzzy\?"):
        load_toml(p).check_keys(*PAPER_TABLES)


def test_fly_realtime_priority_out_of_range_is_a_config_error(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["fly", "--link", "inproc://", "--mission", "hover", "--no-log", "--realtime-priority", "150",
               "--json", "-"])
    assert rc == 2
    assert json.loads(capsys.readouterr().out)["error"]["message"] == (
        "<command line>: realtime-priority: 150 outside allowed range [0, 99]")


def test_fly_realtime_priority_and_cpu_from_the_command_line(capsys: pytest.CaptureFixture[str]) -> None:
    cpu = max(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    argv = ["fly", "--link", "inproc://", "--mission", "hover", "--no-log", "--max-duration", "0.3",
            "--realtime-priority", "0", "--json", "-"]
    if cpu is not None:
        argv[-2:-2] = ["--cpu", str(cpu)]
    main(argv)
    sched = json.loads(capsys.readouterr().out)["loop"]["scheduling"]
    assert sched["policy"] == "normal" and sched["priority"] == 0
    if cpu is not None:
        assert sched["cpus"] == [cpu]
