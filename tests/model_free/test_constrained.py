"""The constrained ultra-local QP against independent computations.

References built here, none through the module's condensing: the error by superposition of
ramps (no stepping), the cost by Gauss–Legendre quadrature of that error (exact for its
polynomial pieces), the QP's Hessian and terminal rows recovered from those by polarization,
the equality-constrained optimum by a numpy KKT solve, collocation with the same bounds
(:class:`~mfpc_casadi.optimal_control.collocation.CollocationOCP`, IPOPT), SLSQP for rate limits, an LP for the
smallest reachable terminal residual, and the closed form as the pieces shrink. Graded
(non-uniform) pieces: the same references on the same mesh (the superposed ramps and the
quadrature take any piece lengths); collocation meshes are uniform, so SLSQP on the
quadrature's cost stands in for it where bounds are active.
"""

import dataclasses
import inspect
import math

import casadi as ca
import numpy as np
import pytest
from scipy.optimize import brentq, linprog, minimize

import mfpc_casadi as mc
from mfpc_casadi.model_free.constrained import (MAX_PIECES, SOLVERS, ConstrainedDesign, ConstrainedPlan,
                                                ConstrainedProblemError, ConstrainedUltraLocalQP, InputConstraints,
                                                graded_pieces, piecewise_cost, piecewise_response)
from mfpc_casadi.model_free.optimal import mfpc_closed_form
from mfpc_casadi.optimal_control.collocation import CollocationOCP
from mfpc_casadi.reproduce import experiments


# ---------------------------------------------------------------------------- independent references
def piece_starts(h, n):
    """The pieces' start times and lengths: ``h`` one length (uniform) or ``n`` of them."""
    if np.ndim(h) == 0:
        return np.arange(n) * h, np.full(n, float(h))
    h = np.asarray(h, float)
    return np.concatenate([[0.0], np.cumsum(h)[:-1]]), h


def superposed_error(order, alpha, a, e0, v0, inputs, h, t):
    """``e(t)`` (and ``de/dt``) as ``e0 + v0 t`` plus one ramp per held input: no recursion."""
    u = np.asarray(inputs, float)
    t = np.asarray(t, float)[..., None]
    starts, lengths = piece_starts(h, u.size)
    w = a + alpha * u

    def ramp(s, p):  # int of the unit step, p times
        return np.maximum(s, 0.0) ** p / math.factorial(p)

    ends = starts + lengths
    e = e0 + v0 * t[..., 0] + np.sum(w * (ramp(t - starts, order) - ramp(t - ends, order)), axis=-1)
    rate = v0 + np.sum(w * (ramp(t - starts, 1) - ramp(t - ends, 1)), axis=-1) if order == 2 else None
    return e, rate


def quadrature_cost(order, alpha, a, e0, v0, inputs, h, q, r):
    """``int q e^2 + r u^2`` by 4-point Gauss–Legendre on every piece (exact up to degree 7)."""
    x, wq = np.polynomial.legendre.leggauss(4)
    u = np.asarray(inputs, float)
    starts, lengths = piece_starts(h, u.size)
    t = starts[:, None] + (x[None, :] + 1) / 2 * lengths[:, None]
    e, _ = superposed_error(order, alpha, a, e0, v0, u, h, t)
    return float(q * np.sum(e**2 @ (wq / 2) * lengths) + r * np.sum(lengths * u * u))


def quadratic_model(order, alpha, a, e0, v0, n, h, q, r):
    """``J(u) = u'Qu + 2 b'u + c`` and terminal rows ``T u + t0`` by polarization of the references."""
    def J(u):
        return quadrature_cost(order, alpha, a, e0, v0, u, h, q, r)

    eye, c = np.eye(n), J(np.zeros(n))
    plus = np.array([J(eye[i]) for i in range(n)])
    minus = np.array([J(-eye[i]) for i in range(n)])
    Q = np.array([[(J(eye[i] + eye[j]) - plus[i] - plus[j] + c) / 2 for j in range(n)] for i in range(n)])
    Q[np.diag_indices(n)] = (plus + minus) / 2 - c
    b = (plus - minus) / 4
    return (Q, b, c) + terminal_rows(order, alpha, a, e0, v0, n, h)


def terminal_rows(order, alpha, a, e0, v0, n, h):
    """``(e(H), H de/dt(H)) = T u + t0`` from the superposed error (columns: unit inputs)."""
    H = float(np.sum(piece_starts(h, n)[1]))

    def terminal(u):
        e, rate = superposed_error(order, alpha, a, e0, v0, u, h, H)
        return np.array([e] + ([H * rate] if order == 2 else []))

    t0 = terminal(np.zeros(n))
    return np.column_stack([terminal(col) - t0 for col in np.eye(n)]), t0


def kkt_optimum(Q, b, T, t0):
    """``min u'Qu + 2 b'u`` subject to ``T u + t0 = 0``: the KKT system solved with numpy."""
    n, m = Q.shape[0], T.shape[0]
    K = np.block([[2 * Q, T.T], [T, np.zeros((m, m))]])
    return np.linalg.solve(K, np.concatenate([-2 * b, -t0]))[:n]


def collocation_inputs(order, alpha, a, e0, v0, H, n, q, r, lower, upper):
    """The same problem by Radau collocation (degree 3: exact for these polynomial pieces), IPOPT."""
    x, u, p = ca.SX.sym("x", order), ca.SX.sym("u"), ca.SX.sym("p")
    rhs = p + alpha * u if order == 1 else ca.vertcat(x[1], p + alpha * u)
    f = ca.Function("f", [x, u, p], [rhs])
    ocp = CollocationOCP(f, H, n, degree=3, scheme="radau", input_mode="piecewise_constant",
                         input_bounds=([lower], [upper]), Q=np.diag([q] + [0.0] * (order - 1)), R=r,
                         terminal_equality=tuple(range(order)), solver_options={"ipopt.tol": 1e-12})
    sol = ocp.solve(x0=[e0] + ([v0] if order == 2 else []), p=[a])
    assert sol.success, sol.status
    return sol.u_values[:, 0]


def solve(order=1, alpha=5.0, H=5.0, q=1e-4, r=1.0, n=10, constraints=InputConstraints(), solver="daqp",
          pieces=None, **data):
    """A plan of ``n`` uniform pieces, or of the lengths ``pieces`` (then ``n`` is ignored)."""
    design = ConstrainedDesign(order=order, alpha=alpha, horizon=H, q=q, r=r,
                               piece_time=H / n if pieces is None else pieces, constraints=constraints)
    return ConstrainedUltraLocalQP(design, solver=solver).solve(**data)


# ---------------------------------------------------------------------------- exact maths
@pytest.mark.parametrize("order", [1, 2])
def test_response_and_cost_are_exact(order):
    rng = np.random.default_rng(order)
    u, h = rng.normal(size=7), 0.3
    e0, v0, a, alpha = 0.7, (-0.4 if order == 2 else 0.0), 0.25, -1.7
    errors, rates = piecewise_response(order, alpha, a, e0, v0, u, h)
    ref_e, ref_v = superposed_error(order, alpha, a, e0, v0, u, h, np.arange(8) * h)
    np.testing.assert_allclose(errors, ref_e, rtol=0, atol=1e-13)
    if order == 2:
        np.testing.assert_allclose(rates, ref_v, rtol=0, atol=1e-13)
    else:
        assert rates is None
    cost = piecewise_cost(order, alpha, a, e0, v0, u, h, q=2.0, r=0.5)
    assert cost == pytest.approx(quadrature_cost(order, alpha, a, e0, v0, u, h, 2.0, 0.5), rel=1e-13)


@pytest.mark.parametrize("order, data", [(1, dict(e0=1.3, a=-0.4, u_prev=0.2)),
                                         (2, dict(e0=-0.8, a=0.3, u_prev=0.0, v0=0.5))])
def test_without_active_bounds_equals_the_kkt_optimum(order, data):
    n, H, q, r, alpha = 10, 2.0, 3.0, 0.5, -1.5
    v0 = data.get("v0", 0.0)
    Q, b, c, T, t0 = quadratic_model(order, alpha, data["a"], data["e0"], v0, n, H / n, q, r)
    ref = kkt_optimum(Q, b, T, t0)
    # loose bounds and rate limit, none active: the same optimum
    for cons in (InputConstraints(), InputConstraints(-50.0, 50.0, rate_limit=1e3)):
        plan = solve(order, alpha, H, q, r, n, cons, **data)
        assert plan.success and not plan.active and plan.terminal_residual == 0.0
        np.testing.assert_allclose(plan.inputs, ref, rtol=0, atol=1e-9 * np.abs(ref).max())
        assert plan.cost == pytest.approx(ref @ Q @ ref + 2 * b @ ref + c, rel=1e-10)
        assert plan.u0 == plan.inputs[0]
        t = np.arange(n + 1) * H / n
        e, rate = superposed_error(order, alpha, data["a"], data["e0"], v0, plan.inputs, H / n, t)
        np.testing.assert_allclose(plan.errors, e, atol=1e-12)
        if order == 2:
            np.testing.assert_allclose(plan.error_rates, rate, atol=1e-12)


def convergence_orders(errors_by_n):
    """Observed orders ``log2(err(h) / err(h/2))`` of successive halvings."""
    err = np.asarray(errors_by_n)
    return np.log2(err[:-1] / err[1:])


def reference_cost(ref, q, r, H):
    x, w = np.polynomial.legendre.leggauss(80)  # the closed form is smooth: exact to rounding
    t = (x + 1) * H / 2
    return float(np.sum(w * (q * ref.y(t) ** 2 + r * ref.u(t) ** 2)) * H / 2)


@pytest.mark.parametrize("order", [1, 2])
def test_converges_to_the_closed_form(order):
    if order == 2 and "order" not in inspect.signature(mfpc_closed_form).parameters:
        pytest.skip("mfpc_closed_form(..., order=2) not available yet")
    e0, v0, a, alpha, H, q, r = 1.0, (0.4 if order == 2 else 0.0), 0.5, -2.0, 2.0, 3.0, 1.0
    kwargs = dict(order=2, ydot0=v0) if order == 2 else {}
    ref = mfpc_closed_form(e0, 0.0, a, alpha, H, q, r, **kwargs)
    J_ref = reference_cost(ref, q, r, H)
    rows = []
    for n in (40, 80, 160):
        h = H / n
        plan = solve(order, alpha, H, q, r, n, e0=e0, a=a, u_prev=0.0, v0=v0)
        rows.append((abs(plan.u0 - ref.u(0.0)), abs(plan.u0 - ref.u(h / 2)), abs(plan.cost - J_ref),
                     np.max(np.abs(plan.errors - ref.y(np.arange(n + 1) * h)))))
    first, midpoint, cost, boundary = (convergence_orders(col) for col in zip(*rows))
    # u0 is the first piece's value: O(h) from u*(0), O(h^2) from u*(h/2) (a midpoint rule)
    assert np.all(np.abs(first - 1.0) < 0.1), first
    for observed in (midpoint, cost, boundary):
        assert np.all(np.abs(observed - 2.0) < 0.15), observed


# ---------------------------------------------------------------------------- bounds
@pytest.mark.parametrize("order, data, bounds", [
    (1, dict(e0=-20.0, a=-1.0, u_prev=0.0), (0.0, 2.0)),                  # the tanks, a large step
    (2, dict(e0=-10.0, a=0.1, u_prev=0.0, v0=0.2), (-2.0, 1.2)),           # both bounds active
])
def test_active_bounds_match_collocation(order, data, bounds):
    alpha, H, n, q, r = (5.0, 5.0, 10, 0.1, 1.0) if order == 1 else (0.25, 10.0, 10, 1e-2, 1.0)
    plan = solve(order, alpha, H, q, r, n, InputConstraints(*bounds), **data)
    assert plan.success and plan.active and plan.terminal_residual == 0.0
    assert np.isclose(plan.inputs, bounds[1]).sum() >= 2          # several inputs held at a bound
    assert np.all(plan.inputs >= bounds[0]) and np.all(plan.inputs <= bounds[1])
    ref = collocation_inputs(order, alpha, data["a"], data["e0"], data.get("v0", 0.0), H, n, q, r, *bounds)
    np.testing.assert_allclose(plan.inputs, ref, rtol=0, atol=1e-6)
    # and the unconstrained optimum would break the bound (the bound changes the plan)
    free = solve(order, alpha, H, q, r, n, **data)
    assert free.inputs.max() > bounds[1] + 0.1


@pytest.mark.parametrize("solver", [s for s in SOLVERS if ca.has_conic(s)])
def test_every_plugin_gives_the_same_plan(solver):
    cons = InputConstraints(0.0, 2.0, rate_limit=0.6)
    data = dict(e0=-20.0, a=-1.0, u_prev=0.5)
    ref = solve(1, 5.0, 5.0, 0.1, 1.0, 10, cons, solver="qpoases", **data)
    plan = solve(1, 5.0, 5.0, 0.1, 1.0, 10, cons, solver=solver, **data)
    assert plan.success and plan.active
    np.testing.assert_allclose(plan.inputs, ref.inputs, rtol=0, atol=1e-7)


# ---------------------------------------------------------------------------- rate limits
def slsqp_reference(Q, b, T, t0, lower, upper, step, u_prev, guess):
    """``min u'Qu + 2 b'u`` with ``T u + t0 = 0``, the box and the moves ``|u_k - u_(k-1)| <= step_k``."""
    n = Q.shape[0]
    step = np.broadcast_to(step, (n,))  # one limit, or one per move (graded pieces)
    D = np.eye(n) - np.eye(n, k=-1)  # moves u_k - u_(k-1); row 0 is u_0 (u_prev on the right)
    shift = np.zeros(n)
    shift[0] = u_prev
    cons = [{"type": "eq", "fun": lambda u: T @ u + t0, "jac": lambda u: T}]
    if np.all(np.isfinite(step)):
        cons += [{"type": "ineq", "fun": lambda u: step - (D @ u - shift), "jac": lambda u: -D},
                 {"type": "ineq", "fun": lambda u: step + (D @ u - shift), "jac": lambda u: D}]
    res = minimize(lambda u: u @ Q @ u + 2 * b @ u, guess, jac=lambda u: 2 * Q @ u + 2 * b, method="SLSQP",
                   bounds=[(lower, upper)] * n, constraints=cons, options={"ftol": 1e-10, "maxiter": 500})
    assert res.success, res.message
    return res.x


def active_set_optimum(Q, b, T, t0, lower, upper, guess, tol=1e-5):
    """The KKT solve with the bounds ``guess`` is within ``tol`` of held, certified optimal.

    ``min u'Qu + 2 b'u`` subject to ``T u + t0 = 0`` and those inputs on their bounds (numpy);
    asserted: the free inputs inside the box and every held bound's multiplier of the right
    sign (then the convex problem's KKT conditions hold: the optimum, to rounding).
    """
    n = Q.shape[0]
    at_lower, at_upper = guess <= lower + tol, guess >= upper - tol
    held = np.flatnonzero(at_lower | at_upper)
    C = np.vstack([T, np.eye(n)[held]])
    d = np.concatenate([-t0, np.where(at_lower[held], lower, upper)])
    m = C.shape[0]
    sol = np.linalg.solve(np.block([[2 * Q, C.T], [C, np.zeros((m, m))]]), np.concatenate([-2 * b, d]))
    u, mult = sol[:n], sol[n + T.shape[0]:]   # 2Qu + 2b + T'nu + sum mult_i e_i = 0
    free = np.setdiff1d(np.arange(n), held)
    assert np.all(u[free] > lower) and np.all(u[free] < upper)
    assert np.all(mult[at_lower[held]] <= 0) and np.all(mult[at_upper[held]] >= 0), mult
    return u


def test_rate_limit_respected_active_and_optimal():
    n, H, alpha, q, r = 10, 5.0, 5.0, 0.1, 1.0
    h, rate = H / n, 0.6
    data = dict(e0=-20.0, a=-1.0, u_prev=0.5)
    cons = InputConstraints(0.0, 2.0, rate_limit=rate)
    plan = solve(1, alpha, H, q, r, n, cons, **data)
    moves = np.diff(np.concatenate([[data["u_prev"]], plan.inputs]))
    assert plan.success and plan.active and plan.terminal_residual == 0.0 and not plan.rate_relaxed
    assert np.all(np.abs(moves) <= rate * h * (1 + 1e-9))
    assert np.isclose(np.abs(moves), rate * h, rtol=1e-9).sum() >= 2      # the limit holds the plan
    bounded_only = solve(1, alpha, H, q, r, n, InputConstraints(0.0, 2.0), **data)
    assert np.abs(np.diff(np.concatenate([[0.5], bounded_only.inputs]))).max() > rate * h + 0.1
    Q, b, c, T, t0 = quadratic_model(1, alpha, data["a"], data["e0"], 0.0, n, h, q, r)
    ref = slsqp_reference(Q, b, T, t0, 0.0, 2.0, rate * h, data["u_prev"], np.full(n, 1.0))
    np.testing.assert_allclose(plan.inputs, ref, rtol=0, atol=1e-6)
    assert plan.cost <= ref @ Q @ ref + 2 * b @ ref + c + 1e-9


def test_previous_input_outside_the_bounds():
    cons = InputConstraints(0.0, 2.0, rate_limit=0.2)
    h = 0.5
    near = solve(1, 5.0, 5.0, 0.1, 1.0, 10, cons, e0=-1.0, a=0.0, u_prev=2.0 + 0.5 * 0.2 * h)
    assert not near.rate_relaxed and near.u0 <= 2.0 and near.u0 >= 2.0 + 0.5 * 0.2 * h - 0.2 * h - 1e-12
    far = solve(1, 5.0, 5.0, 0.1, 1.0, 10, cons, e0=-1.0, a=0.0, u_prev=3.0)
    assert far.rate_relaxed and far.success and far.u0 == 2.0     # the bounds win: the nearest bound
    below = solve(1, 5.0, 5.0, 0.1, 1.0, 10, cons, e0=1.0, a=0.0, u_prev=-4.0)
    assert below.rate_relaxed and below.u0 == 0.0


# ---------------------------------------------------------------------------- the soft terminal
def test_unreachable_terminal_order_1_is_the_pinned_residual():
    H, alpha, a, e0, upper = 5.0, 5.0, -1.0, -60.0, 2.0
    plan = solve(1, alpha, H, 1e-4, 1.0, 50, InputConstraints(0.0, upper), e0=e0, a=a, u_prev=0.0)
    assert plan.success and plan.active
    np.testing.assert_array_equal(plan.inputs, upper)
    expected = abs(e0 + H * (a + alpha * upper))                  # 15
    assert plan.terminal_residual == pytest.approx(expected, rel=1e-12)
    assert plan.errors[-1] == pytest.approx(e0 + H * (a + alpha * upper), rel=1e-12)


def smallest_residual_lp(T, t0, H_row_scale, lower, upper, n):
    """``min |T_0 u + t0_0| + |T_1 u + t0_1|`` over the box (an LP in ``u, s``), with HiGHS."""
    m = T.shape[0]
    T, t0 = T * H_row_scale[:, None], t0 * H_row_scale
    c = np.concatenate([np.zeros(n), np.ones(m)])
    A = np.block([[T, -np.eye(m)], [-T, -np.eye(m)]])
    bnd = np.concatenate([-t0, t0])
    res = linprog(c, A_ub=A, b_ub=bnd, bounds=[(lower, upper)] * n + [(0, None)] * m, method="highs")
    assert res.status == 0, res.message
    return res.fun


def test_unreachable_terminal_order_2_is_the_smallest_residual():
    n, H, alpha, q, r = 10, 10.0, 0.25, 1e-2, 1.0
    data = dict(e0=-30.0, a=0.0, u_prev=0.0, v0=0.0)
    lower, upper = -1.0, 1.0
    plan = solve(2, alpha, H, q, r, n, InputConstraints(lower, upper), **data)
    assert plan.success and plan.active and plan.terminal_residual > 1.0
    T, t0 = terminal_rows(2, alpha, 0.0, -30.0, 0.0, n, H / n)
    best = smallest_residual_lp(T, t0, np.ones(2), lower, upper, n)   # rows already (e(H), H de/dt(H))
    assert plan.terminal_residual == pytest.approx(best, rel=1e-9)
    assert plan.terminal_residual == pytest.approx(abs(plan.errors[-1]) + H * abs(plan.error_rates[-1]), rel=1e-12)


@pytest.mark.parametrize("n, rate", [(10, math.inf), (50, math.inf), (10, 0.5)])
@pytest.mark.parametrize("solver, rtol", [("qpoases", 1e-12), ("daqp", 1e-8)])
def test_unreachable_with_an_unbounded_side_is_the_smallest_residual(n, rate, solver, rtol):
    # u >= 0 only: the residual-minimal inputs end in an impulse on the last piece (u ~ 1/h), which
    # takes the large penalty rho_far; daqp recovers u from its multipliers and loses digits to it
    H, alpha, a, e0, u_prev = 10.0, 0.25, -0.05, 4.0, 0.2
    plan = solve(2, alpha, H, 1e-4, 1.0, n, InputConstraints(0.0, math.inf, rate_limit=rate), solver=solver,
                 e0=e0, a=a, u_prev=u_prev, v0=0.0)
    T, t0 = terminal_rows(2, alpha, a, e0, 0.0, n, H / n)
    best = smallest_residual_with_rates(T, t0, 0.0, math.inf, rate * H / n, u_prev)
    assert best > 0.5 and plan.success
    assert plan.terminal_residual == pytest.approx(best, rel=rtol)


def test_a_penalty_too_small_falls_back_to_the_hard_terminal():
    n, H, alpha, q, r = 10, 2.0, -1.5, 3.0, 0.5
    data = dict(e0=1.3, a=-0.4, u_prev=0.2)
    design = ConstrainedDesign(order=1, alpha=alpha, horizon=H, q=q, r=r, piece_time=H / n, terminal_penalty=1e-9)
    qp = ConstrainedUltraLocalQP(design)
    plan = qp.solve(**data)
    Q, b, c, T, t0 = quadratic_model(1, alpha, data["a"], data["e0"], 0.0, n, H / n, q, r)
    ref = kkt_optimum(Q, b, T, t0)
    assert plan.terminal_residual == 0.0
    np.testing.assert_allclose(plan.inputs, ref, rtol=0, atol=1e-9 * np.abs(ref).max())
    # the soft QP alone misses it at that penalty: the hard re-solve is what met the terminal
    soft, reachable = qp._solve_once([1.3, 0.0, -0.4, 0.2, *qp.penalties(**data)], math.inf)
    assert soft.terminal_residual > 1e-3 and reachable


def smallest_residual_with_rates(T, t0, lower, upper, step, u_prev):
    """The LP above with the rate rows and u_0's interval around u_prev (nearest bound beyond reach).

    ``step``: the largest move, one for all or one per move ``u_k - u_(k-1)`` (graded pieces).
    """
    m, n = T.shape
    step = np.broadcast_to(np.asarray(step, float), (n,))
    D = (np.eye(n) - np.eye(n, k=-1))[1:]
    rows = [np.block([[T, -np.eye(m)], [-T, -np.eye(m)]])]
    rhs = [np.concatenate([-t0, t0])]
    if np.all(np.isfinite(step)):
        rows += [np.hstack([D, np.zeros((n - 1, m))]), np.hstack([-D, np.zeros((n - 1, m))])]
        rhs += [step[1:], step[1:]]
    lo0 = min(max(lower, u_prev - step[0]), upper)
    hi0 = max(min(upper, u_prev + step[0]), lower)
    finite = [(None if math.isinf(lo) else lo, None if math.isinf(hi) else hi)
              for lo, hi in [(lo0, hi0)] + [(lower, upper)] * (n - 1)]
    res = linprog(np.concatenate([np.zeros(n), np.ones(m)]), A_ub=np.vstack(rows), b_ub=np.concatenate(rhs),
                  bounds=finite + [(0, None)] * m, method="highs")
    assert res.status == 0, res.message
    return res.fun


@pytest.mark.parametrize("order, bounds, rate", [
    (1, (0.0, 2.0), math.inf), (1, (0.0, 2.0), 0.3), (1, (0.0, math.inf), 0.3), (1, (-math.inf, 1.0), math.inf),
    (2, (0.0, 2.0), math.inf), (2, (0.0, math.inf), math.inf), (2, (-math.inf, 1.0), math.inf),
])
def test_reachability_verdict_matches_an_lp(order, bounds, rate):
    # the closed-form check that spares the hard re-solve of an unreachable terminal: never wrong
    n, H, alpha = 8, 4.0, (5.0 if order == 1 else -0.7)
    design = ConstrainedDesign(order=order, alpha=alpha, horizon=H, q=0.1, r=1.0, piece_time=H / n,
                               constraints=InputConstraints(*bounds, rate_limit=rate))
    qp = ConstrainedUltraLocalQP(design)
    rng = np.random.default_rng(7)
    verdicts = []
    for _ in range(40):
        if order == 1:
            e0, a, v0 = rng.normal(scale=40.0), rng.normal(), 0.0
        else:
            e0, a, v0 = rng.normal(scale=5.0), rng.normal(scale=0.3), rng.uniform(-1.0, 6.0)
        u_prev = rng.normal(scale=2.0)
        T, t0 = terminal_rows(order, alpha, a, e0, v0, n, H / n)
        best = smallest_residual_with_rates(T, t0, *bounds, rate * H / n, u_prev)
        if 1e-9 < best < 1e-6:
            continue  # at the edge: either verdict is right to rounding
        _, reachable = qp._solve_once([e0, v0, a, u_prev, *qp.penalties(e0, a, u_prev, v0)], math.inf)
        assert reachable == (best <= 1e-9), (e0, v0, a, u_prev, best)
        verdicts.append(reachable)
    assert 5 <= sum(verdicts) <= len(verdicts) - 5  # both verdicts, often


def test_reachability_verdict_at_a_corner_of_the_box():
    # the sum of the inputs just below n * lower, their e(H) weight exactly that of u = lower:
    # only the sum's margin tells it is out of reach
    n, H, alpha, lower = 8, 4.0, -0.7, 0.0
    T, _ = terminal_rows(2, alpha, 0.0, 0.0, 0.0, n, H / n)
    delta = np.zeros(n)
    delta[:2] = np.linalg.solve([[T[0, 0], T[0, 1]], [1.0, 1.0]], [0.0, -0.1])
    target = T @ (lower + delta)
    v0 = -target[1] / H
    e0 = -target[0] - H * v0
    design = ConstrainedDesign(order=2, alpha=alpha, horizon=H, q=0.1, r=1.0, piece_time=H / n,
                               constraints=InputConstraints(lower, 2.0))
    qp = ConstrainedUltraLocalQP(design)
    _, reachable = qp._solve_once([e0, v0, 0.0, 0.0, *qp.penalties(e0, 0.0, 0.0, v0)], math.inf)
    T_e, t0 = terminal_rows(2, alpha, 0.0, e0, v0, n, H / n)
    assert not reachable and smallest_residual_with_rates(T_e, t0, lower, 2.0, math.inf, 0.0) > 1e-3


@pytest.mark.parametrize("order, constraints, data", [
    (1, InputConstraints(0.0, 2.0, rate_limit=0.6), dict(e0=-20.0, a=-1.0, u_prev=0.5)),
    (2, InputConstraints(-2.0, 1.2), dict(e0=-10.0, a=0.1, u_prev=0.0, v0=0.2)),
])
def test_reachable_terminal_met_whatever_the_penalty(order, constraints, data):
    alpha, H, q = (5.0, 5.0, 0.1) if order == 1 else (0.25, 10.0, 1e-2)
    ref = solve(order, alpha, H, q, 1.0, 10, constraints, **data)
    design = ConstrainedDesign(order=order, alpha=alpha, horizon=H, q=q, r=1.0, piece_time=H / 10,
                               constraints=constraints, terminal_penalty=1e-9)
    plan = ConstrainedUltraLocalQP(design).solve(**data)
    assert ref.terminal_residual == 0.0 and plan.terminal_residual == 0.0 and plan.active
    np.testing.assert_allclose(plan.inputs, ref.inputs, rtol=0, atol=1e-8)


# ---------------------------------------------------------------------------- bad settings
@pytest.mark.parametrize("kwargs, match", [
    (dict(lower=1.0, upper=0.0), "lower 1.0 > upper 0.0"),
    (dict(lower=math.nan), "lower must be a number"),
    (dict(upper=math.nan), "upper must be a number"),
    (dict(rate_limit=0.0), "rate_limit must be positive"),
    (dict(rate_limit=-1.0), "rate_limit must be positive"),
    (dict(rate_limit=math.nan), "rate_limit must be a number"),
    (dict(lower=math.inf), "admit no finite input"),
    (dict(upper="x"), "upper must be a number"),
])
def test_bad_constraints(kwargs, match):
    with pytest.raises(ConstrainedProblemError, match=match):
        InputConstraints(**kwargs)


@pytest.mark.parametrize("kwargs, match", [
    (dict(order=3), "order must be 1 or 2"),
    (dict(order=True), "order must be 1 or 2"),
    (dict(horizon=5.05), "not a whole multiple of piece_time"),
    (dict(horizon=math.inf), "horizon must be finite"),
    (dict(piece_time=1e-4), "more than MAX_PIECES"),
    (dict(piece_time=0.0), "piece_time must be positive"),
    (dict(alpha=0.0), "alpha must be finite and non-zero"),
    (dict(r=0.0), "r must be finite and > 0"),
    (dict(q=-1.0), "q must be finite and >= 0"),
    (dict(order=2, horizon=0.1), "at least 2 needed"),
    (dict(terminal_penalty=0.0), "terminal_penalty must be positive"),
    (dict(constraints=(0.0, 1.0)), "constraints must be an InputConstraints"),
])
def test_bad_design(kwargs, match):
    settings = dict(order=1, alpha=5.0, horizon=5.0, q=1e-4, r=1.0, piece_time=0.1) | kwargs
    with pytest.raises(ConstrainedProblemError, match=match):
        ConstrainedDesign(**settings)


def test_bad_solve_data_and_solver():
    design = ConstrainedDesign(order=1, alpha=5.0, horizon=1.0, q=1e-4, r=1.0, piece_time=0.5)
    with pytest.raises(ConstrainedProblemError, match="unknown solver 'ipopt'"):
        ConstrainedUltraLocalQP(design, solver="ipopt")
    qp = ConstrainedUltraLocalQP(design)
    with pytest.raises(ConstrainedProblemError, match="e0 must be finite"):
        qp.solve(math.nan, 0.0, 0.0)
    with pytest.raises(ConstrainedProblemError, match="leave v0 = 0"):
        qp.solve(1.0, 0.0, 0.0, v0=0.3)
    assert issubclass(ConstrainedProblemError, ValueError) and MAX_PIECES >= 50
    assert isinstance(qp.solve(0.0, 0.0, 0.0), ConstrainedPlan)


# ---------------------------------------------------------------------------- graded pieces
#: Non-uniform meshes: geometric growth from a 0.1-s first piece, and lengths in no order at all.
GRADED_2S = graded_pieces(2.0, first=0.1, n=10)
SHUFFLED_2S = (0.3, 0.1, 0.5, 0.2, 0.4, 0.5)
SHUFFLED_4S = (0.2, 0.3, 0.5, 0.4, 0.6, 0.8, 0.7, 0.5)
#: The paper's tanks, order 2 (two_tanks-mfpc2-constrained): alpha 0.25, H 5 s, q = r = 1, u >= 0.
TANKS2 = dict(order=2, alpha=0.25, H=5.0, q=1.0, r=1.0)


@pytest.mark.parametrize("H, first, n", [(5.0, 0.1, 10), (5.0, 0.1, 15), (5.0, 0.1, 20), (10.0, 0.01, 200),
                                         (1.0, 0.3, 2), (3.0, 1e-3, MAX_PIECES)])
def test_graded_pieces_are_geometric_from_the_first(H, first, n):
    h = np.array(graded_pieces(H, first, n))
    ratio = H / first
    # an independent root: g^(n-1) < 1 + g + ... + g^(n-1) = ratio bounds it
    g = brentq(lambda x: np.sum(x ** np.arange(n)) - ratio, 1.0, ratio ** (1 / (n - 1)), xtol=1e-15)
    assert h.size == n and h[0] == first and math.fsum(h) == pytest.approx(H, rel=1e-13)
    np.testing.assert_allclose(h[1:-1] / h[:-2], g, rtol=1e-10)
    assert h[-1] == pytest.approx(first * g ** (n - 1), rel=1e-9)     # the last absorbs rounding only
    assert g > 1.0 and np.all(np.diff(h) > 0)


def test_graded_pieces_grow_less_with_more_pieces_and_are_uniform_when_they_fit():
    growth = [graded_pieces(5.0, 0.1, n)[1] / 0.1 for n in (10, 15, 20, 49)]
    assert np.all(np.diff(growth) < 0) and growth[-1] > 1.0
    assert graded_pieces(1.0, 0.25, 10) == (0.25,) * 4                 # H / first = 4 <= n
    assert graded_pieces(5.0, 0.1, 50) == (0.1,) * 50                 # 5 / 0.1 is 50 to rounding
    assert graded_pieces(0.3, 0.1, 3) == (0.1,) * 3                   # 0.3 / 0.1 = 2.9999999999999996
    assert graded_pieces(2.0, 2.0, 3) == (2.0,)


@pytest.mark.parametrize("args, match", [
    ((5.0, 6.0, 3), "first 6.0 is longer than the horizon 5.0"),
    ((5.0, 0.1, 0), "n must be an integer"),
    ((5.0, 0.1, 2.5), "n must be an integer"),
    ((5.0, 0.1, True), "n must be an integer"),
    ((5.0, 0.1, MAX_PIECES + 1), "n must be an integer in 1..MAX_PIECES"),
    ((math.inf, 0.1, 5), "horizon must be positive and finite"),
    ((5.0, math.nan, 5), "first must be positive and finite"),
    ((5.0, 0.0, 5), "first must be positive and finite"),
    ((5.0, "x", 5), "first must be a number"),
    ((1.0, 0.3, 5), r"1.0 / first 0.3 = 3.33333 is not a whole number"),
    ((5.0, 0.1, 1), "n = 1: the one piece is the whole horizon"),
])
def test_graded_pieces_bad_input(args, match):
    with pytest.raises(ConstrainedProblemError, match=match):
        graded_pieces(*args)


@pytest.mark.parametrize("order", [1, 2])
def test_graded_response_and_cost_are_exact(order):
    rng = np.random.default_rng(10 + order)
    h = rng.uniform(0.05, 0.6, size=7)
    u = rng.normal(size=7)
    e0, v0, a, alpha = 0.7, (-0.4 if order == 2 else 0.0), 0.25, -1.7
    errors, rates = piecewise_response(order, alpha, a, e0, v0, u, h)
    ref_e, ref_v = superposed_error(order, alpha, a, e0, v0, u, h, piece_starts(h, 7)[0].tolist() + [h.sum()])
    np.testing.assert_allclose(errors, ref_e, rtol=0, atol=1e-13)
    if order == 2:
        np.testing.assert_allclose(rates, ref_v, rtol=0, atol=1e-13)
    cost = piecewise_cost(order, alpha, a, e0, v0, u, h, q=2.0, r=0.5)
    assert cost == pytest.approx(quadrature_cost(order, alpha, a, e0, v0, u, h, 2.0, 0.5), rel=1e-13)


@pytest.mark.parametrize("pieces", [GRADED_2S, SHUFFLED_2S], ids=["graded", "shuffled"])
@pytest.mark.parametrize("order, data", [(1, dict(e0=1.3, a=-0.4, u_prev=0.2)),
                                         (2, dict(e0=-0.8, a=0.3, u_prev=0.0, v0=0.5))])
def test_graded_without_active_bounds_equals_the_kkt_optimum(order, data, pieces):
    H, q, r, alpha, n = 2.0, 3.0, 0.5, -1.5, len(pieces)
    v0 = data.get("v0", 0.0)
    Q, b, c, T, t0 = quadratic_model(order, alpha, data["a"], data["e0"], v0, n, pieces, q, r)
    ref = kkt_optimum(Q, b, T, t0)
    for cons in (InputConstraints(), InputConstraints(-50.0, 50.0, rate_limit=1e3)):
        plan = solve(order, alpha, H, q, r, constraints=cons, pieces=pieces, **data)
        assert plan.success and not plan.active and plan.terminal_residual == 0.0
        np.testing.assert_allclose(plan.inputs, ref, rtol=0, atol=1e-9 * np.abs(ref).max())
        assert plan.cost == pytest.approx(ref @ Q @ ref + 2 * b @ ref + c, rel=1e-10)
        assert plan.piece_time is None and np.array_equal(plan.piece_times, pieces)
        np.testing.assert_allclose(plan.times, piece_starts(pieces, n)[0].tolist() + [H], rtol=0, atol=1e-15)
        e, rate = superposed_error(order, alpha, data["a"], data["e0"], v0, plan.inputs, pieces, plan.times)
        np.testing.assert_allclose(plan.errors, e, atol=1e-12)
        if order == 2:
            np.testing.assert_allclose(plan.error_rates, rate, atol=1e-12)


@pytest.mark.parametrize("order, setting, data, bounds", [
    (2, TANKS2, dict(e0=2.0, a=-0.22, u_prev=0.87, v0=0.0), (0.0, math.inf)),   # a 2-m drop: u >= 0 holds
    (1, dict(order=1, alpha=5.0, H=5.0, q=0.1, r=1.0), dict(e0=-20.0, a=-1.0, u_prev=0.0), (0.0, 2.0)),
])
def test_graded_active_bounds_match_slsqp(order, setting, data, bounds):
    pieces = graded_pieces(setting["H"], 0.1, 15)
    plan = solve(**setting, constraints=InputConstraints(*bounds), pieces=pieces, **data)
    assert plan.success and plan.active and plan.terminal_residual == 0.0
    at_bound = np.isclose(plan.inputs, bounds[0], atol=1e-12) | np.isclose(plan.inputs, bounds[1], atol=1e-12)
    assert at_bound.sum() >= 2 and np.all(plan.inputs >= bounds[0]) and np.all(plan.inputs <= bounds[1])
    v0 = data.get("v0", 0.0)
    Q, b, c, T, t0 = quadratic_model(order, setting["alpha"], data["a"], data["e0"], v0, 15, pieces,
                                     setting["q"], setting["r"])
    box = (bounds[0], None if math.isinf(bounds[1]) else bounds[1])
    guess = slsqp_reference(Q, b, T, t0, *box, math.inf, data["u_prev"], np.clip(kkt_optimum(Q, b, T, t0), 0.0, 2.0))
    ref = active_set_optimum(Q, b, T, t0, *bounds, guess)   # SLSQP's active set, solved exactly and certified
    np.testing.assert_allclose(plan.inputs, ref, rtol=0, atol=1e-9 * np.abs(ref).max())
    assert plan.cost <= ref @ Q @ ref + 2 * b @ ref + c + 1e-9
    assert plan.cost == pytest.approx(quadrature_cost(order, setting["alpha"], data["a"], data["e0"], v0,
                                                      plan.inputs, pieces, setting["q"], setting["r"]), rel=1e-12)
    free = solve(**setting, pieces=pieces, **data)        # the bound changes the plan
    assert free.inputs.min() < bounds[0] - 0.1 or free.inputs.max() > bounds[1] + 0.1


def test_graded_rate_limit_is_per_piece_length():
    H, alpha, q, r, rate = 5.0, 5.0, 0.1, 1.0, 0.6
    pieces = graded_pieces(H, 0.25, 10)
    h = np.array(pieces)
    data = dict(e0=-20.0, a=-1.0, u_prev=0.5)
    plan = solve(1, alpha, H, q, r, constraints=InputConstraints(0.0, 2.0, rate_limit=rate), pieces=pieces, **data)
    moves = np.abs(np.diff(np.concatenate([[data["u_prev"]], plan.inputs])))
    assert plan.success and plan.active and plan.terminal_residual == 0.0
    assert np.all(moves <= rate * h * (1 + 1e-9))
    assert np.isclose(moves, rate * h, rtol=1e-9).sum() >= 2          # the limits hold the plan
    assert moves.max() > rate * h[0] * 1.5                             # a longer piece allows a larger move
    Q, b, c, T, t0 = quadratic_model(1, alpha, data["a"], data["e0"], 0.0, 10, pieces, q, r)
    ref = slsqp_reference(Q, b, T, t0, 0.0, 2.0, rate * h, data["u_prev"], np.full(10, 1.0))
    np.testing.assert_allclose(plan.inputs, ref, rtol=0, atol=1e-6)
    assert plan.cost <= ref @ Q @ ref + 2 * b @ ref + c + 1e-9
    # u_prev beyond one first move (rate h_0) outside the bounds: the nearest bound
    far = solve(1, alpha, H, q, r, constraints=InputConstraints(0.0, 2.0, rate_limit=rate), pieces=pieces,
                e0=-1.0, a=0.0, u_prev=2.0 + 1.01 * rate * h[0])
    near = solve(1, alpha, H, q, r, constraints=InputConstraints(0.0, 2.0, rate_limit=rate), pieces=pieces,
                 e0=-1.0, a=0.0, u_prev=2.0 + 0.99 * rate * h[0])
    assert far.rate_relaxed and far.u0 == 2.0 and not near.rate_relaxed


@pytest.mark.parametrize("order, bounds, rate", [
    (1, (0.0, 2.0), math.inf), (1, (0.0, 2.0), 0.3), (1, (0.0, math.inf), 0.3), (1, (-math.inf, 1.0), 0.5),
    (2, (0.0, 2.0), math.inf), (2, (0.0, math.inf), math.inf), (2, (-math.inf, 1.0), math.inf),
])
def test_graded_reachability_verdict_matches_an_lp(order, bounds, rate):
    H, alpha, h = 4.0, (5.0 if order == 1 else -0.7), np.array(SHUFFLED_4S)
    design = ConstrainedDesign(order=order, alpha=alpha, horizon=H, q=0.1, r=1.0, piece_time=SHUFFLED_4S,
                               constraints=InputConstraints(*bounds, rate_limit=rate))
    qp = ConstrainedUltraLocalQP(design)
    rng = np.random.default_rng(9)
    verdicts = []
    for _ in range(60):
        if order == 1:
            e0, a, v0 = rng.normal(scale=40.0), rng.normal(), 0.0
        else:
            e0, a, v0 = rng.normal(scale=5.0), rng.normal(scale=0.3), rng.uniform(-1.0, 6.0)
        u_prev = rng.normal(scale=2.0)
        T, t0 = terminal_rows(order, alpha, a, e0, v0, h.size, SHUFFLED_4S)
        best = smallest_residual_with_rates(T, t0, *bounds, rate * h, u_prev)
        if 1e-9 < best < 1e-6:
            continue  # at the edge: either verdict is right to rounding
        _, reachable = qp._solve_once([e0, v0, a, u_prev, *qp.penalties(e0, a, u_prev, v0)], math.inf)
        assert reachable == (best <= 1e-9), (e0, v0, a, u_prev, best)
        verdicts.append(reachable)
    assert 5 <= sum(verdicts) <= len(verdicts) - 5  # both verdicts, often


# daqp loses digits to rho_far ~ (H / shortest piece)^2: checked at the H / h_0 = 50 of the uniform test's 50 pieces
@pytest.mark.parametrize("solver, rtol, first, n", [("qpoases", 1e-12, 0.05, 30), ("qpoases", 1e-12, 0.2, 20),
                                                    ("daqp", 1e-8, 0.2, 20)])
@pytest.mark.parametrize("rate", [math.inf, 0.5])
def test_graded_unreachable_order_2_is_the_smallest_residual(solver, rtol, first, n, rate):
    H, alpha, a, e0, u_prev = 10.0, 0.25, -0.05, 4.0, 0.2
    pieces = graded_pieces(H, first, n)
    plan = solve(2, alpha, H, 1e-4, 1.0, constraints=InputConstraints(0.0, math.inf, rate_limit=rate),
                 solver=solver, pieces=pieces, e0=e0, a=a, u_prev=u_prev, v0=0.0)
    T, t0 = terminal_rows(2, alpha, a, e0, 0.0, n, pieces)
    best = smallest_residual_with_rates(T, t0, 0.0, math.inf, rate * np.array(pieces), u_prev)
    assert best > 0.5 and plan.success
    assert plan.terminal_residual == pytest.approx(best, rel=rtol)


@pytest.mark.parametrize("order, constraints, data", [
    (1, InputConstraints(0.0, 2.0, rate_limit=0.6), dict(e0=-20.0, a=-1.0, u_prev=0.5)),
    (2, InputConstraints(-2.0, 1.2), dict(e0=-10.0, a=0.1, u_prev=0.0, v0=0.2)),
    (2, InputConstraints(0.0, math.inf), dict(e0=2.0, a=-0.22, u_prev=0.87, v0=0.0)),
])
@pytest.mark.parametrize("n", [4, 10])
def test_equal_lengths_give_the_uniform_plan(order, constraints, data, n):
    # the per-piece arithmetic on equal pieces against the uniform design's (verified above)
    alpha, H = (5.0, 5.0) if order == 1 else (0.25, 10.0)
    uniform = solve(order, alpha, H, 0.1, 1.0, n, constraints, **data)
    equal = solve(order, alpha, H, 0.1, 1.0, constraints=constraints, pieces=(H / n,) * n, **data)
    assert uniform.piece_time == H / n and equal.piece_time is None
    np.testing.assert_array_equal(uniform.piece_times, equal.piece_times)
    np.testing.assert_allclose(equal.inputs, uniform.inputs, rtol=0, atol=1e-12 * max(1.0, np.abs(uniform.inputs).max()))
    np.testing.assert_allclose(equal.errors, uniform.errors, rtol=0, atol=1e-12 * max(1.0, np.abs(uniform.errors).max()))
    assert equal.cost == pytest.approx(uniform.cost, rel=1e-12)
    assert (equal.active, equal.terminal_residual == 0, equal.penalty) == (uniform.active, uniform.terminal_residual == 0,
                                                                           pytest.approx(uniform.penalty, rel=1e-12))


def test_graded_first_move_is_that_of_the_fine_mesh():
    # the reason for graded pieces: u_0 is held one control period (0.1 s) and re-planned
    data = dict(e0=0.3, a=-0.22, u_prev=0.87, v0=0.0)
    cons = InputConstraints(0.0, math.inf)
    fine = solve(**TANKS2, n=50, constraints=cons, **data).u0
    coarse = solve(**TANKS2, n=10, constraints=cons, **data).u0
    graded = solve(**TANKS2, constraints=cons, pieces=graded_pieces(5.0, 0.1, 15), **data).u0
    assert abs(graded - fine) < 0.1 * abs(coarse - fine)


@pytest.mark.parametrize("solver", [s for s in SOLVERS if ca.has_conic(s)])
def test_every_plugin_gives_the_same_graded_plan(solver):
    cons = InputConstraints(0.0, 2.0, rate_limit=0.6)
    data = dict(e0=-20.0, a=-1.0, u_prev=0.5)
    pieces = graded_pieces(5.0, 0.25, 10)
    ref = solve(1, 5.0, 5.0, 0.1, 1.0, constraints=cons, solver="qpoases", pieces=pieces, **data)
    plan = solve(1, 5.0, 5.0, 0.1, 1.0, constraints=cons, solver=solver, pieces=pieces, **data)
    assert plan.success and plan.active
    np.testing.assert_allclose(plan.inputs, ref.inputs, rtol=0, atol=1e-7)


def test_graded_terminal_met_whatever_the_penalty():
    cons, data = InputConstraints(-2.0, 1.2), dict(e0=-10.0, a=0.1, u_prev=0.0, v0=0.2)
    kwargs = dict(order=2, alpha=0.25, horizon=10.0, q=1e-2, r=1.0, piece_time=graded_pieces(10.0, 0.2, 12),
                  constraints=cons)
    ref = ConstrainedUltraLocalQP(ConstrainedDesign(**kwargs)).solve(**data)
    plan = ConstrainedUltraLocalQP(ConstrainedDesign(**kwargs, terminal_penalty=1e-9)).solve(**data)
    assert ref.terminal_residual == 0.0 and plan.terminal_residual == 0.0 and plan.active
    np.testing.assert_allclose(plan.inputs, ref.inputs, rtol=0, atol=1e-8)


@pytest.mark.parametrize("kwargs, match", [
    (dict(piece_time=(1.0, 2.0)), r"the piece lengths sum to 3.0, not the horizon 5.0"),
    (dict(piece_time=(1.0, -1.0, 5.0)), r"positive and finite, got piece_time\[1\] = -1.0"),
    (dict(piece_time=(1.0, math.nan, 4.0)), r"positive and finite, got piece_time\[1\] = nan"),
    (dict(piece_time=[[1.0, 4.0]]), "flat sequence of lengths"),
    (dict(piece_time=("a", "b")), "a number or a sequence of numbers"),
    (dict(order=2, piece_time=(5.0,)), "order 2 needs 2 to MAX_PIECES"),
    (dict(piece_time=(5.0 / (MAX_PIECES + 1),) * (MAX_PIECES + 1)), "piece_time has 1001 piece"),
    (dict(piece_time=(2.5, 2.5 * (1 + 1e-8))), "not the horizon 5.0"),
])
def test_bad_piece_lengths(kwargs, match):
    settings = dict(order=1, alpha=5.0, horizon=5.0, q=1e-4, r=1.0) | kwargs
    with pytest.raises(ConstrainedProblemError, match=match):
        ConstrainedDesign(**settings)


def test_graded_design_and_plan_bookkeeping():
    design = ConstrainedDesign(order=1, alpha=5.0, horizon=2.0, q=1.0, r=1.0, piece_time=[0.5, 1.5])
    assert design.piece_time == (0.5, 1.5) and not design.uniform and design.n_pieces == 2
    assert design.piece_starts.tolist() == [0.0, 0.5] and design.piece_times.tolist() == [0.5, 1.5]
    assert hash(design) == hash(ConstrainedDesign(order=1, alpha=5.0, horizon=2.0, q=1.0, r=1.0, piece_time=(0.5, 1.5)))
    near = ConstrainedDesign(order=1, alpha=5.0, horizon=2.0, q=1.0, r=1.0, piece_time=(0.5, 1.5 * (1 + 1e-10)))
    assert near.n_pieces == 2                                                 # the sum to 1e-9 relative
    qp = ConstrainedUltraLocalQP(design)
    assert "piece_times=0.5..1.5" in repr(qp)
    uniform = ConstrainedDesign(order=1, alpha=5.0, horizon=2.0, q=1.0, r=1.0, piece_time=0.5)
    assert uniform.uniform and uniform.piece_times.tolist() == [0.5] * 4
    assert uniform.piece_starts.tolist() == [0.0, 0.5, 1.0, 1.5]
    plan = ConstrainedPlan(np.zeros(3), 0.5, np.zeros(4), None, 0.0, 0.0, False, "ok")
    assert plan.piece_times.tolist() == [0.5] * 3 and plan.times.tolist() == [0.0, 0.5, 1.0, 1.5]
    with pytest.raises(ConstrainedProblemError, match="piece_time \\(uniform\\) or piece_times"):
        ConstrainedPlan(np.zeros(3), None, np.zeros(4), None, 0.0, 0.0, False, "ok")
    with pytest.raises(ConstrainedProblemError, match="2 lengths for 3 inputs"):
        piecewise_response(1, 1.0, 0.0, 0.0, 0.0, [1.0, 2.0, 3.0], [0.5, 0.5])
    with pytest.raises(ConstrainedProblemError, match="piece lengths must be positive"):
        piecewise_cost(1, 1.0, 0.0, 0.0, 0.0, [1.0, 2.0], [0.5, 0.0], 1.0, 1.0)


def test_a_single_piece_plan():
    """A horizon of one control period (one piece: the constrained cstr-mfpc loops) used to fail
    to build (CasADi's u[:-1] of one element is 1x0). One held input: the rate limit's bound
    u = u_prev + rate h = 0.5, the terminal residual |e0 + h (a + alpha u)| = |-20 + (-1 + 2.5)|."""
    design = ConstrainedDesign(order=1, alpha=5.0, horizon=1.0, q=0.1, r=1.0, piece_time=1.0,
                               constraints=InputConstraints(lower=0.0, upper=2.0, rate_limit=0.5))
    plan = ConstrainedUltraLocalQP(design).solve(e0=-20.0, a=-1.0, u_prev=0.0)
    assert plan.success and plan.active
    assert plan.inputs.tolist() == [0.5]
    assert plan.terminal_residual == pytest.approx(18.5, rel=1e-12)
    model, ctrl, sc = experiments.get("cstr-mfpc").build()
    loops = [dataclasses.replace(lp, constrained=True) for lp in ctrl.loops]
    assert loops[0].horizon == sc.control_period  # the c loop: a 1-min horizon, the period: one piece
    short = dataclasses.replace(sc, duration=20.0)
    res = mc.simulate(model, mc.MFPC(loops), short)
    assert res.status == "ok"
    np.testing.assert_array_equal(res.u, mc.simulate(model, ctrl, short).u)  # the bounds stay inactive


def test_a_plan_at_its_bound_counts_as_saturated():
    """x' = -x + u, u in [0, 1], set-point 2 (it needs u = 2): the constrained MFPC asks for the
    bound itself, so the engine cuts nothing; saturation_fraction used to say 0."""
    lag = mc.Plant("lag", ["x"], ["u"], {}, lambda x, u, p: {"x": -x.x + u.u}, bounds={"u": (0.0, 1.0)})
    sc = mc.Scenario(duration=20.0, sample_time=0.1, x0={"x": 0.0}, u0={"u": 0.0}, setpoints={"x": 2.0})
    loop = mc.MFPCLoop("x", "u", alpha=1.0, horizon=1.0, window=0.5, q=1.0, r=1.0)

    def by_hand(res):  # intervals whose request was cut or asked for a bound (u0 = 0 while the window fills)
        applied, requested = res.u[:-1, 0], res.u_requested[:-1, 0]
        return np.mean((requested != applied) | (requested == 0.0) | (requested == 1.0))

    inside = mc.simulate(lag, mc.MFPC([dataclasses.replace(loop, constrained=True)]), sc)
    assert np.array_equal(inside.u, inside.u_requested)            # nothing to cut
    assert np.mean(inside.u[:-1, 0] == 1.0) > 0.9                  # the plan sits at u = 1
    assert inside.metrics().inputs["u"].saturation_fraction == pytest.approx(by_hand(inside), abs=1e-12)
    # the unconstrained loop asks for more than 1 and is cut: counted the same way
    clipped = mc.simulate(lag, mc.MFPC([loop]), sc)
    assert np.max(clipped.u_requested) > 1.0
    assert clipped.metrics().inputs["u"].saturation_fraction == pytest.approx(by_hand(clipped), abs=1e-12)
    # a set-point within reach: the plan leaves the bound once the window is full
    low = mc.simulate(lag, mc.MFPC([dataclasses.replace(loop, constrained=True)]),
                      dataclasses.replace(sc, setpoints={"x": 0.5}))
    fraction = low.metrics().inputs["u"].saturation_fraction
    assert fraction == pytest.approx(by_hand(low), abs=1e-12) and 0.0 < fraction < 0.2
