"""The intelligent proportional controller (iP) of model-free control.

Per loop, with the ultra-local model ``dy/dt = F + alpha u`` and ``F_est`` from the algebraic
estimator: ``u = -(F_est - dy*/dt + K e) / alpha``, ``e = y - y*``. Then ``de/dt = -K e`` on the
ultra-local model. The estimator is fed the input *actually applied* (after saturation), so a
saturated loop does not wind up: ``F_est`` absorbs what the input could not do.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import numpy as np

from .base import ControlSetup, ControllerError, Observation
from .model_free import ModelFreeController, ModelFreeLoop


@dataclass(frozen=True, kw_only=True)
class IPLoop(ModelFreeLoop):
    """One iP loop: the settings of :class:`~mfpc_casadi.controllers.model_free.ModelFreeLoop`
    (``output``, ``input``, ``alpha``, ``window``, ``startup``) plus its gain.

    Attributes
    ----------
    gain : float
        ``K > 0``, the closed-loop rate on the ultra-local model (1 / time unit of the plant);
        keyword-only.
    """

    gain: float

    def __post_init__(self):
        super().__post_init__()
        if not (math.isfinite(self.gain) and self.gain > 0):
            raise ControllerError(f"iP loop {self.output}<-{self.input}: gain must be finite and > 0, got {self.gain}")


class IntelligentP(ModelFreeController):
    """Intelligent proportional controller, one loop per output/input pair.

    Updated at every control instant and held in between; until every loop's estimator window
    is full it holds the input applied before the run (``u0``).

    Parameters
    ----------
    loops : sequence of IPLoop
    references : mapping, optional
        ``{output: reference(t) -> (y*, dy*/dt)}`` for loops tracking a smooth reference. Other
        loops track the scenario's set-point with ``dy*/dt = 0`` (piecewise-constant set-points).
    check_stability : bool
        Warn (:class:`~mfpc_casadi.stability.UnstableLoopWarning`) at ``reset`` when a loop is
        predicted unstable on its ultra-local model with the run's control period.
    alpha_true : mapping, optional
        ``{output: true high-frequency gain}`` for that check, where it is known (e.g. an
        experiment on a known plant); default: the loop's own ``alpha`` (no gain error).

    Examples
    --------
    >>> import mfpc_casadi as mc
    >>> from mfpc_casadi import plants
    >>> ip = mc.IntelligentP([mc.IPLoop("h2", "u", alpha=5.0, gain=0.2, window=3.0)])
    >>> res = mc.simulate(plants.two_tanks(), ip, plants.two_tanks_scenario(duration=20.0))
    """

    name = "iP"
    knowledge = "nothing (alpha, gain, estimator window)"
    loop_type = IPLoop

    def __init__(self, loops: Sequence[IPLoop],
                 references: Mapping[str, Callable[[float], tuple[float, float]]] | None = None,
                 check_stability: bool = True, alpha_true: Mapping[str, float] | None = None):
        super().__init__(loops, check_stability, alpha_true)
        self.references = dict(references or {})
        unknown = set(self.references) - {lp.output for lp in self.loops}
        if unknown:
            raise ControllerError(f"references for outputs without a loop: {sorted(unknown)}")

    def _reset(self, setup: ControlSetup) -> None:
        self._reset_loops(setup, without_setpoint=tuple(self.references))

    def _targets(self, obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        ref = obs.setpoint[self._y_idx].astype(float)
        dref = np.zeros(len(self.loops))
        for n, lp in enumerate(self.loops):
            if lp.output in self.references:
                ref[n], dref[n] = self.references[lp.output](obs.t)
        return ref, dref

    def step(self, obs: Observation) -> np.ndarray | None:
        obs = self.screen(obs)  # an implausible measurement is a dropout
        F = self._mf.update_from(obs)
        self.signals = self._mf.signals()
        if not (obs.control_instant and self._mf.ready):
            return None  # between control instants, or start-up: hold
        ref, dref = self._targets(obs)
        e = obs.y[self._y_idx] - ref
        if not np.all(np.isfinite(e)):
            return None  # a missing measurement: hold rather than act on NaN
        u = obs.u_applied.copy()
        u[self._u_idx] = -(np.asarray(F) - dref + self._gain * e) / self._alpha
        for n, lp in enumerate(self.loops):
            self.signals[f"{lp.output}_ref"] = ref[n]
        return u
