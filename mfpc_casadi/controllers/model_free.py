"""Per-loop machinery shared by the model-free controllers (iP, MFPC, HEOL).

A model-free controller closes one or more loops ``output <- input``, each with its own
ultra-local model ``dy/dt = F + alpha u`` (``order=1``) or ``d2y/dt2 = F + alpha u``
(``order=2``, for an output of relative degree 2) and its own algebraic estimator of ``F`` (and,
for order 2, of ``dy/dt``, the derivative term's input). This module
holds what they all need:

- :class:`UltraLocalLoop` — the settings of one loop (names, ``alpha``, estimator window,
  ``startup``), validated on construction;
- :class:`LoopEstimators` — given the :class:`~mfpc_casadi.controllers.base.ControlSetup`,
  resolves the loops' output/input indices, owns one
  :class:`~mfpc_casadi.model_free.estimation.AlgebraicEstimator` per loop, is fed every sample and exposes
  the latest ``F`` estimates (``None`` until a loop's window is full);
- :class:`ModelFreeController` — the base of the iP and the MFPC: their loops, their
  ``references`` (:class:`~mfpc_casadi.flatness.trajectories.Reference`), the set-point check and the
  stability warning at ``reset``.

The signals fed are chosen by the caller: an iP or an MFPC feeds the measured output and the
*applied* (saturated) input (:meth:`LoopEstimators.update_from`); HEOL feeds deviations from
its flat reference, ``y - y*`` and ``u - u*`` (:meth:`LoopEstimators.update`).

Examples
--------
>>> import numpy as np
>>> import mfpc_casadi as mc
>>> from mfpc_casadi import plants
>>> from mfpc_casadi.controllers.model_free import UltraLocalLoop, LoopEstimators
>>> setup = mc.ControlSetup(plants.two_tanks(), 0.1, 0.1, np.array([3.0, 3.0]), np.array([0.9]),
...                         np.array([0.0]), np.array([np.inf]), lambda t: np.full((np.size(t), 1), 3.0))
>>> loops = LoopEstimators([UltraLocalLoop("h2", "u", alpha=1.0, window=1.0)])
>>> loops.reset(setup)
>>> loops.output_indices, loops.input_indices
((0,), (0,))
>>> for k in range(11):                    # a steady level h2 = 3 under u = 0.9
...     F = loops.update(k, [3.0], [0.9])
>>> round(F[0], 12)                        # dy/dt = 0 = F + 1.0 * 0.9
-0.9
"""

from __future__ import annotations

import functools
import math
import warnings
import weakref
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from mfpc_casadi.controllers.base import (BatchController, BatchError, Controller, ControllerError,
                                          ControlSetup, Observation, loop_indices)
from mfpc_casadi.core import signals
from mfpc_casadi.core.checks import check_alpha, check_order, positive
from mfpc_casadi.flatness.trajectories import as_reference
from mfpc_casadi.model_free.estimation import AlgebraicEstimator, BatchAlgebraicEstimator, EstimatorError
from mfpc_casadi.model_free.stability import UnstableLoopWarning, check_loop, warn_if_unstable

#: Start-up policies of a loop's estimator (the glossary's ``startup``).
STARTUP_POLICIES = ("wait", "steady")


@dataclass(frozen=True)
class UltraLocalLoop:
    """One model-free loop: ``output`` driven by ``input`` through ``dy/dt = F + alpha u``
    (``order=1``) or ``d2y/dt2 = F + alpha u`` (``order=2``).

    Parameters
    ----------
    output : str
        Measured output name (one of the model's ``output_names``).
    input : str
        Input name (one of the model's ``input_names``).
    alpha : float
        The ultra-local model's ``alpha`` (output units per time unit**order per input unit),
        non-zero; its sign is the loop's sign.
    window : float
        Estimator window ``T`` in the plant's time unit, a whole multiple (>= 2, >= 3 for order 2)
        of the sample time.
    startup : {"wait", "steady"}
        ``"wait"``: no estimate until the window is full (the controller holds ``u0``);
        ``"steady"``: the window is pre-filled with the first sample and ``u0``, as if the plant
        had been at rest before the run (an estimate from the first sample on; see
        :class:`~mfpc_casadi.model_free.estimation.AlgebraicEstimator`).
    order : {1, 2}
        Order of the ultra-local model: 1 (the paper's), or 2 for an output whose relative degree
        in the input is 2 (:meth:`~mfpc_casadi.core.plant.Plant.input_gain` tells), with a derivative
        term fed by the estimator's ``dy/dt``. Default: 1.
    """

    output: str
    input: str
    alpha: float
    window: float
    startup: str = "wait"
    order: int = 1

    def __post_init__(self):
        check_loop_settings(self)


def check_loop_settings(loop) -> None:
    """Validate the model-free settings of a loop; a :class:`ControllerError` naming the bad value.

    Parameters
    ----------
    loop : UltraLocalLoop
        Or any object with ``output``, ``input``, ``alpha``, ``window`` and ``startup``.
    """
    name = f"loop {loop.output}<-{loop.input}"
    if not (isinstance(loop.output, str) and isinstance(loop.input, str)):
        raise ControllerError(f"{name}: output and input must be names (str)")
    check_alpha(loop.alpha, name, ControllerError)
    positive(f"{name}: window", loop.window, ControllerError)
    if loop.startup not in STARTUP_POLICIES:
        raise ControllerError(f"{name}: unknown startup {loop.startup!r}; use one of {STARTUP_POLICIES}")
    check_order(getattr(loop, "order", 1), name, ControllerError)


def ip_law(F, gain, error, alpha, slope=None, derivative_gain=None, error_rate=None):
    """The iP move ``u = -(F - dy*/dt + K e) / alpha`` (``slope`` is ``dy*/dt``; None: 0), and the
    iPD move ``u = -(F - d2y*/dt2 + K_P e + K_D de/dt) / alpha`` with ``derivative_gain``.

    The one formula of the model-free moves: the iP's and iPD's, the MFPC's first optimal move
    (``F`` frozen at its estimate) and HEOL's correction (on the homeostat). Scalars, per-loop
    arrays or arrays with a leading batch axis.

    Parameters
    ----------
    F : float or numpy.ndarray
        The estimate of ``F`` in ``dy/dt = F + alpha u``.
    gain : float or numpy.ndarray
        ``K``, the closed-loop rate.
    error : float or numpy.ndarray
        ``e = y - y*``.
    alpha : float or numpy.ndarray
        The ultra-local model's ``alpha``.
    slope : float or numpy.ndarray, optional
        The reference's derivative of the model's order, fed forward: ``dy*/dt`` (order 1),
        ``d2y*/dt2`` (order 2).
    derivative_gain : float or numpy.ndarray, optional
        ``K_D`` of an order-2 loop (0 for the order-1 loops of a mixed array); None: an iP.
    error_rate : float or numpy.ndarray, optional
        ``de/dt = dy_est/dt - dy*/dt`` (with ``derivative_gain``).

    Examples
    --------
    >>> ip_law(0.5, 2.0, 0.25, 5.0)          # -(0.5 + 2 * 0.25) / 5
    -0.2
    >>> ip_law(0.5, 2.0, 0.25, 5.0, derivative_gain=4.0, error_rate=0.5)   # -(0.5 + 0.5 + 4 * 0.5) / 5
    -0.6
    """
    a = F if slope is None else F - slope
    if derivative_gain is None:
        return -(a + gain * error) / alpha
    return -(a + gain * error + derivative_gain * error_rate) / alpha


@functools.lru_cache(maxsize=1024)
def _cached_verdict(loop: str, alpha, gain, window, sample_time, control_period, alpha_true, options: tuple):
    return check_loop(loop, alpha, gain, window, sample_time, control_period, alpha_true, **dict(options))


def _loop_verdict(loop: str, alpha, gain, window, sample_time, control_period, alpha_true, options: dict):
    """:func:`~mfpc_casadi.model_free.stability.check_loop`, remembered: a pure function of its settings,
    computed once for the many identical controllers of a study."""
    try:
        return _cached_verdict(loop, alpha, gain, window, sample_time, control_period, alpha_true,
                               tuple(sorted(options.items())))
    except TypeError:  # an unhashable setting: compute it
        return check_loop(loop, alpha, gain, window, sample_time, control_period, alpha_true, **options)


#: Plant.input_gain at the runs' initial points, per model (pure; many runs share their start).
_INPUT_GAINS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()
_NO_GAIN = object()


def _input_gain(model, output: str, input_name: str, x0, u0):
    """``model.input_gain(output, input_name, x0, u0)``, remembered; ``_NO_GAIN`` where the model
    cannot be evaluated."""
    key = (output, input_name, np.asarray(x0, dtype=float).tobytes(), np.asarray(u0, dtype=float).tobytes(),
           model.param_vector().tobytes())
    known = _INPUT_GAINS.setdefault(model, {})
    if key not in known:
        try:
            known[key] = model.input_gain(output, input_name, x0, u0)
        except (ValueError, RuntimeError):  # the model cannot be evaluated there: nothing to compare
            known[key] = _NO_GAIN
    return known[key]


class LoopEstimators:
    """The estimators of a set of model-free loops, fed every sample.

    Parameters
    ----------
    loops : sequence
        :class:`UltraLocalLoop` objects, or any objects with the same attributes (``output``,
        ``input``, ``alpha``, ``window``, ``startup``), e.g. an iP's or an MFPC's loop settings.

    Attributes
    ----------
    estimates : tuple of (float or None)
        Latest ``F`` estimate per loop, ``None`` until that loop's window is full.
    rates : tuple of (float or None)
        Latest ``dy/dt`` estimate per order-2 loop (``None`` for order 1 and until the window is full).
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
                ests.append(AlgebraicEstimator(loop.alpha, loop.window, self.sample_time, startup=loop.startup,
                                               order=getattr(loop, "order", 1)))
            except EstimatorError as err:
                raise ControllerError(f"loop {loop.output}<-{loop.input}: {err}") from err
        self.estimators: tuple[AlgebraicEstimator, ...] = tuple(ests)
        self.estimates: tuple[float | None, ...] = (None,) * len(self.loops)
        self.rates: tuple[float | None, ...] = (None,) * len(self.loops)
        self._second_order = any(est.order == 2 for est in ests)
        self._k: int | None = None
        # the signals' names, once (a run logs them at every sample)
        self._f_names = [signals.F_estimate(lp.output) for lp in self.loops]
        self._missing_names = [signals.missing(lp.output) for lp in self.loops]
        self._rate_names = [(n, signals.estimate_rate(lp.output)) for n, (lp, est) in enumerate(zip(self.loops, ests))
                            if est.order == 2]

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
            raise ControllerError("LoopEstimators.update called before reset(setup)")
        y_values = np.asarray(y_values, dtype=float).reshape(-1)
        u_values = np.asarray(u_values, dtype=float).reshape(-1)
        if y_values.size != len(self.loops) or u_values.size != len(self.loops):
            raise ControllerError(f"update needs one y and one u per loop ({len(self.loops)}), "
                                  f"got {y_values.size} and {u_values.size}")
        return self._feed(k, y_values.tolist(), u_values.tolist())

    def _feed(self, k: int, y_values: list, u_values: list) -> tuple[float | None, ...]:
        """:meth:`update` with one Python float per loop (checked by the caller)."""
        if self._k is None:
            if k != 0:
                raise ControllerError(f"the first update must be at sample 0, got k = {k}")
        elif k != self._k + 1:
            raise ControllerError(f"update at every sample: got k = {k} after k = {self._k}")
        self._k = k
        self.estimates = tuple([est.update(y, u) for est, y, u in zip(self.estimators, y_values, u_values)])
        if self._second_order:
            self.rates = tuple(est.last_ydot for est in self.estimators)
        return self.estimates

    def update_from(self, obs: Observation) -> tuple[float | None, ...]:
        """Feed the measured outputs and the *applied* inputs of ``obs`` (iP, MFPC).

        Parameters
        ----------
        obs : Observation
            The sample (after :meth:`~mfpc_casadi.controllers.base.Controller.screen`).
        """
        if self.sample_time is None:
            raise ControllerError("LoopEstimators.update_from called before reset(setup)")
        y, u = obs.y.tolist(), obs.u_applied.tolist()
        return self._feed(obs.k, [y[i] for i in self._y_take], [u[j] for j in self._u_take])

    @property
    def ready(self) -> bool:
        """Whether every loop has an estimate."""
        return None not in self.estimates

    @property
    def missing_samples(self) -> tuple[int, ...]:
        """Per loop, how many NaN samples its estimator skipped."""
        return tuple(est.missing_samples for est in self.estimators)

    def signals(self) -> dict[str, float]:
        """``{"<output>_F_est": estimate or NaN, "<output>_missing": NaN samples so far}``
        (:func:`~mfpc_casadi.core.signals.F_estimate`, :func:`~mfpc_casadi.core.signals.missing`), and
        ``"<output>_ydot_est"`` for order-2 loops (:func:`~mfpc_casadi.core.signals.estimate_rate`), for
        a controller's ``signals`` (so a run's result counts the skipped measurements)."""
        out = {name: (np.nan if e is None else e) for name, e in zip(self._f_names, self.estimates)}
        for name, est in zip(self._missing_names, self.estimators):
            out[name] = float(est.missing_samples)
        for n, name in self._rate_names:
            v = self.rates[n]
            out[name] = np.nan if v is None else v
        return out


class ModelFreeController(Controller):
    """Base of the model-free controllers fed with measured outputs and applied inputs (iP, MFPC).

    Subclasses set ``loop_type`` (their loop dataclass, with a ``gain`` attribute), may override
    ``_stability_options``, call ``_reset_loops`` from ``_reset``,
    ``self._mf.update_from(obs)`` at every ``step`` and ``_targets`` for ``y*`` and ``dy*/dt``.

    Parameters
    ----------
    loops : sequence of ``loop_type``
        One loop per output/input pair.
    references : mapping, optional
        ``{output: Reference}`` (:class:`~mfpc_casadi.flatness.trajectories.Reference`, e.g.
        :func:`~mfpc_casadi.flatness.trajectories.setpoint_reference`; a number is a constant) for loops
        tracking a smooth reference ``y*(t)``, with ``dy*/dt`` from ``derivatives(t, 1)``. Other
        loops track the scenario's set-point with ``dy*/dt = 0``.
    check_stability : bool
        Warn (:class:`~mfpc_casadi.model_free.stability.UnstableLoopWarning`) at ``reset`` when a loop is
        predicted unstable on its ultra-local model with the run's periods.
    alpha_true : mapping, optional
        ``{output: true high-frequency gain}`` for that check, where it is known (e.g. an
        experiment on a known plant); default: the loop's own ``alpha`` (no gain error).
    """

    loop_type: type = UltraLocalLoop

    def __init__(self, loops: Sequence, references=None, check_stability: bool = True, alpha_true=None) -> None:
        super().__init__()
        self.loops = tuple(loops)
        for lp in self.loops:
            if not isinstance(lp, self.loop_type):
                raise ControllerError(f"{type(self).__name__} loops must be {self.loop_type.__name__}, got {lp!r}")
        self._mf = LoopEstimators(self.loops)
        self.references = self._checked_references(references)
        # (loop position, reference) of the loops that track a reference
        self._tracked = [(n, self.references[lp.output]) for n, lp in enumerate(self.loops)
                         if lp.output in self.references]
        self._ref_names = [signals.reference(lp.output) for lp in self.loops]
        self.check_stability = check_stability
        self.alpha_true = dict(alpha_true or {})
        self._second_order = any(lp.order == 2 for lp in self.loops)
        self._order2 = np.array([lp.order == 2 for lp in self.loops])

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

    def _second_order_terms(self, obs: Observation, ref: np.ndarray, dref: np.ndarray
                            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per loop, the law's reference feedforward ``y*^(order)``, derivative gain and rate
        error: ``(d2y*/dt2, K_D, dy_est/dt - dy*/dt)`` on order-2 loops, ``(dy*/dt, 0, 0)`` on
        order-1 ones (whose law is then the iP's, :func:`~mfpc_casadi.controllers.model_free.ip_law`)."""
        feedforward = dref.copy()
        rate_error = np.zeros(len(self.loops))
        rates = self._mf.rates
        for n, reference in self._tracked:
            if self._order2[n]:
                feedforward[n] = float(reference.derivatives(obs.t, 2)[2])
        for n in np.flatnonzero(self._order2):  # a set-point's dy*/dt is 0, so is its d2y*/dt2
            rate_error[n] = rates[n] - dref[n]
        return feedforward, self._derivative_gain, rate_error

    def _first_order_moves(self, obs: Observation, F: Sequence[float], gains: Sequence[float], slope: float | None):
        """The input after :func:`~mfpc_casadi.controllers.model_free.ip_law` on every loop, all of order 1
        and tracking the scenario's set-point, with Python floats (the same arithmetic as the law on
        arrays); ``<y>_ref`` logged. None for a missing measurement (hold rather than act on NaN).

        Parameters
        ----------
        obs : Observation
            The (screened) sample.
        F : sequence of float
            Per loop, the ``F`` the move uses (an estimate, or the MFPC's frozen one).
        gains : sequence of float
            Per loop, ``K``.
        slope : float or None
            The set-point's derivative fed forward (``0.0``, or None for none: the same move).
        """
        y, setpoint = obs.y.tolist(), obs.setpoint.tolist()
        u = obs.u_applied.copy()
        refs = []
        for n, i, j, alpha in self._moves:
            sp = setpoint[i]
            e = y[i] - sp
            if not math.isfinite(e):
                return None
            u[j] = ip_law(F[n], gains[n], e, alpha, slope)
            refs.append(sp)
        for name, value in zip(self._ref_names, refs):
            self.signals[name] = value
        return u

    def _stability_options(self, loop) -> dict:
        """Keyword arguments of :func:`~mfpc_casadi.model_free.stability.check_loop` for one loop."""
        return {"update": "hold", **order_options(loop)}

    def stability(self, sample_time: float, control_period: float, alpha_true=None) -> list:
        """Per loop, the :class:`~mfpc_casadi.model_free.stability.LoopStability` verdict on the ultra-local model.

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
        return [_loop_verdict(f"{lp.output}<-{lp.input}", lp.alpha, lp.gain, lp.window, sample_time, control_period,
                              alpha_true.get(lp.output), self._stability_options(lp)) for lp in self.loops]

    def _reset_loops(self, setup: ControlSetup) -> None:
        """Resolve the loops, check each has a set-point or a reference and warn when one is
        predicted unstable."""
        self._mf.reset(setup)
        self._u_idx = list(self._mf.input_indices)
        self._y_idx = list(self._mf.output_indices)
        self._alpha = np.array([lp.alpha for lp in self.loops], dtype=float)
        self._gain = np.array([lp.gain for lp in self.loops], dtype=float)
        self._derivative_gain = np.array([getattr(lp, "derivative_gain", None) or 0.0 for lp in self.loops],
                                         dtype=float)
        # the per-loop settings of the first-order moves as Python floats: the same IEEE arithmetic
        # as numpy's on these tiny arrays, without its overhead (:meth:`_first_order_moves`)
        self._moves = list(zip(range(len(self.loops)), self._y_idx, self._u_idx, self._alpha.tolist()))
        self._gain_list = self._gain.tolist()
        self._plain = not self._tracked and not self._second_order  # the moves of _first_order_moves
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
        initial point (:meth:`~mfpc_casadi.core.plant.Plant.input_gain`): such a loop pushes the
        output the wrong way and runs away, whatever its gain."""
        for lp in self.loops:
            found = _input_gain(setup.model, lp.output, lp.input, setup.x0, setup.u0)
            if found is _NO_GAIN:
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


def order_options(loop) -> dict:
    """The order-2 keywords of :func:`~mfpc_casadi.model_free.stability.check_loop` for a loop (none for
    order 1, whose check is unchanged).

    Parameters
    ----------
    loop : UltraLocalLoop
        A loop with ``order`` and, for order 2, ``derivative_gain``.
    """
    if loop.order == 1:
        return {}
    return {"order": 2, "derivative_gain": loop.derivative_gain}


# ---------------------------------------------------------------------------------------- batches
def same_across_runs(controllers: Sequence, what: str, value) -> None:
    """A :class:`~mfpc_casadi.controllers.base.BatchError` unless ``value(c)`` is equal for every
    controller of a batch (a structural setting, e.g. the loops' pairing or windows).

    Parameters
    ----------
    controllers : sequence of Controller
        The batch's per-run controllers.
    what : str
        The setting, named in the error.
    value : callable
        ``value(controller)`` -> the setting.
    """
    first = value(controllers[0])
    for c in controllers[1:]:
        if value(c) != first:
            raise BatchError(f"the runs of a {controllers[0].name} batch must share their {what} "
                             f"({first!r} and {value(c)!r}); run such runs in separate simulate_batch calls")


class BatchLoopEstimators:
    """The model-free loops of ``B`` runs (their :class:`LoopEstimators`), fed together: one
    :class:`~mfpc_casadi.model_free.estimation.BatchAlgebraicEstimator` per loop.

    Parameters
    ----------
    loop_sets : sequence of LoopEstimators
        One per run, reset, with the same loops (pairing, windows, start-ups); ``alpha`` may differ.

    Attributes
    ----------
    ready : numpy.ndarray of bool, shape (B,)
        Rows where every loop has an estimate (:attr:`LoopEstimators.ready`).
    failures : dict of int to Exception
        Rows whose estimator raised at the last update (the first loop's error first).
    """

    def __init__(self, loop_sets: Sequence[LoopEstimators]):
        first = loop_sets[0]
        self.loops = first.loops
        self.output_indices, self.input_indices = first.output_indices, first.input_indices
        self._y_take, self._u_take = first._y_take, first._u_take
        self.estimators = tuple(BatchAlgebraicEstimator([ls.estimators[n] for ls in loop_sets])
                                for n in range(len(self.loops)))
        self._f_names = [signals.F_estimate(lp.output) for lp in self.loops]
        self._missing_names = [signals.missing(lp.output) for lp in self.loops]
        self.ready = np.all([est.has_estimate for est in self.estimators], axis=0)
        self.estimates = np.column_stack([est.last for est in self.estimators])
        self._second_order = first._second_order
        self.rates = self._rates()
        self.failures: dict[int, BaseException] = {}

    def _rates(self) -> np.ndarray:
        """``(B, n_loops)``: the order-2 loops' ``dy/dt`` estimates (NaN where none), 0 elsewhere."""
        B = self.estimates.shape[0]
        return np.column_stack([est.last_ydot if est.order == 2 else np.zeros(B) for est in self.estimators])

    def keep(self, rows: np.ndarray) -> None:
        """Keep only the rows ``rows`` (boolean mask).

        Parameters
        ----------
        rows : numpy.ndarray of bool
            One entry per current row.
        """
        for est in self.estimators:
            est.keep(rows)
        self.ready, self.estimates, self.rates = self.ready[rows], self.estimates[rows], self.rates[rows]

    def update(self, y_values: np.ndarray, u_values: np.ndarray) -> np.ndarray:
        """Feed one sample of every loop of every row; the estimates ``(B, n_loops)``, NaN where
        a loop has none (:meth:`LoopEstimators.update` on each row).

        Parameters
        ----------
        y_values : numpy.ndarray, shape (B, n_loops)
            Per loop, the signal playing ``y`` at ``t_k``.
        u_values : numpy.ndarray, shape (B, n_loops)
            Per loop, the signal playing ``u`` on ``[t_{k-1}, t_k)``.
        """
        F = [est.update(y_values[:, n], u_values[:, n]) for n, est in enumerate(self.estimators)]
        for est in self.estimators:  # in loop order: a row's first failing loop is the error it raises
            for b, err in est.failures.items():
                self.failures.setdefault(b, err)
            est.failures = {}
        self.estimates = F[0][:, None] if len(F) == 1 else np.column_stack(F)
        if len(F) == 1:
            self.ready = self.estimators[0].has_estimate
        else:
            self.ready = np.all([est.has_estimate for est in self.estimators], axis=0)
        if self._second_order:
            self.rates = self._rates()
        return self.estimates

    def update_from(self, obs: Observation) -> np.ndarray:
        """Feed the measured outputs and the *applied* inputs of ``obs`` (iP, MFPC).

        Parameters
        ----------
        obs : Observation
            The sample (screened).
        """
        return self.update(obs.y[:, self._y_take], obs.u_applied[:, self._u_take])

    def signals(self) -> dict[str, np.ndarray]:
        """The rows' :meth:`LoopEstimators.signals`: estimates (NaN where none) and missing counts."""
        out = {name: self.estimates[:, n] for n, name in enumerate(self._f_names)}
        for name, est in zip(self._missing_names, self.estimators):
            out[name] = est.missing_samples.astype(float)
        if self._second_order:
            for n, (lp, est) in enumerate(zip(self.loops, self.estimators)):
                if est.order == 2:
                    out[signals.estimate_rate(lp.output)] = self.rates[:, n]
        return out


#: Samples of a reference evaluated at a time, for every distinct reference of a batch.
REFERENCE_CHUNK = 512


class BatchReferences:
    """``y*`` and ``dy*/dt`` of one loop's references over the rows of a batch, evaluated in chunks
    of samples (one ``derivatives(t, 1)`` call per distinct reference and chunk).

    Parameters
    ----------
    references : sequence of Reference
        Per row, the loop's reference.
    sample_time : float
        ``Ts``: the sample ``k`` is at ``t = k Ts``.
    order : int
        Highest derivative evaluated (2 for an order-2 loop's ``d2y*/dt2``). Default: 1.
    """

    def __init__(self, references: Sequence, sample_time: float, order: int = 1):
        distinct, ids = [], []
        index: dict = {}
        for ref in references:
            try:
                key = ("value", ref, type(ref))
                hash(key)
            except TypeError:
                key = ("id", id(ref))
            if key not in index:
                index[key] = len(distinct)
                distinct.append(ref)
            ids.append(index[key])
        self._distinct, self._row_ref = distinct, np.array(ids)
        self._ts = float(sample_time)
        self._order = int(order)
        self._k0, self._values = 0, None

    def keep(self, rows: np.ndarray) -> None:
        """Keep only the rows ``rows`` (boolean mask).

        Parameters
        ----------
        rows : numpy.ndarray of bool
            One entry per current row.
        """
        self._row_ref = self._row_ref[rows]

    def at(self, k: int) -> tuple:
        """``(y*, dy*/dt)`` per row at sample ``k`` (and ``d2y*/dt2`` with ``order=2``).

        Parameters
        ----------
        k : int
            The sample index.
        """
        if self._values is None or not 0 <= k - self._k0 < REFERENCE_CHUNK:
            t = (k + np.arange(REFERENCE_CHUNK)) * self._ts
            values = np.empty((self._order + 1, len(self._distinct), REFERENCE_CHUNK))
            for r, ref in enumerate(self._distinct):
                values[:, r] = ref.derivatives(t, self._order)[:self._order + 1]
            self._k0, self._values = k, values
        i = k - self._k0
        if len(self._distinct) == 1:
            return tuple(self._values[:, 0, i])
        return tuple(self._values[:, self._row_ref, i])


class BatchModelFreeController(BatchController):
    """The shared batch machinery of iP and MFPC (:class:`ModelFreeController` over ``B`` rows):
    their loops' estimators, ``alpha`` and gains per row, and the loops' targets.

    Parameters
    ----------
    controllers : sequence of ModelFreeController
        The per-run controllers, reset, with the same loop structure and tracked outputs.
    """

    _rows = ("_alpha", "_gain", "_derivative_gain")
    _parts = ("_mf",)

    def __init__(self, controllers: Sequence[ModelFreeController]):
        super().__init__(controllers)
        first = controllers[0]
        same_across_runs(controllers, "loops (pairs, windows, start-ups)",
                         lambda c: [(lp.output, lp.input, lp.window, lp.startup) for lp in c.loops])
        same_across_runs(controllers, "tracked outputs", lambda c: [n for n, _ in c._tracked])
        self._mf = BatchLoopEstimators([c._mf for c in controllers])
        self._y_idx, self._u_idx = first._y_idx, first._u_idx
        self._alpha = np.array([c._alpha for c in controllers])
        self._gain = np.array([c._gain for c in controllers])
        self._derivative_gain = np.array([c._derivative_gain for c in controllers])
        self._second_order, self._order2 = first._second_order, first._order2
        self._ref_names = first._ref_names
        ts = float(first.setup.sample_time)
        self._tracked = [(n, BatchReferences([dict(c._tracked)[n] for c in controllers], ts,
                                             order=2 if first._order2[n] else 1))
                         for n, _ in first._tracked]
        self._parts = self._parts + tuple(f"_ref{n}" for n, _ in self._tracked)
        for n, refs in self._tracked:
            setattr(self, f"_ref{n}", refs)
        self._n_loops = len(first.loops)

    def _targets(self, obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        """Per row and loop, ``y*`` and ``dy*/dt`` (``ModelFreeController._targets``)."""
        ref = obs.setpoint[:, self._y_idx].astype(float)
        dref = np.zeros((ref.shape[0], self._n_loops))
        for n, refs in self._tracked:
            ref[:, n], dref[:, n] = refs.at(obs.k)[:2]
        return ref, dref

    def _second_order_terms(self, obs: Observation, ref: np.ndarray, dref: np.ndarray):
        """Per row and loop, :meth:`ModelFreeController._second_order_terms`: the feedforward
        ``y*^(order)``, ``K_D`` and ``dy_est/dt - dy*/dt`` (0 on order-1 loops)."""
        feedforward = dref.copy()
        for n, refs in self._tracked:
            if self._order2[n]:
                feedforward[:, n] = refs.at(obs.k)[2]
        rate_error = np.where(self._order2, self._mf.rates - dref, 0.0)
        return feedforward, self._derivative_gain, rate_error

    def _log_references(self, sp: np.ndarray, rows: np.ndarray) -> None:
        """``<y>_ref`` of the rows ``rows`` that moved (the others record none at this step)."""
        for n, name in enumerate(self._ref_names):
            self.signals[name] = sp[:, n]
            self.signal_rows[name] = rows
