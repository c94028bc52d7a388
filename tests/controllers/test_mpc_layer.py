"""The one MPC layer: NMPC and LinearMPC built the same way from the same settings, with the same
disturbance model, detectability check, fallback and signals; the rate weight of the condensed
QP against an independent least-squares solution; the EKF against a hand-written Kalman filter."""

import dataclasses

import casadi as ca
import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.controllers.mpc_common import Fallback, LeastSquaresTarget
from mfpc_casadi.core import signals
from mfpc_casadi.reproduce.experiments.nmpc import CSTR_NMPC

CSTR_DISTURBANCES = mc.DisturbanceModel(inputs=("F",), outputs=("c", "T"))


def motor():
    """A user plant written here: a DC motor, speed w controlled by the voltage v."""
    return mc.Plant(name="dc_motor", states=["i", "w"], inputs=["v"],
                    params={"R": 1.0, "L": 0.5, "K": 0.01, "J": 0.01, "b": 0.1},
                    ode=lambda x, u, p: {"i": (u.v - p.R * x.i - p.K * x.w) / p.L,
                                         "w": (p.K * x.i - p.b * x.w) / p.J},
                    outputs=["w"], bounds={"v": (-10.0, 10.0)})


def motor_scenario():
    """Speed steps 0 -> 0.5 -> 0.3 and an unmeasured 20 % friction step at t = 5."""
    return mc.Scenario(duration=20.0, sample_time=0.05, control_period=0.1, x0={"i": 0.0, "w": 0.0},
                       u0={"v": 0.0}, setpoints={"w": [(0.0, 0.5), (10.0, 0.3)]},
                       disturbances=[mc.ParameterStep("b", 5.0, 0.12)])


# ---------------------------------------------------------------- one dictionary builds both
@pytest.mark.parametrize("case", ["cstr", "dc_motor"])
def test_the_same_settings_dictionary_builds_nmpc_and_linear_mpc(case):
    if case == "cstr":
        plant, op, scenario = plants.cstr(), plants.cstr_operating_point(), plants.cstr_scenario()
        common = dict(n_horizon=10, Q=[1e4, 0.0, 1e4], R=[1e-2, 1e2], disturbance_model=CSTR_DISTURBANCES,
                      process_noise_std=[1e-4, 1e-2, 1e-4], disturbance_noise_std=[1e-2, 1e-2, 1e-1],
                      measurement_noise_std=[1e-3, 1e-2, 1e-3])
    else:
        plant, scenario = motor(), motor_scenario()
        op = plant.steady_state(u={"v": 0.0}, guess={"i": 0.0, "w": 0.0})
        common = dict(n_horizon=20, Q=1e3, R=1e-2, disturbance_model="auto", disturbance_noise_std=0.1,
                      measurement_noise_std=1e-3, preview=False)
    runs = {}
    for ctrl in (mc.NMPC(**common), mc.LinearMPC(op, **common)):
        res = mc.simulate(plant, ctrl, scenario)
        assert res.ok, (ctrl.name, res.status)
        for field, value in common.items():  # the same settings, read back from either controller
            assert getattr(ctrl.settings, field) is value
        runs[ctrl.name] = (ctrl, res)
    for name, (ctrl, res) in runs.items():
        for y in res.output_names:
            if y in scenario.setpoints:  # every set-point reached: offset-free despite the disturbance
                assert max(res.segment_final_errors(y)) < 1e-6, (case, name, y, res.segment_final_errors(y))
        assert ctrl.horizon == pytest.approx(common["n_horizon"] * scenario.control_period)
    # and the two controllers estimated the same disturbances
    nmpc, lmpc = runs["NMPC"][0], runs["LinearMPC"][0]
    assert nmpc.design_.disturbance_model == lmpc.design_.disturbance_model
    if case == "dc_motor":
        assert nmpc.design_.disturbance_model == mc.DisturbanceModel(inputs=("v",))


def test_both_settings_classes_extend_the_shared_base():
    shared = [f.name for f in dataclasses.fields(mc.MPCSettings)]
    assert shared[:4] == ["n_horizon", "Q", "R", "rate_weight"]
    for cls in (mc.NMPCSettings, mc.LinearMPCSettings):
        assert issubclass(cls, mc.MPCSettings)
        assert [f.name for f in dataclasses.fields(cls)][:len(shared)] == shared
    nmpc, lmpc = mc.NMPCSettings(), mc.LinearMPCSettings()
    different = [name for name in shared if getattr(nmpc, name) != getattr(lmpc, name)]
    assert different == ["terminal_weight"]  # None for NMPC, "lqr" for LinearMPC: every other default is shared
    assert (nmpc.terminal_weight, lmpc.terminal_weight, nmpc.disturbance_model) == (None, "lqr", "auto")
    assert issubclass(mc.controllers.NMPCError, mc.controllers.MPCError) and issubclass(mc.controllers.LinearMPCError, mc.controllers.MPCError)


@pytest.mark.parametrize("build, cls", [
    (lambda **kw: mc.NMPC(**kw), mc.NMPCSettings),
    (lambda **kw: mc.LinearMPC(plants.cstr_operating_point(), **kw), mc.LinearMPCSettings),
])
def test_unknown_keywords_are_rejected_naming_the_valid_fields(build, cls):
    with pytest.raises(cls._error) as info:
        build(n_horizon=5, no_such_setting=1)
    message = str(info.value)
    assert "no_such_setting" in message
    for field in dataclasses.fields(cls):
        assert field.name in message
    # a retired name says what it is called now
    for old, new in (("horizon", "n_horizon"), ("input_rate_weight", "rate_weight"),
                     ("measurement_noise", "measurement_noise_std"), ("input_disturbances", "disturbance_model")):
        with pytest.raises(cls._error, match=f"{old} -> {new}"):
            build(**{old: 1})


# ---------------------------------------------------------------- disturbance model
def test_disturbance_model_auto_none_or_explicit_in_both():
    cstr, op = plants.cstr(), plants.cstr_operating_point()
    scenario = plants.cstr_scenario(duration=2.0)
    auto = mc.DisturbanceModel(inputs=("Tc", "F"), outputs=("c",))  # the Hautus test's choice at the operating point
    for setting, expected in (("auto", auto), (None, mc.DisturbanceModel()), (CSTR_DISTURBANCES, CSTR_DISTURBANCES)):
        nmpc = mc.NMPC(n_horizon=5, Q=[1e4, 0.0, 1e4], R=[1e-2, 1e2], disturbance_model=setting)
        res = mc.simulate(cstr, nmpc, scenario)
        lmpc = mc.LinearMPC(op, n_horizon=5, Q=[1e4, 0.0, 1e4], R=[1e-2, 1e2], disturbance_model=setting)
        lmpc.design(cstr, 1.0, ["c", "h"])
        assert nmpc.design_.disturbance_model == lmpc.design_.disturbance_model == expected
        assert lmpc.design_.Bd.shape == (3, expected.size) and nmpc.design_.Bd_u.shape == (2, expected.size)
        assert sorted(k for k in res.signals if k.endswith("_disturbance")) == sorted(
            signals.disturbance(n) for n in expected.names)
    # the default is "auto" in both
    lmpc = mc.LinearMPC(op, Q=[1e4, 0.0, 1e4], R=[1e-2, 1e2])
    assert lmpc.design(cstr, 1.0, ["c", "h"]).disturbance_model == auto


def test_the_detectability_check_is_one_check_with_one_message():
    cstr, op = plants.cstr(), plants.cstr_operating_point()
    integrating = mc.DisturbanceModel(outputs=("c", "T", "h"))  # an output disturbance on the level h: no
    with pytest.raises(mc.controllers.NMPCError) as nmpc_error:
        mc.simulate(cstr, mc.NMPC(disturbance_model=integrating), plants.cstr_scenario(duration=1.0))
    with pytest.raises(mc.controllers.LinearMPCError) as lmpc_error:
        mc.LinearMPC(op, disturbance_model=integrating).design(cstr, 1.0, ["c", "h"])
    assert str(nmpc_error.value) == str(lmpc_error.value)
    assert "is not detectable" in str(nmpc_error.value)
    too_many = mc.DisturbanceModel(inputs=("Tc", "F"), outputs=("c", "T"))
    with pytest.raises(mc.controllers.NMPCError) as nmpc_error:
        mc.simulate(cstr, mc.NMPC(disturbance_model=too_many), plants.cstr_scenario(duration=1.0))
    with pytest.raises(mc.controllers.LinearMPCError) as lmpc_error:
        mc.LinearMPC(op, disturbance_model=too_many).design(cstr, 1.0, ["c", "h"])
    assert str(nmpc_error.value) == str(lmpc_error.value)
    assert "4 disturbances for 3 measured output(s)" in str(nmpc_error.value)


# ---------------------------------------------------------------- weights
def linear_plant():
    """Two states, two inputs, both states measured; no bounds."""
    return mc.Plant("lin2", ["x1", "x2"], ["u1", "u2"], {},
                    ode=lambda x, u, p: {"x1": -x.x1 + 0.5 * x.x2 + u.u1, "x2": -2.0 * x.x2 + u.u1 + 0.3 * u.u2})


def brute_force_plan(des, S, P, x0, xs, us, u_prev, N):
    """The condensed QP's unconstrained optimum as a least-squares problem, from the cost itself.

    The cost ``sum_{k=1}^{N-1} |x_k - xs|_Q + |x_N - xs|_P + sum_k |u_k - us|_R + |u_k - u_(k-1)|_S``
    (``u_(-1) = u_prev``) is a sum of squares of residuals affine in ``U``; their Jacobian is
    read off column by column by simulating the model.
    """
    nu = des.B.shape[1]
    LQ, LP, LR, LS = (np.linalg.cholesky(M + 1e-300 * np.eye(M.shape[0])).T for M in (des.Q, P, des.R, S))

    def residuals(U):
        U = U.reshape(N, nu)
        x, out, prev = x0.copy(), [], u_prev
        for k in range(N):
            out += [LR @ (U[k] - us), LS @ (U[k] - prev)]
            prev = U[k]
            x = des.A @ x + des.B @ U[k]
            out.append((LQ if k < N - 1 else LP) @ (x - xs))
        return np.concatenate(out)

    r0 = residuals(np.zeros(N * nu))
    M = np.column_stack([residuals(e) - r0 for e in np.eye(N * nu)])
    return np.linalg.lstsq(M, -r0, rcond=None)[0].reshape(N, nu)


def test_linear_mpc_rate_weight_matches_a_brute_force_least_squares_solution():
    plant = linear_plant()
    op = {"x1": 0.0, "x2": 0.0, "u1": 0.0, "u2": 0.0}
    S, P, N = np.array([[1.0, 0.2], [0.2, 0.5]]), np.diag([3.0, 1.0]), 6
    settings = dict(n_horizon=N, Q=[2.0, 1.0], R=[0.3, 0.5], terminal_weight=P, disturbance_model=None,
                    state_constraints=False)
    mpc = mc.LinearMPC(op, rate_weight=S, **settings)
    des = mpc.design(plant, 0.5)
    assert np.array_equal(des.P, P) and np.array_equal(des.rate_weight, S)
    x0, r, u_prev = np.array([1.0, -0.5]), np.array([0.4, -0.2]), np.array([0.7, -1.2])
    xs, us = des.target(r, np.zeros(0))
    U, ok = mpc.plan(x0, r_dev=r, u_prev=u_prev)
    ref = brute_force_plan(des, S, P, x0, xs, us, u_prev, N)
    assert ok
    np.testing.assert_allclose(U, ref, rtol=0, atol=1e-8)
    # the rate weight matters, and so does the previous input it starts from
    plain = mc.LinearMPC(op, **settings)
    plain.design(plant, 0.5)
    without, _ = plain.plan(x0, r_dev=r)
    assert np.max(np.abs(without - U)) > 0.05
    other, _ = mpc.plan(x0, r_dev=r, u_prev=np.zeros(2))
    assert np.max(np.abs(other - U)) > 0.05
    np.testing.assert_allclose(other, brute_force_plan(des, S, P, x0, xs, us, np.zeros(2), N), rtol=0, atol=1e-8)


def test_linear_mpc_rate_weight_starts_from_the_input_applied_before():
    plant = motor()
    op = plant.steady_state(u={"v": 0.0}, guess={"i": 0.0, "w": 0.0})
    sc = mc.Scenario(duration=0.3, sample_time=0.1, x0={"i": 0.0, "w": 0.0}, u0={"v": 3.0}, setpoints={"w": 0.2})
    settings = dict(n_horizon=8, Q=100.0, R=0.01, rate_weight=1.0, disturbance_model=None)
    res = mc.simulate(plant, mc.LinearMPC(op, **settings), sc)
    mpc = mc.LinearMPC(op, **settings)
    mpc.design(plant, 0.1, ["w"])
    first, _ = mpc.plan(np.zeros(2), r_dev=[0.2], u_prev=[3.0])  # the run starts at the operating state
    assert res.u[0, 0] == pytest.approx(first[0, 0], abs=1e-9)
    assert abs(first[0, 0] - mpc.plan(np.zeros(2), r_dev=[0.2])[0][0, 0]) > 0.1


def test_terminal_weight_lqr_none_or_a_matrix():
    cstr, op = plants.cstr(), plants.cstr_operating_point()
    Q, R = [1e4, 0.0, 1e4], [1e-2, 1e2]
    lqr = mc.LinearMPC(op, Q=Q, R=R).design(cstr, 1.0, ["c", "h"])
    none = mc.LinearMPC(op, Q=Q, R=R, terminal_weight=None).design(cstr, 1.0, ["c", "h"])
    given = mc.LinearMPC(op, Q=Q, R=R, terminal_weight=np.diag([1.0, 2.0, 3.0])).design(cstr, 1.0, ["c", "h"])
    np.testing.assert_array_equal(none.P, none.Q)  # x_N weighed like the other predicted states
    np.testing.assert_array_equal(given.P, np.diag([1.0, 2.0, 3.0]))
    A, B = lqr.A, lqr.B  # the discrete Riccati equation
    P = lqr.P
    residual = A.T @ P @ A - P - A.T @ P @ B @ np.linalg.solve(lqr.R + B.T @ P @ B, B.T @ P @ A) + lqr.Q
    assert np.max(np.abs(residual)) < 1e-6 * np.max(np.abs(lqr.P))
    # NMPC: the continuous-time Riccati matrix of the model linearized at the initial point
    nmpc = mc.NMPC(dataclasses.replace(CSTR_NMPC, n_horizon=10, terminal_weight="lqr"))
    res = mc.simulate(cstr, nmpc, plants.cstr_scenario())
    Ac, Bc = cstr.jacobians(op, op)
    des = nmpc.design_
    Pc = des.terminal_weight
    care = Ac.T @ Pc + Pc @ Ac - Pc @ Bc @ np.linalg.solve(des.R, Bc.T @ Pc) + des.Q
    assert np.max(np.abs(care)) < 1e-6 * np.max(np.abs(Pc))
    assert res.ok and res.metrics().to_dict()["outputs"]["h"]["final_abs_error"] < 1e-6
    # Q weighs the outputs: on the CSTR (outputs = states) the state weight is Q itself
    np.testing.assert_array_equal(des.Q, np.diag(Q))
    np.testing.assert_array_equal(lqr.Q, np.diag(Q))


def test_q_weighs_the_outputs_of_a_plant_whose_outputs_are_not_all_states():
    tanks = plants.two_tanks()
    op = tanks.steady_state(fix={"h2": 4.0}, guess={"h1": 3.0, "u": 1.0})
    des = mc.LinearMPC(op, Q=2.5, R=1.0).design(tanks, 1.0)
    np.testing.assert_array_equal(des.Q, np.diag([0.0, 2.5]))  # C' Q C with y = h2
    with pytest.raises(mc.controllers.LinearMPCError, match="Q has 2 diagonal entries, expected 1"):
        mc.LinearMPC(op, Q=[0.0, 1.0], R=1.0).design(tanks, 1.0)


# ---------------------------------------------------------------- fallback and signals
def test_the_fallback_walks_the_last_plan_then_holds():
    fb = Fallback()
    assert fb.failed(np.array([1.0]))[0] == 1.0 and fb.solution is None
    plan = np.array([[2.0], [3.0], [4.0]])
    assert fb.succeeded(plan, solution="sol")[0] == 2.0
    assert [fb.failed(np.array([9.0]))[0] for _ in range(3)] == [3.0, 4.0, 9.0]  # shifted, shifted, used up: hold
    assert fb.moves is None and fb.solution is None
    assert isinstance(mc.NMPC().fallback, Fallback)
    assert isinstance(mc.LinearMPC(plants.cstr_operating_point()).fallback, Fallback)


def test_both_mpcs_log_the_same_signal_names():
    cstr, op = plants.cstr(), plants.cstr_operating_point()
    scenario = plants.cstr_scenario(duration=3.0)
    common = dict(n_horizon=5, Q=[1e4, 0.0, 1e4], R=[1e-2, 1e2], disturbance_model=CSTR_DISTURBANCES)
    names = {}
    for ctrl in (mc.NMPC(**common), mc.LinearMPC(op, **common)):
        names[ctrl.name] = set(mc.simulate(cstr, ctrl, scenario).signals)
    expected = {*(signals.state_estimate(x) for x in cstr.state_names),
                *(signals.disturbance(n) for n in CSTR_DISTURBANCES.names),
                *(signals.input_target(u) for u in cstr.input_names),
                *(signals.missing(y) for y in cstr.output_names), signals.ESTIMATOR_OK, *signals.SOLVER_HEALTH}
    assert names["NMPC"] == expected | {signals.SOLVER_STATUS, signals.SOLVER_ITERATIONS}
    assert names["LinearMPC"] == expected | {signals.STATE_SLACK}


# ---------------------------------------------------------------- observers
def test_ekf_on_a_linear_model_is_the_kalman_filter():
    rng = np.random.default_rng(3)
    A = np.array([[0.9, 0.2, 0.0], [0.0, 0.8, 0.1], [0.0, 0.0, 1.0]])  # the last state: a disturbance
    B = np.array([[0.0], [0.5], [0.0]])
    H = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 1.0]])
    Qn, Rn = np.diag([1e-3, 2e-3, 1e-2]), np.diag([1e-2, 4e-2])
    z, u = ca.SX.sym("z", 3), ca.SX.sym("u", 1)
    zn = ca.DM(A) @ z + ca.DM(B) @ u
    ekf = mc.optimal_control.ExtendedKalmanFilter(ca.Function("lin", [z, u], [zn, ca.jacobian(zn, z)]), H, Qn, Rn,
                                  z0=np.zeros(3), P0=np.eye(3))
    # the textbook Kalman filter, written out (standard covariance update, not Joseph's)
    zk, Pk = np.zeros(3), np.eye(3)
    for k in range(60):
        uk = rng.normal(size=1)
        y = rng.normal(size=2)
        if k % 7 == 3:
            y[1] = np.nan  # a dropout: only the measured rows correct
        if k > 0:
            zk, Pk = A @ zk + B @ uk, A @ Pk @ A.T + Qn
        ok = np.isfinite(y)
        Hk, Rk = H[ok], Rn[np.ix_(ok, ok)]
        K = Pk @ Hk.T @ np.linalg.inv(Hk @ Pk @ Hk.T + Rk)
        zk, Pk = zk + K @ (y[ok] - Hk @ zk), (np.eye(3) - K @ Hk) @ Pk
        assert ekf.update(y, uk if k > 0 else None)
        np.testing.assert_allclose(ekf.z, zk, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(ekf.P, Pk, rtol=1e-9, atol=1e-12)
    # a breakdown (here: an infinite Jacobian) keeps the last estimate
    bad = mc.optimal_control.ExtendedKalmanFilter(ca.Function("bad", [z, u], [zn, ca.DM.inf(3, 3)]), H, Qn, Rn, zk, Pk)
    assert not bad.update(np.zeros(2), np.zeros(1))
    np.testing.assert_array_equal(bad.z, zk)


def test_steady_state_kalman_filter_skips_incomplete_measurements():
    kf = mc.optimal_control.SteadyStateKalmanFilter(A=[[0.5]], B=[[1.0]], C=[[1.0]], L=[[0.5]], z0=[1.0])
    kf.predict([1.0])
    assert kf.z.tolist() == [1.5]
    assert kf.correct([2.5]) and kf.z.tolist() == [2.0]
    assert not kf.correct([np.nan]) and kf.z.tolist() == [2.0]


def test_nmpc_uses_the_observer_module():
    nmpc = mc.NMPC(n_horizon=5, Q=[1e4, 0.0, 1e4], R=[1e-2, 1e2], disturbance_model=CSTR_DISTURBANCES)
    res = mc.simulate(plants.cstr(), nmpc, plants.cstr_scenario(duration=1.0))
    assert isinstance(nmpc.observer, mc.optimal_control.ExtendedKalmanFilter)
    np.testing.assert_array_equal(res.signals["c_hat"][-2], nmpc.observer.z[0])


def test_collocation_ocp_from_a_problem_and_a_transcription():
    x, u = ca.SX.sym("x"), ca.SX.sym("u")
    f = ca.Function("f", [x, u, ca.SX.sym("p", 0)], [-x + u])
    problem = mc.optimal_control.TrackingOCP(f, horizon=2.0, Q=1.0, R=0.1, rate_weight=0.5, input_bounds=([-0.4], [0.4]))
    method = mc.optimal_control.DirectCollocation(n_intervals=8, degree=2, scheme="legendre", intervals_per_input=2)
    a = mc.optimal_control.CollocationOCP.from_problem(problem, method).solve([1.0], u_prev=[0.2])
    b = mc.optimal_control.CollocationOCP(f, 2.0, 8, degree=2, scheme="legendre", intervals_per_input=2, Q=1.0, R=0.1,
                          rate_weight=0.5, input_bounds=([-0.4], [0.4])).solve([1.0], u_prev=[0.2])
    assert a.success and np.array_equal(a.w, b.w) and a.u_values.shape == (4, 1)
    with pytest.raises(mc.model_free.OptimalControlError, match="a rate weight needs piecewise-constant inputs"):
        mc.optimal_control.CollocationOCP.from_problem(problem, dataclasses.replace(method, input_mode="collocated",
                                                                    intervals_per_input=1))
    with pytest.raises(mc.model_free.OptimalControlError, match="n_intervals must be a positive integer"):
        mc.optimal_control.DirectCollocation(n_intervals=0)
    with pytest.raises(mc.model_free.OptimalControlError, match=r"rate_weight has shape \(2, 2\), expected \(1, 1\)"):
        mc.optimal_control.TrackingOCP(f, 1.0, rate_weight=np.eye(2))


def test_horizon_is_a_time_and_n_horizon_a_count():
    nmpc, lmpc = mc.NMPC(n_horizon=7), mc.LinearMPC(plants.cstr_operating_point(), n_horizon=7)
    assert nmpc.horizon is None and lmpc.horizon is None  # no control period yet
    lmpc.design(plants.cstr(), 0.5, ["c", "h"])
    assert lmpc.horizon == 3.5
    with pytest.raises(AttributeError):
        lmpc.horizon = 2.0
    with pytest.raises(mc.controllers.NMPCError, match="n_horizon must be a whole number"):
        mc.NMPC(n_horizon=2.5)


def test_bounds_and_controlled_outputs_are_settings_of_both():
    cstr, op = plants.cstr(), plants.cstr_operating_point()
    common = dict(n_horizon=5, Q=[1e4, 0.0, 1e4], R=[1e-2, 1e2], disturbance_model=CSTR_DISTURBANCES,
                  input_bounds={"F": (0.0, 0.105)}, state_bounds={"h": (0.0, 0.8)}, controlled_outputs=("c", "h"))
    nmpc = mc.NMPC(**common)
    res = mc.simulate(cstr, nmpc, plants.cstr_scenario(duration=2.0))
    assert res.ok and nmpc.design_.controlled == (0, 2)
    lmpc = mc.LinearMPC(op, **common)
    mc.simulate(cstr, lmpc, plants.cstr_scenario(duration=2.0))
    for des in (nmpc.design_, lmpc.design_):
        assert des.u_bounds[1][1] == 0.105 and des.x_bounds[1][2] == 0.8 and des.controlled == (0, 2)
    # the tighter bound binds: a high level asks for more outflow than 0.105
    U, ok = lmpc.plan(np.array([0.0, 0.0, 0.1]))
    assert ok and U[0, 1] == pytest.approx(0.105 - op["F"], abs=1e-9)
    with pytest.raises(mc.controllers.NMPCError, match="as many controlled outputs as inputs"):
        mc.simulate(cstr, mc.NMPC(controlled_outputs=("c",)), plants.cstr_scenario(duration=1.0))
    with pytest.raises(mc.controllers.LinearMPCError, match=r"infeasible input bounds for \['F'\]"):
        mc.LinearMPC(op, input_bounds={"F": (0.2, 0.1)}).design(cstr, 1.0, ["c", "h"])
    with pytest.raises(mc.controllers.MPCError, match=r"controlled output\(s\) \['y'\] are not measured outputs"):
        mc.LinearMPC(op, controlled_outputs=("y",)).design(cstr, 1.0)


# ---------------------------------------------------------------- the least-squares target
def test_least_squares_target_is_the_constrained_optimum_when_no_exact_target_exists():
    """x1' = -x1 + u1 + u2, x2' = -2 x2 + u2, y = x, u in [0, 1]: the set-points (3, 2) are out
    of reach (x2 = u2 / 2 <= 0.5); the optimum is checked against scipy's SLSQP."""
    import scipy.optimize

    z, tp = ca.SX.sym("z", 4), ca.SX.sym("tp", 2)
    res = ca.vertcat(-z[0] + z[2] + z[3], -2 * z[1] + z[3], z[0] - tp[0], z[1] - tp[1])
    lo, hi = np.array([-np.inf, -np.inf, 0.0, 0.0]), np.array([np.inf, np.inf, 1.0, 1.0])
    w, sp = np.array([1.0, 4.0]), np.array([3.0, 2.0])
    zs, found = LeastSquaresTarget(ca.Function("r", [z, tp], [res]), 2, w, lo, hi).solve(sp, np.zeros(4))
    ref = scipy.optimize.minimize(
        lambda v: w @ (v[:2] - sp) ** 2, np.full(4, 0.5), method="SLSQP", bounds=list(zip(lo, hi)),
        constraints={"type": "eq", "fun": lambda v: [-v[0] + v[2] + v[3], -2 * v[1] + v[3]]},
        options={"ftol": 1e-14, "maxiter": 500})
    assert found and ref.success
    np.testing.assert_allclose(zs, ref.x, atol=1e-6)
    np.testing.assert_allclose(zs, [2.0, 0.5, 1.0, 1.0], atol=1e-8)  # both inputs at their upper bound


def test_least_squares_target_equals_the_exact_one_when_that_exists():
    mpc = mc.NMPC(CSTR_NMPC)
    mc.simulate(plants.cstr(), mpc, dataclasses.replace(plants.cstr_scenario(), duration=1.0, disturbances=()))
    target = mpc.design_.target
    x_op = plants.cstr_operating_point()
    guess = np.array([x_op[n] for n in (*target.model.state_names, *target.model.input_names)])
    sp, d = guess[[0, 2]] * np.array([1.01, 0.99]), np.array([0.002, -0.01, 0.5])
    zs, ok, _ = target.solve(sp, d, guess)
    assert ok
    z_ls, found = target.least_squares.solve(np.concatenate([target.p, d, sp]), guess)
    assert found
    np.testing.assert_allclose(z_ls, zs, rtol=1e-8, atol=1e-8)
