"""The batched engine: ``simulate_batch`` gives what ``simulate`` gives, run by run.

Every comparison runs the same controllers and scenarios through ``simulate`` (one run at a time)
and ``simulate_batch`` (all at once) and requires the same states and inputs to 1e-9, the same
outcome, signals, seeds and metrics (timing aside).
"""

import dataclasses
import functools
import importlib
import math
import warnings

import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.engine import batch as batch_module
from mfpc_casadi.reproduce.experiments.lmpc import tanks_lmpc
from mfpc_casadi.reproduce.experiments.mfpc import CSTR_MFPC_LOOPS, TANKS_MFPC_LOOPS
from mfpc_casadi.reproduce.experiments.nmpc import TANKS_NMPC

from mfpc_casadi.engine import run as run_module

TOL = 1e-9
TANKS = plants.two_tanks()
CSTR = plants.cstr()
TANKS_FLAT = plants.two_tanks_flat_system()
CSTR_FLAT = plants.cstr_flat_system()
TANKS_IP = [mc.IPLoop(lp.output, lp.input, lp.alpha, lp.window, gain=lp.gain) for lp in TANKS_MFPC_LOOPS]
CSTR_IP = [mc.IPLoop(lp.output, lp.input, lp.alpha, lp.window, gain=lp.gain) for lp in CSTR_MFPC_LOOPS]

TANKS_CONTROLLERS = {
    "PI": functools.partial(mc.PI, [mc.PILoop("h2", "u", kp=0.5, ti=20.0)]),
    "iP": functools.partial(mc.IntelligentP, TANKS_IP),
    "MFPC-hold": functools.partial(mc.MFPC, TANKS_MFPC_LOOPS, update="hold"),
    "MFPC-play": functools.partial(mc.MFPC, TANKS_MFPC_LOOPS, update="play"),
    "MFPC-feedback": functools.partial(mc.MFPC, TANKS_MFPC_LOOPS, update="feedback"),
    "HEOL": functools.partial(mc.HEOL, TANKS_FLAT, gain=0.1, window=10.0, transition=15.0, smoothness=2),
}
CSTR_CONTROLLERS = {
    "PI": functools.partial(mc.PI, [mc.PILoop("c", "Tc", kp=-20.0, ti=2.0), mc.PILoop("h", "F", kp=-2.0, ti=5.0)]),
    "iP": functools.partial(mc.IntelligentP, CSTR_IP),
    "MFPC-hold": functools.partial(mc.MFPC, CSTR_MFPC_LOOPS, update="hold"),
    "MFPC-play": functools.partial(mc.MFPC, CSTR_MFPC_LOOPS, update="play"),
    "MFPC-feedback": functools.partial(mc.MFPC, CSTR_MFPC_LOOPS, update="feedback"),
    "HEOL": functools.partial(mc.HEOL, CSTR_FLAT, gain=1.0, window=1.0),
}


def tanks_scenarios(duration=40.0):
    """Per run: another true plant (nabla), noise level and set-point schedule (a step within the run)."""
    return [plants.two_tanks_scenario(nabla=0.2, noise_std=0.1, duration=duration, schedule=((0.0, 3.0), (20.0, 4.0))),
            plants.two_tanks_scenario(nabla=-0.1, noise_std=0.05, duration=duration, schedule=((0.0, 3.0), (25.0, 3.5))),
            plants.two_tanks_scenario(nabla=0.3, noise_std=0.0, duration=duration, schedule=((0.0, 3.0), (20.0, 4.0)))]


def cstr_scenarios(duration=15.0):
    """Per run: another inlet-flow step (size and time), noise level, true reactor."""
    base = plants.cstr_scenario(duration=duration)
    bigger = [dataclasses.replace(d, value=d.value * 1.05) for d in base.disturbances]
    return [base,
            dataclasses.replace(base, disturbances=bigger, noise_std={"c": 1e-4, "T": 0.05, "h": 1e-3}),
            dataclasses.replace(base, true_plant=CSTR.with_params(k0=CSTR.params["k0"] * 1.05))]


def assert_close(a, b, path="metrics"):
    """Metric dictionaries equal: floats to 1e-9 (relative), the rest exactly."""
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            assert_close(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            assert_close(x, y, f"{path}[{i}]")
    elif isinstance(a, float) and isinstance(b, float):
        assert abs(a - b) <= TOL * max(1.0, abs(a), abs(b)), (path, a, b)
    else:
        assert a == b, (path, a, b)


def assert_same_runs(batch, single):
    """Run by run: states, inputs (applied and requested), measurements, signals to 1e-9; outcome,
    seed, signal names, number of timed calls and metrics equal."""
    assert len(batch) == len(single)
    for b, s in zip(batch, single):
        assert b.outcome == s.outcome and b.status == s.status and b.seed == s.seed
        assert b.integration == s.integration and b.controller_name == s.controller_name
        for name, x, y in (("x", b.x, s.x), ("u", b.u, s.u), ("u_requested", b.u_requested, s.u_requested),
                           ("y_meas", b.y_meas, s.y_meas)):
            np.testing.assert_allclose(x, y, rtol=TOL, atol=TOL, err_msg=name)
        assert list(b.signals) == list(s.signals)
        for name in s.signals:
            np.testing.assert_allclose(b.signals[name], s.signals[name], rtol=TOL, atol=TOL, err_msg=name)
        assert b.step_times.size == s.step_times.size
        mb, ms = b.metrics().to_dict(), s.metrics().to_dict()
        mb.pop("timing"), ms.pop("timing")
        assert_close(mb, ms)


def per_run(plant, makes, scenarios, seeds):
    """What ``simulate`` gives, one run at a time (``makes``: one factory call per run, in order)."""
    return [mc.simulate(plant, make(), sc, seed=seed, on_error="record") for make, sc, seed in zip(makes, scenarios, seeds)]


@pytest.mark.parametrize("name", list(TANKS_CONTROLLERS))
def test_batch_equals_simulate_on_the_tanks_with_mismatch_noise_and_seeds(name):
    make, scenarios, seeds = TANKS_CONTROLLERS[name], tanks_scenarios(), [0, 7, 3]
    batch = mc.simulate_batch(TANKS, make, scenarios, seeds=seeds)
    assert [r.seed for r in batch] == seeds and all(r.ok for r in batch)
    assert_same_runs(batch, per_run(TANKS, [make] * 3, scenarios, seeds))


@pytest.mark.parametrize("name", list(CSTR_CONTROLLERS))
def test_batch_equals_simulate_on_the_cstr(name):
    make, scenarios, seeds = CSTR_CONTROLLERS[name], cstr_scenarios(), [0, 1, 2]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", mc.model_free.UnstableLoopWarning)  # PI/iP on the CSTR: not the point here
        batch = mc.simulate_batch(CSTR, make, scenarios, seeds=seeds)
        single = per_run(CSTR, [make] * 3, scenarios, seeds)
    assert_same_runs(batch, single)


def test_many_seeds_of_one_scenario_and_a_drawn_seed():
    make, sc = TANKS_CONTROLLERS["MFPC-hold"], plants.two_tanks_scenario(duration=20.0)
    batch = mc.simulate_batch(TANKS, make, sc, seeds=[5, None, 6])
    assert isinstance(batch[1].seed, int) and batch[0].seed == 5
    assert_same_runs(batch, per_run(TANKS, [make] * 3, [sc] * 3, [r.seed for r in batch]))
    assert len(mc.simulate_batch(TANKS, make, sc)) == 1 and mc.simulate_batch(TANKS, make, []) == []


def test_references_gains_and_alphas_may_differ_per_run():
    ramp = mc.flatness.setpoint_reference([(0.0, 3.0), (10.0, 3.5)], transition=20.0)
    settings = iter([dict(alpha=5.0, q=1e-4), dict(alpha=4.0, q=2e-4), dict(alpha=5.0, q=1e-4)] * 2)

    def make():
        return mc.MFPC([dataclasses.replace(TANKS_MFPC_LOOPS[0], **next(settings))], update="play", references={"h2": ramp})

    scenarios, seeds = tanks_scenarios(30.0), [0, 1, 2]
    batch = mc.simulate_batch(TANKS, make, scenarios, seeds=seeds)
    assert_same_runs(batch, per_run(TANKS, [make] * 3, scenarios, seeds))
    assert "h2_plan" in batch[0].signals and "h2_ref" in batch[0].signals


VARIANTS = {
    "MFPC-shrinking-hold": functools.partial(mc.MFPC, TANKS_MFPC_LOOPS, horizon_mode="shrinking", final_time=[15.0, 30.0]),
    "MFPC-shrinking-play": functools.partial(mc.MFPC, TANKS_MFPC_LOOPS, update="play", horizon_mode="shrinking",
                                             final_time=[15.0, 30.0]),
    "iP-steady-reference": functools.partial(
        mc.IntelligentP, [dataclasses.replace(TANKS_IP[0], startup="steady")],
        references={"h2": mc.flatness.setpoint_reference([(0.0, 3.0), (5.0, 3.4)], transition=10.0)}),
    "HEOL-references-initial-alpha-hold": functools.partial(
        mc.HEOL, TANKS_FLAT, gain=0.1, window=5.0, alpha="initial", update="hold",
        references={"h2": mc.flatness.setpoint_reference([(0.0, 3.0), (5.0, 3.5)], transition=15.0, smoothness=2)}),
    "Constant": functools.partial(mc.ConstantInput, {"u": 0.8}),
    # order 2: the iPD and the order-2 MFPC, their dy/dt estimates and references
    "iPD": functools.partial(mc.IntelligentP, [mc.IPLoop("h2", "u", 0.25, 6.0, order=2, gain=0.25,
                                                         derivative_gain=0.7)]),
    "iPD-steady-reference": functools.partial(
        mc.IntelligentP, [mc.IPLoop("h2", "u", 0.25, 6.0, "steady", 2, gain=0.25, derivative_gain=0.7)],
        references={"h2": mc.flatness.setpoint_reference([(0.0, 3.0), (5.0, 3.4)], transition=10.0, smoothness=2)}),
    "MFPC2-hold": functools.partial(mc.MFPC, [mc.MFPCLoop("h2", "u", 0.25, 6.0, order=2, horizon=5.0)]),
    "MFPC2-feedback-shrinking": functools.partial(
        mc.MFPC, [mc.MFPCLoop("h2", "u", 0.25, 6.0, order=2, horizon=5.0)], update="feedback",
        horizon_mode="shrinking", final_time=[15.0, 30.0]),
}


@pytest.mark.parametrize("name", list(VARIANTS))
def test_batch_equals_simulate_for_other_settings(name):
    make, scenarios, seeds = VARIANTS[name], tanks_scenarios(30.0), [4, 5, 6]
    scenarios[1] = dataclasses.replace(scenarios[1], control_period=0.5)  # another grid: its own group
    batch = mc.simulate_batch(TANKS, make, scenarios, seeds=seeds)
    assert_same_runs(batch, per_run(TANKS, [make] * 3, scenarios, seeds))


def test_a_run_that_diverges_stops_alone_and_matches_its_own_run():
    alphas = iter([5.0, -5.0, 5.0, 5.0] * 2)  # the second run's loop pushes the wrong way

    def make():
        return mc.MFPC([dataclasses.replace(TANKS_MFPC_LOOPS[0], alpha=next(alphas))])

    sc = plants.two_tanks_scenario(duration=200.0)
    flood = dataclasses.replace(sc, disturbances=(mc.InputBias("u", 5.0, 50.0),))  # floods tank 1
    scenarios, seeds = [sc, sc, flood, sc], [0, 1, 2, 3]
    with pytest.warns(mc.model_free.UnstableLoopWarning):
        batch = mc.simulate_batch(TANKS, make, scenarios, seeds=seeds)
    with pytest.warns(mc.model_free.UnstableLoopWarning):
        single = per_run(TANKS, [make] * 4, scenarios, seeds)
    assert [r.outcome.diverged for r in batch] == [False, True, True, False]
    assert batch[2].outcome.diverged_at < 10.0 < batch[1].outcome.diverged_at < 200.0
    assert batch[0].ok and batch[3].ok and np.all(np.isfinite(batch[3].x))
    assert np.all(np.isnan(batch[2].x[int(round(batch[2].outcome.diverged_at / 0.1)) + 1:]))
    assert_same_runs(batch, single)


def faulty_noise(plant, scenario, seed):
    """The run's noise, plus missing samples (NaN) and sensor faults (1e6) at a few seed-dependent samples."""
    noise = run_module.run_noise.__wrapped__(plant, scenario, seed)
    noise[[30 + seed, 31 + seed, 90]] = np.nan
    noise[60 + 2 * seed] = 1e6
    if seed == 1:
        noise[0] = np.nan  # a missing first sample: "steady" start-ups wait
    return noise


@pytest.fixture
def faulty_sensors(monkeypatch):
    original = run_module.run_noise
    wrapped = functools.wraps(original)(faulty_noise)
    wrapped.__wrapped__ = original
    monkeypatch.setattr(run_module, "run_noise", wrapped)
    monkeypatch.setattr(batch_module, "run_noise", wrapped)


@pytest.mark.parametrize("name", list(TANKS_CONTROLLERS))
def test_missing_and_wild_measurements_are_handled_as_in_a_single_run(name, faulty_sensors):
    make, sc, seeds = TANKS_CONTROLLERS[name], plants.two_tanks_scenario(duration=20.0), [0, 1, 2]
    batch = mc.simulate_batch(TANKS, make, sc, seeds=seeds)
    assert_same_runs(batch, per_run(TANKS, [make] * 3, [sc] * 3, seeds))
    if name != "PI":  # the estimating controllers count every skipped sample
        assert batch[0].metrics().dropouts == {"h2": 4}


def test_heol_startup_wait_and_a_missing_first_sample(faulty_sensors):
    make = functools.partial(mc.HEOL, TANKS_FLAT, gain=0.1, window=3.0, transition=15.0, smoothness=2, startup="wait",
                             update="hold")
    sc = plants.two_tanks_scenario(duration=20.0)
    batch = mc.simulate_batch(TANKS, make, sc, seeds=[0, 1])
    assert_same_runs(batch, per_run(TANKS, [make] * 2, [sc] * 2, [0, 1]))


def test_a_controller_failure_ends_that_run_only():
    gains = iter([(0.5, 20.0), (1e300, 1e-300), (0.5, 20.0)] * 3)  # kp h / ti overflows in the second run

    def make():
        kp, ti = next(gains)
        return mc.PI([mc.PILoop("h2", "u", kp=kp, ti=ti)])

    sc, seeds = plants.two_tanks_scenario(duration=10.0), [0, 1, 2]
    batch = mc.simulate_batch(TANKS, make, sc, seeds=seeds, on_error="record")
    assert batch[1].outcome.failed and "non-finite input" in batch[1].outcome.reason and batch[0].ok and batch[2].ok
    assert_same_runs(batch, per_run(TANKS, [make] * 3, [sc] * 3, seeds))
    with pytest.raises(mc.SimulationError, match="non-finite input") as err:
        mc.simulate_batch(TANKS, make, sc, seeds=seeds)
    assert err.value.result.outcome.failed_at == 0.0


def test_a_cvodes_failure_ends_that_run_only():
    blowup = mc.Plant("blowup", ["x"], ["u"], {}, ode=lambda x, u, p: {"x": x.x**2 + u.u})
    sc = mc.Scenario(duration=2.0, sample_time=0.1, x0={"x": 1.0}, u0={"u": 0.0}, integrator="cvodes")
    calm = dataclasses.replace(sc, x0={"x": -0.5})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        batch = mc.simulate_batch(blowup, mc.ConstantInput, [sc, calm], seeds=[0, 1])
        single = per_run(blowup, [mc.ConstantInput] * 2, [sc, calm], [0, 1])
    assert batch[0].outcome.diverged and batch[1].ok
    assert_same_runs(batch, single)


def test_different_grids_are_run_as_groups_in_the_scenarios_order():
    make = TANKS_CONTROLLERS["MFPC-hold"]
    scenarios = [plants.two_tanks_scenario(duration=10.0), plants.two_tanks_scenario(duration=20.0),
                 plants.two_tanks_scenario(duration=10.0, control_period=0.5), plants.two_tanks_scenario(duration=10.0)]
    batch = mc.simulate_batch(TANKS, make, scenarios, seeds=[0, 1, 2, 3])
    assert [r.t[-1] for r in batch] == [10.0, 20.0, 10.0, 10.0]
    assert_same_runs(batch, per_run(TANKS, [make] * 4, scenarios, [0, 1, 2, 3]))


def test_the_compiled_step_gives_the_same_runs():
    make, scenarios = TANKS_CONTROLLERS["MFPC-hold"], tanks_scenarios(20.0)
    plain = mc.simulate_batch(TANKS, make, scenarios, jit=False)
    compiled = mc.simulate_batch(TANKS, make, scenarios, jit=True)
    for a, b in zip(plain, compiled):
        np.testing.assert_array_equal(a.x, b.x)  # the same operations, compiled
        np.testing.assert_array_equal(a.u, b.u)


class Requests(mc.Controller):
    """A user's controller: requests a fixed input."""

    name = "requests"

    def step(self, obs):
        return np.array([1.0])


class TunedMFPC(mc.MFPC):
    """A user's MFPC that changes what a step does: its batched version would not run it."""

    def step(self, obs):
        return super().step(obs)


class NamedMFPC(mc.MFPC):
    """A user's MFPC with its own name and settings only: it batches."""

    name = "my MFPC"

    def __init__(self):
        super().__init__(TANKS_MFPC_LOOPS)


@pytest.mark.parametrize("make,match", [
    (lambda: mc.NMPC(TANKS_NMPC), r"'NMPC' \(NMPC\) cannot run in simulate_batch.*mc\.simulate / mc\.simulate_many.*mc\.compare"),
    (tanks_lmpc, r"'LinearMPC' \(LinearMPC\) cannot run in simulate_batch.*simulate_many.*compare"),
    (Requests, r"'requests' \(Requests\) cannot run in simulate_batch: Requests has no batched version"),
    (lambda: TunedMFPC(TANKS_MFPC_LOOPS), r"TunedMFPC redefines step of MFPC"),
    (lambda: object(), r"not a mfpc_casadi Controller"),
], ids=["NMPC", "LinearMPC", "user", "subclass", "not-a-controller"])
def test_controllers_without_a_batched_version_are_clear_errors(make, match):
    assert not batch_module.supports_batch(make())
    with pytest.raises(mc.controllers.BatchError, match=match):
        mc.simulate_batch(TANKS, make, plants.two_tanks_scenario(duration=5.0), seeds=[0, 1])


def test_a_subclass_that_only_renames_batches():
    assert batch_module.supports_batch(NamedMFPC())
    sc = plants.two_tanks_scenario(duration=10.0)
    batch = mc.simulate_batch(TANKS, NamedMFPC, sc, seeds=[0, 1])
    assert batch[0].controller_name == "my MFPC"
    assert_same_runs(batch, per_run(TANKS, [NamedMFPC] * 2, [sc] * 2, [0, 1]))


def test_bad_arguments_are_clear_errors():
    sc = plants.two_tanks_scenario(duration=5.0)
    make = TANKS_CONTROLLERS["PI"]
    with pytest.raises(TypeError, match="make_controller must be callable"):
        mc.simulate_batch(TANKS, make(), sc)
    with pytest.raises(ValueError, match="2 seeds for 3 scenarios"):
        mc.simulate_batch(TANKS, make, [sc] * 3, seeds=[0, 1])
    with pytest.raises(mc.ScenarioError, match="seed"):
        mc.simulate_batch(TANKS, make, [sc, sc], seeds=[0, -1])
    with pytest.raises(ValueError, match="on_error"):
        mc.simulate_batch(TANKS, make, sc, on_error="ignore")
    with pytest.raises(mc.controllers.BatchError, match="share their loops"):  # one batch, one loop structure
        windows = iter([3.0, 2.0])
        mc.simulate_batch(TANKS, lambda: mc.MFPC([dataclasses.replace(TANKS_MFPC_LOOPS[0], window=next(windows))]),
                          [sc, sc])


def test_the_batch_is_faster_per_run():
    """A smoke check of the speed (the benchmark, benchmarks/bench_scale.py, measures it)."""
    import time

    make, sc = TANKS_CONTROLLERS["MFPC-hold"], plants.two_tanks_scenario(duration=50.0)
    start = time.perf_counter()
    mc.simulate(TANKS, make(), sc)
    one = time.perf_counter() - start
    start = time.perf_counter()
    # 200 runs: the per-run engine is fast enough (about 30 us a sample) that the batch's own
    # overhead per sample needs a few hundred runs to fall well below it
    mc.simulate_batch(TANKS, make, sc, seeds=range(200), jit=False)
    many = (time.perf_counter() - start) / 200
    assert many < one / 4 and math.isfinite(many)
