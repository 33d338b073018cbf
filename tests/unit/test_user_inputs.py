"""What a user gives the command line by mistake gets a clear error, never a traceback or a table of
nan: a run shorter than one loop period, a log that holds no flight, a config file with an unknown key
that ``config show`` would otherwise list as if it were fine."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from flightctl.cli import main
from flightctl.config import CONFIG_DIR_ENV, ConfigError, configs_dir

T = 0.01  # the loop period of the shipped paper.toml [s]


@pytest.fixture(autouse=True)
def _no_user_dir(monkeypatch: pytest.MonkeyPatch) -> None:
    # main(--config-dir) sets the variable for the processes it starts: restore it after each test
    monkeypatch.setenv(CONFIG_DIR_ENV, "")


def _json(capsys: pytest.CaptureFixture[str]) -> tuple[dict, str]:
    out, err = capsys.readouterr()
    return json.loads(out), err


# ------------------------------------------------------------------------------------------ sim --duration
@pytest.mark.parametrize("duration", ["0", "0.005", "-1", "nan", "inf", "3601"])
def test_sim_duration_outside_its_range_is_a_config_error(duration: str, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["sim", "--scenario", "hover", "--duration", duration, "--plot", str(tmp_path / "png"),
               "--json", "-"])
    doc, err = _json(capsys)
    assert rc == 2
    assert doc["error"]["kind"] == "config"
    msg = doc["error"]["message"]
    assert msg.startswith("<command line>: --duration: ")
    assert "allowed range [0.01, 3600] s" in msg and "at least one loop period" in msg
    assert "Traceback" not in err and msg in err
    assert not (tmp_path / "png").exists()  # nothing plotted


def test_sim_duration_of_one_period_is_one_step(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["sim", "--scenario", "hover", "--duration", "0.01", "--plot", str(tmp_path), "--json", "-"]) == 0
    doc, _ = _json(capsys)
    assert doc["loop"]["steps"] == 1 and len(doc["plots"]) == 1 and Path(doc["plots"][0]).stat().st_size > 0


def test_run_sim_refuses_a_scenario_shorter_than_one_period(tmp_path: Path) -> None:
    from flightctl.sim import run_sim

    src = (configs_dir() / "scenarios" / "hover.toml").read_text()
    assert "duration_s = 30.0" in src
    short = tmp_path / "short.toml"
    short.write_text(src.replace("duration_s = 30.0", "duration_s = 0.001"))
    with pytest.raises(ConfigError) as exc:
        run_sim(str(short))
    assert exc.value.file == str(short) and exc.value.key == "scenario.duration_s"
    assert "at least one loop period" in exc.value.problem
    with pytest.raises(ConfigError, match=r"duration: 0 s outside allowed range \[0.01, 3600\] s"):
        run_sim("hover", duration=0.0)


def test_a_panel_of_no_steps_says_there_is_nothing_to_plot(tmp_path: Path) -> None:
    from flightctl.plots import sim_panel

    empty = {k: np.zeros((0, 3)) for k in ("ref", "pos", "vel", "meas", "att", "cmd")}
    empty |= {k: np.zeros(0) for k in ("t", "u_F", "gamma")}
    with pytest.raises(ValueError, match="nothing to plot: the run has no steps"):
        sim_panel(empty, "empty", tmp_path / "p.png")
    assert not (tmp_path / "p.png").exists()


# ------------------------------------------------------------------------------------------ log of no flight
def _truth_log(path: Path, samples: int = 50) -> Path:
    from sitl.truthlog import TruthLogger

    state = SimpleNamespace(position=(0.0, 0.0, 0.0), velocity=(0.0, 0.0, 0.0), attitude=(0.0, 0.0, 0.0))
    command = SimpleNamespace(theta_in=0.0, phi_in=0.0, v_z_in=0.0, yaw_rate=0.0)
    with TruthLogger(path, fsync=False) as tl:
        for i in range(samples):
            tl.truth(i * 10_000, state, command, "landed", None, None)
    return path


def _header_only_log(path: Path) -> Path:
    from flightctl.logs.writer import McapLogger

    McapLogger(path, metadata={"seed": "0"}, fsync=False).close()  # opened, closed before any loop step
    return path


def _foreign_mcap(path: Path) -> Path:
    from mcap.writer import Writer

    with path.open("wb") as fh:
        w = Writer(fh)
        w.start()
        sid = w.register_schema("Temp", "jsonschema", b"{}")
        cid = w.register_channel("/temperature", "json", sid)
        w.add_message(cid, log_time=1, publish_time=1, data=b'{"c": 21.5}')
        w.finish()
    return path


@pytest.mark.parametrize(("make", "says"), [
    (_truth_log, "this looks like a SITL truth log"),
    (_header_only_log, "a flight log closed before its first loop step"),
    (_foreign_mcap, "not a flightctl flight log (its channels: /temperature)"),
])
@pytest.mark.parametrize("command", ["summary", "plot"])
def test_log_summary_and_plot_of_a_file_with_no_flight_fail_naming_it(
        make: object, says: str, command: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = make(tmp_path / "x.mcap")  # type: ignore[operator]
    argv = ["log", command, str(path), "--json", str(tmp_path / "doc.json")]
    if command == "plot":
        argv += ["--out", str(tmp_path / "png")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"{path}: no /state records (no flight steps): {says}" in err
    assert "Traceback" not in err and "nan" not in err
    assert not (tmp_path / "doc.json").exists() and not (tmp_path / "png").exists()


def test_the_truth_log_error_says_where_a_truth_log_goes(tmp_path: Path) -> None:
    from flightctl.logs.review import LogError, plot, summary

    path = _truth_log(tmp_path / "truth.mcap")
    with pytest.raises(LogError, match=r"give it with --truth beside the flight's own log"):
        summary(path)
    with pytest.raises(LogError, match="SITL truth log"):
        plot(path, tmp_path / "png")


def test_a_truth_log_still_exports(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _truth_log(tmp_path / "truth.mcap")
    assert main(["log", "export", str(path), "--csv", str(tmp_path / "csv")]) == 0
    assert (tmp_path / "csv" / "truth.csv").read_text().count("\n") == 51


# ------------------------------------------------------------------------------------------ config show
def _user_dir(tmp_path: Path, name: str, old: str, new: str) -> Path:
    src = configs_dir() / name
    text = src.read_text()
    assert old in text, f"{old!r} not in {src}"
    d = tmp_path / "conf"
    (d / name).parent.mkdir(parents=True, exist_ok=True)
    (d / name).write_text(text.replace(old, new, 1))
    return d


@pytest.mark.parametrize(("name", "old", "new", "key"), [
    ("paper.toml", "\ngain = 0.9 ", "\ngain = 0.9\ngian = 0.9 ", "fuzzy.gian"),
    ("paper.toml", "[pd.pitch]", "[pd.pich]", "pd.pich"),
    ("flight.toml", "rate_hz = 100.0", "rate_hzz = 100.0", "loop.rate_hzz"),
    ("sitl.toml", "[plant]", "[plant]\ncrosscoupllng = true", "plant.crosscoupllng"),
    ("ardrone2.toml", "euler_angle_max = 0.52", "euler_angle_mx = 0.52", "ardrone.euler_angle_mx"),
    ("ardrone2_physics.toml", "[airframe]", "[airframe]\nmasss = 0.4", "airframe.masss"),
    ("scenarios/hover.toml", "duration_s = 30.0", "duration = 30.0", "scenario.duration"),
    ("missions/square.toml", "hold_s = 5.0", "hold = 5.0", "leg[0].hold"),
    ("campaigns/smoke.toml", "seeds = 3", "seedz = 3", "campaign.seedz"),
])
def test_config_show_checks_every_file_as_its_reader_does(name: str, old: str, new: str, key: str, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    d = _user_dir(tmp_path, name, old, new)
    assert main(["--config-dir", str(d), "config", "show", "--json", "-"]) == 0
    doc, err = _json(capsys)
    bad = d.resolve() / name
    assert [(e["name"], e["file"]) for e in doc["errors"]] == [(name, str(bad))]
    message = doc["errors"][0]["error"]
    assert message.startswith(f"{bad}: {key}: unknown key")
    assert {f["name"]: f["error"] for f in doc["files"]}[name] == message
    assert all(f["error"] is None for f in doc["files"] if f["name"] != name)
    assert f"ERROR: {message}" in err and "1 config file has errors" in err


def test_config_show_says_what_sim_says(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = _user_dir(tmp_path, "paper.toml", "\ngain = 0.9 ", "\ngain = 0.9\ngian = 0.9 ")
    assert main(["--config-dir", str(d), "sim", "--scenario", "hover", "--duration", "0.1", "--json", "-"]) == 2
    refused, _ = _json(capsys)
    assert main(["--config-dir", str(d), "config", "show", "--json", "-"]) == 0
    shown, _ = _json(capsys)
    assert shown["errors"][0]["error"] == refused["error"]["message"]


def test_config_show_of_the_shipped_configs_has_no_errors(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["config", "show", "--json", "-"]) == 0
    doc, err = _json(capsys)
    assert doc["errors"] == [] and all(f["error"] is None for f in doc["files"])
    assert "ERROR" not in err


def test_config_show_of_a_full_copy_has_no_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = tmp_path / "mine"
    shutil.copytree(configs_dir(), d, ignore=shutil.ignore_patterns("__pycache__"))
    assert main(["--config-dir", str(d), "config", "show", "--json", "-"]) == 0
    doc, _ = _json(capsys)
    assert doc["errors"] == [] and {f["source"] for f in doc["files"]} == {"user"}


def test_config_show_checks_a_users_own_scenario_and_survives_a_syntax_error(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = tmp_path / "conf"
    (d / "scenarios").mkdir(parents=True)
    text = (configs_dir() / "scenarios" / "hover.toml").read_text()
    (d / "scenarios" / "mine.toml").write_text(text.replace("duration_s = 30.0", "duration = 30.0", 1))
    (d / "flight.toml").write_text("[loop\nrate_hz = 100.0\n")
    assert main(["--config-dir", str(d), "config", "show", "--json", "-"]) == 0
    doc, err = _json(capsys)
    errors = {e["name"]: e["error"] for e in doc["errors"]}
    assert set(errors) == {"flight.toml", "scenarios/mine.toml"}
    assert "TOML syntax error" in errors["flight.toml"]
    assert "scenario.duration: unknown key; did you mean scenario.duration_s?" in errors["scenarios/mine.toml"]
    assert not [s for s in doc["settings"] if s["file"] == "flight.toml"]
    assert "2 config files have errors" in err


def test_a_bad_set_value_is_blamed_on_the_command_line_not_the_shipped_file(capsys):
    from flightctl.cli import main

    assert main(["sim", "--scenario", "hover", "--duration", "1", "--set", "mpc.pitch.Q=-5"]) == 2
    err = capsys.readouterr().err
    assert "<command line> --set: mpc.pitch.Q: -5" in err and "paper.toml" not in err


def test_a_campaign_report_of_an_empty_folder_says_what_is_missing(tmp_path, capsys):
    from flightctl.cli import main

    assert main(["campaign", "report", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "holds no campaign (no campaign.json)" in err and "Errno" not in err
    assert main(["campaign", "report", str(tmp_path / "nothing")]) == 2
    assert "does not exist" in capsys.readouterr().err
