"""LinearMPC's step vs python-control's ``create_mpc_iosystem`` step on the same problem.

Run: ``python benchmarks/bench_lmpc.py [--n-horizon 10] [--steps 15]``. The problem: the CSTR
linearized at the paper's operating point, ZOH at 1 min, weights of ``cstr-lmpc``, LQR terminal
cost, input bound F >= 0 and state bound h >= 0 (hard in both, so the problems are identical),
regulating from the states a closed loop visits after the +10 % inlet-flow step. Both
controllers see the same states; the script prints the median time per step of each, their
ratio, and the largest difference of their first moves (python-control's SLSQP vs the QP).

A python-control MPC step is one call of the I/O system's output function (one SLSQP solve);
a closed-loop ``input_output_response`` calls the update function too, i.e. solves twice.
"""

from __future__ import annotations

import argparse
import statistics
import time

import control
import control.optimal as opt
import numpy as np
from bench_compare import machine  # the sibling script (benchmarks/ is on sys.path when run)

import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.reproduce import experiments
from mfpc_casadi.reproduce.experiments.lmpc import cstr_lmpc


def visited_states(n: int) -> np.ndarray:
    """States (deviations from the operating point) of the cstr-lmpc run, from the disturbance on."""
    res = experiments.run("cstr-lmpc")
    op = plants.cstr_operating_point()
    x_op = np.array([op[s] for s in ("c", "T", "h")])
    at_control = res.x[(res.t >= 10.0) & (np.abs(res.t - np.round(res.t)) < 1e-9)]
    return at_control[:n] - x_op


def timed(func, *args) -> tuple[float, object]:
    start = time.perf_counter()
    out = func(*args)
    return time.perf_counter() - start, out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-horizon", type=int, default=10, help="prediction horizon, a count of control periods")
    parser.add_argument("--steps", type=int, default=15, help="states at which both controllers are timed")
    parser.add_argument("--accurate-steps", type=int, default=3,
                        help="states for python-control with tight SLSQP tolerance (seconds each)")
    args = parser.parse_args()
    print(f"machine: {machine()}; python-control {control.__version__}")

    cstr = plants.cstr()
    ours = cstr_lmpc(n_horizon=args.n_horizon, state_constraint_penalty=None)
    des = ours.design(cstr, 1.0, ["c", "h"])
    sysd = des.sysd
    u_lo, u_hi = cstr.bounds_array("input")
    x_lo, x_hi = cstr.bounds_array("state")
    timepts = np.arange(args.n_horizon + 1) * sysd.dt
    cost = opt.quadratic_cost(sysd, des.Q, des.R)
    terminal = opt.quadratic_cost(sysd, des.P, None)
    # Finite stand-ins for infinite bounds (SLSQP ignores or mishandles infinite ones); none is active.
    big_u, big_x = np.array([1e3, 1e2]), np.array([1e2, 1e4, 1e2])
    constraints = [
        opt.input_range_constraint(sysd, np.maximum(u_lo - des.u_op, -big_u), np.minimum(u_hi - des.u_op, big_u)),
        opt.state_range_constraint(sysd, np.maximum(x_lo - des.x_op, -big_x), np.minimum(x_hi - des.x_op, big_x)),
    ]
    # python-control's default SLSQP tolerance stops early on this badly scaled problem (the Tc
    # weight is 1/300^2): its first move is then off by tenths of a kelvin. ftol 1e-14 agrees
    # with the QP to ~1e-5 but costs seconds per step.
    variants = {
        "default SLSQP options": ({}, args.steps),
        "SLSQP ftol 1e-14 (accurate)": ({"minimize_method": "SLSQP",
                                         "minimize_options": {"ftol": 1e-14, "maxiter": 5000}}, args.accurate_steps),
    }
    states = visited_states(args.steps)
    ours_qp = []
    pc = {}
    for label, (kwargs, n_states) in variants.items():
        pc_mpc = opt.create_mpc_iosystem(sysd, timepts, cost, constraints, terminal_cost=terminal, **kwargs)
        pc_state = np.zeros(pc_mpc.nstates)
        times, diffs = [], []
        for x in states[:n_states]:
            dt_ours, (U, ok) = timed(ours.plan, x)
            assert ok
            ours_qp.append(dt_ours)
            dt_pc, u_pc = timed(pc_mpc.output, 0.0, pc_state, x)
            times.append(dt_pc)
            diffs.append(np.abs(np.asarray(u_pc).ravel() - U[0]))
        pc[label] = (times, np.max(diffs, axis=0))
    # Our full controller step (Kalman filter + target + QP) over a closed-loop run's samples.
    model, controller, scenario = experiments.get("cstr-lmpc").build()
    res = mc.simulate(model, controller, scenario)
    step_median = float(np.median(res.step_times))
    # Many more QP timings for a stable median of ours (cheap).
    for _ in range(50):
        for x in states:
            ours_qp.append(timed(ours.plan, x)[0])

    qp_med = statistics.median(ours_qp)
    print(f"problem: CSTR, n_horizon {args.n_horizon}, {sysd.ninputs} inputs, {len(states)} states after the F0 step")
    print(f"LinearMPC QP solve (qpOASES via CasADi conic): median {qp_med * 1e6:.1f} us over {len(ours_qp)} solves")
    print(f"LinearMPC full controller step in closed loop (cstr-lmpc, Kalman filter + target + QP): "
          f"median {step_median * 1e6:.1f} us over {res.step_times.size} steps")
    for label, (times, diff) in pc.items():
        med = statistics.median(times)
        print(f"python-control create_mpc_iosystem step, {label}: median {med * 1e3:.1f} ms over {len(times)} "
              f"steps (max {max(times) * 1e3:.1f} ms); speed-up vs our full step {med / step_median:.0f}x "
              f"(target >= 50x), vs our QP {med / qp_med:.0f}x; max |first move difference| "
              f"Tc {diff[0]:.2e} K, F {diff[1]:.2e} m^3/min")

if __name__ == "__main__":
    main()
