"""The failsafe tables of the README and of the safety page are the supervisor's failsafe list (the ground
station's losses included)."""

from __future__ import annotations

from pathlib import Path

import pytest

from flightctl.runtime.flight import FAILSAFES, KILL_FAILSAFES, TRANSITIONS, FlightConfig, read_flight_config

ROOT = Path(__file__).resolve().parents[3]
README = ROOT / "README.md"
SAFETY = ROOT / "docs" / "safety.md"
PAGES = pytest.mark.parametrize("page", [README, SAFETY], ids=["README.md", "docs/safety.md"])


def readme_failsafe_rows(text: str) -> list[tuple[str, ...]]:
    """The rows of the first table under "### Failsafes", as stripped cells (header row excluded)."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("### Failsafes"))
    rows: list[tuple[str, ...]] = []
    for line in lines[start + 1:]:
        if line.startswith("#"):
            break
        if line.startswith("|"):
            rows.append(tuple(c.strip() for c in line.strip().strip("|").split("|")))
        elif rows:
            break  # the table ended
    header, rule, *body = rows
    assert header == ("trigger", "action", "recorded as") and set("".join(rule)) <= {"-", ":"}
    return body


def expected_rows(cfg: FlightConfig) -> list[tuple[str, ...]]:
    return [d.row(cfg) for d in FAILSAFES]


@PAGES
def test_failsafe_table_is_the_failsafe_list(page: Path):
    got = readme_failsafe_rows(page.read_text(encoding="utf-8"))
    want = expected_rows(read_flight_config())  # the thresholds as configs/flight.toml sets them
    table = "\n".join("| " + " | ".join(r) + " |" for r in want)
    assert got == want, f"{page.relative_to(ROOT)}'s failsafe table should read:\n{table}"


@PAGES
def test_every_failsafe_the_supervisor_records_is_in_the_table(page: Path):
    kinds = {k.strip("`") for row in readme_failsafe_rows(page.read_text(encoding="utf-8"))
             for k in row[2].split(", ")}
    assert {r.failsafe for r in TRANSITIONS if r.failsafe} | set(KILL_FAILSAFES) <= kinds


def test_the_parser_sees_a_drifted_row():
    text = README.read_text(encoding="utf-8").replace("| land |", "| hover |", 1)
    assert readme_failsafe_rows(text) != expected_rows(read_flight_config())
