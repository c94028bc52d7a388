"""The sampled-data stability check against closed-loop simulations of the controllers, and for
order-2 (iPD) loops against step-by-step simulations and closed forms.
"""

import math
import warnings

import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi.model_free.estimation import AlgebraicEstimator, EstimatorError
from mfpc_casadi.model_free.stability import (LoopStability, StabilityError, check_loop, closed_loop_matrix,
                                              settling_time, spectral_radius, stable_gain_region)
from mfpc_casadi.plants import cstr_true_alpha
from mfpc_casadi.reproduce.experiments import get


def ultra_local_plant(alpha_true):
    return mc.Plant(name="ultra_local", states=["y"], inputs=["u"], params={"F": 0.5, "a": alpha_true},
                    ode=lambda x, u, p: {"y": p.F + p.a * u.u})


def simulated_growth(alpha_true, gain, ts=0.1, control_period=0.5, window=0.5, periods=60):
    """max |y - y_sp| over the last 10 control periods / over the first 10 after start-up."""
    sc = mc.Scenario(duration=periods * control_period, sample_time=ts, control_period=control_period,
                     x0={"y": 0.0}, u0={"u": 0.0}, setpoints={"y": 1.0},
                     disturbances=[mc.ParameterStep("F", 5 * control_period, -0.3)])
    ip = mc.IntelligentP([mc.IPLoop("y", "u", alpha=1.0, gain=gain, window=window)], check_stability=False)
    res = mc.simulate(ultra_local_plant(alpha_true), ip, sc)
    if res.status != "ok":
        return math.inf
    e = np.abs(res.errors[:, 0])
    m = int(round(control_period / ts))
    return np.max(e[-10 * m:]) / np.max(e[5 * m:15 * m])


@pytest.mark.parametrize("ratio", [1.0, 1.6])
@pytest.mark.parametrize("k_delta", [0.2, 0.6, 1.0, 1.5, 1.9, 2.1, 2.5, 4.0])
def test_prediction_agrees_with_simulation_on_a_grid_of_k_delta(ratio, k_delta):
    period = 0.5
    gain = k_delta / period
    rho = mc.model_free.spectral_radius(alpha=1.0, gain=gain, window=0.5, sample_time=0.1, control_period=period, alpha_true=ratio)
    if abs(rho - 1) < 0.05:
        pytest.skip(f"spectral radius {rho:.3f} too close to 1 to tell in 60 periods")
    growth = simulated_growth(ratio, gain, control_period=period)
    if rho < 1:
        assert growth < 0.5, (rho, growth)
    else:
        assert growth > 2.0, (rho, growth)


def test_exact_alpha_gives_the_textbook_limit_k_delta_below_two():
    for period in (0.1, 0.5, 1.0):
        lo, hi = mc.model_free.stable_gain_range(alpha=-5.0, window=1.0, sample_time=0.1, control_period=period)
        assert hi * period == pytest.approx(2.0, rel=1e-5)
    # and 1 - K Delta is an eigenvalue of the period map
    phi = mc.model_free.closed_loop_matrix(alpha=2.0, gain=1.2, window=0.5, sample_time=0.1, control_period=0.5)
    assert np.min(np.abs(np.linalg.eigvals(phi) - (1 - 1.2 * 0.5))) < 1e-9


def test_gain_uncertainty_shrinks_the_stable_range():
    exact = mc.model_free.stable_gain_range(-5.0, 1.0, 0.1, 1.0)
    true = mc.model_free.stable_gain_range(-5.0, 1.0, 0.1, 1.0, alpha_true=cstr_true_alpha()["h"])
    assert true[1] < 0.6 * exact[1]
    # wrong sign of alpha: no stable gain at all
    assert mc.model_free.stable_gain_range(-5.0, 1.0, 0.1, 1.0, alpha_true=5.0) is None


def test_feedback_update_is_stable_where_hold_is_not():
    kw = dict(alpha=-5.0, gain=5.0, window=1.0, sample_time=0.1, control_period=1.0, alpha_true=-6.637)
    assert mc.model_free.spectral_radius(**kw, update="hold") > 1
    assert mc.model_free.spectral_radius(**kw, update="feedback") < 1


def test_the_stability_functions_take_control_period_and_update_by_name():
    kw = dict(alpha=-5.0, window=1.0, sample_time=0.1, control_period=1.0)
    assert mc.model_free.stable_gain_range(**kw, update="feedback")[1] > mc.model_free.stable_gain_range(**kw, update="hold")[1]
    play = mc.model_free.spectral_radius(**kw, gain=0.0, update="play", horizon=5.0, q=0.01)
    verdict = mc.check_loop("h<-F", gain=0.0, update="play", horizon=5.0, q=0.01, **kw)
    assert verdict.radius == play and verdict.stable
    # the retired names are gone (no aliases)
    with pytest.raises(TypeError, match="'hold'"):
        mc.model_free.spectral_radius(alpha=-5.0, gain=1.0, window=1.0, sample_time=0.1, hold=1.0)
    with pytest.raises(TypeError, match="'mode'"):
        mc.model_free.spectral_radius(gain=1.0, mode="hold", **kw)


def _verdicts(name):
    _, ctrl, sc = get(name).build()
    return {v.loop: v for v in ctrl.stability(sc.sample_time, sc.control_period, alpha_true=cstr_true_alpha())}


def test_predicts_divergence_of_the_paper_literal_settings_and_stability_of_cstr_mfpc():
    literal = _verdicts("cstr-mfpc-paper-literal")
    assert not literal["h<-F"].stable and literal["h<-F"].radius > 4
    with pytest.warns(mc.model_free.UnstableLoopWarning, match="h<-F"):
        res = get("cstr-mfpc-paper-literal").run()
    assert res.status.startswith("diverged")
    tuned = _verdicts("cstr-mfpc")
    assert all(v.stable for v in tuned.values())
    assert tuned["h<-F"].radius < 0.7


def test_bad_settings_are_clear_errors():
    with pytest.raises(mc.model_free.StabilityError, match="unknown update 'sometimes'"):
        mc.model_free.spectral_radius(1.0, 1.0, 0.5, 0.1, 0.5, update="sometimes")
    with pytest.raises(mc.model_free.StabilityError, match="control_period 0.25 is not a whole multiple of sample_time 0.1"):
        mc.model_free.spectral_radius(1.0, 1.0, 0.5, 0.1, 0.25)
    with pytest.raises(mc.model_free.StabilityError, match="horizon"):
        mc.model_free.spectral_radius(1.0, 1.0, 0.5, 0.1, 0.5, update="play")
    with pytest.raises(mc.model_free.StabilityError, match="alpha must be finite and non-zero, got 0.0"):
        mc.model_free.spectral_radius(0.0, 1.0, 0.5, 0.1, 0.5)
    with pytest.raises(mc.model_free.StabilityError, match="use update 'hold' or 'feedback'"):
        mc.model_free.stable_gain_range(1.0, 0.5, 0.1, 0.5, update="play")
    with pytest.raises(mc.model_free.EstimatorError, match="whole multiple"):
        mc.model_free.spectral_radius(1.0, 1.0, 0.55, 0.1, 0.5)


@pytest.mark.parametrize("horizon", [0.2, 1.0, 5.0, 50.0, math.inf])
def test_paper_weights_make_the_level_loop_unstable_for_every_horizon(horizon):
    # q = r = 1: lambda = 5 /min, K = lambda coth(lambda H) >= 5, held 1 min
    loop = mc.MFPCLoop("h", "F", alpha=-5.0, horizon=horizon, window=1.0)
    assert loop.gain >= 5.0
    for alpha_true in (None, cstr_true_alpha()["h"]):
        assert mc.model_free.spectral_radius(-5.0, loop.gain, 1.0, 0.1, 1.0, alpha_true=alpha_true) > 3


def test_the_warning_uses_the_true_alpha_when_the_experiment_knows_it():
    from mfpc_casadi import plants

    # K_h = 0.5 coth(0.5) = 1.08 /min: stable with alpha_true = alpha (K Delta < 2), not with -6.64
    loops = [mc.MFPCLoop("c", "Tc", alpha=-0.05, horizon=1.0, window=1.0),
             mc.MFPCLoop("h", "F", alpha=-5.0, horizon=1.0, window=1.0, q=0.01)]
    sc = plants.cstr_scenario()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        mc.MFPC(loops).reset(_setup(sc))
    with pytest.warns(mc.model_free.UnstableLoopWarning, match="h<-F"):
        mc.MFPC(loops, alpha_true=cstr_true_alpha()).reset(_setup(sc))
    # and the run does not settle: the level oscillates with a growing amplitude
    res = mc.simulate(plants.cstr(), mc.MFPC(loops, check_stability=False), sc)
    h_err = np.abs(res.errors[:, res.output_names.index("h")])
    assert np.max(h_err[res.t > 40]) > np.max(h_err[(res.t > 10) & (res.t < 20)])


def _setup(sc):
    from mfpc_casadi import plants
    from mfpc_casadi.controllers.base import ControlSetup

    model = plants.cstr()
    return ControlSetup(model, sc.sample_time, sc.control_period, model.state_vector(sc.x0), model.input_vector(sc.u0),
                        *model.bounds_array("input"), lambda t: sc.setpoint_vector(model, np.atleast_1d(t)))


# ---------------------------------------------------------------- order 2

def simulate_ipd(z0, periods, alpha, alpha_true, kp, kd, n, ts, m, update, F=0.4, setpoint=1.3):
    """The loop step by step with the order-2 AlgebraicEstimator and the iPD law, in absolute
    variables (a constant F, a set-point); the deviation state [v_c, y - y_sp, u - u_eq] after
    each control period."""
    u_eq = -F / alpha_true
    v = z0[0]
    y_win = setpoint + z0[1:n + 2]
    u_win = u_eq + z0[n + 2:]
    est = AlgebraicEstimator(alpha, n * ts, ts, startup="history", history=(y_win, u_win), order=2)
    y, ys, us = y_win[-1], list(y_win), list(u_win)
    out = []
    for _ in range(periods):
        F_c, rate_c, e_c = est.last, est.last_ydot, y - setpoint
        for _ in range(m):
            if update == "hold":
                u = -(F_c + kp * e_c + kd * rate_c) / alpha
            else:  # F held from the control instant, the rate estimated at this sample
                u = -(F_c + kp * (y - setpoint) + kd * est.last_ydot) / alpha
            acc = F + alpha_true * u  # the exact zero-order-hold step of d2y/dt2 = F + alpha_true u
            y, v = y + ts * v + ts**2 / 2 * acc, v + ts * acc
            est.update(y, u)
            ys.append(y)
            us.append(u)
        out.append(np.concatenate([[v], np.array(ys[-(n + 1):]) - setpoint, np.array(us[-n:]) - u_eq]))
    return np.array(out)


def ideal_loop(kp, kd, d):
    """The sampled iPD with exact estimates: [e, v]+ = A [e, v], u = -(K_P e + K_D v)/alpha held over d."""
    return np.array([[1 - d**2 * kp / 2, d - d**2 * kd / 2], [-d * kp, 1 - d * kd]])


@pytest.mark.parametrize("update", ["hold", "feedback"])
@pytest.mark.parametrize("m,ratio", [(1, 1.0), (3, 1.0), (3, 1.7), (4, 0.6)])
def test_matrix_is_the_step_by_step_loop(update, m, ratio):
    rng = np.random.default_rng(m + int(10 * ratio))
    n, ts, alpha, kp, kd = 6, 0.1, -2.0, 1.5, 2.2
    phi = closed_loop_matrix(alpha, kp, n * ts, ts, m * ts, alpha_true=ratio * alpha, update=update,
                             order=2, derivative_gain=kd)
    assert phi.shape == (2 * n + 2, 2 * n + 2)
    z0 = rng.standard_normal(2 * n + 2)
    sim = simulate_ipd(z0, 8, alpha, ratio * alpha, kp, kd, n, ts, m, update)
    z = z0
    for p in range(8):
        z = phi @ z
        np.testing.assert_allclose(sim[p], z, rtol=0, atol=1e-9 * max(1.0, np.abs(z).max()))


@pytest.mark.parametrize("n", [3, 10, 25])
@pytest.mark.parametrize("m", [1, 4])
def test_with_the_exact_alpha_the_spectrum_is_the_ideal_sampled_ipd(n, m):
    """The estimator is exact on the loop's own data: its modes die (eigenvalue 0) and what is
    left is the ideal loop, per control period (hold) or per sample (feedback)."""
    ts, kp, kd = 0.05, 3.0, 1.5
    per_sample = np.linalg.matrix_power(ideal_loop(kp, kd, ts), m)
    for update, A in (("hold", ideal_loop(kp, kd, m * ts)), ("feedback", per_sample)):
        ev = np.linalg.eigvals(closed_loop_matrix(1.0, kp, n * ts, ts, m * ts, update=update, order=2,
                                                  derivative_gain=kd))
        ideal = np.linalg.eigvals(A)
        for lam in ideal:
            assert np.min(np.abs(ev - lam)) < 1e-9
        assert spectral_radius(1.0, kp, n * ts, ts, m * ts, update=update, order=2,
                               derivative_gain=kd) == pytest.approx(np.abs(ideal).max(), rel=1e-9)


def jury_region(kp, kd, d):
    """Stable region of the ideal sampled iPD (Jury on l^2 - (2 - d^2 K_P/2 - d K_D) l + 1 - d K_D + d^2 K_P/2)."""
    return (kp > 0) & (kd > kp * d / 2) & (kd < 2 / d)


def test_stable_region_is_jurys_and_tends_to_the_continuous_quadrant():
    kp = np.array([0.0, 0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0])
    kd = np.array([0.0, 0.05, 0.2, 0.7, 2.0, 6.0, 15.0, 45.0])
    fractions = []
    for d in (0.5, 0.05, 0.005):
        grid_p, grid_d = np.meshgrid(kp, kd, indexing="ij")
        want = jury_region(grid_p, grid_d, d)
        # keep off the region's edges, where a finite radius is 1 to rounding
        edge = (np.abs(grid_d - grid_p * d / 2) < 1e-3 * grid_d) | (np.abs(grid_d * d - 2) < 1e-3)
        assert not edge.any()
        for update, n in (("hold", 5), ("feedback", 12)):
            # feedback refreshes the law every sample: the per-sample region, whatever the period
            m = 1 if update == "hold" else 3
            got = stable_gain_region(2.0, n * d / m, d / m, d, kp, kd, update=update)
            assert got.shape == (kp.size, kd.size)
            np.testing.assert_array_equal(got, want if update == "hold" else jury_region(grid_p, grid_d, d / m))
        fractions.append(want[1:, 1:].mean())
        # K_P = 0 (an offset stays) and K_D = 0 (growing oscillation) are never stable
        assert not got[0].any() and not got[:, 0].any()
    # shorter periods: the region fills more and more of the open quadrant ...
    assert fractions[0] < fractions[1] < fractions[2]
    # ... and at d = 0.005 all of the box K_P in [0.1, 10], K_D in [0.05, 45]
    assert want[1:6, 1:].all()


def test_decay_rate_tends_to_the_continuous_ipd_as_sampling_and_window_shrink():
    """-ln(radius) / Delta -> the slowest rate of s^2 + K_D s + K_P, the error O(Delta), with the
    window shrinking with the sample time (N = 10)."""
    errors = []
    for ts in (1e-2, 1e-3, 1e-4):
        worst = 0.0
        for kp, kd in ((0.2, 0.2), (1.0, 1.0), (5.0, 0.5), (5.0, 5.0)):
            continuous = -np.max(np.roots([1.0, kd, kp]).real)
            rho = spectral_radius(1.0, kp, 10 * ts, ts, ts, order=2, derivative_gain=kd)
            worst = max(worst, abs(-math.log(rho) / ts / continuous - 1))
        errors.append(worst)
    assert errors[2] < 1e-3
    np.testing.assert_allclose(np.array(errors[:2]) / np.array(errors[1:]), 10.0, rtol=0.05)


def test_time_scaling_leaves_the_radius_unchanged():
    # (Ts, T, Delta, K_P, K_D) -> (c Ts, c T, c Delta, K_P / c^2, K_D / c): the same sampled loop
    base = spectral_radius(-1.5, 2.0, 0.8, 0.1, 0.3, alpha_true=-2.4, update="feedback", order=2, derivative_gain=1.1)
    for c in (0.01, 7.0):
        scaled = spectral_radius(-1.5, 2.0 / c**2, 0.8 * c, 0.1 * c, 0.3 * c, alpha_true=-2.4, update="feedback",
                                 order=2, derivative_gain=1.1 / c)
        assert scaled == pytest.approx(base, rel=1e-9)


def test_large_derivative_gain_times_period_is_unstable():
    kw = dict(alpha=1.0, gain=1.0, window=0.5, sample_time=0.1, order=2)
    # hold over one sample: K_D Delta = 1.5 is stable, 2.5 is not (Jury: K_D Delta < 2)
    assert spectral_radius(control_period=0.1, derivative_gain=15.0, **kw) < 1
    assert spectral_radius(control_period=0.1, derivative_gain=25.0, **kw) > 1.4
    # a period of 5 samples: hold with K_D Delta = 4 diverges, feedback (K_D Ts = 0.8) does not
    assert spectral_radius(control_period=0.5, derivative_gain=8.0, update="hold", **kw) > 2
    assert spectral_radius(control_period=0.5, derivative_gain=8.0, update="feedback", **kw) < 0.95


def test_four_times_the_gain_destabilizes_a_loop_stable_with_the_exact_gain():
    kw = dict(alpha=-0.5, gain=1.0, window=1.0, sample_time=0.1, control_period=0.1, order=2, derivative_gain=1.0)
    exact = spectral_radius(**kw)
    assert exact == pytest.approx(np.abs(np.linalg.eigvals(ideal_loop(1.0, 1.0, 0.1))).max(), rel=1e-9)
    assert exact < 0.96
    assert spectral_radius(alpha_true=-2.0, **kw) > 1.1
    # and the step-by-step loop grows: the deviation over the last period against the first
    rng = np.random.default_rng(1)
    sim = simulate_ipd(1e-3 * rng.standard_normal(22), 200, -0.5, -2.0, 1.0, 1.0, 10, 0.1, 1, "hold")
    growth = np.abs(sim[-1]).max() / np.abs(sim[0]).max()
    assert growth > 1e6
    # the verdict says so, with both gains
    verdict = check_loop("y<-u", alpha_true=-2.0, **kw)
    assert isinstance(verdict, LoopStability) and not verdict.stable and verdict.alpha_ratio == 4.0
    assert verdict.derivative_gain == 1.0 and verdict.gain == 1.0
    assert str(verdict).startswith("y<-u: K_P = 1, K_D = 1, spectral radius 1.")
    assert str(verdict).endswith("(alpha_true/alpha = 4) -> UNSTABLE")


def test_order_1_verdict_is_unchanged():
    v = check_loop("h<-F", -5.0, 5.0, 1.0, 0.1, 1.0)
    assert v.derivative_gain is None
    assert str(v) == (f"h<-F: K = 5, spectral radius {v.radius:.4g} per control period "
                      f"(alpha_true/alpha = 1) -> UNSTABLE")
    assert v.radius == spectral_radius(-5.0, 5.0, 1.0, 0.1, 1.0, order=1)


def test_settling_time_of_the_slowest_mode():
    assert settling_time(0.5, 0.2, fraction=0.125) == pytest.approx(0.6, rel=1e-12)
    rho = 0.93
    t = settling_time(rho, 0.1)
    assert rho ** (t / 0.1) == pytest.approx(0.02, rel=1e-12)
    assert settling_time(1.0, 0.1) == math.inf and settling_time(1.7, 0.1) == math.inf
    assert settling_time(0.0, 0.1) == 0.0
    # for the ideal sampled iPD with short periods: about ln(50) / sigma, sigma the continuous rate
    rho = spectral_radius(1.0, 1.0, 0.01, 0.001, 0.001, order=2, derivative_gain=1.0)
    assert settling_time(rho, 0.001) == pytest.approx(math.log(50) / 0.5, rel=1e-3)
    for bad, match in (((0.5, 0.1, 0.0), "fraction must lie in"), ((0.5, 0.1, 1.0), "fraction must lie in"),
                       ((-0.1, 0.1), "radius must be a spectral radius"), ((math.nan, 0.1), "radius"),
                       ((0.5, 0.0), "control_period")):
        with pytest.raises(StabilityError, match=match):
            settling_time(*bad)


def test_bad_order_2_settings_are_clear_errors():
    kw = dict(alpha=1.0, gain=1.0, window=0.5, sample_time=0.1, control_period=0.1)
    with pytest.raises(StabilityError, match="order must be 1 or 2, got 3"):
        spectral_radius(order=3, derivative_gain=1.0, **kw)
    with pytest.raises(StabilityError, match="order must be 1 or 2, got True"):
        closed_loop_matrix(order=True, **kw)
    with pytest.raises(StabilityError, match="update 'play' is order 1 only"):
        spectral_radius(order=2, derivative_gain=1.0, update="play", horizon=1.0, **kw)
    with pytest.raises(StabilityError, match="order 2 needs derivative_gain"):
        check_loop("y<-u", order=2, **kw)
    with pytest.raises(StabilityError, match="derivative_gain 2.0 is for order 2 only"):
        check_loop("y<-u", derivative_gain=2.0, **kw)
    with pytest.raises(StabilityError, match="derivative_gain must be finite and >= 0, got -1.0"):
        spectral_radius(order=2, derivative_gain=-1.0, **kw)
    with pytest.raises(StabilityError, match="gain must be finite and >= 0"):
        spectral_radius(1.0, -1.0, 0.5, 0.1, 0.1, order=2, derivative_gain=1.0)
    with pytest.raises(StabilityError, match="unknown update 'sometimes'"):
        spectral_radius(order=2, derivative_gain=1.0, update="sometimes", **kw)
    with pytest.raises(EstimatorError, match="order-2 estimator needs at least 3"):
        spectral_radius(1.0, 1.0, 0.2, 0.1, 0.1, order=2, derivative_gain=1.0)
    with pytest.raises(StabilityError, match="use update 'hold' or 'feedback'"):
        stable_gain_region(1.0, 0.5, 0.1, 0.1, [1.0], [1.0], update="play")
    with pytest.raises(StabilityError, match="derivative_gains must be a non-empty sequence of finite gains >= 0"):
        stable_gain_region(1.0, 0.5, 0.1, 0.1, [1.0], [-1.0])
    with pytest.raises(StabilityError, match="gains must be a non-empty sequence"):
        stable_gain_region(1.0, 0.5, 0.1, 0.1, [], [1.0])
