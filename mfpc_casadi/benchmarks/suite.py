"""The benchmark suite: every controller family on every benchmark plant, tuned alike, scored on held-out runs.

For each benchmark (:mod:`~mfpc_casadi.benchmarks.cases`) and each family
(:mod:`~mfpc_casadi.benchmarks.families`):

1. **Can it apply?** :func:`~mfpc_casadi.benchmarks.families.inapplicable` gives the reason when not
   (the leaderboard's row then says it, never a blank).
2. **Settings.** ``size="full"``: :func:`~mfpc_casadi.comparison.controller_tuning.tune_controller`
   with the same ``budget`` of trials for every family, the same sampler seed, starting from the
   family's rule-made starting point, on the nominal task (the nominal plant) with the noise seed
   :data:`~mfpc_casadi.benchmarks.suite.TUNING_SEED`; its objective is the leaderboard's score. ``size="quick"``: the settings
   of the committed table (``tuned_settings.json``, written by a ``full`` run, with its budget and
   date), or the starting point where the table has none (the row says which).
3. **Scores.** The settings run on the nominal plant and every plant of the mismatch grid with the
   evaluation seeds (``0, 1, ...``: never the tuning's), through
   :func:`~mfpc_casadi.comparison.runner.compare` (the batched engine for the model-free families,
   the executor and the store when given). The score of a run is ``sum_y IAE_y / s_y`` over the
   controlled outputs (:func:`~mfpc_casadi.benchmarks.scales.output_scale`), in the plant's time
   unit; a run that diverged or failed scores ``inf``.

A ``full`` run with a ``store`` resumes: every finished run (trials and evaluations) is on disk at
once, and a rerun after Ctrl-C or a crash reuses them (the tuning's sampler is seeded, so it asks
for the same trials again).

Examples
--------
>>> board = run_benchmarks(["two_tanks"], families=["PI", "iP"], progress=False)   # doctest: +SKIP
>>> board.table[["plant", "controller", "iae_median"]]                              # doctest: +SKIP
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import datetime
import functools
import json
import time
import warnings
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Sequence

import numpy as np

from mfpc_casadi.benchmarks import cases
from mfpc_casadi.benchmarks.case import NOMINAL, Benchmark
from mfpc_casadi.benchmarks.families import FAMILIES, family, inapplicable
from mfpc_casadi.benchmarks.leaderboard import Leaderboard
from mfpc_casadi.benchmarks.scales import output_scale
from mfpc_casadi.comparison.controller_tuning import tune_controller
from mfpc_casadi.comparison.runner import Comparison, compare
from mfpc_casadi.design.tuning import TuningError

#: The noise seed of the tunings (the evaluations use 0, 1, ...: held out).
TUNING_SEED = 1000
#: The committed table of tuned settings (package data), written by ``size="full"``.
TABLE_FILE = "tuned_settings.json"


class SuiteError(ValueError):
    """A benchmark run was asked for with settings that do not fit (names, size, budget)."""


@dataclass(frozen=True)
class SuiteSize:
    """How big a suite run is.

    Attributes
    ----------
    name : {"quick", "full"}
        ``quick``: the short tasks and the committed settings; ``full``: the whole tasks, tuned here.
    budget : int
        Tuning trials per family (``full``).
    seeds : tuple of int
        The evaluation's noise seeds.
    tuning_seed : int
        The tunings' noise seed (not among ``seeds``). Default :data:`~mfpc_casadi.benchmarks.suite.TUNING_SEED`.
    mismatch : int or None
        How many plants of each mismatch grid the evaluation runs besides the nominal one (the
        first ones); None: all. Default: None.
    """

    name: str
    budget: int
    seeds: tuple[int, ...]
    tuning_seed: int = TUNING_SEED
    mismatch: int | None = None

    @property
    def quick(self) -> bool:
        """Whether the short tasks are run."""
        return self.name == "quick"


#: The sizes ``"quick"`` and ``"full"``.
SIZES = {"quick": SuiteSize("quick", 0, (0,), mismatch=0), "full": SuiteSize("full", 10, (0, 1, 2))}


@dataclass(frozen=True)
class Settings:
    """The settings a family runs with on one benchmark, and where they come from.

    Attributes
    ----------
    params : dict
        The keywords of the family's builder.
    source : str
        ``"tuned here"``, ``"table"`` (the committed table) or ``"starting point"``.
    trials : int
        Tuning trials behind them (0 for the starting point).
    score : float or None
        Their tuning score on the nominal task (None for the starting point).
    date : str
        When they were tuned (ISO date; empty for the starting point).
    """

    params: dict
    source: str
    trials: int = 0
    score: float | None = None
    date: str = ""


def load_table(path: str | Path | None = None) -> dict:
    """The tuned-settings table (default: the committed one); ``{}`` when there is none."""
    if path is None:
        target = resources.files("mfpc_casadi.benchmarks").joinpath(TABLE_FILE)
        return json.loads(target.read_text(encoding="utf-8")) if target.is_file() else {}
    path = Path(path)
    return json.loads(path.read_text(encoding="utf-8")) if path.is_file() else {}


def _table_settings(table: dict, bench: str, fam, hand: dict) -> Settings:
    entry = table.get("settings", {}).get(bench, {}).get(fam.name)
    if entry is None or sorted(entry["params"]) != sorted(hand):
        return Settings(dict(hand), "starting point")
    return Settings(dict(entry["params"]), "table", int(entry["trials"]), entry.get("score"),
                    entry.get("date") or table.get("date", ""))


def _tune(bench: Benchmark, fam, size: SuiteSize, executor, store, progress) -> Settings:
    scales = {y: output_scale(bench, y) for y in bench.outputs}
    tuning_store = None if store is None else Path(store) / bench.name / f"tuning-{fam.name.replace(' ', '_')}"
    try:
        tuning = tune_controller(fam.make, fam.space, bench.plant(), {NOMINAL: bench.scenario()},
                                 budget=size.budget, seeds=[size.tuning_seed], executor=executor, store=tuning_store,
                                 progress=progress, sampler_seed=0, error_scales=scales, initial=fam.hand)
    except TuningError as err:
        return Settings(dict(fam.hand), f"starting point (tuning failed: {err})", size.budget)
    return Settings(dict(tuning.params), "tuned here", size.budget, float(tuning.value),
                    datetime.date.today().isoformat())


@dataclass
class PlantResult:
    """One benchmark's part of the suite.

    Attributes
    ----------
    benchmark : Benchmark
    settings : dict
        ``{family: Settings}`` of the families that apply.
    reasons : dict
        ``{family: why it does not apply}``.
    comparison : Comparison or None
        The evaluation's runs (None when no family applies).
    seconds : float
        Wall-clock time of this benchmark.
    """

    benchmark: Benchmark
    settings: dict
    reasons: dict
    comparison: Comparison | None
    seconds: float = 0.0


def run_benchmark(name: str, size: SuiteSize, *, families: Sequence[str] = FAMILIES, table: dict | None = None,
                  executor=None, store=None, progress: bool | None = None) -> PlantResult:
    """One benchmark: which families apply, their settings (tuned or from the table), their runs.

    Parameters
    ----------
    name : str
        The benchmark.
    size : SuiteSize
        The mode, budget and evaluation seeds (:data:`SIZES`).
    families : sequence of str
        The families to run (default all).
    table : dict, optional
        The loaded tuned-settings table that ``quick`` reads (:func:`load_table`).
    executor, store, progress
        As in :func:`run_benchmarks`.

    Returns
    -------
    PlantResult
    """
    started = time.perf_counter()
    bench = cases.get(name)
    reasons, made = {}, {}
    for fam_name in families:
        try:
            why = inapplicable(name, fam_name)
        except Exception as err:  # noqa: BLE001 - a check that cannot run is itself the reason
            why = f"could not be set up: {type(err).__name__}: {err}"
        if why:
            reasons[fam_name] = why
        else:
            made[fam_name] = family(name, fam_name)
    if size.quick:
        settings = {f: _table_settings(table or {}, name, fam, fam.hand) for f, fam in made.items()}
    else:
        settings = dict(zip(made, _concurrently(executor, [functools.partial(_tune, bench, fam, size, executor, store,
                                                                             progress) for fam in made.values()])))
    factories = {}
    for fam_name, fam in made.items():
        factory = fam.factory(**settings[fam_name].params)
        try:
            factory()
        except Exception as err:  # noqa: BLE001 - a family that cannot be built is a row, not a crash
            reasons[fam_name] = f"could not be built: {type(err).__name__}: {err}"
        else:
            factories[fam_name] = factory
    settings = {f: s for f, s in settings.items() if f in factories}
    cmp = None
    if factories:
        eval_store = None if store is None else Path(store) / bench.name / "evaluation"
        # a store holds table rows, not whole runs: with one, the figure's runs are run again below
        labels = None if size.mismatch is None else [NOMINAL, *list(bench.mismatch)[:size.mismatch]]
        cmp = compare(bench.plant(), factories, bench.grid(quick=size.quick, labels=labels), seeds=list(size.seeds),
                      executor=executor, store=eval_store, progress=progress,
                      keep="results" if eval_store is None else "metrics")
        _complete_nominal_runs(cmp, bench.plant(), factories, bench.scenario(quick=size.quick), min(size.seeds))
    return PlantResult(bench, settings, reasons, cmp, time.perf_counter() - started)


def _complete_nominal_runs(cmp: Comparison, plant, factories: dict, scenario, seed: int) -> None:
    """Run again, for the figure, the nominal runs that a store gave back as table rows only."""
    have = {job.controller for job in cmp.results if job.scenario == NOMINAL and job.seed == seed}
    missing = {f: factories[f] for f in factories if f not in have}
    if missing:
        again = compare(plant, missing, {NOMINAL: scenario}, seeds=[seed], progress=False, keep="results")
        cmp.results.update(again.results)


def _concurrently(executor, tasks: list) -> list:
    """``[task() for task in tasks]``; with an executor, each task in a thread of its own, so that
    the runs of all of them are on the executor at once (a tuning is a sequence of one-run trials:
    alone it would keep one worker busy). Without one, in turn."""
    if executor is None or len(tasks) < 2:
        return [task() for task in tasks]
    threads = concurrent.futures.ThreadPoolExecutor(max_workers=len(tasks), thread_name_prefix="benchmark")
    futures = [threads.submit(task) for task in tasks]
    try:
        results = [f.result() for f in futures]
    except BaseException:
        # Ctrl-C (or a task that raised): do not wait for the other tasks; their runs end when the
        # caller stops the executor (the command does), and the store keeps what finished
        threads.shutdown(wait=False, cancel_futures=True)
        raise
    threads.shutdown()
    return results


def run_benchmarks(plants: Sequence[str] | None = None, *, size: str = "quick", families: Sequence[str] | None = None,
                   budget: int | None = None, seeds: Sequence[int] | None = None, executor=None, store=None,
                   progress: bool | None = None, table: str | Path | None = None, out: str | Path | None = None):
    """Run the benchmark suite (module docstring) and return its :class:`~mfpc_casadi.benchmarks.leaderboard.Leaderboard`.

    Parameters
    ----------
    plants : sequence of str, optional
        Benchmark names (default: every registered one, :func:`~mfpc_casadi.benchmarks.cases.names`).
    size : {"quick", "full"}
        ``"quick"``: the short tasks with the committed settings (a few minutes); ``"full"``: the whole
        tasks, every family tuned with ``budget`` trials (long: give an ``executor`` and a ``store``).
    families : sequence of str, optional
        A subset of :data:`~mfpc_casadi.benchmarks.families.FAMILIES` (default: all).
    budget : int, optional
        Tuning trials per family in ``full`` mode (default 10; the same for every family).
    seeds : sequence of int, optional
        The evaluation's noise seeds (default ``(0,)`` quick, ``(0, 1, 2)`` full; never the tuning's
        :data:`~mfpc_casadi.benchmarks.suite.TUNING_SEED`).
    executor : concurrent.futures.Executor, optional
        Where the runs go (a process pool, a dask ``Client.get_executor(pure=False)``).
    store : path, optional
        A folder where every finished run is kept; a rerun resumes from it.
    progress : bool, optional
        Progress bars (default: on in a terminal).
    table : path, optional
        The tuned-settings table ``quick`` reads (default: the committed one).
    out : path, optional
        Write ``leaderboard.csv``, ``leaderboard.md``, one figure per plant and, in ``full`` mode,
        ``tuned_settings.json`` there.

    Returns
    -------
    Leaderboard

    Raises
    ------
    SuiteError
        For an unknown size, family or benchmark, a budget below 1, or a tuning seed among the seeds.
    """
    size = _size(size, budget, seeds)
    names = _names(plants)
    fams = _families(families)
    loaded = load_table(table) if size.quick else {}
    started = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the leaderboard counts what the warnings would say (once, for every thread)
        if executor is not None:
            progress = False  # many tasks at once: their bars would interleave
            # a process pool forks its workers at its first task: let that be here, before the threads
            # start (a fork from one thread while others hold locks can leave a worker hung), and
            # with the warnings off (forked workers keep this process's filters)
            executor.submit(int).result()
        results = _concurrently(executor, [functools.partial(run_benchmark, name, size, families=fams, table=loaded,
                                                             executor=executor, store=store, progress=progress)
                                           for name in names])
    board = Leaderboard.from_results(results, size, time.perf_counter() - started)
    if out is not None:
        board.write(out)
    return board


def _size(name: str, budget: int | None, seeds) -> SuiteSize:
    if name not in SIZES:
        raise SuiteError(f"unknown size {name!r}; use one of {sorted(SIZES)}")
    size = SIZES[name]
    if budget is not None:
        if isinstance(budget, bool) or not isinstance(budget, (int, np.integer)) or budget < 1:
            raise SuiteError(f"budget must be a whole number of trials >= 1, got {budget!r}")
        size = dataclasses.replace(size, budget=int(budget))
    if seeds is not None:
        seeds = tuple(int(s) for s in seeds)
        if not seeds or TUNING_SEED in seeds:
            raise SuiteError(f"seeds must be a non-empty list without the tuning's seed {TUNING_SEED}, got {seeds}")
        size = dataclasses.replace(size, seeds=seeds)
    return size


def _names(plants) -> list[str]:
    known = cases.names()
    if plants is None:
        return known
    plants = [plants] if isinstance(plants, str) else list(plants)
    unknown = [p for p in plants if p not in known]
    if unknown or not plants:
        raise SuiteError(f"unknown benchmark(s) {unknown}; known: {', '.join(known)}")
    return plants


def _families(families) -> list[str]:
    if families is None:
        return list(FAMILIES)
    families = [families] if isinstance(families, str) else list(families)
    unknown = [f for f in families if f not in FAMILIES]
    if unknown or not families:
        raise SuiteError(f"unknown famil(ies) {unknown}; the suite's families are {', '.join(FAMILIES)}")
    return families
