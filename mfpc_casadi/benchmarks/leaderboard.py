"""The suite's leaderboard: one row per (plant, controller family), a figure per plant.

Columns of :attr:`Leaderboard.table` (and ``leaderboard.csv``):

``plant``, ``controller``
    The benchmark and the family.
``knowledge``
    What the controller knows of the plant (the comparison's column; every MPC is also given the
    sensors' noise standard deviations, the model-free loops are not).
``applies``, ``reason``
    False with the reason when the family cannot be applied (the numbers are then empty); the
    reason also says where the settings came from when they are not tuned.
``rank``
    By ``iae_median`` within the plant (1: best).
``iae_median``, ``iae_worst``
    The median and the worst score of the evaluation's runs (``sum_y IAE_y / s_y``, plant time
    unit; ``inf`` for a diverged or failed run), over the nominal plant and the mismatch grid and
    the evaluation seeds.
``max_violation``
    The worst state- or input-bound violation of the runs (0: none).
``diverged``, ``failed``, ``chattering``, ``oscillating``
    How many runs did each.
``runs``
    The evaluation's runs.
``update_ms``
    The median time of one controller update (median over the runs of each run's median), ms.
``settings``, ``trials``
    Where the settings come from (``tuned here``, ``table``, ``starting point``) and the tuning
    trials behind them (the same budget for every family).

Examples
--------
>>> from mfpc_casadi.benchmarks.suite import SIZES, run_benchmark
>>> board = Leaderboard.from_results([run_benchmark("two_tanks", SIZES["quick"], families=["PI"],
...                                                 progress=False)], SIZES["quick"], 0.0)
>>> row = board.table.iloc[0]
>>> row["plant"], row["controller"], bool(row["applies"]), int(row["runs"])
('two_tanks', 'PI', True, 1)
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from mfpc_casadi.benchmarks.case import NOMINAL
from mfpc_casadi.benchmarks.families import FAMILIES
from mfpc_casadi.benchmarks.scales import output_scale
from mfpc_casadi.comparison.tables import markdown_table, write_summary
from mfpc_casadi.core.files import atomic_path, atomic_write_text


def run_scores(cmp, bench):
    """The score of every run of a comparison of ``bench`` (``sum_y IAE_y / s_y``; ``inf`` for a
    run that diverged or failed).

    Parameters
    ----------
    cmp : Comparison
        The runs.
    bench : Benchmark
        Their benchmark (its controlled outputs and their scales).
    """
    t = cmp.table
    total = sum(t[f"{y}.iae"].astype(float) / output_scale(bench, y) for y in bench.outputs)
    return total.where(t["diverged"] == False, math.inf).where(t["failed"] == False, math.inf)  # noqa: E712


def table_of(results: Sequence, size) -> dict:
    """The tuned-settings table of a ``full`` run (what ``quick`` reads), with its budget and date.

    Parameters
    ----------
    results : sequence of PlantResult
        The benchmarks' results.
    size : SuiteSize
        The run's size (its budget and tuning seed).
    """
    return {
        "budget": size.budget, "date": datetime.date.today().isoformat(), "sampler_seed": 0,
        "tuning_seed": size.tuning_seed, "task": "the full nominal task of each benchmark",
        "settings": {r.benchmark.name: {f: {"params": s.params, "trials": s.trials, "score": s.score,
                                            "date": s.date} for f, s in r.settings.items()} for r in results},
    }


#: The leaderboard's columns, in order.
COLUMNS = ("plant", "controller", "knowledge", "applies", "rank", "iae_median", "iae_worst", "max_violation",
           "diverged", "failed", "chattering", "oscillating", "runs", "update_ms", "settings", "trials", "reason")


def _count(t, suffix: str) -> int:
    cols = [c for c in t.columns if c.endswith(suffix)]
    return int(t[cols].fillna(False).astype(bool).any(axis=1).sum()) if cols else 0


def _row(result, fam: str, scores) -> dict:
    bench = result.benchmark
    if fam in result.reasons:
        return {"plant": bench.name, "controller": fam, "knowledge": "", "applies": False,
                "reason": result.reasons[fam]}
    t = result.comparison.table
    mine = t["controller"] == fam
    rows, s = t[mine], scores[mine]
    settings = result.settings[fam]
    violation = rows["max_violation"].replace(math.inf, np.nan).max() if "max_violation" in rows else np.nan
    return {
        "plant": bench.name, "controller": fam, "knowledge": str(rows["knowledge"].iloc[0]), "applies": True,
        "iae_median": float(np.median(s)), "iae_worst": float(np.max(s)),
        "max_violation": float(violation) if np.isfinite(violation) else 0.0,
        "diverged": int(rows["diverged"].sum()), "failed": int(rows["failed"].sum()),
        "chattering": _count(rows, ".chattering"), "oscillating": _count(rows, ".oscillating"),
        "runs": int(len(rows)), "update_ms": float(np.nanmedian(rows["step_median_s"].astype(float)) * 1e3),
        "settings": settings.source, "trials": settings.trials,
        "reason": "" if settings.source in ("tuned here", "table") else f"settings: {settings.source}",
    }


def _ranked(rows: list[dict]) -> list[dict]:
    by_plant: dict[str, list[dict]] = {}
    for row in rows:
        by_plant.setdefault(row["plant"], []).append(row)
    for group in by_plant.values():
        scored = sorted((r for r in group if r["applies"]), key=lambda r: (r["iae_median"], r["iae_worst"]))
        for k, r in enumerate(scored, start=1):
            r["rank"] = k
    return [{c: r.get(c, "") for c in COLUMNS} for r in rows]


@dataclass
class Leaderboard:
    """The outcome of :func:`~mfpc_casadi.benchmarks.suite.run_benchmarks`.

    Attributes
    ----------
    table : pandas.DataFrame
        One row per (plant, family), columns :data:`COLUMNS` (module docstring).
    results : list of PlantResult
        Per benchmark: its settings, reasons and evaluation comparison.
    size : SuiteSize
        The mode, budget and seeds.
    seconds : float
        Wall-clock time of the suite.
    """

    table: object
    results: list
    size: object
    seconds: float

    @classmethod
    def from_results(cls, results: Sequence, size, seconds: float) -> "Leaderboard":
        """Build the table from the benchmarks' results."""
        import pandas as pd

        rows = []
        for result in results:
            scores = run_scores(result.comparison, result.benchmark) if result.comparison is not None else None
            fams = [f for f in FAMILIES if f in result.settings or f in result.reasons]
            rows += [_row(result, f, scores) for f in fams]
        return cls(pd.DataFrame(_ranked(rows), columns=list(COLUMNS)), list(results), size, float(seconds))

    def markdown(self) -> str:
        """The leaderboard as Markdown: a section per plant (title, reference, what it tests, its table)."""
        parts = [f"# Benchmark leaderboard ({self.size.name}: seeds {list(self.size.seeds)}, "
                 f"{self.seconds:.0f} s)\n",
                 "Score: sum over the controlled outputs of IAE / set-point span (plant time unit), over the "
                 "nominal plant and the mismatch grid; inf: a run diverged or failed.\n"]
        for result in self.results:
            bench = result.benchmark
            rows = self.table[self.table["plant"] == bench.name]
            shown = [{k: v for k, v in r.items() if k not in ("plant",)} for r in rows.to_dict("records")]
            parts.append(f"## {bench.title}\n\n{bench.what_it_tests}. Reference: {bench.reference}.\n")
            parts.append(markdown_table(shown))
        return "\n".join(parts)

    def figure(self, name: str):
        """Outputs and inputs of every family on the benchmark's nominal task, seed 0 (one figure)."""
        from mfpc_casadi.comparison.figures import overlay_figure

        result = next((r for r in self.results if r.benchmark.name == name), None)
        if result is None or result.comparison is None or not result.comparison.results:
            raise KeyError(f"no runs of benchmark {name!r} to draw")
        cmp = result.comparison
        seed = min(job.seed for job in cmp.results if job.scenario == NOMINAL)
        nominal = {job: res for job, res in cmp.results.items() if job.scenario == NOMINAL and job.seed == seed}
        fig = overlay_figure(dataclasses.replace(cmp, results=nominal))
        fig.suptitle(f"{result.benchmark.title}: nominal task, seed {seed}")
        return fig

    def write(self, out: str | Path, prefix: str = "") -> list[Path]:
        """Write ``leaderboard.csv``, ``leaderboard.md``, ``<plant>.png`` per plant and, after a
        ``full`` run, ``tuned_settings.json`` (merged into one already there: a run of some plants
        updates theirs); every file atomically, each name after ``prefix``; returns the paths.

        Parameters
        ----------
        out : path
            The folder (created if needed).
        prefix : str
            Put before every file name (``reproduce`` writes ``benchmark-leaderboard.csv``, ...).
        """
        import matplotlib.pyplot as plt

        out = Path(out)
        csv_path, md_path = write_summary(self.table.to_dict("records"), out, f"{prefix}leaderboard")
        atomic_write_text(md_path, self.markdown())
        paths = [csv_path, md_path]
        for result in self.results:
            if result.comparison is None or not result.comparison.results:
                continue
            fig = self.figure(result.benchmark.name)
            path = out / f"{prefix}{result.benchmark.name}.png"
            with atomic_path(path) as tmp:
                fig.savefig(tmp, dpi=100, format="png")
            plt.close(fig)
            paths.append(path)
        if not self.size.quick:
            paths.append(self._write_table(out / f"{prefix}tuned_settings.json"))
        return paths

    def _write_table(self, path: Path) -> Path:
        """The tuned-settings table, merged into the one already at ``path`` (a ``full`` run of some
        plants updates their entries and keeps the others', each entry with its own date)."""
        table = table_of(self.results, self.size)
        if path.is_file():
            old = json.loads(path.read_text(encoding="utf-8"))
            table["settings"] = {**old.get("settings", {}), **table["settings"]}
        return atomic_write_text(path, json.dumps(table, indent=1) + "\n")

