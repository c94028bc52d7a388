"""Paper-style figures: a grid of small panels, each a few named series of a :class:`Result`."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from mfpc_casadi.core import signals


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
    """Outputs with their set-points and the references the controller logs (``<y>_ref``),
    then inputs with their nominal values (``<u>_nominal``) and, where the controller asked
    for more than the bounds allow, the requested input; then the other states."""
    panels = []
    for y in result.output_names:
        lines = [measured(y)]
        if not np.all(np.isnan(result.series(f"{y}_sp"))):
            lines.append(reference(f"{y}_sp", "set-point"))
        if signals.reference(y) in result.signals:
            lines.append(Line(signals.reference(y), "reference", "-.", "tab:orange"))
        panels.append(Panel(y, tuple(lines)))
    for j, u in enumerate(result.input_names):
        lines = [Line(u, u, "-", "tab:blue")]
        if signals.nominal(u) in result.signals:
            lines.append(reference(signals.nominal(u), "nominal"))
        if not np.array_equal(result.u_requested[:, j], result.u[:, j], equal_nan=True):
            lines.append(Line(f"{u}_requested", "requested", ":", "tab:gray"))
        panels.append(Panel(u, tuple(lines)))
    panels += [Panel(s, (measured(s),)) for s in result.state_names if s not in result.output_names]
    return panels


def _base_name(result, series: str) -> str:
    """The state or input a series belongs to (``h2_sp`` -> ``h2``), or the series itself."""
    for name in (*result.state_names, *result.input_names):
        if series == name or (series.startswith(name + "_") and series[len(name) + 1:] in _SUFFIXES):
            return name
    return series


_SUFFIXES = signals.SUFFIXES


def _bounds_of(result, name: str) -> tuple[float, float] | None:
    for names, bounds in ((result.state_names, result.state_bounds), (result.input_names, result.input_bounds)):
        if bounds is not None and name in names:
            i = names.index(name)
            return float(bounds[0][i]), float(bounds[1][i])
    return None


def _decorate(ax, result, panel: Panel) -> None:
    """Units, bounds (within the data's view only), disturbance times and the end of a bad run."""
    names = {_base_name(result, line.series) for line in panel.lines}
    units = {result.units.get(n, "") for n in names} - {""}
    if len(units) == 1 and not any(f"({u})" in panel.title for u in units):
        ax.set_ylabel(units.pop())
    ylim = ax.get_ylim()
    for name in sorted(names):
        for bound in _bounds_of(result, name) or ():
            if np.isfinite(bound) and ylim[0] <= bound <= ylim[1]:
                ax.axhline(bound, color="tab:gray", ls=":", lw=1.0)
    for t, label in result.events:
        ax.axvline(t, color="tab:purple", ls="--", lw=0.8, alpha=0.7)
    outcome = result.outcome
    bad_time = outcome.diverged_at if outcome.diverged_at is not None else outcome.failed_at
    if bad_time is not None and np.isfinite(bad_time):
        ax.axvline(bad_time, color="red", lw=1.5)
    ax.set_ylim(ylim)  # the marks do not widen the view
    ax.set_xlim(result.t[0], result.t[-1])


def plot_panels(result, panels: Sequence[Panel], title: str | None = None, ncols: int = 3):
    """Draw ``panels`` of ``result`` in a grid; returns the matplotlib figure.

    Every panel shows the time axis with its unit, the y unit of its series (from the plant's
    ``units``), the finite bounds of its variables that fall in view (dotted grey), the
    disturbance times (dashed purple) and, for a run that diverged or failed, the instant it
    ended (red; the title says why).

    Examples
    --------
    >>> import mfpc_casadi as mc
    >>> from mfpc_casadi import plants
    >>> from mfpc_casadi.core.panels import Panel, measured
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
        _decorate(ax, result, panel)
        if len(panel.lines) > 1:
            ax.legend(fontsize=8)
    for ax in list(axes.flat)[len(panels):]:
        ax.set_visible(False)
    if not result.outcome.completed:
        title = f"{title + ': ' if title else ''}{result.outcome.describe()}"
    if title:
        fig.suptitle(title if len(title) < 120 else title[:117] + "...")
    fig.tight_layout()
    return fig
