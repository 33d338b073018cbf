"""``flightctl campaign run``: validate, expand, skip what ``DIR`` already holds, fan the rest out to the
executor in small batches, write every row as it comes back.

``DIR/campaign.json`` describes the campaign as it was started (its config, the code revision, the machine);
``sessions`` lists every ``campaign run`` on it, the first and each ``--resume``, with its own revision,
machine, executor and how many runs it did. A resume adds a session and leaves the rest as it was."""

from __future__ import annotations

import json
import os
import platform
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from flightctl import __version__
from flightctl.campaign.executor import Executor, progress_bar
from flightctl.campaign.results import ResultStore, schema
from flightctl.campaign.spec import Campaign, RunSpec, expand, load_campaign
from flightctl.campaign.worker import code_revision, execute_batch
from flightctl.config import ConfigError


@dataclass(frozen=True)
class CampaignResult:
    runs: int
    ok: int
    failed: int
    skipped: int
    wall_s: float
    results: str
    executor: dict[str, Any]

    def doc(self) -> dict[str, Any]:
        done = self.runs - self.skipped
        return {"runs": self.runs, "ok": self.ok, "failed": self.failed, "skipped": self.skipped,
                "wall_s": self.wall_s, "runs_per_s": done / self.wall_s if self.wall_s > 0 else 0.0,
                "results": self.results, "executor": self.executor}


def machine() -> dict[str, Any]:
    return {"hostname": platform.node(), "platform": platform.platform(), "python": platform.python_version(),
            "cpus": os.cpu_count()}


def batches(runs: list[RunSpec], size: int) -> list[list[RunSpec]]:
    return [runs[i:i + size] for i in range(0, len(runs), size)]


def auto_batch(n_runs: int, workers: int) -> int:
    """1 run per task for small campaigns (finest streaming), 4 when each worker has dozens (the per-task
    cost of the scheduler, a few ms, is then about 1 % of a task; bench/campaign.py)."""
    per_worker = n_runs / max(1, workers)
    return 1 if per_worker < 20 else 2 if per_worker < 80 else 4


def _meta_path(out: Path) -> Path:
    return out / "campaign.json"


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def _write_meta(out: Path, meta: dict[str, Any]) -> None:
    meta_file = _meta_path(out)
    tmp = meta_file.with_suffix(".tmp")
    tmp.write_text(json.dumps(meta, indent=2), encoding="utf-8")
    os.replace(tmp, meta_file)


_SESSION_KEYS = ("started", "finished", "flightctl_version", "git_revision", "machine", "executor")


def prepare(c: Campaign, out: Path, resume: bool, n_runs: int, executor: Executor) -> dict[str, Any]:
    """``campaign.json`` for this run: a new one, or (``resume``) the one in ``out`` with this run added
    to its ``sessions`` (each run of ``campaign run`` on the folder: revision, machine, executor, runs);
    ConfigError when ``out`` holds another campaign, or one without ``--resume``."""
    meta_file = _meta_path(out)
    old: dict[str, Any] | None = None
    if meta_file.exists():
        old = json.loads(meta_file.read_text(encoding="utf-8"))
        if not resume:
            raise ConfigError(out, "--out", "already holds a campaign: pass --resume to finish it, or another DIR")
        if old.get("config") != c.raw:
            raise ConfigError(out, "--resume", f"the campaign there is not the one in {c.file} (config differs)")
    elif resume and (out / "results").exists():
        raise ConfigError(out, "--resume", "no campaign.json in DIR")
    out.mkdir(parents=True, exist_ok=True)
    session: dict[str, Any] = {"started": _now(), "finished": None, "flightctl_version": __version__,
                               "git_revision": code_revision(), "machine": machine(),
                               "executor": executor.describe(), "runs_done": None}
    meta: dict[str, Any]
    if old is None:
        meta = {"name": c.name, "file": c.file, "config": c.raw, "runs": n_runs, "results": "results/part-*.parquet"}
        meta.update({k: session[k] for k in _SESSION_KEYS if k != "finished"})
        meta["sessions"] = []
    else:
        meta = old
        if "sessions" not in meta:  # written before campaign.json kept its sessions: the first one, as recorded
            meta["sessions"] = [{k: meta.get(k) for k in _SESSION_KEYS} | {"runs_done": None}]
    meta["runs"] = n_runs
    meta["sessions"].append(session)
    _write_meta(out, meta)
    return meta


def run_campaign(config: str | Path, out: str | Path, workers: int | None = None, address: str | None = None,
                 resume: bool = False, progress: bool = True, batch: int | None = None) -> CampaignResult:
    c = load_campaign(config)
    runs = expand(c)
    return execute(c, runs, Path(out), Executor(workers, address), resume=resume, progress=progress, batch=batch)


def execute(c: Campaign, runs: list[RunSpec], out: Path, executor: Executor, resume: bool = False,
            progress: bool = True, batch: int | None = None) -> CampaignResult:
    t0 = time.perf_counter()
    meta = prepare(c, out, resume, len(runs), executor)
    store = ResultStore(out, schema(c))
    todo = [r for r in runs if r.run_id not in store.ids]
    skipped = len(runs) - len(todo)
    bar = progress_bar(len(runs), c.name, progress)
    bar.update(skipped)
    before = dict(store.counts)
    bar.set_postfix(failed=before.get("failed", 0), refresh=False)
    session = meta["sessions"][-1]
    try:
        with executor:
            session["executor"] = executor.describe()
            size = batch or c.batch or auto_batch(len(todo), executor.workers or 1)
            for _, rows in executor.imap_unordered(execute_batch, batches(todo, size)):
                for row in rows:
                    store.add(row)
                bar.update(len(rows))
                bar.set_postfix(failed=store.counts.get("failed", 0), refresh=False)
    finally:
        store.close()
        bar.close()
    wall = time.perf_counter() - t0
    ok = store.counts.get("ok", 0) - before.get("ok", 0)
    failed = store.counts.get("failed", 0) - before.get("failed", 0)
    session.update({"finished": _now(), "runs_done": ok + failed})
    meta.update({"finished": session["finished"], "ok": store.counts.get("ok", 0),
                 "failed": store.counts.get("failed", 0), "rows": len(store.ids)})
    if len(meta["sessions"]) == 1:
        meta["executor"] = session["executor"]  # the campaign's own: as its first session ran it
    _write_meta(out, meta)
    return CampaignResult(len(runs), ok, failed, skipped, wall, str(out / "results"), session["executor"])
