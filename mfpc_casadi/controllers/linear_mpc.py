"""Linearized MPC: the model-based reference built with python-control and a CasADi QP.

The plant is linearized at a steady state (:meth:`~mfpc_casadi.plant.Plant.linearize`),
discretized with a zero-order hold at the control period (``control.c2d``), and controlled by
a condensed quadratic program solved with CasADi's ``conic`` interface (qpOASES by default),
built once and re-solved every control period. The terminal cost is the discrete LQR
cost-to-go (the Riccati solution from ``control.dlqr``), so without active constraints the
first move *is* the LQR feedback ``-K x`` for any horizon. State bounds are soft by default
(an exact penalty: the hard solution whenever one exists, a feasible QP always).

Offset-free tracking follows Pannocchia & Rawlings (2003): the model is augmented with
integrating disturbances ``d`` (``x+ = A x + B u + Bd d``, ``y = C x + Cd d``, ``d+ = d``), a
steady-state Kalman filter (``control.dlqe``) estimates ``(x, d)``, and a steady-state target
``(xs, us)`` is recomputed from the set-points and ``d`` at every step. With as many
disturbances as measured outputs (and the augmented system detectable), the controlled outputs
reach their set-points despite constant unmeasured disturbances and model mismatch.

All quantities inside are deviations from the operating point; inputs returned are absolute.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import math
import os
import sys
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import casadi as ca
import numpy as np

from .. import signals
from ..plant import Plant
from .base import ControlSetup, Controller, ControllerError, Observation
from .mpc_common import TargetMonitor, target_violation, weight_matrix


class LinearMPCError(ControllerError):
    """A LinearMPC setting does not fit the plant (the message names the bad value)."""


# ---------------------------------------------------------------------------- settings
@dataclass(frozen=True)
class DisturbanceModel:
    """Integrating disturbances for offset-free control (Pannocchia & Rawlings 2003).

    Each name adds one constant disturbance to the model: an *input* disturbance enters the
    dynamics like that input (``Bd`` column = the ``B`` column of the input), an *output*
    disturbance is added to that measured output (``Cd`` column = a unit vector). Offset-free
    tracking of every measured output needs as many disturbances as measured outputs, and the
    augmented system must be detectable (checked when the controller is built).

    Attributes
    ----------
    inputs : tuple of str
        Inputs that carry an input disturbance (e.g. ``("F",)`` for the CSTR's outlet flow).
    outputs : tuple of str
        Measured outputs that carry an output disturbance.

    Examples
    --------
    >>> import mfpc_casadi as mc
    >>> cstr_model = mc.DisturbanceModel(inputs=("F",), outputs=("c", "T"))  # n_d = 3
    """

    inputs: tuple[str, ...] = ()
    outputs: tuple[str, ...] = ()

    def __post_init__(self):
        object.__setattr__(self, "inputs", tuple(self.inputs))
        object.__setattr__(self, "outputs", tuple(self.outputs))
        if len(set(self.inputs)) != len(self.inputs) or len(set(self.outputs)) != len(self.outputs):
            raise LinearMPCError(f"disturbance model names a signal twice: {self}")

    @property
    def size(self) -> int:
        """Number of disturbances ``n_d``."""
        return len(self.inputs) + len(self.outputs)

    def matrices(self, plant: Plant, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(Bd, Cd)`` for ``plant`` whose (discrete) input matrix is ``B``."""
        nx, ny = len(plant.state_names), len(plant.output_names)
        Bd = np.zeros((nx, self.size))
        Cd = np.zeros((ny, self.size))
        for j, name in enumerate(self.inputs):
            if name not in plant.input_names:
                raise LinearMPCError(
                    f"input disturbance on {name!r}, not an input of {plant.name!r} {plant.input_names}"
                )
            Bd[:, j] = B[:, plant.input_names.index(name)]
        for j, name in enumerate(self.outputs, start=len(self.inputs)):
            if name not in plant.output_names:
                raise LinearMPCError(
                    f"output disturbance on {name!r}, not a measured output of {plant.name!r} {plant.output_names}"
                )
            Cd[plant.output_names.index(name), j] = 1.0
        return Bd, Cd


@dataclass(frozen=True)
class LinearMPCSettings:
    """Options of :class:`LinearMPC` beyond the horizon and the weights.

    Attributes
    ----------
    terminal_cost : {"lqr", "none"}
        ``"lqr"``: the terminal weight is the solution of the discrete Riccati equation
        (``control.dare``), which makes the unconstrained first move the LQR feedback.
    disturbance_model : DisturbanceModel or None
        Integrating disturbances estimated for offset-free tracking; None: no disturbance
        model (a constant unmeasured disturbance then leaves an offset).
    process_noise : float or sequence
        Kalman-filter process noise variance per state (deviation units squared).
    disturbance_noise : float or sequence
        Variance of the disturbances' random-walk increments per control period (larger:
        faster disturbance estimates, noisier inputs).
    measurement_noise : float or sequence
        Measurement noise variance per measured output.
    state_constraints : bool
        Impose the plant's state bounds on the predicted states ``x_1..x_N``.
    state_constraint_penalty : float or None
        Exact-penalty weight of soft state bounds (see :class:`CondensedQP`); None: hard
        bounds (a state outside them that no input can bring back makes the QP infeasible).
    input_target_weight : sequence or None
        Diagonal weight of ``us`` in the steady-state target problem (used when there are
        more inputs than controlled outputs); None: the diagonal of ``R``.
    controlled_outputs : tuple of str or None
        Outputs driven to their set-points; None: those with a set-point at t = 0.
    preview : bool
        Use the future set-points over the horizon (``setup.setpoint_preview``) instead of
        holding the current one.
    solver : str
        CasADi ``conic`` plugin (``"qpoases"``, ``"osqp"``, ``"hpipm"``, ``"daqp"``, ...).
    solver_options : mapping
        Options passed to the plugin (merged over quiet defaults).
    steady_state_tol : float
        Largest accepted ``|dx/dt|`` at the operating point, relative to ``max(1, |x|)``
        per state, in the plant's units per time unit.
    """

    terminal_cost: str = "lqr"
    disturbance_model: DisturbanceModel | None = None
    process_noise: float | Sequence[float] = 1e-4
    disturbance_noise: float | Sequence[float] = 1e-2
    measurement_noise: float | Sequence[float] = 1e-4
    state_constraints: bool = True
    state_constraint_penalty: float | None = 1e4
    input_target_weight: Sequence[float] | None = None
    controlled_outputs: tuple[str, ...] | None = None
    preview: bool = False
    solver: str = "qpoases"
    solver_options: Mapping = field(default_factory=dict)
    steady_state_tol: float = 1e-6

    def __post_init__(self):
        if self.terminal_cost not in ("lqr", "none"):
            raise LinearMPCError(f"terminal_cost must be 'lqr' or 'none', got {self.terminal_cost!r}")
        if self.disturbance_model is not None and not isinstance(self.disturbance_model, DisturbanceModel):
            raise LinearMPCError(
                f"disturbance_model must be a DisturbanceModel or None, got {self.disturbance_model!r}"
            )
        if not (self.steady_state_tol > 0):
            raise LinearMPCError(f"steady_state_tol must be positive, got {self.steady_state_tol}")


_QUIET = {"qpoases": {"printLevel": "none"}, "osqp": {"osqp": {"verbose": False}}}


@contextlib.contextmanager
def _silenced_stdout(active: bool):
    """Swallow what is printed on stdout while active, from Python and from C.

    qpOASES prints its copyright banner whenever a solver (or its memory) is created, whatever
    ``printLevel`` says; CasADi routes it to ``sys.stdout`` (or the C stdout), where it would
    corrupt ``mfpc-casadi run --json`` and doctest output.
    """
    if not active:
        yield
        return
    sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:  # no usable fd 1: silence the Python level only
        saved = None
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            if saved is None:
                yield
                return
            with open(os.devnull, "w") as null:
                os.dup2(null.fileno(), 1)
                yield
    finally:
        if saved is not None:
            _flush_c_stdio()  # text still in C's stdout buffer goes to /dev/null, not to stdout
            os.dup2(saved, 1)
            os.close(saved)


def _flush_c_stdio() -> None:
    import ctypes

    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):  # no C library reachable this way (e.g. Windows): skip
        pass


# ---------------------------------------------------------------------------- pure helpers
def _weight(name: str, value, n: int | None = None, definite: bool = False) -> np.ndarray:
    """The shared weight check (:func:`mpc_common.weight_matrix`); ``n=None`` takes the size the
    value itself implies (for the plant-independent checks made at construction)."""
    if n is None:
        arr = np.asarray(value, dtype=float)
        n = 1 if arr.ndim == 0 else arr.shape[0]
    return weight_matrix(name, value, n, definite=definite, error=LinearMPCError)


def _variances(name: str, value, n: int) -> np.ndarray:
    v = np.broadcast_to(np.asarray(value, dtype=float), (n,)) if np.ndim(value) == 0 else np.asarray(value, float)
    if v.shape != (n,) or not np.all(np.isfinite(v)) or np.any(v <= 0):
        raise LinearMPCError(f"{name} must be a positive variance or {n} of them, got {value!r}")
    return np.diag(v)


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


@dataclass(frozen=True)
class LinearMPCDesign:
    """Everything :class:`LinearMPC` derives from the plant (deviation coordinates).

    Attributes
    ----------
    sysd : control.StateSpace
        ZOH discretization of the linearization at the operating point (``dt`` = control period).
    A, B, C : numpy.ndarray
        Its matrices.
    Bd, Cd : numpy.ndarray
        Disturbance model (zero columns without one).
    Q, R, P : numpy.ndarray
        Stage weights and terminal weight.
    K : numpy.ndarray
        LQR gain for ``(A, B, Q, R)`` (``u = -K x``), from ``control.dlqr``.
    L : numpy.ndarray
        Kalman filter gain of the augmented state ``(x, d)`` in *filter* form:
        ``xa(k|k) = xa(k|k-1) + L (y_k - Ca xa(k|k-1))``.
    x_op, u_op, y_op : numpy.ndarray
        The operating point.
    controlled : tuple of int
        Indices of the controlled outputs in ``plant.output_names``.
    """

    sysd: object
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    Bd: np.ndarray
    Cd: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    P: np.ndarray
    K: np.ndarray
    L: np.ndarray
    x_op: np.ndarray
    u_op: np.ndarray
    y_op: np.ndarray
    controlled: tuple[int, ...]
    target_map: np.ndarray

    def target(self, r_dev: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Steady-state target ``(xs, us)`` (deviations) for controlled-output set-points ``r_dev``.

        Solves ``xs = A xs + B us + Bd d``, ``y_c(xs, d) = r`` exactly (minimal weighted
        ``|us|`` when inputs outnumber controlled outputs).
        """
        nx = self.A.shape[0]
        Hc = np.eye(self.C.shape[0])[list(self.controlled)]
        rhs = np.concatenate([self.Bd @ d, r_dev - Hc @ self.Cd @ d])
        z = self.target_map @ rhs
        return z[:nx], z[nx:]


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
class CondensedQP:
    """The condensed MPC quadratic program, built once and re-solved with new data.

    Decision variables ``U = [u_0; ...; u_{N-1}]`` (deviations). Cost
    ``sum_{k<N} |x_k - xs_k|_Q^2 + |u_k - us_k|_R^2 + |x_N - xs_N|_P^2`` with
    ``x_{k+1} = A x_k + B u_k + w``; input bounds on every ``u_k``; optional state bounds on
    ``x_1..x_N`` as linear constraints, hard or softened by one slack per bounded state.

    Parameters
    ----------
    A, B, Q, R, P : numpy.ndarray
        Model and weights.
    horizon : int
        ``N``, in control periods.
    u_bounds, x_bounds : (lower, upper) arrays
        Deviation bounds (``inf`` where unbounded); ``x_bounds=None``: no state constraints.
    soft_penalty : float or None
        None: hard state bounds (the QP can be infeasible). A number ``rho``: the bound of
        state ``j`` may be exceeded by a slack ``s_j >= 0`` (the same over the horizon) at the
        cost ``rho (s_j + s_j^2)``; the linear part makes it an exact penalty, so for ``rho``
        above the bounds' multipliers the solution equals the hard one whenever that exists.
    solver : str
        CasADi ``conic`` plugin.
    solver_options : mapping
        Plugin options.
    """

    def __init__(self, A, B, Q, R, P, horizon, u_bounds, x_bounds=None, soft_penalty=None,
                 solver="qpoases", solver_options=None):
        nx, nu = B.shape
        N = int(horizon)
        self.nx, self.nu, self.N = nx, nu, N
        Phi, Gamma, Psi = prediction_matrices(A, B, N)
        Qbar = np.kron(np.eye(N), Q)
        Qbar[-nx:, -nx:] = P
        Rbar = np.kron(np.eye(N), R)
        GQ = Gamma.T @ Qbar
        # g = 2 Gamma' Qbar (Phi x0 + Psi w - Xs) - 2 Rbar Us: the products are precomputed.
        H = 2.0 * (GQ @ Gamma + Rbar)
        g_x0, g_w, g_xs, g_us = 2.0 * GQ @ Phi, 2.0 * GQ @ Psi, -2.0 * GQ, -2.0 * Rbar
        lo, hi = (np.asarray(b, float) for b in u_bounds)
        zlo, zhi = np.tile(lo, N), np.tile(hi, N)
        g_const = np.zeros(N * nu)
        # State-bound rows: x_k[j] (+ s_j) >= lower, x_k[j] (- s_j) <= upper, k = 1..N.
        rows_lo = rows_hi = np.zeros(0, dtype=int)
        n_slack = 0
        if x_bounds is not None:
            xlo, xhi = (np.asarray(b, float) for b in x_bounds)
            rows_lo = np.array([k * nx + j for k in range(N) for j in range(nx) if np.isfinite(xlo[j])], dtype=int)
            rows_hi = np.array([k * nx + j for k in range(N) for j in range(nx) if np.isfinite(xhi[j])], dtype=int)
            bounded = np.flatnonzero(np.isfinite(xlo) | np.isfinite(xhi))
            if soft_penalty is not None and bounded.size:
                if not soft_penalty > 0:
                    raise LinearMPCError(f"the state-constraint penalty must be positive, got {soft_penalty}")
                n_slack = bounded.size
        rows = np.concatenate([rows_lo, rows_hi])
        Ac = Gamma[rows]
        if n_slack:
            slack_of = {j: i for i, j in enumerate(bounded)}
            S = np.zeros((rows.size, n_slack))
            for r, row in enumerate(rows):
                S[r, slack_of[row % nx]] = 1.0 if r < rows_lo.size else -1.0
            Ac = np.hstack([Ac, S])
            H = np.block([[H, np.zeros((N * nu, n_slack))],
                          [np.zeros((n_slack, N * nu)), 2.0 * soft_penalty * np.eye(n_slack)]])
            pad = np.zeros((n_slack,) + g_x0.shape[1:])
            g_x0, g_w = np.vstack([g_x0, pad]), np.vstack([g_w, pad])
            g_xs = np.vstack([g_xs, np.zeros((n_slack, g_xs.shape[1]))])
            g_us = np.vstack([g_us, np.zeros((n_slack, g_us.shape[1]))])
            g_const = np.concatenate([g_const, np.full(n_slack, float(soft_penalty))])
            zlo, zhi = np.concatenate([zlo, np.zeros(n_slack)]), np.concatenate([zhi, np.full(n_slack, np.inf)])
        self.H = 0.5 * (H + H.T)
        self.Ac = Ac
        self.n_slack = n_slack
        nz = N * nu + n_slack
        opts = {**_QUIET.get(solver, {}), "error_on_fail": False, **dict(solver_options or {})}
        structure = {"h": ca.DM(self.H).sparsity(), "a": ca.DM(Ac).sparsity() if rows.size else ca.Sparsity(0, nz)}
        try:
            with _silenced_stdout(solver == "qpoases"):
                self.solver = ca.conic("linear_mpc_qp", solver, structure, opts)
        except RuntimeError as err:
            raise LinearMPCError(f"cannot build the QP with solver {solver!r}: {err}") from None
        # One CasADi Function from the data (x0, w, targets, warm start) to the plan: the matrix
        # products and the solver call run in C++, which halves the per-step cost vs numpy glue.
        x0, w = ca.MX.sym("x0", nx), ca.MX.sym("w", nx)
        Xs, Us, warm = ca.MX.sym("Xs", N * nx), ca.MX.sym("Us", N * nu), ca.MX.sym("warm", nz)
        g = (ca.mtimes(ca.DM(g_x0), x0) + ca.mtimes(ca.DM(g_w), w) + ca.mtimes(ca.DM(g_xs), Xs)
             + ca.mtimes(ca.DM(g_us), Us) + ca.DM(g_const))
        args = {"h": ca.DM(self.H), "g": g, "lbx": zlo, "ubx": zhi, "x0": warm}
        if rows.size:
            def free(r):  # the input-independent part of the predicted states on rows r
                return ca.mtimes(ca.DM(Phi[r]), x0) + ca.mtimes(ca.DM(Psi[r]), w)

            lba, uba = [], []
            if rows_lo.size:
                lba.append(ca.DM(np.tile(xlo, N)[rows_lo]) - free(rows_lo))
                uba.append(ca.DM(np.full(rows_lo.size, np.inf)))
            if rows_hi.size:
                lba.append(ca.DM(np.full(rows_hi.size, -np.inf)))
                uba.append(ca.DM(np.tile(xhi, N)[rows_hi]) - free(rows_hi))
            args.update(a=ca.DM(Ac), lba=ca.vertcat(*lba), uba=ca.vertcat(*uba))
        sol = self.solver(**args)
        self._plan = ca.Function("linear_mpc_plan", [x0, w, Xs, Us, warm], [sol["x"]])
        self._z_warm = np.zeros(nz)
        with _silenced_stdout(solver == "qpoases"):
            # The first call allocates the solver's memory (qpOASES prints its banner then) and
            # makes the first control step as fast as the others.
            self._plan(np.zeros(nx), np.zeros(nx), np.zeros(N * nx), np.zeros(N * nu), self._z_warm)
        self.last_slack = np.zeros(n_slack)

    def solve(self, x0: np.ndarray, w: np.ndarray, xs: np.ndarray, us: np.ndarray) -> tuple[np.ndarray, bool, str]:
        """Optimal ``U`` (shape ``(N, nu)``), success flag and solver status.

        ``x0``: current state, ``w``: constant affine term of the dynamics (``Bd d``), ``xs``:
        state targets of ``x_1..x_N`` (shape ``(N, nx)``, or ``(nx,)`` for a constant target),
        ``us``: input targets of ``u_0..u_{N-1}`` (``(N, nu)`` or ``(nu,)``). The slacks of
        soft state bounds are left in ``last_slack``.
        """
        N, nx, nu = self.N, self.nx, self.nu
        Xs = np.broadcast_to(xs, (N, nx)).reshape(-1)
        Us = np.broadcast_to(us, (N, nu)).reshape(-1)
        try:
            z = np.asarray(self._plan(x0, w, Xs, Us, self._z_warm), dtype=float).reshape(-1)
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
        A steady state of the controller's model: every state and input by name (what
        :meth:`~mfpc_casadi.plant.Plant.steady_state` returns). Not a steady state → error.
    horizon : int
        Prediction horizon ``N``, in control periods (>= 1).
    Q : float, sequence or matrix
        State weight (``nx x nx``, symmetric PSD; a sequence is its diagonal), on deviations
        from the steady-state target.
    R : float, sequence or matrix
        Input weight (``nu x nu``, symmetric positive definite).
    settings : LinearMPCSettings, optional
        Further options; keyword ``options`` override its fields.

    Notes
    -----
    The model is built when the controller is reset with the engine's model and control period
    (or by calling :meth:`design`). At every control instant: one Kalman-filter correction with
    the measurement (prediction with the input actually applied), the target, one QP solve.
    On a QP failure the previous plan is shifted and applied; ``signals`` record
    ``solver_success``, ``fallback`` and ``target_success`` (0 when the steady-state target for
    the set-points lies outside the bounds: the QP then drives the plant as near as its
    constraints allow; an :class:`~mfpc_casadi.controllers.mpc_common.InfeasibleTargetWarning`
    is issued at the first one), the same names as :class:`~mfpc_casadi.NMPC`.

    Examples
    --------
    >>> import mfpc_casadi as mc
    >>> from mfpc_casadi import plants
    >>> op = plants.cstr_operating_point()
    >>> mpc = mc.LinearMPC(op, horizon=10, Q=[1e2, 1e-2, 1e2], R=[1e-4, 1e2],
    ...                    disturbance_model=mc.DisturbanceModel(inputs=("F",), outputs=("c", "T")))
    >>> res = mc.simulate(plants.cstr(), mpc, plants.cstr_scenario(duration=5.0))
    """

    name = "LinearMPC"
    knowledge = "linear model (at an operating point)"

    def __init__(self, operating_point: Mapping[str, float], horizon: int, Q, R,
                 settings: LinearMPCSettings | None = None, **options):
        super().__init__()
        base = settings if settings is not None else LinearMPCSettings()
        unknown = [k for k in options if k not in {f.name for f in dataclasses.fields(LinearMPCSettings)}]
        if unknown:
            raise LinearMPCError(f"unknown LinearMPC option(s) {unknown}; see LinearMPCSettings")
        self.settings = dataclasses.replace(base, **options) if options else base
        if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 1:
            raise LinearMPCError(f"horizon must be a whole number of control periods >= 1, got {horizon!r}")
        if not isinstance(operating_point, Mapping):
            raise LinearMPCError("operating_point must map every state and input name to its value")
        self.operating_point = dict(operating_point)
        self.horizon = int(horizon)
        # Symmetry and definiteness now; the sizes are checked against the plant in design().
        _weight("Q", Q)
        _weight("R", R, definite=True)
        self.Q, self.R = Q, R
        self.design_: LinearMPCDesign | None = None
        self.qp: CondensedQP | None = None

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
        import control

        s = self.settings
        nx, nu, ny = len(plant.state_names), len(plant.input_names), len(plant.output_names)
        if not (control_period > 0 and math.isfinite(control_period)):
            raise LinearMPCError(f"control_period must be positive, got {control_period}")
        Q = _weight("Q", self.Q, nx)
        R = _weight("R", self.R, nu, definite=True)
        x_op = plant.state_vector(self.operating_point)
        u_op = plant.input_vector(self.operating_point)
        xdot = plant.rhs(x_op, u_op)
        scale = np.maximum(1.0, np.abs(x_op))
        worst = int(np.argmax(np.abs(xdot) / scale))
        if abs(xdot[worst]) > s.steady_state_tol * scale[worst]:
            raise LinearMPCError(
                f"the operating point is not a steady state of {plant.name!r}: "
                f"d{plant.state_names[worst]}/dt = {xdot[worst]:.3g} there (use plant.steady_state(...))"
            )
        sysd = control.c2d(plant.linearize(x_op, u_op, allow_drift=True), control_period, method="zoh")
        A, B, C = (np.asarray(M, dtype=float) for M in (sysd.A, sysd.B, sysd.C))
        dm = s.disturbance_model or DisturbanceModel()
        Bd, Cd = dm.matrices(plant, B)
        nd = dm.size
        if nd > ny:
            raise LinearMPCError(
                f"{nd} disturbances for {ny} measured output(s): the augmented model is not detectable"
            )
        if nd and np.linalg.matrix_rank(np.block([[np.eye(nx) - A, -Bd], [C, Cd]])) < nx + nd:
            raise LinearMPCError(
                f"disturbance model {dm} is not detectable (rank of [I-A, -Bd; C, Cd] < nx + nd): "
                "choose other inputs/outputs for the disturbances"
            )
        if s.terminal_cost == "lqr":
            try:
                K, P, _ = control.dlqr(A, B, Q, R)
            except Exception as err:  # python-control raises several types for non-stabilizable pairs
                raise LinearMPCError(f"no LQR terminal cost for this model and Q: {err}") from None
            P = np.asarray(P, dtype=float)
        else:
            K = np.asarray(control.dlqr(A, B, Q, R)[0]) if _stabilizable(A, B) else np.full((nu, nx), np.nan)
            P = Q.copy()
        # Steady-state Kalman filter on the augmented model (x, d).
        Aa = np.block([[A, Bd], [np.zeros((nd, nx)), np.eye(nd)]])
        Ca = np.hstack([C, Cd])
        Qn = np.zeros((nx + nd, nx + nd))
        Qn[:nx, :nx] = _variances("process_noise", s.process_noise, nx)
        if nd:
            Qn[nx:, nx:] = _variances("disturbance_noise", s.disturbance_noise, nd)
        Rn = _variances("measurement_noise", s.measurement_noise, ny)
        try:
            _, Pk, _ = control.dlqe(Aa, np.eye(nx + nd), Ca, Qn, Rn)
        except Exception as err:
            raise LinearMPCError(f"no steady-state Kalman filter for this model and noise: {err}") from None
        Pk = np.asarray(Pk, dtype=float)
        L = Pk @ Ca.T @ np.linalg.inv(Ca @ Pk @ Ca.T + Rn)  # filter (current-measurement) form
        names = controlled_outputs if controlled_outputs is not None else (s.controlled_outputs or plant.output_names)
        unknown = [y for y in names if y not in plant.output_names]
        if unknown:
            raise LinearMPCError(f"controlled output(s) {unknown} are not measured outputs {plant.output_names}")
        controlled = tuple(plant.output_names.index(y) for y in names)
        Ws = np.diag(R) if s.input_target_weight is None else np.asarray(s.input_target_weight, float)
        if Ws.shape != (nu,) or np.any(Ws <= 0):
            raise LinearMPCError(f"input_target_weight must hold {nu} positive values, got {s.input_target_weight!r}")
        tmap = _target_map(A, B, C, controlled, np.diag(Ws))
        u_lo, u_hi = plant.bounds_array("input")
        x_lo, x_hi = plant.bounds_array("state")
        self.design_ = LinearMPCDesign(
            sysd=sysd, A=A, B=B, C=C, Bd=Bd, Cd=Cd, Q=Q, R=R, P=P, K=np.asarray(K, float), L=L,
            x_op=x_op, u_op=u_op, y_op=x_op[plant.output_indices], controlled=controlled, target_map=tmap,
        )
        self.qp = CondensedQP(
            A, B, Q, R, P, self.horizon, (u_lo - u_op, u_hi - u_op),
            (x_lo - x_op, x_hi - x_op) if s.state_constraints else None, s.state_constraint_penalty,
            s.solver, s.solver_options,
        )
        return self.design_

    # ------------------------------------------------------------------ one move
    def plan(self, x_dev, d=None, r_dev=None) -> tuple[np.ndarray, bool]:
        """The optimal input deviations ``(N, nu)`` from state deviation ``x_dev``.

        ``d``: disturbance estimate (default 0); ``r_dev``: controlled-output set-point
        deviations, one row per horizon step ``0..N`` or one row for all (default 0, i.e. the
        operating point). Returns the plan and the solver's success flag.
        """
        des = self._require_design()
        nx, nd = des.A.shape[0], des.Bd.shape[1]
        d = np.zeros(nd) if d is None else np.asarray(d, float).reshape(nd)
        r = np.zeros((1, len(des.controlled))) if r_dev is None else np.atleast_2d(np.asarray(r_dev, float))
        targets = [des.target(row, d) for row in r]
        xs = np.array([t[0] for t in targets])
        us = np.array([t[1] for t in targets])
        N = self.horizon
        if len(targets) > 1:
            if len(targets) != N + 1:
                raise LinearMPCError(f"r_dev must have 1 or N + 1 = {N + 1} rows, got {len(targets)}")
            xs_path, us_path = xs[1:], us[:-1]
        else:
            xs_path, us_path = xs[0], us[0]
        U, ok, _ = self.qp.solve(np.asarray(x_dev, float).reshape(nx), des.Bd @ d, xs_path, us_path)
        return U, ok

    def _require_design(self) -> LinearMPCDesign:
        if self.design_ is None:
            raise LinearMPCError("LinearMPC is not built yet: call design(plant, control_period) or run it")
        return self.design_

    # ------------------------------------------------------------------ protocol
    def _reset(self, setup: ControlSetup) -> None:
        names = self.settings.controlled_outputs
        if names is None:
            sp = setup.setpoint_preview(np.array([0.0]))[0]
            names = [y for y, v in zip(setup.model.output_names, sp) if np.isfinite(v)]
            if not names:
                raise LinearMPCError("no output has a set-point: nothing for LinearMPC to control")
        self.design(setup.model, setup.control_period, names)
        des = self.design_
        self._xa = np.concatenate([setup.x0 - des.x_op, np.zeros(des.Bd.shape[1])])
        dm = self.settings.disturbance_model or DisturbanceModel()
        self._d_names = (*dm.inputs, *dm.outputs)
        self._started = False
        self._last_plan = None
        self.failures = 0
        self._target_monitor = TargetMonitor(self.name)
        model = setup.model
        self._bounds = (model.bounds_array("state"), model.bounds_array("input"))
        self._names = [*model.state_names, *model.input_names]

    def step(self, obs: Observation) -> np.ndarray | None:
        if not obs.control_instant:
            self.signals.update(dict.fromkeys(signals.SOLVER_HEALTH, math.nan))  # solves happen at control instants
            return None
        obs = self.screen(obs)  # an implausible measurement is a dropout for the Kalman filter
        des, s = self.design_, self.settings
        nx = des.A.shape[0]
        if self._started:
            # Predict over the last control period with the input actually applied (saturated).
            du = obs.u_applied - des.u_op
            x, d = self._xa[:nx], self._xa[nx:]
            self._xa = np.concatenate([des.A @ x + des.B @ du + des.Bd @ d, d])
        self._started = True
        y_dev = obs.y - des.y_op
        if np.all(np.isfinite(y_dev)):
            innov = y_dev - (des.C @ self._xa[:nx] + des.Cd @ self._xa[nx:])
            self._xa = self._xa + des.L @ innov
        # A missing sample: keep the prediction (a partial correction would need another gain).
        x, d = self._xa[:nx], self._xa[nx:]
        if s.preview:
            times = obs.t + self.setup.control_period * np.arange(self.horizon + 1)
            sp = self.setup.setpoint_preview(times)[:, list(des.controlled)]
        else:
            sp = obs.setpoint[list(des.controlled)][None, :]
        r = sp - des.y_op[list(des.controlled)]
        if not np.all(np.isfinite(r)):
            return None
        self._check_target(r[0], d, obs.t)
        U, ok = self.plan(x, d, r if r.shape[0] > 1 else r[0])
        if ok:
            self._last_plan = U
        else:
            self.failures += 1
            # Fallback: the previous plan shifted by one period (hold its last move), or hold.
            if self._last_plan is None:
                U = np.tile(obs.u_applied - des.u_op, (self.horizon, 1))
            else:
                U = np.vstack([self._last_plan[1:], self._last_plan[-1:]])
            self._last_plan = U
        self.signals = {f"d_{name}": float(v) for name, v in zip(self._d_names, d)}
        self.signals.update({signals.SOLVER_SUCCESS: float(ok), signals.FALLBACK: float(not ok),
                             signals.TARGET_SUCCESS: float(self._target_ok)})
        self.signals.update({signals.missing(y): float(n) for y, n in zip(self.setup.model.output_names, self.dropouts)})
        if self.qp.n_slack:
            self.signals["state_slack"] = float(np.max(self.qp.last_slack)) if ok else math.nan
        return des.u_op + U[0]

    def _check_target(self, r_dev: np.ndarray, d: np.ndarray, t: float) -> None:
        """Whether the current set-points have a steady-state target within the bounds."""
        des = self.design_
        xs, us = des.target(r_dev, d)
        why = target_violation(xs + des.x_op, us + des.u_op, *self._bounds, self._names)
        self._target_ok = not why
        self._target_monitor.record(self._target_ok, t, f"the target has {why}, outside the bounds")


def _stabilizable(A: np.ndarray, B: np.ndarray) -> bool:
    n = A.shape[0]
    for lam in np.linalg.eigvals(A):
        if abs(lam) >= 1 - 1e-12 and np.linalg.matrix_rank(np.hstack([A - lam * np.eye(n), B])) < n:
            return False
    return True
