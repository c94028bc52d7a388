"""Controller step time of every registered comparison experiment, per plant, in one run.

Run: ``python benchmarks/bench_compare.py [--repeat 3]``. For each plant key of the registry
(``cstr``, ``two_tanks``, ...) every experiment that takes part in comparisons is run ``repeat``
times; the median controller step (``Result.metrics().to_dict()["timing"]``, only calls that computed a
new input) is taken over the runs' medians. Then the ratio MFPC update / NMPC step for each
plant where both ``<plant>-mfpc`` and ``<plant>-nmpc`` are registered. Works with whatever is
registered: missing experiments are reported, not faked.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

from mfpc_casadi.reproduce import experiments


def machine() -> str:
    cpu = platform.processor() or "unknown CPU"
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next(line.split(":", 1)[1].strip() for line in fh if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return f"nproc {usable} (of {os.cpu_count()} CPUs), {cpu}, Python {platform.python_version()}"


def plant_keys() -> list[str]:
    return sorted({experiments.get(name).plant_key for name in experiments.names()})


def step_median(exp, repeat: int) -> tuple[float | None, float | None, int, str, float]:
    """Median over runs of the median controller step; max step; steps per run; controller; wall."""
    medians, maxima, steps, controller = [], [], 0, ""
    start = time.perf_counter()
    for seed in range(repeat):
        timing = exp.run(seed=seed).metrics().to_dict()
        controller = timing["controller"]
        t = timing["timing"]
        steps = t["steps"]
        if t["controller_step_median_s"] is not None:
            medians.append(t["controller_step_median_s"])
            maxima.append(t["controller_step_max_s"])
    wall = (time.perf_counter() - start) / repeat
    med = statistics.median(medians) if medians else None
    return med, max(maxima) if maxima else None, steps, controller, wall


def fmt(seconds: float | None) -> str:
    if seconds is None:
        return "-"
    return f"{seconds * 1e6:9.1f} us" if seconds < 1e-3 else f"{seconds * 1e3:9.2f} ms"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="runs per experiment (median of medians)")
    args = parser.parse_args()
    print(f"machine: {machine()}")
    medians: dict[str, float | None] = {}
    for plant in plant_keys():
        print(f"\nplant {plant}:")
        print(f"  {'experiment':<24} {'controller':<14} {'median step':>12} {'max step':>12} "
              f"{'steps':>6} {'run wall':>10}")
        for exp in experiments.for_plant(plant):
            med, mx, steps, controller, wall = step_median(exp, args.repeat)
            medians[exp.name] = med
            print(f"  {exp.name:<24} {controller:<14} {fmt(med):>12} {fmt(mx):>12} {steps:>6} {wall:>9.2f}s")
    print()
    for plant in plant_keys():
        mfpc, nmpc = f"{plant}-mfpc", f"{plant}-nmpc"
        missing = [n for n in (mfpc, nmpc) if n not in medians]
        if missing:
            print(f"{plant}: MFPC update / NMPC step not available ({', '.join(missing)} not registered)")
        elif medians[mfpc] is None or medians[nmpc] is None:
            print(f"{plant}: MFPC update / NMPC step not available (no timed steps)")
        else:
            ratio = medians[mfpc] / medians[nmpc]
            print(f"{plant}: MFPC update / NMPC step = {fmt(medians[mfpc]).strip()} / {fmt(medians[nmpc]).strip()} "
                  f"= {ratio:.2e} (NMPC is {1 / ratio:.0f}x slower)")


if __name__ == "__main__":
    main()
