"""A sweep's rows on disk: DIR/runs.csv, one line appended (and flushed) as each run finishes, and DIR/runs.parquet,
rewritten from all rows (a new file moved over the old, so it is always whole) at most every FLUSH_S and on close.

Opening a directory reads back what an earlier sweep left: the parquet's rows, and the CSV's lines of runs the
parquet had not caught up with (a client killed outright). One sweep at a time holds a directory (a lock file).
"""

from __future__ import annotations

import csv
import fcntl
import os
import time
from collections.abc import Iterable
from pathlib import Path
from typing import IO, Any

import pyarrow as pa
import pyarrow.parquet as pq

from common.errors import InputError

CSV, PARQUET = "runs.csv", "runs.parquet"
FLUSH_S = 2.0
TEXT = ("run_id", "scenario", "method", "preset", "code_version", "model", "worker")  # never read as numbers


def read_rows(directory: Path) -> list[dict[str, Any]]:
    """Every row a sweep wrote to the directory (parquet first, then the CSV's lines it lacks), in the order written."""
    rows: list[dict[str, Any]] = []
    if (directory / PARQUET).exists():
        try:
            rows = pq.read_table(directory / PARQUET).to_pylist()
        except (OSError, pa.ArrowException):
            rows = []  # a parquet cut short: the CSV has every row
    if (directory / CSV).exists():
        seen = {r["run_id"] for r in rows}
        with open(directory / CSV, newline="") as fh:
            for line in csv.DictReader(fh):
                cut = None in line or None in line.values()  # a line cut short by a killed client
                if line.get("run_id") and line["run_id"] not in seen and not cut:
                    rows.append({k: _parse(k, v) for k, v in line.items()})
                    seen.add(line["run_id"])
    return rows


def _parse(key: str, text: str) -> Any:
    if key in TEXT or key.endswith("_label"):
        return text
    if key.endswith("_series"):
        return [float(x) for x in text.split()]
    if text == "":
        return None
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return {"True": True, "False": False}.get(text, text)


def _text(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, list):
        return " ".join(repr(float(x)) for x in value)
    return repr(value) if isinstance(value, float) else str(value)  # repr: the float's every bit


class Store:
    """The rows of one sweep directory, open for appending (a context manager; close writes the parquet)."""

    def __init__(self, directory: Path) -> None:
        directory.mkdir(parents=True, exist_ok=True)
        self.directory = directory
        self._lock: IO[str] | None = open(directory / ".lock", "w")  # held until close
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._lock.close()
            raise InputError(f"{directory} is in use by another sweep") from None
        self.rows = read_rows(directory)
        self.done = {r["run_id"] for r in self.rows}
        self._columns: list[str] = _columns(self.rows)
        self._flushed = -1
        self._flush_at = 0.0
        self._csv = open(directory / CSV, "a", newline="")  # held until close
        if self.rows:
            self._rewrite_csv()  # the union of what the parquet and the CSV held, whole lines only
        self._write_parquet()

    def add(self, row: dict[str, Any]) -> None:
        """Keep a finished run's row: one CSV line now, the parquet within FLUSH_S."""
        self.rows.append(row)
        self.done.add(row["run_id"])
        if any(k not in self._columns for k in row):
            self._columns = _columns(self.rows)
            self._rewrite_csv()
        else:
            if self._csv.tell() == 0:
                csv.writer(self._csv).writerow(self._columns)
            csv.writer(self._csv).writerow(_text(row.get(c)) for c in self._columns)
            self._csv.flush()
        if time.monotonic() >= self._flush_at:
            self._write_parquet()

    def close(self) -> None:
        if self._lock is None:
            return
        self._write_parquet()
        self._csv.close()
        self._lock.close()
        self._lock = None

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _rewrite_csv(self) -> None:
        tmp = self.directory / f".{CSV}.tmp"
        with open(tmp, "w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(self._columns)
            writer.writerows([_text(r.get(c)) for c in self._columns] for r in self.rows)
        os.replace(tmp, self.directory / CSV)
        self._csv.close()
        self._csv = open(self.directory / CSV, "a", newline="")

    def _write_parquet(self) -> None:
        if len(self.rows) == self._flushed:
            return
        start = time.monotonic()
        tmp = self.directory / f".{PARQUET}.tmp"
        pq.write_table(table(self.rows, self._columns), tmp)
        os.replace(tmp, self.directory / PARQUET)
        self._flushed = len(self.rows)
        self._flush_at = time.monotonic() + max(FLUSH_S, 10 * (time.monotonic() - start))


def table(rows: list[dict[str, Any]], columns: Iterable[str]) -> pa.Table:
    """The rows as one Arrow table (a column each, in `columns` order; a row without a column holds null)."""
    return pa.table({c: pa.array([r.get(c) for r in rows]) for c in columns})


def _columns(rows: list[dict[str, Any]]) -> list[str]:
    """The union of the rows' keys, in the order first seen."""
    return list(dict.fromkeys(k for r in rows for k in r))
