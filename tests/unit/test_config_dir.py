"""The configs: shipped defaults inside the package, a user's folder that overrides them file by file
(``--config-dir`` / ``FLIGHTCTL_CONFIG_DIR``), ``flightctl config show`` and ``config init``."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from flightctl.cli import main
from flightctl.config import (
    CONFIG_DIR_ENV,
    ConfigError,
    config_file,
    configs_dir,
    paper_path,
    resolve_config,
)
from flightctl.mission import mission_path
from flightctl.runtime.flight import read_flight_config

SHIPPED = ("paper.toml", "flight.toml", "sitl.toml", "ardrone2.toml", "ardrone2_physics.toml",
           "scenarios/hover.toml", "missions/square.toml")


@pytest.fixture(autouse=True)
def _no_user_dir(monkeypatch: pytest.MonkeyPatch) -> None:
    # main(--config-dir) sets the variable for the processes it starts: restore it after each test
    monkeypatch.setenv(CONFIG_DIR_ENV, "")


def _json(capsys: pytest.CaptureFixture[str]) -> dict:
    return json.loads(capsys.readouterr().out)


def test_the_defaults_are_package_data_of_flightctl() -> None:
    import flightctl

    folder = configs_dir()
    assert folder == Path(flightctl.__file__).parent / "configs"
    for name in SHIPPED:
        assert (folder / name).is_file(), name
        assert config_file(name) == folder / name


def test_a_user_file_overrides_its_default_only(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "flight.toml").write_text((configs_dir() / "flight.toml").read_text().replace(
        "rate_hz = 100.0", "rate_hz = 50.0"))
    monkeypatch.setenv(CONFIG_DIR_ENV, str(tmp_path))
    assert config_file("flight.toml") == tmp_path / "flight.toml"
    assert paper_path() == configs_dir() / "paper.toml"
    assert read_flight_config().rate_hz == 50.0


def test_sitl_reads_the_same_files_without_flightctl(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from sitl.config import CONFIGS, config_path, plant_options

    assert CONFIGS == configs_dir()
    assert config_path("sitl.toml") == CONFIGS / "sitl.toml"
    (tmp_path / "sitl.toml").write_text("[plant]\ncrosscoupling = false\n")
    monkeypatch.setenv(CONFIG_DIR_ENV, str(tmp_path))
    assert config_path("sitl.toml") == tmp_path / "sitl.toml"
    assert config_path("paper.toml") == CONFIGS / "paper.toml"
    assert plant_options() == {"crosscoupling": False}


def test_names_resolve_in_the_user_folder_first_and_paths_still_work(tmp_path: Path,
                                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "scenarios").mkdir()
    (tmp_path / "missions").mkdir()
    (tmp_path / "scenarios" / "mine.toml").write_text((configs_dir() / "scenarios" / "hover.toml").read_text())
    (tmp_path / "missions" / "mine.toml").write_text((configs_dir() / "missions" / "hover.toml").read_text())
    with pytest.raises(ConfigError, match="no such scenario"):
        resolve_config("mine", "scenarios")
    monkeypatch.setenv(CONFIG_DIR_ENV, str(tmp_path))
    assert resolve_config("mine", "scenarios") == tmp_path / "scenarios" / "mine.toml"
    assert resolve_config("hover", "scenarios") == configs_dir() / "scenarios" / "hover.toml"
    assert mission_path("mine") == tmp_path / "missions" / "mine.toml"
    elsewhere = tmp_path / "elsewhere.toml"
    elsewhere.write_text((configs_dir() / "scenarios" / "hover.toml").read_text())
    assert resolve_config(str(elsewhere), "scenarios") == elsewhere


def test_config_dir_on_the_command_line_before_or_after_the_command(tmp_path: Path,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "scenarios").mkdir()
    (tmp_path / "scenarios" / "mine.toml").write_text((configs_dir() / "scenarios" / "hover.toml").read_text())
    base = ["sim", "--scenario", "mine", "--duration", "0.2", "--json", "-"]
    assert main(base) == 2  # not a shipped name
    assert "no such scenario" in capsys.readouterr().err
    assert main(["--config-dir", str(tmp_path), *base]) == 0
    first = _json(capsys)
    assert main([*base, "--config-dir", str(tmp_path)]) == 0
    assert _json(capsys)["metrics"] == first["metrics"]
    assert main(["--config-dir", str(tmp_path / "nowhere"), "config", "show"]) == 2
    assert "no such folder" in capsys.readouterr().err


def test_a_users_paper_toml_changes_the_flight(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = (configs_dir() / "paper.toml").read_text()
    assert "\ngain = 0.9 " in text  # [fuzzy] gain
    (tmp_path / "paper.toml").write_text(text.replace("\ngain = 0.9 ", "\ngain = 0.3 ", 1))
    base = ["sim", "--scenario", "setpoints", "--duration", "2", "--json", "-"]
    assert main(base) == 0
    default = _json(capsys)
    assert main([*base, "--config-dir", str(tmp_path)]) == 0
    assert _json(capsys)["metrics"] != default["metrics"]


def test_unknown_keys_in_a_users_file_are_errors_naming_that_file(tmp_path: Path,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    text = (configs_dir() / "flight.toml").read_text()
    assert "rate_hz" in text
    (tmp_path / "flight.toml").write_text(text.replace("rate_hz", "rate_hzz", 1))
    assert main(["--config-dir", str(tmp_path), "config", "show"]) == 0  # show reads, it does not validate
    capsys.readouterr()
    assert main(["--config-dir", str(tmp_path), "fly", "--link", "inproc://", "--no-log",
                 "--max-duration", "1", "--json", "-"]) == 2
    err = capsys.readouterr().err
    assert str(tmp_path / "flight.toml") in err and "did you mean" in err and "rate_hz" in err


def test_config_show_names_the_file_of_every_setting(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["config", "show", "--json", "-"]) == 0
    doc = _json(capsys)
    assert doc["config_dir"] is None and doc["unused"] == []
    files = {f["name"]: f for f in doc["files"]}
    assert set(SHIPPED) <= set(files) and {f["source"] for f in files.values()} == {"default"}
    keys = {(s["file"], s["key"]) for s in doc["settings"]}
    assert ("paper.toml", "model.T") in keys and ("flight.toml", "loop.rate_hz") in keys

    (tmp_path / "sitl.toml").write_text("[plant]\ncrosscoupling = false\n")
    (tmp_path / "sitl-typo.toml").write_text("")
    assert main(["config", "show", "--config-dir", str(tmp_path), "--json", "-"]) == 0
    doc = _json(capsys)
    assert doc["config_dir"] == str(tmp_path.resolve())
    sitl = [s for s in doc["settings"] if s["file"] == "sitl.toml"]
    assert sitl == [{"file": "sitl.toml", "key": "plant.crosscoupling", "value": False,
                     "from": str(tmp_path.resolve() / "sitl.toml"), "source": "user"}]
    assert {s["source"] for s in doc["settings"] if s["file"] == "paper.toml"} == {"default"}
    assert doc["unused"] == ["sitl-typo.toml"]


def test_config_init_copies_the_defaults_and_keeps_existing_files(tmp_path: Path,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "mine"
    assert main(["config", "init", str(out), "--json", "-"]) == 0
    written = {Path(f).relative_to(out).as_posix() for f in _json(capsys)["files"]}
    shipped = {p.relative_to(configs_dir()).as_posix() for p in configs_dir().rglob("*.toml")}
    assert written == shipped and set(SHIPPED) <= written
    assert (out / "paper.toml").read_bytes() == (configs_dir() / "paper.toml").read_bytes()
    (out / "paper.toml").write_text("# mine\n")
    assert main(["config", "init", str(out)]) == 2
    assert "exists" in capsys.readouterr().err and (out / "paper.toml").read_text() == "# mine\n"
    assert main(["config", "init", str(out), "--force"]) == 0
    assert (out / "paper.toml").read_bytes() == (configs_dir() / "paper.toml").read_bytes()


def test_a_plot_without_matplotlib_is_a_one_line_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    for name in [m for m in sys.modules if m == "matplotlib" or m.startswith("matplotlib.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib -> ModuleNotFoundError
    assert main(["sim", "--scenario", "hover", "--duration", "0.1", "--plot", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["flightctl: error: plots need matplotlib: pip install matplotlib"]


@pytest.mark.parametrize(("argv", "kind", "nearest"), [
    (["sim", "--scenario", "setpoint", "--duration", "0.1"], "scenario", "setpoints"),
    (["fly", "--link", "inproc://", "--mission", "sqare"], "mission", "square"),
    (["campaign", "run", "robustnes", "--out", "campaign-out"], "campaign", "robustness"),
])
def test_a_misspelt_name_gets_the_nearest_and_the_list(argv: list[str], kind: str, nearest: str,
                                                       capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"no such {kind} file or name; did you mean {nearest}?" in err
    assert f"the {kind}s: " in err and nearest in err.split(f"the {kind}s: ")[1]
    assert not (tmp_path / "campaign-out").exists()  # refused before anything was written


def test_config_show_checks_the_tables_only_the_studies_read(tmp_path: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    text = (configs_dir() / "paper.toml").read_text()
    assert "\npole_shift = 0.2" in text
    (tmp_path / "paper.toml").write_text(text.replace("\npole_shift = 0.2", "\npole_shift = 5.0", 1))
    assert main(["--config-dir", str(tmp_path), "config", "show"]) == 0
    out = capsys.readouterr().out
    assert f"ERROR: {tmp_path / 'paper.toml'}" in out and "robustness.pole_shift" in out


def test_a_config_folder_from_the_environment_that_does_not_exist_is_an_error(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    # FLIGHTCTL_CONFIG_DIR does what --config-dir does: a misspelt folder must not fly the shipped defaults
    missing = tmp_path / "fc_typo"
    monkeypatch.setenv("FLIGHTCTL_CONFIG_DIR", str(missing))
    assert main(["sim", "--scenario", "hover", "--duration", "0.1", "--json", "-"]) == 2
    out = capsys.readouterr()
    assert f"{missing}" in out.err and "FLIGHTCTL_CONFIG_DIR: no such folder" in out.err
    assert json.loads(out.out)["error"]["kind"] == "config"


@pytest.mark.parametrize(("name", "key"), [("cameras.toml", "fx"), ("tags.toml", "map.size")])
def test_config_show_refuses_a_bad_camera_or_tag_file_as_the_sitl_and_the_tags_source_do(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], name: str, key: str) -> None:
    # the shipped file with one value that is not a number
    import re

    text, n = re.subn(rf"(?m)^{re.escape(key.split('.')[-1])}\s*=.*$", f'{key.split(".")[-1]} = "abc"',
                      (configs_dir() / name).read_text(), count=1)
    assert n == 1
    (tmp_path / name).write_text(text)
    main(["config", "show", "--config-dir", str(tmp_path), "--json", "-"])
    doc = _json(capsys)
    assert any(e["name"] == name and key in e["error"] for e in doc["errors"]), doc["errors"]
