"""The eight-lag benchmark against Åström & Hägglund's ``P(s) = 1/(s + 1)^8`` (PID'00, 2000).

By hand: the transfer function's denominator is ``sum_k C(8, k) s^k``; the phase ``-8 atan(w)``
is ``-pi`` at ``w_u = tan(pi / 8)``, where ``|P| = (1 + w_u^2)^-4``, so ``K_u = (1 + w_u^2)^4``
and ``T_u = 2 pi / w_u`` (Åström & Hägglund's printed ``K_u``, ``T_u`` were not available to check);
the unit step response is the Erlang-8 distribution function, 63.2 % at its ``1 - 1/e`` quantile
(scipy's ``gammaincinv``), which the engine's simulation at the benchmark's sample time must hit.
"""

import math

import control
import numpy as np
import pytest
from scipy.special import comb, gammaincinv

import mfpc_casadi as mc
from mfpc_casadi.benchmarks import cases
from mfpc_casadi.core.scenario import Scenario


@pytest.fixture(scope="module")
def bench():
    return cases.get("lag_chain")


def _ss(plant, point):
    lin = plant.linearize(point, point)
    return control.ss(lin.A, lin.B, lin.C, 0.0)


def test_the_transfer_function_is_one_over_s_plus_one_to_the_eighth(bench):
    plant, op = bench.plant(), bench.operating_point
    bench.check()
    tf = control.ss2tf(_ss(plant, op))
    num, den = np.ravel(tf.num[0][0]), np.ravel(tf.den[0][0])
    num = num[np.abs(num) > 1e-9 * np.max(np.abs(num))]   # drop the zero leading terms
    np.testing.assert_allclose(den / den[0], [comb(8, k) for k in range(9)], rtol=1e-9)
    assert num[-1] / den[0] == pytest.approx(1.0, rel=1e-9) and len(num) == 1


def test_the_ultimate_gain_and_period_are_the_hand_formula(bench):
    gm, _, wcg, _ = control.margin(_ss(bench.plant(), bench.operating_point))
    w_u = math.tan(math.pi / 8)
    assert wcg == pytest.approx(w_u, rel=1e-6)
    assert gm == pytest.approx((1 + w_u**2) ** 4, rel=1e-6)
    assert (gm, 2 * math.pi / wcg) == pytest.approx((1.884, 15.17), abs=5e-3)   # the module docstring's digits


@pytest.mark.parametrize("label, tau", [("nominal", 1.0), ("tau +20 %", 1.2)])
def test_the_simulated_step_reaches_63_percent_at_the_erlang_quantile(bench, label, tau):
    plant = bench.true_plant(label)
    names = plant.state_names
    step = Scenario(duration=20.0, sample_time=bench.sample_time, x0={s: 0.0 for s in names}, u0={"u": 1.0},
                    setpoints={"x8": 0.0}, true_plant=plant)
    result = mc.simulate(bench.plant(), mc.ConstantInput(), step)
    y = result.y_true[:, 0]
    t63 = float(np.interp(1 - math.exp(-1), y, result.t))   # y rises monotonically
    assert t63 == pytest.approx(tau * gammaincinv(8, 1 - math.exp(-1)), abs=1e-3)


def test_the_chain_is_flat_in_its_output(bench):
    flat = mc.FlatSystem(bench.plant(), bench.flat_outputs)
    assert flat.relative_degrees == {"x8": 8}
