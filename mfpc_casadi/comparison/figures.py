"""Figures of a :class:`~mfpc_casadi.comparison.runner.Comparison`: runs overlaid, and distributions.

Every figure draws a controller with the same colour, marker and line style
(:func:`controller_styles`), so that MFPC and its order-2 variant, or iP and MFPC (often the same
run), stay apart; axes and titles name the metric and its unit (:func:`metric_label`).
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from mfpc_casadi.comparison.grids import nominal_scenario

#: Fixed colours of the package's controllers (tab10); other names take the unused ones, in
#: sorted order. Variants of a controller (MFPC2) get a colour of their own.
_KNOWN_COLORS = {"MFPC": "tab:blue", "MFPC2": "tab:purple", "iP": "tab:olive", "HEOL": "tab:green",
                 "NMPC": "tab:red", "LinearMPC": "tab:orange", "PI": "tab:gray"}
_TAB10 = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:gray",
          "tab:olive", "tab:cyan"]
_TAB20_EXTRA = ["#aec7e8", "#ffbb78", "#98df8a", "#ff9896", "#c5b0d5", "#c49c94", "#f7b6d2", "#c7c7c7",
                "#dbdb8d", "#9edae5"]
_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*", "<", ">")
_LINESTYLES = ("-", "--", "-.", ":")

#: What a metric column's suffix means: (name, how its unit follows from the variable's and time's).
_METRICS = {"iae": ("IAE", "{y}·{t}"), "ise": ("ISE", "{y}²·{t}"), "max_abs_error": ("max |error|", "{y}"),
            "final_abs_error": ("final |error|", "{y}"), "total_variation": ("total variation", "{y}"),
            "saturation_fraction": ("saturation fraction", "")}


def controller_styles(names: Sequence[str]) -> dict[str, dict]:
    """A colour, marker and line style per controller, the same for the same names in every figure.

    The package's controllers keep fixed colours (MFPC blue, MFPC2 purple, iP olive, HEOL green,
    NMPC red, LinearMPC orange, PI grey); other names take the remaining tab10 (then tab20)
    colours in sorted order. Markers and line styles follow the sorted order too, so two
    controllers whose runs coincide (iP and MFPC) are still told apart.

    Parameters
    ----------
    names : sequence of str
        The controllers' names.

    Returns
    -------
    dict of str to dict
        ``{name: {"color": ..., "marker": ..., "linestyle": ...}}`` (matplotlib keywords).

    Examples
    --------
    >>> styles = controller_styles(["iP", "MFPC", "MyController"])
    >>> styles["MFPC"]["color"], styles["iP"]["color"], styles["MyController"]["color"]
    ('tab:blue', 'tab:olive', 'tab:brown')
    >>> len({s["marker"] for s in styles.values()})
    3
    """
    ordered = sorted(dict.fromkeys(names), key=lambda n: (n.lower(), n))
    free = [c for c in _TAB10 + _TAB20_EXTRA if c not in _KNOWN_COLORS.values()]
    styles = {}
    for i, name in enumerate(ordered):
        color = _KNOWN_COLORS.get(name) or (free.pop(0) if free else _TAB10[i % len(_TAB10)])
        styles[name] = {"color": color, "marker": _MARKERS[i % len(_MARKERS)],
                        "linestyle": _LINESTYLES[i % len(_LINESTYLES)]}
    return styles


def _compound(unit: str) -> str:
    """A unit as a factor of a product: ``m^3/s`` in parentheses, ``m`` as is."""
    return f"({unit})" if any(ch in unit for ch in "/·* ") else unit


def metric_unit(column: str, units: Mapping[str, str]) -> str | None:
    """The unit of a metric column (``"h2.iae"`` -> ``"m·s"``), ``""`` for a pure number, ``None``
    when the plant does not give the variable's or the time's unit."""
    if column in ("step_median_s", "step_max_s"):
        return "s"
    variable, _, kind = column.rpartition(".")
    if kind not in _METRICS:
        return None
    pattern = _METRICS[kind][1]
    if not pattern:
        return ""
    y, t = units.get(variable), units.get("time") if "{t}" in pattern else ""
    if y is None or t is None:
        return None
    dimensionless = {"-", "", "1"}
    factors = [f for f in (y + "²" * ("²" in pattern) if y not in dimensionless else "",
                           t if t not in dimensionless else "") if f]
    if len(factors) == 1:
        return factors[0]
    return "·".join(_compound(f.rstrip("²")) + "²" * f.endswith("²") for f in factors)


def metric_label(column: str, units: Mapping[str, str] | None = None) -> str:
    """A metric column as a reader reads it: ``"h2.iae"`` -> ``"h2 IAE (m·s)"``.

    Parameters
    ----------
    column : str
        A column of a comparison's table: ``<output>.iae``, ``.ise``, ``.max_abs_error``,
        ``.final_abs_error``, ``<input>.total_variation``, ``.saturation_fraction``,
        ``step_median_s``.
    units : mapping of str to str, optional
        The plant's units (:attr:`Plant.units`, with ``"time"``). Without the variable's or the
        time's unit the label says so (``"h2 IAE (unit of h2 × time)"``) rather than guess.

    Examples
    --------
    >>> metric_label("h2.iae", {"h2": "m", "time": "s"})
    'h2 IAE (m·s)'
    >>> metric_label("c.final_abs_error", {"c": "kmol/m^3", "time": "min"})
    'c final |error| (kmol/m^3)'
    >>> metric_label("u.total_variation", {"u": "m^3/s"})
    'u total variation (m^3/s)'
    >>> metric_label("h2.iae")
    'h2 IAE (unit of h2 × time)'
    """
    units = dict(units or {})
    if column in ("step_median_s", "step_max_s"):
        return f"{'median' if column == 'step_median_s' else 'longest'} controller step (s)"
    variable, _, kind = column.rpartition(".")
    if kind not in _METRICS:
        return column
    name = f"{variable} {_METRICS[kind][0]}"
    unit = metric_unit(column, units)
    if unit is None:
        unknown = f"unit of {variable}" + (" × time" if "{t}" in _METRICS[kind][1] else "")
        return f"{name} ({unknown})"
    return f"{name} ({unit})" if unit else name


def comparison_units(cmp) -> dict[str, str]:
    """The plant's units as the comparison knows them: from a kept run, else ``{}``."""
    for result in cmp.results.values():
        return dict(result.units)
    return dict(getattr(cmp, "units", None) or {})


def _nominal_runs(cmp) -> tuple[str, int, dict]:
    """The nominal scenario (:func:`~mfpc_casadi.comparison.grids.nominal_scenario`) among the kept runs, its
    smallest seed, and per controller its run there."""
    kept = [job.scenario for job in cmp.results]
    scenario = nominal_scenario(list(dict.fromkeys(kept)))
    seed = min(job.seed for job in cmp.results if job.scenario == scenario)
    runs = {job.controller: res for job, res in cmp.results.items() if job.scenario == scenario and job.seed == seed}
    return scenario, seed, runs


def overlay_figure(cmp, states=()):
    """Outputs (with their set-points) and inputs of every controller on the nominal scenario (the
    kept one with the most grid values at zero), one style per controller, over the same axes; then
    the true ``states`` asked for (unmeasured ones too: the tank that emptied first)."""
    import matplotlib.pyplot as plt

    scenario, seed, runs = _nominal_runs(cmp)
    first = next(iter(runs.values()))
    states = [states] if isinstance(states, str) else list(states)
    unknown = [s for s in states if s not in first.state_names]
    if unknown:
        raise ValueError(f"states {unknown} are not states of {cmp.plant_name!r} {list(first.state_names)}")
    names = [*[y for j, y in enumerate(first.output_names) if not np.all(np.isnan(first.setpoints[:, j]))],
             *first.input_names]
    styles = controller_styles(list(runs))
    names += [s for s in dict.fromkeys(states) if s not in names]  # each once
    fig, axes = plt.subplots(len(names), 1, figsize=(8, 2.4 * len(names)), sharex=True, squeeze=False)
    for ax, name in zip(axes[:, 0], names):
        for controller, res in runs.items():
            style = styles[controller]
            ax.plot(res.t, res.series(name), color=style["color"], linestyle=style["linestyle"], lw=1.2,
                    label=controller)
        if name in first.output_names:
            ax.plot(first.t, first.series(f"{name}_sp"), color="black", lw=0.8, alpha=0.6, label="set-point")
        unit = first.units.get(name, "")
        ax.set_ylabel(f"{name} ({unit})" if unit else name)
        ax.ticklabel_format(axis="y", useOffset=False)  # values in the labelled unit, not as offsets
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8, ncol=min(4, len(runs) + 1))
    time_unit = first.units.get("time", "")
    axes[-1, 0].set_xlabel(f"time ({time_unit})" if time_unit else "time")
    fig.suptitle(f"{cmp.plant_name}: nominal scenario {scenario}, seed {seed}")
    fig.tight_layout()
    return fig


def distribution_figure(cmp):
    """Box plots of each IAE and final-error column per controller (diverged runs counted above),
    one colour per controller; titles say the metric, its unit and over how many runs."""
    import matplotlib.pyplot as plt

    t = cmp.table
    units = comparison_units(cmp)
    cols = [c for c in cmp.error_columns() if c.endswith((".iae", ".final_abs_error"))]
    controllers = list(dict.fromkeys(t["controller"]))
    styles = controller_styles(controllers)
    n_scenarios, n_seeds = t["scenario"].nunique(), t["seed"].nunique()
    fig, axes = plt.subplots(1, len(cols), figsize=(4.5 * len(cols), 3.4), squeeze=False)
    for ax, col in zip(axes[0], cols):
        data = [t.loc[t["controller"] == c, col].to_numpy(dtype=float) for c in controllers]
        finite = [d[np.isfinite(d)] for d in data]
        boxes = ax.boxplot([d if d.size else [np.nan] for d in finite], tick_labels=controllers, patch_artist=True)
        for box, c in zip(boxes["boxes"], controllers):
            box.set(facecolor=styles[c]["color"], alpha=0.45, edgecolor=styles[c]["color"])
        for i, d in enumerate(data, start=1):
            bad = int(np.sum(~np.isfinite(d)))
            if bad:
                ax.annotate(f"{bad} diverged", (i, 1.0), xycoords=("data", "axes fraction"), ha="center",
                            va="bottom", fontsize=8, color="red")
        ax.set_title(f"{metric_label(col, units)}\nover {n_scenarios} scenario(s) × {n_seeds} seed(s)", fontsize=9,
                     pad=14)
        ax.set_yscale("log" if all(np.all(f > 0) for f in finite if f.size) else "linear")
        ax.grid(alpha=0.3)
        ax.tick_params(axis="x", rotation=30)
    fig.tight_layout()
    return fig
