"""The closed-form MFPC optimum against an independent numerical solution, and euler_lagrange."""

import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_bvp

import mfpc_casadi as mc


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
    with pytest.raises(mc.OptimalControlError, match="q > 0"):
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
    with pytest.raises(mc.OptimalControlError, match=match):
        mc.mfpc_closed_form(**args)


def test_euler_lagrange_of_the_paper_criterion():
    y, ydot, ysp, a, alpha, q, r = (ca.SX.sym(n) for n in ("y", "ydot", "ysp", "a", "alpha", "q", "r"))
    el = mc.euler_lagrange(q * (y - ysp) ** 2 + r * ((ydot - a) / alpha) ** 2, y, ydot)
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
    el = mc.euler_lagrange(ca.exp(t) * ydot**2, y, ydot, t=t)
    assert float(el.function(1.0, 0.7, 0.3)) == pytest.approx(-0.7, rel=1e-14)
    with pytest.raises(mc.OptimalControlError, match="degenerate"):
        mc.euler_lagrange(y**2 + y * ydot, y, ydot)
    with pytest.raises(mc.OptimalControlError, match="symbol"):
        mc.euler_lagrange(y**2 + ydot**2, y, 2 * ydot)
