"""Scenario grids: names, values applied, bad axes."""

import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.comparison.grids import (Axis, disturbance_axis, noise_axis, param_axis, scenario_grid, setpoint_axis,
                                          true_plant_axis)


def test_grid_names_and_values():
    base = plants.two_tanks_scenario(duration=10.0)
    grid = scenario_grid(base, true_plant_axis("nabla", [-0.4, 0.0, 0.4], lambda v: plants.two_tanks(nabla=v)),
                         noise_axis([0.0, 0.2]))
    assert len(grid) == 6 and list(grid)[1] == "nabla=-0.40,noise=0.20"
    sc = grid["nabla=+0.40,noise=0.00"]
    assert sc.name == "nabla=+0.40,noise=0.00" and sc.noise_std == 0.0
    assert sc.true_plant.params["k1"] == pytest.approx(0.6 * 1.4) and sc.true_plant.params["k2"] == pytest.approx(0.5 * 0.6)
    assert base.true_plant.params["k1"] == pytest.approx(0.6 * 1.2)  # the base is untouched


def test_param_disturbance_and_setpoint_axes():
    base = plants.cstr_scenario(duration=5.0)
    model = plants.cstr()
    grid = scenario_grid(base, param_axis("k0", [7.2e10 * 0.8, 7.2e10 * 1.2], model),
                         disturbance_axis("F0_step", [0.07, 0.13]),
                         setpoint_axis({"nominal": dict(base.setpoints), "lower": {**base.setpoints, "c": 0.8}}))
    assert len(grid) == 8
    key = next(k for k in grid if k.startswith("k0=5.76e+10") and "F0_step=+0.13" in k and k.endswith("lower"))
    sc = grid[key]
    assert sc.true_plant.params["k0"] == pytest.approx(5.76e10) and sc.disturbances[0].value == 0.13
    assert sc.setpoint_vector(model, 0.0)[0] == 0.8
    res = mc.simulate(model, mc.ConstantInput(), sc)
    assert res.ok


@pytest.mark.parametrize("make,match", [
    (lambda: Axis("a,b", (1,), lambda s, v: s), "without"),
    (lambda: Axis("a", (), lambda s, v: s), "no values"),
    (lambda: Axis("a", (0.001, 0.002), lambda s, v: s), "distinct labels"),
    (lambda: param_axis("nope", [1.0], plants.cstr()), "not a parameter"),
    (lambda: scenario_grid(plants.cstr_scenario(), noise_axis([0.1]), noise_axis([0.2])), "differ"),
    (lambda: scenario_grid("not a scenario"), "needs a Scenario"),
])
def test_bad_axes_are_clear_errors(make, match):
    with pytest.raises(mc.ScenarioError, match=match):
        make()
