"""Cost of one MFPC update (estimator + closed form, one loop) vs one IPOPT solve of the same OCP.

Run: ``python benchmarks/bench_mfpc.py``. Prints medians in microseconds, measured in this run:

- ``estimator``: one :meth:`AlgebraicEstimator.update` (ring buffer, two dot products);
- ``estimator + mfpc_closed_form``: the update plus the full closed-form optimum object;
- ``estimator + first move``: the update plus ``u*(0) = -(F_est + K e) / alpha`` with the gain
  ``K = lambda coth(lambda H)`` computed once (what :class:`MFPC` does with ``update="hold"``);
- ``MFPC.step``: the controller's whole call (observation in, input vector out, signals);
- ``IPOPT``: :func:`mfpc_casadi.optimal_control.collocation.solve_ultra_local_ocp` of the same problem, the first
  call (transcription + solve) and the median of cached solves; the ratios use the cached solve.

Target: <= 20 us per loop update (estimator + closed form) in pure Python/numpy. The controller's
whole update at a control instant (``MFPC.step``) has its own target, <= 10 us per loop, measured
inside a run by ``bench_engine.py``.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

import mfpc_casadi as mc
from mfpc_casadi.controllers.base import ControlSetup, Observation


def median_us(func, n: int = 20000, repeat: int = 5) -> float:
    """Median over ``repeat`` batches of the mean time of ``n`` calls, in microseconds."""
    batches = []
    for _ in range(repeat):
        start = time.perf_counter()
        for _ in range(n):
            func()
        batches.append((time.perf_counter() - start) / n * 1e6)
    return statistics.median(batches)


def main() -> None:
    alpha, ts, window, horizon, q, r = -5.0, 0.1, 1.0, 5.0, 0.01, 1.0
    y_sp, F_true = 0.659, 0.5
    est = mc.AlgebraicEstimator(alpha, window, ts)
    for _ in range(20):
        est.update(y_sp, 0.1)
    gain = mc.model_free.mfpc_gain(alpha, horizon, q, r)

    def estimator():
        est.update(y_sp + 1e-3, 0.1)

    def with_closed_form():
        F = est.update(y_sp + 1e-3, 0.1)
        return mc.mfpc_closed_form(y_sp + 1e-3, y_sp, F, alpha, horizon, q, r).u0

    def with_first_move():
        F = est.update(y_sp + 1e-3, 0.1)
        return -(F + gain * 1e-3) / alpha

    plant = mc.Plant(name="ultra_local", states=["y"], inputs=["u"], params={"F": F_true},
                     ode=lambda x, u, p: {"y": p.F + alpha * u.u})
    ctrl = mc.MFPC([mc.MFPCLoop("y", "u", alpha, window, horizon=horizon, q=q, r=r)], check_stability=False)
    ctrl.reset(ControlSetup(plant, ts, ts, np.array([y_sp]), np.array([0.1]), np.array([-np.inf]),
                            np.array([np.inf]), lambda t: np.full((np.size(t), 1), y_sp)))
    k = [0]

    def controller_step():
        obs = Observation(k=k[0], t=k[0] * ts, y=np.array([y_sp]), u_applied=np.array([0.1]),
                          setpoint=np.array([y_sp]), control_instant=True)
        k[0] += 1
        return ctrl.step(obs)

    for _ in range(20):
        controller_step()
    rows = [
        ("estimator", median_us(estimator)),
        ("estimator + mfpc_closed_form", median_us(with_closed_form)),
        ("estimator + first move (MFPC hold)", median_us(with_first_move)),
        ("MFPC.step (whole call, incl. Observation)", median_us(controller_step)),
    ]
    report(rows, alpha, horizon, q, r, y_sp, F_true)


def report(rows, alpha, horizon, q, r, y_sp, F_true) -> None:
    """Print the update timings beside one IPOPT solve of the same ultra-local OCP."""
    from mfpc_casadi.optimal_control.collocation import solve_ultra_local_ocp

    start = time.perf_counter()  # the first call transcribes the OCP (cached afterwards)
    solve_ultra_local_ocp(y_sp + 1e-3, y_sp, F_true, alpha, horizon, q, r)
    first_us = (time.perf_counter() - start) * 1e6
    ipopt = []
    for _ in range(5):
        start = time.perf_counter()
        sol = solve_ultra_local_ocp(y_sp + 1e-3, y_sp, F_true, alpha, horizon, q, r)
        ipopt.append((time.perf_counter() - start) * 1e6)
    ipopt_us = statistics.median(ipopt)
    closed = mc.mfpc_closed_form(y_sp + 1e-3, y_sp, F_true, alpha, horizon, q, r)
    print(f"{'one loop update':45s} {'median (us)':>12s}")
    for name, us in rows:
        print(f"{name:45s} {us:12.2f}")
    print(f"{'IPOPT ultra-local OCP, first call (build+solve)':45s} {first_us:12.0f}")
    print(f"{'IPOPT ultra-local OCP, cached (median of 5)':45s} {ipopt_us:12.0f}"
          f"   ({sol.info['iterations']} iteration(s), {sol.info['n_intervals']} intervals, "
          f"|u0 - closed form| = {abs(sol.u0 - closed.u0):.1e})")
    update_us = rows[1][1]
    print(f"ratio IPOPT / (estimator + mfpc_closed_form) = {ipopt_us / update_us:,.0f}")
    print(f"ratio IPOPT / (estimator + first move)       = {ipopt_us / rows[2][1]:,.0f}")
    print(f"target <= 20 us per loop update: {'met' if update_us <= 20 else 'NOT met'} ({update_us:.1f} us)")


if __name__ == "__main__":
    main()
