"""Linearized MPC: the model-based reference built with python-control and a CasADi QP.

The plant is linearized at a steady state (:meth:`~mfpc_casadi.core.plant.Plant.linearize`),
discretized with a zero-order hold at the control period (``control.c2d``), and controlled by
a condensed quadratic program solved with CasADi's ``conic`` interface (qpOASES by default),
built once and re-solved every control period. The terminal weight is by default the discrete
LQR cost-to-go (the Riccati solution from ``control.dlqr``), so without active constraints (and
without a rate weight) the first move *is* the LQR feedback ``-K x`` for any horizon. State
bounds are soft by default (an exact penalty: the hard solution whenever one exists, a feasible
QP always).

Offset-free tracking follows Pannocchia & Rawlings (2003): the model is augmented with
integrating disturbances ``d`` (``x+ = A x + B u + Bd d``, ``y = C x + Cd d``, ``d+ = d``; the
shared :class:`~mfpc_casadi.DisturbanceModel`), a steady-state Kalman filter (``control.dlqe``;
:class:`~mfpc_casadi.optimal_control.observers.SteadyStateKalmanFilter`) estimates ``(x, d)``, and a
steady-state target ``(xs, us)`` is recomputed from the set-points and ``d`` at every step
(the least-squares one when the exact target lies outside the bounds: Muske & Badgwell 2002).
With as many disturbances as measured outputs (and the augmented system detectable), the
controlled outputs reach their set-points despite constant unmeasured disturbances and model
mismatch.

What is derived from the plant is one frozen :class:`LinearMPCDesign` (:func:`linear_mpc_design`),
for the scenario's nominal plant or the ``model`` setting (a model with states of its own, seen
through :func:`~mfpc_casadi.controllers.mpc_common.model_view`; the operating point is then its).
All quantities inside are deviations from the operating point; inputs returned are absolute.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, Mapping, Sequence

import casadi as ca
import numpy as np

from mfpc_casadi.controllers.base import Controller, ControlSetup, Observation, settings_from
from mfpc_casadi.controllers.mpc_common import (DisturbanceModel, Fallback, LeastSquaresTarget, ModelView, MPCError,
                                                TargetMonitor, check_detectable, check_model_detectable, clear_solve,
                                                controlled_indices, knowledge_of, model_view, noise_std,
                                                record_estimates, record_solve, resolve_disturbance_model,
                                                target_violation, tightened_bounds)
from mfpc_casadi.controllers.mpc_settings import SHARED_FIELDS_DOC, MPCSettings
from mfpc_casadi.core import signals
from mfpc_casadi.core.checks import weight_matrix
from mfpc_casadi.core.conic import QUIET_OPTIONS, silenced_stdout
from mfpc_casadi.core.plant import Plant
from mfpc_casadi.core.plugin_options import check_plugin_options
from mfpc_casadi.optimal_control.observers import SteadyStateKalmanFilter


class LinearMPCError(MPCError):
    """A LinearMPC setting does not fit the plant (the message names the bad value)."""


# ---------------------------------------------------------------------------- settings
@dataclass(frozen=True)
class LinearMPCSettings(MPCSettings):
    __doc__ = """Settings of :class:`LinearMPC`: the shared :class:`~mfpc_casadi.MPCSettings` and the QP's.

    In LinearMPC the estimator sample is the control period (the Kalman filter runs at control
    instants), ``R`` must be positive definite, and ``terminal_weight`` defaults to ``"lqr"``.

    Attributes
    ----------""" + SHARED_FIELDS_DOC + """
    state_constraints : bool
        Impose the plant's state bounds on the predicted states ``x_1..x_N``. Default: True.
    state_constraint_penalty : float or None
        Exact-penalty weight of soft state bounds (see :class:`CondensedQP`); None: hard
        bounds (a state outside them that no input can bring back makes the QP infeasible).
        Default: 1e4.
    input_target_weight : sequence or None
        Diagonal weight of ``us`` in the steady-state target problem (used when there are
        more inputs than controlled outputs); None: the diagonal of ``R``.
    solver : str
        CasADi ``conic`` plugin (``"qpoases"``, ``"osqp"``, ``"hpipm"``, ``"daqp"``, ...).
        Default: ``"qpoases"``.
    steady_state_tol : float
        Largest accepted ``|dx/dt|`` at the operating point, relative to ``max(1, |x|)``
        per state, in the plant's units per time unit. Default: 1e-6.

    Examples
    --------
    >>> LinearMPCSettings(n_horizon=10).terminal_weight
    'lqr'
    """

    _error: ClassVar[type[ValueError]] = LinearMPCError

    terminal_weight: str | float | Sequence[float] | np.ndarray | None = "lqr"
    state_constraints: bool = True
    state_constraint_penalty: float | None = 1e4
    input_target_weight: Sequence[float] | None = None
    solver: str = "qpoases"
    steady_state_tol: float = 1e-6

    def __post_init__(self):
        super().__post_init__()
        arr = np.asarray(self.R, dtype=float)
        weight_matrix("R", self.R, 1 if arr.ndim == 0 else arr.shape[0], definite=True, error=LinearMPCError)
        if not (self.steady_state_tol > 0):
            raise LinearMPCError(f"steady_state_tol must be positive, got {self.steady_state_tol}")
        if self.state_constraint_penalty is not None and not self.state_constraint_penalty > 0:
            raise LinearMPCError(f"the state-constraint penalty must be positive, got {self.state_constraint_penalty}")
        if isinstance(self.solver, str) and ca.has_conic(self.solver):  # an unknown plugin is named at reset
            check_plugin_options("conic", self.solver, self.solver_options, LinearMPCError)


# ---------------------------------------------------------------------------- the design
def prediction_matrices(A: np.ndarray, B: np.ndarray, N: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``Phi, Gamma, Psi`` with ``[x_1; ...; x_N] = Phi x_0 + Gamma [u_0; ...; u_{N-1}] + Psi w``
    for ``x_{k+1} = A x_k + B u_k + w`` (``w`` constant)."""
    nx, nu = B.shape
    Phi = np.zeros((N * nx, nx))
    Gamma = np.zeros((N * nx, N * nu))
    Psi = np.zeros((N * nx, nx))
    Ak = np.eye(nx)
    powers = [np.eye(nx)]
    for k in range(N):
        Ak = A @ Ak
        powers.append(Ak)
    for k in range(N):  # row block k holds x_{k+1}
        Phi[k * nx:(k + 1) * nx] = powers[k + 1]
        Psi[k * nx:(k + 1) * nx] = sum(powers[: k + 1])
        for j in range(k + 1):
            Gamma[k * nx:(k + 1) * nx, j * nu:(j + 1) * nu] = powers[k - j] @ B
    return Phi, Gamma, Psi


@dataclass(frozen=True, eq=False)
class LinearMPCDesign:
    """Everything :class:`LinearMPC` derives from the plant (deviation coordinates).

    Attributes
    ----------
    sysd : control.StateSpace
        ZOH discretization of the linearization at the operating point (``dt`` = control period).
    A, B, C : numpy.ndarray
        Its matrices.
    disturbance_model : DisturbanceModel
        The disturbances estimated (``"auto"`` resolved; empty without).
    Bd, Cd : numpy.ndarray
        Their matrices (no columns without a disturbance model).
    Q : numpy.ndarray
        State weight ``C' Q_y C`` of the settings' output weight ``Q_y``.
    R : numpy.ndarray
        Input weight.
    P : numpy.ndarray
        Terminal weight (the weight of ``x_N``).
    rate_weight : numpy.ndarray or None
        Weight of the input moves.
    K : numpy.ndarray
        LQR gain for ``(A, B, Q, R)`` (``u = -K x``), from ``control.dlqr``.
    L : numpy.ndarray
        Kalman filter gain of the augmented state ``(x, d)`` in *filter* form:
        ``xa(k|k) = xa(k|k-1) + L (y_k - Ca xa(k|k-1))``.
    x_op, u_op, y_op : numpy.ndarray
        The operating point.
    controlled : tuple of int
        Indices of the controlled outputs in ``plant.output_names``.
    target_map : numpy.ndarray
        The linear map of the target problem (:meth:`target`).
    x_bounds, u_bounds : (lower, upper) arrays
        The plant's bounds tightened by the settings (absolute values).
    least_squares : LeastSquaresTarget or None
        The least-squares target used when the exact one lies outside the bounds (:meth:`target`).
    """

    sysd: object
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    disturbance_model: DisturbanceModel
    Bd: np.ndarray
    Cd: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    P: np.ndarray
    rate_weight: np.ndarray | None
    K: np.ndarray
    L: np.ndarray
    x_op: np.ndarray
    u_op: np.ndarray
    y_op: np.ndarray
    controlled: tuple[int, ...]
    target_map: np.ndarray
    x_bounds: tuple[np.ndarray, np.ndarray]
    u_bounds: tuple[np.ndarray, np.ndarray]

    least_squares: LeastSquaresTarget | None = None

    def __getstate__(self) -> dict:
        # python-control's StateSpace holds local functions, which do not pickle: its definition does
        state = dict(self.__dict__)
        sysd = state.pop("sysd")
        state["sysd_definition"] = dict(A=sysd.A, B=sysd.B, C=sysd.C, D=sysd.D, dt=sysd.dt, states=sysd.state_labels,
                                        inputs=sysd.input_labels, outputs=sysd.output_labels, name=sysd.name)
        return state

    def __setstate__(self, state: dict) -> None:
        import control

        state = dict(state)
        definition = state.pop("sysd_definition")
        self.__dict__.update(state)
        object.__setattr__(self, "sysd", control.ss(
            definition.pop("A"), definition.pop("B"), definition.pop("C"), definition.pop("D"), definition.pop("dt"),
            **definition))

    def target(self, r_dev: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Steady-state target ``(xs, us)`` (deviations) for controlled-output set-points ``r_dev``.

        Solves ``xs = A xs + B us + Bd d``, ``y_c(xs, d) = r`` exactly (minimal weighted
        ``|us|`` when inputs outnumber controlled outputs); when that target lies outside the
        bounds, the steady state within them nearest the set-points (:attr:`least_squares`).

        Parameters
        ----------
        r_dev : numpy.ndarray
            Set-points of the controlled outputs, as deviations from the operating point.
        d : numpy.ndarray
            Disturbance estimate.
        """
        xs, us = self.exact_target(r_dev, d)
        if self.least_squares is None or not target_violation(xs + self.x_op, us + self.u_op, self.x_bounds,
                                                              self.u_bounds, [""] * (xs.size + us.size)):
            return xs, us
        z, found = self.least_squares.solve(np.concatenate([d, r_dev]), np.concatenate([xs, us]))
        nx = self.A.shape[0]
        return (z[:nx], z[nx:]) if found else (xs, us)

    def exact_target(self, r_dev: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The exact target of :meth:`target`, within the bounds or not.

        Parameters
        ----------
        r_dev : numpy.ndarray
            Set-points of the controlled outputs, as deviations from the operating point.
        d : numpy.ndarray
            Disturbance estimate.
        """
        nx = self.A.shape[0]
        Hc = np.eye(self.C.shape[0])[list(self.controlled)]
        rhs = np.concatenate([self.Bd @ d, r_dev - Hc @ self.Cd @ d])
        z = self.target_map @ rhs
        return z[:nx], z[nx:]


def linear_mpc_design(settings: LinearMPCSettings, operating_point: Mapping[str, float], plant: Plant,
                      control_period: float, controlled_outputs: Sequence[str] | None = None) -> LinearMPCDesign:
    """Linearize, discretize, and derive the weights, the Kalman gain and the target map.

    Parameters
    ----------
    settings : LinearMPCSettings
        The controller's settings.
    operating_point : mapping
        A steady state of ``plant``: every state and input by name.
    plant : Plant
        The controller's model.
    control_period : float
        ZOH period, in the plant's time unit.
    controlled_outputs : sequence of str, optional
        Overrides ``settings.controlled_outputs``; default: all measured outputs.
    """
    import control

    s = settings
    if not (control_period > 0 and math.isfinite(control_period)):
        raise LinearMPCError(f"control_period must be positive, got {control_period}")
    ny, nu = len(plant.output_names), len(plant.input_names)
    x_op, u_op = _operating_point(plant, operating_point, s.steady_state_tol)
    sysd = control.c2d(plant.linearize(x_op, u_op, allow_drift=True), control_period, method="zoh")
    A, B, C = (np.asarray(M, dtype=float) for M in (sysd.A, sysd.B, sysd.C))
    Q = C.T @ weight_matrix("Q", s.Q, ny, error=LinearMPCError) @ C
    R = weight_matrix("R", s.R, nu, definite=True, error=LinearMPCError)
    A_c, B_c = plant.jacobians(x_op, u_op)
    if s.model is not None and plant is s.model:  # a model of its own (hidden states?): can the filter track it?
        check_model_detectable(plant, A_c, LinearMPCError)
    dm = resolve_disturbance_model(s.disturbance_model, plant, A_c, B_c, LinearMPCError)
    Bd, Cd = dm.matrices(plant, B, LinearMPCError)
    check_detectable(dm, A, Bd, C, Cd, discrete=True, error=LinearMPCError)
    K, P = _terminal_weight(s.terminal_weight, A, B, Q, R)
    names = controlled_outputs if controlled_outputs is not None else (s.controlled_outputs or plant.output_names)
    controlled = controlled_indices(plant, names, np.zeros(ny), LinearMPCError)
    u_bounds = tightened_bounds("input", plant.input_names, *plant.bounds_array("input"), s.input_bounds,
                                LinearMPCError)
    x_bounds = tightened_bounds("state", plant.state_names, *plant.bounds_array("state"), s.state_bounds,
                                LinearMPCError)
    return LinearMPCDesign(
        sysd=sysd, A=A, B=B, C=C, disturbance_model=dm, Bd=Bd, Cd=Cd, Q=Q, R=R, P=P,
        rate_weight=weight_matrix("rate_weight", s.rate_weight, nu, allow_none=True, error=LinearMPCError),
        K=np.asarray(K, float), L=_kalman_gain(s, plant, dm, A, Bd, C, Cd), x_op=x_op, u_op=u_op,
        y_op=x_op[plant.output_indices], controlled=controlled,
        target_map=_target_map(A, B, C, controlled, np.diag(_input_target_weight(s, R))),
        x_bounds=x_bounds, u_bounds=u_bounds,
        least_squares=_least_squares_target(A, B, C, Bd, Cd, controlled, np.diag(weight_matrix(
            "Q", s.Q, ny, error=LinearMPCError)), (x_bounds, u_bounds), (x_op, u_op)))


def _least_squares_target(A, B, C, Bd, Cd, controlled, q_out, bounds, op) -> LeastSquaresTarget:
    """The shared least-squares target on the linear model, in deviations, parameters ``(d, r)``."""
    nx, nu, nd = A.shape[0], B.shape[1], Bd.shape[1]
    Hc = np.eye(C.shape[0])[list(controlled)]
    z, tp = ca.SX.sym("z", nx + nu), ca.SX.sym("tp", nd + len(controlled))
    d, r = tp[:nd], tp[nd:]
    eq, err = ca.DM(A - np.eye(nx)) @ z[:nx] + ca.DM(B) @ z[nx:], ca.DM(Hc @ C) @ z[:nx] - r
    if nd:  # CasADi refuses an empty product (no disturbance model)
        eq, err = eq + ca.DM(Bd) @ d, err + ca.DM(Hc @ Cd) @ d
    res = ca.vertcat(eq, err)
    w = np.asarray(q_out, float)[list(controlled)]
    (x_lo, x_hi), (u_lo, u_hi) = bounds
    x_op, u_op = op
    return LeastSquaresTarget(ca.Function("lmpc_target_res", [z, tp], [res]), nx, np.where(w > 0, w, 1.0),
                              np.concatenate([x_lo - x_op, u_lo - u_op]), np.concatenate([x_hi - x_op, u_hi - u_op]))


def _operating_point(plant: Plant, operating_point: Mapping[str, float], tol: float):
    """``(x_op, u_op)``; an error unless it is a steady state of ``plant``."""
    x_op = plant.state_vector(operating_point)
    u_op = plant.input_vector(operating_point)
    xdot = plant.rhs(x_op, u_op)
    scale = np.maximum(1.0, np.abs(x_op))
    worst = int(np.argmax(np.abs(xdot) / scale))
    if abs(xdot[worst]) > tol * scale[worst]:
        raise LinearMPCError(
            f"the operating point is not a steady state of {plant.name!r}: "
            f"d{plant.state_names[worst]}/dt = {xdot[worst]:.3g} there (use plant.steady_state(...))"
        )
    return x_op, u_op


def _terminal_weight(setting, A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray):
    """``(K, P)``: the LQR gain and the weight of ``x_N`` (``"lqr"``: the Riccati matrix; None: ``Q``)."""
    import control

    if isinstance(setting, str):  # "lqr"
        try:
            K, P, _ = control.dlqr(A, B, Q, R)
        except Exception as err:  # python-control raises several types for non-stabilizable pairs
            raise LinearMPCError(f"no LQR terminal weight for this model and Q: {err}") from None
        return K, np.asarray(P, dtype=float)
    nx, nu = B.shape
    K = np.asarray(control.dlqr(A, B, Q, R)[0]) if _stabilizable(A, B) else np.full((nu, nx), np.nan)
    P = Q.copy() if setting is None else weight_matrix("terminal_weight", setting, nx, error=LinearMPCError)
    return K, P


def _kalman_gain(s: LinearMPCSettings, plant: Plant, dm: DisturbanceModel, A, Bd, C, Cd) -> np.ndarray:
    """Filter-form gain of the steady-state Kalman filter on the augmented model ``(x, d)``."""
    import control

    nx, nd = A.shape[0], dm.size
    Aa = np.block([[A, Bd], [np.zeros((nd, nx)), np.eye(nd)]])
    Ca = np.hstack([C, Cd])
    Qn = np.zeros((nx + nd, nx + nd))
    Qn[:nx, :nx] = np.diag(noise_std("process_noise_std", s.process_noise_std, plant.state_names,
                                     error=LinearMPCError) ** 2)
    if nd:
        Qn[nx:, nx:] = np.diag(noise_std("disturbance_noise_std", s.disturbance_noise_std, dm.names,
                                         error=LinearMPCError) ** 2)
    Rn = np.diag(noise_std("measurement_noise_std", s.measurement_noise_std, plant.output_names, positive=True,
                           error=LinearMPCError) ** 2)
    try:
        _, Pk, _ = control.dlqe(Aa, np.eye(nx + nd), Ca, Qn, Rn)
    except Exception as err:
        raise LinearMPCError(f"no steady-state Kalman filter for this model and noise: {err}") from None
    Pk = np.asarray(Pk, dtype=float)
    return Pk @ Ca.T @ np.linalg.inv(Ca @ Pk @ Ca.T + Rn)  # filter (current-measurement) form


def _input_target_weight(s: LinearMPCSettings, R: np.ndarray) -> np.ndarray:
    nu = R.shape[0]
    Ws = np.diag(R) if s.input_target_weight is None else np.asarray(s.input_target_weight, float)
    if Ws.shape != (nu,) or np.any(Ws <= 0):
        raise LinearMPCError(f"input_target_weight must hold {nu} positive values, got {s.input_target_weight!r}")
    return Ws


def _target_map(A, B, C, controlled, Ws) -> np.ndarray:
    """Linear map ``[Bd d; r - Hc Cd d] -> [xs; us]`` of the target problem, with clear errors."""
    nx, nu = B.shape
    Hc = np.eye(C.shape[0])[list(controlled)]
    E = np.block([[np.eye(nx) - A, -B], [Hc @ C, np.zeros((len(controlled), nu))]])
    if np.linalg.matrix_rank(E) < E.shape[0]:
        raise LinearMPCError(
            f"the steady-state target problem has no solution for every set-point: {len(controlled)} "
            f"controlled output(s) with {nu} input(s) (need at most as many controlled outputs as "
            "inputs, and no transmission zero at 1)"
        )
    # Equality-constrained least squares: min |us|_Ws (a tiny weight on xs keeps the KKT regular
    # when integrators leave xs free along a direction the constraints do not fix).
    W = np.diag(np.concatenate([np.full(nx, 1e-12), np.diag(Ws)]))
    m = E.shape[0]
    kkt = np.block([[W, E.T], [E, np.zeros((m, m))]])
    inv = np.linalg.solve(kkt, np.vstack([np.zeros((nx + nu, m)), np.eye(m)]))
    return inv[: nx + nu]


# ---------------------------------------------------------------------------- the QP
def _rate_terms(rate_weight: np.ndarray, N: int) -> tuple[np.ndarray, np.ndarray]:
    """``(H_rate, g_uprev)``: ``sum_k |u_k - u_(k-1)|_S^2 = U' D' Sbar D U - 2 U' D' Sbar E u_prev + c``.

    ``D U - E u_prev`` stacks the moves ``u_0 - u_prev, u_1 - u_0, ...``; the QP's Hessian gets
    ``2 D' Sbar D`` and its linear term ``g_uprev @ u_prev``.
    """
    nu = rate_weight.shape[0]
    D = np.eye(N * nu) - np.eye(N * nu, k=-nu)
    E = np.zeros((N * nu, nu))
    E[:nu] = np.eye(nu)
    DS = D.T @ np.kron(np.eye(N), rate_weight)
    return 2.0 * DS @ D, -2.0 * DS @ E


class CondensedQP:
    """The condensed MPC quadratic program, built once and re-solved with new data.

    Decision variables ``U = [u_0; ...; u_{N-1}]`` (deviations). Cost
    ``sum_{k=1}^{N-1} |x_k - xs_k|_Q^2 + |x_N - xs_N|_P^2 + sum_{k<N} |u_k - us_k|_R^2
    + |u_k - u_(k-1)|_S^2`` with ``x_{k+1} = A x_k + B u_k + w`` and ``u_(-1)`` the input applied
    before; input bounds on every ``u_k``; optional state bounds on ``x_1..x_N`` as linear
    constraints, hard or softened by one slack per bounded state.

    Parameters
    ----------
    A, B : numpy.ndarray
        The model.
    Q, R : numpy.ndarray
        State and input weights.
    terminal_weight : numpy.ndarray
        ``P``, the weight of ``x_N``.
    n_horizon : int
        ``N``, in control periods.
    u_bounds : (lower, upper) arrays
        Deviation bounds of the inputs (``inf`` where unbounded).
    x_bounds : (lower, upper) arrays or None
        Deviation bounds of the states; None: no state constraints.
    soft_penalty : float or None
        None: hard state bounds (the QP can be infeasible). A number ``rho``: the bound of
        state ``j`` may be exceeded by a slack ``s_j >= 0`` (the same over the horizon) at the
        cost ``rho (s_j + s_j^2)``; the linear part makes it an exact penalty, so for ``rho``
        above the bounds' multipliers the solution equals the hard one whenever that exists.
    solver : str
        CasADi ``conic`` plugin.
    solver_options : mapping
        Plugin options.
    rate_weight : numpy.ndarray or None
        ``S``, the weight of the input moves; None: no move penalty.
    """

    def __init__(self, A, B, Q, R, terminal_weight, n_horizon, u_bounds, x_bounds=None, soft_penalty=None,
                 solver="qpoases", solver_options=None, rate_weight=None):
        nx, nu = B.shape
        N = int(n_horizon)
        self.nx, self.nu, self.N = nx, nu, N
        Phi, Gamma, Psi = prediction_matrices(A, B, N)
        H, g = self._cost(Phi, Gamma, Psi, Q, R, terminal_weight, rate_weight, N)
        lo, hi = (np.asarray(b, float) for b in u_bounds)
        zlo, zhi = np.tile(lo, N), np.tile(hi, N)
        rows_lo, rows_hi, bounded = self._state_rows(x_bounds, N, nx)
        n_slack = bounded.size if soft_penalty is not None else 0
        if n_slack and not soft_penalty > 0:
            raise LinearMPCError(f"the state-constraint penalty must be positive, got {soft_penalty}")
        rows = np.concatenate([rows_lo, rows_hi])
        Ac = Gamma[rows]
        if n_slack:
            H, g, Ac, zlo, zhi = self._with_slacks(H, g, Ac, zlo, zhi, rows, rows_lo.size, bounded, nx,
                                                   float(soft_penalty))
        self.H = 0.5 * (H + H.T)
        self.Ac = Ac
        self.n_slack = n_slack
        opts = {**QUIET_OPTIONS.get(solver, {}), "error_on_fail": False, **dict(solver_options or {})}
        nz = N * nu + n_slack
        structure = {"h": ca.DM(self.H).sparsity(), "a": ca.DM(Ac).sparsity() if rows.size else ca.Sparsity(0, nz)}
        try:
            with silenced_stdout(solver == "qpoases"):
                self.solver = ca.conic("linear_mpc_qp", solver, structure, opts)
        except RuntimeError as err:
            raise LinearMPCError(f"cannot build the QP with solver {solver!r}: {err}") from None
        state_rows = (rows_lo, rows_hi, x_bounds, Phi, Psi)
        self._plan = self._plan_function(g, zlo, zhi, state_rows)
        self._z_warm = np.zeros(nz)
        with silenced_stdout(solver == "qpoases"):
            # The first call allocates the solver's memory (qpOASES prints its banner then) and
            # makes the first control step as fast as the others.
            self._plan(np.zeros(nx), np.zeros(nx), np.zeros(N * nx), np.zeros(N * nu), np.zeros(nu), self._z_warm)
        self.last_slack = np.zeros(n_slack)

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["solver"], state["_plan"] = self.solver.serialize(), self._plan.serialize()
        return state

    def __setstate__(self, state: dict) -> None:
        # The CasADi functions come back through their serialization, with a fresh solver memory,
        # and make their first call again, as at construction (silenced: qpOASES prints its banner).
        self.__dict__.update(state)
        with silenced_stdout(True):
            self.solver, self._plan = ca.Function.deserialize(state["solver"]), ca.Function.deserialize(state["_plan"])
            self._plan(np.zeros(self.nx), np.zeros(self.nx), np.zeros(self.N * self.nx), np.zeros(self.N * self.nu),
                       np.zeros(self.nu), np.zeros_like(self._z_warm))

    @staticmethod
    def _cost(Phi, Gamma, Psi, Q, R, P, S, N):
        """Hessian and the linear term's matrices: ``g = g_x0 x0 + g_w w + g_xs Xs + g_us Us (+ g_uprev u_prev)``."""
        nx = Q.shape[0]
        Qbar = np.kron(np.eye(N), Q)
        Qbar[-nx:, -nx:] = P
        Rbar = np.kron(np.eye(N), R)
        GQ = Gamma.T @ Qbar
        # g = 2 Gamma' Qbar (Phi x0 + Psi w - Xs) - 2 Rbar Us: the products are precomputed.
        H = 2.0 * (GQ @ Gamma + Rbar)
        g = {"x0": 2.0 * GQ @ Phi, "w": 2.0 * GQ @ Psi, "xs": -2.0 * GQ, "us": -2.0 * Rbar,
             "const": np.zeros(Gamma.shape[1])}
        if S is not None:
            H_rate, g["uprev"] = _rate_terms(S, N)
            H = H + H_rate
        return H, g

    @staticmethod
    def _state_rows(x_bounds, N: int, nx: int):
        """Rows of the predicted states with a finite lower / upper bound, and the bounded states."""
        empty = np.zeros(0, dtype=int)
        if x_bounds is None:
            return empty, empty, empty
        xlo, xhi = (np.asarray(b, float) for b in x_bounds)
        rows_lo = np.array([k * nx + j for k in range(N) for j in range(nx) if np.isfinite(xlo[j])], dtype=int)
        rows_hi = np.array([k * nx + j for k in range(N) for j in range(nx) if np.isfinite(xhi[j])], dtype=int)
        return rows_lo, rows_hi, np.flatnonzero(np.isfinite(xlo) | np.isfinite(xhi))

    @staticmethod
    def _with_slacks(H, g, Ac, zlo, zhi, rows, n_lo, bounded, nx, penalty):
        """One slack per bounded state: ``x_k[j] (+ s_j) >= lower``, ``x_k[j] (- s_j) <= upper``."""
        n_slack, n_u = bounded.size, H.shape[0]
        slack_of = {j: i for i, j in enumerate(bounded)}
        S = np.zeros((rows.size, n_slack))
        for r, row in enumerate(rows):
            S[r, slack_of[row % nx]] = 1.0 if r < n_lo else -1.0
        H = np.block([[H, np.zeros((n_u, n_slack))], [np.zeros((n_slack, n_u)), 2.0 * penalty * np.eye(n_slack)]])
        g = {k: np.vstack([v, np.zeros((n_slack,) + v.shape[1:])]) if v.ndim == 2 else v for k, v in g.items()}
        g["const"] = np.concatenate([g["const"], np.full(n_slack, penalty)])
        return (H, g, np.hstack([Ac, S]), np.concatenate([zlo, np.zeros(n_slack)]),
                np.concatenate([zhi, np.full(n_slack, np.inf)]))

    def _plan_function(self, g, zlo, zhi, state_rows) -> ca.Function:
        """One CasADi Function from the data (x0, w, targets, previous input, warm start) to the plan.

        The matrix products and the solver call run in C++, which halves the per-step cost vs
        numpy glue.
        """
        N, nx, nu = self.N, self.nx, self.nu
        rows_lo, rows_hi, x_bounds, Phi, Psi = state_rows
        x0, w = ca.MX.sym("x0", nx), ca.MX.sym("w", nx)
        Xs, Us, u_prev = ca.MX.sym("Xs", N * nx), ca.MX.sym("Us", N * nu), ca.MX.sym("u_prev", nu)
        warm = ca.MX.sym("warm", zlo.size)
        lin = (ca.mtimes(ca.DM(g["x0"]), x0) + ca.mtimes(ca.DM(g["w"]), w) + ca.mtimes(ca.DM(g["xs"]), Xs)
               + ca.mtimes(ca.DM(g["us"]), Us) + ca.DM(g["const"]))
        if "uprev" in g:
            lin = lin + ca.mtimes(ca.DM(g["uprev"]), u_prev)
        args = {"h": ca.DM(self.H), "g": lin, "lbx": zlo, "ubx": zhi, "x0": warm}
        if rows_lo.size + rows_hi.size:
            xlo, xhi = (np.asarray(b, float) for b in x_bounds)

            def free(r):  # the input-independent part of the predicted states on rows r
                return ca.mtimes(ca.DM(Phi[r]), x0) + ca.mtimes(ca.DM(Psi[r]), w)

            lba, uba = [], []
            if rows_lo.size:
                lba.append(ca.DM(np.tile(xlo, N)[rows_lo]) - free(rows_lo))
                uba.append(ca.DM(np.full(rows_lo.size, np.inf)))
            if rows_hi.size:
                lba.append(ca.DM(np.full(rows_hi.size, -np.inf)))
                uba.append(ca.DM(np.tile(xhi, N)[rows_hi]) - free(rows_hi))
            args.update(a=ca.DM(self.Ac), lba=ca.vertcat(*lba), uba=ca.vertcat(*uba))
        sol = self.solver(**args)
        return ca.Function("linear_mpc_plan", [x0, w, Xs, Us, u_prev, warm], [sol["x"]])

    def solve(self, x0: np.ndarray, w: np.ndarray, xs: np.ndarray, us: np.ndarray, u_prev: np.ndarray | None = None
              ) -> tuple[np.ndarray, bool, str]:
        """Optimal ``U`` (shape ``(N, nu)``), success flag and solver status.

        The slacks of soft state bounds are left in ``last_slack``.

        Parameters
        ----------
        x0 : numpy.ndarray
            Current state.
        w : numpy.ndarray
            Constant affine term of the dynamics (``Bd d``).
        xs : numpy.ndarray
            State targets of ``x_1..x_N`` (shape ``(N, nx)``, or ``(nx,)`` for a constant target).
        us : numpy.ndarray
            Input targets of ``u_0..u_{N-1}`` (``(N, nu)`` or ``(nu,)``).
        u_prev : numpy.ndarray, optional
            The input applied before (the rate weight's ``u_(-1)``); default 0.
        """
        N, nx, nu = self.N, self.nx, self.nu
        Xs = np.broadcast_to(xs, (N, nx)).reshape(-1)
        Us = np.broadcast_to(us, (N, nu)).reshape(-1)
        u_prev = np.zeros(nu) if u_prev is None else u_prev
        try:
            z = np.asarray(self._plan(x0, w, Xs, Us, u_prev, self._z_warm), dtype=float).reshape(-1)
        except RuntimeError as err:
            # Some plugins flag an infeasible QP as a failed evaluation of the wrapper.
            return np.full((N, nu), np.nan), False, f"evaluation failed: {str(err).splitlines()[-1]}"
        stats = self._plan.stats()  # the wrapper reports its QP call's statistics
        ok = bool(stats.get("success", False)) and bool(np.all(np.isfinite(z)))
        U = z[: N * nu]
        if ok:
            self.last_slack = z[N * nu:]
            self._z_warm = np.concatenate([U[nu:], U[-nu:], self.last_slack])
        return U.reshape(N, nu), ok, str(stats.get("return_status", ""))


# ---------------------------------------------------------------------------- the controller
class LinearMPC(Controller):
    """Linear MPC on the plant linearized at ``operating_point`` (ZOH at the control period).

    Parameters
    ----------
    operating_point : mapping
        A steady state of the controller's model (the ``model`` setting when given, else the
        scenario's nominal plant): every state and input by name (what
        :meth:`~mfpc_casadi.core.plant.Plant.steady_state` returns). Not a steady state → error.
    settings : LinearMPCSettings, optional
        Start from these settings (default ``LinearMPCSettings()``).
    **fields
        Fields of :class:`LinearMPCSettings` that replace the settings' (``n_horizon``, ``Q``,
        ``R``, ...); an unknown name is a :class:`LinearMPCError` listing the valid ones.

    Notes
    -----
    The model is built when the controller is reset with the ``model`` setting (default: the
    engine's model) and the control period (or by calling :meth:`design`). A model of its own
    sees the scenario through ``view_`` (measurements and set-points mapped to its outputs
    by name, its own initial state; ``<state>_hat`` carry its state names). At every control instant: one Kalman-filter prediction with
    the input actually applied and one correction with the measurement, the target, one QP
    solve. On a QP failure the shared fallback applies (the previous plan shifted, or the input
    held); ``signals`` record ``solver_success``, ``fallback`` and ``target_success`` (0 when the
    exact steady-state target for the set-points lies outside the bounds: the least-squares
    target, the steady state within the bounds nearest the set-points, is then used; an
    :class:`~mfpc_casadi.controllers.mpc_common.InfeasibleTargetWarning` is issued at the first
    one), the estimates ``<state>_hat`` and ``<input or output>_disturbance``, ``estimator_ok``,
    ``<input>_target``, ``<output>_missing`` and ``state_slack``: the same names as
    :class:`~mfpc_casadi.NMPC`.

    Examples
    --------
    >>> import mfpc_casadi as mc
    >>> from mfpc_casadi import plants
    >>> op = plants.cstr_operating_point()
    >>> mpc = mc.LinearMPC(op, n_horizon=10, Q=[1e2, 1e-2, 1e2], R=[1e-4, 1e2],
    ...                    disturbance_model=mc.DisturbanceModel(inputs=("F",), outputs=("c", "T")))
    >>> res = mc.simulate(plants.cstr(), mpc, plants.cstr_scenario(duration=5.0))
    >>> mpc.horizon                      # 10 control periods of 1 min
    10.0
    """

    name = "LinearMPC"
    knowledge = "linear model (at an operating point)"

    def __init__(self, operating_point: Mapping[str, float], settings: LinearMPCSettings | None = None, **fields):
        super().__init__()
        self.settings: LinearMPCSettings = settings_from(LinearMPCSettings, settings, fields, "LinearMPC")
        if not isinstance(operating_point, Mapping):
            raise LinearMPCError("operating_point must map every state and input name to its value")
        self.operating_point = dict(operating_point)
        own = ("linear model (at an operating point)" if self.settings.model is None
               else f"linear model of its own model {self.settings.model.name!r} (at an operating point)")
        self.knowledge = knowledge_of(own, self.settings.preview)
        self.view_: ModelView | None = None
        self.design_: LinearMPCDesign | None = None
        self.qp: CondensedQP | None = None
        self.observer: SteadyStateKalmanFilter | None = None
        self.fallback = Fallback()
        self.failures = 0
        self._control_period: float | None = None

    @property
    def horizon(self) -> float | None:
        """The horizon as a time, ``n_horizon * control_period`` (None before it is designed)."""
        return None if self._control_period is None else self.settings.n_horizon * self._control_period

    # ------------------------------------------------------------------ building
    def design(self, plant: Plant, control_period: float, controlled_outputs: Sequence[str] | None = None
               ) -> LinearMPCDesign:
        """Linearize, discretize and build the estimator, the target map and the QP for ``plant``.

        Parameters
        ----------
        plant : Plant
            The controller's model.
        control_period : float
            ZOH period, in the plant's time unit.
        controlled_outputs : sequence of str, optional
            Overrides ``settings.controlled_outputs``; default: all measured outputs.
        """
        s = self.settings
        des = linear_mpc_design(s, self.operating_point, plant, control_period, controlled_outputs)
        (x_lo, x_hi), (u_lo, u_hi) = des.x_bounds, des.u_bounds
        self.qp = CondensedQP(
            des.A, des.B, des.Q, des.R, des.P, s.n_horizon, (u_lo - des.u_op, u_hi - des.u_op),
            (x_lo - des.x_op, x_hi - des.x_op) if s.state_constraints else None, s.state_constraint_penalty,
            s.solver, s.solver_options, rate_weight=des.rate_weight,
        )
        self.design_, self._control_period = des, float(control_period)
        return des

    # ------------------------------------------------------------------ one move
    def plan(self, x_dev, d=None, r_dev=None, u_prev=None) -> tuple[np.ndarray, bool]:
        """The optimal input deviations ``(N, nu)`` from state deviation ``x_dev``, and the solver's success.

        Parameters
        ----------
        x_dev : array_like
            State, as a deviation from the operating point.
        d : array_like, optional
            Disturbance estimate; default 0.
        r_dev : array_like, optional
            Controlled-output set-point deviations, one row per horizon step ``0..N`` or one
            row for all; default 0 (the operating point).
        u_prev : array_like, optional
            Input deviation applied before (the rate weight's ``u_(-1)``); default 0.
        """
        des = self._require_design()
        nx, nd, nu = des.A.shape[0], des.Bd.shape[1], des.B.shape[1]
        d = np.zeros(nd) if d is None else np.asarray(d, float).reshape(nd)
        r = np.zeros((1, len(des.controlled))) if r_dev is None else np.atleast_2d(np.asarray(r_dev, float))
        targets = [des.target(row, d) for row in r]
        xs = np.array([t[0] for t in targets])
        us = np.array([t[1] for t in targets])
        N = self.settings.n_horizon
        if len(targets) > 1:
            if len(targets) != N + 1:
                raise LinearMPCError(f"r_dev must have 1 or N + 1 = {N + 1} rows, got {len(targets)}")
            xs_path, us_path = xs[1:], us[:-1]
        else:
            xs_path, us_path = xs[0], us[0]
        u_prev = np.zeros(nu) if u_prev is None else np.asarray(u_prev, float).reshape(nu)
        U, ok, _ = self.qp.solve(np.asarray(x_dev, float).reshape(nx), des.Bd @ d, xs_path, us_path, u_prev)
        return U, ok

    def _require_design(self) -> LinearMPCDesign:
        if self.design_ is None:
            raise LinearMPCError("LinearMPC is not built yet: call design(plant, control_period) or run it")
        return self.design_

    # ------------------------------------------------------------------ protocol
    def _reset(self, setup: ControlSetup) -> None:
        s = self.settings
        self.view_ = model_view(s.model, s.initial_state, s.controlled_outputs, setup, LinearMPCError)
        run = self.view_.setup  # the run in the model's terms
        model = run.model
        idx = controlled_indices(model, s.controlled_outputs, run.setpoint_preview(np.array([0.0]))[0], LinearMPCError)
        des = self.design(model, run.control_period, [model.output_names[i] for i in idx])
        nx, nd, nu = des.A.shape[0], des.Bd.shape[1], des.B.shape[1]
        Aa = np.block([[des.A, des.Bd], [np.zeros((nd, nx)), np.eye(nd)]])
        self.observer = SteadyStateKalmanFilter(
            Aa, np.vstack([des.B, np.zeros((nd, nu))]), np.hstack([des.C, des.Cd]), des.L,
            np.concatenate([run.x0 - des.x_op, np.zeros(nd)]))
        self._started = False
        self.fallback = Fallback()
        self.failures = 0
        self._target_monitor = TargetMonitor(self.name)

    def step(self, obs: Observation) -> np.ndarray | None:
        if not obs.control_instant:
            clear_solve(self.signals)  # solves (and the filter) run at control instants
            return None
        # an implausible measurement is a dropout for the Kalman filter; then the model's outputs, by name
        obs = self.view_.observe(self.screen(obs))
        des, model = self.design_, self.view_.model
        if self._started:  # predict over the last control period with the input actually applied
            self.observer.predict(obs.u_applied - des.u_op)
        self._started = True
        estimator_ok = self.observer.correct(obs.y - des.y_op)  # a missing sample: keep the prediction
        nx = des.A.shape[0]
        x, d = self.observer.z[:nx], self.observer.z[nx:]
        r = self._setpoint_rows(obs)
        if r is None:
            return None
        us = self._check_target(r[0], d, obs.t)
        U, ok = self.plan(x, d, r if r.shape[0] > 1 else r[0], u_prev=obs.u_applied - des.u_op)
        if ok:
            u = self.fallback.succeeded(U)
        else:
            self.failures += 1
            u = self.fallback.failed(obs.u_applied - des.u_op)
        record_estimates(self.signals, model, des.x_op + x, des.disturbance_model, d, estimator_ok,
                         self.dropouts, self.setup.model.output_names)
        record_solve(self.signals, ok, self._target_ok, model.input_names, des.u_op + us)
        if self.qp.n_slack:
            self.signals[signals.STATE_SLACK] = float(np.max(self.qp.last_slack)) if ok else math.nan
        return des.u_op + u

    def _setpoint_rows(self, obs: Observation) -> np.ndarray | None:
        """Controlled-output set-point deviations: one row, or ``N + 1`` with preview; None if missing."""
        des = self.design_
        ctrl = list(des.controlled)
        if self.settings.preview:
            times = obs.t + self.setup.control_period * np.arange(self.settings.n_horizon + 1)
            sp = self.view_.setup.setpoint_preview(times)[:, ctrl]
        else:
            sp = obs.setpoint[ctrl][None, :]
        r = sp - des.y_op[ctrl]
        return r if np.all(np.isfinite(r)) else None

    def _check_target(self, r_dev: np.ndarray, d: np.ndarray, t: float) -> np.ndarray:
        """Whether the current set-points have a steady-state target within the bounds; its input."""
        des, model = self.design_, self.view_.model
        xs, us = des.exact_target(r_dev, d)
        why = target_violation(xs + des.x_op, us + des.u_op, des.x_bounds, des.u_bounds,
                               [*model.state_names, *model.input_names])
        self._target_ok = not why
        if self._target_ok:
            return us
        self._target_monitor.record(False, t, f"the target has {why}, outside the bounds; the least-squares "
                                    "target is used")
        return des.target(r_dev, d)[1]

    def __repr__(self) -> str:
        s = self.settings
        return f"LinearMPC(n_horizon={s.n_horizon}, disturbance_model={s.disturbance_model!r}, solver={s.solver!r})"


def _stabilizable(A: np.ndarray, B: np.ndarray) -> bool:
    n = A.shape[0]
    for lam in np.linalg.eigvals(A):
        if abs(lam) >= 1 - 1e-12 and np.linalg.matrix_rank(np.hstack([A - lam * np.eye(n), B])) < n:
            return False
    return True
