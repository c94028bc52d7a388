"""Multi-stage (scenario-tree) robust NMPC: the tree, its OCP, and the closed loop on a mismatched CSTR."""

import dataclasses

import casadi as ca
import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.controllers.multistage import MultiStageOCP, scenario_tree
from mfpc_casadi.reproduce.experiments.nmpc import CSTR_NMPC
from mfpc_casadi.reproduce.robustness import _true_param

DH = plants.CSTR_PARAMS["dH"]
TREE = {"dH": [0.8 * DH, DH, 1.2 * DH]}


def run(settings, scenario):
    ctrl = mc.NMPC(settings)
    return ctrl, mc.simulate(plants.cstr(), ctrl, scenario)


@pytest.fixture(scope="module")
def mismatched():
    """The CSTR whose true heat of reaction is 20 % larger than the model's (the paper's 50-min run)."""
    return _true_param("dH")(plants.cstr_scenario(), 0.2)


# ---------------------------------------------------------------------------- the tree
def test_tree_counts_and_shared_moves():
    tree = scenario_tree({"a": (1.0, 2.0, 3.0), "b": (0.0, 1.0)}, robust_horizon=1)
    assert tree.n_scenarios == 6 and tree.combinations.shape == (6, 2)
    assert tree.shared_groups(0) == [list(range(6))] and tree.shared_groups(1) == [[s] for s in range(6)]
    tree = scenario_tree({"a": (1.0, 2.0, 3.0)}, robust_horizon=2, weights=[1, 1, 1, 1, 1, 1, 1, 1, 2])
    assert tree.n_scenarios == 9
    assert tree.shared_groups(1) == [[0, 1, 2], [3, 4, 5], [6, 7, 8]]
    assert tree.weights[-1] == pytest.approx(0.2) and tree.weights.sum() == pytest.approx(1.0)
    # scenario 5 = branches (1, 2): a = 2 in the first period, then 3 for ever
    assert [tree.values(5, k)[0] for k in range(4)] == [2.0, 3.0, 3.0, 3.0]


def test_non_anticipativity_holds_in_the_solution():
    """R = 2: the first move is every scenario's, the second one is shared by siblings only."""
    plant = plants.cstr()
    op = plants.cstr_operating_point()
    x_op, u_op = np.array([op[n] for n in plant.state_names]), np.array([op[n] for n in plant.input_names])
    i = plant.param_names.index("dH")
    ocp = MultiStageOCP(plant.ode_function, scenario_tree(TREE, robust_horizon=2), [i], [DH], horizon=10.0,
                        n_intervals=10, Q=np.diag([1e4, 0.0, 1e4]), R=np.diag([1e-2, 1e2]),
                        input_bounds=([-np.inf, 0.0], [np.inf, np.inf]))
    sol = ocp.solve(x_op + [0.05, 5.0, 0.01], plant.param_vector(), x_ref=x_op, u_ref=u_op, u_prev=u_op)
    assert sol.success and ocp.n_scenarios == 9
    U = sol.scenario_u_values  # (9, 10, 2)
    assert np.max(np.abs(U[:, 0] - U[0, 0])) < 1e-9
    for group in ([0, 1, 2], [3, 4, 5], [6, 7, 8]):
        assert np.max(np.abs(U[group, 1] - U[group[0], 1])) < 1e-9
    # the constraints bind only where they should: siblings' later moves and cousins' second moves differ
    assert np.max(np.abs(U[0, 1] - U[8, 1])) > 1e-3 and np.max(np.abs(U[0, 2] - U[2, 2])) > 1e-3
    # the representative scenario (nominal at both stages: branches (1, 1)) is what the solution shows
    assert ocp.representative == 4 and np.array_equal(sol.u_values, U[4])


def test_a_tree_of_identical_branches_is_the_nominal_ocp():
    """Three scenarios with the nominal dH each solve the nominal OCP: every plan is the nominal one."""
    plant = plants.cstr()
    op = plants.cstr_operating_point()
    x_op, u_op = np.array([op[n] for n in plant.state_names]), np.array([op[n] for n in plant.input_names])
    kw = dict(horizon=8.0, n_intervals=8, Q=np.diag([1e4, 0.0, 1e4]), R=np.diag([1e-2, 1e2]))
    nominal = mc.optimal_control.CollocationOCP(plant.ode_function, **kw)
    tree = MultiStageOCP(plant.ode_function, scenario_tree({"dH": [DH, DH, DH]}), [plant.param_names.index("dH")],
                         [DH], **kw)
    args = (x_op + [0.05, 5.0, 0.01], plant.param_vector())
    ref, sol = nominal.solve(*args, x_ref=x_op, u_ref=u_op), tree.solve(*args, x_ref=x_op, u_ref=u_op)
    assert np.max(np.abs(sol.scenario_u_values - ref.u_values[None])) < 1e-7
    assert sol.cost == pytest.approx(ref.cost, rel=1e-9)


def cstr_ocp_args(**kw):
    plant = plants.cstr()
    op = plants.cstr_operating_point()
    x_op, u_op = np.array([op[n] for n in plant.state_names]), np.array([op[n] for n in plant.input_names])
    kw = dict(horizon=8.0, n_intervals=8, Q=np.diag([1e4, 0.0, 1e4]), R=np.diag([1e-2, 1e2]), **kw)
    return plant, x_op, u_op, kw


def test_each_scenario_is_the_nominal_transcription_with_its_own_parameters():
    """The tree's cost is the weighted sum of the nominal NLP's costs at each scenario's values of dH."""
    plant, x_op, u_op, kw = cstr_ocp_args()
    i = plant.param_names.index("dH")
    tree = MultiStageOCP(plant.ode_function, scenario_tree(TREE, weights=[1.0, 2.0, 3.0]), [i], [DH], **kw)
    x0 = x_op + [0.03, 3.0, 0.01]
    sol = tree.solve(x0, plant.param_vector(), x_ref=x_op, u_ref=u_op, u_prev=u_op, guess=tree.initial_guess(x0, u_op))
    nominal = mc.optimal_control.CollocationOCP(plant.ode_function, **kw)
    F = ca.Function("F", [nominal.nlp.nlp["x"], nominal.nlp.nlp["p"]], [nominal.nlp.nlp["f"], nominal.nlp.nlp["g"]])
    costs = []
    for s, w_s in enumerate(sol.w.reshape(3, -1)):
        p_s = plant.param_vector().copy()
        p_s[i] = TREE["dH"][s]
        f_s, g_s = F(w_s, nominal.parameter_vector(x0, p_s, x_op, u_op, None, u_op))
        assert np.max(np.abs(np.asarray(g_s))) < 1e-8  # scenario s obeys the model with its own dH
        costs.append(float(f_s))
    assert sol.success and sol.cost == pytest.approx(np.dot([1 / 6, 2 / 6, 3 / 6], costs), rel=1e-10)
    assert len(set(np.round(costs, 6))) == 3  # the scenarios do differ


@pytest.mark.parametrize("offsets", [True, False])
def test_scenario_offsets_make_the_nominal_target_every_scenarios_rest(offsets):
    """At the target, the corrected scenarios stay put at zero cost; the plain ones drift away."""
    plant, x_op, u_op, kw = cstr_ocp_args(rate_weight=np.diag([1.0, 1e3]))
    assert np.max(np.abs(np.asarray(plant.ode_function(x_op, u_op, plant.param_vector())))) < 1e-9  # a nominal steady state
    tree = MultiStageOCP(plant.ode_function, scenario_tree(TREE), [plant.param_names.index("dH")], [DH],
                         scenario_offsets=offsets, **kw)
    sol = tree.solve(x_op, plant.param_vector(), x_ref=x_op, u_ref=u_op, u_prev=u_op,
                     guess=tree.initial_guess(x_op, u_op))
    assert sol.success
    at_rest = bool(np.max(np.abs(sol.scenario_u_values - u_op)) < 1e-6 and sol.cost < 1e-10)
    assert at_rest is offsets


# ---------------------------------------------------------------------------- one scenario = the NMPC
@pytest.mark.parametrize("offsets", [True, False])
def test_one_scenario_is_the_nominal_nmpc(mismatched, offsets):
    short = dataclasses.replace(mismatched, duration=15.0)  # through the F0 step at 10 min
    nom_ctrl, nom = run(CSTR_NMPC, short)
    one_ctrl, one = run(dataclasses.replace(CSTR_NMPC, uncertainty={"dH": [DH]}, scenario_offsets=offsets), short)
    assert isinstance(one_ctrl.ocp, MultiStageOCP) and one_ctrl.ocp.n_scenarios == 1
    assert np.max(np.abs(one.u - nom.u)) < 1e-8
    assert np.max(np.abs(one_ctrl.plan.u_values - nom_ctrl.plan.u_values)) < 1e-8
    assert np.max(np.abs(one_ctrl.plan.x_nodes - nom_ctrl.plan.x_nodes)) < 1e-8


# ---------------------------------------------------------------------------- the mismatched CSTR
def test_the_tree_survives_the_mismatched_cstr_offset_free(mismatched):
    """dH 20 % larger: the tree over 0.8/1/1.2 dH never diverges, is offset-free and has a lower c IAE."""
    nom_ctrl, nom = run(CSTR_NMPC, mismatched)
    tree_ctrl, tree = run(dataclasses.replace(CSTR_NMPC, uncertainty=TREE), mismatched)
    assert tree_ctrl.ocp.n_scenarios == 3
    assert [e["warm"] for e in tree_ctrl.solver_log] == [False] + [True] * (len(tree_ctrl.solver_log) - 1)
    assert tree.outcome.completed and all(e["success"] for e in tree_ctrl.solver_log)
    m_nom, m_tree = nom.metrics().to_dict()["outputs"], tree.metrics().to_dict()["outputs"]
    assert m_tree["c"]["final_abs_error"] < 1e-4 and m_tree["h"]["final_abs_error"] < 1e-4
    assert m_tree["c"]["iae"] < m_nom["c"]["iae"]


def test_the_plain_tree_leaves_an_offset(mismatched):
    """Without the scenario offsets the shared first move is a compromise away from the target."""
    _, plain = run(dataclasses.replace(CSTR_NMPC, uncertainty=TREE, scenario_offsets=False), mismatched)
    assert plain.outcome.completed
    assert plain.metrics().to_dict()["outputs"]["c"]["final_abs_error"] > 1e-4


# ---------------------------------------------------------------------------- settings
@pytest.mark.parametrize("fields,match", [
    (dict(uncertainty={"dH": []}), "at least one finite value"),
    (dict(uncertainty={"dH": [DH, float("nan")]}), "at least one finite value"),
    (dict(uncertainty={"dH": ["big"]}), "list of numbers"),
    (dict(uncertainty=[DH]), "must map parameter names"),
    (dict(uncertainty=TREE, robust_horizon=0), "robust_horizon"),
    (dict(uncertainty=TREE, robust_horizon=21), r"1\.\.n_horizon \(20\)"),
    (dict(uncertainty=TREE, robust_horizon=1.5), "robust_horizon"),
    (dict(uncertainty=TREE, scenario_weights=[1.0, 2.0]), "3 positive numbers"),
    (dict(uncertainty=TREE, scenario_weights=[1.0, 0.0, 1.0]), "3 positive numbers"),
    (dict(scenario_weights=[1.0]), "need an uncertainty"),
    (dict(uncertainty=TREE, scenario_offsets="yes"), "scenario_offsets"),
])
def test_bad_settings_are_rejected(fields, match):
    with pytest.raises(mc.controllers.NMPCError, match=match):
        dataclasses.replace(CSTR_NMPC, **fields)


def test_an_unknown_parameter_is_named_at_reset():
    ctrl = mc.NMPC(dataclasses.replace(CSTR_NMPC, uncertainty={"dh": [DH]}))
    with pytest.raises(mc.controllers.NMPCError, match=r"\['dh'\], not parameters of the model 'cstr'.*'dH'"):
        mc.simulate(plants.cstr(), ctrl, plants.cstr_scenario())  # raised at reset, before any step


def test_the_shipped_multistage_experiment_is_offset_free():
    from mfpc_casadi.reproduce import experiments
    res = experiments.run("cstr-nmpc-multistage")
    out = res.metrics().to_dict()["outputs"]
    assert res.status == "ok" and out["c"]["final_abs_error"] < 1e-8 and out["h"]["final_abs_error"] < 1e-8
    # what it knows beyond the model is in its knowledge column (unequal information is never hidden)
    assert res.metrics().to_dict()["knowledge"] == "full model + ranges of dH"


def test_without_the_disturbance_model_the_plain_tree_is_the_better_one(mismatched):
    """The module docstring's other half: no disturbance model, the plain tree's compromise lowers the c IAE."""
    plain = dataclasses.replace(CSTR_NMPC, disturbance_model=None, uncertainty=TREE, scenario_offsets=False)
    _, nom = run(dataclasses.replace(CSTR_NMPC, disturbance_model=None), mismatched)
    _, tree = run(plain, mismatched)
    c_nom, c_tree = (r.metrics().to_dict()["outputs"]["c"]["iae"] for r in (nom, tree))
    assert tree.outcome.completed and c_tree < 0.8 * c_nom


@pytest.mark.parametrize("index,nominal,match", [([0, 1], [DH], "give as many indices"), ([99], [DH], "out of range")])
def test_bad_tree_arguments_are_rejected(index, nominal, match):
    plant = plants.cstr()
    with pytest.raises(mc.model_free.OptimalControlError, match=match):
        MultiStageOCP(plant.ode_function, scenario_tree(TREE), index, nominal, horizon=4.0, n_intervals=4)


def test_parameters_per_interval_drive_each_interval():
    """dx/dt = p with p = 1, 2, 3, 4 on four intervals of 0.5: x(H) = 0.5 (1 + 2 + 3 + 4) = 5 (collocation is exact)."""
    x, u, p = ca.SX.sym("x"), ca.SX.sym("u"), ca.SX.sym("p")
    problem = mc.optimal_control.TrackingOCP(ca.Function("f", [x, u, p], [p + 0 * u]), horizon=2.0, R=1.0)
    nlp = mc.optimal_control.DirectCollocation(n_intervals=4, interval_parameters=True).transcribe(problem)
    assert nlp.p_slices["p"].stop - nlp.p_slices["p"].start == 4
    pv = np.zeros(nlp.n_params)
    pv[nlp.p_slices["p"]] = [1.0, 2.0, 3.0, 4.0]
    solver = ca.nlpsol("s", "ipopt", nlp.nlp, {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes"})
    w = np.asarray(solver(x0=np.zeros(nlp.n_w), p=pv, lbg=0, ubg=0)["x"]).ravel()
    assert w[nlp.idx_x[:, 0, 0]] == pytest.approx([0.0, 0.5, 1.5, 3.0], abs=1e-9)
    assert w[nlp.idx_xN][0] == pytest.approx(5.0, abs=1e-9)
