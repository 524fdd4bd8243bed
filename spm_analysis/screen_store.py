"""The screen's results: a Parquet dataset (a directory of part files, pyarrow), one row per
task, keyed by the task's key (spm_analysis.screen_task.ScreenTask.key).

Rows are written as they arrive, a part file every FLUSH_ROWS rows or FLUSH_SECONDS, each
part written to a temporary name and renamed into place, so a screen stopped at any moment
(Ctrl-C, a killed client) leaves only whole part files: a rerun reads them and computes only
what is missing. A key is stored once: a row whose key is already stored is dropped (a
task retried after a lost worker may report twice). Rows with `error` set are kept (the
report lists them) but do not count as done: a rerun computes them again, and the newer row
wins when the dataset is read. `keep_only` drops the rows a screen no longer uses (results of
older code or parameters), so that the directory holds one row per contingency and kind.

Any Parquet reader opens the directory (pyarrow.dataset, pandas.read_parquet, polars,
DuckDB's read_parquet('DIR/*.parquet')).
"""

from __future__ import annotations

import logging
import math
import os
import time
import uuid
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

LOG = logging.getLogger(__name__)

FLUSH_ROWS = 16
FLUSH_SECONDS = 30.0

SCHEMA = pa.schema([
    ("key", pa.string()), ("scenario", pa.string()), ("contingency", pa.string()),
    ("contingency_kind", pa.string()), ("description", pa.string()),
    ("controller", pa.string()), ("is_fault", pa.bool_()), ("options", pa.string()),
    ("software_version", pa.string()), ("error", pa.string()),
    ("stable", pa.bool_()), ("t_loss", pa.float64()), ("loss_machines", pa.string()),
    ("loss_reason", pa.string()), ("max_angle_dev_deg", pa.float64()),
    ("sigma_env", pa.float64()), ("zeta_min", pa.float64()), ("f_zeta_min_hz", pa.float64()),
    ("f_dominant_hz", pa.float64()), ("settling_s", pa.float64()),
    ("v_min_post", pa.float64()), ("v_recovery_s", pa.float64()),
    ("efd_effort", pa.float64()), ("efd_max", pa.float64()), ("u_max_abs", pa.float64()),
    ("cct", pa.float64()), ("cct_hi", pa.float64()), ("cct_censored", pa.string()),
    ("cct_runs", pa.int64()), ("critical_machine", pa.string()),
    ("simulated_s", pa.float64()), ("cpu_s", pa.float64()), ("wall_s", pa.float64()),
    ("worker", pa.string()), ("finished_unix", pa.float64()),
])
RESULT_COLUMNS = tuple(SCHEMA.names)
_DEFAULTS = {pa.string(): "", pa.bool_(): False, pa.float64(): math.nan, pa.int64(): 0}


class StoreError(RuntimeError):
    """The results directory cannot be read or written."""


def _complete(row: dict[str, Any]) -> dict[str, Any]:
    """The row with every column (an error row lacks the measures)."""
    unknown = sorted(set(row) - set(RESULT_COLUMNS))
    if unknown:
        raise StoreError(f"result row has unknown columns {unknown}")
    return {f.name: row.get(f.name, _DEFAULTS[f.type]) for f in SCHEMA}


class ResultStore:
    """Append-only rows in DIR/*.parquet (see the module docstring)."""

    def __init__(self, directory: str | Path):
        self.directory = Path(directory)
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise StoreError(f"{self.directory}: cannot create ({exc.strerror})") from exc
        self._pending: list[dict[str, Any]] = []
        self._last_flush = time.monotonic()
        rows = self.read_rows()
        self.done = {r["key"] for r in rows if not r["error"]}
        self._stored = {r["key"] for r in rows}

    def parts(self) -> list[Path]:
        return sorted(self.directory.glob("part-*.parquet"))

    def read_rows(self) -> list[dict[str, Any]]:
        """Every stored row, one per key (the newest part's row where a key was stored
        again after an error)."""
        by_key: dict[str, dict[str, Any]] = {}
        for part in self.parts():
            try:
                table = pq.read_table(part, schema=SCHEMA)
            except (OSError, pa.ArrowException) as exc:
                raise StoreError(f"{part}: not a readable Parquet part of a screen ({exc}); "
                                 f"move it away to go on") from exc
            for row in table.to_pylist():
                old = by_key.get(row["key"])
                if old is None or (old["error"] and not row["error"]):
                    by_key[row["key"]] = row
        return list(by_key.values())

    def add(self, row: dict[str, Any]) -> bool:
        """Queue a row for writing; False (and nothing written) if its key is done."""
        key = row["key"]
        if key in self.done or (row.get("error") and key in self._stored):
            LOG.debug("result %s already stored", key)
            return False
        row = _complete({**row, "finished_unix": time.time()})
        self._pending.append(row)
        self._stored.add(key)
        if not row["error"]:
            self.done.add(key)
        if (len(self._pending) >= FLUSH_ROWS
                or time.monotonic() - self._last_flush >= FLUSH_SECONDS):
            self.flush()
        return True

    def add_all(self, rows: Iterable[dict[str, Any]]) -> None:
        for row in rows:
            self.add(row)
        self.flush()

    def flush(self) -> None:
        """Write the queued rows as one part file (atomically: temporary name, rename)."""
        self._last_flush = time.monotonic()
        if not self._pending:
            return
        table = pa.Table.from_pylist(self._pending, schema=SCHEMA)
        name = f"part-{time.time_ns():020d}-{uuid.uuid4().hex[:8]}.parquet"
        tmp = self.directory / f".{name}.tmp"
        try:
            pq.write_table(table, tmp)
            os.replace(tmp, self.directory / name)
        except OSError as exc:
            raise StoreError(f"{self.directory}: cannot write results ({exc.strerror})") from exc
        LOG.debug("wrote %d rows to %s", len(self._pending), name)
        self._pending = []

    def keep_only(self, keys: set[str]) -> int:
        """Rewrite the dataset with the rows of these keys alone (results of older code,
        parameters or options dropped), as one part; the number of rows dropped. The new part
        is in place before the old ones go, and a key read twice is one row, so a stop in
        between loses nothing."""
        self.flush()
        old = self.parts()
        rows = self.read_rows()
        kept = [r for r in rows if r["key"] in keys]
        if len(kept) == len(rows):
            return 0
        self._pending = kept
        self.flush()
        for part in old:
            part.unlink()
        self.done = {r["key"] for r in kept if not r["error"]}
        self._stored = {r["key"] for r in kept}
        return len(rows) - len(kept)
