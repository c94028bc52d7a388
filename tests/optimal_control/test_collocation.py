"""Direct collocation: cross-check against the closed-form MFPC optimum and a sampled-data LQR."""

import math
import warnings

import numpy as np
import pytest
import scipy.linalg

import mfpc_casadi as mc
from mfpc_casadi.model_free.optimal import OptimalControlError, mfpc_closed_form
from mfpc_casadi.optimal_control.collocation import CollocationOCP, collocation_scheme, solve_ultra_local_ocp


def random_cases(seed, n):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        y0, sp, a = rng.uniform(-2, 2, 3)
        alpha = rng.choice([-1.0, 1.0]) * 10 ** rng.uniform(-1, 1)
        horizon = 10 ** rng.uniform(-0.5, 1)
        q, r = 10 ** rng.uniform(-1, 1, 2)
        yield y0, sp, a, alpha, horizon, q, r


@pytest.mark.parametrize("scheme", ["radau", "legendre"])
def test_collocation_matches_closed_form_where_the_mesh_resolves_lambda(scheme):
    for case in random_cases(seed={"radau": 1, "legendre": 2}[scheme], n=8):
        y0, sp, a, alpha, H, q, r = case
        lam = abs(alpha) * math.sqrt(q / r)
        N = max(2, math.ceil(lam * H / 0.2))  # lambda * h <= 0.2
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # a resolved mesh must not warn
            num = solve_ultra_local_ocp(y0, sp, a, alpha, H, q, r, n_intervals=N, degree=3, scheme=scheme)
        ref = mfpc_closed_form(y0, sp, a, alpha, H, q, r)
        assert num.method == f"collocation-{scheme}-3" and num.info["status"] == "Solve_Succeeded"
        assert num.info["lambda_h"] <= 0.2
        t = num.info["t_mesh"]
        assert abs(num.u0 - ref.u0) < 1e-6, case
        assert np.max(np.abs(num.info["u_mesh"] - ref.u(t))) < 1e-6, case
        assert np.max(np.abs(num.info["y_mesh"] - ref.y(t))) < 1e-6, case
        assert abs(num.gain - ref.gain) * abs(y0 - sp) < 1e-6 * abs(alpha)
        # the interpolating polynomials: y(t) through the mesh values, and y(H) = y_sp
        np.testing.assert_allclose(num.y(t), num.info["y_mesh"], atol=1e-12)
        assert abs(num.y(H) - sp) < 1e-9


def test_interpolated_polynomials_converge_at_the_stage_order():
    # Between mesh points the collocation polynomial is accurate to O(h^(d+1)) (stage order),
    # not to the mesh points' superconvergent order: halving h divides the error by ~2^(d+1).
    y0, sp, a, alpha, H = 1.5, -0.5, 0.3, -2.0, 3.0
    ref = mfpc_closed_form(y0, sp, a, alpha, H)
    t = np.linspace(0.0, H, 997)
    errors = []
    for N in (30, 60):
        num = solve_ultra_local_ocp(y0, sp, a, alpha, H, n_intervals=N, degree=3, scheme="radau")
        errors.append(np.max(np.abs(num.y(t) - ref.y(t))))
    assert errors[1] < 1e-5
    assert errors[0] / errors[1] > 2 ** 3.5


def test_coarse_mesh_is_warned_about():
    # lambda = 10, H = 2, 10 intervals: lambda * h = 2
    with pytest.warns(UserWarning, match=r"coarse collocation mesh: lambda\*h = 2 > 0.2"):
        num = solve_ultra_local_ocp(1.0, 0.0, a=0.0, alpha=10.0, horizon=2.0, n_intervals=10)
    assert num.info["lambda_h"] == pytest.approx(2.0)
    # and the coarse answer is indeed off by much more than a resolved one
    ref = mfpc_closed_form(1.0, 0.0, a=0.0, alpha=10.0, horizon=2.0)
    assert abs(num.u0 - ref.u0) > 1e-4
    # the default mesh resolves lambda (lambda h <= 0.1) and does not warn
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fine = solve_ultra_local_ocp(1.0, 0.0, a=0.0, alpha=10.0, horizon=2.0)
    assert fine.info["lambda_h"] <= 0.1 and abs(fine.u0 - ref.u0) < 1e-6


def test_collocation_scheme_coefficients():
    for scheme in ("radau", "legendre"):
        s = collocation_scheme(4, scheme)
        # quadrature exact for polynomials up to degree 2d-2 (Radau) / 2d-1 (Legendre)
        top = 2 * 4 - 2 if scheme == "radau" else 2 * 4 - 1
        for p in range(top + 1):
            assert s.B @ s.tau[1:] ** p == pytest.approx(1.0 / (p + 1), abs=1e-13)
        # the derivative matrix differentiates polynomials of degree <= d exactly
        for p in range(5):
            assert np.allclose((s.tau**p) @ s.C, p * s.tau[1:] ** max(p - 1, 0) if p else 0.0, atol=1e-11)
        L, dL = s.basis(s.tau)
        np.testing.assert_allclose(L, np.eye(5), atol=1e-13)
        np.testing.assert_allclose(dL[1:].T, s.C, atol=1e-10)
    with pytest.raises(OptimalControlError, match="unknown collocation scheme"):
        collocation_scheme(3, "chebyshev")


def zoh_lqr(A, B, Q, R, h):
    """Exact sampled-data LQR for the continuous cost with a ZOH input (independent of collocation)."""
    nx, nu = B.shape
    M = np.zeros((nx + nu, nx + nu))
    M[:nx, :nx], M[:nx, nx:] = A, B
    W = scipy.linalg.block_diag(Q, R)
    nodes, weights = np.polynomial.legendre.leggauss(30)
    s = 0.5 * h * (nodes + 1)
    Wd = sum(0.5 * h * w * scipy.linalg.expm(M * si).T @ W @ scipy.linalg.expm(M * si) for si, w in zip(s, weights))
    Phi = scipy.linalg.expm(M * h)
    Ad, Bd = Phi[:nx, :nx], Phi[:nx, nx:]
    Qd, Nd, Rd = Wd[:nx, :nx], Wd[:nx, nx:], Wd[nx:, nx:]
    P = scipy.linalg.solve_discrete_are(Ad, Bd, Qd, Rd, s=Nd)
    K = np.linalg.solve(Rd + Bd.T @ P @ Bd, Bd.T @ P @ Ad + Nd.T)
    return P, K


def test_plant_ocp_with_riccati_terminal_cost_gives_the_sampled_lqr_move():
    # A linear Plant: with the sampled-data Riccati matrix as terminal cost, the finite-horizon
    # optimum of the ZOH-input problem is the infinite-horizon sampled LQR, u_0 = -K x0.
    plant = mc.Plant("osc", states=["x", "v"], inputs=["f"], params={"k": 2.0, "c": 3.0},
                     ode=lambda x, u, p: {"x": x.v, "v": -p.k * x.x - p.c * x.v + u.f})
    A, B = plant.jacobians([0, 0], [0])
    Q, R, h = np.diag([2.0, 0.5]), np.array([[0.3]]), 0.1
    P, K = zoh_lqr(A, B, Q, R, h)
    ocp = CollocationOCP(plant.ode_function, horizon=2.0, n_intervals=20, degree=3, scheme="radau",
                         Q=Q, R=R, terminal_weight=P)
    x0 = np.array([1.0, -0.5])
    sol = ocp.solve(x0, p=plant.param_vector())
    assert sol.success
    np.testing.assert_allclose(sol.u_values[0], -K @ x0, rtol=1e-6, atol=1e-8)
    # the whole plan is the LQR feedback along the predicted (mesh) states
    np.testing.assert_allclose(sol.u_values[:, 0], -(sol.x_mesh[:-1] @ K.T)[:, 0], atol=1e-6)
    # the optimal cost is the Riccati value x0' P x0
    assert sol.cost == pytest.approx(x0 @ P @ x0, rel=1e-6)


def test_bounds_warm_start_and_bad_input():
    plant = mc.Plant("int", ["x"], ["u"], {}, lambda x, u, p: {"x": u.u})
    ocp = CollocationOCP(plant.ode_function, horizon=4.0, n_intervals=8, Q=1.0, R=0.01,
                         input_bounds=([-0.5], [0.5]))
    cold = ocp.solve([2.0], x_ref=[0.0])
    assert cold.success and np.all(np.abs(cold.u_values) <= 0.5 + 1e-8)
    assert cold.u_values[0, 0] == pytest.approx(-0.5, abs=1e-7)  # the bound is active
    warm = ocp.solve(cold.x_mesh[1], x_ref=[0.0], warm_start=cold, shift=1)
    assert warm.success and warm.warm and warm.iterations <= cold.iterations
    np.testing.assert_allclose(warm.u_values[:-1], cold.u_values[1:], atol=1e-6)  # Bellman: same plan
    with pytest.raises(OptimalControlError, match="infeasible input bounds"):
        CollocationOCP(plant.ode_function, 1.0, 4, input_bounds=([1.0], [0.0]))
    with pytest.raises(OptimalControlError, match=r"Q has shape \(2, 2\), expected \(1, 1\)"):
        CollocationOCP(plant.ode_function, 1.0, 4, Q=np.eye(2))
    with pytest.raises(OptimalControlError, match="positive semidefinite"):
        CollocationOCP(plant.ode_function, 1.0, 4, R=-1.0)
    with pytest.raises(OptimalControlError, match="multiple of intervals_per_input"):
        CollocationOCP(plant.ode_function, 1.0, 5, intervals_per_input=2)
