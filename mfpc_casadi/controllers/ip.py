"""The intelligent proportional controller (iP) of model-free control, and its order-2 iPD.

Per loop, with the ultra-local model ``dy/dt = F + alpha u`` and ``F_est`` from the algebraic
estimator: ``u = -(F_est - dy*/dt + K e) / alpha``, ``e = y - y*``. Then ``de/dt = -K e`` on the
ultra-local model. With the order-2 model ``d2y/dt2 = F + alpha u`` (``IPLoop(order=2)``, for
an output of relative degree 2) the loop is an intelligent PD:
``u = -(F_est - d2y*/dt2 + K_P e + K_D de/dt) / alpha`` with ``de/dt = dy_est/dt - dy*/dt`` from
the same estimator, so that ``e'' + K_D e' + K_P e = 0`` on the ultra-local model (``K_P = mu^2``,
``K_D = sqrt(2) mu``: both roots at ``mu (-1 +- i) / sqrt(2)``, the infinite-horizon MFPC's). ``y*`` is the scenario's set-point (``dy*/dt = 0``) or a smooth
:class:`~mfpc_casadi.flatness.trajectories.Reference` (``y*`` and ``dy*/dt`` from ``derivatives(t, 1)``).
The estimator is fed the input *actually applied* (after saturation), so a saturated loop does
not wind up: ``F_est`` absorbs what the input could not do.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from mfpc_casadi.controllers.base import ControllerError, ControlSetup, Observation
from mfpc_casadi.controllers.model_free import (BatchModelFreeController, ModelFreeController, UltraLocalLoop,
                                                ip_law)
from mfpc_casadi.core.checks import positive


@dataclass(frozen=True, kw_only=True)
class IPLoop(UltraLocalLoop):
    """One iP loop: the settings of :class:`~mfpc_casadi.controllers.model_free.UltraLocalLoop`
    (``output``, ``input``, ``alpha``, ``window``, ``startup``) plus its gain.

    Parameters
    ----------
    output : str
        Measured output name.
    input : str
        Input name.
    alpha : float
        The ultra-local model's ``alpha``, finite and non-zero.
    window : float
        Estimator window ``T``, a whole multiple (>= 2) of the sample time.
    startup : {"wait", "steady"}
        Estimator start-up (see :class:`~mfpc_casadi.controllers.model_free.UltraLocalLoop`).
    order : {1, 2}
        Order of the ultra-local model (2: an iPD on ``d2y/dt2 = F + alpha u``). Default: 1.
    gain : float
        ``K > 0``, the closed-loop rate on the ultra-local model (1 / time unit of the plant);
        for order 2, ``K_P > 0`` (1 / time unit squared). Keyword-only.
    derivative_gain : float, optional
        ``K_D > 0`` of an order-2 loop (1 / time unit), required there and refused for order 1;
        ``K_P = mu^2, K_D = sqrt(2) mu`` puts both closed-loop roots at ``mu (-1 +- i)/sqrt(2)``
        (:func:`~mfpc_casadi.design.tuning.tune_model_free` chooses ``mu``).
    """

    gain: float
    derivative_gain: float | None = None

    def __post_init__(self):
        super().__post_init__()
        name = f"iP loop {self.output}<-{self.input}"
        positive(f"{name}: gain", self.gain, ControllerError)
        if self.order == 2:
            if self.derivative_gain is None:
                raise ControllerError(f"{name}: an order-2 loop (an iPD) needs derivative_gain K_D > 0 "
                                      f"(e.g. K_P = mu**2, K_D = sqrt(2) * mu)")
            positive(f"{name}: derivative_gain", self.derivative_gain, ControllerError)
        elif self.derivative_gain is not None:
            raise ControllerError(f"{name}: derivative_gain {self.derivative_gain!r} is for order-2 loops; "
                                  f"set order=2 (d2y/dt2 = F + alpha u) or drop it")


class IntelligentP(ModelFreeController):
    """Intelligent proportional controller, one loop per output/input pair.

    Updated at every control instant and held in between; until every loop's estimator window
    is full it holds the input applied before the run (``u0``).

    Parameters
    ----------
    loops : sequence of IPLoop
        One loop per output/input pair.
    references : mapping, optional
        ``{output: Reference}`` (:class:`~mfpc_casadi.flatness.trajectories.Reference`, e.g.
        :func:`~mfpc_casadi.flatness.trajectories.setpoint_reference`; a number is a constant) for loops
        tracking a smooth reference: ``y*`` and ``dy*/dt`` from ``derivatives(t, 1)``. Other
        loops track the scenario's set-point with ``dy*/dt = 0`` (piecewise-constant set-points).
    check_stability : bool
        Warn (:class:`~mfpc_casadi.model_free.stability.UnstableLoopWarning`) at ``reset`` when a loop is
        predicted unstable on its ultra-local model with the run's control period.
    alpha_true : mapping, optional
        ``{output: true high-frequency gain}`` for that check, where it is known (e.g. an
        experiment on a known plant); default: the loop's own ``alpha`` (no gain error).

    Notes
    -----
    ``<y>_ref`` (:func:`~mfpc_casadi.core.signals.reference`) logs the ``y*`` of each move.

    Examples
    --------
    >>> import mfpc_casadi as mc
    >>> from mfpc_casadi import plants
    >>> ip = mc.IntelligentP([mc.IPLoop("h2", "u", alpha=5.0, gain=0.2, window=3.0)])
    >>> res = mc.simulate(plants.two_tanks(), ip, plants.two_tanks_scenario(duration=20.0))
    >>> ramp = mc.flatness.setpoint_reference([(0.0, 3.0), (10.0, 3.5)], transition=20.0)
    >>> ip = mc.IntelligentP([mc.IPLoop("h2", "u", alpha=5.0, gain=0.2, window=3.0)], references={"h2": ramp})
    """

    name = "iP"
    knowledge = "nothing (alpha, gain, estimator window)"
    loop_type = IPLoop

    def __init__(self, loops: Sequence[IPLoop], references: Mapping | None = None,
                 check_stability: bool = True, alpha_true: Mapping[str, float] | None = None):
        super().__init__(loops, references, check_stability, alpha_true)

    def _reset(self, setup: ControlSetup) -> None:
        self._reset_loops(setup)

    def step(self, obs: Observation) -> np.ndarray | None:
        obs = self.screen(obs)  # an implausible measurement is a dropout
        F = self._mf.update_from(obs)
        self.signals = self._mf.signals()
        if not (obs.control_instant and self._mf.ready):
            return None  # between control instants, or start-up: hold
        if self._plain:  # order-1 loops on set-points (dy*/dt = 0): the law on Python floats
            return self._first_order_moves(obs, F, self._gain_list, 0.0)
        ref, dref = self._targets(obs)
        e = obs.y[self._y_idx] - ref
        if not np.all(np.isfinite(e)):
            return None  # a missing measurement: hold rather than act on NaN
        u = obs.u_applied.copy()
        if self._second_order:  # order-2 loops: the iPD law (order-1 loops keep the iP's)
            feedforward, kd, rate_error = self._second_order_terms(obs, ref, dref)
            u[self._u_idx] = ip_law(np.asarray(F), self._gain, e, self._alpha, feedforward, kd, rate_error)
        else:
            u[self._u_idx] = ip_law(np.asarray(F), self._gain, e, self._alpha, dref)
        for name, value in zip(self._ref_names, ref):
            self.signals[name] = value
        return u

    @classmethod
    def batched(cls, controllers: Sequence["IntelligentP"]) -> "BatchIntelligentP":
        """The runs of ``controllers`` (each reset for its run) as one batch (:func:`ip_law` over rows).

        Parameters
        ----------
        controllers : sequence of IntelligentP
            One per run, with the same loop structure (``alpha`` and gains may differ).
        """
        return BatchIntelligentP(controllers)


class BatchIntelligentP(BatchModelFreeController):
    """:class:`IntelligentP` over the rows of a batch: ``step`` is its ``step`` on every row.

    Parameters
    ----------
    controllers : sequence of IntelligentP
        The per-run controllers, reset.
    """

    def step(self, obs: Observation):
        obs = self.screen(obs)  # an implausible measurement is a dropout
        F = self._mf.update_from(obs)
        self.failures, self._mf.failures = self._mf.failures, {}
        self.signals, self.signal_rows = self._mf.signals(), {}
        if not obs.control_instant:
            return None, None  # between control instants: hold
        moved = self._mf.ready  # start-up: hold
        if not moved.any():
            return None, None
        ref, dref = self._targets(obs)
        e = obs.y[:, self._y_idx] - ref
        moved = moved & np.isfinite(e).all(axis=1)  # a missing measurement: hold rather than act on NaN
        u = obs.u_applied.copy()
        if self._second_order:
            feedforward, kd, rate_error = self._second_order_terms(obs, ref, dref)
            u[:, self._u_idx] = ip_law(F, self._gain, e, self._alpha, feedforward, kd, rate_error)
        else:
            u[:, self._u_idx] = ip_law(F, self._gain, e, self._alpha, dref)
        self._log_references(ref, moved)
        return u, moved
