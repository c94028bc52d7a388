"""Figures of a :class:`~mfpc_casadi.study.Comparison`: runs overlaid, and distributions."""

from __future__ import annotations

import numpy as np


def _first_runs(cmp) -> dict:
    """Per controller, its run on the first scenario with the smallest seed."""
    first_scenario = cmp.table["scenario"].iloc[0]
    chosen = {}
    for job, result in sorted(cmp.results.items(), key=lambda kv: kv[0].seed):
        if job.scenario == first_scenario and job.controller not in chosen:
            chosen[job.controller] = result
    return chosen


def overlay_figure(cmp, states=()):
    """Outputs (with their set-points) and inputs of every controller on one scenario, one colour
    per controller, over the same axes; then the true ``states`` asked for (unmeasured ones too:
    the tank that emptied first)."""
    import matplotlib.pyplot as plt

    runs = _first_runs(cmp)
    first = next(iter(runs.values()))
    states = [states] if isinstance(states, str) else list(states)
    unknown = [s for s in states if s not in first.state_names]
    if unknown:
        raise ValueError(f"states {unknown} are not states of {cmp.plant_name!r} {list(first.state_names)}")
    names = [*[y for j, y in enumerate(first.output_names) if not np.all(np.isnan(first.setpoints[:, j]))],
             *first.input_names]
    names += [s for s in dict.fromkeys(states) if s not in names]  # each once
    fig, axes = plt.subplots(len(names), 1, figsize=(8, 2.4 * len(names)), sharex=True, squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, name in zip(axes[:, 0], names):
        for n, (controller, res) in enumerate(runs.items()):
            ax.plot(res.t, res.series(name), color=colors[n % len(colors)], lw=1.1, label=controller)
        if name in first.output_names:
            ax.plot(first.t, first.series(f"{name}_sp"), "--", color="black", lw=0.9, label="set-point")
        unit = first.units.get(name, "")
        ax.set_ylabel(f"{name} ({unit})" if unit else name)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8, ncol=min(4, len(runs) + 1))
    time_unit = first.units.get("time", "")
    axes[-1, 0].set_xlabel(f"time ({time_unit})" if time_unit else "time")
    fig.suptitle(f"{cmp.plant_name}: {cmp.table['scenario'].iloc[0]}, seed {min(j.seed for j in cmp.results)}")
    fig.tight_layout()
    return fig


def distribution_figure(cmp):
    """Box plots of each IAE and final-error column per controller (diverged runs counted above)."""
    import matplotlib.pyplot as plt

    t = cmp.table
    cols = [c for c in cmp.error_columns() if c.endswith((".iae", ".final_abs_error"))]
    controllers = list(dict.fromkeys(t["controller"]))
    fig, axes = plt.subplots(1, len(cols), figsize=(4.5 * len(cols), 3.2), squeeze=False)
    for ax, col in zip(axes[0], cols):
        data = [t.loc[t["controller"] == c, col].to_numpy(dtype=float) for c in controllers]
        finite = [d[np.isfinite(d)] for d in data]
        ax.boxplot([d if d.size else [np.nan] for d in finite], tick_labels=controllers)
        for i, d in enumerate(data, start=1):
            bad = int(np.sum(~np.isfinite(d)))
            if bad:
                ax.annotate(f"{bad} diverged", (i, 1.0), xycoords=("data", "axes fraction"), ha="center",
                            va="bottom", fontsize=8, color="red")
        ax.set_title(col, fontsize=10)
        ax.set_yscale("log" if all(np.all(f > 0) for f in finite if f.size) else "linear")
        ax.grid(alpha=0.3)
        ax.tick_params(axis="x", rotation=30)
    fig.tight_layout()
    return fig
