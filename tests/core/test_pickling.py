"""Pickling plants, scenarios and controllers: a plant whose ODE is a lambda goes to worker processes.

A plant pickles as CasADi's serialization of its expressions (not its Python ODE), so its copy
has the same expression graphs node for node: the same functions (their serializations are
compared) and the same numbers, bit for bit. Controllers pickle with their plant; an NMPC leaves
out what its run built (rebuilt at reset).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import pickle
import warnings
from concurrent.futures import ProcessPoolExecutor

import casadi as ca
import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.codegen import CompiledController, generate_c
from mfpc_casadi.engine.kernels import compiled_stepper
from mfpc_casadi.engine.simulate import control_setup
from mfpc_casadi.reproduce import experiments
from tests.codegen.test_model_free import needs_cc
from tests.learning.test_learned_model_mpc import OWN_STATES, assert_same_run, learned_tanks


def motor():
    """The README's own plant: a DC motor whose ODE is a lambda."""
    return mc.Plant(
        name="dc_motor", states=["i", "w"], inputs=["v"], params={"R": 1.0, "L": 0.5, "K": 0.01, "J": 0.01, "b": 0.1},
        ode=lambda x, u, p: {"i": (u.v - p.R * x.i - p.K * x.w) / p.L, "w": (p.K * x.i - p.b * x.w) / p.J},
        outputs=["w"], units={"time": "s", "v": "V"}, bounds={"v": (-12.0, 12.0), "i": (-5.0, 5.0)},
        description="a DC motor")


def lambda_tanks(nabla=0.0):
    """The two tanks written with a lambda (outflows through ca.sqrt)."""
    base = plants.two_tanks(nabla=nabla)
    return mc.Plant("two_tanks", ["h1", "h2"], ["u"], base.params, outputs=["h2"],
                    ode=lambda x, u, p: {"h1": (u.u - p.k1 * ca.sqrt(x.h1)) / p.s1,
                                         "h2": (p.k1 * ca.sqrt(x.h1) - p.k2 * ca.sqrt(x.h2)) / p.s2},
                    bounds={k: (b.lower, b.upper) for k, b in base.bounds.items()})


def copy_of(obj):
    return pickle.loads(pickle.dumps(obj))


def motor_scenario(duration=2.0):
    return mc.Scenario(duration=duration, sample_time=0.01, x0={"i": 0.0, "w": 0.0}, u0={"v": 0.0},
                       setpoints={"w": [(0.0, 0.5), (1.0, 1.0)]}, noise_std=0.01)


def motor_pi():
    return mc.PI([mc.PILoop("w", "v", kp=20.0, ti=0.2)])


def tanks_pi():
    return mc.PI([mc.PILoop("h2", "u", kp=0.5, ti=20.0)])


def sine_setpoint(t):  # module-level: a scenario with it pickles
    return 3.0 + 0.5 * math.sin(0.05 * t)


# ---------------------------------------------------------------------------------------------- plants
def test_a_lambda_plant_does_not_pickle_by_its_ode_but_by_its_expressions():
    plant = motor()
    with pytest.raises((AttributeError, pickle.PicklingError), match="lambda"):
        pickle.dumps(plant._ode)
    again = copy_of(plant)
    for name in ("name", "state_names", "input_names", "param_names", "params", "output_names", "units",
                 "bounds", "description"):
        assert getattr(again, name) == getattr(plant, name), name
    # the same graphs node for node: the derived functions serialize to the same text
    assert again.ode_function.serialize() == plant.ode_function.serialize()
    assert again.stepper(0.1).serialize() == plant.stepper(0.1).serialize()
    assert again.stepper(0.1, substeps=3).serialize() == plant.stepper(0.1, substeps=3).serialize()
    assert again.x.w is not plant.x.w and bool(ca.depends_on(again.xdot_sym, again.x.w))


def test_the_copy_gives_the_same_numbers_bit_for_bit():
    plant = copy_of(motor())  # a copy of a copy too
    original = motor()
    again = copy_of(plant)
    x, u = {"i": 0.3, "w": 2.0}, {"v": 1.5}
    np.testing.assert_array_equal(again.rhs(x, u), original.rhs(x, u))
    np.testing.assert_array_equal(again.rhs(x, u, {"R": 2.0}), original.rhs(x, u, {"R": 2.0}))
    for a, b in zip(again.jacobians(x, u), original.jacobians(x, u)):
        np.testing.assert_array_equal(a, b)
    ss_a, ss_b = (p.steady_state(u={"v": 1.0}) for p in (again, original))
    assert ss_a == ss_b
    lin_a, lin_b = (p.linearize(ss_b, ss_b) for p in (again, original))
    for m in "ABCD":
        np.testing.assert_array_equal(getattr(lin_a, m), getattr(lin_b, m))
    assert lin_a.state_labels == lin_b.state_labels and lin_a.output_labels == ["w"]
    xs, us, ps = np.array([[0.1, 0.2, 0.3], [1.0, 0.0, -1.0]]), np.array([[1.0, 2.0, -3.0]]), np.tile(
        original.param_vector(), (3, 1)).T
    for method in ("rk4", "cvodes"):
        step_a, step_b = again.stepper(0.05, method), original.stepper(0.05, method)
        np.testing.assert_array_equal(np.asarray(step_a(xs[:, 0], us[:, 0], ps[:, 0])),
                                      np.asarray(step_b(xs[:, 0], us[:, 0], ps[:, 0])))
    mapped = (lambda p: p.stepper(0.05, batch=3), lambda p: compiled_stepper(p, 0.05, "rk4", 10, 3))
    for make in mapped:  # mapped over runs, compiled where a C compiler works
        batch_a, batch_b = make(again), make(original)
        np.testing.assert_array_equal(np.asarray(batch_a(xs, us, ps)), np.asarray(batch_b(xs, us, ps)))
    np.testing.assert_array_equal(again.integrate(x, u, 0.3), original.integrate(x, u, 0.3))
    assert again.input_gain("w", "v", x, u) == original.input_gain("w", "v", x, u)


def test_the_copy_runs_the_same_closed_loop():
    plant, sc = motor(), motor_scenario()
    a = mc.simulate(plant, motor_pi(), sc, seed=3)
    b = mc.simulate(copy_of(plant), motor_pi(), copy_of(sc), seed=3)
    assert a.status == b.status == "ok"
    assert_same_run(a, b)
    assert a.metrics().to_dict().keys() == b.metrics().to_dict().keys()


def test_with_params_and_with_bounds_of_a_copy_are_those_of_the_original():
    plant = motor()
    again = copy_of(plant)
    changed_a, changed_b = again.with_params(R=2.0, J=0.02), plant.with_params(R=2.0, J=0.02)
    assert changed_a.params == changed_b.params
    assert changed_a.stepper(0.1).serialize() == changed_b.stepper(0.1).serialize()
    np.testing.assert_array_equal(changed_a.rhs([0.3, 2.0], [1.5]), changed_b.rhs([0.3, 2.0], [1.5]))
    # hand formula: di/dt = (v - R i - K w) / L with R = 2
    assert changed_a.rhs([0.3, 2.0], [1.5])[0] == pytest.approx((1.5 - 2.0 * 0.3 - 0.01 * 2.0) / 0.5, rel=1e-15)
    bounded = again.with_bounds(v=(0.0, 5.0))
    assert bounded.bounds["v"] == mc.core.Bounds(0.0, 5.0) and copy_of(bounded).bounds["v"] == mc.core.Bounds(0.0, 5.0)


def test_plants_without_parameters_or_with_constant_derivatives_round_trip():
    escape = mc.Plant("escape", ["x"], ["u"], {}, ode=lambda x, u, p: {"x": x.x ** 2 + u.u})
    ramp = mc.Plant("ramp", ["x", "y"], ["u"], {"a": 2.0}, ode=lambda x, u, p: [1.0, p.a * u.u])
    for plant in (escape, ramp):
        again = copy_of(plant)
        assert again.stepper(0.1).serialize() == plant.stepper(0.1).serialize()
        np.testing.assert_array_equal(again.integrate(np.ones(plant.x_sym.numel()), [0.5], 0.1, method="rk4"),
                                      plant.integrate(np.ones(plant.x_sym.numel()), [0.5], 0.1, method="rk4"))
    assert copy_of(ramp).rhs([0.0, 0.0], [3.0]).tolist() == [1.0, 6.0]


def test_expressions_of_a_plant_come_back_in_terms_of_its_copy():
    tanks = plants.two_tanks()
    text = tanks.serialize_expressions([tanks.x.h1 * tanks.p.k1, ca.sqrt(tanks.x.h2) + tanks.u.u])
    again = copy_of(tanks)
    first, second = again.deserialize_expressions(text)
    f = ca.Function("f", [again.x_sym, again.u_sym, again.p_sym], [first, second])  # no free symbols
    got = [float(v) for v in f([2.0, 4.0], [0.5], again.param_vector())]
    assert got == [2.0 * tanks.params["k1"], 2.0 + 0.5]
    assert tanks.deserialize_expressions(tanks.serialize_expressions([])) == []
    with pytest.raises(mc.PlantError, match=r"plant with 2 states, 1 inputs and \d+ parameters, not of plant 'cstr'"):
        plants.cstr().deserialize_expressions(text)


# ---------------------------------------------------------------------------------------------- scenarios
def test_a_scenario_with_a_lambda_true_plant_and_a_set_point_function_round_trips():
    sc = plants.two_tanks_scenario(duration=30.0)
    sc = dataclasses.replace(sc, true_plant=lambda_tanks(nabla=0.2), setpoints={"h2": sine_setpoint})
    again = copy_of(sc)
    t = np.linspace(0.0, 30.0, 7)
    np.testing.assert_array_equal(again.setpoint_vector(sc.true_plant, t), sc.setpoint_vector(sc.true_plant, t))
    assert again.setpoint_vector(sc.true_plant, 10.0)[0] == sine_setpoint(10.0)
    a = mc.simulate(plants.two_tanks(), tanks_pi(), sc)
    b = mc.simulate(plants.two_tanks(), tanks_pi(), again)
    assert a.status == "ok"
    assert_same_run(a, b)


def test_the_set_point_preview_a_controller_keeps_pickles():
    plant, sc = motor(), motor_scenario()
    preview = sc.setpoint_preview(plant)
    again = copy_of(preview)
    np.testing.assert_array_equal(again([0.0, 0.5, 1.5]), [[0.5], [0.5], [1.0]])
    np.testing.assert_array_equal(again(1.5), preview(np.array([1.5])))


# ---------------------------------------------------------------------------------------------- processes
def test_simulate_many_sends_a_lambda_plant_to_a_process_pool():
    plant = lambda_tanks()
    scenarios = [dataclasses.replace(plants.two_tanks_scenario(duration=20.0), true_plant=lambda_tanks(nabla=0.2))] * 2
    here = mc.simulate_many(plant, tanks_pi, scenarios, seeds=[0, 1])
    with ProcessPoolExecutor(2) as pool:
        there = mc.simulate_many(plant, tanks_pi, scenarios, seeds=[0, 1], executor=pool)
    for a, b in zip(here, there):
        assert a.status == "ok"
        assert_same_run(a, b)


def test_compare_sends_a_lambda_plant_and_its_nmpc_to_a_dask_cluster():
    distributed = pytest.importorskip("distributed")
    plant = motor()
    controllers = {"PI": motor_pi, "NMPC": functools.partial(mc.NMPC, n_horizon=10, Q=1.0, R=0.01, preview=False,
                                                             measurement_noise_std=0.01)}
    scenarios = {"nominal": motor_scenario(duration=1.0)}
    here = mc.compare(plant, controllers, scenarios, seeds=2, progress=False)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None,
                                  host="127.0.0.1") as cluster, distributed.Client(cluster) as client:
        there = mc.compare(plant, controllers, scenarios, seeds=2, executor=client.get_executor(pure=False),
                           progress=False)
    timing = [c for c in here.table.columns if "time" in c or c.endswith("_s")]
    left = here.table.drop(columns=timing).sort_values(["controller", "seed"]).reset_index(drop=True)
    right = there.table.drop(columns=timing).sort_values(["controller", "seed"]).reset_index(drop=True)
    assert (left["failed"] == False).all() and len(left) == 4  # noqa: E712
    import pandas.testing

    pandas.testing.assert_frame_equal(left, right, check_exact=True)


# ---------------------------------------------------------------------------------------------- controllers
#: Experiments whose build trains a model for a minute (a neural network): left out here; the
#: neural plant's pickling is tested in tests/learning/test_neural.py, an NMPC on a model of its
#: own below.
SLOW_TO_BUILD = {"two_tanks-nn-nmpc"}
CHEAP = ["two_tanks-mfpc", "cstr-ip", "two_tanks-heol", "cstr-lmpc", "cstr-nmpc", "two_tanks-nmpc-rti", "cstr-pi"]


def short(scenario, duration=20.0):
    return dataclasses.replace(scenario, duration=min(duration, scenario.duration))


@pytest.mark.parametrize("name", [n for n in experiments.names() if n not in SLOW_TO_BUILD])
def test_every_experiments_controller_and_scenario_pickle_before_and_after_a_run(name):
    model, controller, scenario = experiments.get(name).build()
    copy_of(model), copy_of(scenario)
    fresh = copy_of(controller)
    assert type(fresh) is type(controller) and repr(fresh) == repr(controller)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mc.simulate(model, controller, short(scenario, 2.0))
    copy_of(controller)


@pytest.mark.parametrize("name", CHEAP)
def test_an_unpickled_controller_runs_as_the_original(name):
    model, controller, scenario = experiments.get(name).build()
    scenario = short(scenario)
    fresh = copy_of(controller)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        a = mc.simulate(model, controller, scenario, seed=1)
        used = copy_of(controller)  # after a run: what the run built is built again at reset
        b = mc.simulate(copy_of(model), fresh, copy_of(scenario), seed=1)
        c = mc.simulate(model, used, scenario, seed=1)
    assert a.status == "ok"
    assert_same_run(a, b)
    assert_same_run(a, c)


def test_an_nmpc_on_a_model_of_its_own_written_with_a_local_function_pickles():
    nmpc = mc.NMPC(OWN_STATES, model=learned_tanks(), n_horizon=10)
    scenario = dataclasses.replace(plants.two_tanks_scenario(nabla=0.2, control_period=1.0), duration=20.0)
    again = copy_of(nmpc)
    a = mc.simulate(plants.two_tanks(), nmpc, scenario)
    b = mc.simulate(plants.two_tanks(), again, scenario)
    assert a.status == "ok"
    assert_same_run(a, b)
    used = copy_of(nmpc)
    assert used.design_ is None and used.solver_log == [] and nmpc.design_ is not None
    assert_same_run(a, mc.simulate(plants.two_tanks(), used, scenario))


def test_a_flat_system_pickles_with_its_plant_and_keeps_its_expressions():
    flat = mc.FlatSystem(plants.cstr(), ["c", "h"])
    again = copy_of(flat)
    op = plants.cstr_operating_point()
    assert again.homeostat_alpha(op, op) == flat.homeostat_alpha(op, op)
    z = {"c": [op["c"], 0.01, 0.0], "h": [op["h"], 0.0]}
    assert again.states_inputs(z, guess=op) == flat.states_inputs(z, guess=op)
    args_a = [again.plant.x_sym, again.plant.u_sym, again.plant.p_sym]
    args_b = [flat.plant.x_sym, flat.plant.u_sym, flat.plant.p_sym]
    assert (ca.Function("D", args_a, [again.symbolic_decoupling_matrix]).serialize()
            == ca.Function("D", args_b, [flat.symbolic_decoupling_matrix]).serialize())
    for o in flat.outputs:
        for da, db in zip(again.symbolic_derivatives[o], flat.symbolic_derivatives[o]):
            assert ca.Function("d", args_a, [da]).serialize() == ca.Function("d", args_b, [db]).serialize()
    assert repr(copy_of(again)) == repr(flat)



@needs_cc
def test_a_compiled_controller_pickles_and_loads_its_library_again(tmp_path):
    model, ctrl, scenario = experiments.get("two_tanks-ip").build()
    scenario = short(scenario)
    compiled = CompiledController(ctrl, name="pickled_ip")
    a = mc.simulate(model, compiled, scenario)
    used = copy_of(compiled)
    assert used._lib is None  # generated (or found in the cache) and loaded again at reset
    assert a.status == "ok"
    assert_same_run(a, mc.simulate(model, used, scenario))
    generate_c(ctrl, control_setup(model, scenario), str(tmp_path), "pickled_ip_files")
    from_files = CompiledController(str(tmp_path))
    again = copy_of(from_files)
    assert again._lib is not None  # loaded from the files at once, as the original was
    assert_same_run(mc.simulate(model, from_files, scenario), mc.simulate(model, again, scenario))


def test_the_wrapping_controllers_pickle_with_what_they_wrap():
    from mfpc_casadi.controllers.control_period import ControlPeriod
    from mfpc_casadi.learning.excitation import Dithered, PlayedInput, prbs

    tanks, scenario = plants.two_tanks(), plants.two_tanks_scenario(duration=20.0)
    dither = prbs(20.0, 0.1, -0.05, 0.05, dwell=0.5, seed=2)
    played = prbs(20.0, 0.1, 0.5, 1.0, dwell=0.5, seed=3)
    for make in (lambda: Dithered(tanks_pi(), dither), lambda: PlayedInput(played),
                 lambda: ControlPeriod(mc.NMPC(OWN_STATES, model=learned_tanks(), n_horizon=5), 1.0)):
        controller = make()
        fresh = copy_of(controller)
        a = mc.simulate(tanks, controller, scenario, chattering_warning=False)  # a PRBS "chatters"
        used = copy_of(controller)
        assert a.outcome.completed
        assert_same_run(a, mc.simulate(tanks, fresh, scenario, chattering_warning=False))
        assert_same_run(a, mc.simulate(tanks, used, scenario, chattering_warning=False))
