"""Nonlinear MPC: offset-free CSTR, the offset without a disturbance model, the noisy tanks,
warm starts, solver failures and bad settings."""

import dataclasses

import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.controllers.base import Controller
from mfpc_casadi.controllers.nmpc import NMPC, NMPCError, NMPCSettings
from mfpc_casadi.core import signals
from mfpc_casadi.reproduce import experiments
from mfpc_casadi.reproduce.experiments.nmpc import CSTR_NMPC, TANKS_CONTROL_PERIOD, TANKS_NMPC


@pytest.fixture(scope="module")
def cstr_runs():
    return {name: experiments.run(name) for name in ("cstr-nmpc", "cstr-nmpc-no-disturbance-model")}


def test_cstr_nmpc_is_offset_free_after_the_inlet_flow_step(cstr_runs):
    res = cstr_runs["cstr-nmpc"]
    m = res.metrics().to_dict()
    assert res.status == "ok" and m["controller"] == "NMPC" and m["knowledge"] == "full model"
    assert m["outputs"]["c"]["final_abs_error"] < 1e-3
    assert m["outputs"]["h"]["final_abs_error"] < 1e-3
    # the step did disturb the loop (the level rose ~6.6 cm in the minute before the next move)
    assert m["outputs"]["h"]["max_abs_error"] > 0.03
    assert np.all(res.series("solver_success")[::10][:-1] == 1)
    # the disturbance estimate of the outflow channel converged to the inlet-flow change, -0.01
    assert res.series(signals.disturbance("F"))[-2] == pytest.approx(-0.01, abs=1e-4)


def test_cstr_nmpc_without_disturbance_model_keeps_an_offset(cstr_runs):
    res = cstr_runs["cstr-nmpc-no-disturbance-model"]
    m = res.metrics().to_dict()
    assert res.status == "ok"
    offset = m["outputs"]["h"]["final_abs_error"]
    assert offset > 0.05  # the textbook result: a steady level offset, far above the 1e-3 above
    e = res.errors[:, res.output_names.index("h")]
    # it is a steady offset, not a slow transient: the same at 40 and at 50 min
    assert abs(e[400]) == pytest.approx(abs(e[-1]), rel=1e-3)
    assert not any(name.endswith("_disturbance") for name in res.signals)


@pytest.mark.parametrize("changes, disturbances", [
    ({"disturbance_model": "auto"}, (("Tc", "F"), ("c",))),  # chosen by the Hautus test
    ({"scheme": "legendre"}, (("F",), ("c", "T"))),
    ({"degree": 2, "intervals_per_period": 2, "rate_weight": [1e-2, 1e2]}, (("F",), ("c", "T"))),
])
def test_cstr_nmpc_variants_stay_offset_free(changes, disturbances):
    ctrl = NMPC(dataclasses.replace(CSTR_NMPC, **changes))
    res = mc.simulate(plants.cstr(), ctrl, plants.cstr_scenario())
    m = res.metrics().to_dict()
    assert ctrl.design_.disturbance_model == mc.DisturbanceModel(*disturbances)
    assert [f"{n}_disturbance" for n in (*disturbances[0], *disturbances[1])] == [
        name for name in res.signals if name.endswith("_disturbance")]
    assert m["outputs"]["c"]["final_abs_error"] < 1e-3 and m["outputs"]["h"]["final_abs_error"] < 1e-3
    assert all(entry["success"] for entry in ctrl.solver_log)


def test_warm_start_with_duals_cuts_iterations():
    counts = {}
    for mode in (True, "primal", False):
        ctrl = NMPC(dataclasses.replace(CSTR_NMPC, warm_start=mode))
        mc.simulate(plants.cstr(), ctrl, plants.cstr_scenario(duration=25.0))
        counts[mode] = np.array([entry["iterations"] for entry in ctrl.solver_log])
        assert all(entry["success"] for entry in ctrl.solver_log)
    # after the disturbance (t >= 11): primal-dual warm starts need clearly fewer iterations;
    # a primal-only warm start does not help (DESIGN §4)
    assert counts[True][11:].mean() < 0.75 * counts[False][11:].mean()
    assert counts["primal"][11:].mean() > 0.9 * counts[False][11:].mean()


def test_tanks_nmpc_on_the_perturbed_noisy_plant_over_five_seeds():
    exp = experiments.get("two_tanks-nmpc")
    for seed in range(5):
        res = exp.run(seed=seed)
        assert res.status == "ok"
        assert np.all((res.x >= 0.0) & (res.x <= 10.0)), f"seed {seed}: a level left [0, 10]"
        assert np.all(res.u >= 0.0)
        errors = res.segment_final_errors("h2")
        assert len(errors) == 4 and max(errors) < 0.05, (seed, errors)
        assert np.all(res.series("solver_success")[::10][:-1] == 1)


def test_setpoint_preview_anticipates_the_step():
    scenario = plants.two_tanks_scenario(nabla=0.0, noise_std=0.0, control_period=TANKS_CONTROL_PERIOD)
    scenario = dataclasses.replace(scenario, duration=110.0)
    runs = {p: mc.simulate(plants.two_tanks(), NMPC(dataclasses.replace(TANKS_NMPC, preview=p)), scenario)
            for p in (True, False)}
    before = (runs[True].t > 90) & (runs[True].t < 100)
    # without preview the input sits at its steady value until the step; with it, it moves first
    assert np.ptp(runs[False].u[before, 0]) < 1e-3
    assert runs[True].u[before, 0].max() > runs[False].u[before, 0].max() + 0.1
    assert runs[True].metrics().to_dict()["outputs"]["h2"]["iae"] < runs[False].metrics().to_dict()["outputs"]["h2"]["iae"]


class BreakSolverAt(Controller):
    """Wraps an NMPC and limits IPOPT to one iteration from time ``t_break`` on."""

    def __init__(self, inner: NMPC, t_break: float):
        super().__init__()
        self.inner, self.t_break, self.name = inner, t_break, inner.name
        self.plan_before_break = None

    def _reset(self, setup):
        self.inner.reset(setup)
        self.signals = self.inner.signals

    def step(self, obs):
        if obs.control_instant and abs(obs.t - self.t_break) < 1e-9:
            self.plan_before_break = self.inner.plan
            self.inner.ocp.set_solver_options({**self.inner.settings.solver_options, "ipopt.max_iter": 1})
        return self.inner.step(obs)


def test_ipopt_failure_mid_run_is_recorded_and_the_shifted_plan_applied():
    nmpc = NMPC(CSTR_NMPC)
    wrapper = BreakSolverAt(nmpc, t_break=12.0)
    res = mc.simulate(plants.cstr(), wrapper, plants.cstr_scenario(duration=16.0))
    log = nmpc.solver_log
    failed = sum(not e["success"] for e in log)
    assert res.outcome.completed and not res.ok and failed >= 1
    assert res.status == f"ok with solver trouble: {failed} of {len(log)} solves failed, {failed} fallbacks"
    assert [e["success"] for e in log[:12]] == [True] * 12
    assert not log[12]["success"] and log[12]["status"] == "Maximum_Iterations_Exceeded" and log[12]["fallback"]
    k12 = 120
    assert res.series("solver_success")[k12] == 0 and res.series("fallback")[k12] == 1
    assert res.series("solver_status")[k12] == -1 and res.series("solver_iterations")[k12] == 1
    # the fallback is the last good plan (made at t = 11), shifted: its second move
    plan = wrapper.plan_before_break
    np.testing.assert_allclose(res.u[k12], plan.u_values[1], rtol=1e-12)
    assert np.max(np.abs(plan.u_values[1] - plan.u_values[0])) > 1e-6  # a real shift, not a hold
    # later failures keep walking along the same plan
    for j, entry in enumerate(log[13:], start=2):
        if not entry["fallback"]:
            break  # a one-iteration solve succeeded: a new plan from here on
        np.testing.assert_allclose(res.u[k12 + 10 * (j - 1)], plan.u_values[j], rtol=1e-12)
    assert np.all(np.isfinite(res.u))


def test_ipopt_failing_from_the_start_holds_the_input():
    nmpc = NMPC(dataclasses.replace(CSTR_NMPC, solver_options={"ipopt.max_iter": 1}))
    scenario = plants.cstr_scenario(duration=3.0, disturbance_time=0.0)
    res = mc.simulate(plants.cstr(), nmpc, scenario)
    assert res.metrics().to_dict()["solver"] == {"solves": 3, "failures": 3, "fallbacks": 3, "target_failures": 0}
    assert not any(e["success"] for e in nmpc.solver_log) and all(e["fallback"] for e in nmpc.solver_log)
    np.testing.assert_allclose(res.u, np.tile(plants.cstr().input_vector(scenario.u0), (res.t.size, 1)))


def test_bad_settings_give_clear_errors():
    cstr, scenario = plants.cstr(), plants.cstr_scenario(duration=2.0)

    def reset_with(**kw):
        mc.simulate(cstr, NMPC(dataclasses.replace(CSTR_NMPC, **kw)), scenario)

    with pytest.raises(NMPCError, match="n_horizon must be a whole number of control periods >= 1"):
        NMPC(n_horizon=0)
    with pytest.raises(NMPCError, match="shorter than one control period"):
        NMPC(n_horizon=0.5)
    with pytest.raises(NMPCError, match=r"unknown NMPC setting\(s\) \['horizn'\]; valid settings: n_horizon, Q, R"):
        NMPC(horizn=3)
    with pytest.raises(NMPCError, match=r"renamed: horizon -> n_horizon"):
        NMPC(horizon=3)
    with pytest.raises(NMPCError, match=r"renamed: offset_free -> disturbance_model"):
        NMPC(offset_free=True)
    with pytest.raises(NMPCError, match="NMPC settings must be a NMPCSettings"):
        NMPC(mc.LinearMPCSettings())
    with pytest.raises(NMPCError, match=r"infeasible input bounds for \['F'\]"):
        reset_with(input_bounds={"F": (0.2, 0.1)})
    with pytest.raises(NMPCError, match=r"infeasible state bounds for \['h'\]"):
        reset_with(state_bounds={"h": (2.0, 1.0)})
    with pytest.raises(NMPCError, match=r"Q has 2 diagonal entries, expected 3"):
        reset_with(Q=[1.0, 1.0])
    with pytest.raises(NMPCError, match=r"R has shape \(3, 3\), expected \(2, 2\)"):
        reset_with(R=np.eye(3))
    with pytest.raises(NMPCError, match="Q must be positive semidefinite"):
        reset_with(Q=np.diag([1.0, -1.0, 1.0]))
    with pytest.raises(NMPCError, match="R must be symmetric"):
        reset_with(R=[[1.0, 1.0], [0.0, 1.0]])
    with pytest.raises(NMPCError, match="not detectable"):
        reset_with(disturbance_model=mc.DisturbanceModel(outputs=("c", "T", "h")))
    with pytest.raises(NMPCError, match=r"4 disturbances for 3 measured output\(s\)"):
        reset_with(disturbance_model=mc.DisturbanceModel(inputs=("Tc", "F"), outputs=("c", "T")))
    with pytest.raises(NMPCError, match="unknown input 'Fx'"):
        reset_with(disturbance_model=mc.DisturbanceModel(inputs=("Fx",)))
    with pytest.raises(NMPCError, match="disturbance_model must be a DisturbanceModel, 'auto' or None"):
        NMPC(disturbance_model="automatic")
    with pytest.raises(NMPCError, match="unknown collocation scheme"):
        NMPCSettings(scheme="trapezoid")


@pytest.mark.parametrize("options,match", [
    ({"print_time": "no"}, r"solver_options\['print_time'\] must be True or False for ipopt \(OT_BOOL\), got str 'no'"),
    ({"ipopt.max_iter": "50"}, r"solver_options\['ipopt.max_iter'\] must be an integer for IPOPT, got str '50'"),
    ({"ipopt": {"tol": "tight"}}, r"solver_options\['ipopt.tol'\] must be a number for IPOPT, got str 'tight'"),
    ({"ipopt.mu_strategy": 3}, r"solver_options\['ipopt.mu_strategy'\] must be a string for IPOPT, got int 3"),
    ({"ipopt.max_itr": 5}, r"IPOPT has no option 'max_itr'"),
    ({"max_iter": 5}, r"'max_iter'\] is not an option of nlpsol plugin 'ipopt' \(IPOPT's own options take the "
                      r"prefix 'ipopt.', e.g. 'ipopt.max_iter'\)"),
    ("ipopt.max_iter=5", r"solver_options must be a mapping"),
])
def test_a_solver_option_of_the_wrong_type_is_named_at_construction(options, match):
    # CasADi's own message ('Assertion "is_int()" failed: type mismatch') names no option
    with pytest.raises(NMPCError, match=match):
        NMPCSettings(solver_options=options)


def test_right_solver_options_pass_the_check():
    s = NMPCSettings(solver_options={"ipopt.max_iter": 50, "ipopt": {"tol": 1e-8}, "print_time": False,
                                     "show_eval_warnings": False})
    assert s.solver_options["ipopt.max_iter"] == 50


def test_shipped_cstr_nmpc_survives_a_heat_of_reaction_20_percent_above_its_model():
    """The exact target has no solution while the disturbance estimates are large (4 of the
    first 5 solves); the stale target ran the reactor away at t = 4.6 min (T 425 K). With the
    least-squares target it stays near the operating point (T <= 340 K)."""
    true = plants.cstr().with_params(dH=plants.CSTR_PARAMS["dH"] * 1.2)
    sc = dataclasses.replace(plants.cstr_scenario(), true_plant=true, duration=12.0)
    with pytest.warns(mc.controllers.InfeasibleTargetWarning, match="least-squares target is used"):
        res = mc.simulate(plants.cstr(), NMPC(CSTR_NMPC), sc, on_error="record")
    assert res.outcome.completed and not res.outcome.diverged_at
    assert res.solver_health().target_failures >= 1
    assert np.max(res.y_true[:, list(res.output_names).index("T")]) < 340.0
