"""Time per solve of the constrained ultra-local QP, per conic plugin and number of pieces.

Run: ``python benchmarks/bench_constrained.py [--calls 2000] [--pieces 10 20 50]
[--table uniform|graded|both] [--solvers daqp qpoases]``.

Uniform table: the tanks' loop (order 1, alpha 5, H 5 s, q 1e-4, r 1) and an order-2 loop
(alpha 0.25, H 10 s), each with the bounds [0, inf) and [0, 2], for 10, 20 and 50 pieces over
the horizon. Three situations per problem: a small error (no bound active), a larger one (a
bound active, terminal met) and a terminal out of reach (one solve: its smallest residual).

Graded table: the paper's tanks with a 0.1-s control period, order 2 (two_tanks-mfpc2: alpha
0.25, H 5 s, q = r = 1; steady input 0.87, so ``F = -0.22``) and order 1 (alpha 5, H 5 s, q
1e-4, r 1), u >= 0: uniform pieces of 0.5, 0.2 and 0.1 s against graded ones (first piece
0.1 s, then geometric, :func:`~mfpc_casadi.model_free.constrained.graded_pieces`) with 10, 15 and 20
pieces. Situations: a small error, a 2-m set-point drop (order 2: u >= 0 holds the first
move), a 2-m rise (order 2: u >= 0 holds the braking, the first move is free), a bound active
(order 1), a terminal out of reach. ``|du0|`` is the first move's distance to the 0.1-s uniform plan's
(what the receding-horizon loop applies for 0.1 s).

Per plugin: the median of ``--calls`` warm calls of ``ConstrainedUltraLocalQP.solve`` in
microseconds (the issue's target for a constrained MFPC update: <= 200 us) and the largest
input difference ``|du|`` to qpOASES (a primal active-set solver: exact to rounding).
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import casadi as ca
import numpy as np
from bench_compare import machine  # the sibling script (benchmarks/ is on sys.path when run)

from mfpc_casadi.model_free.constrained import (SOLVERS, ConstrainedDesign, ConstrainedUltraLocalQP, InputConstraints,
                                                graded_pieces)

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


#: Graded table: (label, order, alpha, horizon, q, {situation: solve() keywords}); bounds [0, inf).
GRADED_PROBLEMS = (
    ("tanks order 2", 2, 0.25, 5.0, 1.0, {
        "small error": dict(e0=0.3, a=-0.22, u_prev=0.87, v0=0.0),
        "2-m drop": dict(e0=2.0, a=-0.22, u_prev=0.87, v0=0.0),
        "2-m rise": dict(e0=-2.0, a=-0.22, u_prev=0.87, v0=0.0),
        "out of reach": dict(e0=4.0, a=-0.22, u_prev=0.87, v0=0.0)}),
    ("tanks order 1", 1, 5.0, 5.0, 1e-4, {
        "small error": dict(e0=-2.0, a=-1.0, u_prev=0.2),
        "bound active": dict(e0=4.97, a=-1.0, u_prev=0.2),
        "out of reach": dict(e0=30.0, a=-1.0, u_prev=0.2)}),
)

#: Graded table's meshes: (label, piece_time) over H = 5 s; the 0.1-s uniform one is the reference.
CONTROL_PERIOD = 0.1
MESHES = (("uniform 0.5", 0.5), ("uniform 0.2", 0.2), ("uniform 0.1", CONTROL_PERIOD)) + tuple(
    (f"graded {n}", graded_pieces(5.0, CONTROL_PERIOD, n)) for n in (10, 15, 20))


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
    parser.add_argument("--q", type=float, default=1e-4, help="weight of e^2 (uniform table)")
    parser.add_argument("--table", choices=("uniform", "graded", "both"), default="both", help="which tables")
    parser.add_argument("--solvers", nargs="+", default=None, help="conic plugins (default: all available)")
    args = parser.parse_args()
    solvers = [s for s in (args.solvers or SOLVERS) if ca.has_conic(s)]
    print(f"machine: {machine()}; CasADi {ca.__version__}; plugins {solvers}")
    if args.table in ("uniform", "both"):
        uniform_table(args, solvers)
    if args.table in ("graded", "both"):
        graded_table(args.calls, solvers)


def uniform_table(args, solvers: list) -> None:
    """The uniform pieces' table (module docstring)."""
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


def graded_table(calls: int, solvers: list) -> None:
    """Uniform against graded pieces on the tanks, u >= 0 (module docstring)."""
    print(f"\n{'problem':14} {'mesh':12} {'n':>3} {'last h':>6} {'situation':13} {'|du0|':>7} {'active':6} {'met':4} "
          + " ".join(f"{s + ' us, |du|':>14}" for s in solvers))
    for label, order, alpha, horizon, q, situations in GRADED_PROBLEMS:
        designs = {mesh: ConstrainedDesign(order=order, alpha=alpha, horizon=horizon, q=q, r=1.0, piece_time=pieces,
                                           constraints=InputConstraints(0.0, math.inf)) for mesh, pieces in MESHES}
        reference = ConstrainedUltraLocalQP(designs["uniform 0.1"], solver="qpoases")
        for mesh, design in designs.items():
            qps = {s: ConstrainedUltraLocalQP(design, solver=s) for s in solvers}
            exact = qps.get("qpoases") or ConstrainedUltraLocalQP(design, solver="qpoases")
            for name, data in situations.items():
                plan = exact.solve(**data)
                du0 = abs(plan.u0 - reference.solve(**data).u0)
                print(f"{label:14} {mesh:12} {design.n_pieces:3d} {design.piece_times[-1]:6.3f} {name:13} {du0:7.1e} "
                      + row(qps, data, calls))


def row(qps: dict, data: dict, calls: int) -> str:
    """Activity, terminal, and per plugin the median time and the largest input gap to qpOASES."""
    plans = {s: qp.solve(**data) for s, qp in qps.items()}
    ref = plans.get("qpoases", next(iter(plans.values())))
    cells = [f"{median_us(qps[s], data, calls):6.0f} {float(np.max(np.abs(p.inputs - ref.inputs))):7.0e}"
             if p.success else f"{'failed':>14}" for s, p in plans.items()]
    return f"{'yes' if ref.active else 'no':6} {'yes' if ref.terminal_residual == 0 else 'no':4} " + " ".join(cells)


if __name__ == "__main__":
    main()
