"""The README's failsafe table is the supervisor's failsafe list (the ground station's losses included)."""

from __future__ import annotations

from pathlib import Path

from flightctl.runtime.flight import FAILSAFES, KILL_FAILSAFES, TRANSITIONS, FlightConfig, read_flight_config

README = Path(__file__).resolve().parents[3] / "README.md"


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


def test_readme_failsafe_table_is_the_failsafe_list():
    got = readme_failsafe_rows(README.read_text(encoding="utf-8"))
    want = expected_rows(read_flight_config())  # the thresholds as configs/flight.toml sets them
    table = "\n".join("| " + " | ".join(r) + " |" for r in want)
    assert got == want, f"README.md's failsafe table should read:\n{table}"


def test_every_failsafe_the_supervisor_records_is_in_the_readme():
    kinds = {k.strip("`") for row in readme_failsafe_rows(README.read_text(encoding="utf-8"))
             for k in row[2].split(", ")}
    assert {r.failsafe for r in TRANSITIONS if r.failsafe} | set(KILL_FAILSAFES) <= kinds


def test_the_parser_sees_a_drifted_row():
    text = README.read_text(encoding="utf-8").replace("| land |", "| hover |", 1)
    assert readme_failsafe_rows(text) != expected_rows(read_flight_config())
