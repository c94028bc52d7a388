"""Comparisons of controllers on any plant: many runs, one table, resumable.

:func:`compare` runs every controller on every scenario for every seed — one run per
``(controller, scenario, seed)`` — here, on a process pool or on a dask cluster (any
``concurrent.futures.Executor``), and returns a :class:`Comparison`: a pandas table with one row
per run (the outcome and the flat metrics, :meth:`~mfpc_casadi.engine.metrics.Metrics.flat`), summaries,
figures and files. With ``store=DIR`` every finished run is written at once (atomically), and
a second call with the same store runs only what is missing: an interrupted study resumes. Each
stored run carries a hash of its controller's full settings
(:func:`~mfpc_casadi.comparison.fingerprints.controller_hash`: class, frozen settings, loops, gains), so a
controller changed under the same name is run again (its runs only; the others are reused), and
:attr:`Comparison.reused_runs` says how many runs came from the store.

Examples
--------
>>> import functools
>>> import mfpc_casadi as mc
>>> from mfpc_casadi import plants
>>> controllers = {"PI": functools.partial(mc.PI, [mc.PILoop("h2", "u", kp=0.5, ti=20.0)])}
>>> cmp = mc.compare(plants.two_tanks(), controllers, plants.two_tanks_scenario(duration=20.0), seeds=2,
...                  progress=False)
>>> cmp.table[["controller", "seed", "ok"]].values.tolist()
[['PI', 0, True], ['PI', 1, True]]
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import warnings
from concurrent.futures import Executor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping, Sequence

from mfpc_casadi.comparison.fingerprints import StoreWarning, controller_hash, why_undescribable
from mfpc_casadi.controllers.base import Controller
from mfpc_casadi.core.files import atomic_write_text
from mfpc_casadi.core.plant import Plant
from mfpc_casadi.core.scenario import Scenario
from mfpc_casadi.design.loop_interaction import CouplingWarning, study_interaction
from mfpc_casadi.engine.batch import simulate_batch, supports_batch
from mfpc_casadi.engine.chattering import ChatteringWarning
from mfpc_casadi.engine.oscillation import OscillationWarning
from mfpc_casadi.engine.result import Result
from mfpc_casadi.engine.simulate import simulate

#: What a comparison keeps of each run: the metrics row only, or the whole Result too.
KEEP = ("metrics", "results")
#: Most runs of one controller that go to one task of the batched engine.
BATCH_SIZE = 500


class StudyError(ValueError):
    """A comparison's settings are not usable (the message names the bad value)."""


@dataclass(frozen=True)
class Job:
    """One run of a study: which controller, which scenario, which seed."""

    controller: str
    scenario: str
    seed: int

    @property
    def key(self) -> str:
        """File-name-safe identity of the run (``<controller>__<scenario>__<seed>``)."""
        raw = f"{self.controller}__{self.scenario}__{self.seed}"
        safe = "".join(c if c.isalnum() or c in "-_.=+" else "_" for c in raw)
        return safe if safe == raw else f"{safe}-{hashlib.sha1(raw.encode()).hexdigest()[:8]}"


def _named_items(value, what: str, hint: str) -> list[tuple[str, object]]:
    """``(name, item)`` pairs of a mapping or a sequence of pairs, with unique non-empty string names."""
    if isinstance(value, Mapping):
        items = list(value.items())
    elif isinstance(value, Sequence) and all(isinstance(i, tuple) and len(i) == 2 for i in value):
        items = list(value)
    else:
        raise StudyError(f"{what}s must {hint}")
    if not items:
        raise StudyError(f"no {what}s given (an empty {type(value).__name__}): {what}s must {hint}")
    names = [n for n, _ in items]
    if len(set(names)) != len(names):
        raise StudyError(f"{what} names must be unique, got {names}")
    for name, _ in items:
        if not isinstance(name, str) or not name:
            raise StudyError(f"{what} names must be non-empty strings, got {name!r}")
    return items


def _check_controllers(controllers) -> tuple[dict[str, Callable[[], Controller]], dict[str, Controller]]:
    """The factories by name, and one controller built by each (checked; not reset)."""
    items = _named_items(controllers, "controller",
                         "map a name to a factory, e.g. {'MFPC': lambda: mc.MFPC([...])}")
    built = {}
    for name, factory in items:
        if not callable(factory) or isinstance(factory, Controller):
            raise StudyError(f"controller {name!r}: give a factory (a callable returning a fresh controller), "
                             f"not {type(factory).__name__}; e.g. functools.partial(mc.MFPC, loops)")
        try:
            made = factory()
        except Exception as err:  # noqa: BLE001 - named: which of many factories failed is the point
            raise StudyError(f"controller {name!r}: its factory raised {type(err).__name__}: {err}") from err
        if not isinstance(made, Controller):
            raise StudyError(f"controller {name!r}: the factory returned {type(made).__name__}, not a Controller")
        built[name] = made
    return dict(items), built


def check_scenarios(plant: Plant, scenarios) -> dict[str, Scenario]:
    """``{name: Scenario}`` from a Scenario or a mapping, each validated against ``plant``
    (:class:`StudyError` naming the bad one).

    Parameters
    ----------
    plant : Plant
        The controllers' model.
    scenarios : Scenario or mapping of str to Scenario
        What a comparison runs.
    """
    if isinstance(scenarios, Scenario):
        scenarios = {scenarios.name or "scenario": scenarios}
    items = _named_items(scenarios, "scenario", "be a Scenario or map a name to a Scenario (see mc.scenario_grid)")
    for name, sc in items:
        if not isinstance(sc, Scenario):
            raise StudyError(f"scenario {name!r} is a {type(sc).__name__}, not a Scenario")
        try:
            sc.validate(plant)
        except ValueError as err:
            raise StudyError(f"scenario {name!r} does not fit plant {plant.name!r}: {err}") from None
    return dict(items)


def check_seeds(seeds) -> list[int]:
    """The list of seeds of a comparison: ``None`` is ``[0]``, a count ``n`` is ``range(n)``.

    Parameters
    ----------
    seeds : int, sequence of int or None
        A count or the seeds themselves (non-negative integers).
    """
    if seeds is None:
        return [0]
    if isinstance(seeds, bool):
        raise StudyError(f"seeds must be a count or a sequence of non-negative integers, got {seeds!r}")
    if isinstance(seeds, int):
        if seeds < 1:
            raise StudyError(f"seeds must be a positive count, got {seeds}")
        return list(range(seeds))
    if isinstance(seeds, (str, bytes)) or not isinstance(seeds, Sequence):
        raise StudyError(f"seeds must be a count or a sequence of non-negative integers, got {seeds!r}")
    out = list(seeds)
    if not out or any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in out):
        raise StudyError(f"seeds must be non-negative integers, got {out}")
    if len(set(out)) != len(out):
        raise StudyError(f"seeds must be distinct, got {out}")
    return out


def run_job(plant: Plant, factory: Callable[[], Controller], scenario: Scenario, job: Job,
            keep: str = "metrics") -> tuple[dict, Result | None]:
    """Run one job; its table row and (with ``keep="results"``) its Result.

    A run that fails — the controller raises, at reset or later — is a row with ``failed`` set
    and the reason in ``status``; it never stops the study. A run that ends in a sustained
    oscillation or with a chattering input does not warn (its row's ``<y>.oscillating`` and
    ``<u>.chattering`` say it; :func:`compare` warns once for the whole study).

    Parameters
    ----------
    plant : Plant
        The controllers' model.
    factory : callable
        Makes the controller.
    scenario : Scenario
        The run's scenario.
    job : Job
        Its identity (the seed is used).
    keep : {"metrics", "results"}
        Whether the Result comes back too.
    """
    base = {"controller": job.controller, "scenario": job.scenario, "seed": job.seed}
    try:
        controller = factory()
    except Exception as err:  # noqa: BLE001 - recorded: a study goes on
        return _failed_row(base, f"its factory raised {type(err).__name__}: {err}"), None
    try:
        result = simulate(plant, controller, scenario, seed=job.seed, on_error="record", oscillation_warning=False,
                          chattering_warning=False)
    except Exception as err:  # noqa: BLE001 - recorded: a study goes on
        return _failed_row(base, f"{type(err).__name__}: {err}"), None
    row = {**result.metrics().flat(), **base}
    return row, (result if keep == "results" else None)


def _failed_row(base: dict, why: str) -> dict:
    return {**base, "ok": False, "diverged": False, "failed": True, "status": f"failed before the run: {why}"}


def run_batch(plant: Plant, factory: Callable[[], Controller], scenarios: Sequence[Scenario], jobs: Sequence[Job],
              keep: str = "metrics") -> list[tuple[dict, Result | None]]:
    """Run the jobs of one batchable controller in one pass of :func:`~mfpc_casadi.engine.batch.simulate_batch`;
    ``(row, result)`` per job, as :func:`run_job` gives them (which it falls back to, per job, when
    the batch cannot be run, e.g. a controller that fails at reset).

    Parameters
    ----------
    plant : Plant
        The controllers' model.
    factory : callable
        Makes one controller per run.
    scenarios : sequence of Scenario
        One per job.
    jobs : sequence of Job
        Their identities (the seeds are used).
    keep : {"metrics", "results"}
        Whether the Results come back too.
    """
    try:
        results = simulate_batch(plant, factory, list(scenarios), seeds=[j.seed for j in jobs], on_error="record",
                                 oscillation_warning=False, chattering_warning=False)
    except Exception:  # noqa: BLE001 - each run then gets its own outcome (or failed row) from run_job
        return [run_job(plant, factory, sc, job, keep) for sc, job in zip(scenarios, jobs)]
    out = []
    for job, result in zip(jobs, results):
        row = {**result.metrics().flat(), "controller": job.controller, "scenario": job.scenario, "seed": job.seed}
        out.append((row, result if keep == "results" else None))
    return out


def _fingerprint(plant: Plant, controllers: Mapping[str, Controller], scenarios: Mapping) -> dict:
    """What identifies a study in its store: the plant, the scenarios, each controller's settings hash
    (None for a controller that cannot be described, whose runs are then never reused)."""
    def plant_id(p: Plant) -> dict:
        return {"name": p.name, "states": list(p.state_names), "inputs": list(p.input_names),
                "outputs": list(p.output_names), "params": p.params,
                "bounds": {k: [b.lower, b.upper] for k, b in sorted(p.bounds.items())}}

    def scenario_id(sc: Scenario) -> str:
        text = repr(sc) + json.dumps(plant_id(sc.true_plant) if sc.true_plant else None, default=str)
        return hashlib.sha256(text.encode()).hexdigest()

    return {"plant": plant_id(plant), "controllers": {name: controller_hash(c) for name, c in controllers.items()},
            "scenarios": {name: scenario_id(sc) for name, sc in scenarios.items()}}


class _Store:
    """A folder of finished runs: ``study.json`` (the fingerprint) and ``runs/<job>.json``, each
    ``{"controller": <settings hash>, "row": {...}}``.

    A run is reused only when its file's hash is its controller's current one: a controller changed
    under the same name (or one without a hash: undescribable, or a run file of an older version
    of this package) is run again and its file rewritten.
    """

    def __init__(self, directory, fingerprint: dict):
        self.dir = Path(directory)
        self.runs = self.dir / "runs"
        self.runs.mkdir(parents=True, exist_ok=True)
        self.hashes: dict[str, str | None] = dict(fingerprint["controllers"])
        meta = self.dir / "study.json"
        merged = fingerprint
        if meta.exists():
            known = self._read(meta)
            if known.get("plant") != fingerprint["plant"] or any(
                    known.get("scenarios", {}).get(k, v) != v for k, v in fingerprint["scenarios"].items()):
                raise StudyError(f"store {self.dir} holds a different study (another plant or other scenarios "
                                 "under the same names); use a new store folder")
            before = known.get("controllers")
            before = before if isinstance(before, dict) else {}  # a list of names: an older store's
            merged = {**fingerprint, "controllers": {**before, **fingerprint["controllers"]},
                      "scenarios": {**known.get("scenarios", {}), **fingerprint["scenarios"]}}
        atomic_write_text(meta, json.dumps(merged, indent=1, default=str))

    def _read(self, path: Path) -> dict:
        try:
            data = json.loads(path.read_text())
        except (ValueError, UnicodeDecodeError) as err:  # JSONDecodeError is a ValueError
            raise StudyError(f"store {self.dir}: {path} is corrupted ({type(err).__name__}: {err}); delete that "
                             "file (a run file's run is then computed again) or use a new store folder") from None
        if not isinstance(data, dict):
            raise StudyError(f"store {self.dir}: {path} holds a {type(data).__name__}, not a stored run or study; "
                             "delete that file or use a new store folder")
        return data

    def load(self, job: Job) -> dict | None:
        """The stored row of ``job`` if it was made by the controller as it is now, else None."""
        path = self.runs / f"{job.key}.json"
        if not path.exists():
            return None
        data = self._read(path)
        wanted = self.hashes.get(job.controller)
        if wanted is None or data.get("controller") != wanted or not isinstance(data.get("row"), dict):
            return None
        return data["row"]

    def save(self, job: Job, row: dict) -> None:
        record = {"controller": self.hashes.get(job.controller), "row": row}
        atomic_write_text(self.runs / f"{job.key}.json", json.dumps(record, default=_json_default))


def _warn_undescribable(built: Mapping[str, Controller], hashes: Mapping[str, str | None], store) -> None:
    """One :class:`StoreWarning` for the controllers whose stored runs cannot be reused."""
    blind = [name for name, h in hashes.items() if h is None]
    if blind:
        why = "; ".join(f"{name!r}: {why_undescribable(built[name])}" for name in blind)
        warnings.warn(f"store {store}: the settings of controller(s) {', '.join(map(repr, blind))} cannot be "
                      f"described ({why}), so their stored runs cannot be told from a changed controller's and "
                      "are run again every time; give them dataclass settings or plain attributes to have them "
                      "reused", StoreWarning, stacklevel=3)


def _json_default(value):
    if hasattr(value, "item"):  # numpy scalars
        return value.item()
    return str(value)


def progress_bar(total: int, progress, desc: str = "runs", unit: str = "run"):
    """A tqdm bar of ``total`` steps, or None (``progress=None``: only on a terminal, not under CI).

    Parameters
    ----------
    total : int
        The number of steps.
    progress : bool or None
        Show it; None decides from the terminal.
    desc, unit : str
        The bar's label and unit.
    """
    if progress is None:
        progress = sys.stderr.isatty() and not os.environ.get("CI")
    if not progress or total == 0:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit=unit)


def compare(plant: Plant, controllers, scenarios, *, seeds=None, executor: Executor | None = None,
            store=None, progress: bool | None = None, keep: str = "metrics") -> "Comparison":
    """Run every controller on every scenario for every seed; one table row per run.

    Parameters
    ----------
    plant : Plant
        The controllers' model (a scenario's ``true_plant`` is what is simulated).
    controllers : mapping of str to callable
        Name -> factory returning a fresh controller (module-level functions or
        ``functools.partial`` for process and distributed executors, which pickle them).
    scenarios : Scenario or mapping of str to Scenario
        One scenario, or named ones (e.g. from :func:`~mfpc_casadi.comparison.grids.scenario_grid`).
    seeds : int or sequence of int, optional
        Noise seeds: a count ``N`` (seeds ``0 .. N-1``) or the seeds themselves (default ``[0]``).
    executor : concurrent.futures.Executor, optional
        Where runs go: default here, one after the other; a ``ProcessPoolExecutor``; a dask
        ``Client.get_executor(pure=False)`` (``pure=True`` would merge runs with equal
        arguments).
    store : path, optional
        A folder where every finished run is written at once; runs found there are not run again
        when their controller's settings are unchanged (a controller changed under the same name
        is run again; see :attr:`Comparison.reused_runs`).
    progress : bool, optional
        A progress bar (default: on in a terminal, off under CI).
    keep : {"metrics", "results"}
        ``"results"`` keeps every run's whole :class:`~mfpc_casadi.engine.result.Result` (memory!);
        default only the metrics.

    Returns
    -------
    Comparison

    Raises
    ------
    StudyError
        For bad settings, before any run: no controllers or scenarios, a factory that raises
        (named) or returns no Controller, a store of another study or with a corrupted file. A
        factory that raises only at a later call (in a run) gives that run a failed row.

    Warns
    -----
    OscillationWarning
        Once, when some runs end in a sustained oscillation (a limit cycle that a status ``ok``
        does not show), with their count per controller; the runs themselves do not warn (a
        study of thousands of runs would print thousands), their ``<y>.oscillating`` columns say
        which.
    CouplingWarning
        Once, before any run, when a model-free or PI controller of several loops pairs outputs and
        inputs with a relative gain ``lambda <= 0`` or a negative Niederlinski index at the
        first scenario that starts at a steady state (:func:`~mfpc_casadi.design.loop_interaction.interaction`);
        ``Comparison.interaction`` has the summary either way.
    StoreWarning
        With ``store``, when a controller's settings cannot be described (its runs are then run
        again every time).
    ChatteringWarning
        Once, when some runs complete with a chattering input (status ``ok, input chattering``),
        with their count per controller; their ``<u>.chattering`` columns say which.
    """
    if keep not in KEEP:
        raise StudyError(f"keep must be one of {KEEP}, got {keep!r}")
    if not isinstance(plant, Plant):
        raise StudyError(f"compare needs a Plant, got {type(plant).__name__}")
    controllers, built = _check_controllers(controllers)
    scenarios = check_scenarios(plant, scenarios)
    seeds = check_seeds(seeds)
    interaction, coupling = study_interaction(plant, built, scenarios)
    if coupling is not None:
        warnings.warn(coupling, CouplingWarning, stacklevel=2)
    jobs = [Job(c, s, seed) for c in controllers for s in scenarios for seed in seeds]
    stored = None
    if store is not None:
        stored = _Store(store, _fingerprint(plant, built, scenarios))
        _warn_undescribable(built, stored.hashes, store)
    rows: dict[Job, dict] = {}
    results: dict[Job, Result] = {}
    todo = []
    for job in jobs:
        found = stored.load(job) if stored is not None and keep == "metrics" else None
        if found is not None:
            rows[job] = found
        else:
            todo.append(job)
    bar = progress_bar(len(todo), progress)
    try:
        for job, (row, result) in _execute(plant, controllers, built, scenarios, todo, executor, keep):
            rows[job] = row
            if result is not None:
                results[job] = result
            if stored is not None:
                stored.save(job, row)
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    cmp = Comparison.from_rows([rows[j] for j in jobs], results={j: results[j] for j in jobs if j in results},
                               plant_name=plant.name, reused_runs=len(jobs) - len(todo))
    cmp.interaction = interaction
    _warn_oscillating_runs(cmp)
    _warn_chattering_runs(cmp)
    return cmp


def _warn_oscillating_runs(cmp: "Comparison") -> None:
    """One :class:`~mfpc_casadi.engine.oscillation.OscillationWarning` for all the runs of a study that
    end in a sustained oscillation (none when no run does)."""
    _warn_flagged_runs(cmp, cmp.oscillation_columns(), ".oscillating", OscillationWarning,
                       "end in a sustained oscillation of {names}",
                       "limit cycles that a status 'ok' does not show", "Result.oscillations")


def _warn_chattering_runs(cmp: "Comparison") -> None:
    """One :class:`~mfpc_casadi.engine.chattering.ChatteringWarning` for all the runs of a study with a
    chattering input (none when no run has one)."""
    _warn_flagged_runs(cmp, cmp.chattering_columns(), ".chattering", ChatteringWarning,
                       "complete with input {names} chattering",
                       "large moves that turn the input back at more than a quarter of its control instants",
                       "Result.chattering")


def _warn_flagged_runs(cmp: "Comparison", columns: list[str], suffix: str, category: type, what: str, meaning: str,
                       see: str) -> None:
    """One warning for all the runs whose ``<name><suffix>`` flag columns hold True: how many of
    them, per controller, which variables, and which columns say which runs (a study of thousands
    of runs must not print thousands of warnings)."""
    t = cmp.table
    if not columns or t.empty:
        return
    flagged = t[columns].eq(True).any(axis=1)
    if not flagged.any():
        return
    per = t.loc[flagged, "controller"].value_counts(sort=False)
    names = [c[: -len(suffix)] for c in columns if t[c].eq(True).any()]
    warnings.warn(
        f"compare on {cmp.plant_name}: {int(flagged.sum())} of {len(t)} runs {what.format(names=', '.join(names))} "
        f"({', '.join(f'{c}: {n}' for c, n in per.items())}): {meaning}; the table's "
        f"{', '.join(f'{n}{suffix}' for n in names)} column{'s say' if len(names) > 1 else ' says'} which runs "
        f"(see {see}), the summary counts them per group", category, stacklevel=4)


def _tasks(built: Mapping[str, Controller], jobs) -> list[tuple[str, list[Job]]]:
    """``("batch", jobs)`` for up to :data:`BATCH_SIZE` runs of a batchable controller (one pass of
    the batched engine), ``("run", [job])`` for the others; ``built``: one controller per name (a
    factory is not called again here: one that fails at a later call fails its runs only)."""
    tasks = []
    for name, sample in built.items():
        mine = [j for j in jobs if j.controller == name]
        if mine and supports_batch(sample):
            tasks += [("batch", mine[i:i + BATCH_SIZE]) for i in range(0, len(mine), BATCH_SIZE)]
        else:
            tasks += [("run", [j]) for j in mine]
    return tasks


def _task_args(plant, controllers, scenarios, kind, jobs, keep):
    factory = controllers[jobs[0].controller]
    if kind == "batch":
        return run_batch, (plant, factory, [scenarios[j.scenario] for j in jobs], jobs, keep)
    return run_job, (plant, factory, scenarios[jobs[0].scenario], jobs[0], keep)


def _execute(plant, controllers, built, scenarios, jobs, executor, keep):
    """``(job, (row, result))`` as runs finish; model-free runs go in batches (one task each)."""
    tasks = _tasks(built, jobs)
    if executor is None:
        for kind, group in tasks:
            fn, args = _task_args(plant, controllers, scenarios, kind, group, keep)
            yield from _pairs(kind, group, fn(*args))
        return
    futures = {}
    for kind, group in tasks:
        fn, args = _task_args(plant, controllers, scenarios, kind, group, keep)
        futures[executor.submit(fn, *args)] = (kind, group)
    try:
        for fut in as_completed(futures):
            kind, group = futures[fut]
            yield from _pairs(kind, group, fut.result())
    except BaseException:
        for fut in futures:
            fut.cancel()
        raise


def _pairs(kind: str, jobs: list[Job], output):
    return zip(jobs, output) if kind == "batch" else [(jobs[0], output)]


@dataclass
class Comparison:
    """The outcome of :func:`compare`.

    Attributes
    ----------
    table : pandas.DataFrame
        One row per run: ``controller``, ``scenario``, ``seed``, the outcome (``ok``,
        ``diverged``, ``failed``, ``status``), what the controller must know (``knowledge``) and
        the flat metrics (``h2.iae``, ``h2.final_abs_error``, ``u.total_variation``,
        ``solver.failures``, ``step_median_s``, ...).
    results : dict
        ``Job -> Result`` when ``compare(..., keep="results")``.
    plant_name : str
        The plant's name.
    interaction : str
        The relative gains, Niederlinski index and zeros of the model-free and PI controllers of
        several loops (:func:`~mfpc_casadi.design.loop_interaction.study_interaction`); empty when there are none.
    reused_runs : int
        How many of the table's runs came from the ``store`` instead of being run (0 without one).
    """

    table: object
    results: dict = field(default_factory=dict)
    plant_name: str = ""
    interaction: str = ""
    reused_runs: int = 0

    @classmethod
    def from_rows(cls, rows: list[dict], results: dict | None = None, plant_name: str = "",
                  reused_runs: int = 0) -> "Comparison":
        """Build from table rows (what :func:`run_job` returns).

        Parameters
        ----------
        rows : list of dict
            One per run.
        results : dict, optional
            ``Job -> Result``.
        plant_name : str
            The plant's name.
        reused_runs : int
            How many rows came from a store.
        """
        import pandas as pd

        front = ["controller", "scenario", "seed", "ok", "diverged", "failed", "status", "knowledge"]
        table = pd.DataFrame(rows)
        table = table[[c for c in front if c in table] + [c for c in table if c not in front]]
        return cls(table=table, results=dict(results or {}), plant_name=plant_name, reused_runs=int(reused_runs))

    def error_columns(self) -> list[str]:
        """The ``<output>.<error>`` columns (IAE, ISE, max and final error)."""
        return [c for c in self.table.columns
                if c.endswith((".iae", ".ise", ".max_abs_error", ".final_abs_error"))]

    def oscillation_columns(self) -> list[str]:
        """The ``<output>.oscillating`` columns (True: the run ends in a sustained oscillation)."""
        return [c for c in self.table.columns if c.endswith(".oscillating")]

    def chattering_columns(self) -> list[str]:
        """The ``<input>.chattering`` columns (True: the run's input chattered)."""
        return [c for c in self.table.columns if c.endswith(".chattering")]

    def saturation_columns(self) -> list[str]:
        """The ``<input>.saturation_fraction`` columns."""
        return [c for c in self.table.columns if c.endswith(".saturation_fraction")]

    def summary(self, by: Sequence[str] = ("controller", "scenario"), columns: Sequence[str] | None = None,
                diagnostics: bool = True):
        """Per controller (and scenario): what the controller knows, mean, std, median and worst of
        each error column, the number of runs and of diverged or failed ones, and the diagnostics
        a good error figure can hide.

        Grouped by controller, the ``knowledge`` column says what each must know and see: an MPC
        with set-point preview says ``previews set-points`` (it sees the scenario's future
        set-points, which the model-free controllers and PI do not: its inputs can move before a
        step, and its errors are not comparable on equal information).

        A diverged run's errors are ``inf``, so a group with one has an infinite mean and worst
        (and a NaN std): a bad run is never averaged away. The median and the ``diverged``
        count say how typical it was. With ``diagnostics``, ``<y>.oscillating`` counts the runs
        whose output ``y`` ends in a sustained oscillation (a limit cycle), ``<u>.chattering``
        those whose input ``u`` chattered (:meth:`Result.chattering
        <mfpc_casadi.engine.result.Result.chattering>`), and
        ``<u>.saturation_fraction.mean`` / ``.worst`` say how often input ``u`` was cut by its
        bounds (a bang-bang input is saturated most of the time).

        Parameters
        ----------
        by : sequence of str
            Grouping columns.
        columns : sequence of str, optional
            Metric columns (default: :meth:`error_columns`).
        diagnostics : bool
            Add the oscillation and chattering counts and the saturation fractions after the counts of runs.
        """
        import pandas as pd

        t = self.table
        cols = list(columns or self.error_columns())
        grouped = t.groupby(list(by), sort=False)
        stats = grouped[cols].agg(["mean", "std", "median", "max"]).rename(columns={"max": "worst"}, level=1)
        stats.columns = [f"{c}.{s}" for c, s in stats.columns]
        counts = pd.DataFrame({"runs": grouped.size(), "diverged": grouped["diverged"].sum(),
                               "failed": grouped["failed"].sum()})
        if "controller" in by and "knowledge" in t and "knowledge" not in by:
            # a run that failed before it started has no knowledge (NaN): the group's others say it
            counts.insert(0, "knowledge", grouped["knowledge"].agg(
                lambda k: " / ".join(dict.fromkeys(k.dropna().astype(str)))))
        if not diagnostics:
            return counts.join(stats).reset_index()
        keys = [t[b] for b in by]
        table = counts
        oscillation = self.oscillation_columns()
        if oscillation:  # True/False/None (unknown) in an object column: count the runs known to oscillate
            table = table.join(t[oscillation].eq(True).groupby(keys, sort=False).sum())
        chattering = self.chattering_columns()
        if chattering:  # the same for the runs known to chatter
            table = table.join(t[chattering].eq(True).groupby(keys, sort=False).sum())
        table = table.join(stats)
        saturation = [c for c in self.saturation_columns() if c not in cols]
        if saturation:
            fractions = t[saturation].apply(pd.to_numeric, errors="coerce").groupby(keys, sort=False)
            saturated = fractions.agg(["mean", "max"]).rename(columns={"max": "worst"}, level=1)
            saturated.columns = [f"{c}.{s}" for c, s in saturated.columns]
            table = table.join(saturated)
        return table.reset_index()

    def to_markdown(self, by: Sequence[str] = ("controller", "scenario"), columns: Sequence[str] | None = None,
                    diagnostics: bool = True) -> str:
        """The summary as a GitHub Markdown table.

        Parameters
        ----------
        by : sequence of str
            Grouping columns.
        columns : sequence of str, optional
            Metric columns (default: :meth:`error_columns`).
        diagnostics : bool
            With the oscillation and chattering counts and saturation fractions (:meth:`summary`).
        """
        from mfpc_casadi.comparison.tables import markdown_table

        return markdown_table(self.summary(by, columns, diagnostics).to_dict("records"))

    def save(self, directory) -> list[Path]:
        """Write ``runs.csv``, ``runs.parquet`` (where pyarrow is installed), ``summary.md`` and the
        figures in ``directory`` (atomically); returns the paths.

        Parameters
        ----------
        directory : path
            Output folder (created).
        """
        from mfpc_casadi.core.files import atomic_path

        out = Path(directory)
        out.mkdir(parents=True, exist_ok=True)
        paths = [atomic_write_text(out / "runs.csv", self.table.to_csv(index=False)),
                 atomic_write_text(out / "summary.md", self.to_markdown())]
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            pass
        else:
            with atomic_path(out / "runs.parquet") as tmp:
                self.table.to_parquet(tmp, index=False)
            paths.append(out / "runs.parquet")
        paths += self._save_figures(out)
        return paths

    def _save_figures(self, out: Path) -> list[Path]:
        import matplotlib.pyplot as plt

        from mfpc_casadi.core.files import atomic_path

        paths = []
        for name, fig in self.plot().items():
            with atomic_path(out / f"{name}.png") as tmp:
                fig.savefig(tmp, dpi=110)
            plt.close(fig)
            paths.append(out / f"{name}.png")
        return paths

    def plot(self, states: Sequence[str] = ()) -> dict:
        """Figures by name: ``"overlay"`` (outputs and inputs of each controller on the nominal
        scenario, :func:`~mfpc_casadi.comparison.grids.nominal_scenario`, its first seed; needs
        ``keep="results"``) and, with several seeds or scenarios, ``"distributions"`` (box plots
        of each IAE and final error per controller). A controller has the same colour in both
        (:func:`~mfpc_casadi.comparison.figures.controller_styles`).

        Parameters
        ----------
        states : sequence of str
            True states to add to the overlay, one panel each (unmeasured ones too: which
            tank emptied first in the diverged runs).

        Examples
        --------
        >>> import mfpc_casadi as mc
        >>> from mfpc_casadi import plants
        >>> cmp = mc.compare(plants.two_tanks(), {"PI": lambda: mc.PI([mc.PILoop("h2", "u", kp=0.5, ti=20.0)])},
        ...                  {"short": plants.two_tanks_scenario(duration=5.0)}, keep="results")
        >>> len(cmp.plot(states=["h1"])["overlay"].axes)  # h2, u and the unmeasured h1
        3
        """
        from mfpc_casadi.comparison.figures import distribution_figure, overlay_figure

        figs = {}
        if self.results:
            figs["overlay"] = overlay_figure(self, states)
        if len(self.table) > self.table["controller"].nunique():
            figs["distributions"] = distribution_figure(self)
        return figs
