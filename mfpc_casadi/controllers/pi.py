"""Two baseline controllers: a constant input and a textbook discrete PI per loop."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from .base import ControlSetup, Controller, ControllerError, Observation, input_index, loop_indices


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

    def _reset(self, setup: ControlSetup) -> None:
        self._value = setup.u0.copy()
        for name, value in (self.u or {}).items():
            self._value[input_index(setup.model, name)] = float(value)

    def step(self, obs: Observation) -> np.ndarray | None:
        return self._value.copy() if obs.k == 0 else None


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

    def _reset(self, setup: ControlSetup) -> None:
        self._pairs = loop_indices(setup.model, [(lp.output, lp.input) for lp in self.loops])
        self._previous_error = None

    def step(self, obs: Observation) -> np.ndarray | None:
        if not obs.control_instant:
            return None
        h = self.setup.control_period
        u = obs.u_applied.copy()
        errors = np.array([obs.setpoint[i] - obs.y[i] for i, _ in self._pairs])
        if np.any(np.isnan(errors)):
            # A missing measurement or set-point: hold the input rather than act on NaN.
            return None
        previous = self._previous_error if self._previous_error is not None else errors
        for n, (loop, (_, j)) in enumerate(zip(self.loops, self._pairs)):
            u[j] += loop.kp * (errors[n] - previous[n]) + loop.kp * h / loop.ti * errors[n]
        self._previous_error = errors
        return u
