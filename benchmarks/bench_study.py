"""Comparisons at scale: NMPC runs on a 2-worker dask LocalCluster against sequential runs, and
the memory a stored run takes, measured in one run.

Run: ``python benchmarks/bench_study.py [--runs 8] [--duration 100]``. The NMPC is the
``two_tanks-nmpc`` experiment's (1-s control period); each run has its own noise seed. The
memory figure is the table's size per row (``DataFrame.memory_usage(deep=True)``) of a
metrics-only comparison, and the size of one stored run file.
"""

from __future__ import annotations

import argparse
import functools
import tempfile
import time
from pathlib import Path

import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.experiments.nmpc import TANKS_CONTROL_PERIOD, TANKS_NMPC


def nmpc():
    return mc.NMPC(TANKS_NMPC)


def timed_compare(scenario, runs: int, executor=None) -> tuple[float, object]:
    start = time.perf_counter()
    cmp = mc.compare(plants.two_tanks(), {"NMPC": nmpc}, scenario, seeds=runs, executor=executor, progress=False)
    return time.perf_counter() - start, cmp


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--runs", type=int, default=8)
    parser.add_argument("--duration", type=float, default=100.0)
    args = parser.parse_args()
    import distributed

    scenario = plants.two_tanks_scenario(duration=args.duration, control_period=TANKS_CONTROL_PERIOD)
    sequential, table = timed_compare(scenario, args.runs)
    with distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        client.submit(functools.partial(sum, [1])).result()  # workers up before timing
        on_dask, dask_table = timed_compare(scenario, args.runs, client.get_executor(pure=False))
    print(f"{args.runs} NMPC runs of {args.duration:g} s: sequential {sequential:.2f} s, "
          f"2-worker LocalCluster {on_dask:.2f} s, speed-up {sequential / on_dask:.2f}x")
    same = (table.table["h2.iae"].round(12) == dask_table.table.sort_values("seed")["h2.iae"].round(12).values).all()
    print(f"identical IAE column on both: {bool(same)}")

    pi = functools.partial(mc.PI, [mc.PILoop("h2", "u", kp=0.5, ti=20.0)])
    short = plants.two_tanks_scenario(duration=20.0)
    with tempfile.TemporaryDirectory() as store:
        cmp = mc.compare(plants.two_tanks(), {"PI": pi}, short, seeds=200, store=store, progress=False)
        per_row = cmp.table.memory_usage(deep=True).sum() / len(cmp.table)
        files = list((Path(store) / "runs").glob("*.json"))
        per_file = sum(f.stat().st_size for f in files) / len(files)
    print(f"metrics-only table: {per_row / 1e3:.2f} kB per run in memory; stored run file {per_file / 1e3:.2f} kB")


if __name__ == "__main__":
    main()
