"""Real-time-iteration NMPC: Gauss–Newton SQP on the multiple-shooting OCP, split as acados does.

``NMPC(method="rti")`` keeps the NMPC's own estimator, disturbance model, targets, fallback and
solver signals (:mod:`mfpc_casadi.controllers.nmpc`); only the optimization differs. This module
holds it.

The problem
-----------
Multiple shooting on the NMPC's mesh: ``N = n_horizon * intervals_per_period`` intervals of
length ``h``, the held input ``U_j`` of control period ``j`` on the intervals ``k`` with
``k // intervals_per_period = j``, and the model's own fixed-step integrator over each interval
(``Plant.stepper``'s RK4, its substeps by the engine's accuracy rule
:func:`~mfpc_casadi.core.plant.rk4_needed` at the run's initial point, ``rho h / substeps <= 0.2``), on the disturbance-augmented model ``F(x, u + B_d d, p)``. The
decision vector is ``w = (x_0, ..., x_N, U_0, ..., U_(M-1))``; the constraints are

    ``x_0 = x̂``,    ``x_(k+1) = F(x_k, U_(k//m), d)``,    bounds on ``x_1..x_N`` and on ``U``;

the cost is the collocation OCP's (:class:`~mfpc_casadi.optimal_control.collocation.CollocationOCP`: the same
``Q``, ``R``, rate and terminal weights), with the stage integral taken by the right-endpoint
rule (Radau's last node): ``sum_k h [(x_(k+1) - xr_k)' Q (x_(k+1) - xr_k) + (U - ur_k)' R (U - ur_k)]
+ sum_j (U_j - U_(j-1))' S (U_j - U_(j-1)) + (x_N - xr_T)' P (x_N - xr_T)``.

The iteration
-------------
The cost is a linear least-squares one in ``w`` (every term is a weighted deviation of a decision
variable), so its Hessian ``H`` is constant and the Gauss–Newton Hessian of the Lagrangian is
``H`` (the constraints' curvature is dropped); the gradient is ``H w + G r``, linear in the
references ``r``. One SQP iteration from the linearization point ``w̄`` is the QP

    ``min_w 1/2 w' H w + (G r)' w``  s.t.  ``g(w̄) + A (w - w̄) + D (d - d̄) = (x̂, 0)``,  bounds,

with ``A = dg/dw``, ``D = dg/dd`` at ``(w̄, d̄)``; it is written in ``w`` itself (not the step), so
the bounds are those of the NLP and ``k`` iterations are ``w_(i+1) = QP(w_i)``. The QP is solved
by a CasADi ``conic`` plugin, ``qrqp`` by default (the ``qp_solver`` setting): on the CSTR (103
variables, 63 equalities, sparse) it is the fastest plugin that solves every QP of the run
(``benchmarks/bench_nmpc.py``, median feedback: qrqp 0.11 ms, OSQP 0.22 ms, qpOASES 1.8 ms). DAQP
fails every QP (it needs a positive definite Hessian; ``H`` is singular on an unweighted state,
the CSTR's temperature) and HPIPM refuses the problem (it needs the stage-wise OCP dimensions,
which this generic sparse QP does not pass).

Preparation and feedback (Diehl's real-time iteration; acados' ``rti_phase`` 1 and 2)
-------------------------------------------------------------------------------------
- :meth:`RTISolver.prepare`, at the end of each step (at reset for the first), before the next
  measurement: shift the last solution by one control period (the tail repeats the last state
  and input) and evaluate ``g``, ``A``, ``D`` there with the disturbance estimate of *that*
  step (``d̄``).
- :meth:`RTISolver.feedback`, at the next control instant: the new state estimate ``x̂`` and
  disturbance estimate ``d`` enter the QP's equality right-hand side (``x̂`` exactly; ``d``
  through ``D (d - d̄)``, its first-order effect, so a changed estimate is not ignored); the
  references of the new targets enter only the gradient ``G r`` (Gauss–Newton: the Hessian does
  not depend on them). The QP is then solved. With ``max_iterations = k > 1`` the next ``k - 1``
  iterations re-linearize at the new iterate with the current ``d`` (feedback time: they need
  the measurement).

The CasADi function that makes the QP data (``g``, ``A``, ``D``; RK4 and its Jacobians) is
compiled: C code from :class:`casadi.CodeGenerator`, ``cc`` through
:func:`~mfpc_casadi.core.compiler.compile_shared` (the same flags as the project's generated
controllers: no floating-point contraction), cached under the SHA-256 of the source, flags and
compiler, and loaded with :func:`casadi.external`. Where no compiler works the interpreted
function is used (the same numbers, slower), with a :class:`CompilationWarning`; the solver's
``compiled`` attribute and each ``solver_log`` entry say which ran. Every function of a step is
called through its numeric buffers (:class:`BufferedCall`): a plain call's numpy <-> ``DM``
conversions cost more than a compiled function. The NMPC's EKF update and steady-state target
are compiled and called the same way (:func:`~mfpc_casadi.controllers.nmpc.nmpc_observer`,
:class:`~mfpc_casadi.controllers.nmpc.SteadyStateTarget`), for both methods.

A QP the plugin does not solve (or a non-finite linearization) is a failed solve: NMPC applies
its fallback, the linearization point for the next step is the last successful solution shifted
once more (the flat guess at the estimate once that is used up).

Examples
--------
>>> import mfpc_casadi as mc
>>> from mfpc_casadi import plants
>>> rti = mc.NMPC(n_horizon=10, Q=[1e4, 0, 1e4], R=[1e-2, 1e2], method="rti")
>>> res = mc.simulate(plants.cstr(), rti, plants.cstr_scenario(duration=3.0))
>>> sorted(k for k in rti.solver_log[0] if k.endswith("_time"))
['feedback_time', 'prepare_time', 'solve_time']
>>> all(e["success"] for e in rti.solver_log)
True
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import time
import warnings
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from mfpc_casadi.core.compiler import CompilerError, cached_library, find_compiler
from mfpc_casadi.core.conic import QUIET_OPTIONS, silenced_stdout
from mfpc_casadi.core.plant import Plant, rk4_needed

#: The conic plugins a real-time iteration can use (all ship with casadi 3.8).
QP_SOLVERS = ("qrqp", "qpoases", "hpipm", "osqp", "daqp")

#: Options that silence a plugin's printing, over the shared ones (qrqp prints every iteration).
_QUIET = {**QUIET_OPTIONS, "qrqp": {"print_iter": False, "print_header": False, "print_info": False}}

#: Numeric solver status of a real-time iteration, as IPOPT's codes: solved, a QP the plugin did
#: not solve, an exception (e.g. a NaN in the linearization).
RTI_STATUS_CODES = {"Solve_Succeeded": 0, "QP_Failed": -3, "NonIpopt_Exception_Thrown": -101}


class CompilationWarning(UserWarning):
    """The real-time iteration's CasADi functions could not be compiled: interpreted instead."""


@dataclass(frozen=True, eq=False)
class RTISolution:
    """One real-time iteration (``max_iterations`` SQP iterations) at a control instant.

    Attributes
    ----------
    success : bool
        Every QP was solved.
    status : str
        ``"Solve_Succeeded"``, or the QP plugin's return status / the exception.
    iterations : int
        SQP iterations done.
    x_mesh : numpy.ndarray
        ``(N + 1, nx)``: the planned states at the mesh points.
    u_values : numpy.ndarray
        ``(n_horizon, nu)``: the planned input of each control period.
    w : numpy.ndarray
        The decision vector ``(x_0..x_N, U_0..U_(M-1))``.
    prepare_time, feedback_time : float
        Wall times of the preparation (done before the measurement) and of the feedback, s.
    """

    success: bool
    status: str
    iterations: int
    x_mesh: np.ndarray
    u_values: np.ndarray
    w: np.ndarray = field(repr=False)
    prepare_time: float = 0.0
    feedback_time: float = 0.0

    @property
    def status_code(self) -> int:
        """The numeric status (:data:`RTI_STATUS_CODES`)."""
        if self.success:
            return 0
        return RTI_STATUS_CODES["NonIpopt_Exception_Thrown" if self.status.startswith("exception") else "QP_Failed"]


# ---------------------------------------------------------------------------- the problem
@dataclass(frozen=True, eq=False)
class MultipleShootingQP:
    """The multiple-shooting OCP's QP data: functions and constant matrices (module docstring).

    Attributes
    ----------
    nx, nu, nd, N, M, m : int
        States, inputs, disturbances, mesh intervals, moves, intervals per move.
    linearize : casadi.Function
        ``(w̄, p, d̄) -> (A, b, D)``: ``A = dg/dw``, ``b = A w̄ - g(w̄) + D d̄`` (so the QP's
        equalities are ``A w = b + (x̂, 0) - D d``), ``D = dg/dd``.
    constraints : casadi.Function
        ``(w, p, d) -> g``: ``x_0`` and the shooting gaps ``x_(k+1) - F(x_k, U, d)`` (``g = (x̂, 0)``
        at a feasible point).
    cost : casadi.Function
        ``(w, r) -> J``, the cost; ``r = (xr (N, nx) by rows, ur (N, nu) by rows, xr_T, u_prev)``.
    H, G : numpy.ndarray
        The constant Hessian of ``J`` and the gradient's map ``dJ/dw = H w + G r``.
    lbw, ubw : numpy.ndarray
        Bounds of ``w`` (``x_0`` unbounded: it is the estimate).
    substeps : int
        RK4 substeps per mesh interval.
    """

    nx: int
    nu: int
    nd: int
    N: int
    M: int
    m: int
    linearize: ca.Function
    constraints: ca.Function
    cost: ca.Function
    H: np.ndarray
    G: np.ndarray
    lbw: np.ndarray
    ubw: np.ndarray
    substeps: int
    _shifts: dict = field(default_factory=dict, repr=False)

    def x_index(self, k: int) -> slice:
        """Where ``x_k`` is in ``w``."""
        return slice(k * self.nx, (k + 1) * self.nx)

    def u_index(self, j: int) -> slice:
        """Where ``U_j`` is in ``w``."""
        start = (self.N + 1) * self.nx + j * self.nu
        return slice(start, start + self.nu)

    def references(self, x_ref, u_ref, x_ref_T, u_prev) -> np.ndarray:
        """The reference vector ``r`` of :attr:`cost` (references per interval, by rows)."""
        return np.concatenate([np.ravel(x_ref), np.ravel(u_ref), np.ravel(x_ref_T), np.ravel(u_prev)]).astype(float)

    def split(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(x_mesh (N + 1, nx), u_values (M, nu))`` of a decision vector."""
        nxs = (self.N + 1) * self.nx
        return w[:nxs].reshape(self.N + 1, self.nx), w[nxs:].reshape(self.M, self.nu)

    def join(self, x_mesh: np.ndarray, u_values: np.ndarray) -> np.ndarray:
        """The decision vector of states at the mesh points and moves."""
        return np.concatenate([np.ravel(x_mesh), np.ravel(u_values)])

    def shift_index(self, periods: int) -> tuple[np.ndarray, np.ndarray]:
        """Index maps moving ``w`` and the equalities' multipliers ``periods`` control periods ahead
        (the tail repeats the last state and move); cached."""
        if periods not in self._shifts:
            rows = np.minimum(np.arange(self.N + 1) + periods * self.m, self.N)
            x_idx = (rows[:, None] * self.nx + np.arange(self.nx)).ravel()
            moves = np.minimum(np.arange(self.M) + periods, self.M - 1)
            u_idx = (self.N + 1) * self.nx + (moves[:, None] * self.nu + np.arange(self.nu)).ravel()
            self._shifts[periods] = (np.concatenate([x_idx, u_idx]), x_idx)
        return self._shifts[periods]

    def shifted(self, w: np.ndarray, periods: int) -> np.ndarray:
        """``w`` moved ``periods`` control periods ahead; the tail repeats the last state and move."""
        return w[self.shift_index(periods)[0]]

    def flat(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Every state at ``x``, every move at ``u``, within the bounds (``x_0`` unbounded)."""
        w = self.join(np.tile(x, (self.N + 1, 1)), np.tile(u, (self.M, 1)))
        return np.clip(w, self.lbw, self.ubw)


def interval_step(model: Plant, h: float, Bd_u: np.ndarray, x0, u0) -> tuple[ca.Function, int]:
    """``F(x, u, p, d)``: the model's RK4 over one mesh interval with ``u + B_d d`` held; its substeps.

    Parameters
    ----------
    model : Plant
        The controller's model.
    h : float
        The interval's length.
    Bd_u : numpy.ndarray
        ``(nu, nd)``: the input channel of each disturbance.
    x0, u0 : array_like
        Where the substeps are chosen (the engine's accuracy rule).
    """
    # the engine's accuracy rule (rho h / substeps <= 0.2 at the initial point), without its floor of
    # 10 substeps: the Jacobians over every interval are the preparation's cost
    substeps = max(1, rk4_needed(model, h, x0, u0, model.param_vector())[0])
    step = model.stepper(h, "rk4", substeps)
    nx, nu, n_p, nd = len(model.state_names), len(model.input_names), model.param_vector().size, Bd_u.shape[1]
    x, u, p, d = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("p", n_p), ca.SX.sym("d", nd)
    xf = step(x, u + ca.DM(Bd_u) @ d, p)
    return ca.Function("rti_interval", [x, u, p, d], [xf], ["x", "u", "p", "d"], ["xf"]), substeps


def multiple_shooting_qp(model: Plant, Bd_u: np.ndarray, n_horizon: int, intervals_per_period: int,
                         control_period: float, bounds, weights, x0, u0) -> MultipleShootingQP:
    """The :class:`MultipleShootingQP` of an NMPC design.

    Parameters
    ----------
    model : Plant
        The controller's model.
    Bd_u : numpy.ndarray
        ``(nu, nd)``: the input channel of each disturbance.
    n_horizon, intervals_per_period : int
        Moves of the horizon and mesh intervals per move.
    control_period : float
        Time between moves.
    bounds : tuple
        ``((x_lo, x_hi), (u_lo, u_hi))``.
    weights : tuple
        ``(Q, R, rate_weight, terminal_weight)`` on the states and inputs (None: no term).
    x0, u0 : array_like
        The run's initial point (where the RK4 substeps are chosen).
    """
    nx, nu, nd = len(model.state_names), len(model.input_names), Bd_u.shape[1]
    n_p = model.param_vector().size
    M, m = int(n_horizon), int(intervals_per_period)
    N, h = M * m, control_period / m
    F, substeps = interval_step(model, h, Bd_u, x0, u0)
    w, p, d = ca.MX.sym("w", (N + 1) * nx + M * nu), ca.MX.sym("p", n_p), ca.MX.sym("d", nd)
    X = [w[k * nx:(k + 1) * nx] for k in range(N + 1)]
    U = [w[(N + 1) * nx + j * nu:(N + 1) * nx + (j + 1) * nu] for j in range(M)]
    g = ca.vertcat(X[0], *[X[k + 1] - F(X[k], U[k // m], p, d) for k in range(N)])
    A, D = ca.jacobian(g, w), ca.jacobian(g, d)
    linearize = ca.Function("rti_linearize", [w, p, d], [A, A @ w - g + D @ d, D], ["w", "p", "d"], ["A", "b", "D"])
    constraints = ca.Function("rti_constraints", [w, p, d], [g], ["w", "p", "d"], ["g"])
    cost, r = _cost(nx, nu, N, M, m, h, weights)
    ws = cost.sx_in(0)
    J = cost(ws, r)
    grad = ca.gradient(J, ws)
    H = np.array(ca.evalf(ca.jacobian(grad, ws)))
    G = np.array(ca.evalf(ca.jacobian(grad, r)))
    (x_lo, x_hi), (u_lo, u_hi) = bounds
    lbw = np.concatenate([np.full(nx, -np.inf), np.tile(x_lo, N), np.tile(u_lo, M)]).astype(float)
    ubw = np.concatenate([np.full(nx, np.inf), np.tile(x_hi, N), np.tile(u_hi, M)]).astype(float)
    return MultipleShootingQP(nx=nx, nu=nu, nd=nd, N=N, M=M, m=m, linearize=linearize, constraints=constraints,
                              cost=cost, H=0.5 * (H + H.T), G=G, lbw=lbw, ubw=ubw, substeps=substeps)


def _cost(nx: int, nu: int, N: int, M: int, m: int, h: float, weights):
    """``J(w, r)`` (module docstring) as an SX function, and its reference symbol."""
    Q, R, rate, terminal = (None if v is None else ca.DM(v) for v in weights)
    w = ca.SX.sym("w", (N + 1) * nx + M * nu)
    r = ca.SX.sym("r", N * nx + N * nu + nx + nu)
    xr, ur = r[:N * nx], r[N * nx:N * (nx + nu)]
    xT, u_prev = r[N * (nx + nu):N * (nx + nu) + nx], r[N * (nx + nu) + nx:]
    X = [w[k * nx:(k + 1) * nx] for k in range(N + 1)]
    U = [w[(N + 1) * nx + j * nu:(N + 1) * nx + (j + 1) * nu] for j in range(M)]
    J = 0
    for k in range(N):
        ex, eu = X[k + 1] - xr[k * nx:(k + 1) * nx], U[k // m] - ur[k * nu:(k + 1) * nu]
        J += h * (ca.bilin(Q, ex, ex) + ca.bilin(R, eu, eu))
    if rate is not None:
        prev = u_prev
        for j in range(M):
            J += ca.bilin(rate, U[j] - prev, U[j] - prev)
            prev = U[j]
    if terminal is not None:
        J += ca.bilin(terminal, X[N] - xT, X[N] - xT)
    return ca.Function("rti_cost", [w, r], [J], ["w", "r"], ["J"]), r


# ---------------------------------------------------------------------------- compiling
_LOADED: dict[str, ca.Function] = {}


def compiled_function(f: ca.Function, compiler: str | None = None) -> tuple[ca.Function, bool]:
    """``f`` compiled to a shared library (cached by source hash) and loaded; or ``f`` itself.

    Returns the function to call and whether it is the compiled one. No compiler, or a failed
    compilation, gives ``f`` with a :class:`CompilationWarning`.

    Parameters
    ----------
    f : casadi.Function
        A code-generatable function.
    compiler : str, optional
        The C compiler (default ``$CC`` or ``cc``; :func:`~mfpc_casadi.core.compiler.find_compiler`).

    Examples
    --------
    >>> x = ca.SX.sym("x")
    >>> f = ca.Function("square_plus_one", [x], [x**2 + 1])
    >>> fc, ok = compiled_function(f)
    >>> float(fc(3.0)) == float(f(3.0))
    True
    """
    try:
        cc = find_compiler(compiler)
        with tempfile.TemporaryDirectory(prefix="mfpc_rti_") as scratch:
            gen = ca.CodeGenerator(f"{f.name()}.c", {"with_header": False})
            gen.add(f)
            source = gen.generate(scratch + os.sep)
            with open(source, "rb") as fh:
                text = fh.read()
        key = hashlib.sha256(text + cc.encode()).hexdigest()
        if key not in _LOADED:
            library = cached_library(f.name(), {f"{f.name()}.c": text}, f"{f.name()}.c", cc, prefix="rti_")
            _LOADED[key] = ca.external(f.name(), library)
        return _LOADED[key], True
    except (CompilerError, RuntimeError, OSError) as err:
        warnings.warn(f"{f.name()} could not be compiled ({str(err).splitlines()[0][:200]}): the interpreted "
                      f"CasADi function is used (same results, slower); install a C compiler or set CC",
                      CompilationWarning, stacklevel=3)
        return f, False


class BufferedCall:
    """A CasADi function called through its numeric buffers: numpy arrays in and out, no DM.

    A plain call converts each numpy input to a ``casadi.DM`` and back (~25 us for a vector,
    more than the compiled function itself takes); :meth:`casadi.Function.buffer` evaluates
    on arrays bound once (~4 us). Inputs and outputs are the nonzeros of their sparsity
    patterns, by columns (a dense vector: its entries).

    Parameters
    ----------
    function : casadi.Function
        The function (compiled or not).

    Examples
    --------
    >>> x = ca.SX.sym("x", 2)
    >>> f = BufferedCall(ca.Function("twice", [x], [2 * x, ca.sum1(x)]))
    >>> [o.tolist() for o in f(np.array([1.0, 3.0]))]
    [[2.0, 6.0], [4.0]]
    """

    def __init__(self, function: ca.Function):
        self.function = function
        self._inputs = [np.zeros(function.nnz_in(i)) for i in range(function.n_in())]
        self._outputs = [np.zeros(function.nnz_out(i)) for i in range(function.n_out())]
        self._buffer, self._eval = function.buffer()
        for i, a in enumerate(self._inputs):  # the buffer keeps pointers: these arrays live as long as it
            self._buffer.set_arg(i, memoryview(a))
        for i, a in enumerate(self._outputs):
            self._buffer.set_res(i, memoryview(a))

    def __call__(self, *args) -> list[np.ndarray]:
        for a, value in zip(self._inputs, args):
            a[:] = value
        self._eval()
        return [o.copy() for o in self._outputs]

    def stats(self) -> dict:
        """The function's statistics of the last call (a ``conic``'s ``success``, ``return_status``)."""
        return self._buffer.stats()


# ---------------------------------------------------------------------------- the solver
class RTISolver:
    """Prepare / feedback real-time iterations on a :class:`MultipleShootingQP` (module docstring).

    Parameters
    ----------
    qp : MultipleShootingQP
        The problem.
    p : numpy.ndarray
        The model parameters.
    qp_solver : str
        The ``conic`` plugin (:data:`QP_SOLVERS`).
    solver_options : mapping
        Its options, over quiet defaults.
    max_iterations : int
        SQP iterations per step (1: the real-time iteration proper).
    compile : bool
        Compile the linearization (else interpreted). Default: True.
    compiler : str, optional
        The C compiler (default ``$CC`` or ``cc``).

    Attributes
    ----------
    compiled : bool
        Whether the compiled linearization runs.
    """

    def __init__(self, qp: MultipleShootingQP, p: np.ndarray, qp_solver: str = "qrqp", solver_options=None,
                 max_iterations: int = 1, compile: bool = True, compiler: str | None = None):
        self.qp, self.p, self.max_iterations = qp, np.asarray(p, dtype=float), int(max_iterations)
        # one packed input, one packed output: each numpy <-> CasADi conversion costs ~10 us
        packed = _packed_linearize(qp)
        self.linearize, self.compiled = compiled_function(packed, compiler) if compile else (packed, False)
        self.qp_solver = qp_solver
        self._feedback = _feedback_function(qp, qp_solver, solver_options)
        # both called through their buffers: A stays the nonzeros of its pattern from one to the other
        self._linearize_call, self._feedback_call = BufferedCall(self.linearize), BufferedCall(self._feedback)
        self._since_success = 0
        self._w_ok: np.ndarray | None = None  # the last successful solution
        self._lam = self._lam_ok = (np.zeros(qp.lbw.size), np.zeros((qp.N + 1) * qp.nx))
        self._prepared = None

    def reset(self, x0: np.ndarray, u0: np.ndarray, d0: np.ndarray) -> None:
        """Forget the last run; prepare the first step at the flat guess ``(x0, u0)``.

        Parameters
        ----------
        x0, u0, d0 : numpy.ndarray
            The initial state estimate, input and disturbance estimate (known before the run).
        """
        self._since_success, self._w_ok = 0, None
        self._lam = self._lam_ok = (np.zeros(self.qp.lbw.size), np.zeros((self.qp.N + 1) * self.qp.nx))
        self.prepare(self.qp.flat(x0, u0), d0)
        A, b, D, w, _ = self._prepared
        with silenced_stdout(self.qp_solver == "qpoases"):
            # The first call allocates the plugin's memory (qpOASES prints its banner then) and
            # makes the first control step as fast as the others; its result is not used.
            self._feedback_call(A, b, D, np.concatenate([x0, d0, np.zeros(self.qp.G.shape[1]), w, *self._lam]))

    def prepare(self, w_bar: np.ndarray, d_bar: np.ndarray) -> float:
        """Linearize at ``w_bar`` with the disturbance estimate ``d_bar``; the time it took, s.

        Parameters
        ----------
        w_bar : numpy.ndarray
            The linearization point (the shifted last solution).
        d_bar : numpy.ndarray
            The disturbance estimate known now.
        """
        start = time.perf_counter()
        A, b, D = self._linearize_call(np.concatenate([w_bar, self.p, d_bar]))
        elapsed = time.perf_counter() - start
        self._prepared = (A, b, D, w_bar, elapsed)
        return elapsed

    def feedback(self, x0: np.ndarray, d: np.ndarray, r: np.ndarray) -> RTISolution:
        """The QP(s) with the new estimates ``x0``, ``d`` and references ``r``; never raises.

        Parameters
        ----------
        x0, d : numpy.ndarray
            The state and disturbance estimates.
        r : numpy.ndarray
            The references (:meth:`MultipleShootingQP.references`).
        """
        A, b, D, w, prepare_time = self._prepared
        start = time.perf_counter()
        lam_x, lam_a = self._lam
        status, done = "Solve_Succeeded", 0
        try:
            for i in range(self.max_iterations):
                if i:  # later iterations: re-linearized at the new iterate, with the current estimate
                    A, b, D = self._linearize_call(np.concatenate([w, self.p, d]))
                if not all(np.all(np.isfinite(m)) for m in (A, b, D)):
                    # e.g. a level below 0 under a square root: the QP plugin would print its whole
                    # problem and fail; the step fails quietly instead, like any other failed solve
                    status = "linearization not finite (a predicted state outside the model's domain)"
                    break
                out = self._feedback_call(A, b, D, np.concatenate([x0, d, r, w, lam_x, lam_a]))[0]
                stats = self._feedback_call.stats()
                done += 1
                n = w.size
                w_new, lx, la = out[:n], out[n:2 * n], out[2 * n:]
                if not (stats.get("success", False) and np.all(np.isfinite(w_new))):
                    status = str(stats.get("return_status", "QP_Failed")) or "QP_Failed"
                    break
                w, lam_x, lam_a = w_new, lx, la
        except RuntimeError as err:  # CasADi raised (a NaN in an evaluation): a failed solve like any other
            status = f"exception: {err}".splitlines()[0][:200]
        success = status == "Solve_Succeeded"
        X, U = self.qp.split(w)
        sol = RTISolution(success=success, status=status, iterations=done, x_mesh=X, u_values=U,
                          w=w, prepare_time=prepare_time, feedback_time=time.perf_counter() - start)
        if success:
            self._w_ok, self._since_success, self._lam_ok = w, 0, (lam_x, lam_a)
        else:
            self._since_success += 1
        return sol

    def prepare_next(self, x_hat: np.ndarray, u_applied: np.ndarray, d_hat: np.ndarray) -> float:
        """Prepare the next control instant: the last good solution shifted; its time, s.

        Parameters
        ----------
        x_hat, u_applied, d_hat : numpy.ndarray
            The current estimates and input (the flat guess once no plan is left).
        """
        start = time.perf_counter()  # the shift is part of the preparation
        periods = self._since_success + 1
        if self._w_ok is None or periods >= self.qp.M:
            self.prepare(self.qp.flat(x_hat, u_applied), d_hat)
        else:
            w_idx, g_idx = self.qp.shift_index(periods)
            self._lam = (self._lam_ok[0][w_idx], self._lam_ok[1][g_idx])  # the duals of that solution
            self.prepare(self._w_ok[w_idx], d_hat)
        elapsed = time.perf_counter() - start
        self._prepared = (*self._prepared[:4], elapsed)
        return elapsed


def _packed_linearize(qp: MultipleShootingQP) -> ca.Function:
    """``(w, p, d) -> (A, b, D)`` of :attr:`MultipleShootingQP.linearize` with its inputs in one vector."""
    f = qp.linearize
    z = ca.MX.sym("z", sum(f.numel_in(i) for i in range(3)))
    parts = ca.vertsplit(z, list(np.cumsum([0] + [f.numel_in(i) for i in range(3)])))
    return ca.Function("rti_linearize_packed", [z], f(*parts), ["z"], ["A", "b", "D"])


def _feedback_function(qp: MultipleShootingQP, plugin: str, solver_options) -> ca.Function:
    """``(A, b, D, (x0, d, r, w0, lam_x0, lam_a0)) -> (w, lam_x, lam_a)``: the QP with the new data."""
    A = ca.MX.sym("A", qp.linearize.sparsity_out(0))
    b, D = ca.MX.sym("b", qp.linearize.sparsity_out(1)), ca.MX.sym("D", qp.linearize.sparsity_out(2))
    sizes = [qp.nx, qp.nd, qp.G.shape[1], qp.lbw.size, qp.lbw.size, b.shape[0]]
    v = ca.MX.sym("v", sum(sizes))
    x0, d, r, w0, lx0, la0 = ca.vertsplit(v, list(np.cumsum([0] + sizes)))
    H = ca.sparsify(ca.DM(qp.H))
    opts = {**_QUIET.get(plugin, {}), "error_on_fail": False, **dict(solver_options or {})}
    with silenced_stdout(plugin == "qpoases"):
        solver = ca.conic("rti_qp", plugin, {"h": H.sparsity(), "a": A.sparsity()}, opts)
    rhs = b + ca.vertcat(x0, ca.MX(qp.N * qp.nx, 1)) - (D @ d if qp.nd else 0)
    res = solver(h=H, g=ca.sparsify(ca.DM(qp.G)) @ r, a=A, lba=rhs, uba=rhs, lbx=qp.lbw, ubx=qp.ubw, x0=w0,
                 lam_x0=lx0, lam_a0=la0)
    return ca.Function("rti_feedback", [A, b, D, v], [ca.vertcat(res["x"], res["lam_x"], res["lam_a"])])


# ---------------------------------------------------------------------------- NMPC's entry points
def rti_solver(settings, design, setup) -> RTISolver:
    """The :class:`RTISolver` of an NMPC design for a run, prepared for its first step.

    Parameters
    ----------
    settings : NMPCSettings
        ``qp_solver``, ``solver_options``, ``max_iterations``, ``n_horizon``.
    design : NMPCDesign
        The model, disturbances, bounds and weights (:func:`~mfpc_casadi.controllers.nmpc.nmpc_design`).
    setup : ControlSetup
        The run in the model's terms (initial state and input).
    """
    x0, u0 = np.asarray(setup.x0, dtype=float), np.asarray(setup.u0, dtype=float)
    qp = multiple_shooting_qp(design.model, design.Bd_u, settings.n_horizon, design.intervals_per_period,
                              design.control_period, (design.x_bounds, design.u_bounds),
                              (design.Q, design.R, design.rate_weight, design.terminal_weight), x0, u0)
    solver = RTISolver(qp, design.p, settings.qp_solver, settings.solver_options, settings.max_iterations or 1)
    solver.reset(x0, u0, np.zeros(design.disturbance_model.size))
    return solver


def rti_solve(solver: RTISolver, xhat, dhat, x_ref, u_ref, x_ref_T, u_applied) -> tuple[RTISolution, dict]:
    """NMPC's solve by real-time iteration: feedback, then the preparation of the next step.

    Both phases are inside the control step (and its timing); the log entry's ``prepare_time``
    is this solve's own preparation (done at the previous step, or at reset), ``solve_time`` the
    sum of the two phases of this solve.

    Parameters
    ----------
    solver : RTISolver
        The prepared solver.
    xhat, dhat : numpy.ndarray
        The estimates.
    x_ref, u_ref, x_ref_T : numpy.ndarray
        References per mesh interval and at the end.
    u_applied : numpy.ndarray
        The input applied before (the rate weight's ``u_(-1)``).
    """
    sol = solver.feedback(xhat, dhat, solver.qp.references(x_ref, u_ref, x_ref_T, u_applied))
    solver.prepare_next(xhat, u_applied, dhat)
    return sol, {"status": sol.status, "iterations": sol.iterations, "success": sol.success,
                 "warm": True, "solve_time": sol.prepare_time + sol.feedback_time, "status_code": sol.status_code,
                 "prepare_time": sol.prepare_time, "feedback_time": sol.feedback_time, "compiled": solver.compiled}
