"""Two baseline controllers: a constant input and a textbook discrete PI per loop."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from mfpc_casadi.controllers.base import (BatchController, Controller, ControllerError, ControlSetup, Observation,
                                          RowsController, input_index, loop_indices, one_row)


def pi_increment(error, previous_error, kp, ti, control_period: float):
    """The velocity-form PI move ``kp (e_k - e_{k-1}) + kp h / ti e_k`` (scalars, or arrays with
    a leading batch axis).

    Parameters
    ----------
    error : float or numpy.ndarray
        ``e_k = setpoint - y``.
    previous_error : float or numpy.ndarray
        ``e_{k-1}`` (the error itself at the first move).
    kp : float or numpy.ndarray
        Proportional gain.
    ti : float or numpy.ndarray
        Integral time (``inf`` for P only).
    control_period : float
        ``h``, the time between two moves.

    Examples
    --------
    >>> pi_increment(1.0, 0.5, kp=2.0, ti=10.0, control_period=1.0)   # 2 * 0.5 + 0.2 * 1
    1.2
    """
    return kp * (error - previous_error) + kp * control_period / ti * error


class ConstantInput(Controller):
    """Applies a constant input (default: the scenario's ``u0``) for the whole run.

    Parameters
    ----------
    u : mapping, optional
        ``{input: value}`` for the inputs not held at the scenario's ``u0``.

    Examples
    --------
    >>> import mfpc_casadi as mc
    >>> from mfpc_casadi import plants
    >>> res = mc.simulate(plants.cstr(), mc.ConstantInput(), plants.cstr_scenario(duration=2.0))
    """

    name = "Constant"
    knowledge = "nothing"

    def __init__(self, u: Mapping[str, float] | None = None):
        super().__init__()
        self.u = dict(u) if u is not None else None

    #: The per-run state, one row per run (:class:`~mfpc_casadi.controllers.base.RowsController`).
    _rows = ("_value",)

    def _reset(self, setup: ControlSetup) -> None:
        value = setup.u0.copy()
        for name, v in (self.u or {}).items():
            value[input_index(setup.model, name)] = float(v)
        self._value = value[None]

    def step(self, obs: Observation) -> np.ndarray | None:
        u, moved = self.step_rows(one_row(obs))
        return None if u is None else u[0]

    def step_rows(self, obs: Observation) -> tuple[np.ndarray | None, np.ndarray | None]:
        """``(u, moved)`` of the ``B`` runs of ``obs`` (arrays with a leading run axis): the
        constant inputs at the first sample, ``(None, None)`` (hold) after.

        Parameters
        ----------
        obs : Observation
            The sample of every run.
        """
        if obs.k != 0:
            return None, None
        return self._value.copy(), np.ones(len(self._value), dtype=bool)

    @classmethod
    def batched(cls, controllers) -> "BatchController":
        """The runs of ``controllers`` (each reset for its run) as one batch: their rows stacked.

        Parameters
        ----------
        controllers : sequence of ConstantInput
            One per run.
        """
        return RowsController(controllers)


def _columns(indices: list[int]):
    """``indices`` as the cheapest index of the same columns: a slice for a run of consecutive
    ones (basic indexing, a few times faster than a fancy index on small arrays), else an array."""
    if indices == list(range(indices[0], indices[0] + len(indices))):
        return slice(indices[0], indices[0] + len(indices))
    return np.array(indices, dtype=np.intp)


@dataclass(frozen=True)
class PILoop:
    """One PI loop: ``output`` is driven by ``input``.

    Parameters
    ----------
    output : str
        Measured output name.
    input : str
        The input paired with it.
    kp : float
        Proportional gain (input units per output unit; its sign is the loop's sign).
    ti : float
        Integral time, in the plant's time unit (``inf`` for P only).
    """

    output: str
    input: str
    kp: float
    ti: float

    def __post_init__(self):
        if not math.isfinite(self.kp) or self.kp == 0:
            raise ControllerError(f"PI loop {self.output}<-{self.input}: kp must be finite and non-zero")
        if not self.ti > 0:
            raise ControllerError(f"PI loop {self.output}<-{self.input}: ti must be positive (inf for P only)")


class PI(Controller):
    """Discrete PI in velocity form, one loop per output/input pair, updated every control period.

    ``u_k = u_applied + kp (e_k - e_{k-1}) + kp h / ti e_k`` with ``e = setpoint - y`` and
    ``h`` the control period. Starting from the input *actually applied* (after saturation)
    makes it wind-up free: a saturated loop does not accumulate an integral it cannot use.

    Parameters
    ----------
    loops : sequence of PILoop
        One loop per output/input pair.

    Examples
    --------
    >>> import mfpc_casadi as mc
    >>> pi = mc.PI([mc.PILoop("h2", "u", kp=0.5, ti=20.0)])
    """

    name = "PI"
    knowledge = "nothing (tuned gains)"

    def __init__(self, loops):
        super().__init__()
        self.loops = tuple(loops)
        if not self.loops:
            raise ControllerError("PI needs at least one loop")

    #: The per-run state, one row per run (:class:`~mfpc_casadi.controllers.base.RowsController`).
    _rows = ("_kp", "_ti", "_previous", "_has_previous")

    def _reset(self, setup: ControlSetup) -> None:
        self._pairs = loop_indices(setup.model, [(lp.output, lp.input) for lp in self.loops])
        self._y_take = _columns([i for i, _ in self._pairs])
        self._u_take = _columns([j for _, j in self._pairs])
        self._kp = np.array([[lp.kp for lp in self.loops]], dtype=float)
        self._ti = np.array([[lp.ti for lp in self.loops]], dtype=float)
        self._previous = np.zeros_like(self._kp)  # e_{k-1} per run and loop
        self._has_previous = np.zeros(1, dtype=bool)

    def step(self, obs: Observation) -> np.ndarray | None:
        u, moved = self.step_rows(one_row(obs))
        return u[0] if moved is not None and moved[0] else None

    def step_rows(self, obs: Observation) -> tuple[np.ndarray | None, np.ndarray | None]:
        """``(u, moved)`` of the ``B`` runs of ``obs`` (arrays with a leading run axis):
        :func:`pi_increment` on every row at a control instant; a row with a missing measurement
        or set-point holds (``moved`` False). ``(None, None)`` between control instants.

        Parameters
        ----------
        obs : Observation
            The sample of every run.
        """
        if not obs.control_instant:
            return None, None
        errors = obs.setpoint[:, self._y_take] - obs.y[:, self._y_take]
        # A missing measurement or set-point: hold the input rather than act on NaN.
        moved = ~np.isnan(errors).any(axis=1)
        previous = np.where(self._has_previous[:, None], self._previous, errors)
        u = obs.u_applied.copy()
        u[:, self._u_take] += pi_increment(errors, previous, self._kp, self._ti, self.setup.control_period)
        self._previous = np.where(moved[:, None], errors, self._previous)
        self._has_previous = self._has_previous | moved
        return u, moved

    @classmethod
    def batched(cls, controllers) -> "BatchController":
        """The runs of ``controllers`` (each reset for its run) as one batch: their rows stacked.

        Parameters
        ----------
        controllers : sequence of PI
            One per run, with the same output/input pairs (gains may differ).
        """
        return RowsController(controllers, same=lambda c: c._pairs)
