"""Multi-stage robust NMPC on the CSTR whose true heat of reaction is 20 % larger than the model's.

Run: ``python benchmarks/bench_multistage.py`` (our NMPCs only), or in the benchmark environment
that also has do-mpc (not a dependency of mfpc_casadi)::

    python -m venv ../bench-venv && ../bench-venv/bin/pip install -e . do-mpc
    ../bench-venv/bin/python benchmarks/bench_multistage.py

1. The closed loop (the paper's 50-min run, unmeasured +10 % F0 step at 10 min, true dH = 1.2 x
   the model's): the shipped ``CSTR_NMPC`` (nominal OCP) against the same NMPC with the scenario
   tree ``uncertainty={"dH": [0.8, 1, 1.2] x dH}`` (robust horizon 1), with and without the
   scenario offsets: IAE per output, median step time, ratios.
2. With do-mpc: (a) one OCP solved by both, our :class:`~mfpc_casadi.controllers.MultiStageOCP` (plain tree)
   and do-mpc's multi-stage MPC (``n_robust=1``, the same three dH values) from the same state:
   every scenario's inputs and states must agree to 1e-6. The stage cost is on the inputs only
   plus a terminal state weight, because do-mpc evaluates its ``lterm`` at the start of each
   control period while our collocation integrates the cost by quadrature (the input term is
   the same in both: the input is held over the period); near the operating point, since the
   hot scenario has two local solutions further away (see ``same_ocp``). (b) do-mpc's multi-stage MPC in the
   closed loop (state feedback, its tracking ``lterm``, no disturbance model) on the same plant:
   IAE, median step time and the ratio to our multi-stage NMPC; its nominal MPC beside it.
   Our NMPCs without the disturbance model are the comparable rows (no offset-free claim there:
   the plain tree's compromise is what lowers the c IAE, and the scenario offsets, which anchor
   every scenario at the nominal target, remove that gain).
"""

from __future__ import annotations

import dataclasses
import statistics
import warnings

import casadi as ca
import numpy as np
from bench_compare import machine  # the sibling scripts (benchmarks/ is on sys.path when run)
from bench_nmpc import DoMPCController

import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.reproduce.experiments.nmpc import CSTR_NMPC
from mfpc_casadi.reproduce.robustness import _true_param

DH = plants.CSTR_PARAMS["dH"]
VALUES = [0.8 * DH, DH, 1.2 * DH]

#: Runs per configuration; the run with the smallest median step is reported (shared cores).
REPEATS = 3


def mismatched_scenario():
    return _true_param("dH")(plants.cstr_scenario(), 0.2)


def best_run(make):
    """The run with the smallest median step of ``REPEATS`` (the cores are shared)."""
    best = None
    for _ in range(REPEATS):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the least-squares target at t = 1 warns; counted in the result
            ctrl = make()
            res = mc.simulate(plants.cstr(), ctrl, mismatched_scenario())
        if best is None or np.median(res.step_times) < np.median(best[1].step_times):
            best = (ctrl, res)
    return best


def report(label, res, ctrl=None):
    out = res.metrics().to_dict()["outputs"]
    iae = "  ".join(f"{n} {out[n]['iae']:.4f}" for n in ("c", "h"))
    fails = "" if ctrl is None or not hasattr(ctrl, "solver_log") else \
        f", failed solves {sum(not e['success'] for e in ctrl.solver_log)}"
    print(f"{label:34s}: {res.status.split(':')[0]:>10s}; IAE {iae}; final |e| c {out['c']['final_abs_error']:.1e}; "
          f"median step {np.median(res.step_times) * 1e3:6.2f} ms{fails}")
    return out, float(np.median(res.step_times))


def ours() -> float:
    tree = {"uncertainty": {"dH": VALUES}}
    runs = {"nominal NMPC (CSTR_NMPC)": {},
            "multi-stage NMPC": tree,
            "multi-stage NMPC, plain tree": {**tree, "scenario_offsets": False},
            # the calibration setting (do-mpc's below): no disturbance model, so no offset-free claim
            "no disturbance model: nominal": {"disturbance_model": None},
            "no disturbance model: multi-stage": {**tree, "disturbance_model": None},
            "no disturbance model: plain tree": {**tree, "disturbance_model": None, "scenario_offsets": False}}
    out = {}
    for label, extra in runs.items():
        ctrl, res = best_run(lambda: mc.NMPC(dataclasses.replace(CSTR_NMPC, **extra)))
        out[label] = report(label, res, ctrl)
    (nom, t_nom), (ms, t_ms) = out["nominal NMPC (CSTR_NMPC)"], out["multi-stage NMPC"]
    ratio = {n: ms[n]["iae"] / nom[n]["iae"] for n in ("c", "h")}
    print(f"multi-stage / nominal: IAE c {ratio['c']:.3f}, h {ratio['h']:.3f}; median step {t_ms / t_nom:.2f}x")
    return t_ms


# ---------------------------------------------------------------------------- do-mpc
def do_mpc_mpc(x0, u0, lterm_of, mterm_of, rterm, tol=None, values=VALUES):
    """do-mpc's multi-stage MPC on the CSTR model with dH in ``values`` (n_robust = 1; one value: nominal)."""
    import do_mpc

    plant = plants.cstr()
    model = do_mpc.model.Model("continuous")
    x = ca.vertcat(*[model.set_variable("_x", n) for n in plant.state_names])
    u = ca.vertcat(*[model.set_variable("_u", n) for n in plant.input_names])
    dH = model.set_variable("_p", "dH")
    p = ca.vertcat(*[dH if n == "dH" else plant.params[n] for n in plant.param_names])
    rhs = plant.ode_function(x, u, p)
    for i, n in enumerate(plant.state_names):
        model.set_rhs(n, rhs[i])
    model.setup()
    x = ca.vertcat(*[model.x[n] for n in plant.state_names])  # the model's own symbols, after setup
    u = ca.vertcat(*[model.u[n] for n in plant.input_names])
    mpc = do_mpc.controller.MPC(model)
    opts = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": 0}
    if tol is not None:
        opts.update({"ipopt.tol": tol, "ipopt.acceptable_tol": tol})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mpc.set_param(n_horizon=CSTR_NMPC.n_horizon, t_step=1.0, n_robust=1, state_discretization="collocation",
                      collocation_type="radau", collocation_deg=3, collocation_ni=1, store_full_solution=False,
                      nlpsol_opts=opts)
    mpc.set_objective(lterm=lterm_of(x, u), mterm=mterm_of(x))
    mpc.set_rterm(Tc=rterm[0], F=rterm[1])
    mpc.bounds["lower", "_u", "F"] = 0.0
    mpc.set_uncertainty_values(dH=np.array(values))
    mpc.setup()
    mpc.x0, mpc.u0 = np.asarray(x0, dtype=float), np.asarray(u0, dtype=float)
    mpc.set_initial_guess()
    return mpc


def operating_point():
    plant, op = plants.cstr(), plants.cstr_operating_point()
    return (np.array([op[n] for n in plant.state_names], dtype=float),
            np.array([op[n] for n in plant.input_names], dtype=float))


def same_ocp() -> None:
    """(a): one OCP, every scenario's plan compared."""
    plant = plants.cstr()
    x_op, u_op = operating_point()
    # A start near the operating point and a terminal weight on T too: from c + 0.05, T + 5 K and
    # no weight on T the hot scenario (1.2 dH) has two local solutions of almost the same cost (one
    # ignites, T 95 K higher; costs 0.79044 and 0.79046), and the two solvers found one each.
    x0 = x_op + np.array([0.02, 2.0, 0.01])
    R, S, P = np.diag(CSTR_NMPC.R), np.diag([1.0, 1e3]), np.diag([2e5, 1e2, 2e5])
    ocp = mc.controllers.MultiStageOCP(plant.ode_function, mc.controllers.scenario_tree({"dH": VALUES}), [plant.param_names.index("dH")],
                           [DH], horizon=float(CSTR_NMPC.n_horizon), n_intervals=CSTR_NMPC.n_horizon, Q=0.0, R=R,
                           rate_weight=S, terminal_weight=P, input_bounds=([-np.inf, 0.0], [np.inf, np.inf]),
                           solver_options={"ipopt.tol": 1e-12})
    sol = ocp.solve(x0, plant.param_vector(), x_ref=x_op, u_ref=u_op, u_prev=u_op, guess=ocp.initial_guess(x0, u_op))
    assert sol.success, sol.status
    mpc = do_mpc_mpc(x0, u_op, lambda x, u: ca.bilin(ca.DM(R), u - u_op, u - u_op),
                     lambda x: ca.bilin(ca.DM(P), x - x_op, x - x_op), np.diag(S), tol=1e-12)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        mpc.make_step(x0.reshape(-1, 1))
    N, n_s = CSTR_NMPC.n_horizon, ocp.n_scenarios
    u_do = np.array([[np.asarray(mpc.opt_x_num["_u", k, s if k else 0]).ravel() for k in range(N)]
                     for s in range(n_s)])
    x_do = np.array([[np.asarray(mpc.opt_x_num["_x", k + 1, s, -1]).ravel() for k in range(N)]
                     for s in range(n_s)])
    x_ours = np.concatenate([sol.scenario_x_nodes[:, 1:, 0, :], sol.scenario_x_final[:, None, :]], axis=1)
    du, dx = np.max(np.abs(sol.scenario_u_values - u_do)), np.max(np.abs(x_ours - x_do))
    print(f"one OCP, 3 scenarios x {N} periods: max |u_ours - u_do-mpc| {du:.1e}, max |x_ours - x_do-mpc| {dx:.1e} "
          f"(target 1e-6: {'met' if max(du, dx) < 1e-6 else 'NOT met'}); do-mpc {mpc.solver_stats['iter_count']} "
          f"iterations, ours {sol.iterations}")


class DoMPCMultiStage(DoMPCController):
    """do-mpc's multi-stage MPC behind our Controller protocol (state feedback from the measured c, T, h)."""

    name = "do-mpc multi-stage"
    values = VALUES

    def _reset(self, setup):
        x_op, u_op = operating_point()
        qc, _, qh = CSTR_NMPC.Q
        rTc, rF = CSTR_NMPC.R
        self.mpc = do_mpc_mpc(
            setup.x0, setup.u0,
            lambda x, u: qc * (x[0] - x_op[0]) ** 2 + qh * (x[2] - x_op[2]) ** 2 + rTc * (u[0] - u_op[0]) ** 2
            + rF * (u[1] - u_op[1]) ** 2, lambda x: ca.DM(0.0), (0.0, 0.0), values=self.values)
        self.iterations = []


class DoMPCNominal(DoMPCMultiStage):
    """The same do-mpc MPC with the nominal dH only (one scenario)."""

    name = "do-mpc nominal"
    values = [DH]


def main() -> None:
    print(f"machine: {machine()}; best median of {REPEATS} runs each; true dH = 1.2 x the model's, "
          f"tree dH in {[round(v) for v in VALUES]}")
    t_ours = ours()
    try:
        import do_mpc
    except ImportError:
        print("do-mpc: not importable here; skipped (install it in a separate benchmark venv, see the docstring)")
        return
    print(f"do-mpc {do_mpc.__version__}:")
    same_ocp()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)  # casadi 3.8 on numpy calls inside do-mpc
        report("do-mpc nominal (state feedback)", best_run(DoMPCNominal)[1])
        ctrl, res = best_run(DoMPCMultiStage)
    _, t_do = report("do-mpc multi-stage (state feedback)", res)
    print(f"do-mpc iterations median {statistics.median(ctrl.iterations):.0f}; "
          f"median step ours multi-stage / do-mpc multi-stage: {t_ours / t_do:.2f}")


if __name__ == "__main__":
    main()
