"""Comparison tables: one row per run, written as CSV and Markdown."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Sequence

import numpy as np

from mfpc_casadi.core.files import atomic_path, atomic_write_text
from mfpc_casadi.engine.result import Result


def summary_rows(results: Sequence[Result]) -> list[dict]:
    """One flat row per result (:meth:`~mfpc_casadi.engine.metrics.Metrics.flat`): labels, outcome,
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

    Each file is written atomically (:mod:`mfpc_casadi.core.files`): an interrupted write leaves the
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


#: What a compact comparison table shows of each variable, in this order (``<y>.iae``: each
#: output's IAE; ``<u>.chattering``: each input's chattering flag, where the metrics have it).
COMPACT_SUFFIXES = (".iae", ".chattering", ".total_variation")


def compact_columns(columns: Sequence[str], extra: Sequence[str] = ()) -> list[str]:
    """The metric columns of a compact table, from a table's ``columns``: each output's IAE, each
    input's chattering flag (where present) and total variation, the median controller step
    (``step_median_s``), then ``extra`` (columns asked for, e.g. ``h2.final_abs_error``).

    Parameters
    ----------
    columns : sequence of str
        The columns of a comparison table (one row per run).
    extra : sequence of str
        More columns, after the compact ones (each must be one of ``columns``).

    Examples
    --------
    >>> compact_columns(["controller", "h2.iae", "h2.ise", "u.total_variation", "u.chattering", "step_median_s"],
    ...                 extra=["h2.ise"])
    ['h2.iae', 'u.chattering', 'u.total_variation', 'step_median_s', 'h2.ise']
    """
    columns = list(columns)
    unknown = [c for c in extra if c not in columns]
    if unknown:
        metrics = [c for c in columns if "." in c or c.startswith("step_")]
        raise KeyError(f"no column {', '.join(map(repr, unknown))} in the table; its metric columns: "
                       f"{', '.join(metrics)}")
    chosen = [c for suffix in COMPACT_SUFFIXES for c in columns if c.endswith(suffix) and c.count(".") == 1]
    chosen += [c for c in ("step_median_s",) if c in columns]
    return chosen + [c for c in extra if c not in chosen]


def _is_flag(values) -> bool:
    """A column of True/False (None: unknown), as ``<y>.oscillating`` or ``<u>.chattering``."""
    present = [v for v in values if v is not None and v == v]
    return bool(present) and all(isinstance(v, (bool, np.bool_)) for v in present)


def compact_summary(table, by: Sequence[str] = ("controller", "scenario"), extra: Sequence[str] = ()):
    """Per group of runs: their number, how many diverged or failed, then
    :func:`compact_columns`: the count of runs flagged True for a flag column (chattering), the
    median for a number (IAE, total variation, step time; a diverged run's ``inf`` errors count
    in the median, as in :meth:`~mfpc_casadi.comparison.runner.Comparison.summary`).

    Parameters
    ----------
    table : pandas.DataFrame
        One row per run (:attr:`~mfpc_casadi.comparison.runner.Comparison.table`).
    by : sequence of str
        Grouping columns.
    extra : sequence of str
        More metric columns (medians, or counts for flags).

    Returns
    -------
    pandas.DataFrame
        ``by``, ``knowledge`` (grouped by controller, where the table has it), ``runs``,
        ``diverged``, ``failed``, ``<y>.iae.median``, ``<u>.chattering``,
        ``<u>.total_variation.median``, ``step_median_s.median``, then ``extra``.

    Examples
    --------
    >>> import pandas as pd
    >>> t = pd.DataFrame({"controller": ["PI", "PI", "iP"], "scenario": ["a", "a", "a"], "diverged": [False] * 3,
    ...                   "failed": [False] * 3, "h2.iae": [1.0, 3.0, 2.0], "u.chattering": [True, False, False]})
    >>> row = compact_summary(t).to_dict("records")[0]
    >>> row["runs"], row["h2.iae.median"], row["u.chattering"]
    (2, 2.0, 1)
    >>> list(row)
    ['controller', 'scenario', 'runs', 'diverged', 'failed', 'h2.iae.median', 'u.chattering']
    """
    import pandas as pd

    grouped = table.groupby(list(by), sort=False)
    out = pd.DataFrame({"runs": grouped.size(), "diverged": grouped["diverged"].sum().astype(int),
                        "failed": grouped["failed"].sum().astype(int)})
    if "controller" in by and "knowledge" in table.columns:
        # what each controller knows (a model, set-point preview) belongs beside its figures
        out.insert(0, "knowledge", grouped["knowledge"].first())
    for col in compact_columns(table.columns, extra):
        if _is_flag(table[col]):
            out[col] = table[col].eq(True).groupby([table[b] for b in by], sort=False).sum().astype(int)
        else:
            out[f"{col}.median"] = pd.to_numeric(table[col], errors="coerce").groupby(
                [table[b] for b in by], sort=False).median()
    return out.reset_index()


def compact_rows(rows: Sequence[dict], labels: Sequence[str] = ("experiment", "controller", "knowledge"),
                 extra: Sequence[str] = ()) -> list[dict]:
    """One compact row per run: ``labels``, ``diverged``, ``failed``, then
    :func:`compact_columns` (for tables of single runs, as ``mfpc-casadi compare PLANT``).

    Parameters
    ----------
    rows : sequence of dict
        Flat rows (:func:`summary_rows`).
    labels : sequence of str
        The label columns kept first.
    extra : sequence of str
        More columns.
    """
    columns: list[str] = []
    for row in rows:
        columns += [c for c in row if c not in columns]
    keep = [*labels, "diverged", "failed", *compact_columns(columns, extra)]
    return [{c: row.get(c) for c in keep} for row in rows]
