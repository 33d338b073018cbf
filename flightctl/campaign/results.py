"""The results table: one Parquet row per run in ``DIR/results/part-NNNNN.parquet`` (a Parquet dataset that
pandas, polars and DuckDB read as one table), ``DIR/campaign.json`` beside it.

Rows are written as they arrive: each is appended at once to ``DIR/results/pending.jsonl`` (one line, one
``write``: a SIGKILL of the command cannot lose a finished run) and moved into a new Parquet part every
``flush_s`` seconds or ``flush_rows`` rows (written to a temporary name and renamed, so a part is whole or
absent). Opening the store moves a left-over journal into a part first, and every row id is read back:
``--resume`` runs exactly the missing ids, and a row seen twice (a kill between a part's rename and the
journal's truncation) is kept once.
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from flightctl.campaign.spec import METRIC_COLUMNS, Campaign

ARROW_TYPES = {"bool": pa.bool_(), "int64": pa.int64(), "float64": pa.float64(), "string": pa.string(),
               "json": pa.string()}


def schema(c: Campaign) -> pa.Schema:
    fields = [pa.field("run_id", pa.string()), pa.field("scenario", pa.string()),
              pa.field("controller", pa.string()), pa.field("plant", pa.string()), pa.field("seed", pa.int64()),
              pa.field("sample", pa.int64())]
    fields += [pa.field(f.key, ARROW_TYPES[f.kind]) for f in c.factors]
    fields += [pa.field(m, pa.float64()) for m in METRIC_COLUMNS]
    fields += [pa.field("duration_s", pa.float64()), pa.field("overruns", pa.int64()),
               pa.field("fallbacks", pa.int64()), pa.field("status", pa.string()), pa.field("error", pa.string()),
               pa.field("wall_s", pa.float64()), pa.field("git_revision", pa.string()),
               pa.field("config_hash", pa.string())]
    return pa.schema(fields)


def _json_line(row: dict[str, Any]) -> str:
    return json.dumps({k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in row.items()},
                      allow_nan=True) + "\n"


def _row_from_json(d: dict[str, Any], sch: pa.Schema) -> dict[str, Any]:
    return {f.name: d.get(f.name) for f in sch}


class ResultStore:
    """Append-only results of one campaign directory."""

    def __init__(self, out_dir: str | Path, sch: pa.Schema, flush_s: float = 2.0, flush_rows: int = 500) -> None:
        self.dir = Path(out_dir) / "results"
        self.dir.mkdir(parents=True, exist_ok=True)
        self.schema = sch
        self.flush_s = flush_s
        self.flush_rows = flush_rows
        self.journal_path = self.dir / "pending.jsonl"
        self._buffer: list[dict[str, Any]] = []
        self._last_flush = time.monotonic()
        self._next_part = self._count_parts()
        self.ids: set[str] = set()
        self.counts = {"ok": 0, "failed": 0}
        for part in sorted(self.dir.glob("part-*.parquet")):
            t = pq.read_table(part, columns=["run_id", "status"])
            for rid, st in zip(t.column("run_id").to_pylist(), t.column("status").to_pylist(), strict=True):
                if rid not in self.ids:
                    self.ids.add(rid)
                    self.counts[st] = self.counts.get(st, 0) + 1
        self._recover_journal()
        self._journal = self.journal_path.open("a", encoding="utf-8")

    def _count_parts(self) -> int:
        nums = [int(p.stem.split("-")[1]) for p in self.dir.glob("part-*.parquet")]
        return max(nums) + 1 if nums else 0

    def _recover_journal(self) -> None:
        if not self.journal_path.exists():
            return
        rows = []
        for line in self.journal_path.read_text(encoding="utf-8").splitlines():
            try:
                d = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut by the kill: that run was in flight, it runs again
            if d.get("run_id") not in self.ids:
                rows.append(_row_from_json(d, self.schema))
                self.ids.add(d["run_id"])
                self.counts[d["status"]] = self.counts.get(d["status"], 0) + 1
        if rows:
            self._write_part(rows)
        self.journal_path.unlink()

    def _write_part(self, rows: list[dict[str, Any]]) -> None:
        table = pa.Table.from_pylist(rows, schema=self.schema)
        final = self.dir / f"part-{self._next_part:05d}.parquet"
        tmp = final.with_suffix(".tmp")
        pq.write_table(table, tmp)
        os.replace(tmp, final)
        self._next_part += 1

    def add(self, row: dict[str, Any]) -> None:
        rid = row["run_id"]
        if rid in self.ids:
            return
        self._journal.write(_json_line(row))
        self._journal.flush()
        self.ids.add(rid)
        self.counts[row["status"]] = self.counts.get(row["status"], 0) + 1
        self._buffer.append({f.name: row.get(f.name) for f in self.schema})
        if len(self._buffer) >= self.flush_rows or time.monotonic() - self._last_flush >= self.flush_s:
            self.flush()

    def flush(self) -> None:
        if self._buffer:
            self._write_part(self._buffer)
            self._buffer = []
            self._journal.seek(0)
            self._journal.truncate()
        self._last_flush = time.monotonic()

    def close(self) -> None:
        self.flush()
        self._journal.close()
        if self.journal_path.exists() and self.journal_path.stat().st_size == 0:
            self.journal_path.unlink()


def _empty_like(out_dir: str | Path) -> pa.Table:
    """No part yet (killed before the first flush): the schema from the campaign's config."""
    from flightctl.campaign.spec import load_campaign_data

    meta = json.loads((Path(out_dir) / "campaign.json").read_text(encoding="utf-8"))
    return schema(load_campaign_data(meta["config"], meta.get("file", "campaign.json"))).empty_table()


def read_results(out_dir: str | Path) -> pa.Table:
    """Every row of a campaign directory (parts and a left-over journal), one per run id."""
    d = Path(out_dir) / "results"
    parts = sorted(d.glob("part-*.parquet"))
    journal = d / "pending.jsonl"
    if not parts and not journal.exists():
        raise FileNotFoundError(f"{d}: no results (part-*.parquet)")
    tables = [pq.read_table(p) for p in parts]
    table = pa.concat_tables(tables, promote_options="default") if tables else _empty_like(out_dir)
    if journal.exists():
        rows = []
        for line in journal.read_text(encoding="utf-8").splitlines():
            try:
                rows.append(_row_from_json(json.loads(line), table.schema))
            except json.JSONDecodeError:
                continue
        if rows:
            table = pa.concat_tables([table, pa.Table.from_pylist(rows, schema=table.schema)])
    ids = table.column("run_id").to_pylist()
    seen: set[str] = set()
    keep = []
    for i, rid in enumerate(ids):
        if rid not in seen:
            seen.add(rid)
            keep.append(i)
    return table.take(keep) if len(keep) != len(ids) else table
