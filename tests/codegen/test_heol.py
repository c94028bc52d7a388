"""Generated C for HEOL (:mod:`mfpc_casadi.codegen.heol`): the nominal trajectory
tabulated from the Python controller's own flat maps, the homeostat loops in C. In the loop the
C code gives the Python inputs to 1e-12 relative (``cstr-heol``, ``two_tanks-heol``), its table is
what the Python run used (bit for bit), and it refuses (or reports) a run it was not made for."""

import dataclasses
import math
import subprocess

import numpy as np
import pytest
from tests.codegen.test_model_free import CC, RTOL, STRICT, lockstep, max_relative, needs_cc

import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.codegen.compiled import CompiledController
from mfpc_casadi.codegen.generate import generate_c, scenario_setup
from mfpc_casadi.codegen.writer import CodegenError
from mfpc_casadi.core import signals
from mfpc_casadi.reproduce import experiments


def heol_variant(experiment, update=None, control_period=None):
    """The experiment's HEOL (its ``update`` changed) and scenario (its control period changed)."""
    model, ctrl, sc = experiments.get(experiment).build()
    if update is not None:
        ctrl = mc.HEOL(ctrl.flat, gain=ctrl.gains, window=ctrl.windows, transition=ctrl.transition,
                       smoothness=ctrl.smoothness, update=update)
    if control_period is not None:
        sc = dataclasses.replace(sc, control_period=control_period)
    return model, ctrl, sc


#: (experiment, update, control period): the tanks' HEOL acts every sample (0.1 s); at 1 s
#: "play" (u* moves between control instants) and "hold" differ.
CASES = [("cstr-heol", "play", None), ("cstr-heol", "hold", None), ("two_tanks-heol", "play", None),
         ("two_tanks-heol", "play", 1.0), ("two_tanks-heol", "hold", 1.0)]


@needs_cc
@pytest.mark.parametrize("experiment,update,period", CASES)
def test_compiled_heol_reproduces_the_python_inputs(experiment, update, period):
    model, ctrl, sc = heol_variant(experiment, update, period)
    ref = mc.simulate(model, ctrl, sc)
    compiled = CompiledController(ctrl, name="heol", duration=sc.duration)
    res = mc.simulate(model, compiled, sc)
    assert res.status == ref.status == "ok"
    assert np.ptp(ref.u[:-1], axis=0).max() > 1e-3  # the inputs move: the comparison means something
    err = max_relative(ref.u, res.u)
    table = compiled.generated.nominal
    print(f"{experiment} {update} period {period or sc.control_period}: max relative input error {err:.3g}, "
          f"state {compiled.state_size} B, table {len(table.row_start)} rows ({table.constant_bytes('double')} B)")
    assert err <= RTOL


@needs_cc
@pytest.mark.parametrize("experiment", ["cstr-heol", "two_tanks-heol"])
def test_float_heol_error_is_reported_and_small(experiment):
    model, ctrl, sc = heol_variant(experiment)
    ref = mc.simulate(model, ctrl, sc)
    res = mc.simulate(model, CompiledController(ctrl, name="heol_f", precision="float", duration=sc.duration), sc)
    abs_err, scale = float(np.nanmax(np.abs(res.u - ref.u))), float(np.nanmax(np.abs(ref.u)))
    print(f"{experiment} float: max input error {abs_err:.3g} (of max |u| {scale:.3g}: {abs_err / scale:.2g})")
    assert abs_err <= 1e-4 * scale


def expand(table, n):
    """The table's rows at samples 0 .. n - 1."""
    rows = np.searchsorted(np.array(table.row_start), np.arange(n), side="right") - 1
    return {key: np.array(getattr(table, key))[rows] for key in ("ystar", "ustar", "alpha")}


@pytest.mark.parametrize("experiment", ["cstr-heol", "two_tanks-heol"])
def test_table_is_what_the_python_run_used_bit_for_bit(tmp_path, experiment):
    model, ctrl, sc = heol_variant(experiment)
    gen = generate_c(ctrl, scenario_setup(model, sc), str(tmp_path), "tab", duration=sc.duration)
    assert ctrl.loops.sample_time is None  # the controller given to generate_c was not reset (a copy was)
    ref = mc.simulate(model, ctrl, sc)
    n = len(ref.t) - 1  # the controller steps at samples 0 .. n - 1
    got = expand(gen.nominal, n)
    for k, o in enumerate(ctrl.flat.outputs):
        assert np.array_equal(got["ystar"][:, k], ref.signals[signals.reference(o)][:n])
        assert np.array_equal(got["alpha"][:, k], ref.signals[signals.alpha(o)][:n])
    for j, u in enumerate(model.input_names):
        assert np.array_equal(got["ustar"][:, j], ref.signals[signals.nominal(u)][:n])
    assert gen.nominal.n_samples == sc.n_samples
    if experiment == "two_tanks-heol":
        # a row per sample of each 50-s transition, its last sample included (y* reaches the new
        # value there), one for the rest: 1 + 3 x 501
        assert len(gen.nominal.row_start) == 1 + 3 * 501


def schedule_setup(model, x0, steps):
    """A setup of the tanks whose set-point steps at the ``(time, value)`` pairs of ``steps``."""
    def preview(t):
        t = np.atleast_1d(t)
        sp = np.full(t.shape, steps[0][1])
        for time, value in steps[1:]:
            sp = np.where(t >= time, value, sp)
        return sp[:, None]
    return mc.ControlSetup(model, 0.1, 0.3, np.array(x0), np.array([1.118]), np.array([0.0]), np.array([np.inf]),
                           preview)


def tanks_heol(update="play", startup="steady", references=None):
    return mc.HEOL(plants.two_tanks_flat_system(), gain=0.5, window=2.0, transition=10.0, update=update,
                   startup=startup, references=references)


@needs_cc
@pytest.mark.parametrize("update", ["play", "hold"])
@pytest.mark.parametrize("startup", ["steady", "wait"])
def test_dropouts_faults_and_setpoint_steps_match_in_lockstep(update, startup):
    """NaN samples, 1e6 sensor faults and a set-point step in a transition, sample by sample."""
    model = plants.two_tanks()
    setup = schedule_setup(model, [5.0, 5.0], [(0.0, 5.0), (6.0, 5.2)])
    n = 160
    rng = np.random.default_rng(3)
    t = 0.1 * np.arange(n)
    h = 5.0 + 0.3 * np.sin(0.2 * t) + 0.02 * rng.standard_normal(n)
    h[[5, 40, 41, 77, 120]] = np.nan
    h[[60, 61, 99]] = 1e6
    ys, sps = [[v] for v in h], setup.setpoint_preview(t).tolist()
    u_py, u_c = lockstep(tanks_heol(update, startup), setup, ys, sps, duration=16.0)
    assert np.ptp(u_py) > 1e-3
    assert max_relative(u_py, u_c) <= RTOL


@needs_cc
def test_references_are_tabulated_and_setpoints_not_used():
    model, _, sc = heol_variant("two_tanks-heol")
    ref_h2 = mc.flatness.setpoint_reference([(0.0, 3.0), (100.0, 5.0), (250.0, 4.0)], transition=40.0, smoothness=2)
    ctrl = mc.HEOL(plants.two_tanks_flat_system(), gain=0.1, window=10.0, references={"h2": ref_h2})
    short = dataclasses.replace(sc, duration=300.0)
    ref = mc.simulate(model, ctrl, short)
    compiled = CompiledController(ctrl, name="heol_ref", duration=short.duration)
    res = mc.simulate(model, compiled, short)
    assert compiled.generated.nominal.setpoints is None and compiled.manifest["setpoint_digest"] is None
    assert max_relative(ref.u, res.u) <= RTOL
    # the scenario's set-points differ: the references are what the C (and Python) follow
    other = dataclasses.replace(short, setpoints={"h2": 4.2})
    assert max_relative(mc.simulate(model, ctrl, other).u, mc.simulate(model, compiled, other).u) <= RTOL


@needs_cc
def test_a_run_with_another_schedule_is_regenerated_or_refused(tmp_path):
    model, ctrl, sc = heol_variant("two_tanks-heol")
    short = dataclasses.replace(sc, duration=200.0)
    other = dataclasses.replace(short, setpoints={"h2": [(0.0, 3.0), (100.0, 4.5)]})
    # from a controller the code is generated for each run's setup: its own table
    compiled = CompiledController(ctrl, setup=scenario_setup(model, short), name="heol_s", duration=short.duration)
    assert max_relative(mc.simulate(model, ctrl, other).u, mc.simulate(model, compiled, other).u) <= RTOL
    # from a directory the files hold one schedule: another run is refused before it starts
    generate_c(ctrl, scenario_setup(model, short), str(tmp_path), "heol_dir", duration=short.duration)
    from_dir = CompiledController(str(tmp_path))
    assert max_relative(mc.simulate(model, ctrl, short).u, mc.simulate(model, from_dir, short).u) <= RTOL
    with pytest.raises(mc.ControllerError, match="another set-point schedule"):
        mc.simulate(model, from_dir, other)


@needs_cc
def test_a_setpoint_off_the_table_is_a_fault():
    """Stepped by hand (no digest check): the C code itself reports a set-point it was not made for."""
    model = plants.two_tanks()
    setup = schedule_setup(model, [5.0, 5.0], [(0.0, 5.0)])
    ys = [[5.0]] * 30
    sps = [[5.0]] * 20 + [[5.1]] * 10
    with pytest.raises(mc.ControllerError, match="fault"):
        lockstep(tanks_heol(), setup, ys, sps, duration=3.0)


def test_bad_duration_and_settings_are_refused(tmp_path):
    model, ctrl, sc = heol_variant("cstr-heol")
    setup = scenario_setup(model, sc)
    with pytest.raises(CodegenError, match="pass duration="):
        generate_c(ctrl, setup, str(tmp_path), "x")
    for bad in (-1.0, 0.0, math.nan, math.inf, "50", True):
        with pytest.raises(CodegenError, match="duration must be a positive"):
            generate_c(ctrl, setup, str(tmp_path), "x", duration=bad)
    _, mfpc, _ = experiments.get("cstr-mfpc").build()
    with pytest.raises(CodegenError, match="duration is HEOL's"):
        generate_c(mfpc, setup, str(tmp_path), "x", duration=50.0)

    class MyHEOL(mc.HEOL):  # a subclass may override step: the C would not run it
        pass

    sub = MyHEOL(ctrl.flat, gain=1.0, window=1.0)
    with pytest.raises(CodegenError, match="not subclasses"):
        generate_c(sub, setup, str(tmp_path), "x", duration=50.0)
    tanks_model, tanks_ctrl, tanks_sc = heol_variant("two_tanks-heol")
    with pytest.raises(CodegenError, match="HEOL: the flat system is of plant"):
        generate_c(tanks_ctrl, setup, str(tmp_path), "x", duration=50.0)
    assert not any(p.suffix in (".c", ".h") for p in tmp_path.iterdir())


@needs_cc
@pytest.mark.parametrize("which", ["cstr-heol", "two_tanks-heol", "references"])
@pytest.mark.parametrize("precision", ["double", "float"])
@pytest.mark.parametrize("optimize", ["-O0", "-O2"])
def test_heol_files_compile_as_strict_c99(tmp_path, which, precision, optimize):
    if which == "references":
        model, _, sc = heol_variant("two_tanks-heol")
        ctrl = tanks_heol(references={"h2": mc.flatness.setpoint_reference([(0.0, 3.0), (10.0, 3.5)], transition=10.0)})
        sc = dataclasses.replace(sc, duration=30.0)
    else:
        model, ctrl, sc = heol_variant(which)
    gen = generate_c(ctrl, scenario_setup(model, sc), str(tmp_path), "strict_heol", precision, duration=sc.duration)
    done = subprocess.run([CC, *STRICT, optimize, "-c", gen.source, "-o", str(tmp_path / "x.o")],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    text = open(gen.source).read() + open(gen.header).read()
    includes = sorted({ln for ln in text.splitlines() if ln.startswith("#include")})
    assert includes == ['#include "strict_heol.h"', "#include <math.h>"] and "malloc" not in text
