"""The controller protocol shared by every controller, and helpers for loop pairing.

The simulation engine calls ``controller.reset(setup)`` once, then ``controller.step(obs)`` at
every measurement sample. ``step`` returns the new input vector, or ``None`` to keep the input
it returned last (a controller that updates only every control period returns ``None`` in
between; those calls are not timed). The engine saturates the input to the plant's bounds and
hands the input *actually applied* back in the next observation, so estimators and integrators
see the saturated value (anti-windup by construction).

A new controller subclasses :class:`Controller` and implements ``_reset`` and ``step``; see
:mod:`mfpc_casadi.controllers.pi` for a complete small example.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable, Mapping, Sequence

import numpy as np

from ..limits import plausible_range, screen_measurements
from ..plant import Plant


class ControllerError(ValueError):
    """A controller setting does not fit the plant or the scenario."""


@dataclass(frozen=True)
class ControlSetup:
    """What a controller is told before a run.

    Attributes
    ----------
    model : Plant
        The controller's model of the plant (nominal parameters; the true plant may differ).
        Model-free controllers use only its names and bounds.
    sample_time : float
        Measurement period (the estimator's sampling).
    control_period : float
        Period of control updates, a multiple of ``sample_time``.
    x0 : numpy.ndarray
        Initial state (model-based controllers may use it to initialize their observer).
    u0 : numpy.ndarray
        Input applied before the run.
    input_lower, input_upper : numpy.ndarray
        Input bounds (the engine saturates to them).
    setpoint_preview : callable
        ``setpoint_preview(times) -> array (len(times), n_outputs)``: future set-points (NaN
        where an output has none), for controllers with preview.
    """

    model: Plant
    sample_time: float
    control_period: float
    x0: np.ndarray
    u0: np.ndarray
    input_lower: np.ndarray
    input_upper: np.ndarray
    setpoint_preview: Callable[[np.ndarray], np.ndarray]

    @property
    def samples_per_period(self) -> int:
        """Measurement samples per control period."""
        return int(round(self.control_period / self.sample_time))


@dataclass(frozen=True)
class Observation:
    """What a controller sees at sample ``k``.

    Attributes
    ----------
    k : int
        Sample index; ``t = k * sample_time``.
    t : float
        Time of the measurement.
    y : numpy.ndarray
        Measured (noisy) outputs in ``model.output_names`` order; NaN for a missing sample.
    u_applied : numpy.ndarray
        The input applied on ``[t - Ts, t)`` after saturation (``u0`` at ``k = 0``).
    setpoint : numpy.ndarray
        Current set-points (NaN for outputs without one).
    control_instant : bool
        True at multiples of the control period (when a periodic controller updates).
    """

    k: int
    t: float
    y: np.ndarray
    u_applied: np.ndarray
    setpoint: np.ndarray
    control_instant: bool


class Controller:
    """Base class of all controllers.

    Subclasses set ``name`` and ``knowledge`` (what they must know about the plant, shown in
    comparison tables), implement ``_reset(setup)`` (validate settings against the model,
    allocate state) and ``step(obs)``. ``signals`` is a dict of named scalars the engine records
    after every call (estimates, references, solver status), for plots and diagnostics.
    """

    name: str = "controller"
    knowledge: str = "unspecified"

    def __init__(self) -> None:
        self.setup: ControlSetup | None = None
        self.signals: dict[str, float] = {}

    def reset(self, setup: ControlSetup) -> None:
        """Prepare for a run; called by the engine before the first ``step``."""
        self.setup = setup
        self.signals = {}
        lo, hi = setup.model.bounds_array("state")
        idx = setup.model.output_indices
        self._plausible_y = plausible_range(lo[idx], hi[idx])
        self.dropouts = np.zeros(len(idx), dtype=int)
        self._reset(setup)

    def screen(self, obs: Observation) -> Observation:
        """``obs`` with implausible measurements replaced by NaN, and every NaN counted.

        A measurement outside its output's bounds by more than the bounds' span (a tank level
        of 0..10 m read as 1e6) is a sensor fault, not information: estimating controllers
        call this first and treat it like a dropout. ``self.dropouts`` counts the NaN
        measurements per output so far (faults and missing samples); see
        :func:`~mfpc_casadi.limits.screen_measurements`.
        """
        y, rejected = screen_measurements(obs.y, *self._plausible_y)
        self.dropouts += np.isnan(y)
        return replace(obs, y=y) if rejected.any() else obs

    def _reset(self, setup: ControlSetup) -> None:  # pragma: no cover - trivial default
        pass

    def step(self, obs: Observation) -> np.ndarray | None:
        """The input to apply from ``obs.t`` on, or ``None`` to hold the previous one."""
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


def output_index(model: Plant, name: str) -> int:
    """Index of measured output ``name`` (clear error when the plant has no such output)."""
    if name not in model.output_names:
        raise ControllerError(f"plant {model.name!r} has no measured output {name!r}; outputs: {list(model.output_names)}")
    return model.output_names.index(name)


def input_index(model: Plant, name: str) -> int:
    """Index of input ``name`` (clear error when the plant has no such input)."""
    if name not in model.input_names:
        raise ControllerError(f"plant {model.name!r} has no input {name!r}; inputs: {list(model.input_names)}")
    return model.input_names.index(name)


def loop_indices(model: Plant, pairs: Mapping[str, str] | Sequence[tuple[str, str]]) -> list[tuple[int, int]]:
    """``[(output index, input index), ...]`` for output→input pairs, each input used once."""
    items = list(pairs.items()) if isinstance(pairs, Mapping) else list(pairs)
    out = [(output_index(model, y), input_index(model, u)) for y, u in items]
    inputs = [j for _, j in out]
    if len(set(inputs)) != len(inputs):
        raise ControllerError(f"each input may close one loop only; pairs: {items}")
    return out
