"""sitl.config rejects unknown keys in sitl.toml and in physics files, with the file, the dotted key
and the nearest valid key (the SITL's own error type: it imports nothing from flightctl)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from sitl.config import (
    CONFIGS,
    SitlConfigError,
    check_physics,
    load_sitl_toml,
    nonlinear_plant_params,
    plant_options,
    read_toml,
)


def _copy_with(tmp_path: Path, name: str, old: str, new: str) -> Path:
    text = (CONFIGS / name).read_text()
    assert old in text
    out = tmp_path / name
    out.write_text(text.replace(old, new, 1))
    return out


@pytest.mark.parametrize(("old", "new", "message"), [
    ("c_gamma = 3.2", "c_gama = 3.2", "plant.c_gama: unknown key; did you mean plant.c_gamma?"),
    ("landing_vz = 0.7", "landing_v = 0.7", "firmware.landing_v: unknown key; did you mean firmware.landing_vz?"),
    ("[server]", "[servr]", "servr: unknown key; did you mean server?"),
    ('host = "127.0.0.1"', 'hots = "127.0.0.1"', "server.hots: unknown key; did you mean server.host?"),
])
def test_sitl_toml_unknown_key(tmp_path: Path, old: str, new: str, message: str) -> None:
    bad = _copy_with(tmp_path, "sitl.toml", old, new)
    with pytest.raises(SitlConfigError) as exc:
        load_sitl_toml(bad)
    assert str(exc.value) == f"{bad}: {message}"
    with pytest.raises(ValueError, match="unknown key"):  # a ValueError, as the plant's own checks raise
        plant_options(bad)


def test_physics_file_unknown_key(tmp_path: Path) -> None:
    bad = _copy_with(tmp_path, "ardrone2_physics.toml", "cd_area = 0.0151", "cd_aera = 0.0151")
    with pytest.raises(SitlConfigError, match=r"drag.cd_aera: unknown key; did you mean drag.cd_area\?"):
        nonlinear_plant_params(physics=bad)
    check_physics({"rotor": {"omega_max": 500.0}}, "x")  # read with a derived default: allowed


def test_shipped_sitl_files_load() -> None:
    data = load_sitl_toml()
    assert set(data) == {"plant", "firmware", "server"}
    check_physics(read_toml(CONFIGS / "ardrone2_physics.toml"), CONFIGS / "ardrone2_physics.toml")
    assert nonlinear_plant_params().mass > 0


def test_mavlink_vehicle_refuses_a_bad_sitl_toml(tmp_path: Path) -> None:
    bad = _copy_with(tmp_path, "sitl.toml", "c_gamma = 3.2", "c_gama = 3.2")
    r = subprocess.run([sys.executable, "-m", "sitl.mavlink_vehicle", "udpin:127.0.0.1:0", "--sitl", str(bad)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert r.stderr == f"sitl: {bad}: plant.c_gama: unknown key; did you mean plant.c_gamma?\n"
