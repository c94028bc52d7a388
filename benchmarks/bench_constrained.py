"""Time per solve of the constrained ultra-local QP, per conic plugin and number of pieces.

Run: ``python benchmarks/bench_constrained.py [--calls 2000] [--pieces 10 20 50]``. The
problems: the tanks' loop (order 1, alpha 5, H 5 s, q 1e-4, r 1) and an order-2 loop (alpha
0.25, H 10 s), each with the bounds [0, inf) and [0, 2], for 10, 20 and 50 pieces over the
horizon. Three situations per problem: a small error (no bound active), a larger one (a bound
active, terminal met) and a terminal out of reach (one solve: its smallest residual). The
script prints whether a bound is active and the terminal met, and per plugin the median of
``--calls`` warm calls of ``ConstrainedUltraLocalQP.solve`` in microseconds (the issue's target
for a constrained MFPC update: <= 200 us) and the largest input difference ``|du|`` to qpOASES
(a primal active-set solver: exact to rounding).
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import casadi as ca
import numpy as np

from mfpc_casadi.constrained import SOLVERS, ConstrainedDesign, ConstrainedUltraLocalQP, InputConstraints

from bench_compare import machine  # the sibling script (benchmarks/ is on sys.path when run)

#: (label, order, alpha, horizon, {bounds: {situation: solve() keywords}}).
PROBLEMS = (
    ("tanks order 1", 1, 5.0, 5.0, {
        (0.0, math.inf): {"small error": dict(e0=-2.0, a=-1.0, u_prev=0.2),
                          "bound active": dict(e0=4.97, a=-1.0, u_prev=0.2),
                          "out of reach": dict(e0=30.0, a=-1.0, u_prev=0.2)},
        (0.0, 2.0): {"small error": dict(e0=-2.0, a=-1.0, u_prev=0.2),
                     "bound active": dict(e0=-44.8, a=-1.0, u_prev=0.2),
                     "out of reach": dict(e0=30.0, a=-1.0, u_prev=0.2)},
    }),
    ("order 2", 2, 0.25, 10.0, dict.fromkeys(((0.0, math.inf), (0.0, 2.0)), {
        "small error": dict(e0=0.5, a=-0.05, u_prev=0.2, v0=0.0),
        "bound active": dict(e0=-2.0, a=-0.05, u_prev=0.2, v0=0.0),
        "out of reach": dict(e0=4.0, a=-0.05, u_prev=0.2, v0=0.0),
    })),
)


def median_us(qp: ConstrainedUltraLocalQP, data: dict, calls: int) -> float:
    for _ in range(min(50, calls)):  # warm: memory allocated, caches filled
        qp.solve(**data)
    times = []
    for _ in range(calls):
        start = time.perf_counter()
        qp.solve(**data)
        times.append(time.perf_counter() - start)
    return statistics.median(times) * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=2000, help="timed calls per case")
    parser.add_argument("--pieces", type=int, nargs="+", default=[10, 20, 50], help="pieces over the horizon")
    parser.add_argument("--q", type=float, default=1e-4, help="weight of e^2")
    args = parser.parse_args()
    solvers = [s for s in SOLVERS if ca.has_conic(s)]
    print(f"machine: {machine()}; CasADi {ca.__version__}; plugins {solvers}")
    print(f"{'problem':14} {'bounds':10} {'n':>3} {'situation':13} {'active':6} {'met':4} "
          + " ".join(f"{s + ' us, |du|':>14}" for s in solvers))
    for label, order, alpha, horizon, cases in PROBLEMS:
        for (lower, upper), situations in cases.items():
            for n in args.pieces:
                design = ConstrainedDesign(order=order, alpha=alpha, horizon=horizon, q=args.q, r=1.0,
                                           piece_time=horizon / n, constraints=InputConstraints(lower, upper))
                qps = {s: ConstrainedUltraLocalQP(design, solver=s) for s in solvers}
                for name, data in situations.items():
                    print(f"{label:14} {f'[{lower:g}, {upper:g}]':10} {n:3d} {name:13} "
                          + row(qps, data, args.calls))


def row(qps: dict, data: dict, calls: int) -> str:
    """Activity, terminal, and per plugin the median time and the largest input gap to qpOASES."""
    plans = {s: qp.solve(**data) for s, qp in qps.items()}
    ref = plans.get("qpoases", next(iter(plans.values())))
    cells = [f"{median_us(qps[s], data, calls):6.0f} {float(np.max(np.abs(p.inputs - ref.inputs))):7.0e}"
             if p.success else f"{'failed':>14}" for s, p in plans.items()]
    return f"{'yes' if ref.active else 'no':6} {'yes' if ref.terminal_residual == 0 else 'no':4} " + " ".join(cells)


if __name__ == "__main__":
    main()
