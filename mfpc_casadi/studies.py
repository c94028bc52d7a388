"""Robustness studies of the paper's controllers: model mismatch, noise and disturbances, many runs.

Two studies, each a grid of scenarios on which every controller of the registered experiments
runs with the experiments' own tunings (imported from :mod:`mfpc_casadi.experiments`, never
re-tuned):

``two_tanks-robustness``
    The true tanks off the model by ``nabla`` (``k1 (1 + nabla)``, ``k2 (1 - nabla)``) from
    -0.4 to +0.4, measurement noise std 0, 0.1, 0.2, many seeds; MFPC, iP, HEOL, NMPC (nominal
    model), LinearMPC (nominal model at h2 = 4), PI. The NMPC moves every 1 s as in
    ``two_tanks-nmpc`` while the others move every 0.1 s: :class:`ControlPeriod` gives it its
    own control period inside the shared 0.1-s scenario (the same inputs, bit for bit, as the
    NMPC on a 1-s-period scenario), so one grid serves every controller.
``cstr-robustness``
    The unmeasured inlet-flow (F0) step from -30 % to +30 %, and the true reactor's
    pre-exponential factor ``k0`` and heat of reaction ``dH`` off the controllers' model by
    -20 %, 0, +20 % (``plants.cstr().with_params(k0=..., dH=...)``). MFPC and iP know only
    their alphas, HEOL the nominal flat model, NMPC and LinearMPC the nominal model.

In both, every controller sees only the present set-point (the MPCs run without set-point
preview, as their ``knowledge`` column shows): the same information for all.

``mfpc-casadi reproduce`` runs both at a reduced size (:data:`REDUCED`) and, with ``--full``,
at full size (:data:`FULL`; ``--seeds N`` sets the number of noise seeds of either). Each
writes ``NAME.csv`` (one row per run, with the grid's axes as columns), ``NAME.md`` (summary
per controller and axis value) and ``NAME.png`` (error against the axis, one band per
controller). Noise-free scenarios are run for one seed only (every seed gives the same run).
The NMPCs are the experiments' with CasADi's evaluation warnings off (``show_eval_warnings``): a
diverging run would print them by the dozen, and its outcome records it anyway.

The functions :func:`two_tanks_robustness` and :func:`cstr_robustness` return
``(plant, controllers, scenarios)`` (the full grids), the form ``mfpc-casadi compare`` takes::

    mfpc-casadi compare mfpc_casadi.studies:cstr_robustness --workers 2
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from . import plants
from .controllers.base import Controller, ControllerError
from .experiments import heol as _heol
from .experiments import lmpc as _lmpc
from .experiments import mfpc as _mfpc
from .experiments import mfpc2 as _mfpc2
from .experiments import nmpc as _nmpc
from .experiments import pi as _pi
from .grids import Axis, noise_axis, scenario_grid, true_plant_axis
from .scenario import ParameterStep
from .study import Comparison, compare


# ------------------------------------------------------------------------ controller factories

class ControlPeriod(Controller):
    """Run a controller with its own control period, a whole multiple of the scenario's.

    The inner controller is told ``control_period`` at reset and sees ``control_instant`` only
    at its multiples; it still observes every sample (its estimator or Kalman filter runs at
    the sampling). Between its moves it returns ``None`` (the engine holds the input), so a
    run equals the inner controller's run on a scenario with that period, input for input.

    Parameters
    ----------
    controller : Controller
        The controller (e.g. an NMPC).
    control_period : float
        Its period, in the plant's time unit.
    """

    def __init__(self, controller: Controller, control_period: float) -> None:
        if not isinstance(controller, Controller):
            raise ControllerError(f"ControlPeriod wraps a Controller, got {type(controller).__name__}")
        if not (isinstance(control_period, (int, float)) and math.isfinite(control_period) and control_period > 0):
            raise ControllerError(f"control_period must be a positive time, got {control_period!r}")
        self.inner = controller
        self.control_period = float(control_period)
        self.setup = None
        self.name, self.knowledge = controller.name, controller.knowledge
        self._every = 1

    @property
    def signals(self) -> dict:
        """The inner controller's signals (what the engine records)."""
        return self.inner.signals

    @signals.setter
    def signals(self, value) -> None:  # the base class resets it; the inner controller owns it
        pass

    def reset(self, setup) -> None:
        """Reset the inner controller with this control period."""
        every = self.control_period / setup.control_period
        if abs(every - round(every)) > 1e-9 or round(every) < 1:
            raise ControllerError(f"control_period {self.control_period:g} is not a whole multiple of the "
                                  f"scenario's {setup.control_period:g}")
        self.setup = setup
        self._every = int(round(self.control_period / setup.sample_time))
        self.inner.reset(dataclasses.replace(setup, control_period=self.control_period))

    def step(self, obs):
        """The inner controller's step, control instants at this period only."""
        return self.inner.step(dataclasses.replace(obs, control_instant=obs.k % self._every == 0))

    def __repr__(self) -> str:
        return f"ControlPeriod({self.inner!r}, {self.control_period:g})"


def _controller_of(build: Callable) -> Controller:
    """The controller of an experiment's ``build() -> (model, controller, scenario)``."""
    return build()[1]


def _quiet_nmpc(build: Callable) -> Controller:
    """The experiment's NMPC, its settings unchanged but for CasADi's NaN/Inf evaluation warnings
    (``show_eval_warnings``), which a run that diverges would print by the dozen: the outcome
    already records it."""
    nmpc = build()[1]
    options = {**nmpc.settings.solver_options, "show_eval_warnings": False}
    return type(nmpc)(dataclasses.replace(nmpc.settings, solver_options=options))


def _with_period(build: Callable, control_period: float) -> Controller:
    return ControlPeriod(_quiet_nmpc(build), control_period)


def _factory(build: Callable) -> Callable[[], Controller]:
    # functools.partial of module-level functions: picklable for process and dask executors
    return functools.partial(_controller_of, build)


def tanks_controllers() -> dict[str, Callable[[], Controller]]:
    """The two-tank controllers with the tunings of the ``two_tanks-*`` experiments: the paper's
    six and the order-2 MFPC (``two_tanks-mfpc2``)."""
    return {"MFPC": _factory(_mfpc.build_tanks_mfpc), "MFPC2": _factory(_mfpc2.build_tanks_mfpc2),
            "iP": _factory(_mfpc.build_tanks_ip),
            "HEOL": _factory(_heol.build_tanks_heol),
            "NMPC": functools.partial(_with_period, _nmpc.build_tanks_nmpc, _nmpc.TANKS_CONTROL_PERIOD),
            "LinearMPC": _factory(_lmpc.build_tanks_lmpc), "PI": _factory(_pi.build_tanks_pi)}


def cstr_controllers() -> dict[str, Callable[[], Controller]]:
    """The CSTR controllers with the tunings of the ``cstr-*`` experiments: the paper's six and the
    MFPC with an order-2 concentration loop (``cstr-mfpc2``)."""
    return {"MFPC": _factory(_mfpc.build_cstr_mfpc), "MFPC2": _factory(_mfpc2.build_cstr_mfpc2),
            "iP": _factory(_mfpc.build_cstr_ip),
            "HEOL": _factory(_heol.build_cstr_heol), "NMPC": functools.partial(_quiet_nmpc, _nmpc.build_cstr_nmpc),
            "LinearMPC": _factory(_lmpc.build_cstr_lmpc), "PI": _factory(_pi.build_cstr_pi)}


# ------------------------------------------------------------------------------------- grids

@dataclass(frozen=True)
class Size:
    """How big a study is: the grid's values and the number of noise seeds."""

    nabla: tuple[float, ...]
    noise: tuple[float, ...]
    seeds: int
    f0_step: tuple[float, ...]
    mismatch: tuple[float, ...]


#: Full size: the issue's grids, 20 seeds (``mfpc-casadi reproduce --full``).
FULL = Size(nabla=(-0.4, -0.3, -0.2, -0.1, 0.0, 0.1, 0.2, 0.3, 0.4), noise=(0.0, 0.1, 0.2), seeds=20,
            f0_step=(-0.3, -0.2, -0.1, 0.0, 0.1, 0.2, 0.3), mismatch=(-0.2, 0.0, 0.2))

#: Reduced size (``mfpc-casadi reproduce``): 60 + 162 runs, 110 s on the 2-core development
#: machine (``--seeds 2``: 30 more two-tank runs, about +40 s).
REDUCED = Size(nabla=(-0.4, -0.2, 0.0, 0.2, 0.4), noise=(0.0, 0.2), seeds=1,
               f0_step=(-0.3, 0.1, 0.3), mismatch=(-0.2, 0.0, 0.2))


def _tanks_true_plant(nabla: float):
    return plants.two_tanks(nabla=nabla)


def tanks_grid(nabla: Sequence[float] = FULL.nabla, noise: Sequence[float] = FULL.noise):
    """``{name: Scenario}`` and ``{name: {"nabla": v, "noise": s}}``: the paper's 400-s run
    (set-points 3 -> 5 -> 2 -> 6, 0.1-s sampling and control) on true tanks off by ``nabla``."""
    grid = scenario_grid(plants.two_tanks_scenario(), true_plant_axis("nabla", nabla, _tanks_true_plant),
                         noise_axis(noise))
    values = [{"nabla": float(a), "noise": float(b)} for a, b in itertools.product(nabla, noise)]
    return grid, dict(zip(grid, values))


def _percent(values: Sequence[float]) -> tuple[str, ...]:
    return tuple(f"{100 * v:+.0f}%" for v in values)


def _f0_step(scenario, step: float):
    nominal = plants.CSTR_PARAMS["F0"]
    events = [dataclasses.replace(d, value=nominal * (1 + step)) if isinstance(d, ParameterStep) and d.name == "F0"
              else d for d in scenario.disturbances]
    return dataclasses.replace(scenario, disturbances=events)


def _true_param(param: str):
    def apply(scenario, error: float):
        true = scenario.true_plant or plants.cstr()
        return dataclasses.replace(scenario, true_plant=true.with_params(**{param: plants.CSTR_PARAMS[param] * (1 + error)}))
    return apply


def cstr_grid(f0_step: Sequence[float] = FULL.f0_step, mismatch: Sequence[float] = FULL.mismatch):
    """``{name: Scenario}`` and ``{name: {"F0_step": s, "k0_error": e, "dH_error": f}}``: the
    paper's 50-min run, the F0 step at 10 min of ``f0_step`` (relative), the true reactor's
    ``k0`` and ``dH`` off the model by ``mismatch`` (relative) each."""
    axes = (Axis("F0_step", tuple(f0_step), _f0_step, labels=_percent(f0_step)),
            Axis("k0", tuple(mismatch), _true_param("k0"), labels=_percent(mismatch)),
            Axis("dH", tuple(mismatch), _true_param("dH"), labels=_percent(mismatch)))
    grid = scenario_grid(plants.cstr_scenario(), *axes)
    values = [{"F0_step": float(a), "k0_error": float(b), "dH_error": float(c)}
              for a, b, c in itertools.product(f0_step, mismatch, mismatch)]
    return grid, dict(zip(grid, values))


def two_tanks_robustness():
    """``(plant, controllers, scenarios)`` of the full two-tank grid (27 scenarios), for
    ``mfpc-casadi compare mfpc_casadi.studies:two_tanks_robustness``."""
    return plants.two_tanks(), tanks_controllers(), tanks_grid()[0]


def cstr_robustness():
    """``(plant, controllers, scenarios)`` of the full CSTR grid (63 scenarios), for
    ``mfpc-casadi compare mfpc_casadi.studies:cstr_robustness``."""
    return plants.cstr(), cstr_controllers(), cstr_grid()[0]


# ------------------------------------------------------------------------------------- runs

def _run_grid(plant, controllers, grid, axes: dict, seeds: Sequence[int], noise_of, **compare_kwargs) -> Comparison:
    """``compare`` on the grid, noise-free scenarios for the first seed only; the axes as columns."""
    quiet = {k: v for k, v in grid.items() if noise_of(v) == 0}
    noisy = {k: v for k, v in grid.items() if noise_of(v) != 0}
    rows = []
    for part, part_seeds in ((quiet, list(seeds)[:1]), (noisy, list(seeds))):
        if part:
            rows += compare(plant, controllers, part, seeds=part_seeds, **compare_kwargs).table.to_dict("records")
    cmp = Comparison.from_rows(rows, plant_name=plant.name)
    t = cmp.table
    where = list(t.columns).index("seed") + 1
    first = next(iter(axes.values()))
    for n, name in enumerate(first):
        t.insert(where + n, name, t["scenario"].map(lambda s, name=name: axes[s][name]))
    order = {name: i for i, name in enumerate(grid)}
    controller_order = {name: i for i, name in enumerate(controllers)}
    cmp.table = t.sort_values(["controller", "scenario", "seed"],
                              key=lambda col: col.map(controller_order) if col.name == "controller"
                              else col.map(order) if col.name == "scenario" else col).reset_index(drop=True)
    return cmp


def run_two_tanks(size: Size = REDUCED, seeds: Sequence[int] | None = None, **compare_kwargs) -> Comparison:
    """The two-tank study at ``size`` (``seeds`` default ``0 .. size.seeds - 1``); ``compare_kwargs``
    go to :func:`~mfpc_casadi.study.compare` (``executor``, ``progress``, ``store``)."""
    grid, axes = tanks_grid(size.nabla, size.noise)
    seeds = list(range(size.seeds)) if seeds is None else list(seeds)
    return _run_grid(plants.two_tanks(), tanks_controllers(), grid, axes, seeds, lambda sc: sc.noise_std,
                     **compare_kwargs)


def run_cstr(size: Size = REDUCED, seeds: Sequence[int] | None = None, **compare_kwargs) -> Comparison:
    """The CSTR study at ``size``; its scenarios are noise-free, so only the first seed runs."""
    grid, axes = cstr_grid(size.f0_step, size.mismatch)
    seeds = [0] if seeds is None else list(seeds)
    return _run_grid(plants.cstr(), cstr_controllers(), grid, axes, seeds, lambda sc: sc.noise_std, **compare_kwargs)


# ---------------------------------------------------------------------------------- figures

_COLORS = {"MFPC": "tab:blue", "iP": "tab:cyan", "HEOL": "tab:green", "NMPC": "tab:red",
           "LinearMPC": "tab:orange", "PI": "tab:gray"}


#: Errors below this are drawn at it on the log scales (an exact-model run without disturbance
#: has zero error).
FLOOR = 1e-6


def _band(ax, table, x: str, column: str, line=None, log: bool = True, legend_counts: bool = True) -> None:
    """Per controller: min-max band of ``column`` over the other axes and seeds, against ``x``;
    the median (or, with ``line``, the rows ``line`` selects) as a line. Runs that did not
    complete (diverged, failed: their errors are ``inf``) are left out of the band and counted,
    per controller in the legend and per ``x`` value above the axes. On a log scale, values
    below :data:`FLOOR` are drawn at it."""
    missing = {}
    if log:
        table = table.assign(**{column: np.maximum(table[column].to_numpy(dtype=float), FLOOR)})
    for controller, rows in table.groupby("controller", sort=False):
        color = _COLORS.get(controller)
        xs = sorted(rows[x].unique())
        lo, hi, mid, bad = [], [], [], 0
        for v in xs:
            vals = rows.loc[rows[x] == v, column].to_numpy(dtype=float)
            finite = vals[np.isfinite(vals)]
            bad += int(vals.size - finite.size)
            missing[v] = missing.get(v, 0) + int(vals.size - finite.size)
            lo.append(finite.min() if finite.size else np.nan)
            hi.append(finite.max() if finite.size else np.nan)
            if line is None:
                mid.append(np.median(finite) if finite.size else np.nan)
            else:
                chosen = rows.loc[(rows[x] == v) & line(rows), column].to_numpy(dtype=float)
                mid.append(np.median(chosen) if chosen.size and np.all(np.isfinite(chosen)) else np.nan)
        label = controller + (f" ({bad} not completed)" if bad and legend_counts else "")
        ax.fill_between(xs, lo, hi, color=color, alpha=0.15, lw=0)
        ax.plot(xs, mid, "o-", color=color, lw=1.3, ms=3, label=label)
    every = sorted(table[x].unique())
    pad = 0.05 * (every[-1] - every[0] or 1.0)
    ax.set_xlim(every[0] - pad, every[-1] + pad)  # also where no run completed
    for v, n in missing.items():
        if n:
            ax.annotate(f"{n} not\ncompleted", (v, 1.0), xycoords=("data", "axes fraction"), ha="center",
                        va="bottom", fontsize=7, color="red")
    if log:
        ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both")


def tanks_figure(cmp: Comparison):
    """h2's IAE (top) and final error (bottom) against nabla, one band per controller: first
    column over seeds and noise levels (line: median), then one column per noise level (band
    over its seeds)."""
    import matplotlib.pyplot as plt

    t = cmp.table
    noises = sorted(t["noise"].unique())
    cols = [("all noise levels", t)] + [(f"noise std {v:g}", t[t["noise"] == v]) for v in noises]
    fig, axes = plt.subplots(2, len(cols), figsize=(3.9 * len(cols), 7.0), sharex=True, sharey="row", squeeze=False)
    for j, (title, part) in enumerate(cols):
        for i, metric in enumerate(("h2.iae", "h2.final_abs_error")):
            ax = axes[i, j]
            _band(ax, part, "nabla", metric, legend_counts=j == 0)
            if j == 0:
                ax.set_ylabel(metric)
            if i == 0:
                ax.set_title(title, fontsize=10, pad=18)
        axes[1, j].set_xlabel("nabla")
    axes[0, 0].legend(fontsize=7, loc="lower left")
    seeds = t.loc[t["noise"] > 0, "seed"].nunique()
    fig.suptitle(f"Two tanks: true plant k1 (1 + nabla), k2 (1 - nabla); controllers on the nominal model. "
                 f"Line = median, band = min-max over {seeds} seed(s) (noise-free: one run)", fontsize=10)
    fig.tight_layout()
    return fig


def cstr_figure(cmp: Comparison):
    """c's and h's IAE: against the F0 step with the exact model (top), and against the model
    mismatch (bottom; line = median, band = min-max over the F0 steps), per controller. The
    runs without a step (F0 step 0) are in the tables, not drawn."""
    import matplotlib.pyplot as plt

    t = cmp.table.assign(F0_step_percent=lambda d: 100 * d["F0_step"])
    t = t[t["F0_step"] != 0] if (t["F0_step"] != 0).any() else t  # no step: zero error, in the tables
    cases = sorted(set(zip(t["k0_error"], t["dH_error"])))
    t["mismatch"] = [cases.index(c) for c in zip(t["k0_error"], t["dH_error"])]
    exact = t[(t["k0_error"] == 0) & (t["dH_error"] == 0)]
    fig, axes = plt.subplots(2, 2, figsize=(12, 8))
    for j, col in enumerate(("c.iae", "h.iae")):
        top, bottom = axes[0, j], axes[1, j]
        if len(exact):
            _band(top, exact, "F0_step_percent", col)
        top.set_xlabel("F0 step (%), exact model")
        top.set_title(f"{col}, exact model", fontsize=10, pad=18)
        _band(bottom, t, "mismatch", col, legend_counts=j == 0)
        bottom.set_xticks(range(len(cases)), [f"k0 {100 * k:+.0f}%\ndH {100 * d:+.0f}%" for k, d in cases], fontsize=8)
        bottom.set_xlabel("true plant vs model")
        bottom.set_title(f"{col} against the mismatch (band: the F0 steps)", fontsize=10, pad=18)
    axes[1, 0].legend(fontsize=8)
    fig.suptitle(f"CSTR: unmeasured F0 steps {', '.join(f'{100 * v:+.0f}%' for v in sorted(t['F0_step'].unique()))} "
                 "at 10 min; every controller on the nominal model", fontsize=10)
    fig.tight_layout()
    return fig


# ---------------------------------------------------------------------------------- registry

@dataclass(frozen=True)
class Study:
    """A named robustness study that ``mfpc-casadi reproduce`` runs.

    Attributes
    ----------
    name : str
        ``<plant>-robustness``.
    plant_key : str
        The plant's name.
    description : str
        One line for ``mfpc-casadi list``.
    run : callable
        ``run(size, seeds=None, **compare_kwargs) -> Comparison``.
    figure : callable
        ``figure(comparison) -> matplotlib Figure``.
    by : tuple of tuple of str
        The groupings of its summary (one table each), e.g. ``(("controller", "nabla"),)``.
    columns : tuple of str
        The metric columns of its summary.
    """

    name: str
    plant_key: str
    description: str
    run: Callable[..., Comparison]
    figure: Callable[[Comparison], object]
    by: tuple[tuple[str, ...], ...]
    columns: tuple[str, ...]

    @property
    def files(self) -> list[str]:
        """The files it writes in the output folder."""
        return [f"{self.name}.csv", f"{self.name}.md", f"{self.name}.png"]

    def summary_markdown(self, cmp: Comparison) -> str:
        """One table per grouping: runs, diverged, failed; mean, std, median, worst of each column."""
        return "\n".join(f"## by {', '.join(by)}\n\n{cmp.to_markdown(by=by, columns=self.columns)}" for by in self.by)


_STUDIES = {s.name: s for s in (
    Study("two_tanks-robustness", "two_tanks",
          "two tanks, nabla -0.4..+0.4 x noise std 0..0.2 x seeds; MFPC, iP, HEOL, NMPC, LinearMPC, PI",
          run_two_tanks, tanks_figure, by=(("controller", "nabla"), ("controller", "noise")),
          columns=("h2.iae", "h2.final_abs_error")),
    Study("cstr-robustness", "cstr",
          "CSTR, F0 step -30..+30 % x true k0 and dH off by -20/0/+20 %; MFPC, iP, HEOL, NMPC, LinearMPC, PI",
          run_cstr, cstr_figure, by=(("controller", "F0_step"), ("controller", "k0_error", "dH_error")),
          columns=("c.iae", "h.iae", "c.max_abs_error", "h.max_abs_error", "c.final_abs_error", "h.final_abs_error")),
)}


def names() -> list[str]:
    """The registered study names."""
    return list(_STUDIES)


def get(name: str) -> Study:
    """The study called ``name``."""
    return _STUDIES[name]
