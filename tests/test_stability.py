"""The sampled-data stability check against closed-loop simulations of the controllers."""

import math
import warnings

import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi.experiments import get
from mfpc_casadi.plants import cstr_true_alpha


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
    rho = mc.spectral_radius(alpha=1.0, gain=gain, window=0.5, sample_time=0.1, control_period=period, alpha_true=ratio)
    if abs(rho - 1) < 0.05:
        pytest.skip(f"spectral radius {rho:.3f} too close to 1 to tell in 60 periods")
    growth = simulated_growth(ratio, gain, control_period=period)
    if rho < 1:
        assert growth < 0.5, (rho, growth)
    else:
        assert growth > 2.0, (rho, growth)


def test_exact_alpha_gives_the_textbook_limit_k_delta_below_two():
    for period in (0.1, 0.5, 1.0):
        lo, hi = mc.stable_gain_range(alpha=-5.0, window=1.0, sample_time=0.1, control_period=period)
        assert hi * period == pytest.approx(2.0, rel=1e-5)
    # and 1 - K Delta is an eigenvalue of the period map
    phi = mc.closed_loop_matrix(alpha=2.0, gain=1.2, window=0.5, sample_time=0.1, control_period=0.5)
    assert np.min(np.abs(np.linalg.eigvals(phi) - (1 - 1.2 * 0.5))) < 1e-9


def test_gain_uncertainty_shrinks_the_stable_range():
    exact = mc.stable_gain_range(-5.0, 1.0, 0.1, 1.0)
    true = mc.stable_gain_range(-5.0, 1.0, 0.1, 1.0, alpha_true=cstr_true_alpha()["h"])
    assert true[1] < 0.6 * exact[1]
    # wrong sign of alpha: no stable gain at all
    assert mc.stable_gain_range(-5.0, 1.0, 0.1, 1.0, alpha_true=5.0) is None


def test_feedback_update_is_stable_where_hold_is_not():
    kw = dict(alpha=-5.0, gain=5.0, window=1.0, sample_time=0.1, control_period=1.0, alpha_true=-6.637)
    assert mc.spectral_radius(**kw, update="hold") > 1
    assert mc.spectral_radius(**kw, update="feedback") < 1


def test_the_stability_functions_take_control_period_and_update_by_name():
    kw = dict(alpha=-5.0, window=1.0, sample_time=0.1, control_period=1.0)
    assert mc.stable_gain_range(**kw, update="feedback")[1] > mc.stable_gain_range(**kw, update="hold")[1]
    play = mc.spectral_radius(**kw, gain=0.0, update="play", horizon=5.0, q=0.01)
    verdict = mc.check_loop("h<-F", gain=0.0, update="play", horizon=5.0, q=0.01, **kw)
    assert verdict.radius == play and verdict.stable
    # the retired names are gone (no aliases)
    with pytest.raises(TypeError, match="'hold'"):
        mc.spectral_radius(alpha=-5.0, gain=1.0, window=1.0, sample_time=0.1, hold=1.0)
    with pytest.raises(TypeError, match="'mode'"):
        mc.spectral_radius(gain=1.0, mode="hold", **kw)


def _verdicts(name):
    _, ctrl, sc = get(name).build()
    return {v.loop: v for v in ctrl.stability(sc.sample_time, sc.control_period, alpha_true=cstr_true_alpha())}


def test_predicts_divergence_of_the_paper_literal_settings_and_stability_of_cstr_mfpc():
    literal = _verdicts("cstr-mfpc-paper-literal")
    assert not literal["h<-F"].stable and literal["h<-F"].radius > 4
    with pytest.warns(mc.UnstableLoopWarning, match="h<-F"):
        res = get("cstr-mfpc-paper-literal").run()
    assert res.status.startswith("diverged")
    tuned = _verdicts("cstr-mfpc")
    assert all(v.stable for v in tuned.values())
    assert tuned["h<-F"].radius < 0.7


def test_bad_settings_are_clear_errors():
    with pytest.raises(mc.StabilityError, match="unknown update 'sometimes'"):
        mc.spectral_radius(1.0, 1.0, 0.5, 0.1, 0.5, update="sometimes")
    with pytest.raises(mc.StabilityError, match="control_period 0.25 is not a whole multiple of sample_time 0.1"):
        mc.spectral_radius(1.0, 1.0, 0.5, 0.1, 0.25)
    with pytest.raises(mc.StabilityError, match="horizon"):
        mc.spectral_radius(1.0, 1.0, 0.5, 0.1, 0.5, update="play")
    with pytest.raises(mc.StabilityError, match="alpha must be finite and non-zero, got 0.0"):
        mc.spectral_radius(0.0, 1.0, 0.5, 0.1, 0.5)
    with pytest.raises(mc.StabilityError, match="use update 'hold' or 'feedback'"):
        mc.stable_gain_range(1.0, 0.5, 0.1, 0.5, update="play")
    with pytest.raises(mc.EstimatorError, match="whole multiple"):
        mc.spectral_radius(1.0, 1.0, 0.55, 0.1, 0.5)


@pytest.mark.parametrize("horizon", [0.2, 1.0, 5.0, 50.0, math.inf])
def test_paper_weights_make_the_level_loop_unstable_for_every_horizon(horizon):
    # q = r = 1: lambda = 5 /min, K = lambda coth(lambda H) >= 5, held 1 min
    loop = mc.MFPCLoop("h", "F", alpha=-5.0, horizon=horizon, window=1.0)
    assert loop.gain >= 5.0
    for alpha_true in (None, cstr_true_alpha()["h"]):
        assert mc.spectral_radius(-5.0, loop.gain, 1.0, 0.1, 1.0, alpha_true=alpha_true) > 3


def test_the_warning_uses_the_true_alpha_when_the_experiment_knows_it():
    from mfpc_casadi import plants

    # K_h = 0.5 coth(0.5) = 1.08 /min: stable with alpha_true = alpha (K Delta < 2), not with -6.64
    loops = [mc.MFPCLoop("c", "Tc", alpha=-0.05, horizon=1.0, window=1.0),
             mc.MFPCLoop("h", "F", alpha=-5.0, horizon=1.0, window=1.0, q=0.01)]
    sc = plants.cstr_scenario()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        mc.MFPC(loops).reset(_setup(sc))
    with pytest.warns(mc.UnstableLoopWarning, match="h<-F"):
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
