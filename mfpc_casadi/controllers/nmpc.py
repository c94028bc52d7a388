"""Nonlinear MPC by direct collocation (CasADi + IPOPT), offset-free with a disturbance model.

At every control instant the controller

1. has an estimate of the state and of integrating disturbances from an extended Kalman filter
   (:class:`~mfpc_casadi.optimal_control.observers.ExtendedKalmanFilter`) on the augmented model, run at every
   measurement sample;
2. computes steady-state targets ``(x_s, u_s)`` for the previewed set-points and the current
   disturbance estimate (:class:`SteadyStateTarget`: a Newton rootfinder on
   ``f(x_s, u_s + d) = 0``, controlled outputs at their set-points; when it has no solution
   within the bounds, the least-squares target of the shared layer, the steady state within
   the bounds nearest the set-points, counted as a target failure);
3. solves the collocation OCP (:class:`~mfpc_casadi.optimal_control.collocation.CollocationOCP`, built once at
   reset) as a parametric NLP, warm-started with the previous solution shifted by one control
   period, primal *and* dual, with IPOPT's ``warm_start_init_point``;
4. applies the first input. When IPOPT fails (any status other than solved / solved to an
   acceptable level) it applies the shared fallback
   (:class:`~mfpc_casadi.controllers.mpc_common.Fallback`: the previous successful plan, shifted
   to the current time, or the applied input held when there is none), and says so in
   ``signals`` and ``solver_log``; it never applies the input of a failed solve.

What is derived from the plant at reset is one frozen :class:`NMPCDesign` (:func:`nmpc_design`).
The model is the scenario's nominal plant, or the ``model`` setting (an identified or learned
model with states of its own; the run is seen in its terms through
:func:`~mfpc_casadi.controllers.mpc_common.model_view`).

Offset-free tracking (Pannocchia & Rawlings 2003): constant disturbances added to some inputs
(``f(x, u + d_u)``) and to some measured outputs (``y = x_y + d_y``), ``n_d = n_y`` in total,
estimated with the states (the ``disturbance_model`` setting). At a closed-loop steady state the
innovation vanishes, so the measured outputs equal the model's and hence the set-points.
Without the disturbance model a plant-model mismatch (the CSTR's unmeasured inlet-flow step)
leaves an offset.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, Mapping, Sequence

import casadi as ca
import numpy as np
import scipy.linalg

from mfpc_casadi.controllers.base import Controller, ControlSetup, Observation, settings_from
from mfpc_casadi.controllers.mpc_common import (DisturbanceModel, Fallback, LeastSquaresTarget, ModelView, MPCError,
                                                TargetMonitor, check_detectable, check_model_detectable, clear_solve,
                                                controlled_indices, knowledge_of, model_view, noise_std, output_matrix,
                                                record_estimates, record_solve, resolve_disturbance_model,
                                                target_violation, tightened_bounds)
from mfpc_casadi.controllers.mpc_settings import SHARED_FIELDS_DOC, MPCSettings
from mfpc_casadi.controllers.multistage import MultiStageOCP, check_uncertainty, scenario_tree
from mfpc_casadi.controllers.rti import QP_SOLVERS, BufferedCall, compiled_function, rti_solve, rti_solver
from mfpc_casadi.core.checks import weight_matrix
from mfpc_casadi.core.plant import Plant
from mfpc_casadi.core.plugin_options import check_plugin_options
from mfpc_casadi.model_free.optimal import OptimalControlError
from mfpc_casadi.optimal_control.collocation import IPOPT_STATUS_CODES, CollocationOCP, OCPSolution
from mfpc_casadi.optimal_control.observers import ExtendedKalmanFilter, ekf_update_function


class NMPCError(MPCError):
    """An NMPC setting does not fit the plant, the scenario or itself."""


@dataclass(frozen=True)
class NMPCSettings(MPCSettings):
    __doc__ = """Settings of :class:`NMPC`: the shared :class:`~mfpc_casadi.MPCSettings` and the collocation's.

    Attributes
    ----------""" + SHARED_FIELDS_DOC + """
    scheme : {"radau", "legendre"}
        Collocation scheme. Default: ``"radau"``.
    degree : int
        Collocation points per mesh interval, 1..9. Default: 3.
    intervals_per_period : int
        Mesh intervals per control period (the input is held over a control period). Default: 1.
    initial_std : float
        EKF initial standard deviation of the states and of the disturbances (> 0). Default: 1e-2.
    warm_start : bool or "primal"
        Warm-start each solve from the previous one: True (shifted primal and dual values,
        IPOPT's ``warm_start_init_point``), ``"primal"`` (shifted primal values only, as a plain
        initial guess; for comparison) or False (a flat guess at the current estimate).
        IPOPT's only (the real-time iteration always starts from the shifted solution).
        Default: True.
    uncertainty : mapping of str to sequence of float, optional
        Multi-stage robust NMPC (:mod:`~mfpc_casadi.controllers.multistage`): the values each
        uncertain model parameter may take (``{"dH": [-4e4, -5e4, -6e4]}``); the OCP becomes a
        scenario tree over them. The EKF, the disturbance model and the targets keep the model's
        nominal parameters. Default: None (the nominal OCP).
    robust_horizon : int
        Control periods at which the scenario tree branches (1..``n_horizon``); then each
        scenario's parameters stay constant. Default: 1 (only the first move is shared).
    scenario_weights : sequence of float, optional
        One positive weight per scenario (normalized to sum 1). Default: equal weights.
    scenario_offsets : bool
        Correct each scenario's model so that the nominal target is its steady state, which makes
        the tree offset-free (see :mod:`~mfpc_casadi.controllers.multistage`; False: the plain
        tree, as do-mpc's, which leaves an offset under a plant-model mismatch). Default: True.
    method : {"ipopt", "rti"}
        How the OCP is solved at each control instant. ``"ipopt"``: the collocation NLP, solved
        to convergence by IPOPT. ``"rti"``: real-time iteration (:mod:`mfpc_casadi.controllers.rti`):
        ``max_iterations`` Gauss–Newton SQP iterations on the multiple-shooting problem (the
        model's RK4 over each mesh interval; ``scheme`` and ``degree`` do not apply), linearized
        at the shifted previous solution before the measurement, one QP per iteration by
        ``qp_solver``; ``solver_options`` are then that plugin's. Type: str. Default: ``"ipopt"``.
    max_iterations : int or None
        SQP iterations per control instant with ``method="rti"`` (>= 1; 1 is the real-time
        iteration proper, more approach the converged multiple-shooting solution). None: 1.
        An error with ``method="ipopt"`` (IPOPT's own limit is ``solver_options={"ipopt.max_iter": n}``).
        Type: int. Default: None.
    qp_solver : str
        The CasADi ``conic`` plugin of the real-time iteration's QPs: ``"qrqp"``, ``"qpoases"``,
        ``"hpipm"``, ``"osqp"`` or ``"daqp"`` (HPIPM refuses the sparse QP and DAQP needs a
        positive definite Hessian: :mod:`mfpc_casadi.controllers.rti`). Type: str. Default: ``"qrqp"``.

    Examples
    --------
    >>> NMPCSettings(n_horizon=10, Q=[1e4, 0.0, 1e4], R=[1e-2, 1e2]).scheme
    'radau'
    """

    _error: ClassVar[type[ValueError]] = NMPCError

    scheme: str = "radau"
    degree: int = 3
    intervals_per_period: int = 1
    initial_std: float = 1e-2
    warm_start: bool | str = True
    uncertainty: Mapping[str, Sequence[float]] | None = None
    robust_horizon: int = 1
    scenario_weights: Sequence[float] | None = None
    scenario_offsets: bool = True
    method: str = "ipopt"
    max_iterations: int | None = None
    qp_solver: str = "qrqp"

    def __post_init__(self):
        super().__post_init__()
        # the scenario tree is one IPOPT NLP (a solver method without an NLP cannot take it)
        for name, value in zip(("uncertainty", "robust_horizon", "scenario_weights"), check_uncertainty(
                self.uncertainty, self.robust_horizon, self.scenario_weights, self.n_horizon, NMPCError)):
            object.__setattr__(self, name, value)
        if not isinstance(self.scenario_offsets, (bool, np.bool_)):
            raise NMPCError(f"scenario_offsets must be True or False, got {self.scenario_offsets!r}")
        if not (isinstance(self.intervals_per_period, (int, np.integer)) and self.intervals_per_period >= 1):
            raise NMPCError(f"intervals_per_period must be an integer >= 1, got {self.intervals_per_period!r}")
        if self.scheme not in ("radau", "legendre"):
            raise NMPCError(f"unknown collocation scheme {self.scheme!r}; use 'radau' or 'legendre'")
        if not (isinstance(self.degree, (int, np.integer)) and 1 <= self.degree <= 9):
            raise NMPCError(f"collocation degree must be an integer in 1..9, got {self.degree!r}")
        if self.warm_start not in (True, False, "primal"):
            raise NMPCError(f"warm_start must be True, False or 'primal', got {self.warm_start!r}")
        if not self.initial_std > 0:
            raise NMPCError(f"initial_std must be positive, got {self.initial_std}")
        self._check_method()

    def _check_method(self) -> None:
        """``method``, ``max_iterations`` and ``qp_solver`` fit together; the options fit the plugin."""
        if self.method not in ("ipopt", "rti"):
            raise NMPCError(f"unknown method {self.method!r}; use 'ipopt' (the collocation NLP by IPOPT) or 'rti' "
                            f"(real-time iteration)")
        k = self.max_iterations
        if k is not None and (isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1):
            raise NMPCError(f"max_iterations must be an integer >= 1 (SQP iterations per step), got {k!r}")
        if k is not None and self.method != "rti":
            raise NMPCError(f"max_iterations={k!r} is the real-time iteration's: use method='rti', or limit IPOPT "
                            f"with solver_options={{'ipopt.max_iter': {k!r}}}")
        if self.qp_solver not in QP_SOLVERS:
            raise NMPCError(f"unknown qp_solver {self.qp_solver!r}; use one of {', '.join(QP_SOLVERS)}")
        if self.method == "rti" and self.uncertainty is not None:
            # the scenario tree is one IPOPT NLP over every scenario's collocation transcription
            raise NMPCError("uncertainty (a multi-stage scenario tree) is solved by IPOPT: use method='ipopt' with it, "
                            "or drop uncertainty for the real-time iteration")
        if self.method == "rti":
            check_plugin_options("conic", self.qp_solver, self.solver_options, NMPCError)
        else:
            check_plugin_options("nlpsol", "ipopt", self.solver_options, NMPCError)


# ---------------------------------------------------------------------------- the steady-state target
class SteadyStateTarget:
    """The steady state ``(x_s, u_s)`` that puts the controlled outputs at their set-points.

    Solves ``f(x_s, u_s + Bd_u d) = 0``, ``y_c(x_s) + Cd_c d = sp`` (a Newton rootfinder; as many
    controlled outputs as inputs).

    Parameters
    ----------
    model : Plant
        The controller's model.
    Bd_u : numpy.ndarray
        ``(nu, nd)``: the input channel of each disturbance.
    Cd : numpy.ndarray
        ``(ny, nd)``: the output of each output disturbance.
    controlled : tuple of int
        Indices of the controlled outputs.
    bounds : tuple
        ``((x_lo, x_hi), (u_lo, u_hi))``: a target outside them is not a success.
    weights : sequence of float or None
        Weights of the controlled outputs in the least-squares target (default: 1 each).
    """

    def __init__(self, model: Plant, Bd_u: np.ndarray, Cd: np.ndarray, controlled: tuple[int, ...], bounds,
                 weights=None):
        nx, nu, nd = len(model.state_names), len(model.input_names), Bd_u.shape[1]
        self.model, self.bounds, self.p = model, bounds, model.param_vector()
        n_p = self.p.size
        C = output_matrix(model)
        z = ca.SX.sym("z", nx + nu)
        tp = ca.SX.sym("tp", n_p + nd + len(controlled))
        d = tp[n_p:n_p + nd]
        res = ca.vertcat(
            model.ode_function(z[:nx], z[nx:] + ca.DM(Bd_u) @ d, tp[:n_p]),
            ca.DM(C[list(controlled)]) @ z[:nx] + ca.DM(Cd[list(controlled)]) @ d - tp[n_p + nd:])
        self.residual = ca.Function("target_res", [z, tp], [res])
        self.rootfinder = ca.rootfinder("nmpc_target", "newton", self.residual,
                                        {"error_on_fail": False, "abstol": 1e-12, "max_iter": 50})
        # the root and its residual in one function called through its buffers: ~0.2 ms of calls and
        # numpy <-> CasADi conversions less. Not compiled: code generation does not take "newton", and
        # "fast_newton" (which it takes) solves some targets "newton" fails (the dH +20 % CSTR's
        # first ones): the robustness studies would change
        z0, tpm = ca.MX.sym("z0", nx + nu), ca.MX.sym("tp", tp.numel())
        zs = self.rootfinder(z0, tpm)
        self._root = BufferedCall(ca.Function("nmpc_target_root", [z0, tpm], [zs, self.residual(zs, tpm)]))
        (x_lo, x_hi), (u_lo, u_hi) = bounds
        self._lower = np.concatenate([x_lo, u_lo]).astype(float)
        self._upper = np.concatenate([x_hi, u_hi]).astype(float)
        self.least_squares = LeastSquaresTarget(
            self.residual, nx, np.ones(len(controlled)) if weights is None else weights,
            np.concatenate([x_lo, u_lo]).astype(float), np.concatenate([x_hi, u_hi]).astype(float))

    def solve(self, setpoints: np.ndarray, d: np.ndarray, guess: np.ndarray) -> tuple[np.ndarray, bool, str]:
        """``[x_s; u_s]``, whether it is a feasible target, and why not.

        When the steady-state equations have no solution within the bounds, the least-squares
        target (:class:`~mfpc_casadi.controllers.mpc_common.LeastSquaresTarget`: the steady state
        within the bounds nearest the set-points) is returned; it is not a success (the exact
        target failed). Should that fail too, a solution outside the bounds is returned (the
        OCP's constraints keep the plan feasible), else ``guess`` (the last target is kept).

        Parameters
        ----------
        setpoints : numpy.ndarray
            Set-points of the controlled outputs.
        d : numpy.ndarray
            Disturbance estimate.
        guess : numpy.ndarray
            Starting point of the Newton iteration (the last target).
        """
        tp = np.concatenate([self.p, d, setpoints])
        zs, resid = self._root(guess, tp)
        nx = len(self.model.state_names)
        if not (np.all(np.isfinite(zs)) and np.max(np.abs(resid)) < 1e-8):
            why = f"the steady-state equations have no solution for set-point(s) {setpoints.tolist()}"
        elif self._within_bounds(zs):
            return zs, True, ""
        else:
            why = target_violation(zs[:nx], zs[nx:], *self.bounds, [*self.model.state_names, *self.model.input_names])
            if not why:
                return zs, True, ""
            why = f"the target for set-point(s) {setpoints.tolist()} has {why}, outside the bounds"
        z_ls, found = self.least_squares.solve(tp, guess)
        if found:
            return z_ls, False, f"{why}; the least-squares target is used"
        if np.all(np.isfinite(zs)) and np.max(np.abs(resid)) < 1e-8:
            return zs, False, why  # outside the bounds: the OCP's constraints keep the plan feasible
        return guess, False, f"{why}; the last target is kept"

    def _within_bounds(self, zs: np.ndarray) -> bool:
        """:func:`target_violation` finds nothing (its tolerance), vectorized: the usual case costs ~2 us."""
        tol = 1e-9 * np.maximum(1.0, np.abs(zs))
        return bool(np.all((zs >= self._lower - tol) & (zs <= self._upper + tol)))


# ---------------------------------------------------------------------------- the design
@dataclass(frozen=True, eq=False)
class NMPCDesign:
    """Everything :class:`NMPC` derives from the plant and the run at reset.

    Attributes
    ----------
    model : Plant
        The controller's model.
    p : numpy.ndarray
        Its (nominal) parameter vector.
    controlled : tuple of int
        Indices of the controlled outputs.
    x_bounds, u_bounds : (lower, upper) arrays
        The plant's bounds tightened by the settings.
    Q, R : numpy.ndarray
        Stage weights of the OCP: ``Q`` on the states (``C' Q_y C``), ``R`` on the inputs.
    rate_weight, terminal_weight : numpy.ndarray or None
        Move and terminal weights of the OCP.
    disturbance_model : DisturbanceModel
        The disturbances estimated (``"auto"`` resolved; empty without).
    Bd_u, Cd : numpy.ndarray
        ``(nu, nd)`` input channel and ``(ny, nd)`` output of each disturbance.
    intervals_per_period : int
        Mesh intervals per control period.
    n_intervals : int
        Mesh intervals of the horizon.
    control_period : float
        Time between moves.
    ocp : CollocationOCP or None
        The OCP, parameters ``(model parameters, input disturbances)``; None with ``method="rti"``
        (the real-time iteration builds its own multiple-shooting problem).
    target : SteadyStateTarget
        The steady-state target problem.
    """

    model: Plant
    p: np.ndarray
    controlled: tuple[int, ...]
    x_bounds: tuple[np.ndarray, np.ndarray]
    u_bounds: tuple[np.ndarray, np.ndarray]
    Q: np.ndarray
    R: np.ndarray
    rate_weight: np.ndarray | None
    terminal_weight: np.ndarray | None
    disturbance_model: DisturbanceModel
    Bd_u: np.ndarray
    Cd: np.ndarray
    intervals_per_period: int
    n_intervals: int
    control_period: float
    ocp: CollocationOCP | None
    target: SteadyStateTarget


def nmpc_design(settings: NMPCSettings, setup: ControlSetup) -> NMPCDesign:
    """Build the :class:`NMPCDesign` of ``settings`` for the run ``setup`` describes.

    Parameters
    ----------
    settings : NMPCSettings
        The controller's settings.
    setup : ControlSetup
        The run in the model's terms (model, control period, initial state and input, set-points,
        input bounds): :attr:`ModelView.setup <mfpc_casadi.controllers.mpc_common.ModelView>`.
    """
    s, model = settings, setup.model
    u_bounds = tightened_bounds("input", model.input_names, setup.input_lower, setup.input_upper,
                                s.input_bounds, NMPCError)
    x_bounds = tightened_bounds("state", model.state_names, *model.bounds_array("state"), s.state_bounds, NMPCError)
    controlled = controlled_indices(model, s.controlled_outputs, setup.setpoint_preview(np.array([0.0]))[0], NMPCError)
    if len(controlled) != len(model.input_names):
        raise NMPCError(
            f"the steady-state target needs as many controlled outputs as inputs: {len(controlled)} outputs "
            f"{[model.output_names[i] for i in controlled]} with set-points for {len(model.input_names)} inputs "
            f"{list(model.input_names)}")
    A, B = model.jacobians(np.asarray(setup.x0, dtype=float), np.asarray(setup.u0, dtype=float))
    if s.model is not None:  # a model of its own (hidden states?): can its estimator track it?
        check_model_detectable(model, A, NMPCError)
    Q, R, rate, terminal = _weights(s, model, A, B)
    dm = resolve_disturbance_model(s.disturbance_model, model, A, B, NMPCError)
    Bd_u, Cd = dm.input_map(model, NMPCError), dm.output_map(model, NMPCError)
    check_detectable(dm, A, B @ Bd_u, output_matrix(model), Cd, error=NMPCError)
    m = int(s.intervals_per_period)
    N = int(s.n_horizon) * m
    # the IPOPT method's NLP only: the real-time iteration never solves it (building it is most of a reset)
    ocp = None if s.method == "rti" else _collocation_ocp(model, s, Bd_u, N, setup.control_period, x_bounds,
                                                          u_bounds, (Q, R, rate, terminal))
    q_out = np.diag(weight_matrix("Q", s.Q, len(model.output_names), error=NMPCError))[list(controlled)]
    target = SteadyStateTarget(model, Bd_u, Cd, controlled, (x_bounds, u_bounds), np.where(q_out > 0, q_out, 1.0))
    return NMPCDesign(
        model=model, p=model.param_vector(), controlled=controlled, x_bounds=x_bounds, u_bounds=u_bounds, Q=Q, R=R,
        rate_weight=rate, terminal_weight=terminal, disturbance_model=dm, Bd_u=Bd_u, Cd=Cd, intervals_per_period=m,
        n_intervals=N, control_period=setup.control_period, ocp=ocp, target=target)


def _weights(s: NMPCSettings, model: Plant, A: np.ndarray, B: np.ndarray):
    """The OCP's weights: ``Q`` on the outputs as ``C' Q C`` on the states; ``"lqr"`` from the CARE."""
    nx, nu, ny = len(model.state_names), len(model.input_names), len(model.output_names)
    C = output_matrix(model)
    Q = C.T @ weight_matrix("Q", s.Q, ny, error=NMPCError) @ C
    R = weight_matrix("R", s.R, nu, error=NMPCError)
    rate = weight_matrix("rate_weight", s.rate_weight, nu, allow_none=True, error=NMPCError)
    if isinstance(s.terminal_weight, str):  # "lqr": the continuous-time Riccati cost-to-go at (x0, u0)
        try:
            terminal = scipy.linalg.solve_continuous_are(A, B, Q, R)
        except (np.linalg.LinAlgError, ValueError) as err:
            raise NMPCError(f"no LQR terminal weight for the model linearized at the initial point: {err}") from None
    else:
        terminal = weight_matrix("terminal_weight", s.terminal_weight, nx, allow_none=True, error=NMPCError)
    return Q, R, rate, terminal


def _collocation_ocp(model: Plant, s: NMPCSettings, Bd_u: np.ndarray, N: int, period: float,
                     x_bounds, u_bounds, weights) -> CollocationOCP:
    """The OCP on ``f(x, u + Bd_u d, p)``, its parameters the model parameters and ``d``."""
    nx, nu, nd = len(model.state_names), len(model.input_names), Bd_u.shape[1]
    n_p = model.param_vector().size
    m = int(s.intervals_per_period)
    xs, us = ca.SX.sym("x", nx), ca.SX.sym("u", nu)
    pp = ca.SX.sym("p", n_p + nd)
    xdot = model.ode_function(xs, us + ca.DM(Bd_u) @ pp[n_p:], pp[:n_p])
    f = ca.Function("nmpc_model", [xs, us, pp], [xdot])
    Q, R, rate, terminal = weights
    if s.uncertainty is not None:  # multi-stage: the same OCP, one copy per scenario of the tree
        return _multistage_ocp(model, s, f, N * period / m, N, x_bounds, u_bounds, weights)
    try:
        return CollocationOCP(
            f, horizon=N * period / m, n_intervals=N, degree=s.degree, scheme=s.scheme,
            input_mode="piecewise_constant", intervals_per_input=m, state_bounds=x_bounds, input_bounds=u_bounds,
            Q=Q, R=R, rate_weight=rate, terminal_weight=terminal,
            solver_options=s.solver_options if s.method == "ipopt" else None)
    except OptimalControlError as err:
        raise NMPCError(str(err)) from None


def _multistage_ocp(model: Plant, s: NMPCSettings, f: ca.Function, horizon: float, N: int, x_bounds, u_bounds,
                    weights) -> MultiStageOCP:
    """The scenario tree of ``s.uncertainty`` over the OCP on ``f`` (parameters: the model's, then ``d``)."""
    unknown = [n for n in s.uncertainty if n not in model.param_names]
    if unknown:
        raise NMPCError(f"uncertainty names {unknown}, not parameters of the model {model.name!r}; "
                        f"its parameters are {list(model.param_names)}")
    index = [model.param_names.index(n) for n in s.uncertainty]
    Q, R, rate, terminal = weights
    try:
        return MultiStageOCP(
            f, scenario_tree(s.uncertainty, s.robust_horizon, s.scenario_weights), index,
            model.param_vector()[index], horizon, N, degree=s.degree, scheme=s.scheme,
            intervals_per_input=int(s.intervals_per_period), state_bounds=x_bounds, input_bounds=u_bounds, Q=Q, R=R,
            rate_weight=rate, terminal_weight=terminal, scenario_offsets=s.scenario_offsets,
            solver_options=s.solver_options)
    except OptimalControlError as err:
        raise NMPCError(str(err)) from None


def nmpc_observer(settings: NMPCSettings, design: NMPCDesign, setup: ControlSetup) -> ExtendedKalmanFilter:
    """The EKF on the disturbance-augmented model ``(x, d)`` over one measurement sample.

    Parameters
    ----------
    settings : NMPCSettings
        Noise standard deviations and the initial spread.
    design : NMPCDesign
        The model and its disturbances.
    setup : ControlSetup
        The sample time and the model's initial state (the run in the model's terms).
    """
    s, model, dm = settings, design.model, design.disturbance_model
    nx, nu, nd = len(model.state_names), len(model.input_names), dm.size
    step = model.stepper(setup.sample_time)
    za, ua = ca.SX.sym("za", nx + nd), ca.SX.sym("ua", nu)
    xn = step(za[:nx], ua + ca.DM(design.Bd_u) @ za[nx:], ca.DM(model.param_vector()))
    zn = ca.vertcat(xn, za[nx:])
    transition = ca.Function("ekf_predict", [za, ua], [zn, ca.jacobian(zn, za)])
    qw = noise_std("process_noise_std", s.process_noise_std, model.state_names, error=NMPCError)
    qd = noise_std("disturbance_noise_std", s.disturbance_noise_std, dm.names, error=NMPCError) if nd else np.zeros(0)
    rv = noise_std("measurement_noise_std", s.measurement_noise_std, model.output_names, positive=True, error=NMPCError)
    H, Qn, Rn = np.hstack([output_matrix(model), design.Cd]), np.diag(np.concatenate([qw, qd]) ** 2), np.diag(rv**2)
    # the whole update as one compiled call (the real-time iteration's machinery: cache, fallback);
    # at every sample it is most of an RTI step's time otherwise
    fused, _ = compiled_function(ekf_update_function(transition, H, Qn, Rn))
    fused = BufferedCall(fused)
    return ExtendedKalmanFilter(
        transition, H=H, process_cov=Qn, measurement_cov=Rn,
        z0=np.concatenate([np.asarray(setup.x0, dtype=float), np.zeros(nd)]), P0=np.eye(nx + nd) * s.initial_std**2,
        fused_update=fused)


# ---------------------------------------------------------------------------- the controller
class NMPC(Controller):
    """Nonlinear MPC on the full model, by direct collocation and IPOPT (or real-time iteration: ``method``).

    Parameters
    ----------
    settings : NMPCSettings, optional
        Start from these settings (default ``NMPCSettings()``).
    **fields
        Fields of :class:`NMPCSettings` that replace the settings' (``NMPC(n_horizon=20,
        Q=[1, 0, 1])``); an unknown name is an :class:`NMPCError` listing the valid ones.

    Notes
    -----
    The model is the ``model`` setting, or ``setup.model`` (the nominal plant handed over at
    reset); its input bounds and state bounds are constraints of the OCP. A model of its own
    (a learned one, with other states) sees the scenario through ``view_``: the measured
    outputs and set-points mapped to its outputs by name, its own initial state; the estimates
    ``<state>_hat`` then carry its state names. After a run, ``solver_log`` lists every solve
    (time, status, iterations, success, whether the fallback was applied) and ``signals`` hold
    ``solver_status`` (IPOPT's numeric code, 0 = solved), ``solver_iterations``,
    ``solver_success``, ``fallback`` and ``target_success`` at control instants (NaN between),
    plus the estimates ``<state>_hat`` and ``<input or output>_disturbance``, ``estimator_ok``,
    ``<output>_missing`` and the targets ``<input>_target`` (:mod:`mfpc_casadi.core.signals`).

    Fallback on a failed solve (IPOPT status other than solved / acceptable, or an exception):
    the move planned for now by the last successful solve; once that plan is used up (after
    ``n_horizon`` failures in a row), the input applied last is held.

    Examples
    --------
    >>> import mfpc_casadi as mc
    >>> from mfpc_casadi import plants
    >>> nmpc = mc.NMPC(n_horizon=10, Q=[1e4, 0, 1e4], R=[1e-2, 1e2])
    >>> res = mc.simulate(plants.cstr(), nmpc, plants.cstr_scenario(duration=3.0))
    >>> nmpc.horizon                     # 10 control periods of 1 min
    10.0
    """

    name = "NMPC"
    knowledge = "full model"

    def __init__(self, settings: NMPCSettings | None = None, **fields):
        super().__init__()
        self.settings: NMPCSettings = settings_from(NMPCSettings, settings, fields, "NMPC")
        own = "full model" if self.settings.model is None else f"its own model {self.settings.model.name!r}"
        if self.settings.uncertainty:  # the tree knows how far each parameter may be off: more than a model
            own += f" + ranges of {', '.join(self.settings.uncertainty)}"
        self.knowledge = knowledge_of(own, self.settings.preview)
        self.view_: ModelView | None = None
        self.design_: NMPCDesign | None = None
        self.observer: ExtendedKalmanFilter | None = None
        self.fallback = Fallback()
        self.solver_log: list[dict] = []
        self.rti_ = None

    def _reset(self, setup: ControlSetup) -> None:
        s = self.settings
        self.view_ = model_view(s.model, s.initial_state, s.controlled_outputs, setup, NMPCError)
        run = self.view_.setup  # the run in the model's terms
        self.design_ = nmpc_design(s, run)
        self.observer = nmpc_observer(s, self.design_, run)
        self.rti_ = rti_solver(s, self.design_, run) if s.method == "rti" else None
        self._target_guess = np.concatenate([run.x0, run.u0]).astype(float)
        self.fallback = Fallback()
        self.solver_log = []
        self._target_monitor = TargetMonitor(self.name)

    @property
    def horizon(self) -> float | None:
        """The horizon as a time, ``n_horizon * control_period`` (None before a run)."""
        return None if self.setup is None else self.settings.n_horizon * self.setup.control_period

    @property
    def ocp(self) -> CollocationOCP | None:
        """The collocation OCP of the current run (None before a run, and with ``method="rti"``)."""
        return None if self.design_ is None else self.design_.ocp

    @property
    def plan(self) -> OCPSolution | None:
        """The last successful OCP solution (what the fallback shifts), or None."""
        return self.fallback.solution

    # ---------------------------------------------------------------- step
    def step(self, obs: Observation) -> np.ndarray | None:
        # an implausible measurement is a dropout for the EKF; then the model's outputs, by name
        obs = self.view_.observe(self.screen(obs))
        des = self.design_
        ok = self.observer.update(obs.y, obs.u_applied if obs.k > 0 else None)
        nx = len(des.model.state_names)
        xhat, dhat = self.observer.z[:nx], self.observer.z[nx:]
        record_estimates(self.signals, des.model, xhat, des.disturbance_model, dhat, ok, self.dropouts,
                         self.setup.model.output_names)
        if not obs.control_instant:
            clear_solve(self.signals, with_status=True)
            return None
        x_ref, u_ref, x_ref_T, target_ok = self._targets(self._setpoint_rows(obs), dhat, obs.t)
        sol, entry = self._solve(xhat, dhat, x_ref, u_ref, x_ref_T, obs.u_applied)
        if entry["success"]:
            u = self.fallback.succeeded(sol.u_values, sol)
        else:
            u = self.fallback.failed(obs.u_applied)
        record_solve(self.signals, entry["success"], target_ok, des.model.input_names, u_ref[0],
                     status_code=entry.pop("status_code"), iterations=entry["iterations"])
        self.solver_log.append({"t": obs.t, **entry, "fallback": not entry["success"]})
        return np.clip(u, *des.u_bounds)

    def _setpoint_rows(self, obs: Observation) -> np.ndarray:
        """Set-points of the controlled outputs at each mesh interval's midpoint and at the end."""
        des = self.design_
        N, h = des.n_intervals, des.control_period / des.intervals_per_period
        ctrl = list(des.controlled)
        if self.settings.preview:
            times = obs.t + np.concatenate([(np.arange(N) + 0.5) * h, [N * h]])
            sp = np.array(np.atleast_2d(self.view_.setup.setpoint_preview(times))[:, ctrl], dtype=float)
        else:
            sp = np.tile(np.asarray(obs.setpoint, dtype=float)[ctrl], (N + 1, 1))
        for k in range(1, sp.shape[0]) if not np.all(np.isfinite(sp)) else ():
            # a set-point missing later in the preview: keep the previous one
            sp[k] = np.where(np.isfinite(sp[k]), sp[k], sp[k - 1])
        if not np.all(np.isfinite(sp[0])):
            raise NMPCError(f"no set-point for a controlled output at t = {obs.t:g}")
        return sp

    def _targets(self, sp: np.ndarray, dhat: np.ndarray, t: float):
        """State and input references per interval, the terminal state reference, feasibility."""
        des = self.design_
        N, nx = des.n_intervals, len(des.model.state_names)
        if (sp == sp[0]).all():  # one set-point over the horizon (no preview, or a flat one): one target
            zs, target_ok, why = des.target.solve(sp[0], dhat, self._target_guess)
            self._target_guess = zs
            self._target_monitor.record(target_ok, t, why, stacklevel=5)
            return np.tile(zs[:nx], (N, 1)), np.tile(zs[nx:], (N, 1)), zs[:nx], target_ok
        targets, target_ok, why = {}, True, ""
        # the distinct rows in np.unique's (lexicographic) order, without its cost (a tenth of a step)
        for row in sorted(set(map(tuple, sp.tolist()))):
            zs, ok, reason = des.target.solve(np.array(row), dhat, self._target_guess)
            self._target_guess = zs
            target_ok, why = target_ok and ok, why or reason
            targets[row] = zs
        self._target_monitor.record(target_ok, t, why, stacklevel=5)
        Z = np.array([targets[r] for r in map(tuple, sp.tolist())])
        return Z[:N, :nx], Z[:N, nx:], Z[N, :nx], target_ok

    def _solve(self, xhat, dhat, x_ref, u_ref, x_ref_T, u_applied) -> tuple[OCPSolution | None, dict]:
        """One OCP solve, warm-started from the last good plan when there is one; never raises."""
        if self.rti_ is not None:
            return rti_solve(self.rti_, xhat, dhat, x_ref, u_ref, x_ref_T, u_applied)
        des, ocp, mode = self.design_, self.design_.ocp, self.settings.warm_start
        p_ocp = np.concatenate([des.p, dhat])  # output disturbances: zero columns in the model
        warm, shift = None, 0
        if mode and self.fallback.solution is not None:
            shift = des.intervals_per_period * (self.fallback.periods_since_success + 1)
            warm = self.fallback.solution if shift < des.n_intervals else None
        try:
            if warm is None or mode == "primal":
                guess = ocp.initial_guess(xhat, u_applied) if warm is None else ocp.shifted_guess(warm, shift, xhat)
                sol = ocp.solve(xhat, p_ocp, x_ref, u_ref, x_ref_T, u_prev=u_applied, guess=guess)
            else:
                sol = ocp.solve(xhat, p_ocp, x_ref, u_ref, x_ref_T, u_prev=u_applied, warm_start=warm, shift=shift)
        except (RuntimeError, OptimalControlError) as err:
            # CasADi raised (e.g. a NaN in a function evaluation): a failed solve like any other
            return None, {"status": f"exception: {err}".splitlines()[0][:200], "iterations": -1, "success": False,
                          "warm": warm is not None, "solve_time": math.nan,
                          "status_code": IPOPT_STATUS_CODES["NonIpopt_Exception_Thrown"]}
        return sol, {"status": sol.status, "iterations": sol.iterations, "success": sol.success, "warm": sol.warm,
                     "solve_time": sol.solve_time, "status_code": sol.status_code}

    # ---------------------------------------------------------------- pickling
    #: What a run builds at ``reset`` (the OCP and its solver, the targets, the EKF, the RTI's
    #: compiled functions, the plan and the solver log), which a pickle leaves out.
    _RUN_STATE = ("setup", "signals", "_plausible_y", "dropouts", "view_", "design_", "observer", "rti_", "fallback",
                  "solver_log", "_target_guess", "_target_monitor")

    def __getstate__(self) -> dict:
        # A run's CasADi symbols, solvers and call buffers do not pickle, and the next reset builds
        # them again from the settings: a pickle is the controller before its run.
        return {k: v for k, v in self.__dict__.items() if k not in self._RUN_STATE}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.setup, self.signals = None, {}
        self.view_ = self.design_ = self.observer = self.rti_ = None
        self.fallback, self.solver_log = Fallback(), []

    def __repr__(self) -> str:
        s = self.settings
        if s.method == "rti":  # multiple shooting: the collocation scheme does not apply
            how = f"method='rti', max_iterations={s.max_iterations or 1}, qp_solver={s.qp_solver!r}"
        else:
            how = f"{s.scheme} degree {s.degree}"
        tree = "" if s.uncertainty is None else (
            f", scenario tree over {', '.join(f'{k} {list(v)}' for k, v in s.uncertainty.items())}, "
            f"robust_horizon={s.robust_horizon}")
        return f"NMPC(n_horizon={s.n_horizon}, {how}{tree}, disturbance_model={s.disturbance_model!r})"
