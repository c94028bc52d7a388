"""Where the time of a closed-loop run goes: integrator calls vs the Python loop.

Run: ``python benchmarks/bench_simulation.py``. Prints the wall time of the two paper
scenarios under the PI baseline, and the cost of one plant step with RK4 (the default) as the
engine calls it (:class:`~mfpc_casadi.engine.run.BufferedStep`: CasADi's zero-copy buffers), as a
plain CasADi call, and with CVODES, measured in the same run.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.engine.run import BufferedStep, choose_integration
from mfpc_casadi.reproduce import experiments


def best_of(func, repeat: int = 5) -> float:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        func()
        times.append(time.perf_counter() - start)
    return min(times)


def per_call(func, n: int = 2000) -> float:
    start = time.perf_counter()
    for _ in range(n):
        func()
    return (time.perf_counter() - start) / n


def main() -> None:
    for name in ("two_tanks-pi", "cstr-pi"):
        exp = experiments.get(name)
        model, _, scenario = exp.build()
        wall = best_of(lambda: exp.run())
        true = scenario.true_plant or model
        x = true.state_vector(scenario.x0)
        u = model.input_vector(scenario.u0)
        p = true.param_vector()
        _, substeps = choose_integration(true, scenario, x, u, p)  # what simulate uses
        rk4 = true.stepper(scenario.sample_time, "rk4", substeps)
        cvodes = true.stepper(scenario.sample_time, "cvodes")
        buffered = BufferedStep(rk4, len(x), len(u), len(p))
        t_rk4 = per_call(lambda: buffered(x, u, p))
        t_plain = per_call(lambda: rk4(x, u, p))
        t_cv = per_call(lambda: cvodes(x, u, p), n=300)
        n = scenario.n_samples
        print(f"{name}: {n} samples, run {wall * 1e3:.1f} ms (best of 5); "
              f"RK4 step {t_rk4 * 1e6:.1f} us ({t_rk4 * n / wall:.0%} of the run; a plain CasADi call {t_plain * 1e6:.1f} us), "
              f"CVODES step {t_cv * 1e6:.1f} us (a CVODES run would spend {t_cv * n * 1e3:.0f} ms integrating)")
        res = exp.run()
        ctrl = res.step_times
        print(f"    controller: {ctrl.size} calls, median {statistics.median(ctrl) * 1e6:.1f} us, "
              f"total {ctrl.sum() * 1e3:.1f} ms; rest = Python loop, logging, noise")


if __name__ == "__main__":
    np.set_printoptions(precision=4)
    main()
