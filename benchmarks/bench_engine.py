"""The per-run engine, the MFPC update and the batched engine, against a checkout of 0.2.0, in one run.

Run: ``python benchmarks/bench_engine.py [--base /work/base] [--runs 1000] [--repeat 5]``. Each
version is measured in its own subprocess (``PYTHONPATH`` set to its checkout, so both import
``mfpc_casadi``), one after the other on the same machine, and the ratios printed:

- ``two_tanks-mfpc run``: wall time of the experiment's 400-s run (4,000 samples, RK4), best of
  ``--repeat``: set-up, loop (measure, MFPC update, plant step, checks) and assembly;
- ``MFPC update``: the median of that run's timed controller calls (``result.step_times``: the
  updates at control instants, the calls that return an input), per loop;
- ``simulate_batch``: ``--runs`` runs of that controller on ``plants.two_tanks_scenario()``
  (seeds 0, 1, ...), the first call of the process (it compiles, or loads, the plant's
  vectorized step) and a second call.

Targets: the per-run engine >= 1.5x faster than 0.2.0, the MFPC update <= 10 us per loop,
``simulate_batch`` no slower than 0.2.0.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent.parent


def _experiments():
    """The experiment registry of either layout (0.2: ``mfpc_casadi.experiments``), from the
    checkout imported (not from an installed copy of the other layout)."""
    import importlib

    import mfpc_casadi

    old = (Path(mfpc_casadi.__file__).parent / "experiments").is_dir()
    return importlib.import_module("mfpc_casadi.experiments" if old else "mfpc_casadi.reproduce.experiments")


def measure(runs: int, repeat: int) -> dict:
    """The figures of the ``mfpc_casadi`` this process imports (the child's work)."""
    import functools

    import mfpc_casadi as mc
    from mfpc_casadi import plants

    exp = _experiments().get("two_tanks-mfpc")
    result = exp.run()  # warm-up: imports, the stepper, the stability verdicts
    walls = []
    for _ in range(repeat):
        start = time.perf_counter()
        result = exp.run()
        walls.append(time.perf_counter() - start)
    model, controller, scenario = exp.build()
    make = functools.partial(mc.MFPC, controller.loops, update=controller.update)
    batch = []
    for _ in range(2):
        start = time.perf_counter()
        mc.simulate_batch(model, make, plants.two_tanks_scenario(), seeds=range(runs), oscillation_warning=False,
                          chattering_warning=False)
        batch.append(time.perf_counter() - start)
    return {"version": mc.__version__, "run": min(walls),
            "update": float(np.median(result.step_times)) / len(controller.loops),
            "batch_first": batch[0], "batch_second": batch[1]}


def child(path: Path, runs: int, repeat: int) -> dict:
    """:func:`measure` in a subprocess importing the package from ``path``."""
    env = {**os.environ, "PYTHONPATH": str(path), "MPLBACKEND": "Agg"}
    out = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--child", "--runs", str(runs), "--repeat", str(repeat)],
                         env=env, cwd=str(path), capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base", default="/work/base", help="checkout of 0.2.0 (default: /work/base)")
    parser.add_argument("--runs", type=int, default=1000, help="runs of the simulate_batch call (default: 1000)")
    parser.add_argument("--repeat", type=int, default=5, help="per-run engine: best of this many runs (default: 5)")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(measure(args.runs, args.repeat)))
        return
    base = child(Path(args.base), args.runs, args.repeat)
    new = child(HERE, args.runs, args.repeat)
    rows = [("two_tanks-mfpc run (s, best of %d)" % args.repeat, "run", 1.0),
            ("MFPC update at a control instant (us per loop)", "update", 1e6),
            (f"simulate_batch, {args.runs} runs, first call (s)", "batch_first", 1.0),
            (f"simulate_batch, {args.runs} runs, second call (s)", "batch_second", 1.0)]
    print(f"{'':52s} {base['version']:>10s} {new['version']:>10s} {'speed-up':>9s}")
    for label, key, scale in rows:
        print(f"{label:52s} {base[key] * scale:10.3f} {new[key] * scale:10.3f} {base[key] / new[key]:8.2f}x")
    print(f"targets: per-run engine >= 1.5x: {'met' if base['run'] / new['run'] >= 1.5 else 'NOT met'}; "
          f"MFPC update <= 10 us per loop: {'met' if new['update'] <= 10e-6 else 'NOT met'}; "
          f"simulate_batch no slower: {'met' if new['batch_second'] <= base['batch_second'] else 'NOT met'}")


if __name__ == "__main__":
    main()
