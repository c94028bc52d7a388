"""Paper-style figures: a grid of small panels, each a few named series of a :class:`Result`."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np


@dataclass(frozen=True)
class Line:
    """One curve: the result series ``series`` (see :meth:`Result.series`), its label and style.

    The paper's convention: solid black/blue for what happened, dashed red for references.
    """

    series: str
    label: str | None = None
    style: str = "-"
    color: str | None = None


@dataclass(frozen=True)
class Panel:
    """One subplot: a title and its lines."""

    title: str
    lines: tuple[Line, ...]


def measured(name: str, label: str | None = None) -> Line:
    """A solid black line of a state or input."""
    return Line(name, label or name, "-", "black")


def reference(series: str, label: str) -> Line:
    """A dashed red line (set-point, reference trajectory, nominal input)."""
    return Line(series, label, "--", "red")


def default_panels(result) -> list[Panel]:
    """Outputs with their set-points, then inputs, then the other states."""
    panels = []
    for y in result.output_names:
        lines = [measured(y)]
        if not np.all(np.isnan(result.series(f"{y}_sp"))):
            lines.append(reference(f"{y}_sp", "set-point"))
        panels.append(Panel(y, tuple(lines)))
    panels += [Panel(u, (Line(u, u, "-", "tab:blue"),)) for u in result.input_names]
    panels += [Panel(s, (measured(s),)) for s in result.state_names if s not in result.output_names]
    return panels


def plot_panels(result, panels: Sequence[Panel], title: str | None = None, ncols: int = 3):
    """Draw ``panels`` of ``result`` in a grid; returns the matplotlib figure.

    Examples
    --------
    >>> import mfpc_casadi as mc
    >>> from mfpc_casadi import plants
    >>> from mfpc_casadi.plotting import Panel, measured
    >>> res = mc.simulate(plants.cstr(), mc.ConstantInput(), plants.cstr_scenario(duration=2.0))
    >>> fig = plot_panels(res, [Panel("T", (measured("T"),))])
    """
    import matplotlib.pyplot as plt

    ncols = min(ncols, len(panels))
    nrows = int(np.ceil(len(panels) / ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.2 * ncols, 2.8 * nrows), squeeze=False)
    time_unit = result.units.get("time", "")
    for ax, panel in zip(axes.flat, panels):
        for line in panel.lines:
            ax.plot(result.t, result.series(line.series), line.style, color=line.color, label=line.label, lw=1.2)
        ax.set_title(panel.title, fontsize=10)
        ax.set_xlabel(f"time ({time_unit})" if time_unit else "time")
        ax.grid(alpha=0.3)
        if len(panel.lines) > 1:
            ax.legend(fontsize=8)
    for ax in list(axes.flat)[len(panels):]:
        ax.set_visible(False)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig
