"""The algebraic estimators, orders 1 and 2, against synthetic signals with a known F.

The order-2 data come from the exact zero-order-hold solution of the ODE, integrated interval by interval
in closed form: nothing here uses the estimator's weights to make its own test data.
"""

import math
import re

import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi.model_free.estimation import (AlgebraicEstimator, BatchAlgebraicEstimator, EstimatorError,
                                               estimate_F_offline, estimator_weights, ultra_local_prediction)


def ultra_local_data(F, alpha, u, ts, y0=0.3):
    """Exact samples of dy/dt = F(t) + alpha u with ZOH u (F a constant or a callable, integrated finely)."""
    y = [y0]
    for k, uk in enumerate(u):
        if callable(F):
            sub = np.linspace(k * ts, (k + 1) * ts, 201)
            incr = np.trapezoid(F(sub), sub) + alpha * uk * ts
        else:
            incr = (F + alpha * uk) * ts
        y.append(y[-1] + incr)
    return np.array(y)


@pytest.mark.parametrize("n,ts,alpha", [(2, 0.1, -5.0), (10, 0.1, -0.05), (20, 0.01, 3.0), (37, 0.5, 1e-3)])
def test_exact_for_constant_F_and_piecewise_constant_u(n, ts, alpha):
    rng = np.random.default_rng(n)
    F = 1.7
    u = rng.standard_normal(3 * n)
    y = ultra_local_data(F, alpha, u, ts)
    est = mc.model_free.estimate_F_offline(y, u, alpha, ts, window=n * ts)
    assert np.all(np.isnan(est[:n]))
    np.testing.assert_allclose(est[n:], F, rtol=1e-9)
    online = mc.AlgebraicEstimator(alpha, window=n * ts, sample_time=ts)
    got = [online.update(y[k], u[k - 1] if k else None) for k in range(y.size)]
    assert all(g is None for g in got[:n])
    np.testing.assert_allclose(got[n:], F, rtol=1e-9)


def test_y_weights_sum_to_zero_and_u_weights_are_exact_integrals():
    w = mc.model_free.estimator_weights(8, 0.25)
    T = 2.0
    assert abs(w.y_weights.sum()) < 1e-14
    # sum of the u weights is -(6/T^3) int_0^T s (T - s) ds = -1
    assert w.u_weights.sum() == pytest.approx(-1.0, rel=1e-14)
    assert w.window == T


def test_trapezoid_weights_are_biased():
    ts, alpha, F = 0.1, -5.0, 0.4
    errors = []
    for n in (10, 20, 40):
        u = np.full(n, 2.0)
        y = ultra_local_data(F, alpha, u, ts)
        assert mc.model_free.estimate_F_offline(y, u, alpha, ts) == pytest.approx(F, rel=1e-12)
        errors.append(mc.model_free.estimate_F_offline(y, u, alpha, ts, rule="trapezoid") - F)
    # the trapezoid rule is off by O(1/N^2) of the signal scale, not by rounding
    assert abs(errors[0]) > 0.1 * abs(F)
    np.testing.assert_allclose(errors[1] / errors[0], 0.25, rtol=0.05)
    np.testing.assert_allclose(errors[2] / errors[1], 0.25, rtol=0.05)


def test_slowly_varying_F_lags_by_half_a_window():
    ts, n, alpha = 0.01, 100, 2.0
    T = n * ts
    slope = 0.3
    u = np.zeros(500)
    y = ultra_local_data(lambda t: slope * t, alpha, u, ts)
    est = mc.model_free.estimate_F_offline(y, u, alpha, ts, window=T)
    t = np.arange(y.size) * ts
    # a ramp is estimated exactly T/2 late
    np.testing.assert_allclose(est[n:], slope * (t[n:] - T / 2), atol=1e-6)


def test_nan_measurement_does_not_poison_the_estimate():
    ts, n, alpha, F = 0.1, 10, -2.0, 0.8
    u = np.full(40, 0.3)
    y = ultra_local_data(F, alpha, u, ts)
    y[25] = np.nan
    est = mc.AlgebraicEstimator(alpha, window=n * ts, sample_time=ts)
    out = [est.update(y[k], u[k - 1] if k else None) for k in range(y.size)]
    assert est.missing_samples == 1
    assert all(np.isfinite(v) for v in out[n:])
    np.testing.assert_allclose(out[n:], F, rtol=1e-9)


def test_history_startup_gives_an_estimate_at_once():
    est = mc.AlgebraicEstimator(-5.0, window=1.0, sample_time=0.1, startup="history",
                                history=([0.659] * 11, [0.1] * 10))
    # a steady level with constant input: F = -alpha u
    assert est.last == pytest.approx(0.5, rel=1e-12)
    assert est.update(0.659, 0.1) == pytest.approx(0.5, rel=1e-12)


def test_steady_startup_fills_the_window_at_rest_from_the_first_sample():
    rng = np.random.default_rng(7)
    ts, n, alpha = 0.1, 10, -5.0
    y = 0.659 + 0.01 * rng.standard_normal(60)
    u = 0.1 + 0.01 * rng.standard_normal(60)
    steady = mc.AlgebraicEstimator(alpha, window=n * ts, sample_time=ts, startup="steady")
    history = mc.AlgebraicEstimator(alpha, window=n * ts, sample_time=ts, startup="history",
                                    history=([y[0]] * (n + 1), [u[0]] * n))
    assert steady.last is None and not steady.ready
    # the first call takes u_prev as the input held before the run: at rest, F = -alpha u
    first = steady.update(y[0], u[0])
    assert first == pytest.approx(-alpha * u[0], rel=1e-12) and steady.ready
    # and from then on it is exactly the explicit history of a plant at rest
    got = [first] + [steady.update(y[k], u[k]) for k in range(1, y.size)]
    want = [history.update(y[k], u[k]) for k in range(y.size)]
    assert got == want
    # reset empties the window: the next first sample fills it again
    steady.reset()
    assert steady.last is None and steady.update(2.0, 0.3) == pytest.approx(1.5, rel=1e-12)


def test_steady_startup_with_a_missing_first_sample_waits_for_a_full_window():
    est = mc.AlgebraicEstimator(2.0, window=0.3, sample_time=0.1, startup="steady")
    assert est.update(np.nan, 0.25) is None and est.missing_samples == 1
    out = [est.update(1.0 + 0.1 * k * (1.0 + 2.0 * 0.25), 0.25) for k in range(4)]
    assert out[:3] == [None, None, None] and out[3] == pytest.approx(1.0, rel=1e-9)


def test_wait_startup_is_the_default_and_ignores_the_first_input():
    est = mc.AlgebraicEstimator(2.0, window=0.3, sample_time=0.1)
    assert est.startup == "wait"
    assert est.update(1.0, None) is None      # no input before the first sample is needed


@pytest.mark.parametrize("kwargs,match", [
    (dict(alpha=0.0, window=1.0, sample_time=0.1), "alpha"),
    (dict(alpha="1", window=1.0, sample_time=0.1), "alpha must be a number, got the string '1'"),
    (dict(alpha=None, window=1.0, sample_time=0.1), "alpha must be a number, got None"),
    (dict(alpha=1.0, window=0.1, sample_time=0.1), "at least 2"),
    (dict(alpha=1.0, window=0.25, sample_time=0.1), "whole multiple"),
    (dict(alpha=1.0, window=1.0, sample_time=-0.1), "sample_time"),
    (dict(alpha=1.0, window=1.0, sample_time=0.1, startup="zeros"), "startup"),
    (dict(alpha=1.0, window=1.0, sample_time=0.1, startup="history"), "history"),
    (dict(alpha=1.0, window=1.0, sample_time=0.1, startup="hold"), r"unknown startup 'hold'.*'wait', 'steady'"),
    (dict(alpha=1.0, window=0.3, sample_time=0.1, startup="steady", history=([0.0] * 4, [0.0] * 3)),
     "only used with startup='history'"),
])
def test_bad_settings_are_clear_errors(kwargs, match):
    with pytest.raises(mc.model_free.EstimatorError, match=match):
        mc.AlgebraicEstimator(**kwargs)


def test_online_ring_buffer_matches_the_batch_filter_on_long_random_data():
    rng = np.random.default_rng(3)
    ts, n, alpha = 0.1, 7, -0.3
    y = rng.standard_normal(301)
    u = rng.standard_normal(300)
    batch = mc.model_free.estimate_F_offline(y, u, alpha, ts, window=n * ts)
    est = mc.AlgebraicEstimator(alpha, window=n * ts, sample_time=ts)
    online = [est.update(y[k], u[k - 1] if k else None) for k in range(y.size)]
    np.testing.assert_allclose(online[n:], batch[n:], rtol=1e-12, atol=1e-12)
    # weights() is a copy: inspecting it cannot corrupt the filter
    w = est.weights()
    w.y_weights[:] = 0.0
    assert est.update(0.0, 0.0) is not None and est.weights().y_weights.any()


def test_noise_gain_is_about_sigma_sqrt_12_ts_over_t3():
    rng = np.random.default_rng(5)
    ts, n, sigma = 0.1, 30, 0.1
    T = n * ts
    y = sigma * rng.standard_normal(20001)
    est = mc.model_free.estimate_F_offline(y, np.zeros(20000), 1.0, ts, window=T)[n:]
    assert np.std(est) == pytest.approx(sigma * np.sqrt(12 * ts / T**3), rel=0.1)


def test_nan_in_a_history_startup_and_a_nan_input_is_an_error():
    est = mc.AlgebraicEstimator(1.0, window=0.3, sample_time=0.1, startup="history", history=([1.0] * 4, [0.0] * 3))
    assert est.update(np.nan, 0.0) == pytest.approx(0.0, abs=1e-15)
    assert est.missing_samples == 1
    with pytest.raises(mc.model_free.EstimatorError, match="u_prev"):
        est.update(1.0, np.nan)
    steady = mc.AlgebraicEstimator(1.0, window=0.3, sample_time=0.1, startup="steady")
    with pytest.raises(mc.model_free.EstimatorError, match="startup='steady' needs u_prev.*got None"):
        steady.update(1.0, None)


# ---------------------------------------------------------------- order 2

def zoh_solution(F, alpha, u, ts, y0=0.3, v0=-0.7, slope=0.0):
    """Exact samples of y and dy/dt for d2y/dt2 = F + slope t + alpha u, u held on each interval."""
    y, v = [y0], [v0]
    for k, uk in enumerate(u):
        acc = F + slope * k * ts + alpha * uk  # the acceleration at the interval's start
        y.append(y[-1] + ts * v[-1] + ts**2 / 2 * acc + slope * ts**3 / 6)
        v.append(v[-1] + ts * acc + slope * ts**2 / 2)
    return np.array(y), np.array(v)


def run_online(est, y, u):
    """Feed ``est`` the record (u[k-1] with y[k]); per sample the returned F and ``last_ydot``."""
    F, ydot = [], []
    for k in range(y.size):
        F.append(est.update(y[k], u[k - 1] if k else None))
        ydot.append(est.last_ydot)
    return F, ydot


# ------------------------------------------------------------------ exactness for a constant F
@pytest.mark.parametrize("n", [3, 10, 57, 400])
@pytest.mark.parametrize("ts", [1e-3, 0.1, 2.0])
@pytest.mark.parametrize("alpha", [-0.25, 0.25, 5.0])
def test_exact_for_constant_F_and_held_random_input(n, ts, alpha):
    rng = np.random.default_rng(n + int(1000 * ts))
    F = 1.7
    u = rng.standard_normal(n + 40)
    y, v = zoh_solution(F, alpha, u, ts)
    batch = estimate_F_offline(y, u, alpha, ts, window=n * ts, order=2)
    assert np.all(np.isnan(batch[:n]))
    np.testing.assert_allclose(batch[n:], F, rtol=1e-9)
    F_on, ydot_on = run_online(AlgebraicEstimator(alpha, n * ts, ts, order=2), y, u)
    assert all(f is None for f in F_on[:n]) and all(d is None for d in ydot_on[:n])
    np.testing.assert_allclose(F_on[n:], F, rtol=1e-9)
    # the rate at the newest sample, relative to the rate's scale on the record
    np.testing.assert_allclose(ydot_on[n:], v[n:], rtol=0, atol=1e-9 * np.max(np.abs(v)))


def test_weights_are_the_least_squares_rows_of_the_exact_double_integral():
    """Closed forms == pseudo-inverse of [1, tau, tau^2/2] and the double integral of each held
    input built by the exact integrator (a unit pulse on interval i)."""
    alpha, ts = 1.0, 0.3
    for n in (3, 10, 57):
        tau = ts * np.arange(n + 1)
        rows = np.linalg.pinv(np.column_stack([np.ones(n + 1), tau, tau**2 / 2]))
        C = np.column_stack([zoh_solution(0.0, alpha, np.eye(n)[i], ts, y0=0.0, v0=0.0)[0] for i in range(n)])
        row_F, row_rate = rows[2], rows[1] + n * ts * rows[2]
        w = estimator_weights(n, ts, order=2)
        assert w.order == 2 and w.n_intervals == n
        np.testing.assert_allclose(w.y_weights, row_F, rtol=0, atol=1e-12 * np.abs(row_F).max())
        np.testing.assert_allclose(w.u_weights, -(C.T @ row_F), rtol=0, atol=1e-12)
        np.testing.assert_allclose(w.ydot_y_weights, row_rate, rtol=0, atol=1e-12 * np.abs(row_rate).max())
        # dy/dt(t_N) = b + F T + alpha int u: the input's own share Ts sum(u) minus what the fit takes
        np.testing.assert_allclose(w.ydot_u_weights, ts - C.T @ row_rate, rtol=0, atol=1e-12 * ts)


def test_weights_tend_to_the_continuous_algebraic_kernel_of_order_2():
    """F = (30/T^5) int [(12 (s - T/2)^2 - T^2) y - alpha s^2 (T - s)^2 u] ds (module docstring)."""
    ts = 0.01
    for n in (200, 2000):
        T = n * ts
        w = estimator_weights(n, ts, order=2)
        s = ts * np.arange(n + 1)
        y_kernel = 30 / T**5 * (12 * (s - T / 2) ** 2 - T**2)
        mid = s[:-1] + ts / 2
        u_kernel = -30 / T**5 * mid**2 * (T - mid) ** 2
        # per unit of time: the weights are the kernel times the sample's (interval's) length, up
        # to O(1/N) (measured: 6/N for y, from 1/P against 1/N^5, and 1/N for u)
        assert np.abs(w.y_weights / ts - y_kernel).max() <= 6.5 / n * np.abs(y_kernel).max()
        assert np.abs(w.u_weights / ts - u_kernel).max() <= 1.1 / n * np.abs(u_kernel).max()


@pytest.mark.parametrize("n", [3, 10, 57, 400, 3000])
def test_weights_keep_their_exact_moments(n):
    ts = 0.01
    T = n * ts
    w = estimator_weights(n, ts, order=2)
    tau = ts * np.arange(n + 1)
    for weights, moments in ((w.y_weights, (0.0, 0.0, 1.0)), (w.ydot_y_weights, (0.0, 1.0, T))):
        for basis, want in zip((np.ones(n + 1), tau, tau**2 / 2), moments):
            scale = np.abs(weights) @ np.abs(basis)
            assert abs(weights @ basis - want) <= 1e-12 * scale
    # constant input at rest: F = -alpha u and dy/dt = 0
    assert w.u_weights.sum() == pytest.approx(-1.0, abs=1e-12)
    assert abs(w.ydot_u_weights.sum()) <= 1e-12 * np.abs(w.ydot_u_weights).sum()


def test_weights_are_cached_read_only_and_handed_out_as_copies():
    from mfpc_casadi.model_free.estimation import _weights2

    a = _weights2(12, 0.1)
    assert a is _weights2(12, 0.1)
    assert not any(x.flags.writeable for x in a)
    w = estimator_weights(12, 0.1, order=2)
    w.y_weights[:] = 0.0
    assert estimator_weights(12, 0.1, order=2).y_weights.any()


# ----------------------------------------------------------------------- lag and noise gain
@pytest.mark.parametrize("n,ts", [(10, 0.1), (57, 0.02), (400, 0.005)])
def test_F_linear_in_time_is_estimated_exactly_at_the_window_middle(n, ts):
    rng = np.random.default_rng(n)
    F0, slope, alpha = 0.8, -1.3, 2.0
    T = n * ts
    u = rng.standard_normal(2 * n)
    y, v = zoh_solution(F0, alpha, u, ts, slope=slope)
    t = ts * np.arange(y.size)
    est = estimate_F_offline(y, u, alpha, ts, window=T, order=2)
    # exactly F(t_N - T/2): a lag of T/2
    np.testing.assert_allclose(est[n:], F0 + slope * (t[n:] - T / 2), rtol=0, atol=1e-9 * abs(slope) * t[-1])
    # the rate is off by exactly -(k Ts^2 / 6)(3 N^2 / 4 - (3 (N + 1)^2 - 7) / 20), about -k T^2 / 10
    _, ydot = run_online(AlgebraicEstimator(alpha, T, ts, order=2), y, u)
    bias = -(slope * ts**2 / 6) * (3 * n**2 / 4 - (3 * (n + 1) ** 2 - 7) / 20)
    np.testing.assert_allclose(np.array(ydot[n:]) - v[n:], bias, rtol=1e-7, atol=1e-9 * np.max(np.abs(v)))
    assert bias == pytest.approx(-slope * T**2 / 10, rel=3.0 / n)


def test_noise_gains_match_their_closed_forms_by_monte_carlo():
    rng = np.random.default_rng(12)
    n, ts, sigma = 30, 0.1, 0.1
    T = n * ts
    w = estimator_weights(n, ts, order=2)
    P = n * (n - 1) * (n + 1) * (n + 2) * (n + 3)
    std_F = sigma * math.sqrt(720 / (P * ts**4))
    std_rate = sigma / ts * math.sqrt(12 / (n * (n + 1) * (n + 2)) + 180 * n / ((n - 1) * (n + 1) * (n + 2) * (n + 3)))
    # the closed forms are the weights' norms ...
    assert sigma * np.linalg.norm(w.y_weights) == pytest.approx(std_F, rel=1e-12)
    assert sigma * np.linalg.norm(w.ydot_y_weights) == pytest.approx(std_rate, rel=1e-12)
    # ... and the estimates' spread over 20000 noisy windows (std of a std: 0.5 %; 3 % is 6 of them)
    noise = sigma * rng.standard_normal((20000, n + 1))
    assert np.std(noise @ w.y_weights) == pytest.approx(std_F, rel=0.03)
    assert np.std(noise @ w.ydot_y_weights) == pytest.approx(std_rate, rel=0.03)
    # white noise on the output only: the input weights do not enter
    assert np.std(estimate_F_offline(sigma * rng.standard_normal(20001), np.zeros(20000), 3.0, ts, window=T,
                             order=2)[n:]) == pytest.approx(std_F, rel=0.05)


def test_noise_gains_tend_to_720_ts_over_t5_and_192_ts_over_t3():
    for n, ts in ((400, 0.01), (4000, 0.001)):
        T = n * ts
        w = estimator_weights(n, ts, order=2)
        # the exact gains fall short of the asymptotes by about 2.5 / N (both: 1 - 5/N and
        # 1 - 4.9/N under the square root)
        assert np.linalg.norm(w.y_weights) == pytest.approx(math.sqrt(720 * ts / T**5) * (1 - 2.5 / n), rel=0.3 / n)
        assert np.linalg.norm(w.ydot_y_weights) == pytest.approx(math.sqrt(192 * ts / T**3) * (1 - 2.44 / n),
                                                                 rel=0.3 / n)


def test_averaged_second_differences_are_77_times_noisier_at_N_100():
    n, ts = 100, 0.1
    # mean of the N - 1 second differences over the window, as FIR weights on y
    second = np.zeros(n + 1)
    for j in range(1, n):
        second[j - 1:j + 2] += np.array([1.0, -2.0, 1.0]) / ((n - 1) * ts**2)
    np.testing.assert_allclose(second[[0, 1, n - 1, n]] * (n - 1) * ts**2, [1, -1, -1, 1], atol=1e-12)
    assert np.abs(second[2:n - 1]).max() < 1e-10  # it telescopes to the four end samples
    ratio = np.linalg.norm(second) / np.linalg.norm(estimator_weights(n, ts, order=2).y_weights)
    P = n * (n - 1) * (n + 1) * (n + 2) * (n + 3)
    assert ratio == pytest.approx(2 / (n - 1) / math.sqrt(720 / P), rel=1e-12)
    assert ratio == pytest.approx(77.2, abs=0.05)


# ------------------------------------------------------------------------------ start-ups
def test_steady_startup_is_at_rest_and_then_an_explicit_history():
    rng = np.random.default_rng(3)
    n, ts, alpha = 8, 0.1, -2.5
    y = 0.659 + 0.01 * rng.standard_normal(40)
    u = 0.1 + 0.01 * rng.standard_normal(40)
    steady = AlgebraicEstimator(alpha, n * ts, ts, startup="steady", order=2)
    history = AlgebraicEstimator(alpha, n * ts, ts, startup="history", history=([y[0]] * (n + 1), [u[0]] * n),
                                 order=2)
    assert steady.last is None and steady.last_ydot is None
    first = steady.update(y[0], u[0])
    assert first == pytest.approx(-alpha * u[0], rel=1e-12)
    assert abs(steady.last_ydot) <= 1e-12 * abs(y[0]) / ts
    assert (history.last, history.last_ydot) == (first, steady.last_ydot)
    for k in range(1, y.size):
        assert steady.update(y[k], u[k]) == history.update(y[k], u[k])
        assert steady.last_ydot == history.last_ydot
    steady.reset()
    assert steady.last is None and steady.last_ydot is None


def test_history_startup_estimates_at_once_from_an_exact_past():
    rng = np.random.default_rng(4)
    n, ts, alpha, F = 12, 0.05, 3.0, -0.4
    u = rng.standard_normal(n + 10)
    y, v = zoh_solution(F, alpha, u, ts)
    est = AlgebraicEstimator(alpha, n * ts, ts, startup="history", history=(y[:n + 1], u[:n]), order=2)
    assert est.last == pytest.approx(F, rel=1e-9) and est.last_ydot == pytest.approx(v[n], rel=1e-9)
    for k in range(n + 1, y.size):
        assert est.update(y[k], u[k - 1]) == pytest.approx(F, rel=1e-9)
        assert est.last_ydot == pytest.approx(v[k], rel=1e-9)


# ------------------------------------------------------------------------- missing samples
def test_missing_samples_follow_the_model_and_keep_the_estimates_exact():
    rng = np.random.default_rng(5)
    n, ts, alpha, F = 10, 0.1, -1.5, 0.9
    u = rng.standard_normal(60)
    y, v = zoh_solution(F, alpha, u, ts)
    holed = y.copy()
    holed[[20, 21, 22, 35, 49]] = np.nan  # three in a row: the rate must move on with the model
    est = AlgebraicEstimator(alpha, n * ts, ts, order=2)
    F_on, ydot_on = run_online(est, holed, u)
    assert est.missing_samples == 5
    # with a constant F the prediction is the exact sample, so nothing is lost
    np.testing.assert_allclose(F_on[n:], F, rtol=1e-9)
    np.testing.assert_allclose(ydot_on[n:], v[n:], rtol=0, atol=1e-9 * np.max(np.abs(v)))
    # the predictions themselves: ultra_local_prediction with the rate, the exact ZOH step
    assert ultra_local_prediction(y[19], F, alpha, u[19], ts, ydot=v[19]) == pytest.approx(y[20], rel=1e-12)


def test_a_missing_sample_keeps_the_estimate_and_returns_it():
    n, ts, alpha = 5, 0.1, 2.0
    u = np.full(20, 0.25)
    y, _ = zoh_solution(0.5, alpha, u, ts)
    est = AlgebraicEstimator(alpha, n * ts, ts, order=2)
    for k in range(10):
        est.update(y[k], u[k - 1] if k else None)
    F_before, rate_before = est.last, est.last_ydot
    assert est.update(np.nan, u[9]) == F_before
    # the rate moved on by Ts (F + alpha u) along the model
    assert est.last_ydot == rate_before + ts * (F_before + alpha * u[9])


def test_before_any_estimate_a_missing_sample_repeats_the_previous_one():
    rng = np.random.default_rng(6)
    n, ts, alpha = 4, 0.1, 1.0
    y, u = rng.standard_normal(12), rng.standard_normal(11)
    holed = y.copy()
    holed[2] = np.nan
    F_on, _ = run_online(AlgebraicEstimator(alpha, n * ts, ts, order=2), holed, u)
    repeated = y.copy()
    repeated[2] = y[1]
    np.testing.assert_allclose(F_on[n:], estimate_F_offline(repeated, u, alpha, ts, window=n * ts, order=2)[n:],
                               rtol=1e-12, atol=1e-12)


# ------------------------------------------------------------------------------- the batch
@pytest.mark.parametrize("startup", ["wait", "steady"])
def test_batch_rows_behave_exactly_as_scalar_estimators(startup):
    rng = np.random.default_rng(7)
    n, ts, B, K = 6, 0.1, 4, 40
    alphas = [-2.0, 0.5, 3.0, 1.0]
    y = rng.standard_normal((K, B))
    u = rng.standard_normal((K, B))
    y[0, 1] = np.nan           # a missing first sample (a "steady" start-up then waits)
    y[[3, 4], 2] = np.nan      # before an estimate
    y[[15, 16, 17], 0] = np.nan  # consecutive, after the estimates start
    y[25, :] = np.nan          # all rows at once
    scalars = [AlgebraicEstimator(a, n * ts, ts, startup=startup, order=2) for a in alphas]
    batch = BatchAlgebraicEstimator([AlgebraicEstimator(a, n * ts, ts, startup=startup, order=2) for a in alphas])
    assert batch.order == 2
    for k in range(K):
        got = batch.update(y[k], u[k]).copy()
        for b, est in enumerate(scalars):
            F = est.update(y[k, b], u[k, b])
            want_F = np.nan if F is None else F
            want_rate = np.nan if est.last_ydot is None else est.last_ydot
            np.testing.assert_allclose(got[b], want_F, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(batch.last_ydot[b], want_rate, rtol=1e-12, atol=1e-12)
            assert batch.has_estimate[b] == (F is not None)
    np.testing.assert_array_equal(batch.missing_samples, [e.missing_samples for e in scalars])
    assert not batch.failures
    # keep() carries the rates along
    batch.keep(np.array([True, False, True, False]))
    np.testing.assert_array_equal(batch.last_ydot, [scalars[0].last_ydot, scalars[2].last_ydot])


def test_batch_takes_estimators_in_any_state_and_of_one_order():
    rng = np.random.default_rng(8)
    n, ts = 5, 0.2
    y, u = rng.standard_normal(20), rng.standard_normal(20)
    warm = AlgebraicEstimator(1.5, n * ts, ts, order=2)
    for k in range(9):
        warm.update(y[k], u[k])
    twin = AlgebraicEstimator(1.5, n * ts, ts, order=2)
    for k in range(9):
        twin.update(y[k], u[k])
    batch = BatchAlgebraicEstimator([warm])
    assert batch.last_ydot[0] == twin.last_ydot
    for k in range(9, 20):
        batch.update(np.array([y[k]]), np.array([u[k]]))
        twin.update(y[k], u[k])
        np.testing.assert_allclose(batch.last_ydot[0], twin.last_ydot, rtol=1e-12)
    with pytest.raises(EstimatorError, match="share their order"):
        BatchAlgebraicEstimator([AlgebraicEstimator(1.0, 1.0, 0.1), AlgebraicEstimator(1.0, 1.0, 0.1, order=2)])
    order1 = BatchAlgebraicEstimator([AlgebraicEstimator(1.0, 1.0, 0.1)])
    assert order1.order == 1 and np.isnan(order1.last_ydot).all()


# ------------------------------------------------------------------------ order 1 unchanged
def test_order_1_weights_are_the_order_1_formula():
    for n, ts in ((2, 0.1), (10, 0.1), (57, 0.01)):
        T = n * ts
        s = ts * np.arange(n + 1)
        wy = ts * (T - 2 * s)
        wy[0], wy[-1] = T * ts / 2 - ts**2 / 3, -T * ts / 2 + ts**2 / 3
        wu = T * (s[1:] ** 2 - s[:-1] ** 2) / 2 - (s[1:] ** 3 - s[:-1] ** 3) / 3
        w = estimator_weights(n, ts)
        np.testing.assert_array_equal(w.y_weights, -6.0 / T**3 * wy)
        np.testing.assert_array_equal(w.u_weights, -6.0 / T**3 * wu)
        assert (w.order, w.ydot_y_weights, w.ydot_u_weights) == (1, None, None)
        np.testing.assert_array_equal(estimator_weights(n, ts, order=1).u_weights, w.u_weights)
    est = AlgebraicEstimator(2.0, 0.5, 0.1)
    assert est.order == 1 and est.last_ydot is None
    est.update(0.0, None)
    for k in range(1, 8):
        est.update(0.1 * k, 0.0)
    assert est.last_ydot is None
    assert ultra_local_prediction(1.0, 0.5, 2.0, 0.25, 0.1) == 1.0 + 0.1 * (0.5 + 2.0 * 0.25)


# ------------------------------------------------------------------------------ bad inputs
def re_repr(value):
    return re.escape(repr(value))


@pytest.mark.parametrize("order", [3, 0, True, 1.0, 2.0, "2", None])
def test_order_must_be_the_int_1_or_2(order):
    with pytest.raises(EstimatorError, match=rf"order must be 1 or 2, got {re_repr(order)}"):
        estimator_weights(10, 0.1, order=order)
    with pytest.raises(EstimatorError, match="order must be 1 or 2"):
        AlgebraicEstimator(1.0, 1.0, 0.1, order=order)
    with pytest.raises(EstimatorError, match="order must be 1 or 2"):
        estimate_F_offline(np.zeros(11), np.zeros(10), 1.0, 0.1, order=order)


def test_order_2_settings_errors_name_the_fix():
    with pytest.raises(EstimatorError, match="order-2 estimator needs at least 3 sample intervals.*got 2"):
        estimator_weights(2, 0.1, order=2)
    with pytest.raises(EstimatorError, match=r"window 0.2 spans 2 sample intervals .*at least 3"):
        AlgebraicEstimator(1.0, 0.2, 0.1, order=2)
    with pytest.raises(EstimatorError, match="rule 'trapezoid' is for order 1 only"):
        estimator_weights(10, 0.1, rule="trapezoid", order=2)
    with pytest.raises(EstimatorError, match="rule 'trapezoid' is for order 1 only"):
        estimate_F_offline(np.zeros(11), np.zeros(10), 1.0, 0.1, rule="trapezoid", order=2)
    with pytest.raises(EstimatorError, match="at least 3"):
        estimate_F_offline(np.zeros(3), np.zeros(2), 1.0, 0.1, order=2)
    with pytest.raises(EstimatorError, match="history needs 6 outputs and 5 inputs"):
        AlgebraicEstimator(1.0, 0.5, 0.1, startup="history", history=([0.0] * 5, [0.0] * 5), order=2)
    with pytest.raises(EstimatorError, match="outside double precision"):
        estimator_weights(10, 1e-200, order=2)
