"""The controller protocol shared by every controller, and helpers for loop pairing.

The simulation engine calls ``controller.reset(setup)`` once, then ``controller.step(obs)`` at
every measurement sample. ``step`` returns the new input vector, or ``None`` to keep the input
it returned last (a controller that updates only every control period returns ``None`` in
between; those calls are not timed). The engine saturates the input to the plant's bounds and
hands the input *actually applied* back in the next observation, so estimators and integrators
see the saturated value (anti-windup by construction).

A new controller subclasses :class:`Controller` and implements ``_reset`` and ``step``; see
:mod:`mfpc_casadi.controllers.pi` for a complete small example.

Batches. :func:`~mfpc_casadi.engine.batch.simulate_batch` runs ``B`` closed loops in one pass. A
controller class that can take part implements the classmethod ``batched(controllers)``, next to
its per-run code and sharing its maths: it takes the ``B`` per-run controllers (each reset for its
own run, so every check and warning of a run happens as in ``simulate``) and returns a
:class:`BatchController`, whose ``step`` takes an :class:`Observation` of the ``B`` runs (arrays
with a leading run axis) and updates all runs with numpy. A law written once over a leading run
axis (PI, ConstantInput) needs no second class: :class:`RowsController` stacks the runs' rows into
one instance of the controller's own class. :func:`batch_class` says whether a controller can (a subclass that overrides the per-run behaviour cannot: its batched version would not run the
override).
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass, replace
from typing import Callable, Mapping, Sequence

import numpy as np

from mfpc_casadi.core.checks import short_repr
from mfpc_casadi.core.glossary import RETIRED
from mfpc_casadi.core.limits import plausible_range, screen_measurements
from mfpc_casadi.core.plant import Plant
from mfpc_casadi.flatness.trajectories import as_reference


class ControllerError(ValueError):
    """A controller setting does not fit the plant or the scenario."""


class BatchError(ControllerError):
    """A controller cannot run in a batch (:func:`~mfpc_casadi.engine.batch.simulate_batch`)."""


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
    """What a controller sees at sample ``k``: of one run, or of the ``B`` runs of a batch (a
    :class:`BatchController`'s ``step``), whose arrays then have a leading run axis (row ``b``: run ``b``).

    Attributes
    ----------
    k : int
        Sample index; ``t = k * sample_time`` (the same for every run of a batch).
    t : float
        Time of the measurement.
    y : numpy.ndarray, shape (n_outputs,) or (B, n_outputs)
        Measured (noisy) outputs in ``model.output_names`` order; NaN for a missing sample.
    u_applied : numpy.ndarray, shape (n_inputs,) or (B, n_inputs)
        The input applied on ``[t - Ts, t)`` after saturation (``u0`` at ``k = 0``).
    setpoint : numpy.ndarray, shape (n_outputs,) or (B, n_outputs)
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
        self._plausible_lists = (self._plausible_y[0].tolist(), self._plausible_y[1].tolist())
        self.dropouts = np.zeros(len(idx), dtype=int)
        self._reset(setup)

    def screen(self, obs: Observation) -> Observation:
        """``obs`` with implausible measurements replaced by NaN, and every NaN counted.

        A measurement outside its output's bounds by more than the bounds' span (a tank level
        of 0..10 m read as 1e6) is a sensor fault, not information: estimating controllers
        call this first and treat it like a dropout. ``self.dropouts`` counts the NaN
        measurements per output so far (faults and missing samples); see
        :func:`~mfpc_casadi.core.limits.screen_measurements`.
        """
        if within(obs.y.tolist(), *self._plausible_lists):  # the usual case: nothing to count or replace
            return obs
        y, rejected = screen_measurements(obs.y, *self._plausible_y)
        self.dropouts += np.isnan(y)
        return replace(obs, y=y) if rejected.any() else obs

    def _reset(self, setup: ControlSetup) -> None:  # pragma: no cover - trivial default
        pass

    def step(self, obs: Observation) -> np.ndarray | None:
        """The input to apply from ``obs.t`` on, or ``None`` to hold the previous one."""
        raise NotImplementedError

    def _unbatchable(self) -> str | None:
        """Why this instance cannot run in a batch although its class can (None: it can), e.g. an
        MFPC with constrained loops."""
        return None

    @classmethod
    def batched(cls, controllers: Sequence["Controller"]) -> "BatchController":
        """The runs of ``controllers`` (each reset for its run) as one :class:`BatchController`.

        Controllers that can run in a batch override this (see the module docstring); this one
        cannot.

        Parameters
        ----------
        controllers : sequence of Controller
            One per run, of this class, each reset with its run's setup.
        """
        raise BatchError(_cannot_batch(cls, f"{cls.__name__} has no batched version"))

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


#: Methods a subclass may redefine and keep its parent's batched version (they do not act in a run).
_BATCH_NEUTRAL = frozenset({"__init__", "__repr__", "__str__", "batched", "_unbatchable"})


def _cannot_batch(cls, why: str) -> str:
    name = getattr(cls, "name", cls.__name__)
    return (f"controller {name!r} ({cls.__name__}) cannot run in simulate_batch: {why}; run it with "
            f"mc.simulate / mc.simulate_many, or mc.compare (which runs such controllers one run at a time)")


def batch_class(controller) -> type:
    """The class whose ``batched`` runs ``controller`` in a batch; a :class:`BatchError` if none can.

    A class can when it (or a parent) defines ``batched`` and no class below that one redefines a
    method that acts in a run (``step``, ``_reset``, ...): the batched version would not run it.

    Parameters
    ----------
    controller : Controller
        A controller (a factory's product).

    Examples
    --------
    >>> from mfpc_casadi.controllers.pi import PI, PILoop
    >>> batch_class(PI([PILoop("h2", "u", kp=0.5, ti=20.0)])).__name__
    'PI'
    """
    cls = type(controller)
    if not isinstance(controller, Controller):
        raise BatchError(_cannot_batch(cls, "it is not a mfpc_casadi Controller (only the built-in model-free "
                                            "controllers and PI have batched versions)"))
    why = controller._unbatchable()
    if why:
        raise BatchError(_cannot_batch(cls, why))
    mro = cls.__mro__
    provider = next(k for k in mro if "batched" in vars(k))
    if provider is Controller:
        raise BatchError(_cannot_batch(cls, f"{cls.__name__} has no batched version (only iP, MFPC, HEOL, PI "
                                            "and ConstantInput have)"))
    for k in mro[:mro.index(provider)]:
        redefined = sorted(m for m, v in vars(k).items() if callable(v) and m not in _BATCH_NEUTRAL)
        if redefined:
            raise BatchError(_cannot_batch(cls, f"{k.__name__} redefines {', '.join(redefined)} of "
                                                f"{provider.__name__}, which its batched version would not run"))
    return provider


class BatchController:
    """The controllers of ``B`` runs, stepped together (what ``Controller.batched`` returns).

    Row ``b`` of every array is run ``b``; a subclass keeps its per-run state in arrays with a
    leading batch axis, lists their attribute names in ``_rows`` (and sub-objects with their
    own ``keep`` in ``_parts``) and implements :meth:`step`, applying the same functions as its
    per-run controller.

    Parameters
    ----------
    controllers : sequence of Controller
        The per-run controllers, each reset for its run.

    Attributes
    ----------
    signals : dict of str to numpy.ndarray
        What the runs report after a step, one value per row (as ``Controller.signals``).
    signal_rows : dict of str to numpy.ndarray
        For a signal only some rows reported at this step: those rows (boolean mask).
    failures : dict of int to Exception
        Rows whose controller would have raised at this step (they end there; the engine
        empties it).
    """

    _rows: tuple[str, ...] = ()
    _parts: tuple[str, ...] = ()

    def __init__(self, controllers: Sequence[Controller]):
        self.controllers = list(controllers)
        first = self.controllers[0]
        self.name, self.knowledge = first.name, first.knowledge
        self._plausible_y = first._plausible_y
        self.signals: dict[str, np.ndarray] = {}
        self.signal_rows: dict[str, np.ndarray] = {}
        self.failures: dict[int, BaseException] = {}

    @property
    def size(self) -> int:
        """The number of runs (rows)."""
        return len(self.controllers)

    def screen(self, obs: Observation) -> Observation:
        """``obs`` with implausible measurements replaced by NaN (as :meth:`Controller.screen`).

        Parameters
        ----------
        obs : Observation
            The sample.
        """
        y, rejected = screen_measurements(obs.y, *self._plausible_y)
        return replace(obs, y=y) if rejected.any() else obs

    def step(self, obs: Observation) -> tuple[np.ndarray | None, np.ndarray | None]:
        """``(u, moved)``: the inputs ``(B, n_inputs)`` of the rows ``moved`` (boolean mask) that
        return one; the others hold theirs. ``(None, None)`` when no row moves.

        Parameters
        ----------
        obs : Observation
            The sample.
        """
        raise NotImplementedError

    def keep(self, rows: np.ndarray) -> None:
        """Keep only the rows ``rows`` (boolean mask): the other runs have ended.

        Parameters
        ----------
        rows : numpy.ndarray of bool
            One entry per current row.
        """
        self.controllers = [c for c, keep in zip(self.controllers, rows) if keep]
        for name in self._rows:
            value = getattr(self, name)
            if value is not None:
                setattr(self, name, value[rows])
        for name in self._parts:
            getattr(self, name).keep(rows)


class RowsController(BatchController):
    """The runs of a controller whose law is written once over a leading run axis (PI,
    ConstantInput): one instance of its class holds every run's rows and steps them all.

    The class keeps its per-run state in arrays of one row (the per-run engine is the case
    ``B = 1``), names them in ``_rows`` and implements ``step_rows(obs) -> (u, moved)`` on an
    :class:`Observation` of ``B`` runs; its ``step`` is ``step_rows`` on one row. Here the rows of
    the runs' controllers are stacked into one of them, so that the batch runs the same code.

    Parameters
    ----------
    controllers : sequence of Controller
        One per run, of one class, each reset for its run; ``same(c)`` equal for all.
    same : callable, optional
        ``same(controller)`` -> what the runs must share (e.g. their loop pairing), named in the
        :class:`BatchError` when they do not.
    """

    def __init__(self, controllers: Sequence[Controller], same: Callable | None = None):
        super().__init__(controllers)
        first = self.controllers[0]
        if same is not None:
            for c in self.controllers[1:]:
                if same(c) != same(first):
                    raise BatchError(f"the runs of a {first.name} batch must share {same(first)!r} (got "
                                     f"{same(c)!r}); run such runs in separate simulate_batch calls")
        self.rows = copy.copy(first)  # shares the settings; the row arrays are its own, stacked
        for name in first._rows:
            setattr(self.rows, name, np.concatenate([getattr(c, name) for c in self.controllers]))

    def step(self, obs: Observation) -> tuple[np.ndarray | None, np.ndarray | None]:
        return self.rows.step_rows(obs)

    def keep(self, rows: np.ndarray) -> None:
        super().keep(rows)
        for name in self.rows._rows:
            setattr(self.rows, name, getattr(self.rows, name)[rows])


def one_row(obs: Observation) -> Observation:
    """``obs`` of one run as an observation of a batch of one (a leading run axis of length 1).

    Parameters
    ----------
    obs : Observation
        One run's sample.
    """
    return Observation(k=obs.k, t=obs.t, y=obs.y[None], u_applied=obs.u_applied[None], setpoint=obs.setpoint[None],
                       control_instant=obs.control_instant)


def within(values: list, lower: list, upper: list) -> bool:
    """Whether every ``lower[i] <= values[i] <= upper[i]`` (False for a NaN), on Python floats:
    for a few values, several times faster than numpy's comparisons and ``all`` (the per-sample
    checks of the engine and of :meth:`Controller.screen`).

    Parameters
    ----------
    values : list of float
        The values (e.g. ``x.tolist()``).
    lower, upper : list of float
        Their ranges.

    Examples
    --------
    >>> within([1.0, 2.0], [0.0, 0.0], [3.0, 3.0]), within([1.0, float("nan")], [0.0, 0.0], [3.0, 3.0])
    (True, False)
    """
    for v, lo, hi in zip(values, lower, upper):
        if not lo <= v <= hi:
            return False
    return True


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


# ------------------------------------------------------------------------------ construction
def settings_from(cls: type, settings, fields: Mapping, owner: str):
    """``settings`` (default ``cls()``) with ``fields`` replaced: how every controller family
    with a settings class is built (``Controller(..., settings=None, **fields)``).

    A wrong ``settings`` type and an unknown field raise ``cls._error`` naming them (an unknown
    field with the valid ones, and the new name of a renamed one).

    Parameters
    ----------
    cls : type
        The family's settings class: a frozen dataclass with the class attributes ``_error``
        (the ``ValueError`` subclass raised for a bad setting), ``_example`` (a keyword for the
        messages, e.g. ``"n_horizon=10"``) and ``_renamed`` (``{old name: its new name and why}``;
        the glossary's retired names, :data:`~mfpc_casadi.core.glossary.RETIRED`, are named too).
    settings : object or None
        An instance of ``cls`` to start from (None: ``cls()``).
    fields : mapping
        Fields to replace (the controller's keyword arguments).
    owner : str
        The controller's name, for the messages.

    Examples
    --------
    >>> from mfpc_casadi.controllers.mfpc import MFPCSettings
    >>> settings_from(MFPCSettings, None, {"update": "play"}, "MFPC").update
    'play'
    >>> settings_from(MFPCSettings, None, {"updte": "play"}, "MFPC")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    mfpc_casadi.controllers.base.ControllerError: unknown MFPC setting(s) ['updte']; valid settings: update, ...
    """
    error = cls._error
    if settings is None:
        settings = cls()
    elif not isinstance(settings, cls):
        raise error(f"{owner} settings must be a {cls.__name__}, got {type(settings).__name__} {short_repr(settings)} "
                    f"(give the other settings by keyword, e.g. {owner}({cls._example}))")
    valid = [f.name for f in dataclasses.fields(cls)]
    unknown = [k for k in fields if k not in valid]
    if unknown:
        hints = []
        for k in unknown:
            if k in cls._renamed:
                hints.append(f"{k} -> {cls._renamed[k]}")
            elif k in RETIRED and RETIRED[k] in valid:
                hints.append(f"{k} -> {RETIRED[k]}")
        renamed = f" (renamed: {'; '.join(hints)})" if hints else ""
        raise error(f"unknown {owner} setting(s) {unknown}{renamed}; valid settings: {', '.join(valid)}")
    return dataclasses.replace(settings, **fields) if fields else settings


def reference_setting(references, owner: str) -> dict | None:
    """A family's ``references`` setting checked and copied (a later change of the caller's
    mapping does not reach the settings): None, or ``{output: Reference or number}``.

    Parameters
    ----------
    references : mapping or None
        ``{output: Reference}`` (:class:`~mfpc_casadi.flatness.trajectories.Reference`; a number is a constant).
    owner : str
        The controller's name, for the messages (``"MFPC reference of 'h2' must be ..."``).

    Examples
    --------
    >>> reference_setting({"h2": 3.0}, "MFPC")
    {'h2': 3.0}
    >>> reference_setting({"h2": "3"}, "MFPC")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    mfpc_casadi.controllers.base.ControllerError: MFPC reference of 'h2' must be a Reference ...
    """
    if references is None:
        return None
    if not isinstance(references, Mapping):
        raise ControllerError(f"{owner} references must be a mapping {{output: Reference}} or None, "
                              f"got {type(references).__name__} {short_repr(references)}")
    for output, ref in references.items():  # the error a controller built from them raised before
        as_reference(ref, f"{owner} reference of {output!r}", ControllerError)
    return dict(references)


def changed_settings(settings) -> str:
    """The fields of a settings dataclass that differ from their defaults, as ``name=value``
    keywords (a controller's ``repr``: the keywords that build it).

    Parameters
    ----------
    settings : dataclass instance
        Frozen settings whose every field has a default.

    Examples
    --------
    >>> from mfpc_casadi.controllers.mfpc import MFPCSettings
    >>> changed_settings(MFPCSettings(update="play", check_stability=False))
    "update='play', check_stability=False"
    """
    default = type(settings)()
    changed = [f.name for f in dataclasses.fields(settings)
               if not _same_setting(getattr(settings, f.name), getattr(default, f.name))]
    return ", ".join(f"{name}={getattr(settings, name)!r}" for name in changed)


def _same_setting(a, b) -> bool:
    """Whether two setting values are equal (an array compares element-wise: equal in all)."""
    try:
        return bool(np.all(a == b)) if np.shape(a) == np.shape(b) else False
    except (TypeError, ValueError):  # values numpy cannot compare
        return a is b
