"""Smooth references for flatness-based control: Bézier rest-to-rest transitions and nominal inputs.

A rest-to-rest transition of smoothness ``s`` from ``y0`` at ``t0`` to ``y1`` at ``t1`` is
``y0 + (y1 - y0) phi_s(tau)``, ``tau = (t - t0) / (t1 - t0)``, where ``phi_s`` is the Bézier curve
of degree ``2 s + 1`` whose first and last ``s + 1`` control points are 0 and 1:

``phi_s(tau) = tau^(s+1) sum_{k=0}^{s} C(s+k, k) (1 - tau)^k``

(``s = 2``: ``10 tau^3 - 15 tau^4 + 6 tau^5``). Its first ``s`` derivatives vanish at both ends,
so the reference is ``C^s`` and a flat map needing derivatives up to the relative degree ``r``
gives a nominal input that starts and ends at rest when ``s >= r``.

A reference is any object of the :class:`Reference` protocol: ``derivatives(t, order) ->
[y, y', ..., y^(order)]`` (analytic, any order, scalars or arrays of ``t``) and ``smoothness``
(how many derivatives are continuous). The classes here are references; so is a user's class
with these two members. :class:`~mfpc_casadi.controllers.ip.IntelligentP`,
:class:`~mfpc_casadi.controllers.mfpc.MFPC` and :class:`~mfpc_casadi.controllers.heol.HEOL` take
``references={output: Reference}`` (a number is a constant reference). Time is in the plant's unit.
"""

from __future__ import annotations

import math
import numbers
import warnings
from dataclasses import dataclass, field
from typing import Mapping, Protocol, runtime_checkable

import numpy as np


class TrajectoryError(ValueError):
    """A reference setting is not usable (reason in the message)."""


class InputBoundsWarning(UserWarning):
    """A nominal input computed from the flat maps leaves the plant's input bounds."""


@runtime_checkable
class Reference(Protocol):
    """A smooth reference trajectory ``y*(t)`` with analytic derivatives (a typing protocol).

    Any object with these two members is one (``isinstance(obj, Reference)`` checks them):
    :class:`BezierTransition`, :class:`PiecewiseReference` (what :func:`setpoint_reference`
    returns), :class:`ConstantReference`, or a class of your own.

    Parameters
    ----------
    smoothness : float
        How many derivatives of ``y*`` are continuous (``math.inf`` for a smooth one). HEOL needs
        at least the flat output's relative degree; iP and MFPC use ``y*`` and ``dy*/dt``.

    Examples
    --------
    >>> import math
    >>> class Ramp:
    ...     smoothness = math.inf
    ...     def derivatives(self, t, order):
    ...         return [0.3 * t, 0.3 + 0 * t] + [0 * t] * (order - 1)
    >>> isinstance(Ramp(), Reference), isinstance(setpoint_reference(3.0, transition=1.0), Reference)
    (True, True)
    """

    smoothness: float

    def derivatives(self, t, order: int) -> list:
        """``[y*(t), dy*/dt(t), ..., d^order y*/dt^order(t)]``: floats for a scalar ``t``, arrays for an array."""
        ...


def as_reference(value, owner: str = "reference", error: type[ValueError] = None) -> Reference:
    """``value`` as a :class:`Reference`: a reference as it is, a number as a :class:`ConstantReference`.

    Parameters
    ----------
    value : Reference or float
        The reference, or a constant.
    owner : str
        What the reference is for, named in the error (e.g. ``"the reference of 'h2'"``).
    error : type, optional
        The ``ValueError`` subclass raised for anything else (default :class:`TrajectoryError`).

    Examples
    --------
    >>> as_reference(3.0)
    ConstantReference(value=3.0, smoothness=inf)
    """
    if isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_)):
        v = float(value)
        if not math.isfinite(v):
            raise (error or TrajectoryError)(f"{owner} must be finite, got {value!r}")
        return ConstantReference(v)
    if isinstance(value, Reference):
        s = value.smoothness
        if isinstance(s, numbers.Real) and not isinstance(s, (bool, np.bool_)) and s >= 0:
            return value
        raise (error or TrajectoryError)(f"{owner}: smoothness must be a number >= 0 (or inf), got {s!r}")
    raise (error or TrajectoryError)(
        f"{owner} must be a Reference (an object with derivatives(t, order) and smoothness, e.g. "
        f"setpoint_reference(...)) or a number, got {value!r}")


def bezier_coefficients(smoothness: int) -> np.ndarray:
    """Monomial coefficients (lowest degree first) of ``phi_s``, exact integers as floats.

    Parameters
    ----------
    smoothness : int
        ``s >= 0``.

    Examples
    --------
    >>> bezier_coefficients(2).tolist()
    [0.0, 0.0, 0.0, 10.0, -15.0, 6.0]
    """
    s = _check_smoothness(smoothness)
    coef = np.zeros(2 * s + 2, dtype=object)
    for k in range(s + 1):
        # tau^(s+1) C(s+k, k) (1 - tau)^k, expanded binomially (integers: exact).
        for j in range(k + 1):
            coef[s + 1 + j] += math.comb(s + k, k) * math.comb(k, j) * (-1) ** j
    return coef.astype(float)


def _check_smoothness(smoothness) -> int:
    if isinstance(smoothness, bool) or not isinstance(smoothness, (int, np.integer)) or smoothness < 0:
        raise TrajectoryError(f"smoothness must be a whole number >= 0, got {smoothness!r}")
    return int(smoothness)


def _check_order(order) -> int:
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or order < 0:
        raise TrajectoryError(f"derivative order must be a whole number >= 0, got {order!r}")
    return int(order)


def _shape_like(t, values: np.ndarray):
    return float(values) if np.ndim(t) == 0 else values


@dataclass(frozen=True)
class BezierTransition:
    """Rest-to-rest transition from ``y0`` at ``t0`` to ``y1`` at ``t1`` (constant outside).

    Parameters
    ----------
    y0, y1 : float
        Start and end values.
    t0, t1 : float
        Start and end times (``t1 > t0``), in the plant's time unit.
    smoothness : int
        ``s``: derivatives 1..s vanish at both ends; the curve has degree ``2 s + 1``.
    """

    y0: float
    y1: float
    t0: float
    t1: float
    smoothness: int = 2
    _coef: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        for name in ("y0", "y1", "t0", "t1"):
            if not math.isfinite(float(getattr(self, name))):
                raise TrajectoryError(f"{name} must be finite, got {getattr(self, name)}")
        if not float(self.t1) > float(self.t0):
            raise TrajectoryError(f"a transition needs t1 > t0, got t0 = {self.t0}, t1 = {self.t1}")
        object.__setattr__(self, "_coef", bezier_coefficients(self.smoothness))

    @property
    def degree(self) -> int:
        """Polynomial degree ``2 s + 1``."""
        return 2 * self.smoothness + 1

    def __call__(self, t, order: int = 0):
        """The ``order``-th time derivative at ``t`` (scalar or array)."""
        order = _check_order(order)
        tt = np.asarray(t, dtype=float)
        duration = float(self.t1) - float(self.t0)
        tau = np.clip((tt - float(self.t0)) / duration, 0.0, 1.0)
        coef = np.polynomial.polynomial.polyder(self._coef, order) if order else self._coef
        value = np.polynomial.polynomial.polyval(tau, coef) * (float(self.y1) - float(self.y0)) / duration**order
        if order == 0:
            value = float(self.y0) + value
        else:
            # Constant outside [t0, t1]: every derivative vanishes there.
            value = np.where((tt < float(self.t0)) | (tt > float(self.t1)), 0.0, value)
        return _shape_like(t, np.asarray(value, dtype=float))

    def derivatives(self, t, order: int) -> list:
        """``[y(t), y'(t), ..., y^(order)(t)]`` (the :class:`Reference` protocol)."""
        return [self(t, j) for j in range(_check_order(order) + 1)]


def bezier_transition(y0: float, y1: float, t0: float, t1: float, smoothness: int = 2) -> BezierTransition:
    """A rest-to-rest Bézier transition (see :class:`BezierTransition`).

    Parameters
    ----------
    y0 : float
        Start value.
    y1 : float
        End value.
    t0 : float
        Start time.
    t1 : float
        End time (``t1 > t0``).
    smoothness : int
        ``s``: derivatives 1..s vanish at both ends.

    Examples
    --------
    >>> ref = bezier_transition(3.0, 5.0, 100.0, 150.0, smoothness=2)
    >>> ref(125.0), ref(100.0, order=1), ref(200.0)
    (4.0, 0.0, 5.0)
    """
    return BezierTransition(float(y0), float(y1), float(t0), float(t1), _check_smoothness(smoothness))


@dataclass(frozen=True)
class ConstantReference:
    """A constant reference (infinitely smooth).

    Parameters
    ----------
    value : float
        ``y*``.
    smoothness : float
        ``inf``.
    """

    value: float
    smoothness: float = math.inf

    def __call__(self, t, order: int = 0):
        """The ``order``-th time derivative at ``t`` (``value``, then zeros)."""
        order = _check_order(order)
        return _shape_like(t, np.full(np.shape(t), float(self.value) if order == 0 else 0.0))

    def derivatives(self, t, order: int) -> list:
        """``[y(t), 0, ..., 0]`` (the :class:`Reference` protocol)."""
        return [self(t, j) for j in range(_check_order(order) + 1)]


@dataclass(frozen=True)
class PiecewiseReference:
    """``initial`` plus a sum of transitions (each contributing its ``y1 - y0``).

    Overlapping transitions superpose, so the reference stays as smooth as its least smooth
    transition and ends at ``initial + sum(y1 - y0)``.

    Parameters
    ----------
    initial : float
        Value before the first transition.
    transitions : tuple of BezierTransition
        The step changes, smoothed.
    """

    initial: float
    transitions: tuple = ()

    @property
    def smoothness(self) -> float:
        """The least smoothness of its transitions (``inf`` without any)."""
        return min((tr.smoothness for tr in self.transitions), default=math.inf)

    @property
    def end_time(self) -> float:
        """When the last transition ends (``-inf`` without any): constant afterwards."""
        return max((tr.t1 for tr in self.transitions), default=-math.inf)

    def __call__(self, t, order: int = 0):
        """The ``order``-th time derivative at ``t`` (scalar or array)."""
        order = _check_order(order)
        total = np.full(np.shape(t), float(self.initial) if order == 0 else 0.0)
        for tr in self.transitions:
            total = total + tr(t, order) - (tr.y0 if order == 0 else 0.0)
        return _shape_like(t, np.asarray(total, dtype=float))

    def derivatives(self, t, order: int) -> list:
        """``[y(t), y'(t), ..., y^(order)(t)]`` (the :class:`Reference` protocol)."""
        return [self(t, j) for j in range(_check_order(order) + 1)]

    def with_step(self, time: float, value: float, transition: float, smoothness: int = 2) -> "PiecewiseReference":
        """This reference with one more transition, starting at ``time``, to the final ``value``.

        Parameters
        ----------
        time : float
            When the transition starts.
        value : float
            The value the reference ends at.
        transition : float
            The transition's length (> 0).
        smoothness : int
            ``s`` of the transition.
        """
        start = self.initial + sum(tr.y1 - tr.y0 for tr in self.transitions)
        return PiecewiseReference(self.initial, self.transitions + (
            bezier_transition(start, value, time, time + transition, smoothness),))


def setpoint_reference(changes, transition: float, smoothness: int = 2) -> PiecewiseReference:
    """A smooth reference through a set-point schedule: a Bézier transition of length ``transition``
    starting at each step change.

    Parameters
    ----------
    changes : sequence of (time, value), or a constant
        The schedule as :func:`~mfpc_casadi.core.scenario.piecewise_constant` takes it (the first
        value holds from the start); e.g. ``plants.TWO_TANKS_SCHEDULE``.
    transition : float
        Length of each transition, in the plant's time unit (> 0); HEOL's ``transition``.
    smoothness : int
        ``s`` of each transition (choose ``s >=`` the output's relative degree).

    Examples
    --------
    >>> ref = setpoint_reference([(0.0, 3.0), (100.0, 5.0)], transition=20.0)
    >>> ref(50.0), ref(110.0), ref(130.0)
    (3.0, 4.0, 5.0)
    """
    if isinstance(changes, (int, float, np.integer, np.floating)):
        changes = [(0.0, float(changes))]
    pairs = [(float(t), float(v)) for t, v in changes]
    if not pairs:
        raise TrajectoryError("a set-point schedule needs at least one (time, value) pair")
    if not (math.isfinite(transition) and transition > 0):
        raise TrajectoryError(f"transition must be a positive duration, got {transition}")
    times = [t for t, _ in pairs]
    if any(b <= a for a, b in zip(times, times[1:])):
        raise TrajectoryError(f"schedule times must increase strictly, got {times}")
    ref = PiecewiseReference(pairs[0][1])
    for t, v in pairs[1:]:
        ref = ref.with_step(t, v, transition, smoothness)
    return ref


@dataclass(frozen=True)
class NominalTrajectory:
    """A flat reference and what the model says it needs, on a time grid.

    Parameters
    ----------
    t : numpy.ndarray
        Times.
    outputs : dict
        ``{output: [y*, y*', ..., y*^(r)]}`` (arrays).
    states : dict
        ``x*(t)`` by name, from the flat maps.
    inputs : dict
        ``u*(t)`` by name, from the flat maps.
    alpha : dict
        Homeostat coefficient of each output along the reference.
    residual : float
        Largest relative residual of the flat maps substituted back.
    """

    t: np.ndarray
    outputs: dict
    states: dict
    inputs: dict
    alpha: dict
    residual: float


def nominal_trajectory(flat, references: Mapping, t, guess=None, check_bounds: bool = True) -> NominalTrajectory:
    """Nominal states ``x*``, inputs ``u*`` and homeostat ``alpha`` along flat references.

    Parameters
    ----------
    flat : FlatSystem
        The flat outputs and their maps.
    references : mapping
        ``{output: Reference or number}`` (:class:`Reference`: e.g. :func:`bezier_transition`,
        :func:`setpoint_reference`).
    t : array
        Times.
    guess : mapping, optional
        Starting point of the flat maps' Newton solves (e.g. the initial state).
    check_bounds : bool
        Warn (:class:`InputBoundsWarning`) when ``u*`` leaves the plant's input bounds.

    Raises
    ------
    TrajectoryError
        A flat output without a reference, or a reference less smooth than the output's
        relative degree (``u*`` would jump).

    Examples
    --------
    >>> import numpy as np
    >>> import mfpc_casadi as mc
    >>> from mfpc_casadi import plants
    >>> flat = mc.FlatSystem(plants.two_tanks(), ["h2"])
    >>> ref = mc.flatness.setpoint_reference([(0, 3.0), (100, 5.0)], transition=50.0, smoothness=2)
    >>> nom = mc.flatness.nominal_trajectory(flat, {"h2": ref}, np.linspace(0, 200, 5), guess={"h1": 3.0})
    >>> round(float(nom.inputs["u"][-1]), 6)       # k2 sqrt(5)
    1.118034
    """
    t = np.atleast_1d(np.asarray(t, dtype=float))
    refs = _flat_references(flat, references)
    derivs = {o: [np.asarray(v, dtype=float) * np.ones_like(t) for v in refs[o].derivatives(t, flat.relative_degrees[o])]
              for o in flat.outputs}
    states, inputs = flat.states_inputs(derivs, guess=guess)
    alpha = flat.homeostat_alpha(states, inputs)
    alpha = {o: np.broadcast_to(np.asarray(a, dtype=float), t.shape).copy() for o, a in alpha.items()}
    if check_bounds:
        _warn_outside_bounds(flat.plant, inputs)
    return NominalTrajectory(t, derivs, states, inputs, alpha, float(flat.last_residual))


def _flat_references(flat, references: Mapping) -> dict:
    """One :class:`Reference` per flat output, each smooth enough for the output's relative degree."""
    unknown = [k for k in references if k not in flat.outputs]
    if unknown:
        raise TrajectoryError(f"references given for {unknown}, which are not flat outputs {list(flat.outputs)}")
    refs = {}
    for o in flat.outputs:
        if o not in references:
            raise TrajectoryError(f"no reference for flat output {o!r}")
        ref = as_reference(references[o], f"the reference of {o!r}")
        r, s = flat.relative_degrees[o], ref.smoothness
        if s < r:
            raise TrajectoryError(
                f"the reference of {o!r} has only {s} continuous derivative(s), but {o!r} has relative degree {r}: "
                f"the nominal input needs {o}^({r}) and would jump; use a reference of smoothness >= {r}"
            )
        refs[o] = ref
    return refs


def _warn_outside_bounds(plant, inputs: Mapping) -> None:
    """:class:`InputBoundsWarning` for each nominal input leaving the plant's bounds."""
    for name in plant.input_names:
        b = plant.bounds.get(name)
        if b is None:
            continue
        v = np.asarray(inputs[name])
        if np.any(v < b.lower) or np.any(v > b.upper):
            warnings.warn(
                f"nominal input {name!r} leaves its bounds [{b.lower:g}, {b.upper:g}] (range {v.min():.4g} .. "
                f"{v.max():.4g}): the reference asks more than the plant can do; slow the transitions",
                InputBoundsWarning, stacklevel=3,
            )


def nominal_inputs(flat, references: Mapping, t, guess=None, check_bounds: bool = True) -> dict:
    """``u*(t)`` by name (see :func:`nominal_trajectory`).

    Parameters
    ----------
    flat : FlatSystem
        The flat outputs and their maps.
    references : mapping
        ``{output: Reference or number}``.
    t : array
        Times.
    guess : mapping, optional
        Starting point of the flat maps' Newton solves.
    check_bounds : bool
        Warn (:class:`InputBoundsWarning`) when ``u*`` leaves the plant's input bounds.
    """
    return nominal_trajectory(flat, references, t, guess=guess, check_bounds=check_bounds).inputs


__all__ = [
    "Reference", "as_reference", "TrajectoryError", "InputBoundsWarning", "bezier_coefficients", "BezierTransition",
    "bezier_transition", "ConstantReference", "PiecewiseReference", "setpoint_reference", "NominalTrajectory", "nominal_trajectory",
    "nominal_inputs",
]
