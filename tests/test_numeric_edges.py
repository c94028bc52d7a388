"""Extreme values in the estimator and the closed-form MFPC are clear errors naming the value,
not ZeroDivisionError, OverflowError or inf/NaN results; normal values are
unchanged, to the last bit."""

import math
import re
import warnings

import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi.model_free.estimation import window_intervals
from mfpc_casadi.model_free.optimal import decay_shape


def re_repr(value):
    return re.escape(repr(value))


@pytest.fixture(autouse=True)
def numpy_warnings_are_errors():
    # an overflow must be reported by the library, not as a RuntimeWarning on the way to inf
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        yield


# ---------------------------------------------------------------------- estimator weights
@pytest.mark.parametrize("ts", [1e-200, 1e-120, 1e120, 1e200])
@pytest.mark.parametrize("rule", ["exact", "trapezoid"])
def test_sample_time_beyond_double_precision_is_an_error(ts, rule):
    with pytest.raises(mc.model_free.EstimatorError, match=rf"sample_time {re_repr(ts)} with 10 intervals.*another unit"):
        mc.model_free.estimator_weights(10, ts, rule)


def test_a_window_whose_cube_is_subnormal_is_an_error():
    # T**3 = 8e-309 is subnormal: -6 / T**3 overflows
    with pytest.raises(mc.model_free.EstimatorError, match="sample_time 1e-103 with 2 intervals"):
        mc.model_free.estimator_weights(2, 1e-103)


@pytest.mark.parametrize("ts", [1e-100, 1e100])
def test_large_and_small_sample_times_within_range_are_still_exact(ts):
    w = mc.model_free.estimator_weights(10, ts)
    assert w.u_weights.sum() == pytest.approx(-1.0, abs=1e-14)
    assert np.all(np.isfinite(w.y_weights))
    # dy/dt = F + alpha u with constant F and u: exact
    u = np.full(10, 0.5)
    y = ts * (1.0 + (2.0 + 3.0 * 0.5) * np.arange(11))  # y of the order of ts: no rounding away
    assert float(w.y_weights @ y + 3.0 * (w.u_weights @ u)) == pytest.approx(2.0, rel=1e-12)


@pytest.mark.parametrize("n", [2.9, True, False, math.nan, math.inf, "3", None, 3.5])
def test_interval_count_must_be_a_whole_number(n):
    with pytest.raises(mc.model_free.EstimatorError, match=rf"n_intervals must be a whole number.*got {re_repr(n)}"):
        mc.model_free.estimator_weights(n, 0.1)


@pytest.mark.parametrize("n", [3.0, np.int64(3), np.float64(3.0)])
def test_an_integral_float_or_numpy_integer_is_accepted(n):
    w, ref = mc.model_free.estimator_weights(n, 0.1), mc.model_free.estimator_weights(3, 0.1)
    np.testing.assert_array_equal(w.y_weights, ref.y_weights)
    np.testing.assert_array_equal(w.u_weights, ref.u_weights)


def reference_weights(n, ts, rule):
    """The formula as it was before the checks (bit-for-bit reference)."""
    T = n * ts
    s = np.arange(n + 1) * ts
    scale = -6.0 / T**3
    if rule == "exact":
        wy = ts * (T - 2.0 * s)
        wy[0] = T * ts / 2 - ts**2 / 3
        wy[-1] = -T * ts / 2 + ts**2 / 3
        a, b = s[:-1], s[1:]
        wu = T * (b**2 - a**2) / 2 - (b**3 - a**3) / 3
    else:
        c = np.full(n + 1, ts)
        c[0] = c[-1] = ts / 2
        wy = c * (T - 2.0 * s)
        wu = ts * s[:-1] * (T - s[:-1])
    return scale * wy, scale * wu


@pytest.mark.parametrize("n,ts", [(2, 0.1), (10, 0.1), (30, 0.01), (7, 3.3), (1000, 1e-3), (10, 1e-100)])
@pytest.mark.parametrize("rule", ["exact", "trapezoid"])
def test_normal_weights_are_unchanged(n, ts, rule):
    w = mc.model_free.estimator_weights(n, ts, rule)
    wy, wu = reference_weights(n, ts, rule)
    np.testing.assert_array_equal(w.y_weights, wy)
    np.testing.assert_array_equal(w.u_weights, wu)


# ---------------------------------------------------------------------- windows and estimators
@pytest.mark.parametrize("window,ts", [(1e300, 1e-300), (1.0, 5e-324), (1e20, 1.0)])
def test_window_of_too_many_intervals_is_an_error(window, ts):
    with pytest.raises(mc.model_free.EstimatorError, match=rf"window {re_repr(window)} / sample_time {re_repr(ts)}.*shorter window"):
        window_intervals(window, ts)


@pytest.mark.parametrize("ts", [1e-200, 1e120])
def test_algebraic_estimator_with_an_extreme_sample_time_is_an_error(ts):
    with pytest.raises(mc.model_free.EstimatorError, match=rf"sample_time {re_repr(ts)}"):
        mc.AlgebraicEstimator(alpha=1.0, window=10 * ts, sample_time=ts)


def test_algebraic_estimator_with_a_tiny_alpha_is_still_exact():
    est = mc.AlgebraicEstimator(alpha=1e-300, window=0.5, sample_time=0.1)
    y, F = 0.0, 1.0
    for _ in range(8):
        F_est = est.update(y, 0.25)
        y += 0.1 * (F + 1e-300 * 0.25)
    assert F_est == pytest.approx(1.0, rel=1e-12)


def test_algebraic_estimator_overflow_is_an_error():
    est = mc.AlgebraicEstimator(alpha=1e300, window=0.3, sample_time=0.1)
    for k in range(3):
        assert est.update(float(k), 1e300) is None
    with pytest.raises(mc.model_free.EstimatorError, match=r"not finite for finite data \(alpha 1e\+300.*largest \|u\| 1e\+300"):
        est.update(3.0, 1e300)


def test_estimate_F_with_an_extreme_sample_time_is_an_error():
    y, u = np.arange(11.0), np.ones(10)
    with pytest.raises(mc.model_free.EstimatorError, match="sample_time 1e-200"):
        mc.model_free.estimate_F_offline(y, u, alpha=1.0, sample_time=1e-200)
    with pytest.raises(mc.model_free.EstimatorError, match="sample_time 1e-200"):
        mc.model_free.estimate_F_offline(y, u, alpha=1.0, sample_time=1e-200, window=1e-199)


def test_estimate_F_overflow_and_nan_data_are_errors():
    y, u = np.arange(11.0), np.full(10, 1e300)
    with pytest.raises(mc.model_free.EstimatorError, match="alpha 1e\\+300"):
        mc.model_free.estimate_F_offline(y, u, alpha=1e300, sample_time=0.1)
    with pytest.raises(mc.model_free.EstimatorError, match="alpha 1e\\+300"):
        mc.model_free.estimate_F_offline(y, u, alpha=1e300, sample_time=0.1, window=0.5)
    # one NaN used to turn the whole-record estimate into NaN, silently
    y_nan = np.r_[np.arange(4.0), np.nan, np.arange(6.0)]
    with pytest.raises(mc.model_free.EstimatorError, match=r"1 sample\(s\) of y are not: y\[4\] = nan.*AlgebraicEstimator"):
        mc.model_free.estimate_F_offline(y_nan, np.ones(10), alpha=1.0, sample_time=0.1)
    with pytest.raises(mc.model_free.EstimatorError, match=r"y\[4\] = nan"):
        mc.model_free.estimate_F_offline(y_nan, np.ones(10), alpha=1.0, sample_time=0.1, window=0.5)
    with pytest.raises(mc.model_free.EstimatorError, match=r"of u are not: u\[2\] = inf"):
        mc.model_free.estimate_F_offline(np.arange(11.0), np.r_[1.0, 1.0, np.inf, np.ones(7)], alpha=1.0, sample_time=0.1)


# ---------------------------------------------------------------------- closed form
@pytest.mark.parametrize("horizon", [1e-310, 1e-320])
def test_horizon_too_short_for_a_finite_gain_is_an_error(horizon):
    with pytest.raises(mc.model_free.OptimalControlError, match=rf"horizon {re_repr(horizon)} is too short.*longer horizon"):
        mc.model_free.mfpc_gain(1.0, horizon)
    with pytest.raises(mc.model_free.OptimalControlError, match=rf"horizon {re_repr(horizon)} is too short"):
        mc.mfpc_closed_form(1.0, 0.0, 0.5, 1.0, horizon)


@pytest.mark.parametrize("alpha,q,r", [(1.0, 1e300, 1e-300), (1e300, 1e300, 1.0), (1e200, 1e250, 1e-250)])
def test_lambda_overflow_is_an_error(alpha, q, r):
    match = rf"lambda = \|alpha\| sqrt\(q / r\) overflows for alpha {re_repr(alpha)}, q {re_repr(q)}, r {re_repr(r)}"
    with pytest.raises(mc.model_free.OptimalControlError, match=match):
        mc.model_free.mfpc_gain(alpha, 1.0, q, r)
    with pytest.raises(mc.model_free.OptimalControlError, match=match):
        mc.mfpc_closed_form(1.0, 0.0, 0.5, alpha, 1.0, q, r)


def test_lambda_underflow_with_an_infinite_horizon_names_it():
    with pytest.raises(mc.model_free.OptimalControlError, match=r"underflows to 0 for alpha 1.0, q 1e-300, r 1e\+300"):
        mc.model_free.mfpc_gain(1.0, math.inf, q=1e-300, r=1e300)
    # with a finite horizon it is the lambda H -> 0 limit K = 1/H
    assert mc.model_free.mfpc_gain(1.0, 2.0, q=1e-300, r=1e300) == 0.5


def test_optimal_input_beyond_double_precision_is_an_error():
    with pytest.raises(mc.model_free.OptimalControlError, match=r"optimal input is not finite.*alpha 1e-300"):
        mc.mfpc_closed_form(1.0, 0.0, 1e9, 1e-300, 1.0)
    with pytest.raises(mc.model_free.OptimalControlError, match=r"optimal input is not finite.*alpha 5e-324"):
        mc.mfpc_closed_form(1.0, 0.0, 0.5, 5e-324, 1.0)
    with pytest.raises(mc.model_free.OptimalControlError, match=r"y0 - setpoint = 1e\+308 - -1e\+308 overflows"):
        mc.mfpc_closed_form(1e308, -1e308, 0.0, 1.0, 1.0)


def test_extreme_but_representable_problems_stay_finite():
    sol = mc.mfpc_closed_form(1.0, 0.0, 0.5, 1e-300, 1.0)  # huge, finite inputs
    assert sol.u0 == pytest.approx(-1.5e300, rel=1e-12)
    sol = mc.mfpc_closed_form(1.0, 0.0, 0.5, 1.0, 1e-300)  # K = 1/H
    assert sol.gain == pytest.approx(1e300, rel=1e-12)
    sol = mc.mfpc_closed_form(1.0, 0.0, 0.5, 1.0, 1e300)   # lambda H = 1e300
    t = np.array([0.0, 1.0, 10.0, 1e300])
    np.testing.assert_allclose(sol.y(t), np.exp(-t), rtol=1e-15, atol=0)
    # lambda H overflows (1e300 * 1e300): the decaying exponential, finite and without a warning
    sol = mc.mfpc_closed_form(1.0, 0.0, 0.0, 1e150, 1e300, q=1e300)
    assert sol.gain == pytest.approx(1e300, rel=1e-15) and sol.y(0.0) == 1.0 and sol.y(1e-300) == pytest.approx(math.exp(-1.0), rel=1e-15)
    assert np.all(np.isfinite(sol.ydot(np.array([0.0, 1.0, 1e300]))))


@pytest.mark.parametrize("lam,horizon,match", [
    (-1.0, 1.0, "lam must be finite and >= 0, got -1.0"),
    (math.nan, 1.0, "lam must be finite"),
    (math.inf, 1.0, "lam must be finite"),
    (1.0, -1.0, "horizon must be positive.*got -1.0"),
    (1.0, 0.0, "horizon must be positive"),
    (1.0, math.nan, "horizon must be positive"),
    (0.0, math.inf, "infinite horizon needs lam > 0"),
    (1.0, 1e-320, r"lam 1.0 and horizon 1e-320 has a non-finite slope"),
    (1e290, 1e-310, r"lam 1e\+290 and horizon 1e-310 has a non-finite slope"),  # slope ~ 1/H
])
def test_decay_shape_rejects_unusable_arguments(lam, horizon, match):
    with pytest.raises(mc.model_free.OptimalControlError, match=match):
        decay_shape(lam, horizon)


@pytest.mark.parametrize("lam,horizon", [(1.0, 1e-8), (1.0, 0.5), (2.0, 1.0), (1.0, 500.0), (3.0, 1e5), (1e-120, 1.0)])
def test_decay_shape_values_are_unchanged(lam, horizon):
    s, ds = decay_shape(lam, horizon)
    t = np.linspace(0, horizon, 101)
    x = lam * horizon
    if x < 1e-100:
        ref, dref = (horizon - t) / horizon, np.full_like(t, -1.0 / horizon)
    elif x < 1.0:
        ref = np.sinh(lam * (horizon - t)) / math.sinh(x)
        dref = -lam * np.cosh(lam * (horizon - t)) / math.sinh(x)
    else:
        denom = -math.expm1(-2.0 * x)
        ref = (np.exp(-lam * t) - np.exp(-lam * (2 * horizon - t))) / denom
        dref = -lam * (np.exp(-lam * t) + np.exp(-lam * (2 * horizon - t))) / denom
    np.testing.assert_array_equal(s(t), ref)
    np.testing.assert_array_equal(ds(t), dref)
