"""Direct collocation of continuous-time optimal-control problems, solved with IPOPT.

Three pieces, as rockit separates an ``Ocp`` from its ``method(DirectCollocation(...))``:

- :class:`TrackingOCP`: *what* is solved — ``dx/dt = f(x, u, p)`` on ``[0, horizon]``, a
  quadratic tracking cost (state, input, input-rate and terminal weights), bounds and terminal
  equalities;
- :class:`DirectCollocation`: *how* it is transcribed — ``n_intervals`` mesh intervals, on each a
  state polynomial of ``degree`` through the interval start and the Legendre or Radau collocation
  points (CasADi ``collocation_points`` / ``collocation_coeff``); inputs piecewise constant per
  interval (or per group of intervals, as an MPC needs) or collocated like the states (a
  continuous input, as the ultra-local OCP needs); the cost integral by the matching quadrature.
  :meth:`DirectCollocation.transcribe` gives the sparse NLP (a :class:`CollocationNLP`);
- :class:`CollocationOCP`: the solver — the NLP built once with ``nlpsol`` (IPOPT, a cold and a
  warm-start instance) and re-solved as a parametric problem (initial state, model parameters,
  references), with warm starts from a previous solution shifted in time (primal *and* dual
  values). ``CollocationOCP(dynamics, horizon, n_intervals, ...)`` builds all three at once;
  :meth:`CollocationOCP.from_problem` takes a problem and a transcription.

:func:`solve_ultra_local_ocp` is the numerical cross-check of
:func:`mfpc_casadi.model_free.optimal.mfpc_closed_form` built on the same class, for the order-1
(``dy/dt = a + alpha u``) and order-2 (``d2y/dt2 = a + alpha u``, state ``(y, dy/dt)``, both
pinned at ``H``) ultra-local models, optionally with bounds on ``u`` (which the closed form does
not handle: the reference for a constrained MFPC).

"""

from __future__ import annotations

import functools
import math
import time
import warnings
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import casadi as ca
import numpy as np

from mfpc_casadi.core.checks import weight_matrix
from mfpc_casadi.core.interrupts import interrupt_guard
from mfpc_casadi.model_free.optimal import (OptimalControlError, UltraLocalTrajectory, check_order,
                                            check_ultra_local_problem)

SCHEMES = ("radau", "legendre")
INPUT_MODES = ("piecewise_constant", "collocated")

#: Largest ``lambda * h`` (per mesh interval) at which the ultra-local collocation resolves the
#: closed form's exponentials (DESIGN §4); coarser meshes are warned about.
RESOLVED_LAMBDA_H = 0.2

#: IPOPT return statuses that count as a solution.
SUCCESS_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")

#: Numeric codes of IPOPT's return statuses (its ApplicationReturnStatus enumeration), so a
#: status can be recorded in a float signal; unknown strings map to -999.
IPOPT_STATUS_CODES = {
    "Solve_Succeeded": 0, "Solved_To_Acceptable_Level": 1, "Infeasible_Problem_Detected": 2,
    "Search_Direction_Becomes_Too_Small": 3, "Diverging_Iterates": 4,
    "User_Requested_Stop": 5, "Feasible_Point_Found": 6, "Maximum_Iterations_Exceeded": -1,
    "Restoration_Failed": -2, "Error_In_Step_Computation": -3, "Maximum_CpuTime_Exceeded": -4,
    "Maximum_WallTime_Exceeded": -5, "Not_Enough_Degrees_Of_Freedom": -10,
    "Invalid_Problem_Definition": -11, "Invalid_Option": -12, "Invalid_Number_Detected": -13,
    "Unrecoverable_Exception": -100, "NonIpopt_Exception_Thrown": -101,
    "Insufficient_Memory": -102, "Internal_Error": -199,
}

#: Quiet IPOPT with tight tolerances; callers may override any key.
DEFAULT_IPOPT_OPTIONS = {
    "ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
    "ipopt.tol": 1e-10, "ipopt.acceptable_tol": 1e-8,
}

#: What a warm-started solve adds: start from the given primal-dual point, barely pushed off
#: the bounds, with a small barrier parameter (otherwise IPOPT walks back to the centre).
WARM_START_OPTIONS = {
    "ipopt.warm_start_init_point": "yes", "ipopt.warm_start_bound_push": 1e-9,
    "ipopt.warm_start_slack_bound_push": 1e-9, "ipopt.warm_start_mult_bound_push": 1e-9,
    "ipopt.mu_init": 1e-6,
}


# ---------------------------------------------------------------------------- the mesh
@dataclass(frozen=True)
class CollocationScheme:
    """Collocation points and coefficients on the unit interval.

    Attributes
    ----------
    scheme : str
        ``"radau"`` (right end is a point) or ``"legendre"`` (interior points only).
    degree : int
        Number of collocation points ``d`` (the state polynomial has degree ``d``).
    tau : numpy.ndarray
        ``[0, tau_1, ..., tau_d]``: the interval start and the collocation points.
    C : numpy.ndarray
        ``(d+1, d)``: ``h x'(tau_j) = sum_r X_r C[r, j]``.
    D : numpy.ndarray
        ``(d+1,)``: ``x(1) = sum_r X_r D[r]``.
    B : numpy.ndarray
        ``(d,)``: quadrature weights on the collocation points (``int_0^1 g ~ sum_j B_j g(tau_j)``).
    """

    scheme: str
    degree: int
    tau: np.ndarray
    C: np.ndarray
    D: np.ndarray
    B: np.ndarray

    def basis(self, s) -> tuple[np.ndarray, np.ndarray]:
        """Lagrange basis on ``tau`` and its derivative (per unit ``s``) at points ``s`` in [0, 1].

        Parameters
        ----------
        s : float or array_like
            Points of the unit interval.

        Returns
        -------
        tuple of numpy.ndarray
            The basis and its derivative, each of shape ``(len(s), d + 1)``.
        """
        s = np.atleast_1d(np.asarray(s, dtype=float))
        nodes = self.tau
        L = np.ones((s.size, nodes.size))
        dL = np.zeros((s.size, nodes.size))
        for r, tr in enumerate(nodes):
            others = np.delete(nodes, r)
            denom = np.prod(tr - others)
            factors = s[:, None] - others[None, :]
            L[:, r] = np.prod(factors, axis=1) / denom
            # product rule: sum over the factor left out
            for m in range(others.size):
                dL[:, r] += np.prod(np.delete(factors, m, axis=1), axis=1) / denom
        return L, dL


@functools.lru_cache(maxsize=None)
def collocation_scheme(degree: int = 3, scheme: str = "radau") -> CollocationScheme:
    """The :class:`CollocationScheme` of a given degree (cached).

    Parameters
    ----------
    degree : int
        Collocation points per interval, 1..9. Default: 3.
    scheme : {"radau", "legendre"}
        Radau IIA (the interval's end is a point) or Gauss-Legendre points. Default: ``"radau"``.

    Examples
    --------
    >>> s = collocation_scheme(3, "radau")
    >>> float(s.tau[-1]), round(float(s.B.sum()), 12)
    (1.0, 1.0)
    """
    if scheme not in SCHEMES:
        raise OptimalControlError(f"unknown collocation scheme {scheme!r}; use one of {SCHEMES}")
    if not (isinstance(degree, (int, np.integer)) and 1 <= degree <= 9):
        raise OptimalControlError(f"collocation degree must be an integer in 1..9, got {degree!r}")
    points = ca.collocation_points(int(degree), scheme)
    C, D, B = ca.collocation_coeff(points)
    return CollocationScheme(
        scheme=scheme, degree=int(degree), tau=np.concatenate([[0.0], points]),
        C=np.array(C.full()), D=np.array(D.full()).ravel(), B=np.array(B.full()).ravel(),
    )



# ---------------------------------------------------------------------------- the problem
def _bounds(kind: str, bounds, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``(lower, upper)`` arrays of size ``n`` (unbounded for None), checked."""
    if bounds is None:
        return np.full(n, -np.inf), np.full(n, np.inf)
    lo = np.broadcast_to(np.asarray(bounds[0], dtype=float), (n,)).copy()
    hi = np.broadcast_to(np.asarray(bounds[1], dtype=float), (n,)).copy()
    bad = np.nonzero(lo > hi)[0]
    if bad.size:
        raise OptimalControlError(
            f"infeasible {kind} bounds: lower > upper at index {bad.tolist()} "
            f"(lower {lo[bad].tolist()}, upper {hi[bad].tolist()})")
    if np.any(np.isnan(lo)) or np.any(np.isnan(hi)):
        raise OptimalControlError(f"{kind} bounds contain NaN")
    return lo, hi


@dataclass(frozen=True, eq=False)
class TrackingOCP:
    """A continuous-time optimal-control problem with a quadratic tracking cost (what is solved).

    Minimize ``int_0^H (x - x_ref)' Q (x - x_ref) + (u - u_ref)' R (u - u_ref) dt
    + sum_j (u_j - u_(j-1))' rate_weight (u_j - u_(j-1)) + (x(H) - x_ref_H)' terminal_weight (x(H) - x_ref_H)``
    subject to ``dx/dt = f(x, u, p)``, ``x(0) = x0``, the bounds and ``x_i(H) = x_ref_H,i`` for
    the terminal-equality states. ``x0``, ``p``, the references and the input before the
    horizon (``u_(-1)``) are parameters of each solve. The weights are normalized to matrices.

    Parameters
    ----------
    dynamics : casadi.Function
        ``f(x, u, p) -> dx/dt`` (e.g. ``Plant.ode_function``); ``p`` may be empty.
    horizon : float
        ``H``, in the model's time unit.
    Q : array_like, optional
        State weight (scalar, diagonal or full, PSD). Default: zero.
    R : array_like, optional
        Input weight. Default: zero.
    rate_weight : array_like, optional
        Weight of the moves between consecutive held inputs (piecewise-constant inputs only).
        Default: None (no move penalty).
    terminal_weight : array_like, optional
        Weight of ``x(H) - x_ref_H``. Default: None.
    state_bounds, input_bounds : (lower, upper) arrays, optional
        Bounds (``inf`` where unbounded). Default: unbounded.
    terminal_equality : sequence of int
        Indices of states constrained to ``x_ref_H`` at ``H``. Default: none.

    Examples
    --------
    >>> x, u = ca.SX.sym("x"), ca.SX.sym("u")
    >>> problem = TrackingOCP(ca.Function("f", [x, u, ca.SX.sym("p", 0)], [-x + u]), horizon=2.0, Q=1.0, R=0.1)
    >>> problem.nx, problem.nu, problem.R
    (1, 1, array([[0.1]]))
    """

    dynamics: ca.Function
    horizon: float
    Q: np.ndarray | None = None
    R: np.ndarray | None = None
    rate_weight: np.ndarray | None = None
    terminal_weight: np.ndarray | None = None
    state_bounds: tuple[np.ndarray, np.ndarray] | None = None
    input_bounds: tuple[np.ndarray, np.ndarray] | None = None
    terminal_equality: Sequence[int] = ()

    def __post_init__(self):
        f = self.dynamics
        if not isinstance(f, ca.Function) or f.n_in() != 3:
            raise OptimalControlError("dynamics must be a casadi.Function f(x, u, p) -> dx/dt")
        if not (math.isfinite(self.horizon) and self.horizon > 0):
            raise OptimalControlError(f"horizon must be positive and finite, got {self.horizon}")
        nx, nu = f.size1_in(0), f.size1_in(1)
        normalized = {
            "horizon": float(self.horizon),
            "Q": weight_matrix("Q", self.Q, nx, error=OptimalControlError),
            "R": weight_matrix("R", self.R, nu, error=OptimalControlError),
            "rate_weight": weight_matrix("rate_weight", self.rate_weight, nu, allow_none=True,
                                         error=OptimalControlError),
            "terminal_weight": weight_matrix("terminal_weight", self.terminal_weight, nx, allow_none=True,
                                             error=OptimalControlError),
            "state_bounds": _bounds("state", self.state_bounds, nx),
            "input_bounds": _bounds("input", self.input_bounds, nu),
            "terminal_equality": tuple(int(i) for i in self.terminal_equality),
        }
        for i in normalized["terminal_equality"]:
            if not 0 <= i < nx:
                raise OptimalControlError(f"terminal-equality state index {i} out of range 0..{nx - 1}")
        for name, value in normalized.items():
            object.__setattr__(self, name, value)

    @property
    def nx(self) -> int:
        """Number of states."""
        return self.dynamics.size1_in(0)

    @property
    def nu(self) -> int:
        """Number of inputs."""
        return self.dynamics.size1_in(1)

    @property
    def n_p(self) -> int:
        """Number of model parameters ``p``."""
        return self.dynamics.size1_in(2)


# ---------------------------------------------------------------------------- the transcription
@dataclass(frozen=True, eq=False)
class CollocationNLP:
    """The NLP a :class:`DirectCollocation` makes of an :class:`TrackingOCP`, with its index tables.

    Attributes
    ----------
    nlp : dict
        ``{"x", "p", "f", "g"}`` for ``casadi.nlpsol``: decision variables, parameters, cost,
        equality constraints (``g = 0``).
    lbw, ubw : numpy.ndarray
        Bounds of the decision variables.
    idx_x : numpy.ndarray
        ``(n_intervals, degree + 1, nx)``: where each state node is in the decision vector.
    idx_xN : numpy.ndarray
        Where ``x(H)`` is.
    idx_u : numpy.ndarray
        ``(n_moves, nu)`` (held inputs) or ``(n_intervals, degree, nu)`` (collocated inputs).
    idx_g : numpy.ndarray
        ``(n_intervals, degree + 1, nx)``: the collocation equations of each interval and, last,
        its continuity equation.
    p_slices : dict
        Where ``x0``, ``p``, ``xref``, ``uref``, ``xT`` and ``uprev`` are in the parameter vector.
    n_params, n_w, n_g, n_moves : int
        Sizes: parameters, decision variables, constraints, input values.
    mesh : CollocationScheme
        The collocation points and coefficients.
    """

    nlp: dict
    lbw: np.ndarray
    ubw: np.ndarray
    idx_x: np.ndarray
    idx_xN: np.ndarray
    idx_u: np.ndarray
    idx_g: np.ndarray
    p_slices: dict
    n_params: int
    n_w: int
    n_g: int
    n_moves: int
    mesh: CollocationScheme


#: The parameter vector of every solve, in this order.
_PARAMETERS = ("x0", "p", "xref", "uref", "xT", "uprev")


class _Variables:
    """Decision variables created one block at a time, with their bounds and indices."""

    def __init__(self):
        self.w, self.lbw, self.ubw, self.count = [], [], [], 0

    def new(self, name: str, n: int, lo, hi):
        v = ca.SX.sym(name, n)
        self.w.append(v)
        self.lbw.append(np.broadcast_to(lo, (n,)))
        self.ubw.append(np.broadcast_to(hi, (n,)))
        idx = np.arange(self.count, self.count + n)
        self.count += n
        return v, idx


@dataclass(frozen=True)
class DirectCollocation:
    """Direct collocation of an :class:`TrackingOCP` (how it is transcribed into an NLP).

    Parameters
    ----------
    n_intervals : int
        Mesh intervals ``N`` (length ``h = H / N``).
    degree : int
        Collocation points per interval. Default: 3.
    scheme : {"radau", "legendre"}
        Collocation points. Default: ``"radau"``.
    input_mode : {"piecewise_constant", "collocated"}
        Inputs held per group of ``intervals_per_input`` intervals (MPC), or collocated like the
        states (a continuous input; no rate weight then). Default: ``"piecewise_constant"``.
    intervals_per_input : int
        Intervals sharing one held input (``n_intervals`` must be a multiple of it). Default: 1.
    interval_parameters : bool
        Model parameters given per mesh interval: the parameter ``p`` of the NLP then has
        ``n_p * n_intervals`` entries, ``n_p`` for each interval in turn (a scenario tree's
        branches change a parameter along the horizon). Default: False (one ``p`` for all).

    Examples
    --------
    >>> x, u = ca.SX.sym("x"), ca.SX.sym("u")
    >>> problem = TrackingOCP(ca.Function("f", [x, u, ca.SX.sym("p", 0)], [-x + u]), horizon=2.0, Q=1.0, R=0.1)
    >>> nlp = DirectCollocation(n_intervals=10).transcribe(problem)
    >>> nlp.n_w, nlp.n_moves        # 10 intervals x 4 state nodes + x(H), 10 held inputs
    (51, 10)
    """

    n_intervals: int
    degree: int = 3
    scheme: str = "radau"
    input_mode: str = "piecewise_constant"
    intervals_per_input: int = 1
    interval_parameters: bool = False

    def __post_init__(self):
        N, m = self.n_intervals, self.intervals_per_input
        if not (isinstance(N, (int, np.integer)) and N >= 1):
            raise OptimalControlError(f"n_intervals must be a positive integer, got {N!r}")
        if self.input_mode not in INPUT_MODES:
            raise OptimalControlError(f"unknown input_mode {self.input_mode!r}; use one of {INPUT_MODES}")
        if not (isinstance(m, (int, np.integer)) and m >= 1 and N % m == 0):
            raise OptimalControlError(f"n_intervals ({N}) must be a multiple of intervals_per_input ({m})")
        collocation_scheme(self.degree, self.scheme)  # checks scheme and degree
        object.__setattr__(self, "n_intervals", int(N))
        object.__setattr__(self, "degree", int(self.degree))
        object.__setattr__(self, "intervals_per_input", int(m))

    @property
    def n_moves(self) -> int:
        """Input values per input: one per held group, or one per collocation point."""
        N = self.n_intervals
        return N // self.intervals_per_input if self.input_mode == "piecewise_constant" else N * self.degree

    def transcribe(self, problem: TrackingOCP) -> CollocationNLP:
        """The NLP of ``problem`` on this mesh.

        Parameters
        ----------
        problem : TrackingOCP
            What to transcribe.
        """
        if problem.rate_weight is not None and self.input_mode == "collocated":
            raise OptimalControlError("a rate weight needs piecewise-constant inputs")
        mesh = collocation_scheme(self.degree, self.scheme)
        params, p_slices, n_params = self._parameters(problem)
        var = _Variables()
        X, XN, idx_x, idx_xN = self._state_variables(problem, var)
        U, idx_u = self._input_variables(problem, var)
        g, J, idx_g = self._dynamics_and_stage_cost(problem, mesh, params, X, XN, U)
        J = self._terminal_terms(problem, params, XN, U, g, J)
        n_g = int(sum(gi.numel() for gi in g))
        nlp = {"x": ca.vertcat(*var.w), "p": ca.vertcat(*(params[k] for k in _PARAMETERS)), "f": J,
               "g": ca.vertcat(*g)}
        return CollocationNLP(
            nlp=nlp, lbw=np.concatenate(var.lbw), ubw=np.concatenate(var.ubw), idx_x=idx_x, idx_xN=idx_xN,
            idx_u=idx_u, idx_g=idx_g, p_slices=p_slices, n_params=n_params, n_w=var.count, n_g=n_g,
            n_moves=self.n_moves, mesh=mesh)

    def _parameters(self, problem: TrackingOCP):
        """Symbols of x0, p, per-interval references, the terminal reference and the input before."""
        nx, nu, N = problem.nx, problem.nu, self.n_intervals
        xref, uref = ca.SX.sym("xref", nx, N), ca.SX.sym("uref", nu, N)
        n_p = problem.n_p * N if self.interval_parameters else problem.n_p
        params = {"x0": ca.SX.sym("x0", nx), "p": ca.SX.sym("p", n_p), "xref": ca.vec(xref),
                  "uref": ca.vec(uref), "xT": ca.SX.sym("xrefT", nx), "uprev": ca.SX.sym("uprev", nu)}
        # the parameters of interval k: its own column, or the one p of every interval
        params["p_matrix"] = (ca.reshape(params["p"], problem.n_p, N) if self.interval_parameters
                              else ca.repmat(params["p"], 1, N))
        sizes = [nx, n_p, nx * N, nu * N, nx, nu]
        offsets = np.cumsum([0] + sizes)
        p_slices = dict(zip(_PARAMETERS, (slice(a, b) for a, b in zip(offsets[:-1], offsets[1:]))))
        params["xref_matrix"], params["uref_matrix"] = xref, uref  # the same symbols, by interval
        return params, p_slices, int(offsets[-1])

    def _state_variables(self, problem: TrackingOCP, var: _Variables):
        N, d, nx = self.n_intervals, self.degree, problem.nx
        x_lo, x_hi = problem.state_bounds
        idx_x = np.zeros((N, d + 1, nx), dtype=int)
        X = []
        for k in range(N):
            nodes = []
            for j in range(d + 1):
                # the very first node is x0 (an equality constraint); bounding it would make an
                # estimate slightly outside the bounds infeasible
                lo, hi = (-np.inf, np.inf) if (k == 0 and j == 0) else (x_lo, x_hi)
                v, idx_x[k, j] = var.new(f"x_{k}_{j}", nx, lo, hi)
                nodes.append(v)
            X.append(nodes)
        XN, idx_xN = var.new("x_N", nx, x_lo, x_hi)
        return X, XN, idx_x, idx_xN

    def _input_variables(self, problem: TrackingOCP, var: _Variables):
        nu, (u_lo, u_hi) = problem.nu, problem.input_bounds
        if self.input_mode == "piecewise_constant":
            idx_u = np.zeros((self.n_moves, nu), dtype=int)
            U = []
            for m in range(self.n_moves):
                v, idx_u[m] = var.new(f"u_{m}", nu, u_lo, u_hi)
                U.append(v)
            return U, idx_u
        idx_u = np.zeros((self.n_intervals, self.degree, nu), dtype=int)
        U = []
        for k in range(self.n_intervals):
            row = []
            for j in range(self.degree):
                v, idx_u[k, j] = var.new(f"u_{k}_{j}", nu, u_lo, u_hi)
                row.append(v)
            U.append(row)
        return U, idx_u

    def _dynamics_and_stage_cost(self, problem: TrackingOCP, mesh: CollocationScheme, params, X, XN, U):
        """Initial condition, collocation and continuity equations; the quadrature of the stage cost."""
        N, d, nx = self.n_intervals, self.degree, problem.nx
        C, D, B = mesh.C, mesh.D, mesh.B
        h = problem.horizon / N
        Qm, Rm = ca.DM(problem.Q), ca.DM(problem.R)
        J = 0
        g = [X[0][0] - params["x0"]]
        gcount = nx
        idx_g = np.zeros((N, d + 1, nx), dtype=int)
        for k in range(N):
            xr, ur = params["xref_matrix"][:, k], params["uref_matrix"][:, k]
            for j in range(1, d + 1):
                xp = sum(C[r, j - 1] * X[k][r] for r in range(d + 1))
                uk = U[k // self.intervals_per_input] if self.input_mode == "piecewise_constant" else U[k][j - 1]
                g.append(xp - h * problem.dynamics(X[k][j], uk, params["p_matrix"][:, k]))
                idx_g[k, j - 1] = np.arange(gcount, gcount + nx)
                gcount += nx
                ex, eu = X[k][j] - xr, uk - ur
                J += h * B[j - 1] * (ca.bilin(Qm, ex, ex) + ca.bilin(Rm, eu, eu))
            x_end = sum(D[r] * X[k][r] for r in range(d + 1))
            nxt = X[k + 1][0] if k + 1 < N else XN
            g.append(nxt - x_end)
            idx_g[k, d] = np.arange(gcount, gcount + nx)
            gcount += nx
        return g, J, idx_g

    def _terminal_terms(self, problem: TrackingOCP, params, XN, U, g: list, J):
        """The rate and terminal weights' terms of the cost; the terminal equalities (appended to ``g``)."""
        if problem.rate_weight is not None:
            Sm = ca.DM(problem.rate_weight)
            prev = params["uprev"]
            for m in range(self.n_moves):
                J += ca.bilin(Sm, U[m] - prev, U[m] - prev)
                prev = U[m]
        if problem.terminal_weight is not None:
            e = XN - params["xT"]
            J += ca.bilin(ca.DM(problem.terminal_weight), e, e)
        for i in problem.terminal_equality:
            g.append(XN[i] - params["xT"][i])
        return J


# ---------------------------------------------------------------------------- solutions
@dataclass
class OCPSolution:
    """One solve of a :class:`CollocationOCP`.

    Attributes
    ----------
    success : bool
        IPOPT reported ``Solve_Succeeded`` or ``Solved_To_Acceptable_Level``.
    status : str
        IPOPT's return status.
    iterations : int
        IPOPT iterations.
    cost : float
        Objective value.
    solve_time : float
        Wall time of the solver call, in seconds.
    warm : bool
        Whether the solve was warm-started.
    t_mesh : numpy.ndarray
        Mesh times ``0, h, ..., H``.
    x_nodes : numpy.ndarray
        ``(n_intervals, d + 1, nx)``: states at each interval's start and collocation points.
    x_final : numpy.ndarray
        State at ``H``.
    u_values : numpy.ndarray
        Piecewise-constant inputs ``(n_moves, nu)``, or collocated ones ``(n_intervals, d, nu)``.
    w, lam_g, lam_x : numpy.ndarray
        Raw primal and dual vectors (what a warm start shifts).
    ocp : CollocationOCP
        The OCP solved (its mesh interpolates the solution).
    """

    success: bool
    status: str
    iterations: int
    cost: float
    solve_time: float
    warm: bool
    t_mesh: np.ndarray
    x_nodes: np.ndarray
    x_final: np.ndarray
    u_values: np.ndarray
    w: np.ndarray = field(repr=False)
    lam_g: np.ndarray = field(repr=False)
    lam_x: np.ndarray = field(repr=False)
    ocp: "CollocationOCP" = field(repr=False, default=None)

    @property
    def status_code(self) -> int:
        """IPOPT's numeric return status (0 = solved, see ``IPOPT_STATUS_CODES``)."""
        return IPOPT_STATUS_CODES.get(self.status, -999)

    @property
    def x_mesh(self) -> np.ndarray:
        """States at the mesh times, ``(n_intervals + 1, nx)``."""
        return np.vstack([self.x_nodes[:, 0, :], self.x_final[None, :]])

    def costate_mesh(self) -> np.ndarray:
        """Costate ``p(t_k) = dJ*/dx(t_k)`` at the mesh times, ``(n_intervals + 1, nx)``.

        From the multipliers of the initial-condition and continuity constraints (IPOPT's
        Lagrangian is ``f + lam_g' g`` with ``g = x_k - x_end(k-1)``, so ``p = -lam_g``). At the
        mesh points these are superconvergent like the states, unlike the stage values.
        """
        ocp = self.ocp
        idx_g = ocp.nlp.idx_g
        rows = [self.lam_g[:ocp.nx]] + [self.lam_g[idx_g[k, ocp.degree]] for k in range(ocp.n_intervals)]
        return -np.vstack(rows)

    def _locate(self, t):
        ocp = self.ocp
        t = np.atleast_1d(np.asarray(t, dtype=float))
        h = ocp.horizon / ocp.n_intervals
        k = np.clip(np.floor(t / h).astype(int), 0, ocp.n_intervals - 1)
        return k, (t - k * h) / h, h

    def x(self, t) -> np.ndarray:
        """The collocation polynomials at times ``t`` (``(len(t), nx)``).

        Parameters
        ----------
        t : float or array_like
            Times in ``[0, H]``.
        """
        k, s, _ = self._locate(t)
        L, _ = self.ocp.mesh.basis(s)
        return np.einsum("nr,nri->ni", L, self.x_nodes[k])

    def xdot(self, t) -> np.ndarray:
        """Time derivative of the collocation polynomials at ``t``.

        Parameters
        ----------
        t : float or array_like
            Times in ``[0, H]``.
        """
        k, s, h = self._locate(t)
        _, dL = self.ocp.mesh.basis(s)
        return np.einsum("nr,nri->ni", dL, self.x_nodes[k]) / h

    def u(self, t) -> np.ndarray:
        """Inputs at ``t``: the held value, or the interpolated collocated inputs.

        Parameters
        ----------
        t : float or array_like
            Times in ``[0, H]``.
        """
        ocp = self.ocp
        k, s, _ = self._locate(t)
        if ocp.input_mode == "piecewise_constant":
            return self.u_values[k // ocp.intervals_per_input]
        # collocated inputs: the degree d-1 polynomial through the d collocation values
        pts = ocp.mesh.tau[1:]
        out = np.zeros((k.size, ocp.nu))
        for r, tr in enumerate(pts):
            others = np.delete(pts, r)
            lr = np.prod(s[:, None] - others[None, :], axis=1) / np.prod(tr - others)
            out += lr[:, None] * self.u_values[k, r, :]
        return out


def shift_index_maps(nlp: CollocationNLP, method: DirectCollocation, shift: int) -> tuple[np.ndarray, np.ndarray]:
    """Index maps ``(w_map, g_map)`` of one transcription moved ``shift`` intervals ahead.

    See :meth:`CollocationOCP.shift_maps` (which caches them); a scenario tree applies them to
    each of its transcriptions.

    Parameters
    ----------
    nlp : CollocationNLP
        The transcription (its index tables).
    method : DirectCollocation
        The mesh it was made on.
    shift : int
        Mesh intervals to move.
    """
    s, N, d = int(shift), method.n_intervals, method.degree
    nx = nlp.idx_xN.size
    w_map = np.arange(nlp.n_w)
    g_map = np.arange(nlp.n_g)
    for k in range(N):
        if k + s < N:
            w_map[nlp.idx_x[k]] = nlp.idx_x[k + s]
            g_map[nlp.idx_g[k]] = nlp.idx_g[k + s]
        else:
            w_map[nlp.idx_x[k]] = np.broadcast_to(nlp.idx_xN, (d + 1, nx))
            g_map[nlp.idx_g[k]] = nlp.idx_g[N - 1]
    if method.input_mode == "piecewise_constant":
        if s % method.intervals_per_input:
            raise OptimalControlError(
                f"a shift of {s} intervals does not align with inputs held for {method.intervals_per_input}")
        sm = s // method.intervals_per_input
        for m in range(nlp.n_moves):
            w_map[nlp.idx_u[m]] = nlp.idx_u[min(m + sm, nlp.n_moves - 1)]
    else:
        for k in range(N):
            w_map[nlp.idx_u[k]] = nlp.idx_u[min(k + s, N - 1)]
    return w_map, g_map


# ---------------------------------------------------------------------------- the solver
class CollocationOCP:
    """An :class:`TrackingOCP` transcribed by :class:`DirectCollocation`, built once, solved many times.

    ``CollocationOCP(dynamics, horizon, n_intervals, ...)`` makes the problem and the
    transcription from its arguments; :meth:`from_problem` takes them ready-made. The NLP is
    built once with ``nlpsol`` (IPOPT: a cold-start and a warm-start instance); ``x0``, ``p``,
    the references (one per interval) and the input before the horizon are parameters of each
    :meth:`solve`.

    Parameters
    ----------
    dynamics : casadi.Function
        ``f(x, u, p) -> dx/dt`` (e.g. ``Plant.ode_function``); ``p`` may be empty.
    horizon : float
        ``H`` in the model's time unit.
    n_intervals : int
        Mesh intervals ``N`` (length ``h = H / N``).
    degree : int
        Collocation points per interval. Default: 3.
    scheme : {"radau", "legendre"}
        Collocation points. Default: ``"radau"``.
    input_mode : {"piecewise_constant", "collocated"}
        Inputs held per group of ``intervals_per_input`` intervals (MPC), or collocated like the
        states (a continuous input; no rate weight then). Default: ``"piecewise_constant"``.
    intervals_per_input : int
        Intervals sharing one held input (``n_intervals`` must be a multiple of it). Default: 1.
    state_bounds, input_bounds : (lower, upper) arrays, optional
        Bounds enforced at every collocation point (states) and on every input value.
    Q, R : array_like, optional
        State and input weights of the tracking integral (scalar, diagonal or full, PSD).
    rate_weight : array_like, optional
        Weight of the moves between consecutive held inputs, the first from ``u_prev``.
    terminal_weight : array_like, optional
        Weight of ``x(H) - x_ref_H``.
    terminal_equality : sequence of int
        Indices of states constrained to ``x_ref_H`` at ``H``.
    solver_options : mapping, optional
        ``nlpsol`` options on top of :data:`DEFAULT_IPOPT_OPTIONS` (e.g. ``{"ipopt.max_iter": 50}``).

    Attributes
    ----------
    problem : TrackingOCP
        What is solved.
    method : DirectCollocation
        How it is transcribed.
    nlp : CollocationNLP
        The transcription.

    Examples
    --------
    >>> x, u = ca.SX.sym("x"), ca.SX.sym("u")
    >>> f = ca.Function("f", [x, u, ca.SX.sym("p", 0)], [-x + u])
    >>> ocp = CollocationOCP(f, horizon=2.0, n_intervals=10, Q=1.0, R=0.1)
    >>> sol = ocp.solve(x0=[1.0])
    >>> sol.success, sol.u_values.shape
    (True, (10, 1))
    """

    def __init__(
        self,
        dynamics: ca.Function,
        horizon: float,
        n_intervals: int,
        degree: int = 3,
        scheme: str = "radau",
        input_mode: str = "piecewise_constant",
        intervals_per_input: int = 1,
        state_bounds: tuple[Sequence[float], Sequence[float]] | None = None,
        input_bounds: tuple[Sequence[float], Sequence[float]] | None = None,
        Q=None, R=None, rate_weight=None, terminal_weight=None,
        terminal_equality: Sequence[int] = (),
        solver_options: Mapping | None = None,
    ):
        problem = TrackingOCP(dynamics, horizon, Q=Q, R=R, rate_weight=rate_weight, terminal_weight=terminal_weight,
                             state_bounds=state_bounds, input_bounds=input_bounds,
                             terminal_equality=terminal_equality)
        method = DirectCollocation(n_intervals, degree, scheme, input_mode, intervals_per_input)
        self._build(problem, method, solver_options)

    @classmethod
    def from_problem(cls, problem: TrackingOCP, method: DirectCollocation,
                     solver_options: Mapping | None = None) -> "CollocationOCP":
        """The solver of ``problem`` transcribed by ``method``.

        Parameters
        ----------
        problem : TrackingOCP
            What to solve.
        method : DirectCollocation
            How to transcribe it.
        solver_options : mapping, optional
            ``nlpsol`` options on top of :data:`DEFAULT_IPOPT_OPTIONS`.
        """
        ocp = cls.__new__(cls)
        ocp._build(problem, method, solver_options)
        return ocp

    def _build(self, problem: TrackingOCP, method: DirectCollocation, solver_options) -> None:
        self.problem, self.method = problem, method
        self.nlp = self._transcribe(problem, method)
        self.nx, self.nu, self.n_p = problem.nx, problem.nu, problem.n_p
        self.horizon, self.n_intervals, self.degree = problem.horizon, method.n_intervals, method.degree
        self.scheme, self.input_mode = method.scheme, method.input_mode
        self.intervals_per_input, self.n_moves, self.mesh = method.intervals_per_input, self.nlp.n_moves, self.nlp.mesh
        self._shift_cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.set_solver_options(solver_options)

    def _transcribe(self, problem: TrackingOCP, method: DirectCollocation) -> CollocationNLP:
        """The NLP solved (one transcription here; a scenario tree joins several)."""
        return method.transcribe(problem)

    def set_solver_options(self, solver_options: Mapping | None = None) -> None:
        """(Re)create the cold and warm IPOPT solvers with these ``nlpsol`` options.

        Parameters
        ----------
        solver_options : mapping, optional
            Options on top of :data:`DEFAULT_IPOPT_OPTIONS`; the warm solver adds
            :data:`WARM_START_OPTIONS` (unless overridden here).
        """
        opts = {**DEFAULT_IPOPT_OPTIONS, **dict(solver_options or {})}
        self.solver_options = opts
        nlp = self.nlp.nlp
        self._solver = ca.nlpsol("ocp_cold", "ipopt", nlp, opts)
        self._warm_solver = ca.nlpsol("ocp_warm", "ipopt", nlp, {**opts, **WARM_START_OPTIONS, **{
            k: v for k, v in dict(solver_options or {}).items() if k in WARM_START_OPTIONS}})

    @property
    def mesh_times(self) -> np.ndarray:
        """``0, h, ..., H``."""
        return np.linspace(0.0, self.horizon, self.n_intervals + 1)

    def node_times(self) -> np.ndarray:
        """Times of the interval starts and collocation points, ``(n_intervals, d + 1)``."""
        h = self.horizon / self.n_intervals
        return (np.arange(self.n_intervals)[:, None] + self.mesh.tau[None, :]) * h

    # ---------------------------------------------------------------- solving
    def parameter_vector(self, x0, p=None, x_ref=None, u_ref=None, x_ref_terminal=None, u_prev=None) -> np.ndarray:
        """Pack the parameters of one solve (see :meth:`solve` for the arguments).

        Parameters
        ----------
        x0 : array_like
            Initial state.
        p : array_like, optional
            Model parameters.
        x_ref, u_ref : array_like, optional
            References per interval (``(n_intervals, n)``) or constant (``(n,)``); default 0.
        x_ref_terminal : array_like, optional
            Reference of ``x(H)``; default ``x_ref``'s last row.
        u_prev : array_like, optional
            Input applied before the horizon; default 0.
        """
        nx, nu, N = self.nx, self.nu, self.n_intervals
        slices = self.nlp.p_slices
        out = np.zeros(self.nlp.n_params)

        def rows(name, value, n):
            arr = np.zeros((N, n)) if value is None else np.asarray(value, dtype=float)
            if arr.ndim <= 1:
                arr = np.broadcast_to(arr.reshape(-1), (N, n)) if arr.size == n else arr
            if arr.shape != (N, n):
                raise OptimalControlError(f"{name} must have shape ({N}, {n}) or ({n},), got {np.shape(value)}")
            return arr

        x0 = np.asarray(x0, dtype=float).reshape(-1)
        if x0.size != nx:
            raise OptimalControlError(f"x0 has {x0.size} entries, expected {nx}")
        out[slices["x0"]] = x0
        pv = np.zeros(0) if p is None else np.asarray(p, dtype=float).reshape(-1)
        if pv.size != self.n_p:
            raise OptimalControlError(f"p has {pv.size} entries, expected {self.n_p}")
        out[slices["p"]] = pv
        xr = rows("x_ref", x_ref, nx)
        out[slices["xref"]] = xr.reshape(-1)  # column k of the (nx, N) matrix = row k
        out[slices["uref"]] = rows("u_ref", u_ref, nu).reshape(-1)
        xT = xr[-1] if x_ref_terminal is None else np.asarray(x_ref_terminal, dtype=float).reshape(-1)
        out[slices["xT"]] = xT
        out[slices["uprev"]] = np.zeros(nu) if u_prev is None else np.asarray(u_prev, dtype=float).reshape(-1)
        if not np.all(np.isfinite(out)):
            raise OptimalControlError("OCP parameters (x0, p, references) must be finite")
        return out

    def initial_guess(self, x0, u=None) -> np.ndarray:
        """A flat primal guess: every state node at ``x0``, every input at ``u``.

        Parameters
        ----------
        x0 : array_like
            The state every node starts at.
        u : array_like, optional
            The input every input value starts at; default 0.
        """
        nlp = self.nlp
        idx_x, idx_xN, idx_u = self._guess_indices()
        w = np.zeros(nlp.n_w)
        w[idx_x] = np.asarray(x0, dtype=float).reshape(-1)
        w[idx_xN] = np.asarray(x0, dtype=float).reshape(-1)
        w[idx_u] = 0.0 if u is None else np.asarray(u, dtype=float).reshape(-1)
        return np.clip(w, nlp.lbw, nlp.ubw)

    def _guess_indices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Where the state nodes, the final state and the inputs are (a scenario tree: all its copies)."""
        return self.nlp.idx_x, self.nlp.idx_xN, self.nlp.idx_u

    def shift_maps(self, shift: int) -> tuple[np.ndarray, np.ndarray]:
        """Index maps ``(w_map, g_map)`` moving a solution ``shift`` intervals ahead in time.

        ``w_new = w_old[w_map]``: interval ``k`` takes interval ``k + shift``'s values; the tail
        intervals are filled with the old final state (a steady continuation) and the last input.

        Parameters
        ----------
        shift : int
            Mesh intervals to move (a multiple of ``intervals_per_input`` for held inputs).
        """
        s = int(shift)
        if s not in self._shift_cache:
            self._shift_cache[s] = shift_index_maps(self.nlp, self.method, s)
        return self._shift_cache[s]

    def shifted_guess(self, solution: OCPSolution, shift: int, x0) -> np.ndarray:
        """The primal values of ``solution`` moved ``shift`` intervals ahead, starting at ``x0``.

        Parameters
        ----------
        solution : OCPSolution
            A previous solution.
        shift : int
            Mesh intervals since it was computed.
        x0 : array_like
            The new initial state.
        """
        w_map, _ = self.shift_maps(shift) if shift else (slice(None), None)
        w0 = solution.w[w_map].copy()
        w0[self._initial_nodes()] = np.asarray(x0, dtype=float).reshape(-1)  # pinned to x0 anyway
        return np.clip(w0, self.nlp.lbw, self.nlp.ubw)

    def _initial_nodes(self) -> np.ndarray:
        """Where the initial state is in the decision vector (a scenario tree has one per scenario)."""
        return self.nlp.idx_x[0, 0]

    def solve(self, x0, p=None, x_ref=None, u_ref=None, x_ref_terminal=None, u_prev=None,
              guess: np.ndarray | None = None, warm_start: OCPSolution | None = None,
              shift: int = 0) -> OCPSolution:
        """Solve once.

        Parameters
        ----------
        x0 : array_like
            Initial state.
        p : array_like, optional
            Model parameters passed to ``dynamics``.
        x_ref, u_ref : array_like, optional
            References per interval (``(n_intervals, n)``) or constant (``(n,)``); default 0.
        x_ref_terminal : array_like, optional
            Reference of ``x(H)`` (terminal weight and equalities); default ``x_ref``'s last row.
        u_prev : array_like, optional
            Input applied before the horizon (rate weight).
        guess : numpy.ndarray, optional
            Primal starting point for a cold solve (default :meth:`initial_guess`).
        warm_start : OCPSolution, optional
            Previous solution: its primal and dual values, shifted ``shift`` intervals ahead,
            start IPOPT with ``warm_start_init_point``.
        shift : int
            Intervals between the previous solve and this one.
        """
        pv = self.parameter_vector(x0, p, x_ref, u_ref, x_ref_terminal, u_prev)
        lbg = np.zeros(self.nlp.n_g)
        args = {"p": pv, "lbx": self.nlp.lbw, "ubx": self.nlp.ubw, "lbg": lbg, "ubg": lbg}
        if warm_start is not None:
            w_map, g_map = self.shift_maps(shift) if shift else (slice(None), slice(None))
            args.update(x0=self.shifted_guess(warm_start, shift, x0), lam_x0=warm_start.lam_x[w_map],
                        lam_g0=warm_start.lam_g[g_map])
            solver = self._warm_solver
        else:
            args["x0"] = self.initial_guess(x0) if guess is None else guess
            solver = self._solver
        start = time.perf_counter()
        with interrupt_guard():  # CasADi turns Ctrl-C into a failed solve: raise it instead
            out = solver(**args)
        elapsed = time.perf_counter() - start
        return self._solution(out, solver.stats(), elapsed, warm_start is not None)

    def _solution(self, out, stats, elapsed: float, warm: bool) -> OCPSolution:
        status = str(stats.get("return_status", "unknown"))
        wv = np.asarray(out["x"]).ravel()
        return OCPSolution(
            success=status in SUCCESS_STATUSES and bool(np.all(np.isfinite(wv))), status=status,
            iterations=int(stats.get("iter_count", -1)), cost=float(out["f"]), solve_time=elapsed,
            warm=warm, t_mesh=self.mesh_times, x_nodes=wv[self.nlp.idx_x], x_final=wv[self.nlp.idx_xN],
            u_values=wv[self.nlp.idx_u], w=wv, lam_g=np.asarray(out["lam_g"]).ravel(),
            lam_x=np.asarray(out["lam_x"]).ravel(), ocp=self,
        )

    def __repr__(self) -> str:
        return (f"CollocationOCP(nx={self.nx}, nu={self.nu}, horizon={self.horizon:g}, n_intervals={self.n_intervals}, "
                f"{self.scheme} degree {self.degree}, inputs {self.input_mode})")


# ---------------------------------------------------------------------------- ultra-local OCP
@functools.lru_cache(maxsize=32)
def _ultra_local_ocp(horizon: float, q: float, r: float, n_intervals: int, degree: int, scheme: str,
                     order: int = 1, input_bounds: tuple[float, float] | None = None) -> CollocationOCP:
    u, p = ca.SX.sym("u"), ca.SX.sym("p", 2)  # p = (a, alpha)
    # The cost weights and input bounds are fixed here (part of the cache key); the set-point
    # enters as x_ref.
    if order == 1:
        y = ca.SX.sym("y")
        f = ca.Function("ultra_local", [y, u, p], [p[0] + p[1] * u])
        return CollocationOCP(f, horizon, n_intervals, degree, scheme, input_mode="collocated",
                              input_bounds=input_bounds, Q=q, R=r, terminal_equality=(0,))
    # order 2: the state (y, dy/dt), both pinned at H (y = y_sp, dy/dt = 0)
    x = ca.SX.sym("x", 2)
    f = ca.Function("ultra_local_order2", [x, u, p], [ca.vertcat(x[1], p[0] + p[1] * u)])
    return CollocationOCP(f, horizon, n_intervals, degree, scheme, input_mode="collocated",
                          input_bounds=input_bounds, Q=np.diag([q, 0.0]), R=r, terminal_equality=(0, 1))


def default_intervals(lam: float, horizon: float, lam_h: float = 0.1, minimum: int = 10, maximum: int = 4000) -> int:
    """Mesh intervals so that ``lambda * h <= lam_h`` (clipped to ``[minimum, maximum]``).

    Parameters
    ----------
    lam : float
        ``lambda = |alpha| sqrt(q / r)``, the rate of the optimal exponentials (for the order-2
        problem ``mu = sqrt(lambda)``, the rate of its damped oscillations).
    horizon : float
        ``H``.
    lam_h : float
        Largest ``lambda * h``. Default: 0.1.
    minimum, maximum : int
        Clip range. Default: 10 and 4000.
    """
    return int(min(maximum, max(minimum, math.ceil(lam * horizon / lam_h))))


def _ultra_local_mesh(alpha: float, horizon: float, q: float, r: float,
                      n_intervals: int | None, order: int = 1) -> tuple[int, float, float]:
    """The mesh (``n_intervals``, rate, rate ``h``); warns when it does not resolve the rate.

    The rate is ``lambda`` (order 1) or ``mu = sqrt(lambda)`` (order 2).
    """
    lam = abs(alpha) * math.sqrt(q / r)
    name, rate, shape = ("lambda", lam, "exp(-lambda t)") if order == 1 else \
        ("mu", math.sqrt(lam), "exp(-mu t / sqrt(2)) (cos, sin)(mu t / sqrt(2))")
    if n_intervals is None:
        n_intervals = default_intervals(rate, horizon)
    rate_h = rate * horizon / n_intervals
    if rate_h > RESOLVED_LAMBDA_H:
        warnings.warn(
            f"coarse collocation mesh: {name}*h = {rate_h:.3g} > {RESOLVED_LAMBDA_H} ({name} = {rate:.4g}, "
            f"h = H/N = {horizon:g}/{n_intervals}); the solution does not resolve {shape}. "
            f"Use at least {math.ceil(rate * horizon / RESOLVED_LAMBDA_H)} intervals.",
            UserWarning, stacklevel=3)
    return int(n_intervals), rate, rate_h


def _check_input_bounds(input_bounds) -> tuple[float, float] | None:
    """``(u_min, u_max)`` as floats (a hashable cache key), or None."""
    if input_bounds is None:
        return None
    try:
        lo, hi = (float(b) for b in input_bounds)
    except (TypeError, ValueError):
        raise OptimalControlError(f"input_bounds must be a pair (u_min, u_max), got {input_bounds!r}") from None
    if math.isnan(lo) or math.isnan(hi) or not lo <= hi:
        raise OptimalControlError(
            f"input_bounds must be (u_min, u_max) with u_min <= u_max (inf where unbounded), got {input_bounds!r}")
    return lo, hi


def solve_ultra_local_ocp(y0: float, setpoint: float, a: float, alpha: float, horizon: float,
                          q: float = 1.0, r: float = 1.0, n_intervals: int | None = None, degree: int = 3,
                          scheme: str = "radau", *, order: int = 1, ydot0: float = 0.0,
                          input_bounds: tuple[float, float] | None = None) -> UltraLocalTrajectory:
    """The ultra-local OCP solved numerically by direct collocation (IPOPT), order 1 or 2.

    Same problem as :func:`mfpc_casadi.model_free.optimal.mfpc_closed_form`: ``dy/dt = a + alpha u``
    (order 1) or ``d2y/dt2 = a + alpha u`` (order 2, the state ``(y, dy/dt)`` with
    ``dy/dt(0) = ydot0`` and ``dy/dt(H) = 0``), ``y(0) = y0``, ``y(H) = y_sp``, minimize
    ``int_0^H q (y - y_sp)^2 + r u^2 dt``, optionally with ``u_min <= u <= u_max`` (a problem
    the closed form does not solve). The input is collocated (continuous in time) like ``y``.

    Parameters
    ----------
    y0, setpoint : float
        Initial output and ``y_sp``, reached at ``H``.
    a, alpha : float
        ``F`` (constant over the horizon) and the input gain (finite, non-zero).
    horizon : float
        ``H`` (finite here).
    q, r : float
        Weights of ``(y - y_sp)^2`` and ``u^2``. Default: 1.
    n_intervals : int, optional
        Mesh intervals; default: enough for ``lambda h <= 0.1`` (order 2: ``mu h <= 0.1``, with
        ``mu = sqrt(lambda)``), at least 10, at most 4000, with ``lambda = |alpha| sqrt(q / r)``.
        A mesh with ``lambda h`` (``mu h``) above 0.2 does not resolve the optimal exponentials:
        a ``UserWarning`` says so.
    degree : int
        Collocation points per interval. Default: 3.
    scheme : {"radau", "legendre"}
        Collocation points. Default: ``"radau"``.
    order : {1, 2}
        The ultra-local model's order. Default: 1.
    ydot0 : float
        ``dy/dt(0)`` (order 2; must be 0 for order 1). Default: 0.
    input_bounds : (float, float), optional
        ``(u_min, u_max)`` on every input value (``inf`` where unbounded). Default: none.

    Returns
    -------
    UltraLocalTrajectory
        ``method = "collocation-<scheme>-<degree>"``; ``u0`` from the costate (constraint
        multipliers) and the minimum principle: ``u = -alpha p / (2 r)`` (``p`` the costate of
        ``y``, order 1, or of ``dy/dt``, order 2) — with ``input_bounds``, its projection
        ``clip(-alpha p / (2 r), u_min, u_max)``, the pointwise minimizer of the Hamiltonian:
        where a bound is active the first move is the bound, the input itself, not the
        stationarity value. ``y``/``ydot`` interpolate the collocation polynomials (accurate to
        the scheme's stage order between mesh points, so ``u(t)`` is less accurate than ``u0``);
        order 2 takes ``ydot`` from the state ``dy/dt`` and gives ``yddot``. ``gain`` is the
        equivalent iP gain (order 1); for order 2 one solve cannot separate ``K_P`` from ``K_D``:
        ``gain`` and ``derivative_gain`` are NaN (see :func:`mfpc_casadi.model_free.optimal.mfpc_pd_gains`).
        ``info`` holds the solver status, iterations, mesh (``n_intervals``, ``lambda_h`` or
        ``mu_h``), solve time, cost, the mesh values ``t_mesh``, ``y_mesh``, ``u_mesh``
        (order 2 also ``ydot_mesh``; superconvergent: ~1e-9 at ``lambda h = 0.2``, degree 3), the
        ``solution`` and, when given, ``input_bounds``.

    Examples
    --------
    >>> from mfpc_casadi.model_free.optimal import mfpc_closed_form
    >>> num = solve_ultra_local_ocp(1.0, 0.0, a=0.5, alpha=-2.0, horizon=1.0)
    >>> ref = mfpc_closed_form(1.0, 0.0, a=0.5, alpha=-2.0, horizon=1.0)
    >>> abs(num.u0 - ref.u0) < 1e-6
    True
    >>> num = solve_ultra_local_ocp(1.0, 0.0, a=0.5, alpha=-2.0, horizon=1.0, order=2, ydot0=0.3)
    >>> ref = mfpc_closed_form(1.0, 0.0, a=0.5, alpha=-2.0, horizon=1.0, order=2, ydot0=0.3)
    >>> abs(num.u0 - ref.u0) < 1e-6
    True
    """
    y0, setpoint, a, alpha, horizon, q, r, ydot0 = map(float, (y0, setpoint, a, alpha, horizon, q, r, ydot0))
    order = check_order(order)
    if not math.isfinite(horizon):
        raise OptimalControlError("the collocation cross-check needs a finite horizon")
    for label, v in (("y0", y0), ("setpoint", setpoint), ("a", a), ("ydot0", ydot0)):
        if not math.isfinite(v):
            raise OptimalControlError(f"{label} must be finite, got {v}")
    if order == 1 and ydot0 != 0:
        raise OptimalControlError(
            f"ydot0 = {ydot0} is only used by the order-2 problem (order 1 fixes y(0) alone): pass order=2, "
            f"or leave ydot0 at 0")
    bounds = _check_input_bounds(input_bounds)
    check_ultra_local_problem(alpha, horizon, q, r)
    n_intervals, _, rate_h = _ultra_local_mesh(alpha, horizon, q, r, n_intervals, order)
    if order == 1 and bounds is None:
        ocp = _ultra_local_ocp(horizon, q, r, n_intervals, int(degree), scheme)
        sol = ocp.solve(x0=[y0], p=[a, alpha], x_ref=[setpoint], u_ref=[0.0], x_ref_terminal=[setpoint])
    else:
        ocp = _ultra_local_ocp(horizon, q, r, n_intervals, int(degree), scheme, order, bounds)
        x0, x_ref = ([y0], [setpoint]) if order == 1 else ([y0, ydot0], [setpoint, 0.0])
        sol = ocp.solve(x0=x0, p=[a, alpha], x_ref=x_ref, u_ref=[0.0], x_ref_terminal=x_ref)
    if not sol.success:
        raise OptimalControlError(
            f"IPOPT did not solve the ultra-local OCP: {sol.status} after {sol.iterations} iterations"
            + (f" (input_bounds {bounds}: can u_min <= u <= u_max reach the set-point within the horizon?)"
               if bounds is not None else ""))
    problem = (y0, setpoint, a, alpha, horizon, q, r)
    if order == 1:
        return _ultra_local_trajectory(sol, *problem, rate_h, int(degree), scheme, bounds)
    return _ultra_local_trajectory_order2(sol, *problem, ydot0, rate_h, int(degree), scheme, bounds)


def _first_moves(sol: OCPSolution, alpha: float, r: float, state: int, bounds) -> np.ndarray:
    """``u`` at the mesh points from the minimum principle: ``clip(-alpha p / (2 r), u_min, u_max)``.

    The costate ``p`` of ``state`` comes from the constraint multipliers at the mesh points:
    there the collocation solution is superconvergent (Radau/Legendre degree 3 at
    ``lambda h = 0.2``: ~1e-8), while the input's stage values and the polynomial slope at
    ``t = 0`` are only stage-order accurate (~1e-4). ``H(u) = r u^2 + alpha p u + ...`` is convex
    in ``u``: on the bounds its minimizer is the projection of the stationary point.
    """
    u_mesh = -alpha * sol.costate_mesh()[:, state] / (2.0 * r)
    return u_mesh if bounds is None else np.clip(u_mesh, bounds[0], bounds[1])


def _ultra_local_trajectory(sol: OCPSolution, y0, setpoint, a, alpha, horizon, q, r, lam_h, degree, scheme,
                            bounds=None) -> UltraLocalTrajectory:
    u_mesh = _first_moves(sol, alpha, r, 0, bounds)
    u0 = float(u_mesh[0])
    e0 = y0 - setpoint
    gain = -(alpha * u0 + a) / e0 if e0 != 0 else math.nan
    info = {"status": sol.status, "iterations": sol.iterations, "n_intervals": sol.ocp.n_intervals, "degree": degree,
            "scheme": scheme, "lambda_h": lam_h, "solve_time": sol.solve_time, "cost": sol.cost,
            "t_mesh": sol.t_mesh, "y_mesh": sol.x_mesh[:, 0], "u_mesh": u_mesh, "solution": sol}
    if bounds is not None:
        info["input_bounds"] = bounds
    return UltraLocalTrajectory(
        y0=y0, setpoint=setpoint, a=a, alpha=alpha, horizon=horizon, q=q, r=r, u0=u0, gain=gain,
        method=f"collocation-{scheme}-{degree}",
        y_func=lambda t: sol.x(np.ravel(t))[:, 0].reshape(np.shape(t)),
        ydot_func=lambda t: sol.xdot(np.ravel(t))[:, 0].reshape(np.shape(t)),
        info=info,
    )


def _ultra_local_trajectory_order2(sol: OCPSolution, y0, setpoint, a, alpha, horizon, q, r, ydot0, mu_h, degree,
                                   scheme, bounds) -> UltraLocalTrajectory:
    u_mesh = _first_moves(sol, alpha, r, 1, bounds)
    info = {"status": sol.status, "iterations": sol.iterations, "n_intervals": sol.ocp.n_intervals, "degree": degree,
            "scheme": scheme, "mu_h": mu_h, "solve_time": sol.solve_time, "cost": sol.cost,
            "t_mesh": sol.t_mesh, "y_mesh": sol.x_mesh[:, 0], "ydot_mesh": sol.x_mesh[:, 1], "u_mesh": u_mesh,
            "solution": sol}
    if bounds is not None:
        info["input_bounds"] = bounds


    def state(k, derivative=False):
        def evaluate(t):
            values = sol.xdot(np.ravel(t)) if derivative else sol.x(np.ravel(t))
            return values[:, k].reshape(np.shape(t))
        return evaluate

    return UltraLocalTrajectory(
        y0=y0, setpoint=setpoint, a=a, alpha=alpha, horizon=horizon, q=q, r=r, u0=float(u_mesh[0]), gain=math.nan,
        method=f"collocation-{scheme}-{degree}", y_func=state(0), ydot_func=state(1), info=info,
        order=2, ydot0=ydot0, derivative_gain=math.nan, yddot_func=state(1, derivative=True),
    )
