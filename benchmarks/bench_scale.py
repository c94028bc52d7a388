"""Many runs at once: the batched engine (:func:`mfpc_casadi.simulate_batch`) against one run at a time.

Run: ``python benchmarks/bench_scale.py [--runs 1000] [--subset 20] [--nmpc-runs 16]
[--nmpc-duration 200]``. Everything is measured in this run, on this machine:

- ``simulate_many`` (sequential, one run at a time) on ``--subset`` runs: seconds per run;
- ``simulate_batch`` on ``--runs`` runs, the first call of the process (it compiles the plant's
  vectorized step, :func:`mfpc_casadi.engine.kernels.batch_kernel`) and a second call (compiled): total
  seconds, seconds per run, the ratio to ``simulate_many``, and where the time goes (set-up,
  the loop's plant steps and controller updates, the rest of the loop, assembly);
- the plant step alone for ``--runs`` runs (one CasADi call per sample): mapped, the JIT-compiled
  step mapped, and the vectorized kernel — whether compiling pays;
- that the batch gives the sequential runs' inputs and states (largest difference);
- ``--nmpc-runs`` NMPC runs (the ``two_tanks-nmpc`` experiment's, 1-s control period, one noise
  seed each) through :func:`mfpc_casadi.compare`: sequential, and on a 2-worker dask
  ``LocalCluster`` (``Client.get_executor(pure=False)``), cold (the workers import the package and
  load IPOPT during the timing) and warm (a running cluster: one short NMPC run per worker
  before the timing); that both give the same IAE column;
- memory per run of a metrics-only comparison (the table's ``memory_usage(deep=True)`` per row)
  and the size of one stored run file.

The runs: the ``two_tanks-mfpc`` experiment's controller (``TANKS_MFPC_LOOPS``) on
``plants.two_tanks_scenario()`` (400 s, 4,000 samples, noise 0.1, nabla = 0.2), seeds 0, 1, ...
Targets: 1,000 runs in under 5 s, >= 50x faster per run than ``simulate_many``; NMPC on 2
workers >= 1.6x faster than sequential; under 5 kB per stored run. The 50x was set against the
0.2 per-run engine; the per-run engine of 0.3 is about 5x faster (``bench_engine.py``), so the
ratio printed is smaller while the batch itself runs at 0.2's speed.
"""

from __future__ import annotations

import argparse
import functools
import tempfile
import time
from pathlib import Path

import numpy as np

import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.engine.kernels import compiled_stepper, jit_compiled
from mfpc_casadi.engine.run import BufferedStep
from mfpc_casadi.reproduce.experiments.mfpc import TANKS_MFPC_LOOPS
from mfpc_casadi.reproduce.experiments.nmpc import TANKS_CONTROL_PERIOD, TANKS_NMPC


class _Clock:
    """Seconds spent in the batch's plant steps (the mapped CasADi call, with its buffer copies)."""

    def __init__(self):
        self.plant = 0.0
        self._call = BufferedStep.__call__

    def __enter__(self):
        clock = self

        def timed(step, x, u, p):
            start = time.perf_counter()
            out = clock._call(step, x, u, p)
            clock.plant += time.perf_counter() - start
            return out

        BufferedStep.__call__ = timed
        return self

    def __exit__(self, *exc):
        BufferedStep.__call__ = self._call


def timed_batch(make, plant, scenario, n_runs):
    """``(results, total seconds, breakdown)`` of one ``simulate_batch`` call."""
    with _Clock() as clock:
        start = time.perf_counter()
        results = mc.simulate_batch(plant, make, scenario, seeds=range(n_runs))
        total = time.perf_counter() - start
    control = float(sum(r.step_times.sum() for r in results))  # each call's time, shared by its runs
    return results, total, {"plant steps": clock.plant, "controller updates": control}


def step_cost(plant, scenario, n_runs, repeat=200):
    """Seconds per sample of the plant step for ``n_runs`` runs: plain map, JIT map, vectorized kernel."""
    true = scenario.true_plant
    x = np.tile(true.state_vector(scenario.x0), (n_runs, 1))
    u = np.tile(plant.input_vector(scenario.u0), (n_runs, 1))
    p = np.tile(true.param_vector(), (n_runs, 1))
    step = true.stepper(scenario.sample_time, "rk4", 10)
    variants = {"mapped (CasADi VM)": step.map(n_runs), "JIT step, mapped": jit_compiled(step).map(n_runs),
                "vectorized kernel": compiled_stepper(true, scenario.sample_time, "rk4", 10, n_runs)}
    out = {}
    for name, function in variants.items():
        buf, call = function.buffer()
        for i, a in enumerate((x, u, p)):
            buf.set_arg(i, memoryview(a))
        res = np.empty_like(x)
        buf.set_res(0, memoryview(res))
        call()
        start = time.perf_counter()
        for _ in range(repeat):
            call()
        out[name] = (time.perf_counter() - start) / repeat
    return out


def nmpc() -> mc.NMPC:
    return mc.NMPC(TANKS_NMPC)


def _warm_worker() -> bool:
    """One short NMPC run in a worker: the package imported and IPOPT loaded, as in a running cluster."""
    scenario = plants.two_tanks_scenario(duration=2.0, control_period=TANKS_CONTROL_PERIOD)
    return mc.simulate(plants.two_tanks(), nmpc(), scenario).outcome.completed


def timed_compare(scenario, runs: int, executor=None) -> tuple[float, mc.Comparison]:
    start = time.perf_counter()
    cmp = mc.compare(plants.two_tanks(), {"NMPC": nmpc}, scenario, seeds=runs, executor=executor, progress=False)
    return time.perf_counter() - start, cmp


def nmpc_on_dask(runs: int, duration: float) -> None:
    """NMPC runs sequential and on a 2-worker LocalCluster (cold, then warm), in this run."""
    import distributed

    scenario = plants.two_tanks_scenario(duration=duration, control_period=TANKS_CONTROL_PERIOD)
    sequential, table = timed_compare(scenario, runs)
    timings = {}
    for label in ("cold", "warm"):
        with distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1,
                                      dashboard_address=None) as cluster, distributed.Client(cluster) as client:
            if label == "warm":
                client.run(_warm_worker)
            timings[label], on_dask = timed_compare(scenario, runs, client.get_executor(pure=False))
    same = np.allclose(table.table["h2.iae"].to_numpy(),
                       on_dask.table.sort_values("seed")["h2.iae"].to_numpy(), rtol=1e-12, atol=0.0)
    print(f"{runs} NMPC runs of {duration:g} s: sequential {sequential:.2f} s; 2-worker LocalCluster cold "
          f"{timings['cold']:.2f} s ({sequential / timings['cold']:.2f}x), warm {timings['warm']:.2f} s "
          f"({sequential / timings['warm']:.2f}x; target >= 1.6x); same IAE column: {same}")


def stored_run_size() -> None:
    pi = functools.partial(mc.PI, [mc.PILoop("h2", "u", kp=0.5, ti=20.0)])
    short = plants.two_tanks_scenario(duration=20.0)
    with tempfile.TemporaryDirectory() as store:
        cmp = mc.compare(plants.two_tanks(), {"PI": pi}, short, seeds=200, store=store, progress=False)
        per_row = cmp.table.memory_usage(deep=True).sum() / len(cmp.table)
        files = list((Path(store) / "runs").glob("*.json"))
        per_file = sum(f.stat().st_size for f in files) / len(files)
    print(f"metrics-only table: {per_row / 1e3:.2f} kB per run in memory; stored run file {per_file / 1e3:.2f} kB "
          f"(target < 5 kB)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=1000)
    parser.add_argument("--subset", type=int, default=20)
    parser.add_argument("--nmpc-runs", type=int, default=16)
    parser.add_argument("--nmpc-duration", type=float, default=200.0)
    args = parser.parse_args()
    plant, scenario = plants.two_tanks(), plants.two_tanks_scenario()
    make = functools.partial(mc.MFPC, TANKS_MFPC_LOOPS)
    n = scenario.n_samples

    start = time.perf_counter()
    sequential = mc.simulate_many(plant, make, [scenario] * args.subset, seeds=list(range(args.subset)))
    per_run_seq = (time.perf_counter() - start) / args.subset
    print(f"simulate_many, sequential: {args.subset} runs of {n} samples, {per_run_seq:.3f} s per run")

    for label in ("first call (compiles the step)", "second call"):
        results, total, parts = timed_batch(make, plant, scenario, args.runs)
        per_run = total / args.runs
        rest = total - parts["plant steps"] - parts["controller updates"]
        print(f"simulate_batch, {label}: {args.runs} runs in {total:.2f} s ({per_run * 1e3:.2f} ms per run), "
              f"{per_run_seq / per_run:.0f}x faster per run than simulate_many; target < 5 s: "
              f"{'met' if total < 5 else 'NOT met'}")
        print(f"    per sample: plant steps {parts['plant steps'] / n * 1e3:.3f} ms, controller updates "
              f"{parts['controller updates'] / n * 1e3:.3f} ms; rest (set-up, engine, assembly) {rest:.2f} s")

    diffs = [max(np.nanmax(np.abs(b.x - s.x)), np.nanmax(np.abs(b.u - s.u))) for b, s in zip(results, sequential)]
    print(f"batch vs sequential, first {args.subset} runs: largest |difference| in states and inputs {max(diffs):.1e}; "
          f"outcomes equal: {all(b.outcome == s.outcome for b, s in zip(results, sequential))}")

    costs = step_cost(plant, scenario, args.runs)
    base = costs["mapped (CasADi VM)"]
    print(f"plant step for {args.runs} runs, one CasADi call: " + ", ".join(
        f"{name} {c * 1e3:.3f} ms ({base / c:.1f}x)" for name, c in costs.items()))
    nmpc_on_dask(args.nmpc_runs, args.nmpc_duration)
    stored_run_size()


if __name__ == "__main__":
    main()
