"""Typed metrics of one run: what :meth:`Result.metrics() <mfpc_casadi.engine.result.Result.metrics>` returns.

Every figure is a float, or None where it does not exist (a run that diverged has no IAE: an
integral over the part before the trouble would flatter it). :meth:`Metrics.to_dict` gives the
JSON of ``mfpc-casadi run NAME --json``; :meth:`Metrics.flat` one flat row for tables, with
``inf`` for the error figures of a run that did not complete, so that sorting ranks it last.

Examples
--------
>>> import mfpc_casadi as mc
>>> from mfpc_casadi import plants
>>> m = mc.simulate(plants.cstr(), mc.ConstantInput(), plants.cstr_scenario(duration=20.0)).metrics()
>>> m.outputs["c"].iae > 0, m.solver.solves, m.flat()["c.iae"] == m.outputs["c"].iae
(True, 0, True)
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any


@dataclass(frozen=True)
class OutputMetrics:
    """Errors of one controlled output (noise-free output minus set-point).

    Attributes
    ----------
    iae, ise : float or None
        Integrals of ``|e|`` and ``e^2`` (trapezoid rule, plant time unit).
    max_abs_error : float or None
        Largest ``|e|``.
    final_abs_error : float or None
        Mean ``|e|`` over the last 5 % of the run.
    segment_final_abs_errors : list of float or None
        The same over the last 5 % of each constant-set-point segment.
    oscillating : bool or None
        The error ends in a sustained oscillation, a limit cycle
        (:meth:`Result.oscillations <mfpc_casadi.engine.result.Result.oscillations>`); None when the run
        did not complete or its final part is too short to tell.
    oscillation_amplitude : float or None
        Its amplitude (half the peak-to-peak), in the output's unit; None unless ``oscillating``.
    oscillation_period : float or None
        Its period, in the plant's time unit; None unless ``oscillating``.
    """

    iae: float | None
    ise: float | None
    max_abs_error: float | None
    final_abs_error: float | None
    segment_final_abs_errors: list[float | None] | None = None
    oscillating: bool | None = None
    oscillation_amplitude: float | None = None
    oscillation_period: float | None = None


@dataclass(frozen=True)
class InputMetrics:
    """One input over the run.

    Attributes
    ----------
    min, max : float or None
        Range of the applied input.
    total_variation : float or None
        ``sum |u_{k+1} - u_k|``.
    saturation_fraction : float or None
        Fraction of the intervals in which the requested input was cut by its bounds, or sat at
        one (a constrained plan asks for the bound itself; :data:`~mfpc_casadi.engine.result.AT_BOUND_TOL`).
    chattering : bool or None
        The applied input chattered: large moves turning it back at more than a quarter of its
        control instants (:meth:`Result.chattering <mfpc_casadi.engine.result.Result.chattering>`);
        None when the run did not complete.
    chattering_fraction : float or None
        Share of the control instants at which a move of at least a quarter of the input's span
        turned it back (:mod:`mfpc_casadi.engine.chattering`); None when the run did not complete.
    """

    min: float | None
    max: float | None
    total_variation: float | None
    saturation_fraction: float | None
    chattering: bool | None = None
    chattering_fraction: float | None = None


@dataclass(frozen=True)
class RangeMetrics:
    """Range of one state.

    Attributes
    ----------
    min, max : float or None
        Smallest and largest finite value.
    """

    min: float | None
    max: float | None


@dataclass(frozen=True)
class ConstraintMetrics:
    """How far bounds were left.

    Attributes
    ----------
    max_violation : float or None
        The larger of the two below (None: not finite).
    max_state_violation : float or None
        Largest excursion of a true state beyond its bounds.
    max_input_request_violation : float or None
        Largest excursion of a *requested* input beyond its bounds (the applied one is saturated).
    """

    max_violation: float | None
    max_state_violation: float | None
    max_input_request_violation: float | None


@dataclass(frozen=True)
class SolverHealth:
    """How the optimization of a model-based controller went over a run.

    Counted from the solver signals (:data:`mfpc_casadi.core.signals.SOLVER_HEALTH`) at the control
    instants; all zero for a controller that solves nothing.

    Attributes
    ----------
    solves : int
        Control instants at which the controller solved its optimization.
    failures : int
        Solves that failed.
    fallbacks : int
        Control instants whose input came from the fallback policy.
    target_failures : int
        Control instants without a feasible steady-state target for the set-points.
    """

    solves: int = 0
    failures: int = 0
    fallbacks: int = 0
    target_failures: int = 0

    @property
    def ok(self) -> bool:
        """No failed solve and no missing target."""
        return self.failures == 0 and self.fallbacks == 0 and self.target_failures == 0

    def describe(self) -> str:
        """``"3 of 400 solves failed, 3 fallbacks, 1 target failure"`` (empty when ok)."""
        parts = []
        if self.failures:
            parts.append(f"{self.failures} of {self.solves} solves failed")
        if self.fallbacks:
            parts.append(f"{self.fallbacks} fallback{'s' * (self.fallbacks != 1)}")
        if self.target_failures:
            parts.append(f"{self.target_failures} target failure{'s' * (self.target_failures != 1)}")
        return ", ".join(parts)

    def to_dict(self) -> dict:
        """``{"solves", "failures", "fallbacks", "target_failures"}``."""
        return asdict(self)


@dataclass(frozen=True)
class TimingMetrics:
    """Wall-clock cost of the controller calls that returned an input.

    Attributes
    ----------
    step_median_s, step_max_s : float or None
        Median and largest seconds per call.
    steps : int
        Number of such calls.
    """

    step_median_s: float | None
    step_max_s: float | None
    steps: int


@dataclass(frozen=True)
class Metrics:
    """The metrics of one run.

    Attributes
    ----------
    experiment, plant, controller, scenario, knowledge : str
        Labels; ``knowledge`` is what the controller must know about the plant.
    seed : int or None
        The noise seed used.
    status : str
        The run's one-line status (``"ok"``, ``"diverged at t = ...: ..."``, ...).
    outcome : Outcome
        How the run ended (:class:`~mfpc_casadi.engine.result.Outcome`).
    ok : bool
        Completed, and every solve (if any) succeeded with a feasible target.
    outputs : dict of str to OutputMetrics
        Per controlled output (those with a set-point).
    inputs : dict of str to InputMetrics
        Per input.
    states : dict of str to RangeMetrics
        Per state.
    constraints : ConstraintMetrics
        Bound excursions.
    solver : SolverHealth
        Solves, failures, fallbacks, target failures.
    dropouts : dict of str to int
        Measurements the controller skipped, per output it reports.
    integration : str
        How the plant was integrated.
    timing : TimingMetrics
        Controller cost.
    """

    experiment: str
    plant: str
    controller: str
    scenario: str
    knowledge: str
    seed: int | None
    status: str
    outcome: Any
    ok: bool
    outputs: dict[str, OutputMetrics]
    inputs: dict[str, InputMetrics]
    states: dict[str, RangeMetrics]
    constraints: ConstraintMetrics
    solver: SolverHealth = field(default_factory=SolverHealth)
    dropouts: dict[str, int] = field(default_factory=dict)
    integration: str = ""
    timing: TimingMetrics | None = None

    @property
    def completed(self) -> bool:
        """The run reached its end (no divergence, no failure)."""
        return self.outcome.completed

    def to_dict(self) -> dict:
        """The JSON-ready dictionary (the keys of 0.1 plus the outcome, solver, dropouts ones)."""
        o = self.outcome
        return {
            "experiment": self.experiment, "plant": self.plant, "controller": self.controller,
            "scenario": self.scenario, "knowledge": self.knowledge, "seed": self.seed, "status": self.status,
            "diverged": o.diverged, "failed": o.failed,
            "outcome": {"completed": o.completed, "ok": self.ok, "diverged_at": o.diverged_at,
                        "failed_at": o.failed_at, "reason": o.reason, "end_time": o.end_time},
            "outputs": {y: {k: v for k, v in asdict(m).items() if k != "segment_final_abs_errors"}
                        for y, m in self.outputs.items()},
            "inputs": {u: asdict(m) for u, m in self.inputs.items()},
            "states": {s: asdict(m) for s, m in self.states.items()},
            "segments": {y: {"final_abs_error": m.segment_final_abs_errors} for y, m in self.outputs.items()},
            "constraints": asdict(self.constraints),
            "solver": self.solver.to_dict(),
            "dropouts": dict(self.dropouts),
            "integration": self.integration,
            "timing": {"controller_step_median_s": self.timing.step_median_s,
                       "controller_step_max_s": self.timing.step_max_s, "steps": self.timing.steps},
        }

    def flat(self) -> dict:
        """One flat row: labels, outcome, then ``<signal>.<metric>`` columns (``h2.iae``,
        ``h2.oscillating``, ``h2.oscillation_amplitude``, ``u.total_variation``,
        ``u.saturation_fraction``, ``u.chattering``, ``u.chattering_fraction``, ``solver.failures``,
        ``step_median_s``, ...). The error figures of a run that did not complete are ``inf``
        (ranked last when sorting); its ``<y>.oscillating`` and ``<u>.chattering`` are None (unknown)."""
        worst = None if self.completed else math.inf
        row = {"experiment": self.experiment, "plant": self.plant, "controller": self.controller,
               "scenario": self.scenario, "knowledge": self.knowledge, "seed": self.seed, "status": self.status,
               "ok": self.ok, "diverged": self.outcome.diverged, "failed": self.outcome.failed}
        for y, m in self.outputs.items():
            for key in ("iae", "ise", "max_abs_error", "final_abs_error"):
                value = getattr(m, key)
                row[f"{y}.{key}"] = value if value is not None else worst
            row[f"{y}.oscillating"] = m.oscillating
            row[f"{y}.oscillation_amplitude"] = m.oscillation_amplitude
        for u, m in self.inputs.items():
            row[f"{u}.total_variation"] = m.total_variation
            row[f"{u}.saturation_fraction"] = m.saturation_fraction
            row[f"{u}.chattering"] = m.chattering
            row[f"{u}.chattering_fraction"] = m.chattering_fraction
        violation = self.constraints.max_violation
        row["max_violation"] = violation if violation is not None else math.inf
        row.update({f"solver.{k}": v for k, v in self.solver.to_dict().items()})
        row["step_median_s"] = self.timing.step_median_s
        row["step_max_s"] = self.timing.step_max_s
        return row
