"""Which code and which configs made each row of a campaign: every row records its git revision and the hash
of the config files its run read; ``--resume`` by newer code keeps the older rows' record (and
``campaign.json``'s history); the report says when a campaign mixes revisions or configs."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from flightctl.campaign import worker
from flightctl.campaign.executor import Executor
from flightctl.campaign.report import campaign_report
from flightctl.campaign.results import read_results
from flightctl.campaign.runner import execute
from flightctl.campaign.spec import expand, load_campaign
from flightctl.config import CONFIG_DIR_ENV, configs_dir

CAMPAIGN = """
[campaign]
name = "rev"
scenario = "hover"
controllers = ["hybrid"]
duration_s = 0.05
seeds = 4
"""

OLD, NEW = "a" * 40, "b" * 40


@pytest.fixture()
def campaign(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):  # type: ignore[no-untyped-def]
    monkeypatch.setenv(CONFIG_DIR_ENV, "")
    p = tmp_path / "rev.toml"
    p.write_text(CAMPAIGN)
    return load_campaign(p)


def _revision(monkeypatch: pytest.MonkeyPatch, rev: str | None) -> None:
    """The code is at ``rev`` (the workers run in this process: ``Executor(workers=0)``)."""
    import flightctl.campaign.runner as runner

    monkeypatch.setattr(worker, "code_revision", lambda: rev)
    monkeypatch.setattr(runner, "code_revision", lambda: rev)


def test_every_row_records_its_revision_and_config_hash(campaign, tmp_path: Path,  # type: ignore[no-untyped-def]
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    _revision(monkeypatch, OLD)
    execute(campaign, expand(campaign), tmp_path / "out", Executor(workers=0), progress=False)
    t = read_results(tmp_path / "out")
    assert t.column("git_revision").to_pylist() == [OLD] * 4
    hashes = set(t.column("config_hash").to_pylist())
    assert len(hashes) == 1 and len(next(iter(hashes))) == 64  # the same files for every run: sha256
    doc, human = campaign_report(tmp_path / "out")
    assert doc["provenance"] == {"git_revision": {OLD: 4}, "config_hash": {next(iter(hashes)): 4}, "mixed": []}
    assert "WARNING" not in human


def test_the_config_hash_follows_the_files_a_run_reads(campaign, tmp_path: Path,  # type: ignore[no-untyped-def]
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    run = expand(campaign)[0]
    before = worker.execute_run(run)["config_hash"]
    user = tmp_path / "conf"
    user.mkdir()
    paper = (configs_dir() / "paper.toml").read_text()
    (user / "paper.toml").write_text(paper.replace("\ngain = 0.9 ", "\ngain = 0.8 ", 1))
    monkeypatch.setenv(CONFIG_DIR_ENV, str(user))
    after = worker.execute_run(run)["config_hash"]
    assert after != before
    (user / "paper.toml").write_text(paper)
    assert worker.execute_run(run)["config_hash"] == before  # the content counts, not where it lies


def test_resume_by_newer_code_keeps_what_the_older_code_made(campaign, tmp_path: Path,  # type: ignore[no-untyped-def]
                                                             monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "out"
    runs = expand(campaign)
    _revision(monkeypatch, OLD)
    execute(campaign, runs[:2], out, Executor(workers=0), progress=False)  # stopped after two runs
    first = json.loads((out / "campaign.json").read_text())
    _revision(monkeypatch, NEW)
    res = execute(campaign, runs, out, Executor(workers=0), resume=True, progress=False)
    assert (res.skipped, res.ok) == (2, 2)
    meta = json.loads((out / "campaign.json").read_text())
    assert meta["git_revision"] == OLD and meta["started"] == first["started"]  # the campaign's start, kept
    assert [s["git_revision"] for s in meta["sessions"]] == [OLD, NEW]
    assert [s["runs_done"] for s in meta["sessions"]] == [2, 2]
    t = read_results(out)
    by_id = dict(zip(t.column("run_id").to_pylist(), t.column("git_revision").to_pylist(), strict=True))
    assert [by_id[r.run_id] for r in runs] == [OLD, OLD, NEW, NEW]
    doc, human = campaign_report(out)
    assert doc["provenance"]["git_revision"] == {OLD: 2, NEW: 2} and doc["provenance"]["mixed"] == ["git_revision"]
    assert f"WARNING: the rows were made by 2 code revisions: {OLD[:10]} (2 rows), {NEW[:10]} (2 rows)" in human


def test_rows_from_before_rows_recorded_a_revision_are_unrecorded(campaign, tmp_path: Path,  # type: ignore[no-untyped-def]
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "out"
    runs = expand(campaign)
    _revision(monkeypatch, NEW)
    execute(campaign, runs[:2], out, Executor(workers=0), progress=False)
    # as an older flightctl wrote them: no revision columns, a campaign.json without sessions
    part = next((out / "results").glob("part-*.parquet"))
    t = pq.read_table(part)
    pq.write_table(t.drop_columns(["git_revision", "config_hash"]), part)
    meta = json.loads((out / "campaign.json").read_text())
    del meta["sessions"]
    (out / "campaign.json").write_text(json.dumps(meta))
    execute(campaign, runs, out, Executor(workers=0), resume=True, progress=False)
    meta = json.loads((out / "campaign.json").read_text())
    assert [s["git_revision"] for s in meta["sessions"]] == [NEW, NEW]
    assert meta["sessions"][0]["runs_done"] is None  # what the first session ran was not recorded
    table = read_results(out)
    assert isinstance(table, pa.Table) and table.num_rows == 4
    doc, human = campaign_report(out)
    assert doc["provenance"]["git_revision"] == {"unrecorded": 2, NEW: 2}
    assert "mixed" in doc["provenance"] and "git_revision" in doc["provenance"]["mixed"]
    assert "unrecorded (2 rows)" in human
