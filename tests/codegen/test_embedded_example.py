"""The firmware-style example (``examples/embedded``): built with its Makefile around the
generated two-tank MFPC, fed a recorded run's noisy measurements and set-points on stdin, it writes
the Python controller's inputs to 1e-12 relative."""

import os
import shutil
import subprocess

import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi.reproduce import experiments

EXAMPLE = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))), "examples", "embedded")

#: Double precision: the same inputs to this relative tolerance over the whole run.
RTOL = 1e-12

_missing = [tool for tool in ("cc", "make") if shutil.which(tool) is None]
needs_tools = pytest.mark.skipif(bool(_missing), reason=f"the embedded example needs {' and '.join(_missing)} "
                                                        f"on PATH (not found); install gcc and make")


def build_example(tmp_path, experiment="two_tanks-mfpc", name="tanks_mfpc", precision="double", cflags=None):
    """Generate ``experiment``'s controller into ``tmp_path`` and build the example there (with the
    Makefile's flags, or ``cflags``); the program's path, the generated settings and the
    experiment's (model, controller, scenario)."""
    model, ctrl, sc = experiments.get(experiment).build()
    duration = sc.duration if isinstance(ctrl, mc.HEOL) else None
    gen = mc.generate_c(ctrl, mc.codegen.scenario_setup(model, sc), str(tmp_path), name, precision, duration=duration)
    make = ["make", "-C", EXAMPLE, f"CONTROLLER_DIR={tmp_path}", f"NAME={name}"]
    done = subprocess.run(make + ([f"CFLAGS={cflags}"] if cflags else []), capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr
    program = tmp_path / f"{name}_main"
    assert program.exists() and not os.path.exists(os.path.join(EXAMPLE, f"{name}_main"))  # built outside the tree
    return program, gen, (model, ctrl, sc)


def stdin_of(result, gen) -> str:
    """One line per controller step: the loops' measured outputs (with the noise the Python
    controller saw) then their set-points, ``repr`` so the C reads the same doubles."""
    take = [lp.output_index for lp in gen.loops]
    n_steps = len(result.t) - 1  # the engine calls the controller at samples 0 .. n - 1
    rows = np.hstack([result.y_meas[:n_steps, take], result.setpoints[:n_steps, take]])
    return "".join(" ".join(repr(float(v)) for v in row) + "\n" for row in rows)


def run_program(program, text: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(program)], input=text, capture_output=True, text=True)


@needs_tools
def test_example_reproduces_the_python_inputs_of_a_recorded_run(tmp_path):
    program, gen, (model, ctrl, sc) = build_example(tmp_path)
    recorded = mc.simulate(model, ctrl, sc, seed=0)
    assert recorded.status == "ok"
    assert np.nanmax(np.abs(recorded.y_meas - recorded.y_true)) > 1e-3  # the noise is in what the C reads
    done = run_program(program, stdin_of(recorded, gen))
    assert done.returncode == 0 and done.stderr == "", done.stderr
    u_c = np.array([[float(v) for v in line.split()] for line in done.stdout.splitlines()])
    u_py = recorded.u[:len(recorded.t) - 1]  # the input applied after each step (clipped, as the C clips)
    assert u_c.shape == u_py.shape
    assert np.ptp(u_py) > 1e-3  # the inputs move: the comparison means something
    scale = np.maximum(np.abs(u_py), np.finfo(float).tiny)
    assert float(np.max(np.abs(u_c - u_py) / scale)) <= RTOL


@needs_tools
def test_example_builds_for_two_loops_in_float(tmp_path):
    """The CSTR's two loops (two inputs per line out) in single precision: near the Python inputs."""
    program, gen, (model, ctrl, sc) = build_example(tmp_path, "cstr-mfpc", "cstr_f", precision="float")
    recorded = mc.simulate(model, ctrl, sc, seed=0)
    done = run_program(program, stdin_of(recorded, gen))
    assert done.returncode == 0 and done.stderr == "", done.stderr
    u_c = np.array([[float(v) for v in line.split()] for line in done.stdout.splitlines()])
    u_py = recorded.u[:len(recorded.t) - 1]
    assert u_c.shape == u_py.shape == (len(u_py), 2)
    assert np.max(np.abs(u_c - u_py)) <= 1e-4 * np.max(np.abs(u_py))  # float rounding, a stable loop


@needs_tools
def test_example_skips_comments_and_rejects_a_malformed_line(tmp_path):
    program, _, _ = build_example(tmp_path)
    done = run_program(program, "# h2 h2_sp\n\n3.0 3.0\nnan 3.0\n")
    assert done.returncode == 0 and len(done.stdout.splitlines()) == 2
    for text, says in (("3.0\n", "number 2 is missing"), ("3.0 3.0 1.0\n", "more than 2 numbers"),
                       ("3.0 three\n", "number 2 is missing or not a number")):
        done = run_program(program, "3.0 3.0\n" + text)
        assert done.returncode == 1 and f"line 2: {says}" in done.stderr, done.stderr


@needs_tools
def test_makefile_names_what_is_missing(tmp_path):
    done = subprocess.run(["make", "-C", EXAMPLE, f"CONTROLLER_DIR={tmp_path}", "NAME=nothing_here"],
                          capture_output=True, text=True)
    assert done.returncode != 0 and "nothing_here.h not found" in done.stderr
    done = subprocess.run(["make", "-C", EXAMPLE, "NAME=x"], capture_output=True, text=True)
    assert done.returncode != 0 and "CONTROLLER_DIR is not set" in done.stderr


@needs_tools
@pytest.mark.parametrize("experiment,name", [("two_tanks-ip", "tanks_ip"), ("cstr-mfpc", "cstr_mfpc"),
                                             ("cstr-heol", "cstr_heol")])
def test_fast_math_build_matches_on_clean_runs_and_loses_missing_samples(tmp_path, experiment, name):
    """-O2 -ffast-math (a stand-alone program: it cannot switch this process to flush-to-zero):
    a run without missing samples still gives the Python inputs to 1e-12 (the window's sums are
    re-associated: rounding only); a missing sample, which the default build replaces by the
    model's prediction, becomes a non-finite input (isfinite is optimized away): hence the
    header's warning and CompiledController's refusal."""
    program, gen, (model, ctrl, sc) = build_example(tmp_path, experiment, name, cflags="-std=c99 -O2 -ffast-math")
    recorded = mc.simulate(model, ctrl, sc, seed=0)
    text = stdin_of(recorded, gen)
    done = run_program(program, text)
    assert done.returncode == 0 and done.stderr == "", done.stderr
    u_c = np.array([[float(v) for v in line.split()] for line in done.stdout.splitlines()])
    u_py = recorded.u[:len(recorded.t) - 1]
    scale = np.maximum(np.abs(u_py), np.finfo(float).tiny)
    err = float(np.max(np.abs(u_c - u_py) / scale))
    print(f"{experiment} -O2 -ffast-math: max relative input error {err:.3g} (clean run)")
    assert err <= RTOL
    lines = text.splitlines()
    k = len(lines) // 2 - len(lines) // 2 % gen.samples_per_period  # a control instant, estimates ready
    n_loops = len(gen.loops)
    lines[k] = " ".join(["nan"] * n_loops + lines[k].split()[n_loops:])
    fast = run_program(program, "\n".join(lines) + "\n")
    strict, _, _ = build_example(tmp_path / "strict", experiment, name)
    safe = run_program(strict, "\n".join(lines) + "\n")
    u_safe = np.array([[float(v) for v in line.split()] for line in safe.stdout.splitlines()])
    u_fast = np.array([[float(v) for v in line.split()] for line in fast.stdout.splitlines()])
    assert np.all(np.isfinite(u_safe))  # the default build predicts the missing sample
    print(f"{experiment} -ffast-math with one missing sample: {int(np.sum(~np.isfinite(u_fast)))} non-finite inputs")
    assert not np.all(np.isfinite(u_fast))


@needs_tools
def test_a_fault_holds_the_input_heol_off_its_schedule(tmp_path):
    """HEOL's C follows the set-point schedule it was generated for: a set-point off it is a fault
    (-1), reported on stderr, and the input written is the one held (never a NaN), as for the
    other faults."""
    program, gen, (model, ctrl, sc) = build_example(tmp_path, "cstr-heol", "cstr_heol")
    recorded = mc.simulate(model, ctrl, sc, seed=0)
    lines = stdin_of(recorded, gen).splitlines()[:150]
    k = 120  # a control instant after the inlet-flow step (t = 10 min), where the inputs move
    assert not np.array_equal(recorded.u[k], recorded.u[k - 1])
    values = lines[k].split()
    values[2] = repr(float(values[2]) + 0.01)  # c's set-point (loop 0), off the table
    lines[k] = " ".join(values)
    done = run_program(program, "\n".join(lines) + "\n")
    assert done.returncode == 0 and f"line {k + 1}: controller fault" in done.stderr, done.stderr
    u_c = np.array([[float(v) for v in line.split()] for line in done.stdout.splitlines()])
    u_py = recorded.u[:150]
    assert np.array_equal(u_c[k], u_c[k - 1]) and np.all(np.isfinite(u_c))  # held
    assert np.max(np.abs(u_c[:k] - u_py[:k]) / np.abs(u_py[:k])) <= RTOL
