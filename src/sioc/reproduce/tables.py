"""Small writers for the reproduction tables: Markdown and CSV, and number formatting."""
from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from ..results import atomic_write_text

__all__ = ["markdown_table", "write_csv", "fmt"]


def markdown_table(rows, header) -> str:
    """A GitHub Markdown table (cells converted with ``str``)."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def write_csv(path: Path, header, rows) -> None:
    """Write ``header`` and ``rows`` as CSV (RFC 4180 quoting via :mod:`csv`), atomically.

    Cells are converted with ``str``; a cell containing a comma, quote or newline
    (e.g. ``IOC tuned (Q=4e12, Qv=3e7)``) is quoted, so ``csv.reader`` reads back
    exactly ``len(header)`` fields per row.
    """
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([str(c) for c in header])
    w.writerows([str(c) for c in r] for r in rows)
    atomic_write_text(path, buf.getvalue())


def fmt(x, spec: str = "{:.3e}") -> str:
    """``spec.format(x)`` for a finite number, else ``"n/a"``."""
    return spec.format(x) if isinstance(x, (int, float, np.floating, np.integer)) and np.isfinite(x) else "n/a"
