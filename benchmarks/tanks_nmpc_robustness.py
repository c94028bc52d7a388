"""The two-tank robustness grid for the NMPC alone: h2 IAE medians per nabla.

Run: ``python benchmarks/tanks_nmpc_robustness.py [--seeds 5]``. The full grid of
``two_tanks-robustness`` (nabla -0.4..+0.4 x noise 0, 0.1, 0.2; noise-free scenarios once),
``--seeds`` noise seeds, the NMPC of the study only: a quick re-measure of its row after a change
of ``TANKS_NMPC`` without the hour the whole study takes.
"""

from __future__ import annotations

import argparse

from mfpc_casadi import plants
from mfpc_casadi.reproduce import robustness


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    args = parser.parse_args()
    grid, axes = robustness.tanks_grid(robustness.FULL.nabla, robustness.FULL.noise)
    controllers = {"NMPC": robustness.tanks_controllers()["NMPC"]}
    cmp = robustness.run_grid(plants.two_tanks(), controllers, grid, axes, list(range(args.seeds)),
                            lambda sc: sc.noise_std, progress=True)
    t = cmp.table
    medians = t.groupby("nabla")["h2.iae"].median()
    failures = t.groupby("nabla")["solver.failures"].sum()
    print(f"{len(t)} NMPC runs, {int(t['diverged'].sum())} diverged")
    for nabla, iae in medians.items():
        print(f"nabla {nabla:+.1f}: median h2 IAE {iae:.0f}, failed solves {int(failures[nabla])}")


if __name__ == "__main__":
    main()
