"""The Van der Pol benchmark: its unforced limit cycle and its unstable origin.

Published for ``mu = 1`` (e.g. Urabe, IRE Trans. Circuit Theory 7, 1960): the limit cycle has
period 6.6633 and amplitude 2.0086 in ``x``; here both are measured on the package's plant,
simulated by the engine from ``(2, 0)``: the period between upward zero crossings, the amplitude
as the peak of a parabola through the three samples around the largest ``x``. At the origin the
linearization ``s^2 - mu s + 1`` has the roots ``(mu +- sqrt(mu^2 - 4)) / 2``.
"""

import cmath

import control
import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi.benchmarks import cases
from mfpc_casadi.core.scenario import Scenario


@pytest.fixture(scope="module")
def bench():
    return cases.get("van_der_pol")


def _limit_cycle(plant, duration=60.0, dt=0.005):
    run = Scenario(duration=duration, sample_time=dt, x0={"x": 2.0, "v": 0.0}, u0={"u": 0.0},
                   setpoints={"x": 0.0}, true_plant=plant)
    result = mc.simulate(plant, mc.ConstantInput(), run, oscillation_warning=False)   # the cycle is the point
    t, x = result.t, result.x[:, 0]
    late = t > duration / 2   # the cycle is reached long before (Floquet multiplier about 1e-3 per turn)
    up = np.where(late[1:] & (x[:-1] < 0) & (x[1:] >= 0))[0]
    crossings = t[up] - x[up] * dt / (x[up + 1] - x[up])
    k = np.argmax(np.where(late, x, -np.inf))
    a, b, c = x[k - 1], x[k], x[k + 1]
    peak = b + (a - c) ** 2 / (8 * (2 * b - a - c))   # the vertex of the parabola through the 3 samples
    return np.diff(crossings), peak


def test_the_limit_cycle_has_the_published_period_and_amplitude(bench):
    periods, amplitude = _limit_cycle(bench.plant())
    assert bench.plant().params["mu"] == 1.0
    assert np.all(np.abs(periods - 6.6633) < 5e-5)   # published, 4 decimals
    assert amplitude == pytest.approx(2.0086, abs=5e-5)


@pytest.mark.parametrize("label", ["nominal", "mu -50 %", "mu +50 %"])
def test_the_origin_is_an_unstable_focus(bench, label):
    plant = bench.true_plant(label)
    mu = plant.params["mu"]
    op = bench.operating_point
    lin = plant.linearize(op, op)
    poles = np.sort_complex(control.poles(control.ss(lin.A, lin.B, lin.C, 0.0)))
    hand = np.sort_complex([(mu + s * cmath.sqrt(mu**2 - 4)) / 2 for s in (-1, 1)])
    np.testing.assert_allclose(poles, hand, atol=1e-9)
    assert np.all(poles.real > 0) and np.all(poles.imag != 0)


def test_the_position_is_a_flat_output(bench):
    assert mc.FlatSystem(bench.plant(), bench.flat_outputs).relative_degrees == {"x": 2}
