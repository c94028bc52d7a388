"""NMPC step cost on the CSTR (horizon 20 min, Radau degree 3): warm vs cold, real-time iteration, and vs do-mpc.

Run: ``python benchmarks/bench_nmpc.py`` (our NMPC only; ``--rti-only`` for the real-time
iteration's section alone), or in the benchmark environment
that also has do-mpc (not a dependency of mfpc_casadi)::

    python -m venv ../bench-venv && ../bench-venv/bin/pip install -e . do-mpc
    ../bench-venv/bin/python benchmarks/bench_nmpc.py

Every controller runs the paper's CSTR scenario (50 min, unmeasured F0 step at 10 min) in the
same closed-loop engine; the step time is what the engine measures around each control call
(ours includes the EKF update, the steady-state targets and the IPOPT solve). do-mpc gets the
noise-free measured state (all three states are measured) and solves the same collocation NLP
(Radau degree 3, one interval per control period, 20 periods, same weights and bounds), with
its own defaults otherwise (its warm start reuses the previous primal solution).

Real-time iteration (``method="rti"``) against the IPOPT NMPC in the same run, on the CSTR and
the tanks (each experiment's scenario): median step time (the engine's, so the EKF and the
targets are in it, as for IPOPT), the ratio, the IAE per output and its ratio, and the two
phases separately as acados reports them: the preparation (linearization at the shifted
solution, before the measurement) and the feedback (the QP with the new estimate). Then each
``conic`` plugin on the CSTR's RTI, and whether CasADi's fatrop takes the collocation NLP.
"""

from __future__ import annotations

import dataclasses
import os
import platform
import statistics
import sys
import time
import warnings

import numpy as np

import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.controllers.base import Controller
from mfpc_casadi.reproduce import experiments
from mfpc_casadi.reproduce.experiments.nmpc import CSTR_NMPC, CSTR_RTI_ITERATIONS, TANKS_RTI_ITERATIONS


def machine() -> str:
    cpu = "unknown CPU"
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    import casadi

    return f"{os.cpu_count()} CPUs ({cpu}), Python {platform.python_version()}, casadi {casadi.__version__}"


#: Runs per configuration; the run with the smallest median step is reported (the cores are
#: shared, so the least disturbed run is the best estimate of the cost itself).
REPEATS = 3


def run_ours(mode):
    best = None
    for _ in range(REPEATS):
        ctrl = mc.NMPC(dataclasses.replace(CSTR_NMPC, warm_start=mode))
        res = mc.simulate(plants.cstr(), ctrl, plants.cstr_scenario())
        its = np.array([e["iterations"] for e in ctrl.solver_log])
        solve = np.array([e["solve_time"] for e in ctrl.solver_log])
        assert all(e["success"] for e in ctrl.solver_log), "a solve failed"
        if best is None or np.median(res.step_times) < np.median(best[0].step_times):
            best = (res, its, solve)
    return best


class DoMPCController(Controller):
    """do-mpc's MPC behind our Controller protocol (state feedback from the measured c, T, h)."""

    name = "do-mpc"
    knowledge = "full model"

    def _reset(self, setup):
        import do_mpc

        plant = setup.model
        op = plants.cstr_operating_point()
        model = do_mpc.model.Model("continuous")
        x = [model.set_variable("_x", n) for n in plant.state_names]
        u = [model.set_variable("_u", n) for n in plant.input_names]
        import casadi as ca

        rhs = plant.ode_function(ca.vertcat(*x), ca.vertcat(*u), plant.param_vector())
        for i, n in enumerate(plant.state_names):
            model.set_rhs(n, rhs[i])
        model.setup()
        mpc = do_mpc.controller.MPC(model)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            mpc.set_param(n_horizon=CSTR_NMPC.n_horizon, t_step=setup.control_period,
                          state_discretization="collocation", collocation_type="radau", collocation_deg=3,
                          collocation_ni=1, store_full_solution=False,
                          nlpsol_opts={"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": 0})
        qc, _, qh = CSTR_NMPC.Q
        rTc, rF = CSTR_NMPC.R
        lterm = (qc * (x[0] - op["c"]) ** 2 + qh * (x[2] - op["h"]) ** 2
                 + rTc * (u[0] - op["Tc"]) ** 2 + rF * (u[1] - op["F"]) ** 2)
        mpc.set_objective(lterm=lterm, mterm=ca.DM(0.0))
        mpc.set_rterm(Tc=0.0, F=0.0)
        mpc.bounds["lower", "_x", "h"] = 0.0
        mpc.bounds["lower", "_u", "F"] = 0.0
        mpc.setup()
        mpc.x0 = np.asarray(setup.x0, dtype=float)
        mpc.u0 = np.asarray(setup.u0, dtype=float)
        mpc.set_initial_guess()
        self.mpc = mpc
        self.iterations = []

    def step(self, obs):
        if not obs.control_instant:
            return None
        u = np.asarray(self.mpc.make_step(obs.y.reshape(-1, 1)), dtype=float).ravel()
        self.iterations.append(int(self.mpc.solver_stats["iter_count"]))
        return u


def best_run(model, settings, scenario):
    """The run with the smallest median step of REPEATS (its controller and result)."""
    best = None
    for _ in range(REPEATS):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ctrl = mc.NMPC(settings)
            res = mc.simulate(model, ctrl, scenario)
        if best is None or np.median(res.step_times) < np.median(best[1].step_times):
            best = (ctrl, res)
    return best


def rti_section(experiment: str, ks) -> None:
    """IPOPT against RTI with each number of iterations in ``ks``, on one experiment's problem."""
    model, ipopt_ctrl, scenario = experiments.get(experiment).build()
    base = ipopt_ctrl.settings
    ctrl, res = best_run(model, base, scenario)
    iae0 = {n: v["iae"] for n, v in res.metrics().to_dict()["outputs"].items()}
    step0 = np.median(res.step_times)
    print(f"{experiment}: IPOPT median step {step0 * 1e3:6.3f} ms (solve {np.median([e['solve_time'] for e in ctrl.solver_log]) * 1e3:.3f}); "
          f"IAE {', '.join(f'{n} {v:.4g}' for n, v in iae0.items())}; failed solves "
          f"{sum(not e['success'] for e in ctrl.solver_log)}")
    for k in ks:
        ctrl, res = best_run(model, dataclasses.replace(base, method="rti", max_iterations=k), scenario)
        out = res.metrics().to_dict()["outputs"]
        iae = ", ".join(f"{n} {out[n]['iae']:.4g} ({out[n]['iae'] / iae0[n]:.3f}x)" for n in iae0 if iae0[n] > 0)
        step = np.median(res.step_times)
        log = ctrl.solver_log
        print(f"  RTI {k} iteration(s): median step {step * 1e3:6.3f} ms, {step0 / step:4.1f}x faster than IPOPT; "
              f"prepare {np.median([e['prepare_time'] for e in log]) * 1e6:5.0f} us, feedback "
              f"{np.median([e['feedback_time'] for e in log]) * 1e6:5.0f} us (medians; compiled {log[0]['compiled']}); "
              f"IAE {iae}; "
              f"final |e| {max(v['final_abs_error'] for v in out.values()):.1e}; "
              f"status {'ok' if all(e['success'] for e in log) else 'FAILED solves'}, {res.status}")


def step_parts(settings) -> None:
    """Where a control step's time goes: EKF update, set-points, targets, solve (medians, us)."""
    ctrl = mc.NMPC(settings)
    spent: dict[str, list] = {}
    reset = ctrl._reset

    def timed(owner, name):
        f = getattr(owner, name)

        def wrapper(*args, **kwargs):
            start = time.perf_counter()
            out = f(*args, **kwargs)
            spent.setdefault(name, []).append(time.perf_counter() - start)
            return out
        setattr(owner, name, wrapper)

    def timed_reset(setup):
        reset(setup)
        timed(ctrl.observer, "update")
        for name in ("_setpoint_rows", "_targets", "_solve"):
            timed(ctrl, name)

    ctrl._reset = timed_reset
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = mc.simulate(plants.cstr(), ctrl, plants.cstr_scenario())
    parts = ", ".join(f"{n.strip('_')} {np.median(v) * 1e6:.0f}" for n, v in spent.items())
    print(f"  {settings.method}: median step {np.median(res.step_times) * 1e6:.0f} us = {parts} (+ signals, clipping)")


def qp_plugins() -> None:
    """Each conic plugin on the CSTR's one-iteration RTI."""
    for plugin in ("qrqp", "qpoases", "osqp", "daqp", "hpipm"):
        settings = dataclasses.replace(CSTR_NMPC, method="rti", qp_solver=plugin)
        try:
            ctrl, res = best_run(plants.cstr(), settings, plants.cstr_scenario())
        except Exception as err:  # noqa: BLE001 - a plugin that does not take the problem is reported
            print(f"  {plugin:8s}: {str(err).splitlines()[-1][:150]}")
            continue
        log = ctrl.solver_log
        print(f"  {plugin:8s}: median step {np.median(res.step_times) * 1e3:6.3f} ms, feedback "
              f"{np.median([e['feedback_time'] for e in log]) * 1e6:5.0f} us; failed QPs {sum(not e['success'] for e in log)}"
              f" of {len(log)}")


def fatrop_check() -> None:
    """Whether CasADi's fatrop (structure detection "auto") takes the NMPC's collocation NLP."""
    import casadi as ca

    ctrl = mc.NMPC(CSTR_NMPC)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mc.simulate(plants.cstr(), ctrl, plants.cstr_scenario(duration=2.0))
    nlp = ctrl.ocp.nlp
    try:
        ca.nlpsol("fatrop_ocp", "fatrop", nlp.nlp, {"structure_detection": "auto", "equality": [True] * nlp.n_g,
                                                    "expand": True, "fatrop.print_level": 0, "print_time": False})
        print("  fatrop: builds on the collocation NLP")
    except RuntimeError as err:
        why = next((ln for ln in str(err).splitlines() if "Fatrop:" in ln or "Assertion" in ln), str(err))
        print(f"  fatrop: refuses the collocation NLP as transcribed (all state nodes, then the inputs; its "
              f"structure detection needs the variables stage by stage): {why.strip()[:160]}")


def main() -> None:
    print(f"machine: {machine()}; best median of {REPEATS} runs each")
    print("real-time iteration against IPOPT, same run:")
    rti_section("cstr-nmpc", sorted({1, CSTR_RTI_ITERATIONS}))
    rti_section("two_tanks-nmpc", sorted({1, TANKS_RTI_ITERATIONS}))
    print("CSTR, where a control step's time goes (medians, us):")
    step_parts(CSTR_NMPC)
    step_parts(dataclasses.replace(CSTR_NMPC, method="rti"))
    print("CSTR one-iteration RTI, each QP plugin:")
    qp_plugins()
    fatrop_check()
    if "--rti-only" in sys.argv:
        return
    results = {}
    for label, mode in (("warm (primal+dual)", True), ("warm (primal only)", "primal"), ("cold", False)):
        res, its, solve = run_ours(mode)
        step = np.median(res.step_times)
        results[label] = step
        print(f"NMPC {label:20s}: median step {step * 1e3:6.2f} ms (max {res.step_times.max() * 1e3:6.2f}), "
              f"IPOPT {np.median(solve) * 1e3:5.2f} ms; iterations median {statistics.median(its):.0f}, "
              f"mean {its.mean():.2f}, mean after the F0 step {its[11:].mean():.2f}; "
              f"final |e| c {res.metrics().to_dict()['outputs']['c']['final_abs_error']:.1e}")
    try:
        import do_mpc
    except ImportError:
        print("do-mpc: not importable here; skipped (install it in a separate benchmark venv, see the docstring)")
        return
    best = None
    for _ in range(REPEATS):
        with warnings.catch_warnings():
            # casadi 3.8 warns about numpy calls on casadi objects inside do-mpc
            warnings.simplefilter("ignore", FutureWarning)
            ctrl = DoMPCController()
            res = mc.simulate(plants.cstr(), ctrl, plants.cstr_scenario())
        if best is None or np.median(res.step_times) < np.median(best[1].step_times):
            best = (ctrl, res)
    ctrl, res = best
    step = np.median(res.step_times)
    print(f"do-mpc {do_mpc.__version__:>18s}: median step {step * 1e3:6.2f} ms (max {res.step_times.max() * 1e3:6.2f}); "
          f"iterations median {statistics.median(ctrl.iterations):.0f}, mean {np.mean(ctrl.iterations):.2f}; "
          f"final |e| c {res.metrics().to_dict()['outputs']['c']['final_abs_error']:.1e}, "
          f"h {res.metrics().to_dict()['outputs']['h']['final_abs_error']:.1e} (no disturbance model)")
    ratio = results["warm (primal+dual)"] / step
    print(f"ratio ours warm / do-mpc: {ratio:.2f} (target <= 0.6)")


if __name__ == "__main__":
    main()
