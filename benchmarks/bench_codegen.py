"""Speed of the generated C controller (issue 13) beside the Python controller, and whether
``-ffast-math`` changes its results.

Run: ``python benchmarks/bench_codegen.py [--calls 1000000] [--repeats 5]``. For each experiment
(``two_tanks-mfpc``, ``two_tanks-ip``, ``cstr-mfpc``, ``two_tanks-mfpc2``, ``cstr-heol``,
``two_tanks-heol``; HEOL's nominal trajectory tabulated for the run; ``two_tanks-mfpc2-constrained``,
whose QP moves are rare: its per-call figure is the mean over the run, double only), in this one run:

1. the Python controller is simulated (seed 0): the recorded run;
2. its controller is generated (:func:`mfpc_casadi.generate_c`, double and float) and built with
   ``benchmarks/codegen_harness.c`` by ``cc -std=c99 -Wall -Wextra -Werror -pedantic -O2``, without
   and with ``-ffast-math`` (float: without);
3. the harness replays the recorded run's noisy measurements and set-points through ``name_step``
   (``NAME_reset`` at each wrap, so every call is a step of the recorded closed loop) ``--calls``
   times, ``--repeats`` times: the fastest repeat's CPU time per call is reported, and per loop
   (per call / loops), against the target of 100 ns per loop update;
4. the Python controller's ``step`` is timed on the same observations (each call, the
   observation built beforehand): mean per call in microseconds;
5. match: the harness's inputs over one replay of the recorded run against the Python
   controller's, max error relative to each input's range (the tests ask 1e-12 pointwise of
   the unconstrained loops; the constrained loop's QP agrees with daqp's to its tolerance), and the same over the run with a
   dropout (NaN) every 37th sample, where ``-ffast-math``'s "no NaN" assumption bites.

Also printed: ``sizeof(name_state)`` in bytes per experiment.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

import mfpc_casadi as mc
from mfpc_casadi.codegen import CodegenError, scenario_setup
from mfpc_casadi.core.compiler import CompilerError, find_compiler
from mfpc_casadi.reproduce import experiments

EXPERIMENTS = ("two_tanks-mfpc", "two_tanks-ip", "cstr-mfpc", "two_tanks-mfpc2", "cstr-heol", "two_tanks-heol",
               "two_tanks-mfpc2-constrained")
HARNESS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "codegen_harness.c")
STRICT = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2")
#: The builds compared: (label, precision, extra flags).
VARIANTS = (("-O2", "double", ()), ("-O2 -ffast-math", "double", ("-ffast-math",)), ("float -O2", "float", ()))
TARGET_NS_PER_LOOP = 100.0
DROPOUT_EVERY = 37


def python_replay(ctrl, setup, times, ys, setpoints) -> tuple[np.ndarray, np.ndarray]:
    """Step ``ctrl`` on the observations (each sample's full output vector and set-points), the
    applied input its own clipped command, as :func:`~mfpc_casadi.engine.simulate.simulate` does; the
    inputs after each step and each call's time in seconds."""
    ctrl.reset(setup)
    u = setup.u0.copy()
    rows, seconds = [], []
    per = setup.samples_per_period
    for k, (y, sp) in enumerate(zip(ys, setpoints)):
        obs = mc.Observation(k=k, t=float(times[k]), y=y.copy(), u_applied=u.copy(), setpoint=sp.copy(),
                             control_instant=k % per == 0)
        start = time.perf_counter()
        command = ctrl.step(obs)
        seconds.append(time.perf_counter() - start)
        if command is not None:
            u = np.clip(np.asarray(command, dtype=float), setup.input_lower, setup.input_upper)
        rows.append(u.copy())
    return np.array(rows), np.array(seconds)


def stdin_of(gen, ys, setpoints) -> str:
    """The harness's input: per sample the loops' outputs, then their set-points (``repr``: exact)."""
    take = [lp.output_index for lp in gen.loops]
    rows = np.hstack([ys[:, take], setpoints[:, take]])
    return "".join(" ".join(repr(float(v)) for v in row) + "\n" for row in rows)


def build_harness(cc: str, gen, flags, n_samples: int, where: str) -> str:
    """Compile the harness around ``gen``'s code; the program's path."""
    program = os.path.join(where, f"{gen.name}_harness{'_fast' if '-ffast-math' in flags else ''}")
    cmd = [cc, *STRICT, *flags, f"-I{gen.directory}", f"-DCTRL_NAME={gen.name}", f"-DCTRL_UPPER={gen.name.upper()}",
           f'-DCTRL_HEADER="{gen.name}.h"', f"-DMAX_SAMPLES={n_samples}", "-o", program, HARNESS, gen.source, "-lm"]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise CompilerError(f"{' '.join(cmd)} failed:\n{done.stderr}")
    return program


def run(program: str, args, text: str) -> str:
    done = subprocess.run([program, *args], input=text, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"{program} {' '.join(args)} failed ({done.returncode}): {done.stderr.strip()}")
    return done.stdout


def max_relative(u_ref: np.ndarray, u: np.ndarray) -> float:
    """Max over the run of |u - u_ref|, per input relative to that input's max |u_ref| (a NaN in
    u counts as infinite). Normwise: a plan at a bound (u_ref 6e-9 from daqp, exactly 0 in C)
    would make a pointwise ratio 1 (the tests' pointwise 1e-12 implies this one)."""
    scale = np.maximum(np.max(np.abs(u_ref), axis=0), np.finfo(float).tiny)
    err = np.abs(u - u_ref) / scale
    return float(np.max(np.where(np.isnan(err), np.inf, err)))


def replay_inputs(program: str, text: str) -> np.ndarray:
    return np.array([[float(v) for v in line.split()] for line in run(program, ["replay"], text).splitlines()])


def bench(name: str, cc: str, calls: int, repeats: int, scratch: str) -> dict:
    model, ctrl, sc = experiments.get(name).build()
    recorded = mc.simulate(model, ctrl, sc, seed=0)
    assert recorded.status == "ok", recorded.outcome
    setup = scenario_setup(model, sc)
    n = len(recorded.t) - 1  # the controller steps at samples 0 .. n - 1
    ys, sps, times = recorded.y_meas[:n], recorded.setpoints[:n], recorded.t[:n]
    u_py, seconds = python_replay(ctrl, setup, times, ys, sps)
    assert np.array_equal(u_py, recorded.u[:n]), "the Python replay is not the recorded run"
    dropped = ys.copy()
    dropped[DROPOUT_EVERY::DROPOUT_EVERY] = np.nan
    u_py_dropped, _ = python_replay(ctrl, setup, times, dropped, sps)
    row = {"experiment": name, "python_us": float(np.mean(seconds)) * 1e6,
           "python_us_median": float(np.median(seconds)) * 1e6}
    duration = sc.duration if isinstance(ctrl, mc.HEOL) else None
    for label, precision, flags in VARIANTS:
        where = os.path.join(scratch, f"{name}-{precision}")
        try:
            gen = mc.generate_c(ctrl, setup, where, name.replace("-", "_"), precision, duration=duration)
        except CodegenError as err:  # constrained loops: double only
            row[label] = {"refused": str(err)}
            continue
        row["loops"] = len(gen.loops)
        program = build_harness(cc, gen, flags, n, where)
        text = stdin_of(gen, ys, sps)
        size, ns_min, ns_median, _ = run(program, ["time", str(calls), str(repeats)], text).split()
        row[label] = {"state_bytes": int(size), "ns": float(ns_min), "ns_median": float(ns_median),
                      "match": max_relative(u_py, replay_inputs(program, text)),
                      "match_dropouts": max_relative(u_py_dropped, replay_inputs(program, stdin_of(gen, dropped, sps)))}
    return row


def report(rows: list[dict], calls: int, repeats: int) -> None:
    print(f"\nGenerated C vs Python, {calls:.0e} name_step calls x {repeats} repeats (fastest; CPU time), "
          f"target <= {TARGET_NS_PER_LOOP:.0f} ns per loop update\n")
    print("| experiment | loops | state (bytes) | C -O2 ns/call | ns/loop | C -ffast-math ns/call | C float ns/call "
          "| Python step µs/call | Python / C |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        c = r["-O2"]
        per_loop = c["ns"] / r["loops"]
        f = r["float -O2"]
        float_size, float_ns = ("refused", "refused") if "refused" in f else (f["state_bytes"], f"{f['ns']:.1f}")
        print(f"| {r['experiment']} | {r['loops']} | {c['state_bytes']} (float {float_size}) "
              f"| {c['ns']:.1f} | {per_loop:.1f} {'ok' if per_loop <= TARGET_NS_PER_LOOP else 'OVER'} "
              f"| {r['-O2 -ffast-math']['ns']:.1f} | {float_ns} | {r['python_us']:.1f} "
              f"| {r['python_us'] * 1e3 / c['ns']:.0f}x |")
    print("\nMatch with the Python controller: max input error (relative to the input's range) over one replay of "
          "the recorded run, "
          f"and with a dropout (NaN) every {DROPOUT_EVERY}th sample\n")
    print("| experiment | -O2 | -O2 dropouts | -O2 -ffast-math | -ffast-math dropouts | float -O2 | float dropouts |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        cells = []
        for label in ("-O2", "-O2 -ffast-math", "float -O2"):
            if "refused" in r[label]:
                cells += ["refused", "refused"]
            else:
                cells += [f"{r[label]['match']:.2g}", f"{r[label]['match_dropouts']:.2g}"]
        print(f"| {r['experiment']} | " + " | ".join(cells) + " |")
    fast = [r for r in rows if r["-O2 -ffast-math"]["match"] <= 1e-12]
    fast_drop = [r for r in rows if r["-O2 -ffast-math"]["match_dropouts"] <= 1e-12]
    print(f"\n-ffast-math: {len(fast)} of {len(rows)} clean replays still match to 1e-12, "
          f"{len(fast_drop)} of {len(rows)} with dropouts (inf: a NaN reached the input).")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=1_000_000, help="name_step calls per repeat (default 1e6)")
    parser.add_argument("--repeats", type=int, default=5, help="repeats; the fastest is reported (default 5)")
    parser.add_argument("experiments", nargs="*", default=list(EXPERIMENTS), help="default: " + " ".join(EXPERIMENTS))
    args = parser.parse_args(argv)
    try:
        cc = find_compiler()
    except CompilerError as err:
        print(f"bench_codegen: {err}", file=sys.stderr)
        return 2
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_codegen_") as scratch:
        for name in args.experiments:
            rows.append(bench(name, cc, args.calls, args.repeats, scratch))
            print(f"{name}: done", flush=True)
    report(rows, args.calls, args.repeats)
    return 0


if __name__ == "__main__":
    sys.exit(main())
