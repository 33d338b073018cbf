"""The AR.Drone link's failsafe numbers are flight.toml's: the dead-reckoning gap bound is the flight's
land_timeout (one fact), and an ardrone2.toml with a [failsafe] table of its own is refused."""

from __future__ import annotations

from pathlib import Path

import pytest

from flightctl.config import CONFIG_DIR_ENV, ConfigError, config_file
from flightctl.links.ardrone import ArdroneTransport, land_timeout, load_vehicle


def _user_flight_toml(folder: Path, land: float) -> None:
    text = config_file("flight.toml").read_text()
    folder.mkdir(exist_ok=True)
    (folder / "flight.toml").write_text(text.replace("land_timeout = 5.0", f"land_timeout = {land}"))


def test_the_dead_reckoning_gap_bound_is_the_flights_land_timeout(tmp_path: Path,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    assert ArdroneTransport("ardrone://127.0.0.1").dr_max_gap == land_timeout() == 5.0
    _user_flight_toml(tmp_path, 7.5)
    monkeypatch.setenv(CONFIG_DIR_ENV, str(tmp_path))
    assert land_timeout() == 7.5
    assert ArdroneTransport("ardrone://127.0.0.1").dr_max_gap == 7.5


def test_a_second_low_battery_threshold_in_ardrone2_toml_is_refused(tmp_path: Path) -> None:
    f = tmp_path / "ardrone2.toml"
    f.write_text("[ardrone]\neuler_angle_max = 0.3\n[failsafe]\nlow_battery_pct = 20.0\n")
    with pytest.raises(ConfigError, match="failsafe"):
        load_vehicle(str(f))
