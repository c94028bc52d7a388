"""The forced Van der Pol plant (mfpc_casadi.plants.van_der_pol): its ODE, gain, bounds, scenario, limit cycle."""

import math

import matplotlib
import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.engine.oscillation import OscillationWarning, detect_oscillation

matplotlib.use("Agg")


def test_the_ode_is_the_formula_at_random_points():
    rng = np.random.default_rng(0)
    for _ in range(20):
        mu, b = rng.uniform(0.1, 3.0), rng.uniform(-2.0, 2.0)
        x, v, u = rng.uniform(-3.0, 3.0, 3)
        dx = plants.van_der_pol(mu=mu, b=b).rhs({"x": x, "v": v}, {"u": u})
        assert dx == pytest.approx([v, mu * (1 - x**2) * v - x + b * u], rel=1e-14, abs=1e-14)


def test_the_input_enters_the_second_derivative_with_gain_b():
    rng = np.random.default_rng(1)
    for b in (1.0, 0.3, -2.0):
        vdp = plants.van_der_pol(mu=1.5, b=b)
        for x, v, u in rng.uniform(-2.0, 2.0, (5, 3)):
            r, g = vdp.input_gain("x", "u", {"x": x, "v": v}, {"u": u})
            assert r == 2 and g == pytest.approx(b, rel=1e-12)


def test_names_bounds_and_parameters():
    vdp = plants.van_der_pol()
    assert vdp.state_names == ("x", "v") and vdp.input_names == ("u",) and vdp.output_names == ("x",)
    assert vdp.params == {"mu": 1.0, "b": 1.0} == plants.VAN_DER_POL_PARAMS
    lo, hi = vdp.bounds_array("input")
    assert lo.tolist() == [-5.0] and hi.tolist() == [5.0]
    assert np.all(np.isinf(vdp.bounds_array("state")))
    # the engine saturates a request of 8 to the bound
    sc = mc.Scenario(duration=1.0, sample_time=0.1, x0={"x": 0.0, "v": 0.0}, u0={"u": 0.0}, setpoints={"x": 0.0})
    res = mc.simulate(vdp, mc.ConstantInput({"u": 8.0}), sc)
    assert np.all(res.u[:, 0] == 5.0) and res.metrics().inputs["u"].saturation_fraction == 1.0


@pytest.mark.parametrize("kwargs,match", [(dict(c=1.0), "unknown"), (dict(b=0.0), "non-zero"),
                                          (dict(mu=math.nan), "finite")])
def test_bad_parameters_are_named(kwargs, match):
    with pytest.raises(plants.VanDerPolError, match=match):
        plants.van_der_pol(**kwargs)


def test_the_origin_is_unstable_for_positive_mu():
    for mu in (0.5, 3.0):  # complex and real roots
        vdp = plants.van_der_pol(mu=mu)
        eig = np.linalg.eigvals(vdp.linearize({"x": 0.0, "v": 0.0}, {"u": 0.0}).A)
        # s^2 - mu s + 1 = 0
        expected = np.roots([1.0, -mu, 1.0])
        assert np.sort_complex(eig) == pytest.approx(np.sort_complex(expected), abs=1e-12)
        assert np.all(eig.real > 0)


def test_the_scenario():
    sc = plants.van_der_pol_scenario()
    vdp = plants.van_der_pol()
    assert sc.duration == 80.0 and sc.sample_time == 0.01 and sc.n_samples == 8000 and sc.noise_std == 0.0
    assert sc.x0 == {"x": 0.0, "v": 0.0} and sc.u0 == {"u": 0.0}
    sp = sc.setpoint_vector(vdp, [0.0, 19.99, 20.0, 39.99, 40.0, 60.0, 80.0]).ravel().tolist()
    assert sp == [0.0, 0.0, 1.0, 1.0, -1.0, 0.5, 0.5]
    assert sc.true_plant.params == {"mu": 1.0, "b": 1.0}
    noisy = plants.van_der_pol_scenario(duration=10.0, noise_std=0.02, setpoints=((0.0, 0.5),), mu=2.0)
    assert noisy.noise_std == 0.02 and noisy.true_plant.params["mu"] == 2.0 and noisy.n_samples == 1000
    assert noisy.setpoint_vector(vdp, [5.0]).ravel().tolist() == [0.5]


def test_at_rest_at_the_origin_it_stays_there_only_until_pushed():
    sc = plants.van_der_pol_scenario(duration=20.0)
    res = mc.simulate(plants.van_der_pol(), mc.ConstantInput(), sc)
    assert np.all(res.x == 0.0)  # an equilibrium, in exact arithmetic
    # the smallest push grows into the limit cycle: e^(mu t / 2) from 1e-6 reaches 1 by t ~ 28
    pushed = mc.Scenario(duration=60.0, sample_time=0.01, x0={"x": 1e-6, "v": 0.0}, u0={"u": 0.0},
                         setpoints={"x": 0.0})
    with pytest.warns(OscillationWarning):
        grown = mc.simulate(plants.van_der_pol(), mc.ConstantInput(), pushed)
    assert np.max(np.abs(grown.x[grown.t > 40.0, 0])) == pytest.approx(2.0086, abs=0.01)


def test_the_open_loop_limit_cycle_has_amplitude_2_and_is_flagged():
    sc = mc.Scenario(duration=60.0, sample_time=0.01, x0={"x": 0.5, "v": 0.0}, u0={"u": 0.0}, setpoints={"x": 0.0})
    with pytest.warns(OscillationWarning, match="x ends in a sustained oscillation"):
        res = mc.simulate(plants.van_der_pol(), mc.ConstantInput(), sc)
    late = res.t >= 20.0
    osc = detect_oscillation(res.t[late], res.x[late, 0])
    # mu = 1: the limit cycle's amplitude is 2.00862, its period 6.66329 (the classical values)
    assert osc.oscillating and osc.amplitude == pytest.approx(2.00862, abs=2e-3)
    assert osc.period == pytest.approx(6.66329, abs=2e-3)
    m = res.metrics().outputs["x"]
    assert m.oscillating and m.oscillation_amplitude == pytest.approx(2.0086, abs=5e-3)


def test_panels_draw():
    res = mc.simulate(plants.van_der_pol(), mc.ConstantInput(), plants.van_der_pol_scenario(duration=1.0))
    panels = plants.van_der_pol_panels(res)
    assert [p.title for p in panels] == ["u (-)", "y = x", "velocity v"]
    fig = res.plot(panels)
    assert len(fig.axes) == 3
    matplotlib.pyplot.close(fig)
