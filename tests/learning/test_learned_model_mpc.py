"""NMPC and LinearMPC on a model of their own (the ``model`` setting).

A learned or identified model has other states than the true plant (a hidden actuator lag, the
upper tank under another name), the same inputs and the measured outputs by name, and wrong
parameters. The controllers must still track the true tanks (nabla = 0.2) offset-free through the
disturbance model; with the nominal plant as ``model`` they must be the default controllers exactly.
"""

import dataclasses

import casadi as ca
import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.core import signals
from mfpc_casadi.reproduce.experiments.nmpc import TANKS_CONTROL_PERIOD, TANKS_NMPC

#: The tanks NMPC for models that name their states otherwise: its bound on the predicted h1
#: (TANKS_NMPC.state_bounds) names a state these models lack.
OWN_STATES = dataclasses.replace(TANKS_NMPC, state_bounds={})

SCHEDULE = ((0.0, 3.0), (60.0, 5.0), (120.0, 2.0))


def _sqrt0(h):
    return ca.sqrt(ca.fmax(h, 0.0))


def learned_tanks(upper="a", lower="h2", outputs=("h2",), input_name="u", k1=0.55, k2=0.45):
    """A 3-state 'learned' tank model: a fast hidden actuator lag z (0.5 s), the upper tank named
    ``upper``, wrong outflow coefficients and tank sections (true: k1 0.72, k2 0.4, s 1)."""
    def ode(x, u, p):
        top, bottom = _sqrt0(x[upper]), _sqrt0(x[lower])
        return {"z": (u[input_name] - x.z) / p.tau, upper: (x.z - p.k1 * top) / p.s1,
                lower: (p.k1 * top - p.k2 * bottom) / p.s2}

    return mc.Plant(name="learned_tanks", states=["z", upper, lower], inputs=[input_name],
                    params={"tau": 0.5, "k1": k1, "k2": k2, "s1": 1.1, "s2": 0.9}, ode=ode,
                    outputs=None if outputs is None else list(outputs),
                    bounds={upper: (0.0, 10.0), lower: (0.0, 10.0), input_name: (0.0, float("inf"))})


def tanks_measuring_both(nabla=0.0):
    """The two tanks with both levels measured (outputs h1, h2), for the output mapping."""
    tanks = plants.two_tanks(nabla=nabla)
    return mc.Plant(name="two_tanks_h1h2", states=["h1", "h2"], inputs=["u"], params=tanks.params,
                    ode=lambda x, u, p: {"h1": (u.u - p.k1 * _sqrt0(x.h1)) / p.s1,
                                         "h2": (p.k1 * _sqrt0(x.h1) - p.k2 * _sqrt0(x.h2)) / p.s2},
                    outputs=["h1", "h2"], bounds={"h1": (0.0, 10.0), "h2": (0.0, 10.0), "u": (0.0, float("inf"))})


def scenario(control_period=TANKS_CONTROL_PERIOD, schedule=SCHEDULE, duration=180.0):
    return plants.two_tanks_scenario(nabla=0.2, schedule=schedule, duration=duration, control_period=control_period)


def assert_tracks(res, tol=0.05):
    assert res.status == "ok", res.status
    assert max(res.segment_final_errors("h2")) <= tol, res.segment_final_errors("h2")
    assert res.metrics().constraints.max_state_violation == 0.0  # the true levels stayed within 0..10


def assert_same_run(a, b):
    for name in ("x", "u", "u_requested", "y_meas"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert list(a.signals) == list(b.signals)
    for name in a.signals:
        np.testing.assert_array_equal(a.signals[name], b.signals[name], err_msg=name)


# ---------------------------------------------------------------- NMPC
@pytest.mark.parametrize("seed", [0, 1])
def test_nmpc_on_a_learned_three_state_model_tracks_the_true_tanks_offset_free(seed):
    model = learned_tanks()
    nmpc = mc.NMPC(OWN_STATES, model=model)
    sc = scenario()
    res = mc.simulate(plants.two_tanks(), nmpc, sc, seed=seed)
    assert_tracks(res)
    assert nmpc.design_.model is model and nmpc.design_.disturbance_model == mc.DisturbanceModel(inputs=("u",))
    # the estimates carry the model's state names; the dropouts the scenario's outputs
    assert {signals.state_estimate(x) for x in ("z", "a", "h2")} <= set(res.signals)
    assert signals.state_estimate("h1") not in res.signals and signals.missing("h2") in res.signals
    # its initial state: the model's steady state at the initial input, not the true plant's state
    np.testing.assert_allclose(nmpc.view_.setup.x0, model.state_vector(model.steady_state(u=sc.u0)))
    assert res.signals["z_hat"][0] == pytest.approx(sc.u0["u"], abs=0.05)
    assert res.knowledge == "its own model 'learned_tanks'"
    res.metrics().to_dict()  # metrics and export cope with signals of states the true plant lacks
    assert "a_hat" in res.columns()


def test_nmpc_maps_the_measured_outputs_to_the_model_by_name():
    # the scenario measures (h1, h2); the model measures (h2, h1): the other order
    model = learned_tanks(upper="h1", outputs=("h2", "h1"))
    nominal = tanks_measuring_both()
    sc = dataclasses.replace(scenario(schedule=SCHEDULE[:2], duration=120.0), true_plant=tanks_measuring_both(0.2))
    nmpc = mc.NMPC(OWN_STATES, model=model, Q=[1.0, 0.0], measurement_noise_std=[0.1, 0.1])
    res = mc.simulate(nominal, nmpc, sc, seed=0)
    assert nmpc.view_.outputs == (1, 0) and nmpc.design_.controlled == (0,)  # h2 is the model's first output
    assert_tracks(res)
    assert {signals.missing("h1"), signals.missing("h2")} <= set(res.signals)


def test_nmpc_with_the_nominal_plant_as_model_is_the_default_nmpc_exactly():
    sc = scenario(schedule=SCHEDULE[:2], duration=100.0)
    default = mc.simulate(plants.two_tanks(), mc.NMPC(TANKS_NMPC), sc, seed=3)
    given = mc.simulate(plants.two_tanks(), mc.NMPC(TANKS_NMPC, model=plants.two_tanks()), sc, seed=3)
    assert_same_run(default, given)


# ---------------------------------------------------------------- LinearMPC
def tanks_lmpc_settings():
    return dict(n_horizon=30, Q=1.0, R=1.0, disturbance_model=mc.DisturbanceModel(outputs=("h2",)),
                process_noise_std=np.sqrt(1e-5), disturbance_noise_std=np.sqrt(1e-5), measurement_noise_std=0.1,
                preview=False)


def test_linear_mpc_on_a_learned_model_at_its_own_operating_point_tracks_offset_free():
    model = learned_tanks()
    op = model.steady_state(fix={"h2": 4.0}, guess={"z": 1.0, "a": 4.0, "u": 1.0})  # the model's, not the plant's
    # a minimum inflow as in TANKS_NMPC: with u = 0 in the 5 -> 2 step the true tank 1 runs dry
    lmpc = mc.LinearMPC(op, model=model, input_bounds={"u": (0.02, float("inf"))}, **tanks_lmpc_settings())
    res = mc.simulate(plants.two_tanks(), lmpc, scenario(control_period=0.1), seed=0)
    assert_tracks(res)
    assert lmpc.design_.A.shape == (3, 3) and {"z_hat", "a_hat", "h2_hat"} <= set(res.signals)
    # the nominal plant's operating point is not one of the model's
    with pytest.raises(mc.PlantError, match="unknown state"):
        mc.simulate(plants.two_tanks(), mc.LinearMPC(plants.two_tanks().steady_state(fix={"h2": 4.0}, guess={
            "h1": 4.0, "u": 1.0}), model=model), scenario(control_period=0.1, duration=1.0))


def test_linear_mpc_with_the_nominal_plant_as_model_is_the_default_exactly():
    nominal = plants.two_tanks()
    op = nominal.steady_state(fix={"h2": 4.0}, guess={"h1": 4.0, "u": 1.0})
    sc = scenario(control_period=0.1, schedule=SCHEDULE[:2], duration=80.0)
    default = mc.simulate(nominal, mc.LinearMPC(op, **tanks_lmpc_settings()), sc, seed=2)
    given = mc.simulate(nominal, mc.LinearMPC(op, model=plants.two_tanks(), **tanks_lmpc_settings()), sc, seed=2)
    assert_same_run(default, given)


# ---------------------------------------------------------------- errors
def short():
    return scenario(duration=2.0)


def test_a_model_with_other_inputs_is_an_error_naming_them():
    for ctrl, error in ((mc.NMPC(OWN_STATES, model=learned_tanks(input_name="q")), mc.controllers.NMPCError),
                        (mc.LinearMPC({"z": 1.0, "a": 1.0, "h2": 1.0, "q": 1.0}, model=learned_tanks(input_name="q")),
                         mc.controllers.LinearMPCError)):
        with pytest.raises(error, match=r"has inputs \['q'\], the scenario's plant 'two_tanks' \['u'\]"):
            mc.simulate(plants.two_tanks(), ctrl, short())


def test_a_model_lacking_the_controlled_output_or_measuring_more_is_an_error():
    sc = dataclasses.replace(short(), true_plant=tanks_measuring_both(0.2))
    only_h1 = learned_tanks(upper="h1", lower="b", outputs=("h1",))  # h1 measured, but h2 (controlled) absent
    with pytest.raises(mc.controllers.NMPCError, match=r"controlled output\(s\) \['h2'\] are not outputs of the model "
                                           r"'learned_tanks' \(its outputs: \['h1'\]\)"):
        mc.simulate(tanks_measuring_both(), mc.NMPC(OWN_STATES, model=only_h1), sc)
    all_states = learned_tanks(outputs=None)  # outputs default to every state: z and a are not measured
    with pytest.raises(mc.controllers.NMPCError, match=r"output\(s\) \['z', 'a'\] that the scenario does not measure.*"
                                           r"outputs=\['h2'\]"):
        mc.simulate(plants.two_tanks(), mc.NMPC(OWN_STATES, model=all_states), short())


def test_a_bad_initial_state_is_an_error_naming_the_states():
    full = {"z": 1.0, "a": 3.0, "h2": 3.0}
    with pytest.raises(mc.controllers.NMPCError, match=r"unknown state\(s\) \['h1'\].*are \['z', 'a', 'h2'\]"):
        mc.NMPC(OWN_STATES, model=learned_tanks(), initial_state={**full, "h1": 1.0})  # known at construction
    with pytest.raises(mc.controllers.NMPCError, match=r"missing state\(s\) \['h2'\]"):
        mc.NMPC(OWN_STATES, model=learned_tanks(), initial_state={"z": 1.0, "a": 3.0})
    with pytest.raises(mc.controllers.NMPCError, match=r"unknown state\(s\) \['a'\]"):  # the nominal model: checked at reset
        mc.simulate(plants.two_tanks(), mc.NMPC(TANKS_NMPC, initial_state={"h1": 3.0, "h2": 3.0, "a": 1.0}), short())
    with pytest.raises(mc.controllers.NMPCError, match="model must be a Plant"):
        mc.NMPC(model="two_tanks")
    # a given initial state is the estimator's start
    nmpc = mc.NMPC(OWN_STATES, model=learned_tanks(), initial_state=full)
    res = mc.simulate(plants.two_tanks(), nmpc, short())
    assert res.ok and res.signals["a_hat"][0] == pytest.approx(3.0, abs=0.5)


def test_a_model_without_steady_state_or_not_detectable_is_an_error():
    def plant(ode):
        return mc.Plant(name="odd", states=["w", "h2"], inputs=["u"], params={}, ode=ode, outputs=["h2"])

    drifting = plant(lambda x, u, p: {"w": u.u + 1.0, "h2": x.w - x.h2})  # no steady state at u0 > 0
    with pytest.raises(mc.controllers.NMPCError, match="no initial state for the model 'odd'.*initial_state setting"):
        mc.simulate(plants.two_tanks(), mc.NMPC(OWN_STATES, model=drifting), short())
    hidden_unstable = plant(lambda x, u, p: {"w": 0.1 * x.w, "h2": u.u - x.h2})  # w never reaches h2
    with pytest.raises(mc.controllers.NMPCError, match=r"not detectable .* \(mostly states \['w'\]\)"):
        mc.simulate(plants.two_tanks(), mc.NMPC(OWN_STATES, model=hidden_unstable), short())
