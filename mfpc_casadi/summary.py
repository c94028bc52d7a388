"""Comparison tables: one row per run, written as CSV and Markdown."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Sequence

from .files import atomic_path, atomic_write_text
from .result import Result


def summary_rows(results: Sequence[Result]) -> list[dict]:
    """One flat row per result (:meth:`~mfpc_casadi.metrics.Metrics.flat`): labels, outcome,
    ``<output>.<error>``, ``<input>.total_variation``, violation, solver health, timing.

    A run that diverged or failed has no error figures of its own; its row holds ``inf``
    there, so that sorting a table by any error puts it last, and ``diverged``/``failed`` say so.
    """
    return [res.metrics().flat() for res in results]


def _fmt(value) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def markdown_table(rows: Sequence[dict]) -> str:
    """A GitHub-flavoured Markdown table of ``rows`` (columns: the union, in first-seen order)."""
    columns: list[str] = []
    for row in rows:
        columns += [c for c in row if c not in columns]
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(_fmt(row.get(c)) for c in columns) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def write_summary(rows: Sequence[dict], out_dir: Path, stem: str = "summary") -> tuple[Path, Path]:
    """Write ``<stem>.csv`` and ``<stem>.md`` (UTF-8) in ``out_dir``; returns both paths.

    Each file is written atomically (:mod:`mfpc_casadi.files`): an interrupted write leaves the
    previous table, never a truncated one.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    columns: list[str] = []
    for row in rows:
        columns += [c for c in row if c not in columns]
    csv_path, md_path = out_dir / f"{stem}.csv", out_dir / f"{stem}.md"
    with atomic_path(csv_path) as tmp, tmp.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)
    atomic_write_text(md_path, markdown_table(rows))
    return csv_path, md_path
