"""Equal-budget tuning of any controller: the same search, with the same number of trials, for every family.

:func:`tune_controller` searches a controller's settings with optuna's TPE sampler (seeded: the same
``sampler_seed`` gives the same trials). Every trial builds the controller with ``make(**params)``
and runs it once on every scenario and seed with :func:`~mfpc_casadi.comparison.runner.compare` (so a process
pool or a dask cluster runs the trial's runs, and a ``store`` lets a rerun reuse them); its score is
the ``objective`` of that comparison. ``budget`` trials are run; :class:`ControllerTuning` holds the
best settings, their score, every trial as a table and the convergence figure.

:func:`~mfpc_casadi.design.tuning.tune_model_free` is something else: a proposal for the model-free loops
computed from the plant's equations, without a single run. ``tune_controller`` is the same trial
budget for every family (PI gains; MPC weights and horizon; MFPC alpha, window, q, r and horizon;
HEOL gain and window), which is what a fair comparison of tuned controllers needs.

The search space
----------------
``space`` maps each keyword of ``make`` to

- ``(low, high, "linear")`` or ``(low, high, "log")``: a float uniform in ``[low, high]`` (``"log"``:
  uniform in its logarithm; ``low > 0``); when ``low`` and ``high`` are both Python ``int`` the
  parameter is an integer in ``low .. high`` (a horizon, a window in samples), otherwise a float
  (write ``1.0`` for a float bound of one);
- a list of choices (``[10, 20, 40]``, ``["hold", "play"]``): numbers, strings, booleans or None.

The score
---------
``objective="iae"``: the mean, over the trial's runs, of the sum over the controlled outputs (those
with a set-point: the ``<y>.iae`` columns of the comparison's table) of ``IAE_y / s_y``, in the
plant's time unit. ``s_y``, fixed before the search, makes outputs of different units comparable:
``error_scales[y]`` when given, else the largest span of ``y``'s set-point and initial value over
the scenarios (the size of the steps the loop must follow), else the largest magnitude of these
values (a regulation scenario), else 1. ``"ise"`` is the same with ``ISE_y / s_y**2``. A callable
``objective(comparison) -> float`` scores the trial's :class:`~mfpc_casadi.comparison.runner.Comparison`
itself (lower is better).

A trial with a run that did not complete (status diverged or failed; also a ``make`` that raised,
or a score that is not finite) has the value ``inf`` in the trials table and is never the best. The
sampler is told a finite value instead, :data:`FAILED_VALUE` times ``1 +`` the fraction of bad runs,
larger than any score a completed run can have: TPE ranks such trials last (among them, those with
fewer bad runs first) and keeps learning from them, which it would not from a failed trial state.
A completed run with solver trouble (status ``ok with solver trouble``) keeps its score; the table
counts it in ``troubled``, and the runs ending in a sustained oscillation or with a chattering input in
``oscillating`` and ``chattering`` (instead of :func:`~mfpc_casadi.comparison.runner.compare`'s warning per trial).
A :class:`~mfpc_casadi.design.loop_interaction.CouplingWarning` or :class:`~mfpc_casadi.comparison.fingerprints.StoreWarning`
comes once, from the first trial (the loops' pairing and whether the settings can be described do not
change with the values tried).

Ctrl-C stops the search: the ``KeyboardInterrupt`` propagates with the finished trials attached as
``err.result`` (a :class:`ControllerTuning`, ``interrupted=True``), as :func:`~mfpc_casadi.engine.simulate.simulate`
does with its partial run.

Examples
--------
A study tunes every family with the same budget on the nominal scenario, then evaluates the winners on
a mismatch grid (the true tanks off the model by ``nabla``) with other seeds:

>>> import mfpc_casadi as mc
>>> from mfpc_casadi import plants
>>> def make_pi(kp, ti):
...     return mc.PI([mc.PILoop("h2", "u", kp=kp, ti=ti)])
>>> def make_ip(alpha, gain):
...     return mc.IntelligentP([mc.IPLoop("h2", "u", alpha=alpha, window=3.0, gain=gain)])
>>> families = {"PI": (make_pi, {"kp": (0.05, 2.0, "log"), "ti": (5.0, 50.0, "log")}),
...             "iP": (make_ip, {"alpha": (1.0, 20.0, "log"), "gain": (0.05, 1.0, "log")})}
>>> nominal = plants.two_tanks_scenario(duration=40.0)
>>> tuned = {}
>>> for family, (make, space) in families.items():   # the same budget, runs and seeds for each
...     tuning = mc.tune_controller(make, space, plants.two_tanks(), nominal, budget=5, seeds=[0], progress=False)
...     tuned[family] = tuning.factory()                 # functools.partial(make, **tuning.params)
>>> grid = mc.scenario_grid(nominal, mc.true_plant_axis("nabla", [-0.2, 0.2], lambda v: plants.two_tanks(nabla=v)))
>>> held_out = mc.compare(plants.two_tanks(), tuned, grid, seeds=[10, 11], progress=False)
>>> held_out.table.groupby("controller")["ok"].sum().to_dict()
{'PI': 4, 'iP': 4}
"""

from __future__ import annotations

import functools
import logging
import math
import time
from dataclasses import dataclass
from typing import Callable, Mapping

import numpy as np

from mfpc_casadi.comparison.runner import Comparison, check_scenarios, check_seeds, compare, progress_bar
from mfpc_casadi.core.plant import Plant
from mfpc_casadi.core.scenario import Scenario, Schedule
from mfpc_casadi.design.tuning import TuningError

#: The value the sampler is told for a trial with diverged or failed runs, times ``1 +`` their
#: fraction: finite (TPE sorts values) and above any score of completed runs (an IAE is bounded by
#: the plausible range of the states, :mod:`mfpc_casadi.core.limits`, times the duration).
FAILED_VALUE = 1e100

#: The scales of a parameter's range.
SCALES = ("linear", "log")

#: The built-in objectives.
OBJECTIVES = ("iae", "ise")

#: What optuna can store as a categorical choice.
_CHOICE_TYPES = (type(None), bool, int, float, str)


def _optuna():
    """optuna, imported on first use (it takes a while to import, and only tuning needs it)."""
    try:
        import optuna
    except ImportError:
        raise ImportError("tune_controller needs optuna, a dependency of mfpc-casadi: pip install 'optuna>=3.1' "
                          "(or reinstall mfpc-casadi)") from None
    return optuna


@dataclass(frozen=True)
class _Dimension:
    """One parameter of the search space."""

    name: str
    kind: str  # "float", "int" or "choice"
    low: float | int | None = None
    high: float | int | None = None
    log: bool = False
    choices: tuple = ()

    def contains(self, value) -> bool:
        """Whether ``value`` is a point of this dimension."""
        if self.kind == "choice":
            return any(type(value) is type(c) and value == c for c in self.choices)
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
            return False
        if self.kind == "int" and int(value) != value:
            return False
        return self.low <= value <= self.high

    def distribution(self, optuna):
        d = optuna.distributions
        if self.kind == "choice":
            return d.CategoricalDistribution(self.choices)
        if self.kind == "int":
            return d.IntDistribution(self.low, self.high, log=self.log)
        return d.FloatDistribution(self.low, self.high, log=self.log)


_SPACE_HINT = ("map each keyword of make to (low, high, 'linear' | 'log') or to a list of choices, "
               "e.g. {'kp': (0.01, 10.0, 'log'), 'n_horizon': (5, 40, 'linear'), 'update': ['hold', 'play']}")


def _range_dimension(name: str, spec: tuple) -> _Dimension:
    if len(spec) != 3 or not isinstance(spec[2], str):
        raise TuningError(f"space[{name!r}] = {spec!r}: a range is (low, high, scale) with scale one of {SCALES}")
    low, high, scale = spec
    if scale not in SCALES:
        raise TuningError(f"space[{name!r}]: unknown scale {scale!r}; use one of {SCALES}")
    for bound in (low, high):
        if isinstance(bound, bool) or not isinstance(bound, (int, float, np.integer, np.floating)) \
                or not math.isfinite(bound):
            raise TuningError(f"space[{name!r}]: the bounds must be finite numbers, got {spec!r}")
    if not low < high:
        raise TuningError(f"space[{name!r}]: low {low!r} must be below high {high!r} (a fixed value belongs "
                          "in make, e.g. functools.partial(make, name=value))")
    if scale == "log" and low <= 0:
        raise TuningError(f"space[{name!r}]: a 'log' range needs low > 0, got {low!r}; use 'linear' or a "
                          "positive low")
    integer = all(isinstance(b, (int, np.integer)) for b in (low, high))
    if integer:
        return _Dimension(name, "int", int(low), int(high), scale == "log")
    return _Dimension(name, "float", float(low), float(high), scale == "log")


def _choice_dimension(name: str, spec: list) -> _Dimension:
    if not spec:
        raise TuningError(f"space[{name!r}] is an empty list of choices; give at least one value")
    bad = [c for c in spec if not isinstance(c, _CHOICE_TYPES)]
    if bad:
        raise TuningError(f"space[{name!r}]: choice {bad[0]!r} is a {type(bad[0]).__name__}; choices must be "
                          "numbers, strings, booleans or None (give names and map them to objects in make)")
    if len(set(map(repr, spec))) != len(spec):
        raise TuningError(f"space[{name!r}]: the choices {spec!r} repeat a value; list each once")
    return _Dimension(name, "choice", choices=tuple(spec))


def check_space(space) -> tuple[_Dimension, ...]:
    """The parameters of a search space, checked (:class:`~mfpc_casadi.design.tuning.TuningError` names a bad one).

    Parameters
    ----------
    space : mapping
        ``{keyword: (low, high, "linear" | "log") or [choices]}``.

    Examples
    --------
    >>> [(d.name, d.kind, d.log) for d in check_space({"kp": (0.1, 10.0, "log"), "n": (5, 40, "linear")})]
    [('kp', 'float', True), ('n', 'int', False)]
    >>> check_space({"kp": (1.0, 0.1, "log")})
    Traceback (most recent call last):
    ...
    mfpc_casadi.design.tuning.TuningError: space['kp']: low 1.0 must be below high 0.1 (a fixed value belongs in make, e.g. functools.partial(make, name=value))
    """
    if not isinstance(space, Mapping) or not space:
        raise TuningError(f"space must be a non-empty mapping: {_SPACE_HINT}; got {space!r}")
    dims = []
    for name, spec in space.items():
        if not isinstance(name, str) or not name.isidentifier():
            raise TuningError(f"space keys are make's keywords (identifiers), got {name!r}")
        if isinstance(spec, tuple):
            dims.append(_range_dimension(name, spec))
        elif isinstance(spec, list):
            dims.append(_choice_dimension(name, spec))
        else:
            raise TuningError(f"space[{name!r}] = {spec!r} is neither a range tuple nor a list of choices: "
                              f"{_SPACE_HINT}")
    return tuple(dims)


def output_scales(plant: Plant, scenarios, error_scales: Mapping[str, float] | None = None) -> dict[str, float]:
    """The scale ``s_y`` of each output's errors in the ``"iae"`` and ``"ise"`` objectives.

    ``error_scales[y]`` when given; else the largest span of ``y``'s set-point (sampled at the
    scenario's instants) and initial value over the scenarios that set one; else the largest magnitude
    of these values; else 1.

    Parameters
    ----------
    plant : Plant
        The controllers' model (its outputs are scaled).
    scenarios : Scenario or mapping of str to Scenario
        The scenarios of the search.
    error_scales : mapping of str to float, optional
        Scales given per output (positive, in the output's unit).

    Examples
    --------
    >>> import mfpc_casadi as mc
    >>> from mfpc_casadi import plants
    >>> sc = mc.Scenario(duration=10.0, sample_time=0.1, x0={"h1": 4.0, "h2": 4.0}, u0={"u": 0.1},
    ...                  setpoints={"h2": [(0.0, 4.5), (5.0, 5.5)]})   # h2 from 4, set-points 4.5 then 5.5
    >>> output_scales(plants.two_tanks(), sc)
    {'h2': 1.5}
    """

    scenarios = check_scenarios(plant, scenarios)
    given = dict(error_scales or {})
    for y, s in given.items():
        if y not in plant.output_names:
            raise TuningError(f"error_scales names {y!r}, not an output of {plant.name!r} {list(plant.output_names)}")
        if isinstance(s, bool) or not isinstance(s, (int, float, np.integer, np.floating)) \
                or not (math.isfinite(s) and s > 0):
            raise TuningError(f"error_scales[{y!r}] must be a positive number (in {y}'s unit), got {s!r}")
    out = {}
    for y in plant.output_names:
        if y in given:
            out[y] = float(given[y])
            continue
        span = size = 0.0
        for sc in scenarios.values():
            if y not in sc.setpoints:
                continue
            values = np.append(np.atleast_1d(Schedule.from_any(sc.setpoints[y])(sc.times)), sc.x0.get(y, np.nan))
            values = values[np.isfinite(values)]
            if values.size:
                span, size = max(span, float(np.ptp(values))), max(size, float(np.abs(values).max()))
        out[y] = span if span > 0 else size if size > 0 else 1.0
    return out


def _error_score(cmp: Comparison, metric: str, scales: Mapping[str, float]) -> float:
    """Mean over the runs of ``sum_y metric_y / s_y**p`` (``p`` 1 for the IAE, 2 for the ISE)."""
    import pandas as pd

    t = cmp.table
    columns = [c for c in t.columns if c.endswith(f".{metric}")]  # some: _scorer checked the set-points
    power = 1 if metric == "iae" else 2
    total = 0.0
    for c in columns:  # an output without a set-point in some scenario has NaN there: it adds nothing
        total = total + pd.to_numeric(t[c], errors="coerce").fillna(0.0) / scales[c[: -len(metric) - 1]] ** power
    return float(np.mean(total))


def _scorer(objective, scales: Mapping[str, float], scenarios: Mapping[str, Scenario]) -> Callable[[Comparison], float]:
    if callable(objective):
        return objective
    if objective not in OBJECTIVES:
        raise TuningError(f"objective must be one of {OBJECTIVES} or a callable(Comparison) -> float, got "
                          f"{objective!r}")
    if not any(y in sc.setpoints for sc in scenarios.values() for y in scales):
        raise TuningError(f"objective {objective!r}: no output has a set-point in the scenarios; give set-points "
                          "or a callable objective")
    return functools.partial(_error_score, metric=objective, scales=scales)


#: The counts of a trial's runs in its row of the trials table.
_COUNTS = ("runs", "ok", "troubled", "diverged", "failed", "oscillating", "chattering", "reused_runs")

#: The trials table's own columns (a parameter may not take one of these names).
TRIAL_COLUMNS = ("trial", "value", *_COUNTS, "seconds", "reason")


def _label(params: Mapping) -> str:
    """The controller's name in the trial's comparison (and its store): its settings, so equal
    settings share stored runs across trials and searches."""
    return ", ".join(f"{k}={v!r}" for k, v in params.items())


def _counts(cmp: Comparison) -> dict:
    t = cmp.table

    def flagged(suffix: str) -> int:
        cols = [c for c in t.columns if c.endswith(suffix)]
        return int(t[cols].eq(True).any(axis=1).sum()) if cols else 0

    diverged, failed, ok = int(t["diverged"].sum()), int(t["failed"].sum()), int(t["ok"].sum())
    return {"runs": len(t), "ok": ok, "troubled": len(t) - ok - int((t["diverged"] | t["failed"]).sum()),
            "diverged": diverged, "failed": failed, "oscillating": flagged(".oscillating"),
            "chattering": flagged(".chattering"), "reused_runs": cmp.reused_runs}


def _bad_reason(cmp: Comparison) -> str:
    bad = cmp.table[cmp.table["diverged"] | cmp.table["failed"]]
    first = bad.iloc[0]
    return f"{len(bad)} of {len(cmp.table)} runs bad; {first['scenario']}, seed {first['seed']}: {first['status']}"


@dataclass(frozen=True)
class _Trial:
    """One finished trial: its table row, its comparison (None when make raised) and what the sampler is told."""

    row: dict
    comparison: Comparison | None
    told: float


def _run_trial(make: Callable, params: dict, plant: Plant, scenarios: dict, seeds, executor, store,
               score: Callable[[Comparison], float], first: bool) -> _Trial:
    import warnings

    from mfpc_casadi.comparison.fingerprints import StoreWarning
    from mfpc_casadi.design.loop_interaction import CouplingWarning
    from mfpc_casadi.engine.chattering import ChatteringWarning
    from mfpc_casadi.engine.oscillation import OscillationWarning

    start = time.perf_counter()
    try:
        make(**params)  # a setting make refuses is a bad trial, not an error of the search
    except Exception as err:  # noqa: BLE001 - recorded in the trial's row
        row = {"value": math.inf, **dict.fromkeys(_COUNTS, 0),
               "reason": f"make raised {type(err).__name__}: {err}"}
        return _Trial({**row, "seconds": time.perf_counter() - start}, None, 2 * FAILED_VALUE)
    with warnings.catch_warnings():
        # counted per trial in the table's oscillating and chattering columns instead of a warning per trial
        warnings.simplefilter("ignore", OscillationWarning)
        warnings.simplefilter("ignore", ChatteringWarning)
        if not first:  # the loops' pairing and the settings' describability do not change with the values tried
            warnings.simplefilter("ignore", CouplingWarning)
            warnings.simplefilter("ignore", StoreWarning)
        cmp = compare(plant, {_label(params): functools.partial(make, **params)}, scenarios, seeds=seeds,
                      executor=executor, store=store, progress=False)
    counts = _counts(cmp)
    bad = counts["diverged"] + counts["failed"]
    if bad:
        value, told, reason = math.inf, FAILED_VALUE * (1 + bad / counts["runs"]), _bad_reason(cmp)
    else:
        value, reason = float(score(cmp)), ""
        if not math.isfinite(value):
            value, told, reason = math.inf, 2 * FAILED_VALUE, f"the objective gave {value!r}"
        elif abs(value) >= FAILED_VALUE:
            raise TuningError(f"the objective gave {value:g} for {params}, beyond FAILED_VALUE = {FAILED_VALUE:g} "
                              "(what the sampler is told for diverged runs); scale it down")
        else:
            told = value
    row = {"value": value, **counts, "seconds": time.perf_counter() - start, "reason": reason}
    return _Trial(row, cmp, told)


@dataclass(frozen=True, repr=False, eq=False)  # eq: a DataFrame has no truth value
class ControllerTuning:
    """What :func:`tune_controller` found.

    Attributes
    ----------
    params : dict or None
        The best trial's settings (the keywords of ``make``); None when no trial completed all its
        runs (only after an interrupt: otherwise :func:`tune_controller` raises).
    value : float
        Its score (``inf`` when ``params`` is None).
    trials : pandas.DataFrame
        One row per trial, in order: ``trial`` (its number), the parameters, ``value`` (``inf`` for
        a trial with diverged or failed runs), the counts of its ``runs`` (``ok``, ``troubled``: completed
        with solver trouble, ``diverged``, ``failed``, ``oscillating``, ``chattering``,
        ``reused_runs`` from the store), ``seconds`` (wall clock) and ``reason`` (why a trial is bad).
    objective : str
        ``"iae"``, ``"ise"`` or the callable's name.
    budget : int
        The trials asked for.
    sampler_seed : int
        The TPE sampler's seed.
    error_scales : dict
        The scale ``s_y`` of each output (:func:`output_scales`).
    make : callable
        The controller builder.
    best_comparison : Comparison or None
        The best trial's comparison (its runs' table).
    interrupted : bool
        Ctrl-C stopped the search before ``budget`` trials.

    Examples
    --------
    >>> import mfpc_casadi as mc
    >>> from mfpc_casadi import plants
    >>> def make_pi(kp):
    ...     return mc.PI([mc.PILoop("h2", "u", kp=kp, ti=20.0)])
    >>> tuning = mc.tune_controller(make_pi, {"kp": (0.1, 2.0, "log")}, plants.two_tanks(),
    ...                             plants.two_tanks_scenario(duration=20.0), budget=3, seeds=1, progress=False)
    >>> list(tuning.trials.columns)
    ['trial', 'kp', 'value', 'runs', 'ok', 'troubled', 'diverged', 'failed', 'oscillating', 'chattering', 'reused_runs', 'seconds', 'reason']
    >>> tuning.table(top=1)["kp"].item() == tuning.params["kp"]
    True
    """

    params: dict | None
    value: float
    trials: object
    objective: str
    budget: int
    sampler_seed: int
    error_scales: dict
    make: Callable
    best_comparison: Comparison | None = None
    interrupted: bool = False

    def factory(self) -> Callable:
        """``functools.partial(make, **params)``: the tuned controller's factory, for :func:`~mfpc_casadi.comparison.runner.compare`."""
        if self.params is None:
            raise TuningError("no trial completed its runs, so there is no tuned controller; run more trials")
        return functools.partial(self.make, **self.params)

    def table(self, top: int | None = None):
        """The trials best first (bad ones last, in trial order); ``top`` rows only when given.

        Parameters
        ----------
        top : int, optional
            How many rows.
        """
        ranked = self.trials.sort_values(["value", "trial"], kind="stable")
        return ranked if top is None else ranked.head(top)

    def plot(self):
        """The convergence figure: each trial's value (bad trials as crosses along the top) and the best so far."""
        import matplotlib.pyplot as plt

        t = self.trials
        fig, ax = plt.subplots(figsize=(8.0, 4.0))
        good = np.isfinite(t["value"].to_numpy(dtype=float))
        ax.plot(t["trial"][good], t["value"][good], "o", color="tab:blue", alpha=0.6, label="trial")
        best = t["value"].where(good).cummin().ffill()  # a bad trial keeps the best so far
        ax.step(t["trial"], best, where="post", color="tab:orange", label="best so far")
        if (~good).any():
            ax.plot(t["trial"][~good], np.full((~good).sum(), 0.97), "x", color="tab:red",
                    transform=ax.get_xaxis_transform(), label=f"diverged or failed runs ({(~good).sum()})")
        values = t["value"][good]
        if len(values) and values.min() > 0 and values.max() / values.min() > 20:
            ax.set_yscale("log")
        ax.set_xlabel("trial")
        what = {"iae": "IAE", "ise": "ISE"}.get(self.objective)
        ax.set_ylabel(f"scaled {what}, mean per run" if what else f"{self.objective} (lower is better)")
        ax.set_title(f"tune_controller: {len(t)} of {self.budget} trials, best {self.value:.4g}")
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small")
        fig.tight_layout()
        return fig

    def __repr__(self) -> str:
        t = self.trials
        bad = int((~np.isfinite(t["value"].to_numpy(dtype=float))).sum()) if len(t) else 0
        stop = ", interrupted" if self.interrupted else ""
        return (f"ControllerTuning({self.objective} = {self.value:.6g} at {self.params}; {len(t)} of {self.budget} "
                f"trials, {bad} with diverged or failed runs{stop})")


class _QuietOptuna:
    """optuna's logging at WARNING while the search runs (it logs every trial at INFO), restored after."""

    def __init__(self, optuna):
        self.optuna, self.before = optuna, None

    def __enter__(self):
        self.before = self.optuna.logging.get_verbosity()
        self.optuna.logging.set_verbosity(logging.WARNING)

    def __exit__(self, *exc):
        self.optuna.logging.set_verbosity(self.before)


def _check_call(make, plant, budget, space) -> tuple[_Dimension, ...]:
    if not callable(make):
        raise TuningError(f"make must be a callable building a controller from the space's keywords, got "
                          f"{type(make).__name__}")
    if not isinstance(plant, Plant):
        raise TuningError(f"tune_controller needs a Plant, got {type(plant).__name__}")
    if isinstance(budget, bool) or not isinstance(budget, (int, np.integer)) or budget < 1:
        raise TuningError(f"budget must be a positive number of trials, got {budget!r}")
    dims = check_space(space)
    clash = [d.name for d in dims if d.name in TRIAL_COLUMNS]
    if clash:
        raise TuningError(f"parameter name(s) {clash} are columns of the trials table {TRIAL_COLUMNS}; rename the "
                          "keyword in make (e.g. a wrapper function)")
    return dims


def check_initial(initial: Mapping | None, dims: tuple[_Dimension, ...]) -> dict | None:
    """``initial`` checked against the space: every keyword once, each value inside its dimension.

    Examples
    --------
    >>> dims = check_space({"kp": (0.1, 10.0, "log"), "n": [10, 20]})
    >>> check_initial({"kp": 2.0, "n": 20}, dims)
    {'kp': 2.0, 'n': 20}
    >>> check_initial({"kp": 20.0, "n": 20}, dims)
    Traceback (most recent call last):
    ...
    mfpc_casadi.design.tuning.TuningError: initial['kp'] = 20.0 is outside the space (0.1 .. 10.0); move it inside or widen the space
    """
    if initial is None:
        return None
    if not isinstance(initial, Mapping):
        raise TuningError(f"initial must map each keyword of the space to a value, got {initial!r}")
    names = [d.name for d in dims]
    if set(initial) != set(names):
        raise TuningError(f"initial has the keywords {sorted(initial)}, the space {sorted(names)}; give one value "
                          "for each keyword of the space")
    for d in dims:
        if not d.contains(initial[d.name]):
            where = f"the choices {list(d.choices)}" if d.kind == "choice" else f"({d.low} .. {d.high})"
            raise TuningError(f"initial[{d.name!r}] = {initial[d.name]!r} is outside the space {where}; move it "
                              "inside or widen the space")
    return {n: initial[n] for n in names}


def _best(trials: list[_Trial]) -> _Trial | None:
    finite = [t for t in trials if math.isfinite(t.row["value"])]
    return min(finite, key=lambda t: t.row["value"]) if finite else None  # min keeps the first of equal values


def _result(trials: list[_Trial], dims, budget, objective, sampler_seed, scales, make, interrupted) -> ControllerTuning:
    import pandas as pd

    names = [d.name for d in dims]
    table = pd.DataFrame([t.row for t in trials], columns=["trial", *names, *TRIAL_COLUMNS[1:]])
    best = _best(trials)
    label = objective if isinstance(objective, str) else getattr(objective, "__name__", type(objective).__name__)
    return ControllerTuning(
        params=None if best is None else {n: best.row[n] for n in names},
        value=math.inf if best is None else best.row["value"], trials=table, objective=label, budget=int(budget),
        sampler_seed=sampler_seed, error_scales=dict(scales), make=make,
        best_comparison=None if best is None else best.comparison, interrupted=interrupted)


def tune_controller(make: Callable, space: Mapping, plant: Plant, scenarios, *, budget: int, seeds,
                    objective: str | Callable[[Comparison], float] = "iae", executor=None, store=None,
                    progress: bool | None = None, sampler_seed: int = 0,
                    error_scales: Mapping[str, float] | None = None, initial: Mapping | None = None) -> ControllerTuning:
    """Search a controller's settings with ``budget`` trials of optuna's TPE sampler, each one :func:`compare`.

    Parameters
    ----------
    make : callable
        ``make(**params) -> Controller``; a module-level function for process and dask executors
        (each trial's factory is ``functools.partial(make, **params)``, which they pickle).
    space : mapping
        ``{keyword: (low, high, "linear" | "log") or [choices]}`` (integer when both bounds are
        ints; see the module's docstring).
    plant : Plant
        The controllers' model.
    scenarios : Scenario or mapping of str to Scenario
        The scenarios every trial runs (nominal ones, for a study that evaluates the winner elsewhere).
    budget : int
        The number of trials (the same for every family in a fair comparison).
    seeds : int or sequence of int
        The noise seeds of every trial's runs (as in :func:`compare`).
    objective : {"iae", "ise"} or callable
        What is minimized: the mean over the runs of the scaled IAE (ISE) summed over the controlled
        outputs, or ``objective(comparison) -> float`` (called for trials whose runs all completed; its
        values must stay below :data:`FAILED_VALUE`).
    executor : concurrent.futures.Executor, optional
        Where each trial's runs go (as in :func:`compare`).
    store : path, optional
        A folder of finished runs shared by the trials: a rerun of the search (or a trial with the
        settings of an earlier one) reuses its runs.
    progress : bool, optional
        A progress bar over the trials (default: on in a terminal, off under CI).
    sampler_seed : int
        The TPE sampler's seed: the same seed, the same trials.
    error_scales : mapping of str to float, optional
        ``{output: s_y}``, the scales of the outputs' errors in ``"iae"`` and ``"ise"`` (default:
        :func:`output_scales`).
    initial : mapping, optional
        Settings tried first, as one of the ``budget`` trials (e.g. the hand tuning, so the search
        starts from it: the best is then never worse on these scenarios). Default: none, every trial
        from the sampler.

    Returns
    -------
    ControllerTuning

    Raises
    ------
    TuningError
        For a bad space, budget or objective (before any run), a callable objective's value beyond
        :data:`FAILED_VALUE`, or when every trial had diverged or failed runs (the message gives the
        first reasons).
    KeyboardInterrupt
        On Ctrl-C, with the finished trials as ``err.result`` (``interrupted=True``).

    Examples
    --------
    >>> import mfpc_casadi as mc
    >>> from mfpc_casadi import plants
    >>> def make_pi(kp, ti):
    ...     return mc.PI([mc.PILoop("h2", "u", kp=kp, ti=ti)])
    >>> tuning = mc.tune_controller(make_pi, {"kp": (0.05, 2.0, "log"), "ti": (5.0, 50.0, "log")}, plants.two_tanks(),
    ...                             plants.two_tanks_scenario(duration=30.0), budget=4, seeds=1, progress=False)
    >>> len(tuning.trials), sorted(tuning.params), bool(tuning.value == tuning.trials["value"].min())
    (4, ['kp', 'ti'], True)
    """
    from mfpc_casadi.core.interrupts import interrupt_guard

    optuna = _optuna()
    dims = _check_call(make, plant, budget, space)
    start = check_initial(initial, dims)
    scenarios = check_scenarios(plant, scenarios)
    check_seeds(seeds)
    scales = output_scales(plant, scenarios, error_scales)
    score = _scorer(objective, scales, scenarios)
    distributions = {d.name: d.distribution(optuna) for d in dims}
    trials: list[_Trial] = []
    finish = functools.partial(_result, trials, dims, budget, objective, sampler_seed, scales, make)
    bar = progress_bar(int(budget), progress, desc="trials", unit="trial")
    try:
        with interrupt_guard(), _QuietOptuna(optuna):
            study = optuna.create_study(direction="minimize", sampler=optuna.samplers.TPESampler(seed=sampler_seed))
            if start is not None:
                study.enqueue_trial(start)
            for _ in range(int(budget)):
                trial = study.ask(distributions)
                done = _run_trial(make, dict(trial.params), plant, scenarios, seeds, executor, store, score,
                                  first=not trials)
                study.tell(trial, done.told)
                trials.append(_Trial({"trial": trial.number, **trial.params, **done.row}, done.comparison, done.told))
                if bar is not None:
                    bar.update(1)
                    best = _best(trials)
                    bar.set_postfix(best="none yet" if best is None else f"{best.row['value']:.4g}")
    except KeyboardInterrupt as err:
        err.result = finish(True)
        raise
    finally:
        if bar is not None:
            bar.close()
    if _best(trials) is None:
        reasons = "; ".join(f"trial {t.row['trial']}: {t.row['reason']}" for t in trials[:3])
        raise TuningError(f"every one of the {len(trials)} trials had diverged or failed runs ({reasons}); widen or "
                          "move the space towards stable settings, or check make")
    return finish(False)
