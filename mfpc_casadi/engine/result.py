"""The outcome of one closed-loop run: named time series, metrics, CSV and plots."""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Sequence

import numpy as np

from mfpc_casadi.core import signals as sig
from mfpc_casadi.core.files import atomic_path
from mfpc_casadi.engine.chattering import Chattering, detect_chattering
from mfpc_casadi.engine.metrics import (ConstraintMetrics, InputMetrics, Metrics, OutputMetrics, RangeMetrics,
                                        SolverHealth, TimingMetrics)
from mfpc_casadi.engine.oscillation import Oscillation, detect_oscillation, final_window, oscillation_scale

#: Fraction of the run (at its end) over which ``final_abs_error`` is averaged.
FINAL_FRACTION = 0.05

#: Relative tolerance under which a requested input counts as applied unchanged (not saturated).
SATURATION_TOL = 1e-12

#: Relative distance (of ``max(1, |bound|)``) within which a requested input counts as *at* its
#: bound: saturated although nothing was cut. A controller with the bounds inside its optimization
#: (a constrained MFPC, LinearMPC) asks for the bound itself; a QP's active bound comes out exact
#: or within ~1e-12 of it.
AT_BOUND_TOL = 1e-9


def _finite(values: np.ndarray) -> np.ndarray:
    return values[np.isfinite(values)]


def _num(value) -> float | None:
    """A JSON-safe float (None for NaN/inf, which JSON cannot hold)."""
    value = float(value)
    return value if math.isfinite(value) else None


def _range(values: np.ndarray) -> dict:
    v = _finite(values)
    return {"min": _num(v.min()) if v.size else None, "max": _num(v.max()) if v.size else None}


def _oscillation_metrics(osc: Oscillation | None) -> dict:
    """The oscillation fields of :class:`~mfpc_casadi.engine.metrics.OutputMetrics` (amplitude and
    period only for a sustained oscillation)."""
    if osc is None:
        return {"oscillating": None, "oscillation_amplitude": None, "oscillation_period": None}
    if not osc.oscillating:
        return {"oscillating": False, "oscillation_amplitude": None, "oscillation_period": None}
    return {"oscillating": True, "oscillation_amplitude": _num(osc.amplitude), "oscillation_period": _num(osc.period)}


#: The error figures of one output (all None for a run that did not complete).
_ERROR_KEYS = ("iae", "ise", "max_abs_error", "final_abs_error")


@dataclass(frozen=True)
class Outcome:
    """How a run ended.

    Attributes
    ----------
    diverged_at : float or None
        Time at which a true state left its plausible range (:mod:`mfpc_casadi.core.limits`) or
        became non-finite; the run stops there. (The first state to leave its *bounds*, often
        earlier, is named at the start of ``reason``: :class:`~mfpc_casadi.engine.simulate.BoundExit`.)
    failed_at : float or None
        Time at which the run could not go on: the controller raised or returned an unusable
        input (an integrator that gives up ends the run as diverged, with its reason).
    reason : str
        What happened, in one line (empty for a run that completed).
    end_time : float or None
        The last sample instant that holds data (the run's duration when it completed).

    Examples
    --------
    >>> Outcome(diverged_at=2.0, reason="state x = 1.2e+09 beyond 1e+06").completed
    False
    """

    diverged_at: float | None = None
    failed_at: float | None = None
    reason: str = ""
    end_time: float | None = None

    @property
    def completed(self) -> bool:
        """The run reached its end without divergence or failure."""
        return self.diverged_at is None and self.failed_at is None

    @property
    def diverged(self) -> bool:
        return self.diverged_at is not None

    @property
    def failed(self) -> bool:
        return self.failed_at is not None

    def describe(self) -> str:
        """``"ok"``, ``"diverged at t = 12.8: ..."`` or ``"failed at t = 3: ..."``."""
        if self.diverged_at is not None:
            return f"diverged at t = {self.diverged_at:g}: {self.reason}"
        if self.failed_at is not None:
            return f"failed at t = {self.failed_at:g}: {self.reason}"
        return "ok"


@dataclass
class Result:
    """Time series of one run, sampled at ``t`` (``n + 1`` instants).

    ``u[k]`` is the input applied on ``[t_k, t_{k+1})`` (after saturation); ``u_requested[k]``
    what the controller asked for; ``y_meas`` the noisy measurements the controller saw;
    ``y_true`` the noise-free outputs the metrics use; ``setpoints`` NaN for outputs without a
    set-point; ``signals`` what the controller reported (estimates, references, solver
    status). ``outcome`` says how the run ended (:class:`Outcome`); ``status`` is its one-line
    text, with the solver trouble of a completed run. ``seed`` is the noise seed used (drawn
    and recorded when ``simulate`` was given ``seed=None``). ``events`` lists the disturbance
    times as ``(time, label)``.

    Attributes
    ----------
    t : numpy.ndarray
        Sample instants, ``(n + 1,)``.
    x, u, u_requested : numpy.ndarray
        True states ``(n + 1, n_states)``, applied and requested inputs ``(n + 1, n_inputs)``.
    y_true, y_meas, setpoints : numpy.ndarray
        Noise-free and measured outputs, set-points ``(n + 1, n_outputs)``.
    state_names, input_names, output_names : tuple of str
        Column names.
    signals : dict of str to numpy.ndarray
        What the controller logged (:mod:`mfpc_casadi.core.signals`), ``(n + 1,)`` each.
    step_times : numpy.ndarray
        Wall-clock seconds of each controller call that returned an input.
    state_bounds, input_bounds : (numpy.ndarray, numpy.ndarray) or None
        Lower and upper bounds (true plant's states, model's inputs).
    plant_name, controller_name, scenario_name, experiment_name : str
        Labels.
    units : dict of str to str
        Units of the plant's variables and ``"time"``.
    outcome : Outcome
        How the run ended.
    knowledge : str
        What the controller must know about the plant.
    seed : int or None
        The noise seed used.
    events : tuple of (float, str)
        Disturbance times and labels.
    integration : str
        How the plant was integrated (``"rk4, 10 substeps"``, ``"cvodes"``).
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
    outcome: Outcome = field(default_factory=Outcome)
    knowledge: str = ""
    u_requested: np.ndarray | None = None
    seed: int | None = None
    events: tuple[tuple[float, str], ...] = ()
    integration: str = ""

    def __post_init__(self):
        if self.u_requested is None:
            self.u_requested = self.u.copy()

    @property
    def status(self) -> str:
        """One line: ``"ok"``, ``"diverged at t = ...: why"``, ``"failed at t = ...: why"``, or
        ``"ok with solver trouble: 3 of 400 solves failed, ..."``; a completed run whose inputs
        chatter (:meth:`chattering`) adds ``"input chattering: u"``: ``"ok, input chattering: u"``
        or ``"ok with solver trouble: ...; input chattering: u"``."""
        if not self.outcome.completed:
            return self.outcome.describe()
        trouble = self.solver_health().describe()
        status = f"ok with solver trouble: {trouble}" if trouble else "ok"
        chattering = [u for u, c in self.chattering().items() if c is not None and c.chattering]
        if chattering:
            status += f"{'; ' if trouble else ', '}input chattering: {', '.join(chattering)}"
        return status

    @property
    def ok(self) -> bool:
        """Completed, and every solve (if any) succeeded with a feasible target."""
        return self.outcome.completed and self.solver_health().ok

    def solver_health(self) -> SolverHealth:
        """Solves, failures, fallbacks and target failures, counted from the solver signals."""
        def count(name, value):
            v = self.signals.get(name)
            return 0 if v is None else int(np.sum(v == value))

        success = self.signals.get(sig.SOLVER_SUCCESS)
        solves = 0 if success is None else int(np.sum(np.isfinite(success)))
        return SolverHealth(solves=solves, failures=count(sig.SOLVER_SUCCESS, 0.0),
                            fallbacks=count(sig.FALLBACK, 1.0), target_failures=count(sig.TARGET_SUCCESS, 0.0))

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
        if name.endswith("_requested") and name[: -len("_requested")] in self.input_names:
            return self.u_requested[:, self.input_names.index(name[: -len("_requested")])]
        for suffix, data in (("_meas", self.y_meas), ("_sp", self.setpoints)):
            if name.endswith(suffix) and name[: -len(suffix)] in self.output_names:
                return data[:, self.output_names.index(name[: -len(suffix)])]
        known = [*self.state_names, *self.input_names, *(f"{u}_requested" for u in self.input_names),
                 *(f"{y}_meas" for y in self.output_names),
                 *(f"{y}_sp" for y in self.output_names), *self.signals]
        raise KeyError(f"no series {name!r}; known: {known}")

    def window(self, t_start: float, t_end: float) -> "Result":
        """The part of the run with ``t_start <= t <= t_end`` (for per-segment metrics)."""
        keep = (self.t >= t_start - 1e-12) & (self.t <= t_end + 1e-12)
        if keep.sum() < 2:
            raise ValueError(f"window [{t_start}, {t_end}] holds fewer than two samples")
        outcome = self.outcome
        end = outcome.end_time
        if not outcome.completed and end is not None and end >= self.t[keep][-1] - 1e-12:
            outcome = Outcome(end_time=float(self.t[keep][-1]))  # the window ends before the trouble
        return replace(
            self, t=self.t[keep], x=self.x[keep], u=self.u[keep], y_true=self.y_true[keep],
            y_meas=self.y_meas[keep], setpoints=self.setpoints[keep], u_requested=self.u_requested[keep],
            signals={k: v[keep] for k, v in self.signals.items()}, outcome=outcome,
            events=tuple(e for e in self.events if t_start - 1e-12 <= e[0] <= t_end + 1e-12),
        )

    @property
    def errors(self) -> np.ndarray:
        """True output minus set-point, per output (NaN where there is no set-point)."""
        return self.y_true - self.setpoints

    def segment_final_errors(self, output: str) -> list[float]:
        """Mean ``|error|`` over the last 5 % of each constant-set-point segment of ``output``.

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
    def metrics(self) -> Metrics:
        """The run's metrics (:class:`~mfpc_casadi.engine.metrics.Metrics`; ``.to_dict()`` is the JSON of
        ``mfpc-casadi run NAME --json``, ``.flat()`` a table row).

        Output errors use the noise-free outputs; IAE and ISE are trapezoidal integrals in the
        plant's time unit; ``final_abs_error`` is the mean ``|error|`` over the last 5 % of samples,
        and ``segment_final_abs_errors`` the same for each constant-set-point segment
        (:meth:`segment_final_errors`). A run that diverged or failed has no error figures
        (None: an integral over the part before the trouble would flatter it) and says so in its
        ``outcome``. ``constraints`` covers the true states and the *requested* inputs against
        their bounds; ``inputs[u].saturation_fraction`` is the fraction of the run's intervals in
        which the request was saturated (cut by a bound, or at one: :data:`~mfpc_casadi.engine.result.AT_BOUND_TOL`),
        ``inputs[u].chattering`` whether it chattered (:meth:`chattering`; None for a run that did
        not complete) and ``chattering_fraction`` its share of control instants with a large
        reversal. ``outputs[y].oscillating`` says whether the output ends in a sustained oscillation
        (:meth:`oscillations`; None for a run too short to tell or that did not complete), with its
        amplitude and period when it does. ``solver`` counts solves, failures, fallbacks and target
        failures (all zero for a controller that solves nothing).
        Timing counts the controller calls that returned a new input.
        """
        completed = self.outcome.completed
        oscillations = self.oscillations()
        outputs = {}
        for j, y in enumerate(self.output_names):
            if np.all(np.isnan(self.setpoints[:, j])):
                continue
            errors = self._error_metrics(j) if completed else dict.fromkeys(_ERROR_KEYS)
            segments = [_num(v) for v in self.segment_final_errors(y)] if completed else None
            outputs[y] = OutputMetrics(**errors, segment_final_abs_errors=segments,
                                       **_oscillation_metrics(oscillations.get(y)))
        return Metrics(
            experiment=self.experiment_name, plant=self.plant_name, controller=self.controller_name,
            scenario=self.scenario_name, knowledge=self.knowledge, seed=self.seed, status=self.status,
            outcome=self.outcome, ok=self.ok, outputs=outputs,
            inputs={name: InputMetrics(**self._input_metrics(j)) for j, name in enumerate(self.input_names)},
            states={name: RangeMetrics(**_range(self.x[:, j])) for j, name in enumerate(self.state_names)},
            constraints=ConstraintMetrics(
                max_violation=_num(self.max_violation()),
                max_state_violation=_num(self._violation(self.x, self.state_bounds)),
                max_input_request_violation=_num(self._violation(self.u_requested, self.input_bounds))),
            solver=self.solver_health(), dropouts=self.dropouts(), integration=self.integration,
            timing=TimingMetrics(
                step_median_s=_num(np.median(self.step_times)) if self.step_times.size else None,
                step_max_s=_num(np.max(self.step_times)) if self.step_times.size else None,
                steps=int(self.step_times.size)),
        )

    def oscillations(self) -> dict[str, Oscillation | None]:
        """Per controlled output, whether its noise-free error ends in a sustained oscillation.

        :func:`~mfpc_casadi.engine.oscillation.detect_oscillation` on ``y - y_sp`` over the run's final
        part (:func:`~mfpc_casadi.engine.oscillation.final_window`: the last constant-set-point segment
        after its last disturbance, without its first third), the amplitude judged against the
        set-point span (:func:`~mfpc_casadi.engine.oscillation.oscillation_scale`). None for an output
        whose final part is too short to tell, and for every output of a run that did not
        complete (its samples stop at the trouble).

        Examples
        --------
        >>> import mfpc_casadi as mc
        >>> from mfpc_casadi import plants
        >>> res = mc.simulate(plants.two_tanks(), mc.PI([mc.PILoop("h2", "u", kp=0.3, ti=15.0)]),
        ...                   plants.two_tanks_scenario())
        >>> res.oscillations()["h2"].oscillating
        False
        """
        out: dict[str, Oscillation | None] = {}
        bounds = self.state_bounds
        for j, y in enumerate(self.output_names):
            sp = self.setpoints[:, j]
            if np.all(np.isnan(sp)):
                continue
            if not self.outcome.completed:
                out[y] = None
                continue
            k = final_window(self.t, sp, [time for time, _ in self.events])
            i = self.state_names.index(y) if y in self.state_names else None
            b = None if bounds is None or i is None else (float(bounds[0][i]), float(bounds[1][i]))
            scale = oscillation_scale(sp, self.y_true[:, j], b)
            out[y] = detect_oscillation(self.t[k:], self.errors[k:, j], scale=scale)
        return out

    def chattering(self) -> dict[str, Chattering | None]:
        """Per input, whether the applied input chatters: large moves that turn it back at more
        than a quarter of its control instants.

        :func:`~mfpc_casadi.engine.chattering.detect_chattering` on the applied input over the run's
        intervals (the ones ``saturation_fraction`` counts), judged against its bound span (with
        one finite bound, its reach from it; without bounds, its range over the run:
        :func:`~mfpc_casadi.engine.chattering.input_span`). None for every input of a run that did not
        complete (its samples stop at the trouble).

        Examples
        --------
        >>> import mfpc_casadi as mc
        >>> from mfpc_casadi import plants
        >>> res = mc.simulate(plants.two_tanks(), mc.PI([mc.PILoop("h2", "u", kp=0.3, ti=15.0)]),
        ...                   plants.two_tanks_scenario())
        >>> res.chattering()["u"].chattering
        False
        """
        return {u: self._input_chattering(j) for j, u in enumerate(self.input_names)}

    def _input_chattering(self, j: int) -> Chattering | None:
        if not self.outcome.completed:
            return None
        b = None if self.input_bounds is None else (float(self.input_bounds[0][j]), float(self.input_bounds[1][j]))
        return detect_chattering(self.u[:-1, j], b)

    def saturation_fractions(self) -> dict[str, float | None]:
        """Per input, the fraction of the run's intervals in which the requested input was cut by
        its bounds or asked for a bound itself (``metrics().inputs[u].saturation_fraction``)."""
        return {u: self._input_metrics(j)["saturation_fraction"] for j, u in enumerate(self.input_names)}

    def _error_metrics(self, j: int) -> dict:
        n = self.t.size
        tail = max(1, int(round(FINAL_FRACTION * n)))
        e = self.errors[:, j]
        ok = np.isfinite(e)
        te, ee = self.t[ok], e[ok]
        return {
            "iae": _num(np.trapezoid(np.abs(ee), te)) if ee.size > 1 else None,
            "ise": _num(np.trapezoid(ee**2, te)) if ee.size > 1 else None,
            "max_abs_error": _num(np.max(np.abs(ee))) if ee.size else None,
            "final_abs_error": _num(np.mean(np.abs(e[-tail:]))),
        }

    def _input_metrics(self, j: int) -> dict:
        out = _range(self.u[:, j])
        v = _finite(self.u[:, j])
        out["total_variation"] = _num(np.sum(np.abs(np.diff(v)))) if v.size else None
        applied, requested = self.u[:-1, j], self.u_requested[:-1, j]
        ran = np.isfinite(applied)
        with np.errstate(invalid="ignore"):
            saturated = np.abs(requested - applied) > SATURATION_TOL * np.maximum(1.0, np.abs(applied))
            # a plan that sits at a bound is saturated too, though the engine had nothing to cut
            for bound in (() if self.input_bounds is None else (self.input_bounds[0][j], self.input_bounds[1][j])):
                if math.isfinite(bound):
                    saturated |= np.abs(requested - bound) <= AT_BOUND_TOL * max(1.0, abs(bound))
        out["saturation_fraction"] = _num(np.sum(saturated & ran) / ran.sum()) if ran.any() else None
        chattering = self._input_chattering(j)
        out["chattering"] = None if chattering is None else chattering.chattering
        out["chattering_fraction"] = None if chattering is None else _num(chattering.fraction)
        return out

    def dropouts(self) -> dict[str, int]:
        """Per output, the measurements the controller skipped (NaN or rejected as implausible),
        from its ``<output>_missing`` signal; outputs it does not report are left out."""
        out = {}
        for y in self.output_names:
            v = self.signals.get(sig.missing(y))
            if v is not None and np.any(np.isfinite(v)):
                out[y] = int(np.nanmax(v))
        return out

    @staticmethod
    def _violation(values: np.ndarray, bounds) -> float:
        if bounds is None:
            return 0.0
        lo, hi = bounds
        with np.errstate(invalid="ignore"):
            below = np.nanmax(lo - values, initial=0.0) if np.any(np.isfinite(lo)) else 0.0
            above = np.nanmax(values - hi, initial=0.0) if np.any(np.isfinite(hi)) else 0.0
        return max(0.0, float(below), float(above))

    def max_violation(self) -> float:
        """Largest amount by which a true state or a *requested* input left its bounds (0 if
        none; the applied input is saturated, so it is the request that shows a violation)."""
        return max(self._violation(self.x, self.state_bounds), self._violation(self.u_requested, self.input_bounds))

    # ------------------------------------------------------------------ export
    def columns(self) -> dict[str, np.ndarray]:
        """All series as named columns (``t``, states, inputs, measured outputs, set-points, signals)."""
        cols = {"t": self.t}
        cols.update({s: self.series(s) for s in self.state_names})
        cols.update({s: self.series(s) for s in self.input_names})
        cols.update({f"{u}_requested": self.u_requested[:, j] for j, u in enumerate(self.input_names)
                     if not np.array_equal(self.u_requested[:, j], self.u[:, j], equal_nan=True)})
        cols.update({f"{y}_meas": self.series(f"{y}_meas") for y in self.output_names})
        cols.update({f"{y}_sp": self.series(f"{y}_sp") for y in self.output_names
                     if not np.all(np.isnan(self.series(f"{y}_sp")))})
        cols.update(self.signals)
        return cols

    def to_csv(self, path: str | Path) -> Path:
        """Write all columns to a CSV file (atomically: never half-written); returns its path."""
        path = Path(path)
        cols = self.columns()
        with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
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

        See :func:`mfpc_casadi.core.panels.plot_panels` for the panel format. Returns the figure.
        """
        from mfpc_casadi.core.panels import default_panels, plot_panels

        return plot_panels(self, panels or default_panels(self), title=title)
