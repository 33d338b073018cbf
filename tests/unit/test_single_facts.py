"""Each fact once: one low-battery threshold (the runtime's), one angle wrap, one ``git_revision``, one
public pyplot for the modules that draw; and what the code imports is what the package declares."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

from flightctl.config import configs_dir

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = ROOT / "flightctl"


def _sources(pattern: str) -> list[str]:
    """The modules of flightctl whose source matches ``pattern`` (paths relative to the checkout)."""
    rx = re.compile(pattern)
    return sorted(p.relative_to(ROOT).as_posix() for p in PACKAGE.rglob("*.py") if rx.search(p.read_text()))


def test_the_low_battery_threshold_is_the_runtimes_only() -> None:
    from flightctl.runtime.flight import read_flight_config

    stating = sorted(p.relative_to(configs_dir()).as_posix() for p in configs_dir().rglob("*.toml")
                     if re.search(r"^\s*low_battery\w*\s*=", p.read_text(), re.MULTILINE))
    assert stating == ["flight.toml"]
    with (configs_dir() / "flight.toml").open("rb") as fh:
        stated = tomllib.load(fh)["failsafe"]["low_battery_pct"]
    assert read_flight_config().low_battery_pct == stated


def test_the_vehicle_config_still_loads_without_failsafe_numbers() -> None:
    from flightctl.links.ardrone import load_vehicle

    with (configs_dir() / "ardrone2.toml").open("rb") as fh:
        data = tomllib.load(fh)
    assert "failsafe" not in data  # the link timeout and the low battery are flight.toml's [failsafe]
    assert load_vehicle()["euler_angle_max"] == 0.52


def test_the_mission_plan_wraps_yaw_with_the_one_wrap() -> None:
    import flightctl.runtime.plan as plan
    from protocols.units import wrap_pi

    assert plan.wrap_pi is wrap_pi and not hasattr(plan, "_wrap")


def test_git_revision_is_written_once() -> None:
    assert _sources(r"\"rev-parse\"") == ["flightctl/logs/writer.py"]
    assert _sources(r"def git_revision\b") == ["flightctl/logs/writer.py"]


def test_pyplot_is_public_and_the_campaign_report_uses_it() -> None:
    from flightctl import plots

    plt = plots.pyplot()
    assert plt.get_backend().lower() == "agg"
    assert "flightctl/campaign/report.py" not in _sources(r"\b_plt\b")


def _declared() -> set[str]:
    with (ROOT / "pyproject.toml").open("rb") as fh:
        deps = tomllib.load(fh)["project"]["dependencies"]
    return {re.split(r"[\s<>=!~\[;]", d, maxsplit=1)[0].lower() for d in deps}


def test_the_log_compression_is_declared_and_used() -> None:
    from mcap.writer import CompressionType

    from flightctl.logs.writer import pick_compression

    assert "zstandard" in _declared()  # the flight log's and the truth log's chunks are zstd
    assert pick_compression() is CompressionType.ZSTD
