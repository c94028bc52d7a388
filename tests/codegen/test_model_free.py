"""Generated C for the model-free controllers: the C code in the loop computes the
Python controller's inputs to 1e-12 relative over whole runs, compiles warning-free as strict C99,
and refuses what it cannot generate."""

import dataclasses
import math
import os
import shutil
import subprocess

import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.codegen.compiled import CompiledController
from mfpc_casadi.codegen.generate import generate_c, scenario_setup
from mfpc_casadi.codegen.writer import CodegenError, check_c_name
from mfpc_casadi.core import signals
from mfpc_casadi.core.compiler import CompilerError, find_compiler
from mfpc_casadi.reproduce import experiments

try:
    CC = find_compiler()
    NO_CC = ""
except CompilerError as err:  # pragma: no cover - CI has cc
    CC, NO_CC = None, str(err)

needs_cc = pytest.mark.skipif(CC is None, reason=NO_CC or "no C compiler")

#: Double precision: the same inputs to this relative tolerance over a whole run.
RTOL = 1e-12

#: (experiment, MFPC update or None to keep the experiment's controller).
CASES = [("two_tanks-ip", None), ("two_tanks-mfpc", "hold"), ("two_tanks-mfpc", "feedback"),
         ("two_tanks-mfpc", "play"), ("cstr-mfpc", "hold"), ("cstr-mfpc", "feedback"), ("cstr-mfpc", "play"),
         # order 2 (cstr-mfpc2 mixes an order-2 and an order-1 loop)
         ("two_tanks-mfpc2", "hold"), ("two_tanks-mfpc2", "feedback"), ("cstr-mfpc2", "hold"),
         ("cstr-mfpc2", "feedback")]


def build(experiment, update):
    model, ctrl, sc = experiments.get(experiment).build()
    if update is not None:
        ctrl = mc.MFPC(ctrl.loops, update=update)
    return model, ctrl, sc


setup_of = scenario_setup


def max_relative(u_ref, u):
    scale = np.maximum(np.abs(u_ref), np.finfo(float).tiny)
    return float(np.nanmax(np.abs(u - u_ref) / scale))


@needs_cc
@pytest.mark.parametrize("experiment,update", CASES)
def test_compiled_controller_reproduces_the_python_inputs(experiment, update):
    model, ctrl, sc = build(experiment, update)
    ref = mc.simulate(model, ctrl, sc)
    compiled = CompiledController(ctrl, name="ctrl")
    res = mc.simulate(model, compiled, sc)
    assert res.status == ref.status == "ok"
    assert np.ptp(ref.u[:-1], axis=0).max() > 1e-3  # the inputs move: the comparison means something
    err = max_relative(ref.u, res.u)
    print(f"{experiment} {update}: max relative input error {err:.3g}, state {compiled.state_size} bytes")
    assert err <= RTOL


@needs_cc
@pytest.mark.parametrize("experiment,update", [("two_tanks-ip", None), ("two_tanks-mfpc", "play"),
                                               ("cstr-mfpc", "hold"), ("two_tanks-mfpc2", "hold")])
def test_float_variant_error_is_reported_and_small(experiment, update):
    model, ctrl, sc = build(experiment, update)
    ref = mc.simulate(model, ctrl, sc)
    res = mc.simulate(model, CompiledController(ctrl, name="ctrl_f", precision="float"), sc)
    abs_err = float(np.nanmax(np.abs(res.u - ref.u)))
    scale = float(np.nanmax(np.abs(ref.u)))
    print(f"{experiment} {update} float: max input error {abs_err:.3g} (of max |u| {scale:.3g}: "
          f"{abs_err / scale:.2g}; pointwise relative {max_relative(ref.u, res.u):.2g})")
    assert abs_err <= 1e-4 * scale  # single precision, a stable loop: the error stays near float rounding


@pytest.mark.parametrize("flag", ["-ffast-math", "-Ofast", "-ffinite-math-only"])
def test_compiled_controller_refuses_fast_math_flags(flag):
    """A library built with -ffast-math switches the whole process to flush-to-zero when loaded (and
    drops the NaN test of a missing sample): refused before anything is compiled. Fast-math builds
    are measured on the stand-alone example instead (tests/codegen/test_embedded_example.py)."""
    _, ctrl, _ = build("two_tanks-ip", None)
    with pytest.raises(CompilerError, match=r"refused.*flush-to-zero"):
        CompiledController(ctrl, flags=("-std=c99", "-O2", flag))
    with pytest.raises(CompilerError, match="sequence of flags"):
        CompiledController(ctrl, flags="-O2")


# ------------------------------------------------------------------- edge cases, in lockstep
def lockstep(ctrl, setup, ys, setpoints, precision="double", duration=None):
    """Step the Python controller and its C code on the same observations (the applied input
    the engine's: the command clipped to the bounds); both input sequences (``duration``: HEOL's)."""
    compiled = CompiledController(ctrl, setup=setup, name="edge", precision=precision, duration=duration)
    out = []
    for c in (ctrl, compiled):
        c.reset(setup)
        u = setup.u0.copy()
        rows = []
        for k, (y, sp) in enumerate(zip(ys, setpoints)):
            obs = mc.Observation(k=k, t=k * setup.sample_time, y=np.array(y, dtype=float), u_applied=u.copy(),
                                 setpoint=np.array(sp, dtype=float), control_instant=k % setup.samples_per_period == 0)
            cmd = c.step(obs)
            if cmd is not None:
                u = np.clip(np.asarray(cmd, dtype=float), setup.input_lower, setup.input_upper)
            rows.append(u.copy())
        out.append(np.array(rows))
    return out


def tanks_setup(control_period=0.3, u0=0.9):
    return mc.ControlSetup(plants.two_tanks(), 0.1, control_period, np.array([3.0, 3.0]), np.array([u0]),
                           np.array([0.0]), np.array([np.inf]), lambda t: np.full((np.size(t), 1), 3.0))


def tanks_signals(n=160, seed=1):
    """A noisy level with dropouts (NaN), sensor faults (1e6, implausible) and set-point steps,
    one of them a NaN (no set-point: the controller holds)."""
    rng = np.random.default_rng(seed)
    t = 0.1 * np.arange(n)
    h = 3.0 + 0.3 * np.sin(0.2 * t) + 0.02 * rng.standard_normal(n)
    h[[5, 40, 41, 77, 120]] = np.nan
    h[[60, 61, 99]] = 1e6
    sp = np.where(t < 6.0, 3.0, 3.4)
    sp[[91, 92, 94]] = np.nan  # off the control instants (every 3rd): a plan on NaN raises, tested apart
    # the tanks' model has outputs (h2,) only
    return [[v] for v in h], [[v] for v in sp]


@needs_cc
@pytest.mark.parametrize("make", [
    lambda st: mc.IntelligentP([mc.IPLoop("h2", "u", alpha=5.0, gain=0.2, window=2.0, startup=st)]),
    lambda st: mc.MFPC([mc.MFPCLoop("h2", "u", alpha=5.0, horizon=5.0, window=2.0, q=1e-4, startup=st)]),
    lambda st: mc.MFPC([mc.MFPCLoop("h2", "u", alpha=5.0, horizon=5.0, window=2.0, q=1e-4, startup=st)],
                       update="feedback"),
    lambda st: mc.MFPC([mc.MFPCLoop("h2", "u", alpha=5.0, horizon=2.0, window=2.0, q=1.0, startup=st)],
                       update="play"),
    lambda st: mc.MFPC([mc.MFPCLoop("h2", "u", alpha=5.0, horizon=math.inf, window=2.0, q=0.01, startup=st)],
                       update="play"),
    lambda st: mc.IntelligentP([mc.IPLoop("h2", "u", alpha=0.25, gain=0.04, derivative_gain=0.28, window=2.0,
                                          order=2, startup=st)]),
    lambda st: mc.MFPC([mc.MFPCLoop("h2", "u", alpha=0.25, horizon=5.0, window=2.0, order=2, startup=st)],
                       update="feedback"),
], ids=["ip", "mfpc-hold", "mfpc-feedback", "mfpc-play", "mfpc-play-inf", "ipd", "mfpc2-feedback"])
@pytest.mark.parametrize("startup", ["wait", "steady"])
def test_dropouts_faults_startups_and_periods_match(make, startup):
    ys, sps = tanks_signals()
    setup = tanks_setup()
    u_py, u_c = lockstep(make(startup), setup, ys, sps)
    assert np.ptp(u_py) > 1e-3
    assert max_relative(u_py, u_c) <= RTOL


@needs_cc
def test_play_raises_where_python_raises_on_a_nan_setpoint():
    ctrl = mc.MFPC([mc.MFPCLoop("h2", "u", alpha=5.0, horizon=2.0, window=0.3, q=1.0)], update="play")
    setup = tanks_setup(control_period=0.1)
    ys, sps = [[3.0]] * 10, [[3.0]] * 5 + [[math.nan]] * 5
    with pytest.raises(mc.model_free.OptimalControlError):
        lockstep(ctrl, setup, ys, sps)
    with pytest.raises(mc.ControllerError, match="fault"):
        compiled = CompiledController(ctrl, setup=setup, name="edge")
        compiled.reset(setup)
        u = setup.u0.copy()
        for k, (y, sp) in enumerate(zip(ys, sps)):
            cmd = compiled.step(mc.Observation(k, 0.1 * k, np.array(y), u.copy(), np.array(sp), True))
            u = u if cmd is None else cmd


# ------------------------------------------------------------------------ the files themselves
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"]


@needs_cc
@pytest.mark.parametrize("experiment,update", [("two_tanks-ip", None), ("cstr-mfpc", "hold"),
                                               ("cstr-mfpc", "feedback"), ("cstr-mfpc", "play"),
                                               ("cstr-mfpc2", "feedback")])
@pytest.mark.parametrize("precision", ["double", "float"])
@pytest.mark.parametrize("optimize", ["-O0", "-O2"])
def test_generated_files_compile_as_strict_c99(tmp_path, experiment, update, precision, optimize):
    model, ctrl, sc = build(experiment, update)
    gen = generate_c(ctrl, setup_of(model, sc), str(tmp_path), "strict_ctrl", precision)
    done = subprocess.run([CC, *STRICT, optimize, "-c", gen.source, "-o", str(tmp_path / "x.o")],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    text = open(gen.source).read() + open(gen.header).read()
    assert "malloc" not in text and "#include <math.h>" in text
    includes = [ln for ln in text.splitlines() if ln.startswith("#include")]
    assert sorted(set(includes)) == ['#include "strict_ctrl.h"', "#include <math.h>"]


def test_constants_are_the_python_values_to_the_bit(tmp_path):
    model, ctrl, sc = build("two_tanks-mfpc", "hold")
    gen = generate_c(ctrl, setup_of(model, sc), str(tmp_path), "bits")
    source = open(gen.source).read()
    for w in gen.loops[0].y_weights[:5] + (gen.loops[0].gain,):
        assert repr(w) in source
        assert float(repr(w)) == w


@needs_cc
def test_compiled_from_a_directory_and_setup_checked(tmp_path):
    model, ctrl, sc = build("cstr-mfpc", "hold")
    short = dataclasses.replace(sc, duration=10.0)
    setup = setup_of(model, short)
    generate_c(ctrl, setup, str(tmp_path), "from_dir")
    ref = mc.simulate(model, ctrl, short)
    res = mc.simulate(model, CompiledController(str(tmp_path)), short)
    assert max_relative(ref.u, res.u) <= RTOL
    other = dataclasses.replace(short, sample_time=0.05)
    with pytest.raises(mc.ControllerError, match="regenerate"):
        mc.simulate(model, CompiledController(str(tmp_path)), other)


# ------------------------------------------------------------------------------- bad input
def test_controllers_that_cannot_be_generated_are_refused(tmp_path):
    model, _, sc = build("two_tanks-mfpc", "hold")
    setup = setup_of(model, sc)
    nmpc = experiments.get("two_tanks-nmpc").build()[1]
    with pytest.raises(CodegenError, match="only mc.IntelligentP, mc.MFPC and mc.HEOL"):
        generate_c(nmpc, setup, str(tmp_path), "x")
    if CC is not None:
        with pytest.raises(CodegenError, match="only mc.IntelligentP, mc.MFPC and mc.HEOL"):
            CompiledController(nmpc)

    class MyIP(mc.IntelligentP):  # a user's controller: its own step would not be in the C code
        pass

    with pytest.raises(CodegenError, match="not subclasses"):
        generate_c(MyIP([mc.IPLoop("h2", "u", alpha=5.0, gain=0.2, window=3.0)]), setup, str(tmp_path), "x")
    with pytest.raises(CodegenError, match="only mc.IntelligentP"):
        generate_c(mc.ConstantInput(), setup, str(tmp_path), "x")
    tracking = mc.IntelligentP([mc.IPLoop("h2", "u", alpha=5.0, gain=0.2, window=3.0)], references={"h2": 3.0})
    with pytest.raises(CodegenError, match="references"):
        generate_c(tracking, setup, str(tmp_path), "x")
    constrained = mc.MFPC([mc.MFPCLoop("h2", "u", alpha=5.0, horizon=5.0, window=3.0, constrained=True)])
    with pytest.raises(CodegenError, match="constrained loops .* double precision only"):  # generated in double
        generate_c(constrained, setup, str(tmp_path), "x", precision="float")
    shrinking = mc.MFPC([mc.MFPCLoop("h2", "u", alpha=5.0, horizon=5.0, window=3.0)], horizon_mode="shrinking",
                        final_time=50.0)
    with pytest.raises(CodegenError, match="receding"):
        generate_c(shrinking, setup, str(tmp_path), "x")
    with pytest.raises(CodegenError, match="precision"):
        generate_c(mc.IntelligentP([mc.IPLoop("h2", "u", alpha=5.0, gain=0.2, window=3.0)]), setup,
                   str(tmp_path), "x", precision="half")
    assert not os.listdir(tmp_path)  # nothing written for a refused controller


@pytest.mark.parametrize("name", ["2tanks", "tanks-mfpc", "", "int", "_hidden", "tänks", None])
def test_names_that_are_not_c_identifiers_are_refused(name):
    with pytest.raises(CodegenError, match="C identifier|C keyword"):
        check_c_name(name)


def test_no_compiler_is_a_clear_error(monkeypatch):
    monkeypatch.setattr(shutil, "which", lambda name: None)
    with pytest.raises(CompilerError, match="no C compiler"):
        CompiledController(mc.IntelligentP([mc.IPLoop("h2", "u", alpha=5.0, gain=0.2, window=3.0)]))


@needs_cc
@pytest.mark.parametrize("experiment", ["two_tanks-ip", "cstr-mfpc", "two_tanks-mfpc2", "cstr-heol"])
def test_compiled_controller_logs_the_estimates_of_F(experiment):
    """``name_estimates`` after each step: the run's ``<y>_F_est`` signals are the Python
    controller's (NaN before the first estimate, then equal to rounding)."""
    model, ctrl, sc = experiments.get(experiment).build()
    duration = sc.duration if isinstance(ctrl, mc.HEOL) else None
    ref = mc.simulate(model, ctrl, sc)
    res = mc.simulate(model, CompiledController(ctrl, name="sig", duration=duration), sc)
    outputs = ctrl.flat.outputs if isinstance(ctrl, mc.HEOL) else [lp.output for lp in ctrl.loops]
    for o in outputs:
        F_py, F_c = ref.signals[signals.F_estimate(o)], res.signals[signals.F_estimate(o)]
        assert np.array_equal(np.isnan(F_py), np.isnan(F_c)) and np.isfinite(F_py).sum() > len(F_py) // 2
        finite = np.isfinite(F_py)
        assert np.max(np.abs(F_c[finite] - F_py[finite])) <= RTOL * np.max(np.abs(F_py[finite]))


@needs_cc
def test_several_generated_controllers_link_into_one_program(tmp_path):
    """Firmware may run several loops' controllers: every exported name carries its prefix and
    the rest is static, so an iP, a constrained MFPC and HEOL link together without a clash."""
    names = {"two_tanks-ip": "a_ip", "two_tanks-mfpc2-constrained": "b_cons", "cstr-heol": "c_heol"}
    sources, calls = [], []
    for experiment, name in names.items():
        model, ctrl, sc = experiments.get(experiment).build()
        duration = sc.duration if isinstance(ctrl, mc.HEOL) else None
        gen = generate_c(ctrl, setup_of(model, sc), str(tmp_path), name, duration=duration)
        sources.append(gen.source)
        calls.append(f"    {{ static {name}_state s; {name}_real y[{len(gen.loops)}] = {{0}}, "
                     f"sp[{len(gen.loops)}] = {{0}}, u[{len(gen.input_names)}]; {name}_init(&s); "
                     f"(void){name}_step(&s, y, sp, u); }}")
    main = tmp_path / "main.c"
    main.write_text("".join(f'#include "{n}.h"\n' for n in names.values()) + "int main(void)\n{\n"
                    + "\n".join(calls) + "\n    return 0;\n}\n")
    done = subprocess.run([CC, *STRICT, "-O2", f"-I{tmp_path}", "-o", str(tmp_path / "all"), str(main), *sources,
                           "-lm"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert subprocess.run([str(tmp_path / "all")]).returncode == 0
