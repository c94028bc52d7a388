"""Bad values given to a scenario or returned by a controller: clear errors or outcomes naming them."""

import dataclasses
import re
import warnings

import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi import plants


def base(**changes) -> mc.Scenario:
    return dataclasses.replace(plants.two_tanks_scenario(duration=10.0), **changes)


@pytest.mark.parametrize("value", [np.float32(10.0), np.int64(10), np.float64(10.0)])
def test_a_numpy_number_is_a_duration(value):
    sc = base(duration=value)
    assert sc.n_samples == 100 and isinstance(sc.duration, (int, float))
    assert mc.simulate(plants.two_tanks(), mc.ConstantInput(), sc).t[-1] == pytest.approx(10.0)


@pytest.mark.parametrize("value", ["10", True, float("nan"), -1.0, float("inf"), None])
def test_a_duration_that_is_not_a_positive_number_is_named(value):
    with pytest.raises(mc.ScenarioError, match=f"duration must be a positive.*got {value!r}"):
        base(duration=value)


@pytest.mark.parametrize("value,match", [
    ("3.0", "set-point '3.0' is a string"),
    ([3.0, 4.0], r"set-point \[3.0, 4.0\] is not a number, \[\(time, value\), ...\] or a callable"),
])
def test_a_setpoint_that_is_not_a_schedule_is_named(value, match):
    with pytest.raises(mc.ScenarioError, match=match):
        base(setpoints={"h2": value})


def test_a_disturbance_after_the_end_of_the_run_warns_and_one_before_does_not():
    with pytest.warns(mc.core.UnusedDisturbanceWarning, match=r"t = 20, not before the run's end \(duration 10\)"):
        base(disturbances=[mc.InputBias("u", 20.0, 0.1)])
    with pytest.warns(mc.core.UnusedDisturbanceWarning, match="t = 10,"):  # at the end: acts on no step either
        base(disturbances=[mc.InputBias("u", 10.0, 0.1)])
    with warnings.catch_warnings():
        warnings.simplefilter("error", mc.core.UnusedDisturbanceWarning)
        base(disturbances=[mc.InputBias("u", 9.9, 0.1)])
        plants.cstr_scenario()  # the paper's F0 step at t = 10 of 50 min
    with pytest.warns(mc.core.UnusedDisturbanceWarning, match="ParameterStep"):  # a shorter run of it: said, not refused
        plants.cstr_scenario(duration=5.0)


class Returns(mc.ConstantInput):
    """A controller that returns ``value`` (a wrong type or shape) at every control instant."""

    def __init__(self, value):
        super().__init__()
        self.name, self.value = "returns", value

    def step(self, obs):
        return self.value


@pytest.mark.parametrize("value,match", [
    ({"u": 0.5}, r"returns returned a dict \{'u': 0.5\}; step\(\) must return an array of the 1 inputs \['u'\]"),
    (np.array([0.5, 0.5]), r"returns returned 2 inputs, the plant has 1 \['u'\]"),
    (np.ones((1, 1, 1)) * 0.5, None),  # one input, any shape: accepted
    ("0.5", r"returns returned '0.5' \(str\); step\(\) must return an array of the 1 inputs \['u'\]"),
    ([None], r"returns returned a non-finite input \[nan\] at t = 0"),
])
def test_a_controller_returning_an_unusable_input_fails_clearly(value, match):
    if match is None:
        assert mc.simulate(plants.two_tanks(), Returns(value), base()).status == "ok"
        return
    res = mc.simulate(plants.two_tanks(), Returns(value), base(), on_error="record")
    assert res.outcome.failed_at == 0.0 and res.status.startswith("failed at t = 0: ")
    assert re.search(match, res.status), res.status
    with pytest.raises(mc.SimulationError, match=match):
        mc.simulate(plants.two_tanks(), Returns(value), base())


class LogsAVector(mc.ConstantInput):
    """A controller that logs a vector as one signal."""

    def step(self, obs):
        self.signals = {"estimate": np.array([1.0, 2.0])}
        return np.array([0.5])


def test_a_vector_signal_fails_the_run_naming_the_signal():
    msg = r"Constant logged signal 'estimate' = array\(\[1., 2.\]\); a signal is one number per sample"
    res = mc.simulate(plants.two_tanks(), LogsAVector(), base(), on_error="record")
    assert res.outcome.failed_at == 0.0 and re.search(msg, res.status), res.status
    with pytest.raises(mc.SimulationError, match=msg):
        mc.simulate(plants.two_tanks(), LogsAVector(), base())
