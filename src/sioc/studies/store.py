"""The study's Parquet dataset: one file per case, written atomically as the case finishes.

Layout of a study directory ``out``::

    out/study.json             # spec name, source, number of cases, counts by status
    out/spec.toml              # the spec as run (copy)
    out/rows/<key>.parquet     # one row per finished case (pyarrow; written tmp + os.replace)
    out/errors/<key>.json      # a case whose task raised after its retries (not a row: rerun it)
    out/results/<key>.npz|csv|json   # the full Result, with ``save_results = true``

A row file exists only when it is complete (atomic rename), so the set of row files is the
set of finished cases: ``--resume`` skips exactly those keys, and :func:`write_row` never
writes a key twice (a retried case that finishes twice is recorded once).
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path

from ..errors import SiocError

__all__ = ["StudyStore", "StudyDirError"]


class StudyDirError(SiocError, ValueError):
    """The output directory already holds another study's rows (use --resume or --overwrite)."""


class StudyStore:
    """Rows of one study under ``root`` (see the module docstring)."""

    def __init__(self, root):
        self.root = Path(root)
        self.rows_dir = self.root / "rows"
        self.errors_dir = self.root / "errors"
        self.results_dir = self.root / "results"

    def prepare(self, *, resume: bool, overwrite: bool) -> None:
        """Create the directories; StudyDirError if rows exist and neither resume nor overwrite."""
        existing = self.completed_keys()
        if existing and not (resume or overwrite):
            raise StudyDirError(f"{self.root} already holds {len(existing)} finished case(s); pass --resume to "
                                "continue that study or --overwrite to start again")
        if overwrite and not resume:
            for d in (self.rows_dir, self.errors_dir, self.results_dir):
                if d.is_dir():
                    for f in d.iterdir():
                        f.unlink()
        for d in (self.rows_dir, self.errors_dir):
            d.mkdir(parents=True, exist_ok=True)

    def completed_keys(self) -> set[str]:
        """Keys with a complete row file."""
        if not self.rows_dir.is_dir():
            return set()
        return {f.name[:-8] for f in self.rows_dir.iterdir() if f.name.endswith(".parquet")}

    def row_path(self, key: str) -> Path:
        return self.rows_dir / f"{key}.parquet"

    def write_row(self, row: dict) -> bool:
        """Write ``row`` (a flat dict with ``key``) atomically; False if that key is already stored."""
        import pyarrow as pa
        import pyarrow.parquet as pq
        path = self.row_path(row["key"])
        if path.exists():
            return False
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        pq.write_table(pa.Table.from_pylist([row]), tmp)
        os.replace(tmp, path)
        err = self.errors_dir / f"{row['key']}.json"
        if err.exists():
            err.unlink()
        return True

    def write_error(self, key: str, params: dict, exc: BaseException) -> None:
        """Record a case whose task raised after its retries (not a row, so a rerun retries it)."""
        from ..results import atomic_write_text
        atomic_write_text(self.errors_dir / f"{key}.json", json.dumps(
            {"key": key, "params": {k: (v if not (isinstance(v, float) and not math.isfinite(v)) else str(v))
                                    for k, v in params.items()},
             "error": f"{type(exc).__name__}: {exc}"}, indent=2) + "\n")

    def table(self):
        """All rows as one pyarrow Table, deduplicated by key (first file wins), sorted by key."""
        import pyarrow as pa
        import pyarrow.parquet as pq
        files = sorted(self.rows_dir.glob("*.parquet")) if self.rows_dir.is_dir() else []
        tables, seen = [], set()
        for f in files:
            t = pq.read_table(f)
            keys = t.column("key").to_pylist()
            if keys and keys[0] not in seen:
                seen.update(keys)
                tables.append(t)
        if not tables:
            return pa.table({})
        return pa.concat_tables(tables, promote_options="default")

    def rows(self) -> list[dict]:
        """All rows as dicts (deduplicated by key)."""
        return self.table().to_pylist()
