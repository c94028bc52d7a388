"""What the model-based controllers (NMPC, LinearMPC) share, defined once.

- :class:`DisturbanceModel`: the integrating disturbances of an offset-free design, with the
  automatic choice (:func:`choose_disturbances`) and the detectability check
  (:func:`check_detectable`, the Hautus test at ``s = 0`` / ``z = 1``);
- the controller's own model, when it is not the scenario's nominal plant (:func:`model_view`: the
  run in the model's terms, the scenario's outputs mapped to the model's by name);
- the controlled outputs (:func:`controlled_indices`) and tightened bounds (:func:`tightened_bounds`);
- the steady-state target checks (:func:`target_violation`, :class:`TargetMonitor`) and the
  least-squares target used when no exact one exists (:class:`LeastSquaresTarget`);
- the fallback policy on a failed solve (:class:`Fallback`) and the signals both record
  (:func:`record_solve`, :func:`clear_solve`, :func:`record_estimates`).

Examples
--------
>>> dm = DisturbanceModel(inputs=("F",), outputs=("c", "T"))
>>> dm.size, dm.names
(3, ('F', 'c', 'T'))
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, replace
from typing import Callable, Mapping, Sequence

import casadi as ca
import numpy as np

from mfpc_casadi.controllers.base import ControllerError, ControlSetup, Observation
from mfpc_casadi.core import signals
from mfpc_casadi.core.checks import per_name
from mfpc_casadi.core.plant import Plant, PlantError


class MPCError(ControllerError):
    """An MPC setting does not fit the plant, the scenario or itself (base of NMPCError, LinearMPCError)."""


class InfeasibleTargetWarning(UserWarning):
    """No feasible steady state reaches the set-points (counted in ``signals["target_success"]``)."""


# ---------------------------------------------------------------------------- disturbance model
@dataclass(frozen=True)
class DisturbanceModel:
    """Integrating disturbances for offset-free control (Pannocchia & Rawlings 2003).

    Each name adds one constant disturbance to the model: an *input* disturbance enters the
    dynamics like that input (``f(x, u + d)``; in a linear model the ``Bd`` column is the ``B``
    column of the input), an *output* disturbance is added to that measured output
    (``y = C x + d``). Offset-free tracking of every measured output needs as many disturbances
    as measured outputs, and the augmented model must be detectable (:func:`check_detectable`,
    checked when the controller is built). NMPC and LinearMPC take it as their
    ``disturbance_model`` setting, or ``"auto"`` (:meth:`auto`) or None (no disturbances).

    Parameters
    ----------
    inputs : sequence of str
        Inputs that carry an input disturbance (e.g. ``("F",)`` for the CSTR's outlet flow).
        Default: none.
    outputs : sequence of str
        Measured outputs that carry an output disturbance. Default: none.

    Examples
    --------
    >>> import mfpc_casadi as mc
    >>> cstr_model = mc.DisturbanceModel(inputs=("F",), outputs=("c", "T"))  # n_d = 3
    """

    inputs: tuple[str, ...] = ()
    outputs: tuple[str, ...] = ()

    def __post_init__(self):
        for kind in ("inputs", "outputs"):
            value = getattr(self, kind)
            if isinstance(value, str):
                raise MPCError(f"DisturbanceModel {kind} must be a sequence of names, got the string {value!r}")
            object.__setattr__(self, kind, tuple(value))
        if len(set(self.inputs)) != len(self.inputs) or len(set(self.outputs)) != len(self.outputs):
            raise MPCError(f"disturbance model names a signal twice: {self}")

    @property
    def size(self) -> int:
        """Number of disturbances ``n_d``."""
        return len(self.inputs) + len(self.outputs)

    @property
    def names(self) -> tuple[str, ...]:
        """The disturbed inputs, then the disturbed outputs (the order of the disturbance vector)."""
        return (*self.inputs, *self.outputs)

    def check(self, plant: Plant, error: type[ValueError] = MPCError) -> None:
        """Raise ``error`` unless every name is an input / a measured output of ``plant``.

        Parameters
        ----------
        plant : Plant
            The controller's model.
        error : type
            The ``ValueError`` subclass raised (each controller names its own).
        """
        for name in self.inputs:
            if name not in plant.input_names:
                raise error(f"disturbance model: unknown input {name!r}, not an input of {plant.name!r} "
                            f"{list(plant.input_names)}")
        for name in self.outputs:
            if name not in plant.output_names:
                raise error(f"disturbance model: unknown output {name!r}, not a measured output of "
                            f"{plant.name!r} {list(plant.output_names)}")

    def input_map(self, plant: Plant, error: type[ValueError] = MPCError) -> np.ndarray:
        """``(nu, n_d)``: which input channel each disturbance enters (``u + input_map @ d``).

        Parameters
        ----------
        plant : Plant
            The controller's model.
        error : type
            The ``ValueError`` subclass raised for an unknown name.
        """
        self.check(plant, error)
        E = np.zeros((len(plant.input_names), self.size))
        for j, name in enumerate(self.inputs):
            E[plant.input_names.index(name), j] = 1.0
        return E

    def output_map(self, plant: Plant, error: type[ValueError] = MPCError) -> np.ndarray:
        """``Cd`` of shape ``(ny, n_d)``: which measured output each disturbance is added to.

        Parameters
        ----------
        plant : Plant
            The controller's model.
        error : type
            The ``ValueError`` subclass raised for an unknown name.
        """
        self.check(plant, error)
        Cd = np.zeros((len(plant.output_names), self.size))
        for j, name in enumerate(self.outputs, start=len(self.inputs)):
            Cd[plant.output_names.index(name), j] = 1.0
        return Cd

    def matrices(self, plant: Plant, B: np.ndarray, error: type[ValueError] = MPCError
                 ) -> tuple[np.ndarray, np.ndarray]:
        """``(Bd, Cd)`` of a linear model of ``plant`` whose input matrix is ``B``.

        Parameters
        ----------
        plant : Plant
            The controller's model.
        B : numpy.ndarray
            ``(nx, nu)`` input matrix (continuous or discrete); ``Bd`` takes its columns.
        error : type
            The ``ValueError`` subclass raised for an unknown name.
        """
        self.check(plant, error)
        Bd = np.zeros((B.shape[0], self.size))
        for j, name in enumerate(self.inputs):
            Bd[:, j] = B[:, plant.input_names.index(name)]
        return Bd, self.output_map(plant, error)

    @classmethod
    def auto(cls, plant: Plant, A: np.ndarray, B: np.ndarray) -> "DisturbanceModel":
        """The automatic choice (``disturbance_model="auto"``) for the continuous model ``(A, B)``.

        Parameters
        ----------
        plant : Plant
            The controller's model (for the names).
        A, B : numpy.ndarray
            Continuous-time Jacobians at the linearization point.

        See :func:`choose_disturbances`.
        """
        inputs, outputs = choose_disturbances(A, B, plant.output_indices)
        return cls(inputs=tuple(plant.input_names[j] for j in inputs),
                   outputs=tuple(plant.output_names[i] for i in outputs))


def detectable(A: np.ndarray, Bd: np.ndarray, C: np.ndarray, Cd: np.ndarray, discrete: bool = False) -> bool:
    """Whether integrating disturbances are detectable: the Hautus test at ``s = 0`` (``z = 1``).

    ``rank [[A, Bd], [C, Cd]] = nx + nd`` for a continuous model, ``rank [[A - I, Bd], [C, Cd]]``
    for a discrete one (Pannocchia & Rawlings 2003, Lemma 1); ``A`` itself is assumed detectable.

    Parameters
    ----------
    A, Bd, C, Cd : numpy.ndarray
        The model ``x' = A x + Bd d`` (plus inputs), ``y = C x + Cd d``.
    discrete : bool
        ``A`` of a discrete-time model. Default: False.

    Examples
    --------
    >>> A, C = np.array([[0.0]]), np.array([[1.0]])          # an integrator, measured
    >>> detectable(A, np.zeros((1, 1)), C, np.eye(1))      # output disturbance on it: no
    False
    """
    A = np.asarray(A, dtype=float)
    M = np.block([[A - np.eye(A.shape[0]) if discrete else A, Bd], [C, Cd]])
    return bool(np.linalg.matrix_rank(M, tol=1e-9 * max(1.0, np.abs(M).max())) == M.shape[1])


def check_detectable(model: DisturbanceModel, A: np.ndarray, Bd: np.ndarray, C: np.ndarray, Cd: np.ndarray,
                     discrete: bool = False, error: type[ValueError] = MPCError) -> None:
    """Raise ``error`` unless ``model`` can be estimated: ``n_d <= n_y`` and :func:`detectable`.

    Parameters
    ----------
    model : DisturbanceModel
        The disturbances (named in the message).
    A, Bd, C, Cd : numpy.ndarray
        The augmented model (see :func:`detectable`).
    discrete : bool
        ``A`` of a discrete-time model. Default: False.
    error : type
        The ``ValueError`` subclass raised.
    """
    ny = C.shape[0]
    if model.size > ny:
        raise error(f"disturbance model {model} has {model.size} disturbances for {ny} measured output(s): "
                    "the augmented model is not detectable (at most one disturbance per measured output)")
    if model.size and not detectable(A, Bd, C, Cd, discrete=discrete):
        raise error(f"disturbance model {model} is not detectable at steady state (the Hautus test: rank "
                    "[[A - lambda I, Bd], [C, Cd]] < nx + nd at lambda = 0, or 1 for a discrete model); choose "
                    "other inputs/outputs for the disturbances (an output disturbance on an integrating state, "
                    "e.g., is not detectable)")


def choose_disturbances(A: np.ndarray, B: np.ndarray, out_idx: Sequence[int]) -> tuple[list[int], list[int]]:
    """The automatic disturbance model: indices of the disturbed inputs and outputs.

    Input disturbances on the first ``min(nu, ny)`` inputs, each kept only while the augmented
    model stays detectable, then output disturbances (in output order) likewise, until
    ``nd = ny``.

    Parameters
    ----------
    A, B : numpy.ndarray
        Continuous-time Jacobians ``(nx, nx)`` and ``(nx, nu)``.
    out_idx : sequence of int
        State index of each measured output.
    """
    nx, nu = B.shape
    ny = len(out_idx)
    C = np.zeros((ny, nx))
    C[np.arange(ny), list(out_idx)] = 1.0
    inputs, outputs = [], []
    for j in range(min(nu, ny)):
        trial = inputs + [j]
        if detectable(A, B[:, trial], C, np.zeros((ny, len(trial)))):
            inputs = trial
    for i in range(ny):
        if len(inputs) + len(outputs) == ny:
            break
        trial = outputs + [i]
        Bd = np.hstack([B[:, inputs], np.zeros((nx, len(trial)))])
        Cd = np.hstack([np.zeros((ny, len(inputs))), np.eye(ny)[:, trial]])
        if detectable(A, Bd, C, Cd):
            outputs = trial
    return inputs, outputs


def resolve_disturbance_model(setting, plant: Plant, A: np.ndarray, B: np.ndarray,
                              error: type[ValueError] = MPCError) -> DisturbanceModel:
    """The ``disturbance_model`` setting as a :class:`DisturbanceModel` (None: an empty one).

    Parameters
    ----------
    setting : DisturbanceModel, "auto" or None
        The setting.
    plant : Plant
        The controller's model.
    A, B : numpy.ndarray
        Continuous-time Jacobians for ``"auto"`` (:meth:`DisturbanceModel.auto`).
    error : type
        The ``ValueError`` subclass raised for unknown names.
    """
    if setting is None:
        return DisturbanceModel()
    model = DisturbanceModel.auto(plant, A, B) if isinstance(setting, str) else setting
    model.check(plant, error)
    return model


def check_disturbance_setting(setting, error: type[ValueError] = MPCError) -> None:
    """Raise ``error`` unless ``setting`` is a DisturbanceModel, ``"auto"`` or None.

    Parameters
    ----------
    setting : object
        The ``disturbance_model`` setting.
    error : type
        The ``ValueError`` subclass raised.
    """
    if not (setting is None or isinstance(setting, DisturbanceModel)
            or (isinstance(setting, str) and setting == "auto")):
        raise error(f"disturbance_model must be a DisturbanceModel, 'auto' or None, got {setting!r}")


# ---------------------------------------------------------------------------- the controller's model
@dataclass(frozen=True)
class ModelView:
    """The run as the controller's model sees it (:func:`model_view`).

    Attributes
    ----------
    setup : ControlSetup
        The run in the model's terms: ``model`` the controller's model, ``x0`` its initial
        state, ``setpoint_preview`` in its output order; the rest is the scenario's.
    outputs : tuple of int or None
        Index among the scenario's measured outputs of each of the model's outputs; None: the
        same outputs in the same order (nothing to map).

    Examples
    --------
    >>> view = ModelView(setup=None, outputs=(1,))  # the model measures the scenario's 2nd output
    >>> obs = Observation(k=0, t=0.0, y=np.array([1.0, 2.0]), u_applied=np.zeros(1),
    ...                   setpoint=np.array([np.nan, 3.0]), control_instant=True)
    >>> view.observe(obs).y.tolist(), view.observe(obs).setpoint.tolist()
    ([2.0], [3.0])
    """

    setup: ControlSetup
    outputs: tuple[int, ...] | None = None

    @property
    def model(self) -> Plant:
        """The controller's model."""
        return self.setup.model

    def observe(self, obs: Observation) -> Observation:
        """``obs`` with its measurements and set-points in the model's output order.

        Parameters
        ----------
        obs : Observation
            What the engine handed over (the scenario's output order).
        """
        if self.outputs is None:
            return obs
        idx = list(self.outputs)
        return replace(obs, y=np.asarray(obs.y)[idx], setpoint=np.asarray(obs.setpoint)[idx])


class _OutputColumns:
    """``preview(t)[:, idx]``: the set-point preview in the model's output order (picklable)."""

    def __init__(self, preview: Callable[[np.ndarray], np.ndarray], idx: tuple[int, ...]):
        self.preview, self.idx = preview, list(idx)

    def __call__(self, times) -> np.ndarray:
        return np.atleast_2d(self.preview(times))[:, self.idx]


#: What the ``knowledge`` column adds for an MPC with set-point preview (it sees future set-points).
PREVIEW_KNOWLEDGE = "previews set-points"


def knowledge_of(model_knowledge: str, preview: bool) -> str:
    """An MPC's ``knowledge`` label: what it knows of the plant and, with ``preview``, that it sees the
    scenario's future set-points (the model-free controllers see only the present one).

    Parameters
    ----------
    model_knowledge : str
        What it knows of the plant, e.g. ``"full model"``.
    preview : bool
        Its ``preview`` setting.

    Examples
    --------
    >>> knowledge_of("full model", True), knowledge_of("full model", False)
    ('full model; previews set-points', 'full model')
    """
    return f"{model_knowledge}; {PREVIEW_KNOWLEDGE}" if preview else model_knowledge


def check_initial_state(initial_state, model: Plant | None, error: type[ValueError] = MPCError) -> None:
    """Raise ``error`` unless ``initial_state`` maps names to finite numbers (every state of ``model``).

    Parameters
    ----------
    initial_state : mapping
        The ``initial_state`` setting.
    model : Plant or None
        The controller's model (None: not known yet; only the values are checked).
    error : type
        The ``ValueError`` subclass raised.
    """
    if not isinstance(initial_state, Mapping):
        raise error(f"initial_state must map each state of the model to its value, got "
                    f"{type(initial_state).__name__} {initial_state!r}")
    bad = {k: v for k, v in initial_state.items()
           if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(v)}
    if bad:
        raise error(f"initial_state values must be finite numbers, got {bad}")
    if model is None:
        return
    unknown = [k for k in initial_state if k not in model.state_names]
    missing = [k for k in model.state_names if k not in initial_state]
    if unknown or missing:
        what = "; ".join(part for part in (f"unknown state(s) {unknown}" if unknown else "",
                                           f"missing state(s) {missing}" if missing else "") if part)
        raise error(f"initial_state {dict(initial_state)}: {what}; the states of the model {model.name!r} "
                    f"are {list(model.state_names)} (give a value for each)")


def _initial_model_state(model: Plant, initial_state, setup: ControlSetup, error) -> np.ndarray:
    """The model's state at the start: the setting, the scenario's (same states), or a steady state at ``u0``."""
    if initial_state is not None:
        check_initial_state(initial_state, model, error)
        return model.state_vector(initial_state)
    nominal = setup.model
    if set(model.state_names) == set(nominal.state_names):  # the true state is the model's, by name
        x0 = dict(zip(nominal.state_names, np.asarray(setup.x0, dtype=float)))
        return np.array([x0[n] for n in model.state_names])
    u0 = dict(zip(model.input_names, np.asarray(setup.u0, dtype=float).tolist()))
    try:
        steady = model.steady_state(u=u0)
    except PlantError as err:
        raise error(f"no initial state for the model {model.name!r}: its states {list(model.state_names)} are "
                    f"not the scenario's {list(nominal.state_names)}, and it has no steady state at the initial "
                    f"input {u0} ({err}); give it with the initial_state setting, e.g. initial_state="
                    f"{dict.fromkeys(model.state_names, 0.0)}") from None
    return model.state_vector(steady)


def _check_model_signals(model: Plant, nominal: Plant, controlled: Sequence[str], error) -> None:
    """The model takes the scenario's inputs, its outputs are measured, it has every controlled output."""
    if tuple(model.input_names) != tuple(nominal.input_names):
        raise error(f"the model {model.name!r} has inputs {list(model.input_names)}, the scenario's plant "
                    f"{nominal.name!r} {list(nominal.input_names)}: the controller's model must take the same "
                    "inputs, by name and in the same order")
    unmeasured = [y for y in model.output_names if y not in nominal.output_names]
    if unmeasured:
        measured = [y for y in model.output_names if y in nominal.output_names]
        raise error(f"the model {model.name!r} has output(s) {unmeasured} that the scenario does not measure "
                    f"(its measured outputs: {list(nominal.output_names)}); declare the model's measured "
                    f"outputs by name, e.g. Plant(..., outputs={measured})")
    missing = [y for y in controlled if y not in model.output_names]
    if missing:
        raise error(f"the controlled output(s) {missing} are not outputs of the model {model.name!r} (its outputs: "
                    f"{list(model.output_names)}); give the model a state of that name among its outputs, or set "
                    "controlled_outputs to some of them")


def model_view(model: Plant | None, initial_state, controlled_outputs: Sequence[str] | None, setup: ControlSetup,
               error: type[ValueError] = MPCError) -> ModelView:
    """The run ``setup`` in the terms of the controller's model (the ``model`` setting).

    With ``model`` None and ``initial_state`` None it is ``setup`` itself. Otherwise the model
    (default ``setup.model``) is checked against the scenario: the same inputs (names and
    order), each of its outputs a measured output of the scenario, each controlled output
    (``controlled_outputs``, default those with a set-point at t = 0) one of its outputs. The
    scenario's measurements and set-points are mapped to the model's outputs by name; the
    initial state is ``initial_state``, else the scenario's when the model has the scenario
    plant's states (by name), else the model's steady state at ``setup.u0``.

    Parameters
    ----------
    model : Plant or None
        The ``model`` setting.
    initial_state : mapping or None
        The ``initial_state`` setting.
    controlled_outputs : sequence of str or None
        The ``controlled_outputs`` setting.
    setup : ControlSetup
        The run, as the engine describes it (the scenario's nominal plant and outputs).
    error : type
        The ``ValueError`` subclass raised.
    """
    if model is None and initial_state is None:
        return ModelView(setup)
    nominal = setup.model
    model = nominal if model is None else model
    if controlled_outputs is None:
        sp = np.asarray(setup.setpoint_preview(np.array([0.0]))[0], dtype=float)
        controlled_outputs = [y for y, v in zip(nominal.output_names, sp) if np.isfinite(v)]
    _check_model_signals(model, nominal, controlled_outputs, error)
    x0 = _initial_model_state(model, initial_state, setup, error)
    idx = None
    if tuple(model.output_names) != tuple(nominal.output_names):
        idx = tuple(nominal.output_names.index(y) for y in model.output_names)
    preview = setup.setpoint_preview if idx is None else _OutputColumns(setup.setpoint_preview, idx)
    return ModelView(replace(setup, model=model, x0=x0, setpoint_preview=preview), idx)


def check_model_detectable(model: Plant, A: np.ndarray, error: type[ValueError] = MPCError) -> None:
    """Raise ``error`` when a mode of ``A`` that is not stable is unobservable from the model's outputs.

    The disturbance model's Hautus test (:func:`detectable`) assumes the model itself is
    detectable; a learned model with hidden states may not be (an estimator cannot track such a
    mode). The test is the Hautus test ``rank [A - lambda I; C] = nx`` at each eigenvalue with
    ``Re(lambda) >= 0``; Jacobians that are not finite are not tested.

    Parameters
    ----------
    model : Plant
        The controller's model (its outputs and names).
    A : numpy.ndarray
        Its continuous-time state Jacobian at the design point.
    error : type
        The ``ValueError`` subclass raised.
    """
    A = np.asarray(A, dtype=float)
    if not np.all(np.isfinite(A)):
        return
    C, nx = output_matrix(model), A.shape[0]
    for lam in np.linalg.eigvals(A):
        if lam.real < -1e-9 * max(1.0, np.abs(A).max()):
            continue
        M = np.vstack([A - lam * np.eye(nx), C])
        if np.linalg.matrix_rank(M, tol=1e-9 * max(1.0, np.abs(M).max())) < nx:
            vec = np.abs(np.linalg.svd(M)[2][-1])  # the unobservable direction
            states = [model.state_names[i] for i in np.flatnonzero(vec > 0.1 * vec.max())]
            raise error(f"the model {model.name!r} is not detectable from its outputs {list(model.output_names)}: "
                        f"its mode at eigenvalue {lam:.3g} (mostly states {states}) is unobservable and not stable, "
                        "so no estimator can track it; measure more of its states or drop that state from the model")


# ---------------------------------------------------------------------------- outputs and bounds
def controlled_indices(plant: Plant, names: Sequence[str] | None, setpoints: np.ndarray,
                       error: type[ValueError] = MPCError) -> tuple[int, ...]:
    """Indices of the controlled outputs: ``names``, or those with a set-point (``setpoints`` finite).

    Parameters
    ----------
    plant : Plant
        The controller's model.
    names : sequence of str or None
        The ``controlled_outputs`` setting.
    setpoints : numpy.ndarray
        Set-points at the start of the run, one per measured output (NaN: none).
    error : type
        The ``ValueError`` subclass raised.
    """
    if names is None:
        names = [y for y, v in zip(plant.output_names, np.asarray(setpoints, dtype=float)) if np.isfinite(v)]
        if not names:
            raise error("no measured output has a set-point: nothing for the MPC to control")
    unknown = [y for y in names if y not in plant.output_names]
    if unknown:
        raise error(f"controlled output(s) {unknown} are not measured outputs {list(plant.output_names)}")
    return tuple(plant.output_names.index(y) for y in names)


def output_matrix(plant: Plant) -> np.ndarray:
    """``C`` of shape ``(ny, nx)``: the measured outputs are states (``y = C x``).

    Parameters
    ----------
    plant : Plant
        The controller's model.
    """
    ny, nx = len(plant.output_names), len(plant.state_names)
    C = np.zeros((ny, nx))
    C[np.arange(ny), list(plant.output_indices)] = 1.0
    return C


def tightened_bounds(kind: str, names: Sequence[str], lower: np.ndarray, upper: np.ndarray,
                     extra: Mapping[str, tuple[float, float]], error: type[ValueError] = MPCError
                     ) -> tuple[np.ndarray, np.ndarray]:
    """The plant's bounds ``(lower, upper)`` tightened by ``extra`` (``{name: (lower, upper)}``).

    Parameters
    ----------
    kind : str
        ``"input"`` or ``"state"``, for the messages.
    names : sequence of str
        The variables' names, in order.
    lower, upper : numpy.ndarray
        The plant's bounds.
    extra : mapping
        The setting (``input_bounds`` or ``state_bounds``).
    error : type
        The ``ValueError`` subclass raised.
    """
    lo, hi = np.array(lower, dtype=float), np.array(upper, dtype=float)
    names = list(names)
    for var, (a, b) in dict(extra).items():
        if var not in names:
            raise error(f"bound given for unknown {kind} {var!r}; {kind}s: {names}")
        i = names.index(var)
        lo[i], hi[i] = max(lo[i], float(a)), min(hi[i], float(b))
    bad = [i for i in range(len(names)) if lo[i] > hi[i]]
    if bad:
        raise error(f"infeasible {kind} bounds for {[names[i] for i in bad]}: lower {lo[bad].tolist()} "
                    f"> upper {hi[bad].tolist()}")
    return lo, hi


def noise_std(name: str, value, names: Sequence[str], positive: bool = False,
              error: type[ValueError] = MPCError) -> np.ndarray:
    """A noise standard deviation per name (scalar, sequence or ``{name: std}``), finite and >= 0.

    Parameters
    ----------
    name : str
        The setting's name, for the messages.
    value : float, sequence or mapping
        The setting.
    names : sequence of str
        What the values belong to (states, disturbances, outputs).
    positive : bool
        Require > 0 (a measurement noise: the Kalman gain divides by it). Default: False.
    error : type
        The ``ValueError`` subclass raised.
    """
    std = per_name(name, value, names, error=error)
    if np.any(std < 0) or (positive and np.any(std == 0)):
        raise error(f"{name} must be {'> 0' if positive else '>= 0'}, got {std.tolist()}")
    return std


# ---------------------------------------------------------------------------- targets
def target_violation(xs: np.ndarray, us: np.ndarray, x_bounds, u_bounds, names: Sequence[str]) -> str:
    """Which bound a steady-state target breaks (``""`` when it is within all of them).

    Parameters
    ----------
    xs, us : numpy.ndarray
        The target's states and inputs (absolute values).
    x_bounds, u_bounds : (lower, upper) arrays
        The bounds.
    names : sequence of str
        The state names then the input names, for the message.

    Examples
    --------
    >>> inf = np.inf
    >>> target_violation(np.array([11.0]), np.array([0.5]), ([0.0], [10.0]), ([0.0], [inf]), ["h", "u"])
    'h = 11 > 10'
    """
    values = np.concatenate([np.asarray(xs, float), np.asarray(us, float)])
    lo = np.concatenate([np.asarray(x_bounds[0], float), np.asarray(u_bounds[0], float)])
    hi = np.concatenate([np.asarray(x_bounds[1], float), np.asarray(u_bounds[1], float)])
    tol = 1e-9 * np.maximum(1.0, np.abs(values))
    for name, v, a, b, e in zip(names, values, lo, hi, tol):
        if not np.isfinite(v):
            return f"{name} = {v}"
        if v < a - e:
            return f"{name} = {v:.6g} < {a:.6g}"
        if v > b + e:
            return f"{name} = {v:.6g} > {b:.6g}"
    return ""


class TargetMonitor:
    """Counts steady-state target failures and warns once per run, at the first one.

    Parameters
    ----------
    controller_name : str
        Named in the warning.
    """

    def __init__(self, controller_name: str):
        self.controller_name = controller_name
        self.failures = 0

    def record(self, ok: bool, t: float, why: str, stacklevel: int = 5) -> None:
        """Count a failure (``ok`` False) and warn at the first.

        Parameters
        ----------
        ok : bool
            Whether the target was feasible.
        t : float
            Time of the control instant.
        why : str
            What was wrong, for the warning.
        stacklevel : int
            5 points at the caller of ``simulate`` (record < step < the engine loop < simulate < caller).
        """
        if ok:
            return
        self.failures += 1
        if self.failures == 1:
            warnings.warn(f"{self.controller_name}: no feasible steady-state target for the set-points at t = {t:g} "
                          f"({why}); counted in signals['target_success'] and in the result's solver health",
                          InfeasibleTargetWarning, stacklevel=stacklevel)


class LeastSquaresTarget:
    """The steady state nearest the set-points when no exact target lies within the bounds.

    Minimizes the weighted squared error of the controlled outputs to their set-points subject
    to the steady-state equations (with the disturbance estimate) and the state and input
    bounds: the outputs' equalities of the exact target become soft, the model's stay hard
    (Muske and Badgwell 2002; Pannocchia and Rawlings 2003). Where an exact target within the
    bounds exists, it is a minimizer (zero error), so the two agree. Shared by NMPC and LinearMPC.

    Parameters
    ----------
    residual : casadi.Function
        ``(z, tp) -> [steady-state equations (n_eq); controlled-output errors]``, ``z = [x; u]``.
    n_eq : int
        How many of the residuals are the (hard) steady-state equations.
    weights : sequence of float
        Weight of each controlled output's squared error (> 0).
    lower, upper : numpy.ndarray
        Bounds on ``z`` (``-inf``/``inf`` where none).

    Examples
    --------
    >>> import casadi as ca
    >>> z, tp = ca.SX.sym("z", 2), ca.SX.sym("tp", 1)      # x' = -x + u, y = x, u in [0, 1]
    >>> res = ca.Function("r", [z, tp], [ca.vertcat(-z[0] + z[1], z[0] - tp)])
    >>> lst = LeastSquaresTarget(res, 1, [1.0], np.array([-np.inf, 0.0]), np.array([np.inf, 1.0]))
    >>> zs, ok = lst.solve(np.array([2.0]), np.zeros(2))  # set-point 2 out of reach: y = u = 1
    >>> bool(ok), np.round(zs, 6).tolist()
    (True, [1.0, 1.0])
    """

    def __init__(self, residual, n_eq: int, weights, lower: np.ndarray, upper: np.ndarray):
        w = np.asarray(weights, dtype=float).ravel()
        n_out = residual.size1_out(0) - n_eq
        if w.shape != (n_out,) or np.any(~(w > 0)):
            raise ValueError(f"the least-squares target needs {n_out} positive output weights, got {w.tolist()}")
        z = ca.MX.sym("z", residual.size1_in(0))
        tp = ca.MX.sym("tp", residual.size1_in(1))
        r = residual(z, tp)
        err = r[n_eq:]
        self.n_eq, self.lower, self.upper = n_eq, np.asarray(lower, float), np.asarray(upper, float)
        self.residual = residual
        self.solver = ca.nlpsol("least_squares_target", "ipopt",
                                {"x": z, "p": tp, "f": ca.sumsqr(ca.sqrt(ca.DM(w)) * err), "g": r[:n_eq]},
                                {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
                                 "ipopt.tol": 1e-12, "ipopt.max_iter": 200})

    def solve(self, tp: np.ndarray, guess: np.ndarray) -> tuple[np.ndarray, bool]:
        """The least-squares target ``z`` and whether it was found (else ``guess`` is returned).

        Parameters
        ----------
        tp : numpy.ndarray
            The residual's parameters (model parameters, disturbance estimate, set-points).
        guess : numpy.ndarray
            Starting point (the last target), clipped into the bounds.
        """
        x0 = np.clip(np.asarray(guess, float), self.lower, self.upper)
        sol = self.solver(x0=x0, p=tp, lbx=self.lower, ubx=self.upper, lbg=0.0, ubg=0.0)
        zs = np.asarray(sol["x"], dtype=float).ravel()
        eq = np.asarray(self.residual(zs, tp), dtype=float).ravel()[:self.n_eq]
        ok = bool(self.solver.stats()["success"]) and np.all(np.isfinite(zs)) and np.max(np.abs(eq), initial=0) < 1e-7
        return (zs, True) if ok else (np.asarray(guess, float), False)


# ---------------------------------------------------------------------------- fallback and signals
class Fallback:
    """The fallback policy on a failed solve, shared by NMPC and LinearMPC.

    After a successful solve its plan (one input per control period) is kept. When a solve
    fails, the move that plan made for now is applied (the plan *shifted*); once it is used up
    (as many failures in a row as it has moves), or before any success, the input applied last
    is held. The input of a failed solve is never applied.

    Examples
    --------
    >>> fb = Fallback()
    >>> fb.failed(np.array([1.0]))            # no plan yet: hold
    array([1.])
    >>> fb.succeeded(np.array([[2.0], [3.0]]))
    array([2.])
    >>> fb.failed(np.array([2.0]))            # the plan's move for now
    array([3.])
    """

    def __init__(self):
        self.moves: np.ndarray | None = None
        self.solution = None
        self.periods_since_success = 0

    def succeeded(self, moves: np.ndarray, solution=None) -> np.ndarray:
        """Keep a successful plan; returns its first move.

        Parameters
        ----------
        moves : numpy.ndarray
            ``(n_moves, nu)``: the planned input of each control period.
        solution : object, optional
            What the controller wants back with the plan (NMPC: the OCP solution for warm starts).
        """
        self.moves, self.solution, self.periods_since_success = moves, solution, 0
        return moves[0]

    def failed(self, u_applied: np.ndarray) -> np.ndarray:
        """The input to apply after a failed solve.

        Parameters
        ----------
        u_applied : numpy.ndarray
            The input applied over the last period (held when no plan is left).
        """
        self.periods_since_success += 1
        if self.moves is not None and self.periods_since_success < len(self.moves):
            return self.moves[self.periods_since_success]
        self.moves = self.solution = None
        return np.asarray(u_applied, dtype=float)


def clear_solve(sig: dict, with_status: bool = False) -> None:
    """Between control instants: the solver signals are NaN (solves happen at control instants).

    Parameters
    ----------
    sig : dict
        The controller's ``signals``.
    with_status : bool
        Also the solver's status code and iteration count (NMPC). Default: False.
    """
    keys = (signals.SOLVER_STATUS, signals.SOLVER_ITERATIONS) if with_status else ()
    sig.update(dict.fromkeys((*keys, *signals.SOLVER_HEALTH), math.nan))


def record_solve(sig: dict, success: bool, target_ok: bool, input_names: Sequence[str], u_target: np.ndarray,
                 status_code: float | None = None, iterations: float | None = None) -> None:
    """At a control instant: the solver's health and the input targets, under the shared names.

    Parameters
    ----------
    sig : dict
        The controller's ``signals``.
    success : bool
        Whether the solve succeeded (a failure means the fallback was applied).
    target_ok : bool
        Whether the steady-state target was feasible.
    input_names : sequence of str
        The inputs, in order.
    u_target : numpy.ndarray
        Their steady-state targets (absolute values).
    status_code, iterations : float, optional
        The solver's numeric status and iteration count, when it reports them.
    """
    if status_code is not None:
        sig[signals.SOLVER_STATUS] = float(status_code)
        sig[signals.SOLVER_ITERATIONS] = float(iterations)
    sig.update({signals.SOLVER_SUCCESS: float(success), signals.FALLBACK: float(not success),
                signals.TARGET_SUCCESS: float(target_ok)})
    for name, value in zip(input_names, u_target):
        sig[signals.input_target(name)] = float(value)


def record_estimates(sig: dict, plant: Plant, x_hat: np.ndarray, disturbance_model: DisturbanceModel,
                     d_hat: np.ndarray, estimator_ok: bool, dropouts: np.ndarray,
                     measured: Sequence[str] | None = None) -> None:
    """The observer's estimates and the dropout counts, under the shared names.

    Parameters
    ----------
    sig : dict
        The controller's ``signals``.
    plant : Plant
        The controller's model (for the names: ``<state>_hat`` carry its state names).
    x_hat : numpy.ndarray
        State estimate (absolute values).
    disturbance_model : DisturbanceModel
        The disturbances, in the order of ``d_hat``.
    d_hat : numpy.ndarray
        Disturbance estimate.
    estimator_ok : bool
        Whether the last update used a measurement.
    dropouts : numpy.ndarray
        Skipped measurements so far, per measured output of the scenario.
    measured : sequence of str, optional
        The scenario's measured outputs, the order of ``dropouts``. Default: ``plant.output_names``.
    """
    for name, value in zip(plant.state_names, x_hat):
        sig[signals.state_estimate(name)] = float(value)
    for name, value in zip(disturbance_model.names, d_hat):
        sig[signals.disturbance(name)] = float(value)
    sig[signals.ESTIMATOR_OK] = float(estimator_ok)
    for name, count in zip(plant.output_names if measured is None else measured, dropouts):
        sig[signals.missing(name)] = float(count)
