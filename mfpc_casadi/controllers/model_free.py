"""Per-loop machinery shared by the model-free controllers (iP, MFPC, HEOL).

A model-free controller closes one or more loops ``output <- input``, each with its own
ultra-local model ``dy/dt = F + alpha u`` and its own algebraic estimator of ``F``. This module
holds what they all need:

- :class:`ModelFreeLoop` — the settings of one loop (names, ``alpha``, estimator window,
  ``startup``), validated on construction;
- :class:`ModelFreeLoops` — given the :class:`~mfpc_casadi.controllers.base.ControlSetup`,
  resolves the loops' output/input indices, owns one
  :class:`~mfpc_casadi.estimation.AlgebraicEstimator` per loop, is fed every sample and exposes
  the latest ``F`` estimates (``None`` until a loop's window is full);
- :class:`ModelFreeController` — the base of the iP and the MFPC: their loops, their
  ``references`` (:class:`~mfpc_casadi.trajectories.Reference`), the set-point check and the
  stability warning at ``reset``.

The signals fed are chosen by the caller: an iP or an MFPC feeds the measured output and the
*applied* (saturated) input (:meth:`ModelFreeLoops.update_from`); HEOL feeds deviations from
its flat reference, ``y - y*`` and ``u - u*`` (:meth:`ModelFreeLoops.update`).

Examples
--------
>>> import numpy as np
>>> import mfpc_casadi as mc
>>> from mfpc_casadi import plants
>>> from mfpc_casadi.controllers.model_free import ModelFreeLoop, ModelFreeLoops
>>> setup = mc.ControlSetup(plants.two_tanks(), 0.1, 0.1, np.array([3.0, 3.0]), np.array([0.9]),
...                         np.array([0.0]), np.array([np.inf]), lambda t: np.full((np.size(t), 1), 3.0))
>>> loops = ModelFreeLoops([ModelFreeLoop("h2", "u", alpha=1.0, window=1.0)])
>>> loops.reset(setup)
>>> loops.output_indices, loops.input_indices
((0,), (0,))
>>> for k in range(11):                    # a steady level h2 = 3 under u = 0.9
...     F = loops.update(k, [3.0], [0.9])
>>> round(F[0], 12)                        # dy/dt = 0 = F + 1.0 * 0.9
-0.9
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .. import signals
from ..checks import check_alpha, positive
from ..estimation import AlgebraicEstimator, EstimatorError
from ..stability import UnstableLoopWarning, check_loop, warn_if_unstable
from ..trajectories import as_reference
from .base import ControlSetup, Controller, ControllerError, Observation, loop_indices

#: Start-up policies of a loop's estimator (the glossary's ``startup``).
STARTUP_POLICIES = ("wait", "steady")


@dataclass(frozen=True)
class ModelFreeLoop:
    """One model-free loop: ``output`` driven by ``input`` through ``dy/dt = F + alpha u``.

    Parameters
    ----------
    output : str
        Measured output name (one of the model's ``output_names``).
    input : str
        Input name (one of the model's ``input_names``).
    alpha : float
        The ultra-local model's ``alpha`` (output units per time unit per input unit), non-zero;
        its sign is the loop's sign.
    window : float
        Estimator window ``T`` in the plant's time unit, a whole multiple (>= 2) of the sample time.
    startup : {"wait", "steady"}
        ``"wait"``: no estimate until the window is full (the controller holds ``u0``);
        ``"steady"``: the window is pre-filled with the first sample and ``u0``, as if the plant
        had been at rest before the run (an estimate from the first sample on; see
        :class:`~mfpc_casadi.estimation.AlgebraicEstimator`).
    """

    output: str
    input: str
    alpha: float
    window: float
    startup: str = "wait"

    def __post_init__(self):
        check_loop_settings(self)


def check_loop_settings(loop) -> None:
    """Validate the model-free settings of a loop; a :class:`ControllerError` naming the bad value.

    Parameters
    ----------
    loop : ModelFreeLoop
        Or any object with ``output``, ``input``, ``alpha``, ``window`` and ``startup``.
    """
    name = f"loop {loop.output}<-{loop.input}"
    if not (isinstance(loop.output, str) and isinstance(loop.input, str)):
        raise ControllerError(f"{name}: output and input must be names (str)")
    check_alpha(loop.alpha, name, ControllerError)
    positive(f"{name}: window", loop.window, ControllerError)
    if loop.startup not in STARTUP_POLICIES:
        raise ControllerError(f"{name}: unknown startup {loop.startup!r}; use one of {STARTUP_POLICIES}")


class ModelFreeLoops:
    """The estimators of a set of model-free loops, fed every sample.

    Parameters
    ----------
    loops : sequence
        :class:`ModelFreeLoop` objects, or any objects with the same attributes (``output``,
        ``input``, ``alpha``, ``window``, ``startup``), e.g. an iP's or an MFPC's loop settings.

    Attributes
    ----------
    estimates : tuple of (float or None)
        Latest ``F`` estimate per loop, ``None`` until that loop's window is full.
    output_indices, input_indices : tuple of int
        Each loop's index in ``model.output_names`` and ``model.input_names`` (after ``reset``).
    estimators : tuple of AlgebraicEstimator
        One per loop, with the loop's ``startup`` (after ``reset``).
    """

    def __init__(self, loops: Sequence) -> None:
        self.loops = tuple(loops)
        if not self.loops:
            raise ControllerError("a model-free controller needs at least one loop")
        for loop in self.loops:
            check_loop_settings(loop)
        self.sample_time: float | None = None

    def reset(self, setup: ControlSetup) -> None:
        """Resolve the loops against ``setup.model`` and empty the estimators.

        Raises :class:`ControllerError` for a loop naming a missing output or input, an input
        closing two loops, or a window that is not a whole multiple (>= 2) of the sample time.
        """
        pairs = loop_indices(setup.model, [(lp.output, lp.input) for lp in self.loops])
        self.output_indices = tuple(i for i, _ in pairs)
        self.input_indices = tuple(j for _, j in pairs)
        self._y_take, self._u_take = list(self.output_indices), list(self.input_indices)
        self.sample_time = float(setup.sample_time)
        ests = []
        for loop in self.loops:
            try:  # the window is checked against the sample time now, not at the first sample
                ests.append(AlgebraicEstimator(loop.alpha, loop.window, self.sample_time, startup=loop.startup))
            except EstimatorError as err:
                raise ControllerError(f"loop {loop.output}<-{loop.input}: {err}") from err
        self.estimators: tuple[AlgebraicEstimator, ...] = tuple(ests)
        self.estimates: tuple[float | None, ...] = (None,) * len(self.loops)
        self._k: int | None = None

    def update(self, k: int, y_values, u_values) -> tuple[float | None, ...]:
        """Feed sample ``k`` of every loop; the latest estimates.

        Parameters
        ----------
        k : int
            Sample index; calls must come at every sample, ``k = 0, 1, 2, ...``.
        y_values : sequence of float
            Per loop, the signal playing ``y`` at ``t_k`` (NaN for a missing sample).
        u_values : sequence of float
            Per loop, the signal playing ``u`` on ``[t_{k-1}, t_k)`` (ignored at ``k = 0`` by a
            ``"wait"`` start-up; at ``k = 0`` a ``"steady"`` start-up takes it as the input
            held before the run).
        """
        if self.sample_time is None:
            raise ControllerError("ModelFreeLoops.update called before reset(setup)")
        if self._k is None:
            if k != 0:
                raise ControllerError(f"the first update must be at sample 0, got k = {k}")
        elif k != self._k + 1:
            raise ControllerError(f"update at every sample: got k = {k} after k = {self._k}")
        self._k = k
        y_values = np.asarray(y_values, dtype=float).reshape(-1)
        u_values = np.asarray(u_values, dtype=float).reshape(-1)
        if y_values.size != len(self.loops) or u_values.size != len(self.loops):
            raise ControllerError(f"update needs one y and one u per loop ({len(self.loops)}), "
                                  f"got {y_values.size} and {u_values.size}")
        self.estimates = tuple(est.update(y, u) for est, y, u in zip(self.estimators, y_values, u_values))
        return self.estimates

    def update_from(self, obs: Observation) -> tuple[float | None, ...]:
        """Feed the measured outputs and the *applied* inputs of ``obs`` (iP, MFPC).

        Parameters
        ----------
        obs : Observation
            The sample (after :meth:`~mfpc_casadi.controllers.base.Controller.screen`).
        """
        return self.update(obs.k, obs.y[self._y_take], obs.u_applied[self._u_take])

    @property
    def ready(self) -> bool:
        """Whether every loop has an estimate."""
        return all(e is not None for e in self.estimates)

    @property
    def missing_samples(self) -> tuple[int, ...]:
        """Per loop, how many NaN samples its estimator skipped."""
        return tuple(est.missing_samples for est in self.estimators)

    def signals(self) -> dict[str, float]:
        """``{"<output>_F_est": estimate or NaN, "<output>_missing": NaN samples so far}``
        (:func:`~mfpc_casadi.signals.estimate_F`, :func:`~mfpc_casadi.signals.missing`), for a
        controller's ``signals`` (so a run's result counts the skipped measurements)."""
        out = {signals.estimate_F(lp.output): (np.nan if e is None else e) for lp, e in zip(self.loops, self.estimates)}
        for lp, est in zip(self.loops, self.estimators):
            out[signals.missing(lp.output)] = float(est.missing_samples)
        return out


class ModelFreeController(Controller):
    """Base of the model-free controllers fed with measured outputs and applied inputs (iP, MFPC).

    Subclasses set ``loop_type`` (their loop dataclass, with a ``gain`` attribute), may override
    :meth:`_stability_options`, call :meth:`_reset_loops` from ``_reset``,
    ``self._mf.update_from(obs)`` at every ``step`` and :meth:`_targets` for ``y*`` and ``dy*/dt``.

    Parameters
    ----------
    loops : sequence of ``loop_type``
        One loop per output/input pair.
    references : mapping, optional
        ``{output: Reference}`` (:class:`~mfpc_casadi.trajectories.Reference`, e.g.
        :func:`~mfpc_casadi.trajectories.setpoint_reference`; a number is a constant) for loops
        tracking a smooth reference ``y*(t)``, with ``dy*/dt`` from ``derivatives(t, 1)``. Other
        loops track the scenario's set-point with ``dy*/dt = 0``.
    check_stability : bool
        Warn (:class:`~mfpc_casadi.stability.UnstableLoopWarning`) at ``reset`` when a loop is
        predicted unstable on its ultra-local model with the run's periods.
    alpha_true : mapping, optional
        ``{output: true high-frequency gain}`` for that check, where it is known (e.g. an
        experiment on a known plant); default: the loop's own ``alpha`` (no gain error).
    """

    loop_type: type = ModelFreeLoop

    def __init__(self, loops: Sequence, references=None, check_stability: bool = True, alpha_true=None) -> None:
        super().__init__()
        self.loops = tuple(loops)
        for lp in self.loops:
            if not isinstance(lp, self.loop_type):
                raise ControllerError(f"{type(self).__name__} loops must be {self.loop_type.__name__}, got {lp!r}")
        self._mf = ModelFreeLoops(self.loops)
        self.references = self._checked_references(references)
        # (loop position, reference) of the loops that track a reference
        self._tracked = [(n, self.references[lp.output]) for n, lp in enumerate(self.loops)
                         if lp.output in self.references]
        self._ref_names = [signals.reference(lp.output) for lp in self.loops]
        self.check_stability = check_stability
        self.alpha_true = dict(alpha_true or {})

    def _checked_references(self, references) -> dict:
        references = dict(references or {})
        unknown = sorted(set(references) - {lp.output for lp in self.loops})
        if unknown:
            raise ControllerError(f"{self.name}: references for outputs without a loop: {unknown}")
        return {o: as_reference(r, f"{self.name} reference of {o!r}", ControllerError) for o, r in references.items()}

    def _targets(self, obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        """Per loop, ``y*`` and ``dy*/dt`` at ``obs.t``: the reference where one is given, else the
        scenario's set-point and 0."""
        ref = obs.setpoint[self._y_idx].astype(float)
        dref = np.zeros(len(self.loops))
        for n, reference in self._tracked:
            y, dy = reference.derivatives(obs.t, 1)[:2]
            ref[n], dref[n] = float(y), float(dy)
        return ref, dref

    def _stability_options(self, loop) -> dict:
        """Keyword arguments of :func:`~mfpc_casadi.stability.check_loop` for one loop."""
        return {"update": "hold"}

    def stability(self, sample_time: float, control_period: float, alpha_true=None) -> list:
        """Per loop, the :class:`~mfpc_casadi.stability.LoopStability` verdict on the ultra-local model.

        Parameters
        ----------
        sample_time : float
            The run's sample time.
        control_period : float
            The run's control period.
        alpha_true : mapping, optional
            ``{output: true high-frequency gain}``; default the one given at construction, else
            the controller's ``alpha``.
        """
        alpha_true = self.alpha_true if alpha_true is None else alpha_true
        return [check_loop(f"{lp.output}<-{lp.input}", lp.alpha, lp.gain, lp.window, sample_time, control_period,
                           alpha_true.get(lp.output), **self._stability_options(lp)) for lp in self.loops]

    def _reset_loops(self, setup: ControlSetup) -> None:
        """Resolve the loops, check each has a set-point or a reference and warn when one is
        predicted unstable."""
        self._mf.reset(setup)
        self._u_idx = list(self._mf.input_indices)
        self._y_idx = list(self._mf.output_indices)
        self._alpha = np.array([lp.alpha for lp in self.loops], dtype=float)
        self._gain = np.array([lp.gain for lp in self.loops], dtype=float)
        sp0 = np.asarray(setup.setpoint_preview(np.array([0.0])), dtype=float).reshape(-1)
        for lp, i in zip(self.loops, self._y_idx):
            if lp.output not in self.references and math.isnan(sp0[i]):
                raise ControllerError(f"{self.name} loop {lp.output}<-{lp.input}: the scenario gives no set-point "
                                      f"for {lp.output!r}")
        if self.check_stability:
            # stacklevel: warn_if_unstable < _reset_loops < _reset < reset < simulate < its caller
            warn_if_unstable(self.stability(setup.sample_time, setup.control_period), self.name, stacklevel=6)
            self._warn_on_wrong_signs(setup)

    def _warn_on_wrong_signs(self, setup: ControlSetup) -> None:
        """Warn when a loop's ``alpha`` has the opposite sign of the model's input gain at the
        initial point (:meth:`~mfpc_casadi.plant.Plant.input_gain`): such a loop pushes the
        output the wrong way and runs away, whatever its gain."""
        for lp in self.loops:
            try:
                found = setup.model.input_gain(lp.output, lp.input, setup.x0, setup.u0)
            except (ValueError, RuntimeError):  # the model cannot be evaluated there: nothing to compare
                continue
            if found is not None and found[1] * lp.alpha < 0:
                order, gain = found
                derivative = f"{lp.output}{chr(39) * order}"  # h2'' for a relative degree of 2
                # stacklevel: here < _reset_loops < _reset < reset < simulate < its caller
                warnings.warn(
                    f"{self.name}: loop {lp.output}<-{lp.input}: alpha = {lp.alpha:g} has the opposite sign of the "
                    f"model's input gain d{derivative}/d{lp.input} = {gain:.4g} at the initial point: the loop "
                    f"will push {lp.output} the wrong way and diverge; use alpha of sign {'+' if gain > 0 else '-'}",
                    UnstableLoopWarning, stacklevel=6)
