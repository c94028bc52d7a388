"""Real-time-iteration NMPC: one iteration against an SQP step computed here, convergence to
IPOPT on the same multiple-shooting NLP, compiled against interpreted, offset-free, bad settings."""

import dataclasses

import casadi as ca
import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.controllers.rti import BufferedCall, RTISolver, multiple_shooting_qp
from mfpc_casadi.reproduce.experiments.nmpc import CSTR_NMPC

N_MOVES, M = 4, 2  # a short horizon, two mesh intervals per move: reduced sizes
Q = np.diag([1e4, 0.0, 1e4])
R = np.diag([1e-2, 1e2])
S = np.diag([1.0, 10.0])
P = np.diag([1e3, 1.0, 1e3])
BD = np.array([[0.0], [1.0]])  # one input disturbance, on F


def problem(bounds=None):
    """The CSTR's multiple-shooting QP data, the operating point and the pieces of the test's own NLP."""
    model = plants.cstr()
    op = plants.cstr_operating_point()
    x0 = np.array([op[n] for n in model.state_names])
    u0 = np.array([op[n] for n in model.input_names])
    inf = (np.full(3, -np.inf), np.full(3, np.inf)), (np.full(2, -np.inf), np.full(2, np.inf))
    qp = multiple_shooting_qp(model, BD, N_MOVES, M, 1.0, bounds or inf, (Q, R, S, P), x0, u0)
    return model, qp, x0, u0


def reference_nlp(model, qp, d):
    """The multiple-shooting NLP built here from the model's own RK4: ``(w, g(w), J(w, r), r)``."""
    N, nx, nu = qp.N, qp.nx, qp.nu
    step = model.stepper(1.0 / M, "rk4", qp.substeps)
    w = ca.SX.sym("w", (N + 1) * nx + N_MOVES * nu)
    r = ca.SX.sym("r", N * (nx + nu) + nx + nu)
    x = [w[k * nx:(k + 1) * nx] for k in range(N + 1)]
    u = [w[(N + 1) * nx + j * nu:(N + 1) * nx + (j + 1) * nu] for j in range(N_MOVES)]
    xr = [r[k * nx:(k + 1) * nx] for k in range(N)]
    ur = [r[N * nx + k * nu:N * nx + (k + 1) * nu] for k in range(N)]
    xT, up = r[N * (nx + nu):N * (nx + nu) + nx], r[N * (nx + nu) + nx:]
    gaps = [x[k + 1] - step(x[k], u[k // M] + ca.DM(BD) @ d, model.param_vector()) for k in range(N)]
    J = sum((1.0 / M) * (ca.bilin(ca.DM(Q), x[k + 1] - xr[k], x[k + 1] - xr[k])
                         + ca.bilin(ca.DM(R), u[k // M] - ur[k], u[k // M] - ur[k])) for k in range(N))
    moves = [u[0] - up] + [u[j] - u[j - 1] for j in range(1, N_MOVES)]
    J += sum(ca.bilin(ca.DM(S), mv, mv) for mv in moves) + ca.bilin(ca.DM(P), x[N] - xT, x[N] - xT)
    return w, ca.vertcat(x[0], *gaps), J, r


def references(qp, x_target, u_target, u_prev):
    return qp.references(np.tile(x_target, (qp.N, 1)), np.tile(u_target, (qp.N, 1)), x_target, u_prev)


def test_one_iteration_is_the_gauss_newton_sqp_step():
    model, qp, x0, u0 = problem()
    rng = np.random.default_rng(3)
    w_bar = qp.flat(x0, u0) * (1 + 0.02 * rng.standard_normal(qp.lbw.size))
    d = np.array([0.003])
    x_hat = x0 * np.array([1.02, 1.001, 0.98])
    r = references(qp, x0 * 1.01, u0 * 0.99, u0)
    solver = RTISolver(qp, model.param_vector(), compile=False)
    solver.prepare(w_bar, d)
    sol = solver.feedback(x_hat, d, r)
    assert sol.success and sol.iterations == 1
    # the reference: the equality-constrained Gauss-Newton QP's KKT system, solved with numpy
    w, g, J, rs = reference_nlp(model, qp, ca.DM(d))
    A = np.array(ca.Function("A", [w], [ca.jacobian(g, w)])(w_bar))
    g_bar = np.array(ca.Function("g", [w], [g])(w_bar)).ravel()
    H = np.array(ca.Function("H", [w, rs], [ca.hessian(J, w)[0]])(w_bar, r))
    grad = np.array(ca.Function("dJ", [w, rs], [ca.gradient(J, w)])(w_bar, r)).ravel()
    target = np.concatenate([x_hat, np.zeros(qp.N * qp.nx)])
    n, m = H.shape[0], A.shape[0]
    kkt = np.block([[H, A.T], [A, np.zeros((m, m))]])
    step = np.linalg.solve(kkt, np.concatenate([-grad, target - g_bar]))[:n]
    np.testing.assert_allclose(sol.w, w_bar + step, rtol=0, atol=1e-8 * np.maximum(1, np.abs(w_bar)).max())
    assert np.max(np.abs(sol.w - (w_bar + step)) / np.maximum(1.0, np.abs(w_bar))) < 1e-8


def test_iterations_converge_to_ipopt_on_the_same_nlp():
    model, qp, x0, u0 = problem()
    (x_lo, x_hi), (u_lo, u_hi) = model.bounds_array("state"), model.bounds_array("input")
    bounds = (x_lo, x_hi), (u_lo, np.minimum(u_hi, u0))  # an upper input bound that will be active
    _, qp, _, _ = problem(bounds)
    d = np.array([0.01])
    x_hat = x0 * np.array([1.03, 1.0, 0.97])
    r = references(qp, x0, u0, u0)
    solver = RTISolver(qp, model.param_vector(), max_iterations=25, compile=False)
    solver.prepare(qp.flat(x_hat, u0), d)
    sol = solver.feedback(x_hat, d, r)
    w, g, J, rs = reference_nlp(model, qp, ca.DM(d))
    nlp = ca.nlpsol("ms", "ipopt", {"x": w, "p": rs, "f": J, "g": g},
                    {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-12})
    target = np.concatenate([x_hat, np.zeros(qp.N * qp.nx)])
    ref = nlp(x0=qp.flat(x_hat, u0), p=r, lbx=qp.lbw, ubx=qp.ubw, lbg=target, ubg=target)
    assert nlp.stats()["success"] and sol.success
    w_ipopt = np.array(ref["x"]).ravel()
    assert np.any(np.isclose(w_ipopt[(qp.N + 1) * qp.nx:], np.tile(qp.ubw[-2:], N_MOVES)))  # the bound is active
    assert np.max(np.abs(sol.w - w_ipopt) / np.maximum(1.0, np.abs(w_ipopt))) < 1e-6
    one = RTISolver(qp, model.param_vector(), max_iterations=1, compile=False)
    one.prepare(qp.flat(x_hat, u0), d)
    assert np.max(np.abs(one.feedback(x_hat, d, r).w - w_ipopt)) > 1e-4  # one iteration is not converged


def test_compiled_equals_interpreted_and_falls_back_without_a_compiler(monkeypatch):
    model, qp, x0, u0 = problem()
    d, x_hat = np.array([0.002]), x0 * 1.01
    r = references(qp, x0, u0, u0)
    runs = {}
    for label, compile_ in (("interpreted", False), ("compiled", True)):
        solver = RTISolver(qp, model.param_vector(), max_iterations=3, compile=compile_)
        assert solver.compiled == compile_
        solver.prepare(qp.flat(x0, u0), d)
        runs[label] = solver.feedback(x_hat, d, r).w
    np.testing.assert_allclose(runs["compiled"], runs["interpreted"], rtol=1e-12, atol=1e-12)
    monkeypatch.setenv("CC", "/nonexistent/cc")
    with pytest.warns(mc.controllers.CompilationWarning, match="interpreted"):
        solver = RTISolver(qp, model.param_vector(), max_iterations=3)
    assert not solver.compiled
    solver.prepare(qp.flat(x0, u0), d)
    np.testing.assert_array_equal(solver.feedback(x_hat, d, r).w, runs["interpreted"])


def test_rti_nmpc_is_offset_free_on_the_cstr():
    ctrl = mc.NMPC(dataclasses.replace(CSTR_NMPC, n_horizon=10, method="rti"))
    res = mc.simulate(plants.cstr(), ctrl, plants.cstr_scenario(duration=30.0))
    assert all(e["success"] and e["compiled"] for e in ctrl.solver_log)
    assert all(e["prepare_time"] > 0 and e["feedback_time"] > 0 for e in ctrl.solver_log)
    out = res.metrics().to_dict()["outputs"]
    # the unmeasured +10 % inlet-flow step at 10 min is rejected: no offset 20 min later
    assert out["c"]["final_abs_error"] < 1e-5 and out["h"]["final_abs_error"] < 1e-5
    assert np.nanmax(res.signals["solver_status"]) == 0


@pytest.mark.filterwarnings("ignore::mfpc_casadi.controllers.InfeasibleTargetWarning")
@pytest.mark.filterwarnings("ignore::mfpc_casadi.core.UnusedDisturbanceWarning")
def test_a_failed_qp_is_a_fallback_not_an_exception():
    # a level bound the bounded outflow cannot reach within a control period: the first QP is infeasible
    ctrl = mc.NMPC(dataclasses.replace(CSTR_NMPC, n_horizon=5, method="rti", state_bounds={"h": (0.0, 0.5)},
                                       input_bounds={"F": (0.09, 0.11)}))
    res = mc.simulate(plants.cstr(), ctrl, plants.cstr_scenario(duration=3.0))
    assert not ctrl.solver_log[0]["success"] and ctrl.solver_log[0]["fallback"]
    assert res.signals["solver_status"][0] != 0 and res.signals["fallback"][0] == 1


def test_a_linearization_that_is_not_finite_fails_quietly(capfd):
    # a predicted state outside the model's domain (a level below 0 under a square root) makes the
    # Jacobians NaN: the step fails like a failed QP, and the QP plugin does not print its problem
    model, qp, x0, u0 = problem()
    solver = RTISolver(qp, model.param_vector(), compile=False)
    solver.prepare(qp.flat(x0, u0), np.zeros(1))
    A, b, D, w, t = solver._prepared
    solver._prepared = (np.full_like(A, np.nan), b, D, w, t)
    sol = solver.feedback(x0, np.zeros(1), references(qp, x0, u0, u0))
    assert not sol.success and "not finite" in sol.status and sol.iterations == 0
    assert "Input" not in capfd.readouterr().out


@pytest.mark.parametrize("fields, match", [
    (dict(method="fatrop"), "unknown method 'fatrop'"),
    (dict(method="rti", max_iterations=0), "max_iterations must be an integer >= 1"),
    (dict(method="rti", max_iterations=1.5), "max_iterations must be an integer >= 1"),
    (dict(method="rti", max_iterations=True), "max_iterations must be an integer >= 1"),
    (dict(max_iterations=2), "use method='rti'"),
    (dict(method="rti", qp_solver="gurobi"), "unknown qp_solver 'gurobi'"),
    (dict(method="rti", solver_options={"ipopt.max_iter": 5}), "solver_options"),
    (dict(method="rti", uncertainty={"dH": [-5e4, -6e4]}), "solved by IPOPT"),
])
def test_bad_settings_raise(fields, match):
    with pytest.raises(mc.controllers.NMPCError, match=match):
        mc.NMPCSettings(**fields)


@pytest.mark.parametrize("rti_name, ipopt_name", [("cstr-nmpc-rti", "cstr-nmpc"), ("two_tanks-nmpc-rti", "two_tanks-nmpc")])
def test_the_rti_experiments_are_within_five_percent_of_ipopt(rti_name, ipopt_name):
    from mfpc_casadi.reproduce import experiments
    rti, ipopt = experiments.run(rti_name), experiments.run(ipopt_name)
    assert rti.status == "ok"
    assert np.all(rti.signals["solver_success"][np.isfinite(rti.signals["solver_success"])] == 1)
    iae_rti, iae_ipopt = rti.metrics().to_dict()["outputs"], ipopt.metrics().to_dict()["outputs"]
    for name, out in iae_ipopt.items():
        assert iae_rti[name]["iae"] <= 1.05 * out["iae"], name


def test_the_fused_ekf_update_is_the_numpy_one():
    # the NMPC's compiled one-call update against the filter's numpy steps, from the same state
    ctrl = mc.NMPC(dataclasses.replace(CSTR_NMPC, n_horizon=5, method="rti"))
    res = mc.simulate(plants.cstr(), ctrl, plants.cstr_scenario(duration=2.0))
    fused = ctrl.observer
    assert isinstance(fused.fused_update, BufferedCall)
    numpy_ekf = mc.optimal_control.ExtendedKalmanFilter(fused.transition, fused.H, fused.process_cov, fused.measurement_cov,
                                        fused.z, fused.P)
    rng = np.random.default_rng(5)
    for k in range(12):
        y = res.y_meas[k] * (1 + 1e-3 * rng.standard_normal(3))
        if k % 4 < 3:
            y[k % 4] = np.nan  # each output missing in turn, then none
        if k == 7:
            y[:] = np.nan  # nothing measured: the prediction alone
        u = None if k == 4 else res.u[k] * (1 + 1e-2 * rng.standard_normal(2))  # None: no prediction
        numpy_ekf.z, numpy_ekf.P = fused.z.copy(), fused.P.copy()
        assert fused.update(y, u) and numpy_ekf.update(y, u)
        np.testing.assert_allclose(fused.z, numpy_ekf.z, rtol=1e-12, atol=0)
        np.testing.assert_allclose(fused.P, numpy_ekf.P, rtol=0, atol=1e-12 * np.abs(numpy_ekf.P).max())
    # a breakdown (a NaN input) keeps the last estimate, as the numpy filter does
    z, P = fused.z.copy(), fused.P.copy()
    assert not fused.update(res.y_meas[0], np.array([np.nan, 0.1]))
    np.testing.assert_array_equal(fused.z, z)
    np.testing.assert_array_equal(fused.P, P)


def test_repr_says_the_method_and_the_tree_and_rti_builds_no_collocation_nlp():
    rti = mc.NMPC(dataclasses.replace(CSTR_NMPC, n_horizon=5, method="rti", max_iterations=2))
    assert "method='rti', max_iterations=2, qp_solver='qrqp'" in repr(rti) and "radau" not in repr(rti)
    assert "radau degree 3" in repr(mc.NMPC(CSTR_NMPC)) and "scenario tree" not in repr(mc.NMPC(CSTR_NMPC))
    tree = mc.NMPC(dataclasses.replace(CSTR_NMPC, uncertainty={"dH": [-4e4, -6e4]}, robust_horizon=2))
    assert "scenario tree over dH [-40000.0, -60000.0], robust_horizon=2" in repr(tree)
    mc.simulate(plants.cstr(), rti, plants.cstr_scenario(duration=2.0))
    assert rti.ocp is None and rti.rti_ is not None  # the IPOPT method's NLP is not built for nothing
