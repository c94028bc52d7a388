"""Robustness studies of the paper's controllers: model mismatch, noise and disturbances, many runs.

Two studies, each a grid of scenarios on which every controller of the registered experiments
runs with the experiments' own tunings (imported from :mod:`mfpc_casadi.reproduce.experiments`, never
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
writes ``NAME.csv`` (one row per run, with the grid's axes as columns), ``NAME.md`` (the
README's median table with the grid it comes from, then the summary per controller and axis
value) and ``NAME.png`` (error against the axis, one panel per noise level, one colour, marker
and line style per controller; the titles name the metric, its unit and the number of seeds). Noise-free scenarios are run for one seed only (every seed gives the same run).
The NMPCs are the experiments' with CasADi's evaluation warnings off (``show_eval_warnings``): a
diverging run would print them by the dozen, and its outcome records it anyway.

The functions :func:`two_tanks_robustness` and :func:`cstr_robustness` return
``(plant, controllers, scenarios)`` (the full grids), the form ``mfpc-casadi compare`` takes::

    mfpc-casadi compare mfpc_casadi.reproduce.robustness:cstr_robustness --workers 2
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from mfpc_casadi import plants
from mfpc_casadi.comparison.runner import Comparison, compare
from mfpc_casadi.comparison.figures import comparison_units, controller_styles, metric_label
from mfpc_casadi.comparison.grids import Axis, noise_axis, scenario_grid, true_plant_axis
from mfpc_casadi.controllers.base import Controller
from mfpc_casadi.controllers.control_period import ControlPeriod
from mfpc_casadi.controllers.nmpc import NMPC
from mfpc_casadi.core.scenario import ParameterStep
from mfpc_casadi.reproduce.experiments import heol as _heol
from mfpc_casadi.reproduce.experiments import lmpc as _lmpc
from mfpc_casadi.reproduce.experiments import mfpc as _mfpc
from mfpc_casadi.reproduce.experiments import mfpc_order2 as _mfpc_order2
from mfpc_casadi.reproduce.experiments import nmpc as _nmpc
from mfpc_casadi.reproduce.experiments import pi as _pi

# ------------------------------------------------------------------------ controller factories

def _controller_of(build: Callable) -> Controller:
    """The controller of an experiment's ``build() -> (model, controller, scenario)``."""
    return build()[1]


def _quiet_nmpc(build: Callable) -> Controller:
    """The experiment's NMPC, its settings unchanged but for CasADi's NaN/Inf evaluation warnings
    (``show_eval_warnings``), which a run that diverges would print by the dozen: the outcome
    already records it."""
    nmpc = build()[1]
    if nmpc.settings.method != "ipopt":  # the real-time iteration's QP plugin has no such option
        return nmpc
    options = {**nmpc.settings.solver_options, "show_eval_warnings": False}
    return type(nmpc)(dataclasses.replace(nmpc.settings, solver_options=options))


def _with_period(build: Callable, control_period: float) -> Controller:
    return ControlPeriod(_quiet_nmpc(build), control_period)


#: The relative errors a robust (multi-stage) NMPC of the studies is built for: the model's value of
#: each uncertain parameter times 0.8, 1 and 1.2 (the CSTR grid's k0 and dH errors; the tanks' k1 and
#: k2, which nabla moves in opposite directions, each uncertain on its own).
TREE_FACTORS = (0.8, 1.0, 1.2)


def _tree(params: dict, names: Sequence[str]) -> dict:
    return {name: [params[name] * f for f in TREE_FACTORS] for name in names}


def _cstr_multistage():
    """``cstr-nmpc`` with a scenario tree on k0 and dH (9 scenarios, robust horizon 1)."""
    return plants.cstr(), NMPC(dataclasses.replace(_nmpc.CSTR_NMPC, uncertainty=_tree(plants.CSTR_PARAMS, ("k0", "dH")))), None


def _tanks_multistage():
    """``two_tanks-nmpc`` with a scenario tree on k1 and k2 (9 scenarios, robust horizon 1)."""
    tree = _tree(plants.two_tanks().params, ("k1", "k2"))
    return plants.two_tanks(), NMPC(dataclasses.replace(_nmpc.TANKS_NMPC, uncertainty=tree)), None


def _factory(build: Callable) -> Callable[[], Controller]:
    # functools.partial of module-level functions: picklable for process and dask executors
    return functools.partial(_controller_of, build)


def tanks_controllers() -> dict[str, Callable[[], Controller]]:
    """The two-tank controllers with the tunings of the ``two_tanks-*`` experiments: the paper's
    six and the order-2 MFPC (``two_tanks-mfpc2``)."""
    return {"MFPC": _factory(_mfpc.build_tanks_mfpc), "MFPC2": _factory(_mfpc_order2.build_tanks_mfpc2),
            "iP": _factory(_mfpc.build_tanks_ip),
            "HEOL": _factory(_heol.build_tanks_heol),
            "NMPC": functools.partial(_with_period, _nmpc.build_tanks_nmpc, _nmpc.TANKS_CONTROL_PERIOD),
            "NMPC-RTI": functools.partial(_with_period, _nmpc.build_tanks_nmpc_rti, _nmpc.TANKS_CONTROL_PERIOD),
            "NMPC-multistage": functools.partial(_with_period, _tanks_multistage, _nmpc.TANKS_CONTROL_PERIOD),
            "LinearMPC": _factory(_lmpc.build_tanks_lmpc), "PI": _factory(_pi.build_tanks_pi)}


def cstr_controllers() -> dict[str, Callable[[], Controller]]:
    """The CSTR controllers with the tunings of the ``cstr-*`` experiments: the paper's six and the
    MFPC with an order-2 concentration loop (``cstr-mfpc2``)."""
    return {"MFPC": _factory(_mfpc.build_cstr_mfpc), "MFPC2": _factory(_mfpc_order2.build_cstr_mfpc2),
            "iP": _factory(_mfpc.build_cstr_ip),
            "HEOL": _factory(_heol.build_cstr_heol), "NMPC": functools.partial(_quiet_nmpc, _nmpc.build_cstr_nmpc),
            "NMPC-RTI": functools.partial(_quiet_nmpc, _nmpc.build_cstr_nmpc_rti),
            "NMPC-multistage": functools.partial(_quiet_nmpc, _cstr_multistage),
            "LinearMPC": _factory(_lmpc.build_cstr_lmpc), "PI": _factory(_pi.build_cstr_pi)}


# ------------------------------------------------------------------------------------- grids

@dataclass(frozen=True)
class Size:
    """How big a study is: the grid's values, the number of noise seeds and, for the equal-budget
    studies (:mod:`mfpc_casadi.reproduce.equal_budget`), the trials per controller family."""

    nabla: tuple[float, ...]
    noise: tuple[float, ...]
    seeds: int
    f0_step: tuple[float, ...]
    mismatch: tuple[float, ...]
    budget: int = 8  # trials per controller family in the equal-budget (tuned) studies


#: Full size: the issue's grids, 20 seeds (``mfpc-casadi reproduce --full``).
FULL = Size(nabla=(-0.4, -0.3, -0.2, -0.1, 0.0, 0.1, 0.2, 0.3, 0.4), noise=(0.0, 0.1, 0.2), seeds=20,
            f0_step=(-0.3, -0.2, -0.1, 0.0, 0.1, 0.2, 0.3), mismatch=(-0.2, 0.0, 0.2), budget=40)

#: Reduced size (``mfpc-casadi reproduce``, a first look in minutes): nabla -0.3, 0, +0.3 x noise
#: 0, 0.2, one seed (54 runs); the paper's F0 step (+10 %) x k0 and dH off by -20, 0, +20 % (81
#: runs); 8 trials per family in ``cstr-tuned`` (``two_tanks-tuned`` runs with ``--full`` only).
#: The README's tables come from the full grids (``benchmarks/robustness_tables.py``).
REDUCED = Size(nabla=(-0.3, 0.0, 0.3), noise=(0.0, 0.2), seeds=1,
               f0_step=(0.1,), mismatch=(-0.2, 0.0, 0.2), budget=8)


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
    ``mfpc-casadi compare mfpc_casadi.reproduce.robustness:two_tanks_robustness``."""
    return plants.two_tanks(), tanks_controllers(), tanks_grid()[0]


def cstr_robustness():
    """``(plant, controllers, scenarios)`` of the full CSTR grid (63 scenarios), for
    ``mfpc-casadi compare mfpc_casadi.reproduce.robustness:cstr_robustness``."""
    return plants.cstr(), cstr_controllers(), cstr_grid()[0]


# ------------------------------------------------------------------------------------- runs

def run_grid(plant, controllers, grid, axes: dict, seeds: Sequence[int], noise_of, **compare_kwargs) -> Comparison:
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
    go to :func:`~mfpc_casadi.comparison.runner.compare` (``executor``, ``progress``, ``store``)."""
    grid, axes = tanks_grid(size.nabla, size.noise)
    seeds = list(range(size.seeds)) if seeds is None else list(seeds)
    return run_grid(plants.two_tanks(), tanks_controllers(), grid, axes, seeds, lambda sc: sc.noise_std,
                     **compare_kwargs)


def run_cstr(size: Size = REDUCED, seeds: Sequence[int] | None = None, **compare_kwargs) -> Comparison:
    """The CSTR study at ``size``; its scenarios are noise-free, so only the first seed runs."""
    grid, axes = cstr_grid(size.f0_step, size.mismatch)
    seeds = [0] if seeds is None else list(seeds)
    return run_grid(plants.cstr(), cstr_controllers(), grid, axes, seeds, lambda sc: sc.noise_std, **compare_kwargs)


# ---------------------------------------------------------------------------------- figures

#: Errors below this are drawn at it on the log scales (an exact-model run without disturbance
#: has zero error).
FLOOR = 1e-6


def _spread(rows, x: str, column: str, xs) -> tuple[list, list, list]:
    """Per value of ``x``: min, max and median of ``column`` over the completed runs (finite
    errors)."""
    lo, hi, mid = [], [], []
    for v in xs:
        vals = rows.loc[rows[x] == v, column].to_numpy(dtype=float)
        finite = vals[np.isfinite(vals)]
        lo.append(finite.min() if finite.size else np.nan)
        hi.append(finite.max() if finite.size else np.nan)
        mid.append(np.median(finite) if finite.size else np.nan)
    return lo, hi, mid


def _same_as(drawn: dict, curve: tuple) -> str | None:
    """The first controller already drawn with the same points (iP and MFPC often run the same
    loop): the legend says so, since the second curve hides the first."""
    for name, other in drawn.items():
        if other[0] == curve[0] and all(np.allclose(a, b, rtol=1e-9, atol=0.0, equal_nan=True)
                                        for a, b in zip(other[1:], curve[1:])):
            return name
    return None


def _band(ax, table, x: str, column: str, categorical: bool = False, log: bool = True) -> None:
    """Per controller (:func:`~mfpc_casadi.comparison.figures.controller_styles`): the median of
    ``column`` over the completed runs at each value of ``x`` and its min-max range. A numeric
    ``x`` gets a line and a band; a ``categorical`` one (the values are category numbers) gets
    markers with range bars, side by side per controller and never joined by a line. Runs that
    did not complete (diverged, failed: their errors are ``inf``) are counted per ``x`` value
    above the axes (per controller: :func:`_figure_legend`). A controller whose points equal an
    earlier one's is labelled ``"iP (= MFPC)"``. On a log scale, values below :data:`FLOOR`
    are drawn at it."""
    if log:
        values = table[column].to_numpy(dtype=float)
        if np.any(values < FLOOR):  # say where the floor is, so a run at it is not read as 1e-6
            ax.axhline(FLOOR, color="0.5", lw=0.8, ls=":")
            ax.annotate(f"below {FLOOR:g}: drawn at {FLOOR:g}", (0.01, FLOOR), xycoords=("axes fraction", "data"),
                        va="bottom", fontsize=7, color="0.35")
        table = table.assign(**{column: np.maximum(values, FLOOR)})
    controllers = list(dict.fromkeys(table["controller"]))
    styles = controller_styles(controllers)
    every = sorted(table[x].unique())
    drawn: dict[str, tuple] = {}
    for i, controller in enumerate(controllers):
        rows, style = table[table["controller"] == controller], styles[controller]
        xs = sorted(rows[x].unique())
        lo, hi, mid = _spread(rows, x, column, xs)
        same = _same_as(drawn, (xs, lo, hi, mid))
        drawn[controller] = (xs, lo, hi, mid)
        label = controller + (f" (= {same})" if same else "")
        if categorical:
            shift = 0.7 * ((i + 0.5) / len(controllers) - 0.5)  # side by side within each category
            err = [np.subtract(mid, lo), np.subtract(hi, mid)]
            ax.errorbar(np.add(xs, shift), mid, yerr=err, fmt=style["marker"], linestyle="none", color=style["color"],
                        ms=4, capsize=2, elinewidth=1.0, label=label)
        else:
            ax.fill_between(xs, lo, hi, color=style["color"], alpha=0.12, lw=0)
            # hollow markers, smaller for each later controller: coinciding points stay visible, nested
            ax.plot(xs, mid, color=style["color"], linestyle=style["linestyle"], marker=style["marker"], lw=1.4,
                    ms=max(3.0, 8.0 - 0.7 * i), mfc="none", label=label)
    pad = 0.5 if categorical else 0.05 * (every[-1] - every[0] or 1.0)
    ax.set_xlim(every[0] - pad, every[-1] + pad)  # also where no run completed
    missing = table.assign(_bad=~np.isfinite(table[column].to_numpy(dtype=float))).groupby(x)["_bad"].sum()
    for v, n in missing.items():
        if n:
            ax.annotate(f"{int(n)} not\ncompleted", (v, 1.0), xycoords=("data", "axes fraction"), ha="center",
                        va="bottom", fontsize=7, color="red")
    if log:
        ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both")


def _figure_legend(fig, ax, table, column: str) -> None:
    """One legend for the figure, right of the panels, from ``ax``'s curves: each controller with
    the number of its runs in the whole figure that did not complete."""
    handles, labels = ax.get_legend_handles_labels()
    values = table[column].to_numpy(dtype=float)
    out = []
    for label in labels:
        rows = (table["controller"] == label.split(" (")[0]).to_numpy()
        bad = int(np.sum(~np.isfinite(values[rows])))
        out.append(label + (f"\n{bad} of {int(rows.sum())} runs not completed" if bad else ""))
    fig.legend(handles, out, loc="center right", fontsize=8, frameon=False)


def _runs_per_point(part, x: str) -> int:
    """The number of runs behind each drawn point (the most, if they differ)."""
    return int(part.groupby(["controller", x]).size().max()) if len(part) else 0


def _over(n: int, what: str) -> str:
    return "one run per point" if n == 1 else f"median and min-max over {n} {what}"


def tanks_figure(cmp: Comparison):
    """h2's IAE (top) and final error (bottom) against nabla, one column per noise level, one
    style per controller: the median over that level's seeds and its min-max band (noise-free:
    one run). Titles give the metric, its unit and the number of seeds."""
    import matplotlib.pyplot as plt

    t = cmp.table
    units = comparison_units(cmp) or plants.two_tanks().units
    noises = sorted(t["noise"].unique())
    fig, axes = plt.subplots(2, len(noises), figsize=(4.6 * len(noises) + 1.9, 7.4), sharex=True, sharey="row",
                             squeeze=False)
    for j, noise in enumerate(noises):
        part = t[t["noise"] == noise]
        n = _runs_per_point(part, "nabla")
        for i, metric in enumerate(("h2.iae", "h2.final_abs_error")):
            ax = axes[i, j]
            _band(ax, part, "nabla", metric)
            ax.set_title(f"{metric_label(metric, units)}, noise std {noise:g} {units.get('h2', '')}\n"
                         f"{_over(n, 'seeds')}", fontsize=9, pad=18)
            if j == 0:
                ax.set_ylabel(metric_label(metric, units))
        axes[1, j].set_xlabel("nabla (true k1 = k1 (1 + nabla), k2 = k2 (1 - nabla))")
    _figure_legend(fig, axes[0, 0], t, "h2.iae")
    fig.suptitle("Two tanks: true plant off the model by nabla; every controller on the nominal model", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1 - 1.9 / fig.get_figwidth(), 1))
    return fig


def _mismatch_cases(t) -> tuple[list, list[str]]:
    cases = sorted(set(zip(t["k0_error"], t["dH_error"])))
    return cases, [f"k0 {100 * k:+.0f}%\ndH {100 * d:+.0f}%" for k, d in cases]


def cstr_figure(cmp: Comparison):
    """c's and h's IAE: against the F0 step with the exact model (top), and per model mismatch
    (bottom; a categorical axis: markers with the median and min-max over the F0 steps, side by
    side per controller), one style per controller. The runs without a step (F0 step 0) are in
    the tables, not drawn."""
    import matplotlib.pyplot as plt

    units = comparison_units(cmp) or plants.cstr().units
    t = cmp.table.assign(F0_step_percent=lambda d: 100 * d["F0_step"])
    t = t[t["F0_step"] != 0] if (t["F0_step"] != 0).any() else t  # no step: zero error, in the tables
    cases, labels = _mismatch_cases(t)
    t["mismatch"] = [cases.index(c) for c in zip(t["k0_error"], t["dH_error"])]
    exact = t[(t["k0_error"] == 0) & (t["dH_error"] == 0)]
    steps = ", ".join(f"{100 * v:+.0f}%" for v in sorted(t["F0_step"].unique()))
    fig, axes = plt.subplots(2, 2, figsize=(13.9, 8.6))
    for j, col in enumerate(("c.iae", "h.iae")):
        top, bottom = axes[0, j], axes[1, j]
        if len(exact):
            _band(top, exact, "F0_step_percent", col)
        top.set_xlabel("F0 step (%), exact model")
        top.set_ylabel(metric_label(col, units))
        top.set_title(f"{metric_label(col, units)}, exact model\n{_over(_runs_per_point(exact, 'F0_step'), 'seeds')}",
                      fontsize=9, pad=18)
        _band(bottom, t, "mismatch", col, categorical=True)
        bottom.set_xticks(range(len(cases)), labels, fontsize=8)
        bottom.set_xlabel("true plant vs model")
        bottom.set_ylabel(metric_label(col, units))
        bottom.set_title(f"{metric_label(col, units)} per mismatch\n"
                         f"{_over(_runs_per_point(t, 'mismatch'), f'runs (F0 steps {steps})')}", fontsize=9, pad=24)
    _figure_legend(fig, axes[1, 0], t, "c.iae")
    fig.suptitle(f"CSTR: unmeasured F0 steps {steps} at 10 min; every controller on the nominal model", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1 - 1.9 / fig.get_figwidth(), 1))
    return fig


# ----------------------------------------------------------------------------- median tables

def _median_cell(values) -> str:
    """A cell of a median table: the median over the runs (a diverged run's ``inf`` counts in it,
    as in :meth:`Comparison.summary`), ``div`` when every run diverged or failed, and how many
    did when some did."""
    values = np.asarray(values, dtype=float)
    bad = int(np.sum(~np.isfinite(values)))
    if values.size == 0:
        return "-"
    if bad == values.size:
        return "div"
    median = float(np.median(values))
    if not math.isfinite(median):
        return f"{bad} of {values.size} div"
    return f"{median:.3g}" + (f" ({bad} of {values.size} div)" if bad else "")


def _grid_description(t, axes: Sequence[tuple[str, str]]) -> str:
    """What a table's runs cover: each axis's values, the seeds, the number of runs."""
    parts = [f"{label} {', '.join(f'{v:g}' for v in sorted(t[name].unique()))}" for name, label in axes]
    seeds = sorted(t["seed"].unique())
    which = f"seed {seeds[0]}" if len(seeds) == 1 else f"{len(seeds)} seeds ({seeds[0]}..{seeds[-1]})"
    return f"{' × '.join(parts)}; noise {which}; {len(t)} runs"


def tanks_medians(cmp: Comparison) -> str:
    """The README's two-tank table as Markdown: the median h2 IAE per controller (rows) and nabla
    (columns) over every noise level and seed, and the grid it comes from."""
    t = cmp.table
    units = comparison_units(cmp) or plants.two_tanks().units
    nablas = sorted(t["nabla"].unique())
    grid = _grid_description(t, [("nabla", "nabla"), ("noise", "noise std")])
    header = " | ".join(f"nabla {v:+g}" if v else "nabla 0" for v in nablas)
    lines = [f'Median over the runs at each nabla: {grid}; "div": every run diverged.', "",
             f"| {metric_label('h2.iae', units)} | {header} |", "|---" * (len(nablas) + 1) + "|"]
    for controller, rows in t.groupby("controller", sort=False):
        cells = [_median_cell(rows.loc[rows["nabla"] == v, "h2.iae"]) for v in nablas]
        lines.append(f"| {controller} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _case_label(k0: float, dh: float) -> str:
    changed = [f"{name} {100 * v:+.0f}%" for name, v in (("k0", k0), ("dH", dh)) if v != 0]
    return ", ".join(changed) or "exact model"


def cstr_medians(cmp: Comparison) -> str:
    """The README's CSTR table as Markdown: the median c IAE per model mismatch (rows) and
    controller (columns) over the F0 steps, and the grid it comes from."""
    t = cmp.table
    units = comparison_units(cmp) or plants.cstr().units
    controllers = list(dict.fromkeys(t["controller"]))
    cases = sorted(set(zip(t["k0_error"], t["dH_error"])), key=lambda c: (abs(c[0]) + abs(c[1]), c))
    axes = [("F0_step", "F0 step (relative)"), ("k0_error", "k0 error"), ("dH_error", "dH error")]
    lines = [f"Median over the F0 steps of each case: {_grid_description(t, axes)}; \"div\": every run diverged.", "",
             f"| {metric_label('c.iae', units)} | " + " | ".join(controllers) + " |",
             "|---" * (len(controllers) + 1) + "|"]
    for k0, dh in cases:
        case = t[(t["k0_error"] == k0) & (t["dH_error"] == dh)]
        cells = [_median_cell(case.loc[case["controller"] == c, "c.iae"]) for c in controllers]
        lines.append(f"| {_case_label(k0, dh)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
