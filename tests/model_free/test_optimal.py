"""The closed-form MFPC optimum against independent solutions, and euler_lagrange, orders 1 and 2.

Order 2: ``d2y/dt2 = a + alpha u``, ``J = int_0^H q e^2 + r u^2``, ``e(0) = e0``, ``e'(0) = v0``,
``e(H) = e'(H) = 0``. References independent of the closed form's route: the gains' closed
formulas (in double where they are accurate, in mpmath everywhere), finite differences, the
optimality of the cost against feasible perturbations, direct collocation (IPOPT), and a
semi-analytic solution of the input-bounded order-1 problem.
"""

import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_bvp
from scipy.optimize import brentq

import mfpc_casadi as mc
from mfpc_casadi.model_free.optimal import (PD_SERIES_BELOW, OptimalControlError, euler_lagrange, mfpc_closed_form,
                                            mfpc_gain, mfpc_pd_gains, pd_decay_rate, pd_decay_shapes)
from mfpc_casadi.optimal_control.collocation import solve_ultra_local_ocp


def pontryagin_bvp(y0, ysp, a, alpha, H, q, r):
    """Solve min int q (y - ysp)^2 + r u^2, dy/dt = a + alpha u, y(0) = y0, y(H) = ysp with the
    maximum principle (state y, costate p, u = -alpha p / (2 r), dp/dt = -2 q (y - ysp)), by
    collocation (solve_bvp). Returns a function s -> (y, u) on the scaled time s = t / H.

    Independent of the Euler-Lagrange route of the closed form (no sinh, no coth). For
    conditioning, the costate is replaced by v = dy/ds = H (a + alpha u) = H (a - alpha^2 p / (2 r)),
    so dy/ds = v and dv/ds = -H alpha^2 dp/dt / (2 r) * H = H^2 alpha^2 (q/r) (y - ysp); it is
    solved for the normalized z = (y - ysp) / (y0 - ysp) (the problem is linear). The initial mesh is graded towards s = 0 where the boundary layer of width 1/(lambda H) sits. The
    initial guess is a rough piecewise-linear one, not the solution.
    """
    x2 = H**2 * alpha**2 * q / r

    def f(s, z):
        return np.vstack([z[1], x2 * z[0]])

    def jac(s, z):
        J = np.zeros((2, 2, s.size))
        J[0, 1] = 1.0
        J[1, 0] = x2
        return J

    def bc(za, zb):
        return np.array([za[0] - 1.0, zb[0]])

    w = min(1.0, 5.0 / math.sqrt(x2))
    s = np.unique(np.concatenate([np.linspace(0, 1, 21), np.linspace(0, w, 200)]))
    ramp = np.clip(1 - s / w, 0, None)
    guess = np.vstack([ramp, np.where(s < w, -1.0 / w, 0.0)])  # piecewise linear, not the solution
    sol = solve_bvp(f, bc, s, guess, fun_jac=jac, tol=1e-10, max_nodes=200000)
    assert sol.success, sol.message

    def yu(s):
        z, v = sol.sol(s)
        e0 = y0 - ysp
        return ysp + e0 * z, (e0 * v / H - a) / alpha

    return yu


cases = st.tuples(
    st.floats(-10, 10), st.floats(-10, 10), st.floats(-10, 10),           # y0, ysp, a
    st.floats(0.01, 100).flatmap(lambda m: st.sampled_from([m, -m])),       # alpha
    st.floats(math.log(1e-6), math.log(500)),                               # log(lambda H)
    st.floats(math.log(1e-3), math.log(1e3)),                               # log(q/r)
    st.floats(0.1, 10),                                                     # r
)


@settings(max_examples=40, deadline=None)
@given(cases)
@example((1.0, 0.0, 0.3, -2.0, math.log(1e-6), 0.0, 1.0))
@example((1.0, 0.0, 0.3, -2.0, math.log(500.0), 0.0, 1.0))
@example((-3.0, 2.5, -7.0, 0.05, math.log(500.0), math.log(1e3), 0.2))
def test_closed_form_matches_the_maximum_principle_bvp(case):
    y0, ysp, a, alpha, log_x, log_qr, r = case
    if abs(y0 - ysp) < 1e-3:
        y0 = ysp + 1.0
    q = r * math.exp(log_qr)
    lam = abs(alpha) * math.sqrt(q / r)
    H = math.exp(log_x) / lam
    cf = mc.mfpc_closed_form(y0, ysp, a, alpha, H, q, r)
    s = np.linspace(0, 1, 401)
    y_num, u_num = pontryagin_bvp(y0, ysp, a, alpha, H, q, r)(s)
    e0 = abs(y0 - ysp)
    np.testing.assert_allclose(cf.y(s * H), y_num, rtol=0, atol=1e-8 * e0)
    u_scale = (abs(a) + cf.gain * e0) / abs(alpha)
    np.testing.assert_allclose(cf.u(s * H), u_num, rtol=0, atol=1e-8 * u_scale)
    assert cf.u0 == pytest.approx(u_num[0], rel=0, abs=1e-8 * u_scale)


@settings(max_examples=100, deadline=None)
@given(st.floats(-10, 10), st.floats(-10, 10), st.floats(-10, 10),
       st.floats(0.01, 100), st.sampled_from([1.0, -1.0]), st.floats(math.log(1e-6), math.log(500)),
       st.floats(0.01, 100))
@example(1.0, 0.0, 0.5, 2.0, -1.0, math.log(1e-6), 1.0)
@example(1.0, 0.0, 0.5, 2.0, -1.0, math.log(500), 1.0)
def test_first_move_is_an_ip_with_gain_lambda_coth(y0, ysp, a, m, sign, log_x, q):
    alpha = sign * m
    lam = abs(alpha) * math.sqrt(q)
    H = math.exp(log_x) / lam
    cf = mc.mfpc_closed_form(y0, ysp, a, alpha, H, q=q, r=1.0)
    x = lam * H
    coth = math.cosh(x) / math.sinh(x)  # direct formula, fine for x <= 500
    K = lam * coth
    expected = -(a + K * (y0 - ysp)) / alpha
    # u0 from the trajectory's derivative, not from .gain: (ydot(0) - a) / alpha
    scale = (abs(a) + K * abs(y0 - ysp)) / abs(alpha)
    assert abs(cf.u(0.0) - expected) <= 1e-12 * scale
    assert abs(cf.u0 - expected) <= 1e-12 * scale
    assert cf.gain == pytest.approx(K, rel=1e-12)
    assert cf.gain >= max(lam, 1 / H) * (1 - 1e-12)


def test_huge_and_tiny_lambda_h_stay_finite_and_exact():
    for x in (1e-8, 1e-6, 1.0, 500.0, 1e3, 1e5):
        cf = mc.mfpc_closed_form(2.0, 1.0, 0.0, 1.0, horizon=x)   # lambda = 1
        t = np.linspace(0, x, 1001)
        y = cf.y(t)
        assert np.all(np.isfinite(y)) and np.all(np.isfinite(cf.ydot(t)))
        assert cf.y(0.0) == pytest.approx(2.0, abs=1e-15)
        assert cf.y(x) == pytest.approx(1.0, abs=1e-15)
        assert np.all(np.diff(y) <= 1e-15)  # monotone decay to the set-point
    # lambda H -> 0: a straight line, K = 1/H
    cf = mc.mfpc_closed_form(2.0, 1.0, 0.3, 1.0, horizon=2.0, q=0.0)
    assert cf.gain == 0.5 and cf.y(1.0) == pytest.approx(1.5, abs=1e-15)


def test_infinite_horizon_is_the_limit_of_long_horizons():
    inf = mc.mfpc_closed_form(1.0, 0.2, 0.4, -3.0, horizon=math.inf, q=2.0, r=0.5)
    lam = 3.0 * 2.0
    assert inf.gain == lam
    t = np.linspace(0, 5, 50)
    np.testing.assert_allclose(inf.y(t), 0.2 + 0.8 * np.exp(-lam * t), rtol=1e-14)
    long = mc.mfpc_closed_form(1.0, 0.2, 0.4, -3.0, horizon=20.0, q=2.0, r=0.5)  # lambda H = 120
    np.testing.assert_allclose(long.y(t), inf.y(t), rtol=1e-14, atol=1e-15)
    assert long.u0 == pytest.approx(inf.u0, rel=1e-14)
    with pytest.raises(mc.model_free.OptimalControlError, match="q > 0"):
        mc.mfpc_closed_form(1.0, 0.0, 0.0, 1.0, horizon=math.inf, q=0.0)


@pytest.mark.parametrize("kwargs,match", [
    (dict(alpha=0.0), "alpha"),
    (dict(alpha=math.nan), "alpha"),
    (dict(horizon=0.0), "horizon"),
    (dict(horizon=-1.0), "horizon"),
    (dict(horizon=math.nan), "horizon"),
    (dict(q=-1.0), "q"),
    (dict(r=0.0), "r"),
    (dict(y0=math.inf), "y0"),
    (dict(a=math.nan), "a"),
])
def test_bad_problems_are_clear_errors(kwargs, match):
    args = dict(y0=1.0, setpoint=0.0, a=0.0, alpha=1.0, horizon=1.0, q=1.0, r=1.0) | kwargs
    with pytest.raises(mc.model_free.OptimalControlError, match=match):
        mc.mfpc_closed_form(**args)


def test_euler_lagrange_of_the_paper_criterion():
    y, ydot, ysp, a, alpha, q, r = (ca.SX.sym(n) for n in ("y", "ydot", "ysp", "a", "alpha", "q", "r"))
    el = mc.model_free.euler_lagrange(q * (y - ysp) ** 2 + r * ((ydot - a) / alpha) ** 2, y, ydot)
    expected = q * alpha**2 / r * (y - ysp)
    diff = ca.Function("d", [y, ydot, ysp, a, alpha, q, r], [el.yddot_expr - expected])
    rng = np.random.default_rng(0)
    for _ in range(20):
        v = rng.uniform(-3, 3, 7)
        v[4] = v[4] if abs(v[4]) > 0.1 else 1.0  # alpha != 0
        v[5:] = np.abs(v[5:]) + 0.1               # q, r > 0
        assert abs(float(diff(*v))) <= 1e-12 * (1 + abs(v[5] * v[4] ** 2 / v[6] * (v[0] - v[2])))
    # the raw equation vanishes on y'' = (q alpha^2 / r)(y - ysp) and is linear in y''
    res = ca.Function("res", [y, ydot, el.yddot, ysp, a, alpha, q, r], [el.residual])
    assert abs(float(res(1.3, 0.2, 2.0 * 4.0 / 0.5 * 0.3, 1.0, 0.7, 2.0, 2.0, 0.5))) < 1e-12
    assert "y_ddot" in str(el)
    # the numeric function takes named arguments
    out = el.function(y=1.3, ydot=0.2, ysp=1.0, a=0.7, alpha=2.0, q=2.0, r=0.5)
    assert float(out["y_ddot"]) == pytest.approx(2.0 * 4.0 / 0.5 * 0.3, rel=1e-14)


def test_euler_lagrange_with_time_and_a_degenerate_lagrangian():
    y, ydot, t = ca.SX.sym("y"), ca.SX.sym("ydot"), ca.SX.sym("t")
    # L = exp(t) ydot^2: d/dt (2 exp(t) ydot) = 0  =>  y'' = -ydot
    el = mc.model_free.euler_lagrange(ca.exp(t) * ydot**2, y, ydot, t=t)
    assert float(el.function(1.0, 0.7, 0.3)) == pytest.approx(-0.7, rel=1e-14)
    with pytest.raises(mc.model_free.OptimalControlError, match="degenerate"):
        mc.model_free.euler_lagrange(y**2 + y * ydot, y, ydot)
    with pytest.raises(mc.model_free.OptimalControlError, match="symbol"):
        mc.model_free.euler_lagrange(y**2 + ydot**2, y, 2 * ydot)


# ---------------------------------------------------------------- order 2

ROOT2 = math.sqrt(2.0)


def gains_formula(mu, H):
    """``K_P``, ``K_D`` from the closed formulas with ``z = sqrt(2) mu H`` (accurate for ``1 <= z <= 700``)."""
    z = ROOT2 * mu * H
    den = math.cosh(z) + math.cos(z) - 2.0
    return mu * mu * (math.cosh(z) - math.cos(z)) / den, ROOT2 * mu * (math.sinh(z) - math.sin(z)) / den


def shapes_gains(mu, H):
    p, v = pd_decay_shapes(mu, H)
    return -float(p(np.zeros(1))[2][0]), -float(v(np.zeros(1))[2][0])


# ---------------------------------------------------------------------------- the gains
@pytest.mark.parametrize("mu", [1.0, 0.37, 3.3])
def test_gains_match_the_closed_formulas(mu):
    # Every regime of pd_decay_shapes (series below mu H = 2, exponentials above) against the
    # hyperbolic-trigonometric formulas, evaluated in double where they do not cancel.
    for muH in np.concatenate([np.geomspace(1 / ROOT2, 490.0, 60), [PD_SERIES_BELOW * (1 - 1e-12), PD_SERIES_BELOW]]):
        kp, kd = shapes_gains(mu, muH / mu)
        rp, rd = gains_formula(mu, muH / mu)
        assert kp == pytest.approx(rp, rel=1e-14) and kd == pytest.approx(rd, rel=1e-14), muH


def test_gains_match_the_closed_formulas_in_high_precision():
    mp = pytest.importorskip("mpmath")
    mp.mp.dps = 60
    for mu in (1.0, 0.37, 3.3):
        for muH in np.concatenate([np.geomspace(1e-6, 1e3, 120), [2.0 - 1e-9, 2.0, 2.0 + 1e-9]]):
            H = muH / mu
            z = mp.sqrt(2) * mp.mpf(mu) * mp.mpf(H)
            den = mp.cosh(z) + mp.cos(z) - 2
            rp = float(mp.mpf(mu) ** 2 * (mp.cosh(z) - mp.cos(z)) / den)
            rd = float(mp.sqrt(2) * mu * (mp.sinh(z) - mp.sin(z)) / den)
            kp, kd = shapes_gains(mu, H)
            assert kp == pytest.approx(rp, rel=4e-15) and kd == pytest.approx(rd, rel=4e-15), (mu, muH)


def test_gains_limits_infinite_horizon_and_minimum_energy():
    for alpha, q, r in ((-4.0, 1.0, 1.0), (0.3, 2.0, 0.7), (25.0, 0.01, 3.0)):
        mu = (q * alpha**2 / r) ** 0.25
        assert pd_decay_rate(alpha, q, r) == pytest.approx(mu, rel=1e-15)
        K_P, K_D = mfpc_pd_gains(alpha, math.inf, q, r)
        assert K_P == pytest.approx(mu**2, rel=1e-15) and K_D == pytest.approx(ROOT2 * mu, rel=1e-15)
        # the infinite-horizon pair is the limit H -> inf: reached to rounding by mu H = 50
        for muH in (50.0, 1e3, 1e6):
            assert mfpc_pd_gains(alpha, muH / mu, q, r) == pytest.approx((K_P, K_D), rel=1e-14)
        # and K_P = mu^2 = lambda, the order-1 rate
        assert K_P == pytest.approx(mfpc_gain(alpha, math.inf, q, r), rel=1e-15)
    # q = 0: the minimum-energy cubic, K_P = 6 / H^2, K_D = 4 / H, exactly; and q -> 0 tends to it
    for H in (1e-3, 0.5, 2.0, 1e4):
        assert mfpc_pd_gains(1.5, H, q=0.0) == pytest.approx((6 / H**2, 4 / H), rel=1e-15)
        mu = 1e-4 / H  # mu H = 1e-4: relative corrections of order (mu H)^4
        assert mfpc_pd_gains(1.0, H, q=mu**4) == pytest.approx((6 / H**2, 4 / H), rel=1e-14)
    # finite horizons always ask for more than the infinite one (the terminal constraint)
    for muH in (0.1, 1.0, 3.0, 10.0):
        K_P, K_D = mfpc_pd_gains(1.0, muH)
        assert K_P > 1.0 and K_D > ROOT2


# ---------------------------------------------------------------------------- the trajectory
REGIMES = [  # (mu, H): q = 0, series, at the switch, exponentials, long, infinite
    (0.0, 2.0), (0.3, 1.0), (1.0, 1.5), (2.0, 1.0), (1.3, 4.0), (0.8, 40.0), (1.7, math.inf),
]


def case(mu, H, alpha=-1.7, r=0.6):
    return dict(y0=1.3, setpoint=-0.4, a=0.25, alpha=alpha, horizon=H, q=mu**4 * r / alpha**2, r=r,
                order=2, ydot0=-0.8)


@pytest.mark.parametrize("mu,H", REGIMES)
def test_closed_form_meets_its_boundary_conditions_and_the_euler_lagrange_equation(mu, H):
    args = case(mu, H)
    sol = mfpc_closed_form(**args)
    e0, v0 = args["y0"] - args["setpoint"], args["ydot0"]
    mu = pd_decay_rate(args["alpha"], args["q"], args["r"])
    T = min(H, 1 / mu) if mu > 0 else H          # the time scale of the shapes
    assert sol.order == 2 and sol.ydot0 == v0
    assert sol.y(0.0) == pytest.approx(args["y0"], abs=1e-15)
    assert sol.ydot(0.0) == pytest.approx(v0, abs=2e-15 * abs(e0) / T)
    if math.isfinite(H):
        assert abs(sol.y(H) - args["setpoint"]) <= 2e-15 * (abs(e0) + abs(v0) * T)
        assert abs(sol.ydot(H)) <= 4e-15 * (abs(e0) / T + abs(v0))
    # derivatives by central differences: errors h^2 |f'''| / 6 ~ 1e-8 and eps |f| / h ~ 1e-12
    # relative, with h = 1e-4 T
    t_end = H if math.isfinite(H) else 8 * T
    h = 1e-4 * T
    t = np.linspace(1e-3 * T, t_end - 1e-3 * T, 37)
    y, yd, ydd = sol.y(t), sol.ydot(t), sol.yddot(t)
    fd = lambda f: (f(t + h) - f(t - h)) / (2 * h)
    assert np.max(np.abs(fd(sol.y) - yd)) <= 1e-6 * np.max(np.abs(yd))
    assert np.max(np.abs(fd(sol.ydot) - ydd)) <= 1e-6 * np.max(np.abs(ydd))
    # e'''' = -mu^4 e, from the second difference of e'' (h = 1e-3 T: errors ~1e-7 and ~4e-10)
    h = 1e-3 * T
    e4 = (sol.yddot(t + h) - 2 * ydd + sol.yddot(t - h)) / h**2

    assert np.max(np.abs(e4 + mu**4 * (y - args["setpoint"]))) <= 1e-5 * np.max(np.abs(ydd)) / T**2
    # the input of the double integrator
    np.testing.assert_allclose(sol.u(t), (ydd - args["a"]) / args["alpha"], rtol=0, atol=0)


@pytest.mark.parametrize("mu,H", REGIMES)
def test_first_move_is_the_ipd_law_and_its_finite_differences_give_the_gains(mu, H):
    args = case(mu, H)
    sol = mfpc_closed_form(**args)
    K_P, K_D = mfpc_pd_gains(args["alpha"], H, args["q"], args["r"])
    assert (sol.gain, sol.derivative_gain) == (K_P, K_D)
    e0, v0, a, alpha = args["y0"] - args["setpoint"], args["ydot0"], args["a"], args["alpha"]
    scale = (abs(a) + K_P * abs(e0) + K_D * abs(v0)) / abs(alpha)
    ipd = -(a + K_P * e0 + K_D * v0) / alpha
    assert abs(sol.u0 - ipd) <= 1e-15 * scale
    assert abs(sol.u(0.0) - ipd) <= 4e-15 * scale   # from the trajectory's curvature
    # u*(0) from the trajectory, perturbing e0 and v0 (it is linear in them)
    d = 0.25

    def u_at_0(**change):
        return mfpc_closed_form(**(args | change)).u(0.0)
    dP = (u_at_0(y0=args["y0"] + d) - u_at_0(y0=args["y0"] - d)) / (2 * d)
    dD = (u_at_0(ydot0=v0 + d) - u_at_0(ydot0=v0 - d)) / (2 * d)
    assert dP == pytest.approx(-K_P / alpha, rel=1e-13) and dD == pytest.approx(-K_D / alpha, rel=1e-13)


def test_shapes_compose_the_trajectory_and_vectorize():
    p, v = pd_decay_shapes(1.3, 4.0)
    sol = mfpc_closed_form(**case(1.3, 4.0, alpha=-1.0, r=1.0))
    t = np.linspace(0, 4.0, 12).reshape(3, 4)
    ps, vs = p(t), v(t)
    assert all(s.shape == (3, 4) for s in ps + vs)
    e0, v0 = 1.7, -0.8
    np.testing.assert_allclose(sol.y(t), -0.4 + e0 * ps[0] + v0 * vs[0], rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(sol.yddot(t), e0 * ps[2] + v0 * vs[2], rtol=1e-15, atol=1e-15)
    # q = 0: the minimum-energy cubics, exactly
    p, v = pd_decay_shapes(0.0, 2.0)
    tau = np.linspace(0, 1, 9)
    np.testing.assert_allclose(p(2 * tau)[0], 1 - 3 * tau**2 + 2 * tau**3, rtol=0, atol=1e-15)
    np.testing.assert_allclose(v(2 * tau)[0], 2 * (tau - 2 * tau**2 + tau**3), rtol=0, atol=1e-15)


#: Gauss–Legendre nodes and weights on [-1, 1]: exact to rounding for the smooth integrands here.
GAUSS = np.polynomial.legendre.leggauss(200)


def gauss_nodes(H):
    return 0.5 * H * (GAUSS[0] + 1), 0.5 * H * GAUSS[1]


def gauss_cost(sol, H, eta=None, eps=0.0):
    """``J = int_0^H q e^2 + r u^2`` of ``y* + eps eta`` by Gauss–Legendre (``eta = (value, d2)`` functions)."""
    t, w = gauss_nodes(H)
    e, ydd = sol.y(t) - sol.setpoint, sol.yddot(t)
    if eta is not None:
        e, ydd = e + eps * eta[0](t), ydd + eps * eta[1](t)
    u = (ydd - sol.a) / sol.alpha
    return float(np.sum(w * (sol.q * e**2 + sol.r * u**2)))


def bumps(H):
    """Feasible perturbations: ``eta(0) = eta'(0) = eta(H) = eta'(H) = 0`` (and their second derivatives)."""
    out = []
    for coef in ([1.0], [0.0, 1.0], [1.0, -3.0, 2.5]):
        poly = np.polynomial.Polynomial([0, 0, 1, -2, 1]) * np.polynomial.Polynomial(coef)  # tau^2 (1 - tau)^2 P
        d2 = poly.deriv(2)
        out.append((lambda t, f=poly: f(t / H), lambda t, f=d2: f(t / H) / H**2))
    return out


@pytest.mark.parametrize("mu,H", [(0.0, 2.0), (0.5, 1.0), (1.5, 2.0), (1.0, 20.0)])
def test_closed_form_cost_is_below_every_perturbed_feasible_trajectory(mu, H):
    sol = mfpc_closed_form(**case(mu, H))
    J0 = gauss_cost(sol, H)
    t, w = gauss_nodes(H)

    e, u = sol.y(t) - sol.setpoint, sol.u(t)
    for eta in bumps(H):
        for eps in (1e-2, 1.0):
            assert gauss_cost(sol, H, eta, eps) > J0 and gauss_cost(sol, H, eta, -eps) > J0
        # stationarity: the first variation vanishes, relative to the size of its two parts
        eps = 1e-3
        first = (gauss_cost(sol, H, eta, eps) - gauss_cost(sol, H, eta, -eps)) / (2 * eps)
        parts = 2 * np.sum(w * (np.abs(sol.q * e * eta[0](t)) + np.abs(sol.r * u * eta[1](t) / sol.alpha)))
        assert abs(first) <= 1e-9 * parts


def test_no_overflow_for_huge_mu_h_and_clear_errors_for_hopeless_ones():
    for muH in (1e3, 1e6):
        sol = mfpc_closed_form(2.0, 1.0, 0.1, 1.0, horizon=muH, order=2, ydot0=0.5)  # mu = 1
        t = np.concatenate([np.linspace(0, muH, 1001), [muH - 1e-3, muH - 1e-9]])
        for f in (sol.y, sol.ydot, sol.yddot, sol.u):
            assert np.all(np.isfinite(f(t)))
        assert sol.y(muH) == 1.0 and sol.ydot(muH) == 0.0
        assert (sol.gain, sol.derivative_gain) == pytest.approx((1.0, ROOT2), rel=1e-15)
    # the decaying shapes far out (exp underflows, cos(inf) must not leak NaN)
    p, v = pd_decay_shapes(1.0, math.inf)
    assert all(np.all(np.isfinite(s)) for s in p(np.array([0.0, 1e300, math.inf])) + v(np.array([1e308])))
    # a huge mu: K_P ~ 1e300 is still finite
    big = mfpc_closed_form(1.0, 0.0, 0.0, 1e200, horizon=1.0, q=1e100, r=1e-100, order=2)   # mu = 1e150
    assert big.u0 == pytest.approx(-1e100, rel=1e-12) and big.gain == pytest.approx(1e300, rel=1e-12)
    assert np.all(np.isfinite(big.u(np.linspace(0, 1, 11))))
    with pytest.raises(OptimalControlError, match=r"non-finite curvature.*horizon is too short"):
        mfpc_pd_gains(1.0, 1e-160)
    with pytest.raises(OptimalControlError, match="lambda = .* overflows"):
        mfpc_pd_gains(1e200, 1.0, q=1e300)
    with pytest.raises(OptimalControlError, match=r"optimal input is not finite.*K_D"):
        mfpc_closed_form(1.0, 0.0, 0.0, 1.0, horizon=1e-150, order=2, ydot0=1e300)


@pytest.mark.parametrize("call,match", [
    (lambda: mfpc_closed_form(1.0, 0.0, 0.0, 1.0, 1.0, order=3), "order must be 1 or 2, got 3"),
    (lambda: mfpc_closed_form(1.0, 0.0, 0.0, 1.0, 1.0, order=True), "order must be 1 or 2, got True"),
    (lambda: mfpc_closed_form(1.0, 0.0, 0.0, 1.0, 1.0, ydot0=0.5), r"ydot0 = 0.5 is only used by the order-2"),
    (lambda: mfpc_closed_form(1.0, 0.0, 0.0, 1.0, 1.0, order=2, ydot0=math.nan), "ydot0 must be finite, got nan"),
    (lambda: mfpc_closed_form(1.0, 0.0, 0.0, 1.0, math.inf, q=0.0, order=2), "infinite horizon needs q > 0"),
    (lambda: mfpc_pd_gains(0.0, 1.0), "alpha must be finite and non-zero"),
    (lambda: mfpc_pd_gains(1.0, -1.0), "horizon must be positive"),
    (lambda: pd_decay_shapes(-1.0, 1.0), "mu must be finite and >= 0, got -1.0"),
    (lambda: pd_decay_shapes(math.nan, 1.0), "mu must be finite"),
    (lambda: pd_decay_shapes(1.0, 0.0), "horizon must be positive"),
    (lambda: pd_decay_shapes(0.0, math.inf), "infinite horizon needs mu > 0"),
    (lambda: solve_ultra_local_ocp(1.0, 0.0, 0.0, 1.0, 1.0, order=0), "order must be 1 or 2, got 0"),
    (lambda: solve_ultra_local_ocp(1.0, 0.0, 0.0, 1.0, 1.0, ydot0=1.0), "ydot0 = 1.0 is only used"),
    (lambda: solve_ultra_local_ocp(1.0, 0.0, 0.0, 1.0, 1.0, input_bounds=(1.0, -1.0)), "u_min <= u_max"),
    (lambda: solve_ultra_local_ocp(1.0, 0.0, 0.0, 1.0, 1.0, input_bounds=1.0), "a pair"),
])
def test_bad_settings_are_clear_errors(call, match):
    with pytest.raises(OptimalControlError, match=match):
        call()


def test_order_one_is_unchanged_and_gets_its_second_derivative():
    sol = mfpc_closed_form(1.0, 0.2, 0.4, -3.0, horizon=0.7, q=2.0, r=0.5)
    assert sol.order == 1 and sol.derivative_gain is None and sol.ydot0 == 0.0
    lam = 3.0 * 2.0
    t = np.linspace(0, 0.7, 11)
    np.testing.assert_allclose(sol.yddot(t), lam**2 * (sol.y(t) - 0.2), rtol=1e-13)
    np.testing.assert_array_equal(sol.u(t), (sol.ydot(t) - 0.4) / -3.0)


# ---------------------------------------------------------------------------- Euler–Lagrange of L(y, y', y'')
def random_points(n_args, seed=0, n=20):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        yield rng.uniform(-2, 2, n_args)


def test_euler_lagrange_of_the_order_two_criterion():
    y, yd, ydd, ysp, a, alpha, q, r = (ca.SX.sym(n) for n in ("y", "yd", "ydd", "ysp", "a", "alpha", "q", "r"))
    L = q * (y - ysp) ** 2 + r * ((ydd - a) / alpha) ** 2
    el = euler_lagrange(L, y, yd, yddot=ydd)
    assert el.order == 2 and el.yddot is ydd and el.yddot_expr is None and len(el.jet) == 5
    y3, y4 = el.jet[3], el.jet[4]
    assert ca.is_equal(el.highest, y4) and str(el).startswith("y_ddddot = ")
    expected = -q * alpha**2 / r * (y - ysp)
    diff = ca.Function("d", [y, yd, ydd, y3, ysp, a, alpha, q, r], [el.highest_expr - expected])
    res = ca.Function("res", [y, yd, ydd, y3, y4, ysp, a, alpha, q, r], [el.residual])
    for v in random_points(9):
        v[6] = v[6] if abs(v[6]) > 0.1 else 1.0     # alpha != 0
        v[7:] = np.abs(v[7:]) + 0.1                 # q, r > 0
        size = abs(v[7] * v[6] ** 2 / v[8] * (v[0] - v[4]))
        assert abs(float(diff(*v))) <= 1e-12 * (1 + size)
        # the raw equation vanishes on the solved y'''' and is linear in it (slope 2 r / alpha^2)
        y4v = -v[7] * v[6] ** 2 / v[8] * (v[0] - v[4])
        at = lambda x: float(res(*v[:4], x, *v[4:]))
        assert abs(at(y4v)) <= 1e-12 * (1 + abs(v[7] * (v[0] - v[4])))
        assert at(y4v + 1.0) - at(y4v) == pytest.approx(2 * v[8] / v[6] ** 2, rel=1e-12)
    out = el.function(y=2.0, yd=0.3, ydd=0.7, y_dddot=-0.1, ysp=1.0, a=0.5, alpha=-2.0, q=3.0, r=1.5)
    assert float(out["y_ddddot"]) == pytest.approx(-8.0, rel=1e-14)


def test_euler_lagrange_second_order_identities():
    y, yd, ydd, t, c = (ca.SX.sym(n) for n in ("y", "yd", "ydd", "t", "c"))
    f = lambda L, **kw: euler_lagrange(L, y, yd, yddot=ydd, **kw)

    def same(el1, el2):
        g = ca.Function("g", [y, yd, ydd, el1.jet[3]], [el1.highest_expr])
        h = ca.Function("h", [y, yd, ydd, el2.jet[3]], [el2.highest_expr])
        for v in random_points(4, seed=1):
            assert float(g(*v)) == pytest.approx(float(h(*v)), rel=1e-12, abs=1e-12)

    # y' y'' = d/dt (y'^2 / 2) is a null Lagrangian: adding it changes nothing
    base = f(ydd**2 + 3 * y**2)
    same(base, f(ydd**2 + 3 * y**2 + 5 * yd * ydd))
    # y y'' ~ -y'^2 (integration by parts): both give y'''' = -y'' (the y''' terms cancel)
    el_a, el_b = f(ydd**2 + y * ydd), f(ydd**2 - yd**2)
    same(el_a, el_b)
    g = ca.Function("g", [y, yd, ydd, el_a.jet[3]], [el_a.highest_expr])
    assert float(g(0.3, -1.1, 0.8, 2.5)) == pytest.approx(-0.8, rel=1e-14)
    # a time-varying one: d2/dt2 (2 exp(t) y'') = 0  =>  y'''' = -y'' - 2 y'''
    el = f(ca.exp(t) * ydd**2, t=t)
    assert float(el.function(0.2, 0.4, 0.8, 2.5, 0.7)) == pytest.approx(-0.8 - 5.0, rel=1e-14)
    # a free parameter stays symbolic and becomes an argument
    el = f(ydd**2 + c * y**2)
    assert float(el.function(y=2.0, yd=0.0, ydd=0.0, y_dddot=0.0, c=3.0)["y_ddddot"]) == pytest.approx(-6.0)
    # degenerate: L linear in y''
    with pytest.raises(OptimalControlError, match="degenerate"):
        f(y * ydd + yd**2)
    with pytest.raises(OptimalControlError, match="yddot must be a scalar casadi.SX symbol"):
        euler_lagrange(ydd**2, y, yd, yddot=2 * ydd)
    with pytest.raises(OptimalControlError, match="ydot and yddot are the same symbol"):
        euler_lagrange(yd**2, y, yd, yddot=yd)


def test_euler_lagrange_order_one_fields():
    y, yd = ca.SX.sym("y"), ca.SX.sym("yd")
    el = euler_lagrange(yd**2 + y**2, y, yd)
    assert el.order == 1 and el.highest is el.yddot and el.highest_expr is el.yddot_expr
    assert str(el).startswith("y_ddot = ")


# ---------------------------------------------------------------------------- collocation
COLLOCATION_CASES = [  # y0, sp, a, alpha, mu H, q / r, v0, scheme
    (0.3, 1.2, -0.4, 0.7, 0.1, 4.0, -1.0, "radau"),
    (1.5, -0.5, 0.2, 3.0, 1.0, 1.0, 0.5, "legendre"),
    (1.0, 0.0, 0.5, -2.0, 2.5, 0.3, 0.3, "radau"),
    (1.0, 0.0, -0.3, -1.5, 10.0, 4.0, 0.8, "radau"),
    (-1.0, 0.5, 0.1, 2.0, 30.0, 1.0, -0.4, "legendre"),
]


@pytest.mark.parametrize("y0,sp,a,alpha,muH,qr,v0,scheme", COLLOCATION_CASES)
def test_collocation_matches_the_closed_form_and_the_ipd_first_move(y0, sp, a, alpha, muH, qr, v0, scheme):
    r = 0.5
    q = qr * r
    mu = pd_decay_rate(alpha, q, r)
    H = muH / mu
    num = solve_ultra_local_ocp(y0, sp, a, alpha, H, q, r, scheme=scheme, order=2, ydot0=v0)
    ref = mfpc_closed_form(y0, sp, a, alpha, H, q, r, order=2, ydot0=v0)
    assert num.order == 2 and num.info["status"] == "Solve_Succeeded" and num.info["mu_h"] <= 0.1
    t = num.info["t_mesh"]
    assert np.max(np.abs(num.info["y_mesh"] - ref.y(t))) < 1e-6
    assert np.max(np.abs(num.info["ydot_mesh"] - ref.ydot(t))) < 1e-6
    assert np.max(np.abs(num.info["u_mesh"] - ref.u(t))) < 1e-6
    # the first move is the iPD law with mfpc_pd_gains
    K_P, K_D = mfpc_pd_gains(alpha, H, q, r)
    assert abs(num.u0 + (a + K_P * (y0 - sp) + K_D * v0) / alpha) < 1e-6
    # terminal equalities on both states, and the polynomial through the mesh values
    assert abs(num.y(H) - sp) < 1e-9 and abs(num.ydot(H)) < 1e-9
    np.testing.assert_allclose(num.y(t), num.info["y_mesh"], atol=1e-12)
    # the numerical cost is the closed form's
    assert num.info["cost"] == pytest.approx(gauss_cost(ref, H), rel=1e-6)


def test_collocation_finite_differences_give_the_gains():
    # The collocation NLP is a QP whose solution is linear in (e0, v0): its first move's
    # differences are the iPD gains, independently of the closed form.
    alpha, H, q, r, a = -1.3, 2.0, 1.0, 0.4, 0.2
    d = 0.5
    u0 = lambda y0, v0: solve_ultra_local_ocp(y0, 0.0, a, alpha, H, q, r, order=2, ydot0=v0).u0
    K_P, K_D = mfpc_pd_gains(alpha, H, q, r)
    assert (u0(1 + d, 0.0) - u0(1 - d, 0.0)) / (2 * d) == pytest.approx(-K_P / alpha, rel=1e-7)
    assert (u0(1.0, d) - u0(1.0, -d)) / (2 * d) == pytest.approx(-K_D / alpha, rel=1e-7)


def bounded_order_one(e0, a, alpha, H, q, r, u_max):
    """The input-bounded order-1 optimum, semi-analytically: ``u = u_max`` on ``[0, t1]``, then
    the unconstrained arc ``e = c sinh(lambda (H - t))``, with ``e`` and ``u`` continuous at ``t1``
    (the costate is): ``(a + alpha u_max) = -lambda coth(lambda (H - t1)) e(t1)``."""
    lam = abs(alpha) * math.sqrt(q / r)
    s = a + alpha * u_max                       # de/dt on the saturated arc
    t1 = brentq(lambda t: s + lam / math.tanh(lam * (H - t)) * (e0 + s * t), 0.0, H * (1 - 1e-9))
    e1 = e0 + s * t1
    c = e1 / math.sinh(lam * (H - t1))

    def u(t):
        t = np.asarray(t, dtype=float)
        free = (-c * lam * np.cosh(lam * (H - t)) - a) / alpha
        return np.where(t <= t1, u_max, free)
    return t1, u


def test_collocation_with_input_bounds():
    e0, a, alpha, H, q, r = 1.0, 0.2, -2.0, 2.0, 1.0, 1.0
    free = mfpc_closed_form(e0, 0.0, a, alpha, H, q, r)
    assert free.u0 > 1.0                       # the bound below is active at the start
    t1, u_ref = bounded_order_one(e0, a, alpha, H, q, r, u_max=1.0)
    num = solve_ultra_local_ocp(e0, 0.0, a, alpha, H, q, r, n_intervals=160, input_bounds=(-1.0, 1.0))
    t = num.info["t_mesh"]
    assert num.u0 == 1.0 and num.info["input_bounds"] == (-1.0, 1.0)
    assert np.max(np.abs(num.info["u_mesh"] - u_ref(t))) < 1e-5
    assert np.all(num.info["u_mesh"][t < t1 - 0.05] == 1.0)
    # bounds that do not bind change nothing
    loose = solve_ultra_local_ocp(e0, 0.0, a, alpha, H, q, r, input_bounds=(-10.0, 10.0))
    plain = solve_ultra_local_ocp(e0, 0.0, a, alpha, H, q, r)
    assert abs(loose.u0 - plain.u0) < 1e-9
    # order 2: the bound holds, the first move is the bound, the terminal states are met, and
    # the cost exceeds the unconstrained optimum's
    ref2 = mfpc_closed_form(e0, 0.0, a, alpha, H, q, r, order=2)
    assert ref2.u0 > 1.0
    num2 = solve_ultra_local_ocp(e0, 0.0, a, alpha, H, q, r, order=2, input_bounds=(-1.0, 1.0))
    sol = num2.info["solution"]
    assert num2.u0 == 1.0 and np.all(np.abs(num2.info["u_mesh"]) <= 1.0)
    assert np.all(np.abs(sol.u_values) <= 1.0 + 1e-7)
    assert abs(num2.y(H)) < 1e-9 and abs(num2.ydot(H)) < 1e-9
    assert num2.info["cost"] > gauss_cost(ref2, H) * (1 + 1e-3)
    # the bounded solution is converged in the mesh (its kink at the arcs' junction limits the order)
    fine = solve_ultra_local_ocp(e0, 0.0, a, alpha, H, q, r, n_intervals=2 * sol.ocp.n_intervals, order=2,
                                 input_bounds=(-1.0, 1.0))
    assert np.max(np.abs(fine.info["u_mesh"][::2] - num2.info["u_mesh"])) < 1e-4
