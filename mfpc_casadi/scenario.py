"""Scenarios: time grid, set-point schedules, disturbances, measurement noise, the true plant."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Mapping, Sequence, Union

import numpy as np

from .plant import Plant


class ScenarioError(ValueError):
    """A scenario setting is not usable (with the reason in the message)."""


class Schedule:
    """A signal of time, ``schedule(t)``, for scalars or arrays of ``t``.

    Build one with :func:`piecewise_constant` or from any callable; ``change_times`` lists the
    times of step changes (empty for smooth signals).
    """

    def __init__(self, func: Callable[[np.ndarray], np.ndarray], change_times: Sequence[float] = ()):
        self._func = func
        self.change_times = tuple(float(t) for t in change_times)

    def __call__(self, t):
        t_arr = np.asarray(t, dtype=float)
        out = np.asarray(self._func(t_arr), dtype=float)
        if out.shape != t_arr.shape:
            out = np.broadcast_to(out, t_arr.shape).copy()
        return float(out) if out.ndim == 0 else out

    @classmethod
    def from_any(cls, value: "SetpointLike") -> "Schedule":
        """A schedule from a constant, a list of ``(time, value)`` changes, or a callable."""
        if isinstance(value, Schedule):
            return value
        if callable(value):
            vec = np.vectorize(lambda s: float(value(float(s))), otypes=[float])
            return cls(vec)
        if isinstance(value, (int, float, np.floating, np.integer)):
            if not math.isfinite(float(value)):
                raise ScenarioError(f"set-point {value} is not finite")
            return piecewise_constant([(0.0, float(value))])
        return piecewise_constant(value)


SetpointLike = Union[float, Sequence[tuple], Callable[[float], float], Schedule]


def piecewise_constant(changes: Sequence[tuple[float, float]]) -> Schedule:
    """A piecewise-constant schedule from ``[(t0, v0), (t1, v1), ...]``.

    The value is ``v_i`` on ``[t_i, t_{i+1})``; before ``t0`` it is ``v0``.

    Examples
    --------
    >>> s = piecewise_constant([(0, 3.0), (100, 5.0)])
    >>> s(50.0), s(100.0)
    (3.0, 5.0)
    """
    pairs = [(float(t), float(v)) for t, v in changes]
    if not pairs:
        raise ScenarioError("a piecewise-constant schedule needs at least one (time, value) pair")
    times = np.array([p[0] for p in pairs])
    values = np.array([p[1] for p in pairs])
    if np.any(np.diff(times) <= 0):
        raise ScenarioError(f"schedule times must increase strictly, got {times.tolist()}")
    if not np.all(np.isfinite(values)):
        raise ScenarioError("schedule values must be finite")

    return Schedule(_Steps(times, values), change_times=times[1:])


class _Steps:
    """Piecewise-constant lookup (a class, not a closure, so scenarios pickle to worker processes)."""

    def __init__(self, times: np.ndarray, values: np.ndarray):
        self.times, self.values = times, values

    def __call__(self, t):
        idx = np.searchsorted(self.times, t, side="right") - 1
        return self.values[np.clip(idx, 0, len(self.values) - 1)]


@dataclass(frozen=True)
class ParameterStep:
    """The true plant's parameter ``name`` takes ``value`` from ``time`` on (unmeasured)."""

    name: str
    time: float
    value: float


@dataclass(frozen=True)
class InputBias:
    """``value`` is added to input ``name`` on its way to the plant from ``time`` on (unmeasured)."""

    name: str
    time: float
    value: float


Disturbance = Union[ParameterStep, InputBias]


@dataclass
class Scenario:
    """One closed-loop run: time grid, initial point, set-points, disturbances, noise.

    Attributes
    ----------
    duration : float
        Length of the run, in the plant's time unit.
    sample_time : float
        Measurement period; the controller is called once per sample.
    x0 : mapping
        Initial state of the true plant, by name.
    u0 : mapping
        Input applied before the run (what controllers hold at start-up), by name.
    setpoints : mapping
        Per output: a constant, ``[(time, value), ...]`` changes, or a callable of time.
    control_period : float, optional
        Period of control updates; a whole multiple of ``sample_time`` (default: equal).
    disturbances : sequence
        :class:`ParameterStep` and :class:`InputBias` events.
    noise_std : float or mapping
        Standard deviation of additive Gaussian noise on each measured output.
    true_plant : Plant, optional
        The plant simulated, when it differs from the controller's model.
    integrator : {"rk4", "cvodes"}
        How the plant is integrated over one sample (RK4 with ``substeps`` by default).
    substeps : int
        RK4 substeps per sample.
    name : str
        Label used in results.
    """

    duration: float
    sample_time: float
    x0: Mapping[str, float]
    u0: Mapping[str, float]
    setpoints: Mapping[str, SetpointLike] = field(default_factory=dict)
    control_period: float | None = None
    disturbances: Sequence[Disturbance] = ()
    noise_std: float | Mapping[str, float] = 0.0
    true_plant: Plant | None = None
    integrator: str = "rk4"
    substeps: int = 10
    name: str = ""

    def __post_init__(self):
        for label, value in (("duration", self.duration), ("sample_time", self.sample_time)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ScenarioError(f"{label} must be a positive finite number, got {value!r}")
        if self.control_period is None:
            self.control_period = self.sample_time
        if not (math.isfinite(self.control_period) and self.control_period > 0):
            raise ScenarioError(f"control_period must be positive, got {self.control_period!r}")
        ratio = self.control_period / self.sample_time
        if abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio) or round(ratio) < 1:
            raise ScenarioError(
                f"control_period {self.control_period} is not a whole multiple of sample_time {self.sample_time}"
            )
        n = self.duration / self.sample_time
        if abs(n - round(n)) > 1e-9 * max(1.0, n):
            raise ScenarioError(f"duration {self.duration} is not a whole multiple of sample_time {self.sample_time}")
        if self.integrator not in ("rk4", "cvodes", "idas"):
            raise ScenarioError(f"unknown integrator {self.integrator!r}")
        self.schedules = {y: Schedule.from_any(v) for y, v in self.setpoints.items()}
        for d in self.disturbances:
            if not isinstance(d, (ParameterStep, InputBias)):
                raise ScenarioError(f"unknown disturbance {d!r}; use ParameterStep or InputBias")

    @property
    def n_samples(self) -> int:
        """Number of sampling intervals (the run has ``n_samples + 1`` sample instants)."""
        return int(round(self.duration / self.sample_time))

    @property
    def hold_samples(self) -> int:
        """Samples per control period."""
        return int(round(self.control_period / self.sample_time))

    @property
    def times(self) -> np.ndarray:
        """The sample instants ``0, Ts, ..., duration``."""
        return np.arange(self.n_samples + 1) * self.sample_time

    def noise_vector(self, plant: Plant) -> np.ndarray:
        """Noise standard deviation per measured output of ``plant``."""
        if isinstance(self.noise_std, Mapping):
            unknown = [k for k in self.noise_std if k not in plant.output_names]
            if unknown:
                raise ScenarioError(f"noise given for {unknown}, not outputs of {plant.name!r} {plant.output_names}")
            std = np.array([float(self.noise_std.get(y, 0.0)) for y in plant.output_names])
        else:
            std = np.full(len(plant.output_names), float(self.noise_std))
        if np.any(std < 0) or not np.all(np.isfinite(std)):
            raise ScenarioError(f"noise standard deviations must be finite and >= 0, got {std}")
        return std

    def setpoint_vector(self, plant: Plant, t) -> np.ndarray:
        """Set-points of all measured outputs at time(s) ``t`` (NaN for outputs without one).

        Shape ``(len(t), n_outputs)`` for an array ``t``, ``(n_outputs,)`` for a scalar.
        """
        t_arr = np.atleast_1d(np.asarray(t, dtype=float))
        out = np.full((t_arr.size, len(plant.output_names)), np.nan)
        for j, y in enumerate(plant.output_names):
            if y in self.schedules:
                out[:, j] = self.schedules[y](t_arr)
        return out[0] if np.ndim(t) == 0 else out

    def validate(self, plant: Plant) -> None:
        """Check the scenario against the controller's model ``plant`` and the true plant."""
        true = self.true_plant or plant
        for y in self.schedules:
            if y not in plant.output_names:
                raise ScenarioError(f"set-point given for {y!r}, which is not a measured output of {plant.name!r} {plant.output_names}")
        if true.state_names != plant.state_names or true.input_names != plant.input_names:
            raise ScenarioError("the true plant must have the same states and inputs as the model")
        true.state_vector(self.x0)
        plant.input_vector(self.u0)
        self.noise_vector(plant)
        for d in self.disturbances:
            if isinstance(d, ParameterStep) and d.name not in true.params:
                raise ScenarioError(f"disturbance on unknown parameter {d.name!r}; parameters: {list(true.params)}")
            if isinstance(d, InputBias) and d.name not in true.input_names:
                raise ScenarioError(f"input bias on unknown input {d.name!r}; inputs: {true.input_names}")
