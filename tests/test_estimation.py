"""The algebraic estimator against synthetic signals with a known F."""

import numpy as np
import pytest

import mfpc_casadi as mc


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
    est = mc.estimate_F(y, u, alpha, ts, window=n * ts)
    assert np.all(np.isnan(est[:n]))
    np.testing.assert_allclose(est[n:], F, rtol=1e-9)
    online = mc.AlgebraicEstimator(alpha, window=n * ts, sample_time=ts)
    got = [online.update(y[k], u[k - 1] if k else None) for k in range(y.size)]
    assert all(g is None for g in got[:n])
    np.testing.assert_allclose(got[n:], F, rtol=1e-9)


def test_y_weights_sum_to_zero_and_u_weights_are_exact_integrals():
    w = mc.estimator_weights(8, 0.25)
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
        assert mc.estimate_F(y, u, alpha, ts) == pytest.approx(F, rel=1e-12)
        errors.append(mc.estimate_F(y, u, alpha, ts, rule="trapezoid") - F)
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
    est = mc.estimate_F(y, u, alpha, ts, window=T)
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
    with pytest.raises(mc.EstimatorError, match=match):
        mc.AlgebraicEstimator(**kwargs)


def test_online_ring_buffer_matches_the_batch_filter_on_long_random_data():
    rng = np.random.default_rng(3)
    ts, n, alpha = 0.1, 7, -0.3
    y = rng.standard_normal(301)
    u = rng.standard_normal(300)
    batch = mc.estimate_F(y, u, alpha, ts, window=n * ts)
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
    est = mc.estimate_F(y, np.zeros(20000), 1.0, ts, window=T)[n:]
    assert np.std(est) == pytest.approx(sigma * np.sqrt(12 * ts / T**3), rel=0.1)


def test_nan_in_a_history_startup_and_a_nan_input_is_an_error():
    est = mc.AlgebraicEstimator(1.0, window=0.3, sample_time=0.1, startup="history", history=([1.0] * 4, [0.0] * 3))
    assert est.update(np.nan, 0.0) == pytest.approx(0.0, abs=1e-15)
    assert est.missing_samples == 1
    with pytest.raises(mc.EstimatorError, match="u_prev"):
        est.update(1.0, np.nan)
    steady = mc.AlgebraicEstimator(1.0, window=0.3, sample_time=0.1, startup="steady")
    with pytest.raises(mc.EstimatorError, match="startup='steady' needs u_prev.*got None"):
        steady.update(1.0, None)
