"""sitl.config: the one place the SITL reads paper.toml, sitl.toml and ardrone2_physics.toml."""

import tomllib
from pathlib import Path

import pytest

from sitl.config import (
    CONFIGS,
    config_path,
    firmware_options,
    linear_plant_params,
    load_sitl_toml,
    nonlinear_plant_params,
    plant_options,
)
from sitl.firmware import FirmwareConfig
from sitl.lockstep import build_plant
from sitl.plant.linear import load_params
from sitl.plant.nonlinear import load_nonlinear_params
from sitl.server import default_nonlinear_params, default_plant_params


def _toml(path: Path) -> dict:
    with path.open("rb") as fh:
        return tomllib.load(fh)


def test_defaults_are_the_repository_files() -> None:
    for name in ("paper.toml", "sitl.toml", "ardrone2_physics.toml"):
        assert config_path(name) == CONFIGS / name and config_path(name).is_file()
    assert config_path("paper.toml", "/x/p.toml") == Path("/x/p.toml")
    sitl = _toml(CONFIGS / "sitl.toml")
    assert load_sitl_toml() == sitl
    assert plant_options() == sitl["plant"] and firmware_options() == sitl["firmware"]


def test_missing_sitl_toml_is_no_options(tmp_path: Path) -> None:
    missing = tmp_path / "none.toml"
    assert load_sitl_toml(missing) == {} and plant_options(missing) == {} and firmware_options(missing) == {}
    assert linear_plant_params(sitl=missing) == load_params(CONFIGS / "paper.toml", {})


def test_missing_paper_toml_raises(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        linear_plant_params(tmp_path / "none.toml")


def test_tables_are_fresh_copies() -> None:
    plant_options()["crosscoupling"] = "changed"
    assert plant_options()["crosscoupling"] is True


def test_linear_params_paper_with_sitl_plant_options(tmp_path: Path) -> None:
    assert linear_plant_params() == load_params(CONFIGS / "paper.toml", _toml(CONFIGS / "sitl.toml")["plant"])
    own = tmp_path / "sitl.toml"
    own.write_text("[plant]\ncrosscoupling = false\nattitude_noise = 0.25\n")
    p = linear_plant_params(sitl=own)
    assert p.crosscoupling is False and p.attitude_noise == 0.25
    assert linear_plant_params(options={}) == load_params(CONFIGS / "paper.toml", {})
    model = _toml(CONFIGS / "paper.toml")["model"]
    model["vertical"] = dict(model["vertical"], num=[2.0])
    assert linear_plant_params(options={}, model=model).tfs["z"][0] == (2.0,)


def test_nonlinear_params_and_firmware(tmp_path: Path) -> None:
    want = load_nonlinear_params(CONFIGS / "ardrone2_physics.toml", CONFIGS / "paper.toml",
                                 _toml(CONFIGS / "sitl.toml")["plant"])
    assert nonlinear_plant_params() == want
    own = tmp_path / "sitl.toml"
    own.write_text("[firmware]\nsubstep_us = 2500\n")
    params, fw = default_plant_params(sitl=own)
    assert fw == FirmwareConfig.from_table({"substep_us": 2500}) and params == load_params(CONFIGS / "paper.toml", {})
    assert default_nonlinear_params()[0] == want
    assert default_plant_params()[1] == FirmwareConfig.from_table(_toml(CONFIGS / "sitl.toml")["firmware"])


def test_lockstep_build_plant_reads_through_the_loader() -> None:
    lin = build_plant({"seed": 3})
    assert lin.params == linear_plant_params()
    assert build_plant({"options": {}}).params == linear_plant_params(options={})
    nl = build_plant({"plant": "nonlinear", "options": {"crosscoupling": True}})
    assert nl.params == nonlinear_plant_params(options={})
