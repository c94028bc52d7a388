"""Order-2 model-free loops (issue 12): the iPD, the order-2 MFPC, constrained MFPC.

The plant of most tests is the order-2 ultra-local model itself, ``y'' = F + alpha_true u`` with
``F`` a constant: there the estimator is exact (zero-order-hold input) and each move can be
checked against an independent formula (the closed form of :mod:`mfpc_casadi.optimal`).
"""

import dataclasses
import math
import warnings

import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi import plants, signals


def double_integrator(alpha_true=0.5, F=0.2, u_bounds=(-math.inf, math.inf)):
    """y'' = F + alpha_true u (states y, v)."""
    return mc.Plant(name="double_integrator", states=["y", "v"], inputs=["u"], params={"F": F, "a": alpha_true},
                    ode=lambda x, u, p: {"y": x.v, "v": p.F + p.a * u.u}, outputs=["y"], bounds={"u": u_bounds})


def scenario(duration=30.0, ts=0.1, period=0.1, setpoints=None, **kw):
    return mc.Scenario(duration=duration, sample_time=ts, control_period=period, x0={"y": 0.0, "v": 0.0},
                       u0={"u": -0.4}, setpoints=setpoints or {"y": [(0.0, 1.0), (15.0, -1.0)]}, **kw)


def ipd(mu=1.0, alpha=0.5, window=1.0, **kw):
    return mc.IPLoop("y", "u", alpha, window, order=2, gain=mu**2, derivative_gain=math.sqrt(2) * mu, **kw)


def test_ipd_tracks_and_estimates_F_and_the_rate_exactly():
    res = mc.simulate(double_integrator(), mc.IntelligentP([ipd()]), scenario())
    assert res.status == "ok"
    y = res.series("y")
    k1, k2 = int(14.9 / 0.1), len(y) - 1
    assert abs(y[k1] - 1.0) < 1e-3 and abs(y[k2] + 1.0) < 1e-3
    F_est, rate = res.series(signals.estimate_F("y")), res.series(signals.estimate_rate("y"))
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
                      scenario(ts=0.01, period=0.01, setpoints={"y": 1.0}, duration=15.0))
    overshoot = res.series("y").max() - 1.0
    assert 0.03 < overshoot < 0.06


def test_mfpc_order2_hold_moves_are_the_closed_form_first_moves():
    loop = mc.MFPCLoop("y", "u", 0.5, 1.0, order=2, horizon=4.0, q=1.0, r=1.0)
    res = mc.simulate(double_integrator(), mc.MFPC([loop], update="hold"), scenario(period=0.5))
    assert res.status == "ok"
    y_meas, sp = res.series("y_meas"), res.series("y_sp")
    F_est, rate, u = res.series("y_F_est"), res.series("y_ydot_est"), res.series("u")
    checked = 0
    for k in range(15, 250, 5):  # control instants (every 5 samples), windows full
        ref = mc.optimal.mfpc_closed_form(y_meas[k], sp[k], F_est[k], 0.5, 4.0, 1.0, 1.0, order=2, ydot0=rate[k])
        assert u[k] == pytest.approx(ref.u0, rel=1e-12, abs=1e-12)
        checked += 1
    assert checked > 40
    kp, kd = mc.optimal.mfpc_pd_gains(0.5, 4.0, 1.0, 1.0)
    assert loop.gain == kp and loop.derivative_gain == kd


def test_mfpc_order2_feedback_recomputes_every_sample_with_F_held():
    loop = mc.MFPCLoop("y", "u", 0.5, 1.0, order=2, horizon=math.inf, q=1.0, r=1.0)
    res = mc.simulate(double_integrator(), mc.MFPC([loop], update="feedback"), scenario(period=0.5))
    assert res.status == "ok" and abs(res.series("y")[-1] + 1.0) < 1e-2
    u = res.series("u")
    assert np.count_nonzero(np.diff(u[20:200])) > 150  # moves between control instants too


def test_order_two_loops_check_their_stability():
    bad = mc.IPLoop("y", "u", 0.5, 1.0, order=2, gain=400.0, derivative_gain=40.0)
    with pytest.warns(mc.UnstableLoopWarning, match="y<-u"):
        mc.simulate(double_integrator(), mc.IntelligentP([bad]), scenario(duration=2.0))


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
        warnings.simplefilter("ignore", mc.UnstableLoopWarning)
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
        mc.simulate(double_integrator(), mc.IntelligentP([loop]), scenario(duration=1.0))


# ------------------------------------------------------------------------------- constrained
def test_constrained_equals_unconstrained_when_the_bounds_are_inactive():
    plant = double_integrator()
    loop = mc.MFPCLoop("y", "u", 0.5, 1.0, horizon=4.0, q=1.0, r=1.0)
    sc = scenario(period=0.5, setpoints={"y": [(0.0, 0.2), (15.0, 0.0)]})
    free = mc.simulate(plant, mc.MFPC([dataclasses.replace(loop, order=2)]), sc)
    wide = dataclasses.replace(loop, order=2, constrained=True)
    bounded = mc.simulate(double_integrator(u_bounds=(-50.0, 50.0)), mc.MFPC([wide]), sc)
    assert free.status == bounded.status == "ok"
    np.testing.assert_array_equal(free.series("u"), bounded.series("u"))


def test_constrained_moves_respect_bounds_and_rate_limits():
    plant = double_integrator(u_bounds=(-1.0, 1.0))
    loop = mc.MFPCLoop("y", "u", 0.5, 1.0, order=2, horizon=6.0, q=1.0, r=0.1, constrained=True, rate_limit=1.0,
                       n_intervals=8)
    res = mc.simulate(plant, mc.MFPC([loop]), scenario(period=0.5))
    assert res.metrics().solver.solves > 0 and res.metrics().solver.ok
    assert res.outcome.completed
    u = res.series("u_requested")
    finite = np.isfinite(u)
    assert np.all(np.abs(u[finite]) <= 1.0 + 1e-9)
    moves = np.abs(np.diff(res.series("u")))
    assert moves.max() <= 1.0 * 0.5 + 1e-9


def test_constrained_loops_run_one_by_one():
    loop = mc.MFPCLoop("y", "u", 0.5, 1.0, order=2, horizon=4.0, constrained=True)
    assert not mc.batch.supports_batch(mc.MFPC([loop]))
    with pytest.raises(mc.BatchError, match="constrained loops"):
        mc.simulate_batch(double_integrator(u_bounds=(-1.0, 1.0)), lambda: mc.MFPC([loop]), scenario(duration=2.0))


def test_constrained_equals_unconstrained_on_the_tanks_when_the_bound_is_inactive():
    # the paper's order-1 MFPC never asks for u < 0 on its scenario: with u >= 0 inside the
    # optimization it must make exactly the same moves
    from mfpc_casadi.experiments.mfpc import TANKS_MFPC_LOOPS

    sc = plants.two_tanks_scenario(nabla=0.2, noise_std=0.1, duration=150.0)
    free = mc.simulate(plants.two_tanks(), mc.MFPC(TANKS_MFPC_LOOPS), sc)
    inside = mc.simulate(plants.two_tanks(), mc.MFPC([dataclasses.replace(TANKS_MFPC_LOOPS[0], constrained=True)]), sc)
    assert free.metrics().inputs["u"].min > 0.1  # the bound is never approached
    np.testing.assert_array_equal(free.series("u"), inside.series("u"))
