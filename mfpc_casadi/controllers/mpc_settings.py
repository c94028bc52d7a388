"""The settings NMPC and LinearMPC share, and the one way both are built from them.

:class:`MPCSettings` holds the fields both controllers have (horizon, weights, controlled
outputs, disturbance model, estimator noise, preview, bounds, solver options, the controller's
own model and its initial state);
:class:`~mfpc_casadi.NMPCSettings` and :class:`~mfpc_casadi.LinearMPCSettings` add their own.
Both controllers take ``settings=None, **fields``
(:func:`~mfpc_casadi.controllers.base.settings_from`, as every controller family), so one dictionary of
shared fields builds either::

    common = dict(n_horizon=10, Q=[1e4, 0.0, 1e4], R=[1e-2, 1e2], disturbance_model="auto")
    mc.NMPC(**common), mc.LinearMPC(operating_point, **common)

Examples
--------
>>> s = MPCSettings(n_horizon=10, Q=[1.0, 2.0])
>>> s.n_horizon, s.disturbance_model
(10, 'auto')
>>> MPCSettings(n_horizon=0)  # doctest: +ELLIPSIS
Traceback (most recent call last):
...
mfpc_casadi.controllers.mpc_common.MPCError: n_horizon must be a whole number of control periods >= 1, got 0 ...
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar, Mapping, Sequence

import numpy as np

from mfpc_casadi.controllers.mpc_common import (DisturbanceModel, MPCError, check_disturbance_setting,
                                                check_initial_state)
from mfpc_casadi.core.checks import weight_matrix
from mfpc_casadi.core.plant import Plant

#: The numpydoc entries of the shared fields; each settings class's docstring includes them.
SHARED_FIELDS_DOC = """
    n_horizon : int
        Prediction horizon, a count of control periods (>= 1); the horizon as a time is the
        controller's ``horizon`` property, ``n_horizon * control_period``. Default: 20.
    Q : float, sequence or matrix
        Weight of the measured outputs' deviations from their steady-state targets: a scalar (times
        the identity), one entry per measured output or an ``(ny, ny)`` symmetric PSD matrix. The
        targets put the controlled outputs at their set-points; the others where the steady
        state puts them. Default: 1.
    R : float, sequence or matrix
        Weight of the inputs' deviations from their steady-state targets (scalar, per input or
        ``(nu, nu)``; positive definite for LinearMPC). Default: 1.
    rate_weight : float, sequence, matrix or None
        Weight of the input moves ``u_k - u_(k-1)`` per control period, ``u_(-1)`` being the
        input applied before the solve (same shapes as R). Default: None (no move penalty).
    terminal_weight : "lqr", matrix or None
        Weight of the state's deviation from its target at the horizon's end (scalar, per state
        or ``(nx, nx)``). ``"lqr"``: the Riccati cost-to-go of the linearized model (discrete
        ``control.dare`` in LinearMPC; continuous-time, at the initial state and input, in NMPC).
        None: no terminal term (LinearMPC then weighs ``x_N`` like the other predicted states).
        Default: None in NMPC, ``"lqr"`` in LinearMPC (its unconstrained first move is then the
        LQR feedback).
    controlled_outputs : sequence of str or None
        The outputs driven to their set-points; None: those with a set-point at t = 0.
        NMPC needs as many as inputs; LinearMPC at most as many. Default: None.
    disturbance_model : DisturbanceModel, "auto" or None
        Integrating disturbances estimated for offset-free tracking; ``"auto"``: chosen from the
        linearized model (:func:`~mfpc_casadi.controllers.mpc_common.choose_disturbances`:
        input disturbances first, then output disturbances, while detectable, up to one per
        measured output); None: none (a constant unmeasured disturbance then leaves an offset).
        Default: ``"auto"``.
    process_noise_std : float, sequence or mapping
        Estimator process-noise standard deviation of each state per estimator sample (NMPC's
        EKF runs at the sample time, LinearMPC's Kalman filter at the control period).
        Default: 1e-3.
    disturbance_noise_std : float, sequence or mapping
        Standard deviation of each disturbance's random-walk step per estimator sample (larger:
        faster disturbance estimates, noisier inputs). Default: 1e-3.
    measurement_noise_std : float, sequence or mapping
        Measurement-noise standard deviation per measured output (> 0). Default: 1e-2.
    preview : bool
        Use the scenario's future set-points over the horizon (False: the current one
        throughout, as the model-free controllers see it). With True the controller's
        ``knowledge`` (a comparison's column) says ``previews set-points``: it has information
        the model-free controllers lack; the shipped experiments and studies use False.
        Default: True.
    input_bounds : mapping
        Tighter input bounds than the plant's, ``{name: (lower, upper)}``. Default: none.
    state_bounds : mapping
        Tighter state bounds than the plant's, ``{name: (lower, upper)}``. Default: none.
    solver_options : mapping
        Options of the CasADi solver plugin (``nlpsol``/IPOPT for NMPC, ``conic`` for LinearMPC),
        over quiet defaults. Default: none.
    model : Plant or None
        The controller's own model, when it is not the scenario's nominal plant (an identified or
        learned model: its own states, the same input names, the measured outputs by name). It
        is used for everything (OCP, estimator, steady-state target, ``"auto"`` disturbances);
        each of its outputs must be a measured output of the scenario, and each controlled
        output one of its outputs (checked at reset; :func:`~mfpc_casadi.controllers.mpc_common.model_view`).
        The other settings then refer to it (``Q``, ``measurement_noise_std``: its outputs;
        ``process_noise_std``, ``state_bounds``: its states). Offset-free tracking despite its
        errors comes from ``disturbance_model``: ``"auto"`` is chosen and checked on the model's
        own linearization, hidden states included, so it is detectable whenever the model is
        (an unobservable mode that is not stable is an error at reset). Default: None
        (``setup.model``).
    initial_state : mapping or None
        The model's state at the start, ``{state: value}`` for every state of the model.
        Default: None: the scenario's initial state when the model has the scenario plant's
        states (by name), else the model's steady state at the initial input ``setup.u0``
        (``model.steady_state(u=...)``; an error asks for this setting when there is none)."""


def _check_weight(name: str, value, error, definite: bool = False, allow_none: bool = False) -> None:
    """Symmetry and (semi)definiteness now; the size is checked against the plant at reset."""
    if value is None and allow_none:
        return
    arr = np.asarray(value, dtype=float)
    if arr.ndim > 2 or (arr.ndim == 2 and arr.shape[0] != arr.shape[1]):
        raise error(f"{name} has shape {arr.shape}, expected a square matrix")
    weight_matrix(name, value, 1 if arr.ndim == 0 else arr.shape[0], definite=definite, error=error)


@dataclass(frozen=True)
class MPCSettings:
    __doc__ = """The settings NMPC and LinearMPC share (time in the plant's unit; weights on squared deviations).

    The weights act on deviations from the steady-state target ``(x_s, u_s)`` that puts the
    controlled outputs at their set-points (given the disturbance estimate). Plant-independent
    checks run here; sizes are checked against the plant when the controller is reset.

    Attributes
    ----------""" + SHARED_FIELDS_DOC + "\n"

    #: The error raised for a bad setting (each controller's settings class names its own).
    _error: ClassVar[type[ValueError]] = MPCError
    #: A keyword the messages of :func:`~mfpc_casadi.controllers.base.settings_from` show.
    _example: ClassVar[str] = "n_horizon=10"
    #: Names these settings had before, and what they are now (for the message of an unknown field).
    _renamed: ClassVar[Mapping[str, str]] = {
        "horizon": "n_horizon (a count of control periods; the controller's horizon property is the time "
                   "n_horizon * control_period)"}

    n_horizon: int = 20
    Q: float | Sequence[float] | np.ndarray = 1.0
    R: float | Sequence[float] | np.ndarray = 1.0
    rate_weight: float | Sequence[float] | np.ndarray | None = None
    terminal_weight: str | float | Sequence[float] | np.ndarray | None = None
    controlled_outputs: Sequence[str] | None = None
    disturbance_model: DisturbanceModel | str | None = "auto"
    process_noise_std: float | Sequence[float] | Mapping[str, float] = 1e-3
    disturbance_noise_std: float | Sequence[float] | Mapping[str, float] = 1e-3
    measurement_noise_std: float | Sequence[float] | Mapping[str, float] = 1e-2
    preview: bool = True
    input_bounds: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    state_bounds: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    solver_options: Mapping = field(default_factory=dict)
    model: Plant | None = None
    initial_state: Mapping[str, float] | None = None

    def __post_init__(self):
        error = self._error
        n = self.n_horizon
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise error(f"n_horizon must be a whole number of control periods >= 1, got {n!r} "
                        "(a horizon shorter than one control period cannot hold a single input)")
        _check_weight("Q", self.Q, error)
        _check_weight("R", self.R, error)
        _check_weight("rate_weight", self.rate_weight, error, allow_none=True)
        if not (isinstance(self.terminal_weight, str) and self.terminal_weight == "lqr"):
            if isinstance(self.terminal_weight, str):
                raise error(f"terminal_weight must be 'lqr', a weight or None, got {self.terminal_weight!r}")
            _check_weight("terminal_weight", self.terminal_weight, error, allow_none=True)
        if self.controlled_outputs is not None:
            if isinstance(self.controlled_outputs, str):
                raise error(f"controlled_outputs must be a sequence of names, got the string "
                            f"{self.controlled_outputs!r}")
            object.__setattr__(self, "controlled_outputs", tuple(self.controlled_outputs))
        check_disturbance_setting(self.disturbance_model, error)
        if not isinstance(self.preview, (bool, np.bool_)):
            raise error(f"preview must be True or False, got {self.preview!r}")
        if self.model is not None and not isinstance(self.model, Plant):
            raise error(f"model must be a Plant (the controller's own model) or None, got "
                        f"{type(self.model).__name__} {self.model!r}")
        if self.initial_state is not None:
            check_initial_state(self.initial_state, self.model, error)

