"""The outcome of one closed-loop run: named time series, metrics, CSV and plots."""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Sequence

import numpy as np

#: Fraction of the run (at its end) over which ``final_abs_error`` is averaged.
FINAL_FRACTION = 0.05


def _finite(values: np.ndarray) -> np.ndarray:
    return values[np.isfinite(values)]


def _num(value) -> float | None:
    """A JSON-safe float (None for NaN/inf, which JSON cannot hold)."""
    value = float(value)
    return value if math.isfinite(value) else None


@dataclass
class Result:
    """Time series of one run, sampled at ``t`` (``n + 1`` instants).

    ``u[k]`` is the input applied on ``[t_k, t_{k+1})``; ``y_meas`` the noisy measurements the
    controller saw; ``y_true`` the noise-free outputs the metrics use; ``setpoints`` NaN for
    outputs without a set-point; ``signals`` what the controller reported (estimates,
    references, solver status).
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    y_true: np.ndarray
    y_meas: np.ndarray
    setpoints: np.ndarray
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    signals: dict[str, np.ndarray] = field(default_factory=dict)
    step_times: np.ndarray = field(default_factory=lambda: np.zeros(0))
    state_bounds: tuple[np.ndarray, np.ndarray] | None = None
    input_bounds: tuple[np.ndarray, np.ndarray] | None = None
    plant_name: str = ""
    controller_name: str = ""
    scenario_name: str = ""
    experiment_name: str = ""
    units: dict[str, str] = field(default_factory=dict)
    status: str = "ok"
    knowledge: str = ""

    # ------------------------------------------------------------------ access
    def series(self, name: str) -> np.ndarray:
        """One named time series.

        Names: a state or input name; ``"<output>_meas"`` (measured), ``"<output>_sp"``
        (set-point); or a controller signal name (see ``signals``).
        """
        if name in self.state_names:
            return self.x[:, self.state_names.index(name)]
        if name in self.input_names:
            return self.u[:, self.input_names.index(name)]
        if name in self.signals:
            return self.signals[name]
        for suffix, data in (("_meas", self.y_meas), ("_sp", self.setpoints)):
            if name.endswith(suffix) and name[: -len(suffix)] in self.output_names:
                return data[:, self.output_names.index(name[: -len(suffix)])]
        known = [*self.state_names, *self.input_names, *(f"{y}_meas" for y in self.output_names),
                 *(f"{y}_sp" for y in self.output_names), *self.signals]
        raise KeyError(f"no series {name!r}; known: {known}")

    def window(self, t_start: float, t_end: float) -> "Result":
        """The part of the run with ``t_start <= t <= t_end`` (for per-segment metrics)."""
        keep = (self.t >= t_start - 1e-12) & (self.t <= t_end + 1e-12)
        if keep.sum() < 2:
            raise ValueError(f"window [{t_start}, {t_end}] holds fewer than two samples")
        return replace(
            self, t=self.t[keep], x=self.x[keep], u=self.u[keep], y_true=self.y_true[keep],
            y_meas=self.y_meas[keep], setpoints=self.setpoints[keep],
            signals={k: v[keep] for k, v in self.signals.items()},
        )

    @property
    def errors(self) -> np.ndarray:
        """True output minus set-point, per output (NaN where there is no set-point)."""
        return self.y_true - self.setpoints

    def segment_final_errors(self, output: str) -> list[float]:
        """Mean |error| over the last 5 % of each constant-set-point segment of ``output``.

        A segment runs from one set-point change to the sample before the next (the last one to
        the end of the run), so a schedule 3 -> 5 -> 2 -> 6 gives four numbers: how well each
        step was reached. Errors use the noise-free output.

        Examples
        --------
        >>> import mfpc_casadi as mc
        >>> from mfpc_casadi import plants
        >>> res = mc.simulate(plants.two_tanks(), mc.PI([mc.PILoop("h2", "u", kp=0.3, ti=15.0)]),
        ...                   plants.two_tanks_scenario())
        >>> len(res.segment_final_errors("h2"))
        4
        """
        if output not in self.output_names:
            raise KeyError(f"no output {output!r}; outputs: {list(self.output_names)}")
        j = self.output_names.index(output)
        sp = self.setpoints[:, j]
        if np.all(np.isnan(sp)):
            raise ValueError(f"output {output!r} has no set-point")
        changes = np.flatnonzero(sp[1:] != sp[:-1]) + 1
        bounds = np.r_[0, changes, sp.size]
        e = np.abs(self.errors[:, j])
        finals = []
        for start, end in zip(bounds[:-1], bounds[1:]):
            seg = e[start:end]
            tail = max(1, int(round(FINAL_FRACTION * seg.size)))
            finals.append(float(np.mean(seg[-tail:])))
        return finals

    # ------------------------------------------------------------------ metrics
    def metrics(self) -> dict:
        """The metrics dictionary (the JSON of ``mfpc-casadi run NAME --json``).

        Output errors use the noise-free outputs; IAE and ISE are trapezoidal integrals in the
        plant's time unit; ``final_abs_error`` is the mean |error| over the last 5 % of samples,
        and ``segments[output]["final_abs_error"]`` the same for each constant-set-point segment
        (:meth:`segment_final_errors`), a list.
        Timing counts the controller calls that returned a new input.
        """
        n = self.t.size
        tail = max(1, int(round(FINAL_FRACTION * n)))
        outputs = {}
        for j, y in enumerate(self.output_names):
            if np.all(np.isnan(self.setpoints[:, j])):
                continue
            e = self.errors[:, j]
            ok = np.isfinite(e)
            te, ee = self.t[ok], e[ok]
            outputs[y] = {
                "iae": _num(np.trapezoid(np.abs(ee), te)) if ee.size > 1 else None,
                "ise": _num(np.trapezoid(ee**2, te)) if ee.size > 1 else None,
                "max_abs_error": _num(np.max(np.abs(ee))) if ee.size else None,
                "final_abs_error": _num(np.mean(np.abs(e[-tail:]))),
            }
        inputs = {}
        for j, name in enumerate(self.input_names):
            v = _finite(self.u[:, j])
            inputs[name] = {
                "min": _num(v.min()) if v.size else None,
                "max": _num(v.max()) if v.size else None,
                "total_variation": _num(np.sum(np.abs(np.diff(v)))) if v.size else None,
            }
        states = {}
        for j, name in enumerate(self.state_names):
            v = _finite(self.x[:, j])
            states[name] = {"min": _num(v.min()) if v.size else None, "max": _num(v.max()) if v.size else None}
        return {
            "experiment": self.experiment_name,
            "plant": self.plant_name,
            "controller": self.controller_name,
            "scenario": self.scenario_name,
            "knowledge": self.knowledge,
            "status": self.status,
            "outputs": outputs,
            "inputs": inputs,
            "states": states,
            "segments": {y: {"final_abs_error": [_num(v) for v in self.segment_final_errors(y)]} for y in outputs},
            "constraints": {"max_violation": _num(self.max_violation())},
            "timing": {
                "controller_step_median_s": _num(np.median(self.step_times)) if self.step_times.size else None,
                "controller_step_max_s": _num(np.max(self.step_times)) if self.step_times.size else None,
                "steps": int(self.step_times.size),
            },
        }

    def max_violation(self) -> float:
        """Largest amount by which a true state or an applied input left its bounds (0 if none)."""
        worst = 0.0
        for values, bounds in ((self.x, self.state_bounds), (self.u, self.input_bounds)):
            if bounds is None:
                continue
            lo, hi = bounds
            with np.errstate(invalid="ignore"):
                below = np.nanmax(lo - values, initial=0.0) if np.any(np.isfinite(lo)) else 0.0
                above = np.nanmax(values - hi, initial=0.0) if np.any(np.isfinite(hi)) else 0.0
            worst = max(worst, float(below), float(above))
        return worst

    # ------------------------------------------------------------------ export
    def columns(self) -> dict[str, np.ndarray]:
        """All series as named columns (``t``, states, inputs, measured outputs, set-points, signals)."""
        cols = {"t": self.t}
        cols.update({s: self.series(s) for s in self.state_names})
        cols.update({s: self.series(s) for s in self.input_names})
        cols.update({f"{y}_meas": self.series(f"{y}_meas") for y in self.output_names})
        cols.update({f"{y}_sp": self.series(f"{y}_sp") for y in self.output_names
                     if not np.all(np.isnan(self.series(f"{y}_sp")))})
        cols.update(self.signals)
        return cols

    def to_csv(self, path: str | Path) -> Path:
        """Write all columns to a CSV file; returns its path."""
        path = Path(path)
        cols = self.columns()
        with path.open("w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(cols)
            writer.writerows(zip(*(np.asarray(c).tolist() for c in cols.values())))
        return path

    def to_dataframe(self):
        """The columns as a pandas DataFrame (needs pandas, which is not a dependency)."""
        try:
            import pandas as pd
        except ImportError as err:  # pragma: no cover - depends on the environment
            raise ImportError("to_dataframe needs pandas: pip install pandas") from err
        return pd.DataFrame(self.columns())

    def plot(self, panels: Sequence | None = None, title: str | None = None):
        """One figure: outputs with set-points, inputs, other states (or the given panels).

        See :func:`mfpc_casadi.plotting.plot_panels` for the panel format. Returns the figure.
        """
        from .plotting import default_panels, plot_panels

        return plot_panels(self, panels or default_panels(self), title=title)
