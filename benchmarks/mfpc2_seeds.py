"""The order-2 tank claims over noise seeds: order-1 vs order-2 MFPC, constrained, tuned.

Run: ``python benchmarks/mfpc2_seeds.py [--seeds 5]``. Prints, per experiment of
:mod:`mfpc_casadi.reproduce.experiments.mfpc_order2` (and the paper's ``two_tanks-mfpc``), the h2 IAE per seed,
the worst segment-final error, the level range, the smallest applied input, the saturation
fraction, the input's total variation (the price of a faster loop under noise) and whether any
run oscillates, on the paper's scenario (nabla = 0.2, noise std 0.1).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import mfpc_casadi as mc
from mfpc_casadi.reproduce import experiments

NAMES = ("two_tanks-mfpc", "two_tanks-mfpc2", "two_tanks-mfpc2-constrained", "two_tanks-mfpc-tuned")


def seed_runs(name: str, seeds: list[int]) -> list:
    """The experiment's runs (batched where its controller can be)."""
    exp = experiments.get(name)
    model, controller, scenario = exp.build()
    if mc.engine.batch.supports_batch(controller):
        return mc.simulate_batch(model, lambda: exp.build()[1], [scenario] * len(seeds), seeds=seeds)
    return [mc.simulate(model, exp.build()[1], scenario, seed=s) for s in seeds]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    seeds = list(range(parser.parse_args().seeds))
    print(f"{'experiment':30s} {'h2 IAE per seed':>40s} {'mean':>7s} {'final':>6s} {'levels':>13s} "
          f"{'u min':>6s} {'sat.':>5s} {'u TV':>6s} {'osc.':>5s} {'s':>5s}")
    for name in NAMES:
        start = time.perf_counter()
        metrics = [r.metrics() for r in seed_runs(name, seeds)]
        iae = np.array([m.outputs["h2"].iae if m.completed else np.inf for m in metrics])
        final = max(max(m.outputs["h2"].segment_final_abs_errors) for m in metrics)
        low = min(min(m.states["h1"].min, m.states["h2"].min) for m in metrics)
        high = max(max(m.states["h1"].max, m.states["h2"].max) for m in metrics)
        u_min = min(m.inputs["u"].min for m in metrics)
        sat = np.mean([m.inputs["u"].saturation_fraction for m in metrics])
        osc = any(m.outputs["h2"].oscillating for m in metrics)
        tv = np.mean([m.inputs["u"].total_variation for m in metrics])
        print(f"{name:30s} {' '.join(f'{v:6.1f}' for v in iae):>40s} {iae.mean():7.1f} {final:6.3f} "
              f"{f'[{low:.2f}, {high:.2f}]':>13s} {u_min:6.3f} {sat:5.3f} {tv:6.0f} {str(osc):>5s} "
              f"{time.perf_counter() - start:5.1f}")


if __name__ == "__main__":
    main()
