"""Comparison tables: one row per run, written as CSV and Markdown."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Sequence

from .result import Result


def summary_rows(results: Sequence[Result]) -> list[dict]:
    """One flat row per result: errors per output, input variation, violation, timing."""
    rows = []
    for res in results:
        m = res.metrics()
        row = {"experiment": m["experiment"], "controller": m["controller"], "knowledge": m["knowledge"],
               "status": m["status"]}
        for y, e in m["outputs"].items():
            for key in ("iae", "ise", "max_abs_error", "final_abs_error"):
                row[f"{y}_{key}"] = e[key]
        for u, v in m["inputs"].items():
            row[f"{u}_total_variation"] = v["total_variation"]
        row["max_violation"] = m["constraints"]["max_violation"]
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
    """Write ``<stem>.csv`` and ``<stem>.md`` in ``out_dir``; returns both paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    columns: list[str] = []
    for row in rows:
        columns += [c for c in row if c not in columns]
    csv_path, md_path = out_dir / f"{stem}.csv", out_dir / f"{stem}.md"
    with csv_path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)
    md_path.write_text(markdown_table(rows))
    return csv_path, md_path
