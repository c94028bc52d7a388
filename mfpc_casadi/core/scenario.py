"""Scenarios: time grid, set-point schedules, disturbances, measurement noise, the true plant."""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Callable, Mapping, Sequence, Union

import numpy as np

from mfpc_casadi.core.checks import positive
from mfpc_casadi.core.plant import Plant


class ScenarioError(ValueError):
    """A scenario setting is not usable (with the reason in the message)."""


class UnusedDisturbanceWarning(UserWarning):
    """A scenario's disturbance is at or after the run's end: it never acts.

    A warning, not an error, because a shorter run of a disturbed scenario (a quick check,
    ``dataclasses.replace(scenario, duration=10.0)``) is legitimate; in a comparison, though,
    such a run looks undisturbed and ranks best.
    """


class Schedule:
    """A signal of time, ``schedule(t)``, for scalars or arrays of ``t``.

    Build one with :func:`piecewise_constant` or from any callable.

    Parameters
    ----------
    func : callable
        ``func(t_array) -> values`` (same shape as ``t_array``).
    change_times : sequence of float
        Times of step changes (empty for smooth signals).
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
        if isinstance(value, (str, bytes)):
            raise ScenarioError(f"set-point {value!r} is a string; give a number, [(time, value), ...] or a callable of time")
        if callable(value):
            return cls(_Pointwise(value))
        if isinstance(value, (int, float, np.floating, np.integer)):
            if not math.isfinite(float(value)):
                raise ScenarioError(f"set-point {value} is not finite")
            return piecewise_constant([(0.0, float(value))])
        try:
            return piecewise_constant(value)
        except (TypeError, ValueError) as err:
            if isinstance(err, ScenarioError):
                raise
            raise ScenarioError(f"set-point {value!r} is not a number, [(time, value), ...] or a callable of time "
                                f"({err})") from None


SetpointLike = Union[float, Sequence[tuple], Callable[[float], float], Schedule]


def piecewise_constant(changes: Sequence[tuple[float, float]]) -> Schedule:
    """A piecewise-constant schedule from ``[(t0, v0), (t1, v1), ...]``.

    The value is ``v_i`` on ``[t_i, t_{i+1})``; before ``t0`` it is ``v0``.

    Parameters
    ----------
    changes : sequence of (float, float)
        ``(time, value)`` pairs, times finite and strictly increasing, values finite.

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
    if not np.all(np.isfinite(times)):
        raise ScenarioError(f"schedule times must be finite, got {times.tolist()}")
    if np.any(np.diff(times) <= 0):
        raise ScenarioError(f"schedule times must increase strictly, got {times.tolist()}")
    if not np.all(np.isfinite(values)):
        raise ScenarioError("schedule values must be finite")

    return Schedule(_Steps(times, values), change_times=times[1:])


class _Pointwise:
    """A callable of one time applied to each time of an array (a class, not a closure, so that a
    scenario with a module-level set-point function pickles to worker processes)."""

    def __init__(self, func: Callable[[float], float]):
        self.func = func

    def _one(self, t) -> float:
        return float(self.func(float(t)))

    def __call__(self, t):
        return np.vectorize(self._one, otypes=[float])(t)


class _Steps:
    """Piecewise-constant lookup (a class, not a closure, so scenarios pickle to worker processes)."""

    def __init__(self, times: np.ndarray, values: np.ndarray):
        self.times, self.values = times, values

    def __call__(self, t):
        idx = np.searchsorted(self.times, t, side="right") - 1
        return self.values[np.clip(idx, 0, len(self.values) - 1)]


@dataclass(frozen=True)
class ParameterStep:
    """The true plant's parameter ``name`` takes ``value`` from ``time`` on (unmeasured).

    Attributes
    ----------
    name : str
        A parameter of the true plant.
    time : float
        When the step happens (plant time unit); it acts from the first sample at or after it.
    value : float
        The parameter's new value.
    """

    name: str
    time: float
    value: float


@dataclass(frozen=True)
class InputBias:
    """``value`` is added to input ``name`` on its way to the plant from ``time`` on (unmeasured).

    Attributes
    ----------
    name : str
        An input of the plant.
    time : float
        When the bias starts (plant time unit).
    value : float
        Added to the applied input (after saturation).
    """

    name: str
    time: float
    value: float


Disturbance = Union[ParameterStep, InputBias]


class FrozenMapping(dict):
    """A read-only dict (a scenario's mappings), so an edit cannot be silently ignored."""

    def _read_only(self, *args, **kwargs):
        """Raise ``TypeError``: the mapping is read-only (every mutating method of ``dict``)."""
        raise TypeError("scenario mappings are read-only; build a new one with dataclasses.replace(scenario, ...)")

    __setitem__ = __delitem__ = update = pop = popitem = clear = setdefault = _read_only  # type: ignore[assignment]

    def __reduce__(self):  # pickle through the constructor (the mutators above are disabled)
        return (FrozenMapping, (dict(self),))


def _finite_time(label: str, value) -> float:
    try:
        t = float(value)
    except (TypeError, ValueError):
        raise ScenarioError(f"{label} must be a number, got {value!r}") from None
    if not math.isfinite(t):
        raise ScenarioError(f"{label} must be finite, got {value!r}")
    return t


def _check_disturbances(disturbances, duration: float) -> tuple:
    disturbances = tuple(disturbances)
    previous = -math.inf
    for d in disturbances:
        if not isinstance(d, (ParameterStep, InputBias)):
            raise ScenarioError(f"unknown disturbance {d!r}; use ParameterStep or InputBias")
        t = _finite_time(f"time of {d}", d.time)
        _finite_time(f"value of {d}", d.value)
        if t < previous:
            raise ScenarioError(f"disturbances must be listed in time order: {d} comes after one at t = {previous:g}")
        if t >= duration:  # it never acts: the run looks undisturbed (and would rank best)
            warnings.warn(f"{d} is at t = {t:g}, not before the run's end (duration {duration:g}): it never acts; "
                          "move it earlier, lengthen the run or drop it", UnusedDisturbanceWarning, stacklevel=4)
        previous = t
    return disturbances


@dataclass(frozen=True)
class Scenario:
    """One closed-loop run: time grid, initial point, set-points, disturbances, noise.

    A scenario is immutable: ``dataclasses.replace(scenario, noise_std=0.2)`` makes a changed copy.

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
    integrator : {"rk4", "cvodes", "idas"}
        How the plant is integrated over one sample (RK4 with ``substeps`` by default).
    substeps : int or None
        RK4 substeps per sample. None (default): chosen from the spectral radius ``rho`` of the
        true plant's Jacobian at the initial point so that ``rho * Ts / substeps <= 0.2``
        (at least 10; a plant that would need more than
        :data:`~mfpc_casadi.core.plant.MAX_RK4_SUBSTEPS` is integrated with CVODES). A given
        number that is too coarse by that rule is used, with an ``IntegrationWarning``.
    divergence_limit : float or mapping, optional
        Largest plausible ``|x|`` of the states without two finite bounds (a number for all or
        ``{state: limit}``); beyond it the run ends as diverged. Default:
        ``1e6 * max(1, |x0|, |finite bounds|)`` per state (:mod:`mfpc_casadi.core.limits`). A state
        with two finite bounds diverges when it leaves them by more than their span.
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
    substeps: int | None = None
    divergence_limit: float | Mapping[str, float] | None = None
    name: str = ""

    def __post_init__(self):
        if self.control_period is None:
            object.__setattr__(self, "control_period", self.sample_time)
        for label in ("duration", "sample_time", "control_period"):
            value = getattr(self, label)
            v = positive(label, value, ScenarioError)
            if not isinstance(value, (int, float)):  # e.g. np.float32: a plain float from here on
                object.__setattr__(self, label, v)
        ratio = self.control_period / self.sample_time
        if abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio) or round(ratio) < 1:
            raise ScenarioError(
                f"control_period {self.control_period} is not a whole multiple of sample_time {self.sample_time}"
            )
        n = self.duration / self.sample_time
        if abs(n - round(n)) > 1e-9 * max(1.0, n):
            raise ScenarioError(f"duration {self.duration} is not a whole multiple of sample_time {self.sample_time}")
        if self.integrator not in ("rk4", "cvodes", "idas"):
            raise ScenarioError(f"unknown integrator {self.integrator!r}; use 'rk4', 'cvodes' or 'idas'")
        if self.substeps is not None and (isinstance(self.substeps, bool) or not isinstance(self.substeps, (int, np.integer))
                                          or self.substeps < 1):
            raise ScenarioError(f"substeps must be a whole number >= 1 or None (automatic), got {self.substeps!r}")
        self._check_divergence_limit()
        for label in ("x0", "u0", "setpoints"):
            object.__setattr__(self, label, FrozenMapping(getattr(self, label)))
        if isinstance(self.noise_std, Mapping):
            object.__setattr__(self, "noise_std", FrozenMapping(self.noise_std))
        object.__setattr__(self, "disturbances", _check_disturbances(self.disturbances, float(self.duration)))
        object.__setattr__(self, "schedules", FrozenMapping({y: Schedule.from_any(v) for y, v in self.setpoints.items()}))

    def _check_divergence_limit(self) -> None:
        limit = self.divergence_limit
        if limit is None:
            return
        values = limit.values() if isinstance(limit, Mapping) else [limit]
        for v in values:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0 or math.isnan(v):
                raise ScenarioError(f"divergence_limit must be a positive number (or inf) per state, got {limit!r}")
        if isinstance(limit, Mapping):
            object.__setattr__(self, "divergence_limit", FrozenMapping(limit))

    def divergence_limits(self, plant: Plant) -> np.ndarray | None:
        """The ``divergence_limit`` per state of ``plant``; None if not set, NaN for a state a
        mapping leaves out (the default applies to it)."""
        limit = self.divergence_limit
        if limit is None:
            return None
        if not isinstance(limit, Mapping):
            return np.full(len(plant.state_names), float(limit))
        unknown = [k for k in limit if k not in plant.state_names]
        if unknown:
            raise ScenarioError(f"divergence_limit given for {unknown}, not states of {plant.name!r} {plant.state_names}")
        return np.array([float(limit.get(s, math.nan)) for s in plant.state_names])

    @property
    def n_samples(self) -> int:
        """Number of sampling intervals (the run has ``n_samples + 1`` sample instants)."""
        return int(round(self.duration / self.sample_time))

    @property
    def samples_per_period(self) -> int:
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
                bad = ~np.isfinite(out[:, j])
                if bad.any():
                    raise ScenarioError(f"the set-point of {y!r} is not finite at t = {t_arr[bad][0]:g} "
                                        f"(got {out[bad, j][0]}); a set-point callable must return finite numbers")
        return out[0] if np.ndim(t) == 0 else out

    def setpoint_preview(self, plant: Plant) -> "SetpointPreview":
        """``preview(times) -> array (len(times), n_outputs)``: the set-points of ``plant``'s
        measured outputs at ``times`` (:meth:`setpoint_vector`), as a callable that pickles
        (a run's ``ControlSetup.setpoint_preview``, which a controller keeps).

        Examples
        --------
        >>> from mfpc_casadi import plants
        >>> tanks = plants.two_tanks()
        >>> preview = plants.two_tanks_scenario().setpoint_preview(tanks)
        >>> preview([0.0, 150.0]).tolist()   # h2, the measured output
        [[3.0], [5.0]]
        """
        return SetpointPreview(self, plant)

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


class SetpointPreview:
    """The set-points of a scenario's run at given times (:meth:`Scenario.setpoint_preview`):
    a class, not a closure, so that a controller holding it pickles to worker processes.

    Parameters
    ----------
    scenario : Scenario
        The run's scenario.
    plant : Plant
        The controller's model (its measured outputs give the columns).
    """

    def __init__(self, scenario: Scenario, plant: Plant):
        self.scenario, self.plant = scenario, plant

    def __call__(self, t) -> np.ndarray:
        return self.scenario.setpoint_vector(self.plant, np.atleast_1d(t))
