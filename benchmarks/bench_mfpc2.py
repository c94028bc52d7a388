"""Cost of one order-2 MFPC update and of one constrained MFPC update, beside order 1.

Run: ``python benchmarks/bench_mfpc2.py``. Prints medians in microseconds, measured in this run,
for the tanks' loops (0.1-s sampling; order 1: alpha 5, H 5 s, window 3 s; order 2: alpha 0.25,
H 5 s, window 6 s):

- ``estimator``: one :meth:`AlgebraicEstimator.update` (order 1, then order 2: ``F`` and ``dy/dt``);
- ``estimator + first move``: the update plus the move, the iP's ``-(F + K e) / alpha`` or the
  iPD's ``-(F + K_P e + K_D de/dt) / alpha`` with the gains computed once (``update="hold"``);
- ``estimator + mfpc_closed_form``: the update plus the whole closed-form optimum object;
- ``MFPC.step``: the controller's whole call (observation in, input vector out, signals);
- constrained: ``MFPC.step`` of a loop with ``constrained=True`` when the closed form respects the
  bounds (it is checked on the horizon's pieces) and when it does not (the QP is solved).

Targets: an order-2 MFPC update <= 20 us, a constrained update <= 200 us.
"""

from __future__ import annotations

import numpy as np
from bench_mfpc import median_us  # the benchmarks' timer (this folder is on the path when run as a script)

import mfpc_casadi as mc
from mfpc_casadi.controllers.base import ControlSetup, Observation


def estimator_rows(order: int, alpha: float, window: float, horizon: float, q: float, ts: float) -> list:
    """The estimator, first-move and closed-form timings of one loop of ``order``."""
    est = mc.AlgebraicEstimator(alpha, window, ts, order=order)
    for k in range(int(window / ts) + 2):
        est.update(3.0 + 1e-3 * k, 0.8)
    gains = mc.model_free.mfpc_pd_gains(alpha, horizon, q, 1.0) if order == 2 else (mc.model_free.mfpc_gain(alpha, horizon, q, 1.0), 0.0)
    extra = {"order": 2, "ydot0": 0.0} if order == 2 else {}

    def estimator():
        est.update(3.001, 0.8)

    def first_move():
        F = est.update(3.001, 0.8)
        rate = est.last_ydot if order == 2 else 0.0
        return -(F + gains[0] * 1e-3 + gains[1] * rate) / alpha

    def closed_form():
        F = est.update(3.001, 0.8)
        return mc.mfpc_closed_form(3.001, 3.0, F, alpha, horizon, q, 1.0, **extra).u0

    return [(f"order {order}: estimator", median_us(estimator)),
            (f"order {order}: estimator + first move", median_us(first_move)),
            (f"order {order}: estimator + mfpc_closed_form", median_us(closed_form))]


def step_us(loop, upper: float, y_of_k) -> float:
    """Median ``MFPC.step`` of one loop on the tanks, the input bounded by ``[0, upper]``."""
    tanks = mc.Plant(name="two_tanks", states=["h1", "h2"], inputs=["u"], params={},
                     ode=lambda x, u, p: {"h1": u.u - 0.6 * x.h1, "h2": 0.6 * x.h1 - 0.3 * x.h2}, outputs=["h2"])
    ctrl = mc.MFPC([loop], check_stability=False)
    ctrl.reset(ControlSetup(tanks, 0.1, 0.1, np.array([2.0, 3.0]), np.array([0.8]), np.array([0.0]),
                            np.array([upper]), lambda t: np.full((np.size(t), 1), 3.0)))
    k = [0]

    def step():
        obs = Observation(k=k[0], t=k[0] * 0.1, y=np.array([y_of_k(k[0])]), u_applied=np.array([0.8]),
                          setpoint=np.array([3.0]), control_instant=True)
        k[0] += 1
        return ctrl.step(obs)

    for _ in range(100):
        step()
    return median_us(step, n=2000)


def main() -> None:
    rows = estimator_rows(1, 5.0, 3.0, 5.0, 1e-4, 0.1) + estimator_rows(2, 0.25, 6.0, 5.0, 1.0, 0.1)
    order1 = mc.MFPCLoop("h2", "u", 5.0, 3.0, horizon=5.0, q=1e-4)
    order2 = mc.MFPCLoop("h2", "u", 0.25, 6.0, order=2, horizon=5.0)
    near = lambda k: 3.0 + 1e-3 * np.sin(0.1 * k)  # noqa: E731 - a small error: the bounds stay inactive
    far = lambda k: 3.0 + 2.0 * (k % 2)  # noqa: E731 - 2-m errors: the plan leaves [0, 1.2]
    constrained = mc.MFPCLoop("h2", "u", 0.25, 6.0, order=2, horizon=5.0, constrained=True)
    rows += [("MFPC.step, order 1", step_us(order1, np.inf, near)),
             ("MFPC.step, order 2", step_us(order2, np.inf, near)),
             ("MFPC.step, order 2 constrained, bounds inactive", step_us(constrained, 1e3, near)),
             ("MFPC.step, order 2 constrained, bounds active (QP)", step_us(constrained, 1.2, far))]
    print(f"{'one loop update':55s} {'median (us)':>12s}")
    for name, us in rows:
        print(f"{name:55s} {us:12.2f}")
    values = dict(rows)
    first2 = values["order 2: estimator + first move"]
    print(f"order 2 / order 1 (estimator + first move): {first2 / values['order 1: estimator + first move']:.2f}")
    print(f"target <= 20 us per order-2 update: {'met' if first2 <= 20 else 'NOT met'} ({first2:.1f} us)")
    worst = values["MFPC.step, order 2 constrained, bounds active (QP)"]
    print(f"target <= 200 us per constrained update: {'met' if worst <= 200 else 'NOT met'} ({worst:.1f} us)")


if __name__ == "__main__":
    main()
