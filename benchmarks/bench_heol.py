"""Cost of flatness and HEOL: deriving a FlatSystem, one HEOL update, the flat maps in batch.

Run: ``python benchmarks/bench_heol.py``. Targets: deriving the CSTR's FlatSystem in
under 2 s; one HEOL update in under 50 us per loop. The update's hot path is array lookups:
``y*``, ``u*`` and ``alpha`` are computed in batches of samples (one mapped CasADi call of the
flat maps), so the per-sample cost is the estimators' FIR dot products and a few numpy ops.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.reproduce import experiments


def timed(func, repeat: int) -> list[float]:
    out = []
    for _ in range(repeat):
        start = time.perf_counter()
        func()
        out.append(time.perf_counter() - start)
    return out


def main() -> None:
    cstr = plants.cstr()
    op = plants.cstr_operating_point()
    derive = timed(lambda: mc.FlatSystem(cstr, ["c", "h"], guess=op), repeat=5)
    print(f"derive FlatSystem(cstr, ['c', 'h']): median {statistics.median(derive) * 1e3:.1f} ms, "
          f"first {derive[0] * 1e3:.1f} ms (target < 2000 ms)")
    tanks = plants.two_tanks()
    derive = timed(lambda: mc.FlatSystem(tanks, ["h2"]), repeat=5)
    print(f"derive FlatSystem(two_tanks, ['h2']): median {statistics.median(derive) * 1e3:.1f} ms")

    flat = mc.FlatSystem(cstr, ["c", "h"], guess=op)
    n = 1000
    derivs = {"c": [np.full(n, op["c"]), np.zeros(n), np.zeros(n)], "h": [np.full(n, op["h"]), np.zeros(n)]}
    batch = timed(lambda: flat.states_inputs(derivs), repeat=5)
    print(f"CSTR flat map (Newton on T), {n} points in one mapped call: {min(batch) / n * 1e6:.2f} us per point")

    for name in ("cstr-heol", "two_tanks-heol"):
        exp = experiments.get(name)
        n_loops = len(exp.build()[1].flat.outputs)
        runs = [exp.run() for _ in range(3)]
        steps = np.concatenate([r.step_times for r in runs])
        med = float(np.median(steps))
        wall = min(timed(lambda: exp.run(), repeat=3))
        print(f"{name}: HEOL update median {med * 1e6:.1f} us ({med / n_loops * 1e6:.1f} us per loop, "
              f"{n_loops} loop(s); target < 50 us per loop), p99 {np.quantile(steps, 0.99) * 1e6:.1f} us, "
              f"max {steps.max() * 1e3:.2f} ms (a batch of the nominal trajectory); whole run {wall * 1e3:.0f} ms")


if __name__ == "__main__":
    main()
