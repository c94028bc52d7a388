"""iP and MFPC controllers, and the shared model-free loop machinery.

Order 2: the iPD, the order-2 MFPC and the constrained MFPC.

The plant of most tests is the order-2 ultra-local model itself, ``y'' = F + alpha_true u`` with
``F`` a constant: there the estimator is exact (zero-order-hold input) and each move can be
checked against an independent formula (the closed form of :mod:`mfpc_casadi.model_free.optimal`).
"""

import dataclasses
import math
import warnings

import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.controllers.base import ControlSetup, Observation
from mfpc_casadi.core import signals


class Ramp:
    """A user's reference (the Reference protocol): y*(t) = y0 + slope t."""

    smoothness = math.inf

    def __init__(self, slope, y0=0.0):
        self.slope, self.y0 = slope, y0

    def derivatives(self, t, order):
        return [self.y0 + self.slope * t, self.slope + 0 * t] + [0 * t] * (order - 1)


def ultra_local_plant(alpha_true=2.0, F=0.5, u_bounds=(-math.inf, math.inf)):
    """dy/dt = F + alpha_true u, exactly the ultra-local model (F a parameter)."""
    return mc.Plant(name="ultra_local", states=["y"], inputs=["u"], params={"F": F, "a": alpha_true},
                    ode=lambda x, u, p: {"y": p.F + p.a * u.u}, bounds={"u": u_bounds})


def scenario(duration=10.0, ts=0.1, period=0.1, setpoints=None, **kw):
    return mc.Scenario(duration=duration, sample_time=ts, control_period=period, x0={"y": 0.0}, u0={"u": 0.0},
                       setpoints=setpoints or {"y": [(0.0, 1.0), (5.0, -1.0)]}, **kw)


def setup_for(plant, ts=0.1, period=0.1):
    return ControlSetup(plant, ts, period, np.zeros(1), np.zeros(1), np.array([-np.inf]), np.array([np.inf]),
                        lambda t: np.full((np.size(t), 1), 1.0))


def test_ip_tracks_and_estimates_F():
    plant = ultra_local_plant()
    ip = mc.IntelligentP([mc.IPLoop("y", "u", alpha=2.0, gain=2.0, window=0.5)])
    res = mc.simulate(plant, ip, scenario())
    assert res.status == "ok"
    assert abs(res.series("y")[49] - 1.0) < 1e-3 and abs(res.series("y")[-1] + 1.0) < 1e-3
    F_est = res.series(signals.F_estimate("y"))
    assert np.all(np.isnan(F_est[:5])) and np.allclose(F_est[5:-1], 0.5, rtol=1e-9)  # none recorded at the end
    # start-up: u0 held until the window is full
    assert np.all(res.series("u")[:5] == 0.0)


def test_saturation_is_fed_back_to_the_estimator():
    # |u| <= 0.3 cannot cancel F = 1 (alpha 2): the loop saturates; F_est stays the true F
    plant = ultra_local_plant(F=1.0, u_bounds=(-0.3, 0.3))
    ip = mc.IntelligentP([mc.IPLoop("y", "u", alpha=2.0, gain=1.0, window=0.5)])
    res = mc.simulate(plant, ip, scenario(duration=5.0, setpoints={"y": 0.0}))
    u = res.series("u")
    assert np.all(u[5:-1] == -0.3)
    np.testing.assert_allclose(res.series("y_F_est")[5:-1], 1.0, rtol=1e-9)


def test_ip_with_a_reference_derivative_tracks_a_ramp_exactly():
    plant = ultra_local_plant(F=0.2)
    assert isinstance(Ramp(0.3), mc.flatness.Reference)
    ip = mc.IntelligentP([mc.IPLoop("y", "u", alpha=2.0, gain=1.0, window=0.3, startup="steady")],
                         references={"y": Ramp(0.3)})
    sc = mc.Scenario(duration=5.0, sample_time=0.1, x0={"y": 0.0}, u0={"u": -0.1}, setpoints={"y": 0.0})
    res = mc.simulate(plant, ip, sc)
    # with the exact alpha and dy*/dt fed forward, the error is zero from the first sample on
    np.testing.assert_allclose(res.series("y"), 0.3 * res.t, atol=1e-9)
    np.testing.assert_allclose(res.series(signals.reference("y"))[:-1], 0.3 * res.t[:-1], atol=1e-12)


def test_ip_takes_a_number_as_a_constant_reference_and_rejects_a_bare_callable():
    plant = ultra_local_plant()
    loop = mc.IPLoop("y", "u", alpha=2.0, gain=2.0, window=0.5)
    # a loop with a reference needs no set-point from the scenario
    sc = mc.Scenario(duration=10.0, sample_time=0.1, x0={"y": 0.0}, u0={"u": 0.0})
    res = mc.simulate(plant, mc.IntelligentP([loop], references={"y": 0.7}), sc)
    assert abs(res.series("y")[-1] - 0.7) < 1e-6
    with pytest.raises(mc.ControllerError, match=r"iP reference of 'y' must be a Reference .*derivatives\(t, order\)"):
        mc.IntelligentP([loop], references={"y": lambda t: (0.3 * t, 0.3)})
    with pytest.raises(mc.ControllerError, match=r"references for outputs without a loop: \['z'\]"):
        mc.MFPC([mc.MFPCLoop("y", "u", alpha=2.0, horizon=1.0, window=0.5)], references={"z": 1.0})


@pytest.mark.parametrize("update", ["hold", "play", "feedback"])
def test_mfpc_tracks_a_ramp_reference_without_offset(update):
    # dy/dt = F + alpha u, F constant, alpha exact; the reference is a ramp from y = 1 (not the start, 0)
    plant = ultra_local_plant(alpha_true=2.0, F=0.5)
    loop = mc.MFPCLoop("y", "u", alpha=2.0, horizon=1.0, window=0.5, q=0.25)   # K = 1.31 /s
    sc = mc.Scenario(duration=20.0, sample_time=0.1, control_period=0.5, x0={"y": 0.0}, u0={"u": 0.0})
    res = mc.simulate(plant, mc.MFPC([loop], update=update, references={"y": Ramp(0.3, y0=1.0)}), sc)
    e = np.abs(res.series("y") - (1.0 + 0.3 * res.t))
    assert e[0] == pytest.approx(1.0)
    assert np.max(e[res.t >= 15.0]) < 1e-6, (update, np.max(e[res.t >= 15.0]))
    # the error decays, it does not settle at an offset: tenfold smaller every few seconds
    assert np.max(e[(res.t >= 12.0) & (res.t < 13.0)]) < 0.1 * np.max(e[(res.t >= 4.0) & (res.t < 5.0)])
    ref = res.series(signals.reference("y"))[:-1]   # the last sample repeats the last signals
    logged = np.isfinite(ref)
    np.testing.assert_allclose(ref[logged], 1.0 + 0.3 * res.t[:-1][logged], rtol=1e-12)
    if update == "feedback":
        assert logged[10:].all()    # recomputed, and logged, at every sample


def test_mfpc_moves_with_a_reference_are_the_ip_moves_with_feedforward():
    # MFPC "hold" = iP with K = lambda coth(lambda H), also when tracking a moving reference
    plant = ultra_local_plant(alpha_true=2.6, F=0.5)
    loop = mc.MFPCLoop("y", "u", alpha=2.0, horizon=0.7, window=0.5, q=0.3)
    ref = mc.flatness.setpoint_reference([(0.0, 0.0), (2.0, 1.5)], transition=4.0)
    sc = mc.Scenario(duration=12.0, sample_time=0.1, control_period=0.5, x0={"y": 0.0}, u0={"u": 0.0})
    mfpc = mc.simulate(plant, mc.MFPC([loop], references={"y": ref}), sc)
    ip = mc.simulate(plant, mc.IntelligentP([mc.IPLoop("y", "u", 2.0, 0.5, gain=loop.gain)], references={"y": ref}), sc)
    np.testing.assert_allclose(mfpc.series("u"), ip.series("u"), rtol=1e-12, atol=1e-12)
    assert np.max(np.abs(mfpc.series("u")[:-1] - mfpc.series("u")[0])) > 0.1


@pytest.mark.parametrize("alpha_true", [2.0, 3.0])
def test_mfpc_hold_is_an_ip_with_gain_lambda_coth(alpha_true):
    plant = ultra_local_plant(alpha_true=alpha_true)
    loop = mc.MFPCLoop("y", "u", alpha=2.0, horizon=0.7, window=0.5, q=0.3, r=1.0)
    sc = scenario(period=0.5)
    mfpc = mc.simulate(plant, mc.MFPC([loop]), sc)
    ip = mc.simulate(plant, mc.IntelligentP([mc.IPLoop("y", "u", 2.0, 0.5, gain=loop.gain)]), sc)
    lam = 2.0 * math.sqrt(0.3)
    assert loop.gain == pytest.approx(lam / math.tanh(lam * 0.7), rel=1e-14)
    np.testing.assert_allclose(mfpc.series("u"), ip.series("u"), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(mfpc.series("y"), ip.series("y"), rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("update", ["hold", "play", "feedback"])
def test_update_modes_converge_and_update_when_they_should(update):
    plant = ultra_local_plant(alpha_true=2.5)
    loop = mc.MFPCLoop("y", "u", alpha=2.0, horizon=1.0, window=0.5, q=0.25)  # spectral radius ~0.54
    res = mc.simulate(plant, mc.MFPC([loop], update=update), scenario(duration=40.0, period=0.5,
                                                                      setpoints={"y": [(0.0, 1.0), (20.0, -1.0)]}))
    y = res.series("y")
    assert abs(y[199] - 1.0) < 1e-4 and abs(y[-1] + 1.0) < 1e-4
    changes = np.flatnonzero(np.diff(res.series("u")[:-1]) != 0) + 1
    if update == "hold":
        assert np.all(changes % 5 == 0)
    else:
        assert np.any(changes % 5 != 0)


def test_play_mode_follows_the_planned_trajectory_on_an_exact_model():
    # alpha exact, F constant, the plan is made at each control instant: y hits y* at every sample
    plant = ultra_local_plant(alpha_true=2.0)
    loop = mc.MFPCLoop("y", "u", alpha=2.0, horizon=0.5, window=0.5, startup="steady")  # 0.5: the floor
    sc = mc.Scenario(duration=3.0, sample_time=0.1, control_period=1.0, x0={"y": 0.0}, u0={"u": -0.25},
                     setpoints={"y": 1.0})
    res = mc.simulate(plant, mc.MFPC([loop], update="play", horizon_mode="shrinking", final_time=3.0), sc)
    plan = mc.mfpc_closed_form(0.0, 1.0, 0.5, 2.0, 3.0)
    np.testing.assert_allclose(res.series("y"), plan.y(res.t), atol=1e-9)


def test_shrinking_horizon_reaches_the_final_time_then_recedes():
    loop = mc.MFPCLoop("y", "u", alpha=2.0, horizon=0.5, window=0.5)
    ctrl = mc.MFPC([loop], horizon_mode="shrinking", final_time=[3.0, 8.0])
    ctrl.reset(setup_for(ultra_local_plant()))
    assert ctrl.horizons(0.0)[0] == 3.0 and ctrl.horizons(2.0)[0] == 1.0 and ctrl.horizons(2.9)[0] == 0.5
    assert ctrl.horizons(3.0)[0] == 5.0 and ctrl.horizons(9.0)[0] == 0.5
    res = mc.simulate(ultra_local_plant(), ctrl, scenario(duration=10.0, period=0.5))
    assert abs(res.series("y")[-1] + 1.0) < 1e-4


def test_multi_loop_cstr_pairs_inputs_to_outputs():
    loops = [mc.MFPCLoop("h", "F", alpha=-5.0, horizon=5.0, window=1.0, q=0.01),
             mc.MFPCLoop("c", "Tc", alpha=-0.05, horizon=1.0, window=1.0)]   # order differs from inputs
    res = mc.simulate(plants.cstr(), mc.MFPC(loops), plants.cstr_scenario(duration=30.0))
    assert res.status == "ok"
    m = res.metrics().to_dict()["outputs"]
    assert m["c"]["max_abs_error"] < 0.01 and m["h"]["max_abs_error"] < 0.1
    assert set(res.signals) >= {"c_F_est", "h_F_est", "c_missing", "h_missing"}


def test_a_nan_measurement_is_held_over():
    plant = ultra_local_plant()
    ctrl = mc.MFPC([mc.MFPCLoop("y", "u", alpha=2.0, horizon=1.0, window=0.5)], update="feedback")
    ctrl.reset(setup_for(plant))
    y, u = 0.0, 0.0
    outs = []
    for k in range(200):
        meas = np.nan if k in (12, 13, 30) else y
        obs = Observation(k=k, t=0.1 * k, y=np.array([meas]), u_applied=np.array([u]), setpoint=np.array([1.0]),
                          control_instant=True)
        cmd = ctrl.step(obs)
        if cmd is not None:
            u = float(cmd[0])
        outs.append((cmd, ctrl.signals[signals.F_estimate("y")]))
        y += 0.1 * (0.5 + 2.0 * u)
    assert outs[12][0] is None and outs[30][0] is None       # input held at the NaN samples
    F = np.array([f for _, f in outs[5:]])
    assert np.all(np.isfinite(F)) and np.allclose(F, 0.5, rtol=1e-9)
    assert ctrl._mf.missing_samples == (3,) and ctrl.signals[signals.missing("y")] == 3.0
    assert abs(y - 1.0) < 1e-6


@pytest.mark.parametrize("make,match", [
    (lambda: mc.MFPCLoop("y", "u", alpha=0.0, horizon=1.0, window=0.5), "alpha"),
    (lambda: mc.MFPCLoop("y", "u", alpha=1.0, horizon=0.0, window=0.5), "horizon"),
    (lambda: mc.MFPCLoop("y", "u", alpha=1.0, horizon=-2.0, window=0.5), "horizon"),
    (lambda: mc.MFPCLoop("y", "u", alpha=1.0, horizon=1.0, window=0.0), "window"),
    (lambda: mc.MFPCLoop("y", "u", alpha=1.0, horizon=1.0, window=0.5, r=0.0), "r must"),
    (lambda: mc.MFPCLoop("y", "u", alpha=1.0, horizon=1.0, window=0.5, startup="zeros"), "startup"),
    (lambda: mc.MFPCLoop("y", "u", alpha=1.0, horizon=1.0, window=0.5, startup="hold"),
     r"unknown startup 'hold'; use one of \('wait', 'steady'\)"),
    (lambda: mc.IPLoop("y", "u", alpha=0.0, gain=1.0, window=0.5), "alpha"),
    (lambda: mc.IPLoop("y", "u", alpha=1.0, gain=0.0, window=0.5), "gain"),
    (lambda: mc.MFPC([mc.MFPCLoop("y", "u", 1.0, 0.5, horizon=1.0)], update="replay"),
     r"unknown update 'replay'; use one of \('hold', 'play', 'feedback'\)"),
    (lambda: mc.MFPC([mc.MFPCLoop("y", "u", 1.0, 0.5, horizon=1.0)], horizon_mode="shrinking"), "final_time"),
    (lambda: mc.MFPC([]), "at least one loop"),
])
def test_bad_settings_are_clear_errors(make, match):
    with pytest.raises(mc.ControllerError, match=match):
        make()


@pytest.mark.parametrize("loop,match", [
    (mc.MFPCLoop("y", "u", alpha=1.0, horizon=1.0, window=0.1), "at least 2"),
    (mc.MFPCLoop("y", "u", alpha=1.0, horizon=1.0, window=0.25), "whole multiple"),
    (mc.MFPCLoop("z", "u", alpha=1.0, horizon=1.0, window=0.5), "no measured output 'z'"),
    (mc.MFPCLoop("y", "v", alpha=1.0, horizon=1.0, window=0.5), "no input 'v'"),
])
def test_loops_that_do_not_fit_the_plant_are_clear_errors(loop, match):
    with pytest.raises(mc.ControllerError, match=match):
        mc.simulate(ultra_local_plant(), mc.MFPC([loop]), scenario(duration=1.0))


def test_unstable_configuration_warns_at_reset():
    plant = ultra_local_plant()
    unstable = mc.MFPC([mc.MFPCLoop("y", "u", alpha=2.0, horizon=1.0, window=0.5, q=4.0)])   # K ~ 4, hold 1
    with pytest.warns(mc.model_free.UnstableLoopWarning, match="y<-u.*diverge"):
        res = mc.simulate(plant, unstable, scenario(duration=20.0, period=1.0))
    assert res.status != "ok" or np.nanmax(np.abs(res.series("y"))) > 1e3
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        mc.simulate(plant, mc.MFPC([mc.MFPCLoop("y", "u", alpha=2.0, horizon=1.0, window=0.5, q=0.01)]),
                    scenario(duration=2.0, period=1.0))


def test_model_free_loops_feed_any_signal_and_check_the_sample_order():
    assert mc.controllers.UltraLocalLoop("y", "u", alpha=2.0, window=0.3).startup == "wait"
    loops = mc.controllers.LoopEstimators([mc.controllers.UltraLocalLoop("y", "u", alpha=2.0, window=0.3, startup="steady")])
    loops.reset(setup_for(ultra_local_plant()))
    assert loops.estimators[0].startup == "steady"   # the estimator implements the start-up itself
    # a steady start-up has an estimate at once: at rest, F = -alpha u
    assert loops.update(0, [0.0], [0.25])[0] == pytest.approx(-0.5, rel=1e-12)
    with pytest.raises(mc.ControllerError, match="every sample"):
        loops.update(2, [0.0], [0.25])
    with pytest.raises(mc.ControllerError, match="one y and one u per loop"):
        loops.update(1, [0.0, 1.0], [0.25])


# ---------------------------------------------------------------- order 2

def double_integrator(alpha_true=0.5, F=0.2, u_bounds=(-math.inf, math.inf)):
    """y'' = F + alpha_true u (states y, v)."""
    return mc.Plant(name="double_integrator", states=["y", "v"], inputs=["u"], params={"F": F, "a": alpha_true},
                    ode=lambda x, u, p: {"y": x.v, "v": p.F + p.a * u.u}, outputs=["y"], bounds={"u": u_bounds})


def order2_scenario(duration=30.0, ts=0.1, period=0.1, setpoints=None, **kw):
    return mc.Scenario(duration=duration, sample_time=ts, control_period=period, x0={"y": 0.0, "v": 0.0},
                       u0={"u": -0.4}, setpoints=setpoints or {"y": [(0.0, 1.0), (15.0, -1.0)]}, **kw)


def ipd(mu=1.0, alpha=0.5, window=1.0, **kw):
    return mc.IPLoop("y", "u", alpha, window, order=2, gain=mu**2, derivative_gain=math.sqrt(2) * mu, **kw)


def test_ipd_tracks_and_estimates_F_and_the_rate_exactly():
    res = mc.simulate(double_integrator(), mc.IntelligentP([ipd()]), order2_scenario())
    assert res.status == "ok"
    y = res.series("y")
    k1, k2 = int(14.9 / 0.1), len(y) - 1
    assert abs(y[k1] - 1.0) < 1e-3 and abs(y[k2] + 1.0) < 1e-3
    F_est, rate = res.series(signals.F_estimate("y")), res.series(signals.estimate_rate("y"))
    ready = np.isfinite(F_est)
    ready[-1] = False  # the last sample records the signals of the step before (no move at the end)
    assert ready.sum() > 250 and not ready[:10].any()  # a 10-interval window: none before it is full
    np.testing.assert_allclose(F_est[ready], 0.2, rtol=1e-9)
    v = res.x[:, 1]
    np.testing.assert_allclose(rate[ready], v[ready], rtol=1e-9, atol=1e-9)


def test_ipd_error_follows_the_designed_dynamics():
    # With an exact estimator and control every sample, e'' + K_D e' + K_P e = 0 holds in the
    # sampled loop up to the sampling: the step's overshoot is the continuous design's
    # (both roots at mu (-1 +- i)/sqrt(2): 4.3 %), not the order-1 iP's limit cycle
    res = mc.simulate(double_integrator(), mc.IntelligentP([ipd(mu=1.0, window=0.5)]),
                      order2_scenario(ts=0.01, period=0.01, setpoints={"y": 1.0}, duration=15.0))
    overshoot = res.series("y").max() - 1.0
    assert 0.03 < overshoot < 0.06


def test_mfpc_order2_hold_moves_are_the_closed_form_first_moves():
    loop = mc.MFPCLoop("y", "u", 0.5, 1.0, order=2, horizon=4.0, q=1.0, r=1.0)
    res = mc.simulate(double_integrator(), mc.MFPC([loop], update="hold"), order2_scenario(period=0.5))
    assert res.status == "ok"
    y_meas, sp = res.series("y_meas"), res.series("y_sp")
    F_est, rate, u = res.series("y_F_est"), res.series("y_ydot_est"), res.series("u")
    checked = 0
    for k in range(15, 250, 5):  # control instants (every 5 samples), windows full
        ref = mc.model_free.optimal.mfpc_closed_form(y_meas[k], sp[k], F_est[k], 0.5, 4.0, 1.0, 1.0, order=2, ydot0=rate[k])
        assert u[k] == pytest.approx(ref.u0, rel=1e-12, abs=1e-12)
        checked += 1
    assert checked > 40
    kp, kd = mc.model_free.optimal.mfpc_pd_gains(0.5, 4.0, 1.0, 1.0)
    assert loop.gain == kp and loop.derivative_gain == kd


def test_mfpc_order2_feedback_recomputes_every_sample_with_F_held():
    loop = mc.MFPCLoop("y", "u", 0.5, 1.0, order=2, horizon=math.inf, q=1.0, r=1.0)
    res = mc.simulate(double_integrator(), mc.MFPC([loop], update="feedback"), order2_scenario(period=0.5))
    assert res.status == "ok" and abs(res.series("y")[-1] + 1.0) < 1e-2
    u = res.series("u")
    assert np.count_nonzero(np.diff(u[20:200])) > 150  # moves between control instants too


def test_order_two_loops_check_their_stability():
    bad = mc.IPLoop("y", "u", 0.5, 1.0, order=2, gain=400.0, derivative_gain=40.0)
    with pytest.warns(mc.model_free.UnstableLoopWarning, match="y<-u"):
        mc.simulate(double_integrator(), mc.IntelligentP([bad]), order2_scenario(duration=2.0))


def test_mixed_orders_in_one_controller():
    # the tanks' h2 with order 2 next to a fake order-1 loop is not possible (one input); use the CSTR
    loops = [mc.IPLoop("c", "Tc", -0.05, 1.0, gain=1.0),
             mc.IPLoop("h", "F", -5.0, 1.0, gain=0.5)]
    ref = mc.simulate(plants.cstr(), mc.IntelligentP(loops), plants.cstr_scenario(duration=20.0))
    op = plants.cstr_operating_point()
    order, alpha = plants.cstr().input_gain("c", "Tc", {k: op[k] for k in ("c", "T", "h")}, op)
    assert order == 2
    mixed = [mc.IPLoop("c", "Tc", alpha, 1.0, order=2, gain=1.0, derivative_gain=2.0), loops[1]]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", mc.model_free.UnstableLoopWarning)
        res = mc.simulate(plants.cstr(), mc.IntelligentP(mixed), plants.cstr_scenario(duration=20.0))
    # the order-1 level loop is the same law (its move depends on its own loop only)
    assert "c_ydot_est" in res.signals and "h_ydot_est" not in res.signals
    assert ref.status == "ok" and res.outcome.completed


@pytest.mark.parametrize("make, match", [
    (lambda: mc.IPLoop("y", "u", 0.5, 1.0, order=3, gain=1.0), "order must be 1 or 2"),
    (lambda: mc.IPLoop("y", "u", 0.5, 1.0, order=True, gain=1.0), "order must be 1 or 2"),
    (lambda: mc.IPLoop("y", "u", 0.5, 1.0, order=2, gain=1.0), "needs derivative_gain"),
    (lambda: mc.IPLoop("y", "u", 0.5, 1.0, gain=1.0, derivative_gain=1.0), "for order-2 loops"),
    (lambda: mc.IPLoop("y", "u", 0.5, 1.0, order=2, gain=1.0, derivative_gain=-1.0), "derivative_gain"),
    (lambda: mc.MFPC([mc.MFPCLoop("y", "u", 0.5, 1.0, order=2, horizon=4.0)], update="play"), "not 'play'"),
    (lambda: mc.MFPCLoop("y", "u", 0.5, 1.0, horizon=4.0, rate_limit=1.0), "set constrained=True"),
    (lambda: mc.MFPCLoop("y", "u", 0.5, 1.0, horizon=math.inf, constrained=True), "finite horizon"),
    (lambda: mc.MFPC([mc.MFPCLoop("y", "u", 0.5, 1.0, horizon=4.0, constrained=True)], update="feedback"),
     "update 'hold'"),
])
def test_bad_order_two_and_constrained_settings_are_clear_errors(make, match):
    with pytest.raises(mc.ControllerError, match=match):
        make()


def test_the_estimator_window_must_fit_order_two():
    loop = mc.IPLoop("y", "u", 0.5, 0.2, order=2, gain=1.0, derivative_gain=1.0)
    with pytest.raises(mc.ControllerError, match="y<-u"):
        mc.simulate(double_integrator(), mc.IntelligentP([loop]), order2_scenario(duration=1.0))


# ------------------------------------------------------------------------------- constrained
def test_constrained_equals_unconstrained_when_the_bounds_are_inactive():
    plant = double_integrator()
    loop = mc.MFPCLoop("y", "u", 0.5, 1.0, horizon=4.0, q=1.0, r=1.0)
    sc = order2_scenario(period=0.5, setpoints={"y": [(0.0, 0.2), (15.0, 0.0)]})
    free = mc.simulate(plant, mc.MFPC([dataclasses.replace(loop, order=2)]), sc)
    wide = dataclasses.replace(loop, order=2, constrained=True)
    bounded = mc.simulate(double_integrator(u_bounds=(-50.0, 50.0)), mc.MFPC([wide]), sc)
    assert free.status == bounded.status == "ok"
    np.testing.assert_array_equal(free.series("u"), bounded.series("u"))


def test_constrained_moves_respect_bounds_and_rate_limits():
    plant = double_integrator(u_bounds=(-1.0, 1.0))
    loop = mc.MFPCLoop("y", "u", 0.5, 1.0, order=2, horizon=6.0, q=1.0, r=0.1, constrained=True, rate_limit=1.0,
                       n_intervals=8)
    res = mc.simulate(plant, mc.MFPC([loop]), order2_scenario(period=0.5))
    assert res.metrics().solver.solves > 0 and res.metrics().solver.ok
    assert res.outcome.completed
    u = res.series("u_requested")
    finite = np.isfinite(u)
    assert np.all(np.abs(u[finite]) <= 1.0 + 1e-9)
    moves = np.abs(np.diff(res.series("u")))
    assert moves.max() <= 1.0 * 0.5 + 1e-9


def test_constrained_loops_run_one_by_one():
    loop = mc.MFPCLoop("y", "u", 0.5, 1.0, order=2, horizon=4.0, constrained=True)
    assert not mc.engine.batch.supports_batch(mc.MFPC([loop]))
    with pytest.raises(mc.controllers.BatchError, match="constrained loops"):
        mc.simulate_batch(double_integrator(u_bounds=(-1.0, 1.0)), lambda: mc.MFPC([loop]), order2_scenario(duration=2.0))


def test_constrained_equals_unconstrained_on_the_tanks_when_the_bound_is_inactive():
    # the paper's order-1 MFPC never asks for u < 0 on its scenario: with u >= 0 inside the
    # optimization it must make exactly the same moves
    from mfpc_casadi.reproduce.experiments.mfpc import TANKS_MFPC_LOOPS

    sc = plants.two_tanks_scenario(nabla=0.2, noise_std=0.1, duration=150.0)
    free = mc.simulate(plants.two_tanks(), mc.MFPC(TANKS_MFPC_LOOPS), sc)
    inside = mc.simulate(plants.two_tanks(), mc.MFPC([dataclasses.replace(TANKS_MFPC_LOOPS[0], constrained=True)]), sc)
    assert free.metrics().inputs["u"].min > 0.1  # the bound is never approached
    np.testing.assert_array_equal(free.series("u"), inside.series("u"))
