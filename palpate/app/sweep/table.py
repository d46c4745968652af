"""A sweep's records and its table: one row per case in ``results.csv`` (appended as cases
finish), and a record without its timing fields for determinism checks."""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path

from palpate.fileio import atomic_write_text


def flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        elif isinstance(v, (list, tuple)):
            out[key] = json.dumps(v)
        else:
            out[key] = v
    return out



#: Record fields that measure time or place, not the survey: excluded from determinism checks.
TIMING_KEYS = ("wall_time_s", "real_time_factor", "case_wall_time_s", "simulation_wall_time_s",
               "case_cpu_time_s", "cpu_time_s", "real_time_factor_cpu", "worker", "finished_at")


# ---- the table -----------------------------------------------------------------------------------
_ROW_COLUMNS = ("id", "sim_id", "status", "surface", "surface_name", "mesh", "grid", "lines",
                "points", "seed", "method", "overrides")
_TAIL_COLUMNS = ("simulation_wall_time_s", "case_wall_time_s", "case_cpu_time_s", "worker",
                 "finished_at", "error", "traceback")


def table_row(record: dict) -> dict:
    """The flat CSV row of a case record: the case row, every metric (dotted names; lists as
    JSON), the wall times and the error."""
    row = {"id": record["id"], "sim_id": record["sim_id"], "status": record["status"]}
    r = record["row"]
    for k in _ROW_COLUMNS[3:]:
        v = r.get(k, "")
        row[k] = json.dumps(v, sort_keys=True) if isinstance(v, (dict, list)) else v
    for k, v in sorted(r.get("vary", {}).items()):
        row[f"vary.{k}"] = json.dumps(v)
    row.update({f"metrics.{k}": v for k, v in flatten(record.get("metrics", {})).items()})
    for k in _TAIL_COLUMNS:
        row[k] = record.get(k, "")
    return row


def _columns(rows: list[dict]) -> list[str]:
    cols: list[str] = []
    seen = set()
    for r in rows:
        for k in r:
            if k not in seen:
                seen.add(k)
                cols.append(k)
    head = [c for c in cols if c not in _TAIL_COLUMNS]
    return head + [c for c in _TAIL_COLUMNS if c in seen]


def _csv_text(columns: list[str], rows: list[dict], header: bool = True) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=columns, restval="", extrasaction="raise",
                       lineterminator="\n")
    if header:
        w.writeheader()
    for r in rows:
        w.writerow(r)
    return buf.getvalue()


class ResultsTable:
    """``results.csv``: rewritten (atomically) from the kept records, then one row appended per
    finished case (the header is rewritten when a case brings new columns)."""

    def __init__(self, path: Path, records: list[dict]):
        self.path = path
        self.rows = [table_row(r) for r in records]
        self.columns = _columns(self.rows)
        self.rewrite()

    def rewrite(self) -> None:
        atomic_write_text(self.path, _csv_text(self.columns, self.rows))

    def add(self, record: dict) -> None:
        row = table_row(record)
        self.rows.append(row)
        if set(row) <= set(self.columns):
            with open(self.path, "a", encoding="utf-8") as f:
                f.write(_csv_text(self.columns, [row], header=False))
                f.flush()
                os.fsync(f.fileno())
        else:
            self.columns = _columns(self.rows)
            self.rewrite()

    def finish(self, order: list[str]) -> None:
        """Rewrite in spec order (the cases of this spec first, then older ones)."""
        rank = {cid: i for i, cid in enumerate(order)}
        self.rows.sort(key=lambda r: rank.get(r["id"], len(rank)))
        self.columns = _columns(self.rows)
        self.rewrite()


def read_results(path: str | os.PathLike) -> list[dict]:
    """The rows of a results.csv (strings, as csv reads them)."""
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))



def comparable(record: dict) -> dict:
    """A record without the fields that measure time or place (for determinism checks)."""
    def strip(d):
        if isinstance(d, dict):
            return {k: strip(v) for k, v in d.items() if k not in TIMING_KEYS}
        return d
    return strip(record)
