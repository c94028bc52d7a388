"""LinearMPC against independent computations: LQR, python-control's own optimal control, closed loops."""

import control
import control.optimal as opt
import numpy as np
import pytest
import scipy.linalg

import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.reproduce import experiments
from mfpc_casadi.reproduce.experiments.lmpc import CSTR_DISTURBANCES


def motor():
    """A DC motor with two-sided voltage bounds and a current limit (bounds active below)."""
    return mc.Plant(
        name="dc_motor", states=["i", "w"], inputs=["v"],
        params={"R": 1.0, "L": 0.5, "K": 0.01, "J": 0.01, "b": 0.1},
        ode=lambda x, u, p: {"i": (u.v - p.R * x.i - p.K * x.w) / p.L,
                             "w": (p.K * x.i - p.b * x.w) / p.J},
        outputs=["w"], bounds={"v": (-1.0, 1.0), "i": (-0.8, 0.8)},
    )


def cstr_weights():
    op = plants.cstr_operating_point()
    x_op = np.array([op[s] for s in ("c", "T", "h")])
    u_op = np.array([op[u] for u in ("Tc", "F")])
    return op, 1.0 / x_op**2, 1.0 / u_op**2


def test_zoh_model_matches_matrix_exponential():
    op, Q, R = cstr_weights()
    cstr = plants.cstr()
    des = mc.LinearMPC(op, n_horizon=5, Q=Q, R=R).design(cstr, 1.0, ["c", "h"])
    A, B = cstr.jacobians(op, op)
    M = scipy.linalg.expm(np.block([[A, B], [np.zeros((2, 5))]]) * 1.0)
    np.testing.assert_allclose(des.A, M[:3, :3], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(des.B, M[:3, 3:], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("horizon", [1, 4, 20])
def test_unconstrained_first_move_is_the_dlqr_feedback(horizon):
    # With the Riccati terminal cost the finite-horizon optimum is the infinite-horizon one,
    # whatever the horizon: the first move is -K x (K from control.dlqr, computed here).
    op, Q, R = cstr_weights()
    mpc = mc.LinearMPC(op, n_horizon=horizon, Q=Q, R=R, disturbance_model=CSTR_DISTURBANCES)
    des = mpc.design(plants.cstr(), 1.0, ["c", "h"])
    K, _, _ = control.dlqr(des.sysd.A, des.sysd.B, np.diag(Q), np.diag(R))
    rng = np.random.default_rng(0)
    for _ in range(5):
        # small deviations keep F away from its bound F >= 0 and h away from h >= 0
        x = rng.normal(size=3) * [0.005, 0.5, 0.005]
        d = rng.normal(size=3) * [1e-3, 1e-3, 0.1]
        r = rng.normal(size=2) * [0.002, 0.002]
        U, ok = mpc.plan(x, d, r)
        xs, us = des.target(r, d)
        assert ok
        np.testing.assert_allclose(U[0], us - K @ (x - xs), rtol=0, atol=1e-6)


def test_steady_state_target_is_an_equilibrium_on_the_setpoints():
    op, Q, R = cstr_weights()
    mpc = mc.LinearMPC(op, n_horizon=5, Q=Q, R=R, disturbance_model=CSTR_DISTURBANCES)
    des = mpc.design(plants.cstr(), 1.0, ["c", "h"])
    r, d = np.array([0.01, -0.02]), np.array([0.003, -0.2, 0.004])
    xs, us = des.target(r, d)
    np.testing.assert_allclose(des.A @ xs + des.B @ us + des.Bd @ d, xs, atol=1e-10)
    np.testing.assert_allclose((des.C @ xs + des.Cd @ d)[[0, 2]], r, atol=1e-10)


def test_kalman_gain_is_the_filter_form_of_control_dlqe():
    op, Q, R = cstr_weights()
    s = dict(process_noise_std=1e-2, disturbance_noise_std=1e-1, measurement_noise_std=1e-2)  # variances 1e-4, 1e-2
    des = mc.LinearMPC(op, n_horizon=5, Q=Q, R=R, disturbance_model=CSTR_DISTURBANCES, **s).design(
        plants.cstr(), 1.0, ["c", "h"])
    Aa = np.block([[des.A, des.Bd], [np.zeros((3, 3)), np.eye(3)]])
    Ca = np.hstack([des.C, des.Cd])
    L_pred, _, _ = control.dlqe(Aa, np.eye(6), Ca, np.diag([1e-4] * 3 + [1e-2] * 3), 1e-4 * np.eye(3))
    # dlqe gives the one-step predictor gain; the filter gain used here maps to it through Aa.
    np.testing.assert_allclose(Aa @ des.L, L_pred, rtol=1e-8, atol=1e-12)


def _python_control_first_move(des, x0, xs, us, horizon, u_bounds, x_bounds):
    sysd = des.sysd
    timepts = np.arange(horizon + 1) * sysd.dt
    cost = opt.quadratic_cost(sysd, des.Q, des.R, x0=xs, u0=us)
    terminal = opt.quadratic_cost(sysd, des.P, None, x0=xs)
    constraints = [opt.input_range_constraint(sysd, *u_bounds)]
    if x_bounds is not None:
        constraints.append(opt.state_range_constraint(sysd, *x_bounds))
    res = opt.solve_ocp(sysd, timepts, x0, cost, constraints, terminal_cost=terminal,
                        # ftol 1e-10, not 1e-12: with an objective ~250, 1e-12 asks SLSQP for a relative
                        # change of ~4e-15, at machine precision, and on some CPUs (BLAS rounding) its
                        # line search then stops with "Positive directional derivative" (seen with
                        # scipy 1.13). The comparison below keeps its atol of 1e-4.
                        minimize_method="SLSQP", minimize_options={"ftol": 1e-10, "maxiter": 2000},
                        print_summary=False)
    assert res.success
    return np.atleast_2d(res.inputs)[:, 0]


@pytest.mark.filterwarnings("ignore:At least one constraint is unbounded")
def test_constrained_first_move_matches_python_control_optimal():
    plant = motor()
    op = plant.steady_state(u={"v": 0.0}, guess={"i": 0.0, "w": 0.0})
    horizon = 8
    mpc = mc.LinearMPC(op, n_horizon=horizon, Q=100.0, R=0.01)  # Q on the output w
    des = mpc.design(plant, 0.1, ["w"])
    nd = des.Bd.shape[1]  # the default "auto" disturbance model: an input disturbance on v
    # high current, set-point needing more: the current limit makes the first move interior
    # but far from the LQR move; the second case saturates the voltage.
    for x0, r in (([0.79, -0.05], 0.06), ([0.0, 0.05], -0.08)):
        x0, r = np.array(x0), np.array([r])
        U, ok = mpc.plan(x0, r_dev=r)
        xs, us = des.target(r, np.zeros(nd))
        lqr = us - des.K @ (x0 - xs)
        assert ok and abs(U[0, 0] - lqr[0]) > 0.5  # the constraints matter
        ref = _python_control_first_move(des, x0, xs, us, horizon, ([-1.0], [1.0]), ([-0.8, -np.inf], [0.8, np.inf]))
        np.testing.assert_allclose(U[0], ref, rtol=0, atol=1e-4)


def test_constrained_first_move_matches_python_control_on_the_tanks():
    tanks = plants.two_tanks()
    op = tanks.steady_state(fix={"h2": 4.0}, guess={"h1": 3.0, "u": 1.0})
    horizon = 10
    mpc = mc.LinearMPC(op, n_horizon=horizon, Q=10.0, R=0.1, state_constraints=False)  # Q on the output h2
    des = mpc.design(tanks, 1.0, ["h2"])
    x0, r = np.array([1.0, 1.0]), np.array([-1.5])  # too high and asked to go lower: u hits 0
    U, ok = mpc.plan(x0, r_dev=r)
    xs, us = des.target(r, np.zeros(des.Bd.shape[1]))
    assert ok and U[0, 0] == pytest.approx(-op["u"], abs=1e-9)  # u = 0 exactly
    assert (U[:, 0] > -op["u"] + 1e-3).any()  # ... and not for the whole horizon
    # (a finite, inactive upper bound: SLSQP handles one-sided bounds poorly)
    ref = _python_control_first_move(des, x0, xs, us, horizon, ([-op["u"]], [10.0]), None)
    np.testing.assert_allclose(U[0], ref, rtol=0, atol=1e-4)


def test_cstr_lmpc_is_offset_free_after_the_inlet_flow_step():
    res = experiments.run("cstr-lmpc")
    m = res.metrics().to_dict()
    assert res.status == "ok" and res.metrics().to_dict()["solver"] == {"solves": 50, "failures": 0, "fallbacks": 0, "target_failures": 0}
    assert m["outputs"]["c"]["final_abs_error"] < 1e-3
    assert m["outputs"]["h"]["final_abs_error"] < 1e-3
    # the disturbance was felt (the loop did work), and the F disturbance estimate moved
    assert m["outputs"]["h"]["max_abs_error"] > 1e-2
    assert abs(res.signals["F_disturbance"][-2]) > 1e-3


def test_without_disturbance_model_an_offset_remains():
    res = experiments.run("cstr-lmpc-no-disturbance-model")
    m = res.metrics().to_dict()
    assert res.status == "ok"
    # the textbook result: a constant unmeasured disturbance without a disturbance model
    # leaves a steady offset in the level (and in c)
    assert m["outputs"]["h"]["final_abs_error"] > 1e-2
    assert m["outputs"]["c"]["final_abs_error"] > 1e-3
    tail = res.window(45.0, 50.0).errors[:, 2]
    assert np.ptp(tail) < 1e-3 * np.abs(tail).mean()  # steady, not still converging


def test_tanks_lmpc_stays_feasible_and_tracks():
    res = experiments.run("two_tanks-lmpc")
    m = res.metrics().to_dict()
    assert res.status == "ok" and m["constraints"]["max_violation"] == 0.0
    assert m["inputs"]["u"]["min"] >= 0.0
    assert m["outputs"]["h2"]["final_abs_error"] < 0.05


def test_bad_settings_give_clear_errors():
    op, Q, R = cstr_weights()
    cstr = plants.cstr()
    with pytest.raises(mc.controllers.LinearMPCError, match="not a steady state"):
        mc.LinearMPC({**op, "T": op["T"] + 1.0}, n_horizon=5, Q=Q, R=R).design(cstr, 1.0)
    with pytest.raises(mc.controllers.LinearMPCError, match=r"Q has shape \(2, 2\), expected \(3, 3\)"):
        mc.LinearMPC(op, n_horizon=5, Q=np.eye(2), R=R).design(cstr, 1.0)
    with pytest.raises(mc.controllers.LinearMPCError, match=r"R has 3 diagonal entries, expected 2"):
        mc.LinearMPC(op, n_horizon=5, Q=Q, R=np.ones(3)).design(cstr, 1.0)
    with pytest.raises(mc.controllers.LinearMPCError, match="Q must be positive semidefinite"):
        mc.LinearMPC(op, n_horizon=5, Q=[1.0, -1.0, 1.0], R=R)
    with pytest.raises(mc.controllers.LinearMPCError, match="R must be positive definite"):
        mc.LinearMPC(op, n_horizon=5, Q=Q, R=[1.0, 0.0])
    with pytest.raises(mc.controllers.LinearMPCError, match="Q must be symmetric"):
        mc.LinearMPC(op, n_horizon=5, Q=[[1.0, 0.5, 0], [0, 1, 0], [0, 0, 1]], R=R)
    with pytest.raises(mc.controllers.LinearMPCError, match=r"Q has shape \(3, 2\)"):
        mc.LinearMPC(op, n_horizon=5, Q=np.ones((3, 2)), R=R)
    for n_horizon in (0, -3, 2.5):
        with pytest.raises(mc.controllers.LinearMPCError, match="n_horizon must be a whole number of control periods"):
            mc.LinearMPC(op, n_horizon=n_horizon, Q=Q, R=R)
    with pytest.raises(mc.controllers.LinearMPCError, match=r"unknown LinearMPC setting\(s\) \['horizon_length'\]"):
        mc.LinearMPC(op, n_horizon=5, Q=Q, R=R, horizon_length=3)
    with pytest.raises(mc.controllers.LinearMPCError,
                       match="renamed: process_noise -> process_noise_std; terminal_cost -> terminal_weight"):
        mc.LinearMPC(op, process_noise=1e-4, terminal_cost="lqr")
    with pytest.raises(mc.controllers.LinearMPCError, match="LinearMPC settings must be a LinearMPCSettings"):
        mc.LinearMPC(op, 5)
    with pytest.raises(mc.controllers.LinearMPCError, match="terminal_weight must be 'lqr', a weight or None"):
        mc.LinearMPC(op, terminal_weight="none")
    with pytest.raises(mc.controllers.LinearMPCError, match="not detectable"):
        mc.LinearMPC(op, n_horizon=5, Q=Q, R=R,
                     disturbance_model=mc.DisturbanceModel(inputs=("Tc", "F"), outputs=("c", "T"))).design(cstr, 1.0)
    with pytest.raises(mc.controllers.LinearMPCError, match="not an input"):
        mc.LinearMPC(op, n_horizon=5, Q=Q, R=R, disturbance_model=mc.DisturbanceModel(inputs=("F0",))).design(cstr, 1.0)
    with pytest.raises(mc.controllers.LinearMPCError, match="controlled output"):
        mc.LinearMPC(op, n_horizon=5, Q=Q, R=R).design(cstr, 1.0, ["c", "T", "h"])
    with pytest.raises(mc.controllers.LinearMPCError, match="measurement_noise_std must be > 0"):
        mc.LinearMPC(op, n_horizon=5, Q=Q, R=R, measurement_noise_std=0.0).design(cstr, 1.0)


def motor_outside_its_current_limit():
    plant = motor()
    op = plant.steady_state(u={"v": 0.0}, guess={"i": 0.0, "w": 0.0})
    sc = mc.Scenario(duration=3.0, sample_time=0.1, x0={"i": 5.0, "w": 0.0}, u0={"v": 0.3}, setpoints={"w": 0.05})
    return plant, op, sc


def test_qp_failure_falls_back_to_the_shifted_plan():
    # Start the motor far outside its current limit: no input keeps |i| <= 0.8 at the next
    # sample, the hard-constrained QP is infeasible, and the controller applies its fallback.
    plant, op, sc = motor_outside_its_current_limit()
    mpc = mc.LinearMPC(op, n_horizon=5, Q=100.0, R=0.01, state_constraint_penalty=None)
    res = mc.simulate(plant, mpc, sc)
    ok = res.signals["solver_success"][:-1]  # one entry per controller call (the last sample repeats the last)
    assert ok[0] == 0.0 and mpc.failures == np.sum(ok == 0.0) >= 1
    assert res.series("v")[0] == pytest.approx(0.3)  # no plan yet: the input held
    assert np.all(ok[-10:] == 1.0)  # feasible again once the current has decayed
    assert np.all(np.abs(res.series("v")) <= 1.0)
    # the run completed, but it is not plain "ok": the failed solves are counted and said
    solver = res.metrics().to_dict()["solver"]
    assert res.outcome.completed and not res.ok
    assert solver["failures"] == solver["fallbacks"] == mpc.failures and solver["solves"] == 30
    assert res.status == f"ok with solver trouble: {mpc.failures} of 30 solves failed, {mpc.failures} fallbacks"


def test_soft_state_bounds_keep_the_qp_feasible_and_push_back():
    # The same start with the default soft bounds: every QP solves, the first move drives the
    # current down as hard as the voltage bound allows, and the slack shrinks to zero.
    plant, op, sc = motor_outside_its_current_limit()
    mpc = mc.LinearMPC(op, n_horizon=5, Q=100.0, R=0.01)
    res = mc.simulate(plant, mpc, sc)
    slack = res.signals["state_slack"][:-1]
    assert np.all(res.signals["solver_success"][:-1] == 1.0) and mpc.failures == 0
    assert res.series("v")[0] == pytest.approx(-1.0)
    assert slack[0] > 1.0 and np.all(np.diff(slack[:5]) < 0) and np.all(slack[-10:] < 1e-9)
    assert np.all(np.abs(res.series("i")[15:]) <= 0.8 + 1e-6)


def test_preview_acts_before_a_scheduled_setpoint_change():
    tanks = plants.two_tanks()
    op = tanks.steady_state(fix={"h2": 4.0}, guess={"h1": 3.0, "u": 1.0})
    sc = mc.Scenario(duration=8.0, sample_time=0.1, x0={"h1": op["h1"], "h2": op["h2"]}, u0={"u": op["u"]},
                     setpoints={"h2": [(0.0, 4.0), (5.0, 4.5)]})
    runs = {p: mc.simulate(tanks, mc.LinearMPC(op, n_horizon=30, Q=1.0, R=1.0, preview=p), sc) for p in (False, True)}
    before = runs[False].t < 5.0 - 1e-9
    # without preview nothing moves before the change; with it the input rises ahead of it
    assert np.max(np.abs(runs[False].series("u")[before] - op["u"])) < 1e-9
    assert runs[True].series("u")[before].max() > op["u"] + 1e-2
    # and the preview tracks better (smaller IAE)
    assert runs[True].metrics().to_dict()["outputs"]["h2"]["iae"] < runs[False].metrics().to_dict()["outputs"]["h2"]["iae"]


def test_a_qp_solver_option_of_the_wrong_type_is_named_at_construction():
    op, Q, R = cstr_weights()
    with pytest.raises(mc.controllers.LinearMPCError, match=r"solver_options\['printLevel'\] must be a string for qpoases "
                                                r"\(OT_STRING\), got int 0"):
        mc.LinearMPC(op, n_horizon=5, Q=Q, R=R, solver_options={"printLevel": 0})
    with pytest.raises(mc.controllers.LinearMPCError, match=r"solver_options\['warm_start_primal'\] must be True or False for osqp"):
        mc.LinearMPC(op, n_horizon=5, Q=Q, R=R, solver="osqp", solver_options={"warm_start_primal": "yes"})
    with pytest.raises(mc.controllers.LinearMPCError, match=r"solver_options\['warmstart'\] is not an option of conic plugin 'osqp'"):
        mc.LinearMPC(op, n_horizon=5, Q=Q, R=R, solver="osqp", solver_options={"warmstart": True})
    mc.LinearMPC(op, n_horizon=5, Q=Q, R=R, solver="osqp", solver_options={"osqp": {"verbose": False}})


def test_out_of_reach_setpoint_gives_the_least_squares_target():
    """The motor's current limit |i| <= 0.8 caps the steady speed: i = b w / K, so w <= 0.08
    (v = R i + K w = 0.8008). A set-point w = 0.5 has an exact target at i = 5 (outside); the
    target is then the bounded steady state nearest it."""
    mpc = mc.LinearMPC({"i": 0.0, "w": 0.0, "v": 0.0}, n_horizon=5, Q=[1.0], R=[1e-3])
    des = mpc.design(motor(), 0.05)
    xs, us = des.exact_target(np.array([0.5]), np.zeros(des.Bd.shape[1]))
    assert xs[0] == pytest.approx(5.0, rel=1e-6)
    xs, us = des.target(np.array([0.5]), np.zeros(des.Bd.shape[1]))
    np.testing.assert_allclose(np.concatenate([xs, us]), [0.8, 0.08, 0.8008], atol=1e-7)
    xs, us = des.target(np.array([0.05]), np.zeros(des.Bd.shape[1]))  # within reach: exact
    np.testing.assert_allclose(np.concatenate([xs, us]), [0.5, 0.05, 0.5005], atol=1e-9)
