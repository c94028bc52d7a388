"""Comparison tables: one row per run, written as CSV and Markdown."""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Sequence

from .files import atomic_path, atomic_write_text
from .result import Result


def summary_rows(results: Sequence[Result]) -> list[dict]:
    """One flat row per result: errors per output, input variation, violation, solver health,
    timing.

    A run that diverged or failed has no error figures of its own; its row holds ``inf``
    there, so that sorting a table by any error puts it last, and ``diverged`` says why.
    """
    rows = []
    for res in results:
        m = res.metrics()
        row = {"experiment": m["experiment"], "controller": m["controller"], "knowledge": m["knowledge"],
               "status": m["status"], "diverged": m["diverged"], "failed": m["failed"]}
        worst = None if m["outcome"]["completed"] else math.inf  # a missing error figure, in a table
        for y, e in m["outputs"].items():
            for key in ("iae", "ise", "max_abs_error", "final_abs_error"):
                row[f"{y}_{key}"] = e[key] if e[key] is not None else worst
        for u, v in m["inputs"].items():
            row[f"{u}_total_variation"] = v["total_variation"]
        violation = m["constraints"]["max_violation"]
        row["max_violation"] = violation if violation is not None else math.inf
        if m["solver"]["solves"]:
            row.update({f"solver_{k}": v for k, v in m["solver"].items()})
        row["step_median_s"] = m["timing"]["controller_step_median_s"]
        row["step_max_s"] = m["timing"]["controller_step_max_s"]
        rows.append(row)
    return rows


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
