"""The quadruple-tank benchmarks against Johansson (IEEE TCST 8(3), 2000), Tables I and II.

Table II, P- / P+: levels ``h1..h4 = 12.4, 12.7, 1.8, 1.4 / 12.6, 13.0, 4.8, 4.9 cm`` at
``v = 3.00 / 3.15 V``; time constants ``T = 62, 90, 23, 30 / 63, 91, 39, 56 s`` (Eq. (2));
``lambda_11 = gamma1 gamma2 / (gamma1 + gamma2 - 1) = 1.4 / -0.64``; the transmission zeros are
both in the left half-plane for P-, one in the right half-plane for P+ (Section III). The table's
levels are measurements: the model's steady state at its voltages is within 0.2 cm of them.
The linearization is checked with python-control, independently of the package's own analysis.
"""

import math

import control
import numpy as np
import pytest

from mfpc_casadi.benchmarks import cases
from mfpc_casadi.benchmarks.cases.quadruple_tank import G, SETTINGS

BENCHES = {"minimum_phase": "quadruple_tank_mp", "non_minimum_phase": "quadruple_tank_nmp"}
TABLE_II_LEVELS = {"minimum_phase": [12.4, 12.7, 1.8, 1.4], "non_minimum_phase": [12.6, 13.0, 4.8, 4.9]}
TABLE_II_T = {"minimum_phase": [62, 90, 23, 30], "non_minimum_phase": [63, 91, 39, 56]}
TABLE_II_LAMBDA = {"minimum_phase": 1.4, "non_minimum_phase": -0.64}
AREA = [28.0, 32.0, 28.0, 32.0]  # Table I, cm^2
OUTLET = [0.071, 0.057, 0.071, 0.057]  # Table I, cm^2


def linear(setting):
    bench = cases.get(BENCHES[setting])
    op = bench.operating_point
    lin = bench.plant().linearize(op, op)
    return op, control.ss(lin.A, lin.B, lin.C, lin.D)


@pytest.mark.parametrize("setting", sorted(SETTINGS))
def test_the_operating_point_is_the_steady_state_near_table_ii(setting):
    bench = cases.get(BENCHES[setting])
    v1, v2 = SETTINGS[setting]["v"]
    found = bench.plant().steady_state(u={"v1": v1, "v2": v2}, guess={f"h{i}": 5.0 for i in range(1, 5)})
    for k, v in bench.operating_point.items():
        assert found[k] == pytest.approx(v, rel=1e-8)
    # each tank's outflow a_i sqrt(2 g h_i) balances its inflow (Eq. (1) at rest), by hand
    s = SETTINGS[setting]
    q3, q4 = (1 - s["gamma2"]) * s["k2"] * v2, (1 - s["gamma1"]) * s["k1"] * v1
    inflow = [s["gamma1"] * s["k1"] * v1 + q3, s["gamma2"] * s["k2"] * v2 + q4, q3, q4]
    for i in range(4):
        assert OUTLET[i] * math.sqrt(2 * G * found[f"h{i + 1}"]) == pytest.approx(inflow[i], rel=1e-8)
        # Table II's measured levels: within 0.2 cm (the largest gap, P- h3: 1.63 against 1.8)
        assert abs(found[f"h{i + 1}"] - TABLE_II_LEVELS[setting][i]) < 0.2


@pytest.mark.parametrize("setting", sorted(SETTINGS))
def test_the_poles_are_eq_2_time_constants_near_table_ii(setting):
    op, sys = linear(setting)
    hand = [AREA[i] / OUTLET[i] * math.sqrt(2 * op[f"h{i + 1}"] / G) for i in range(4)]  # Eq. (2)
    found = sorted(-1.0 / control.poles(sys).real)
    np.testing.assert_allclose(found, sorted(hand), rtol=1e-9)
    # Table II's T (whole seconds, from the measured levels): within 2 % (T2: 90.6 / 92.0 against 90 / 91)
    np.testing.assert_allclose(hand, TABLE_II_T[setting], rtol=0.02)


@pytest.mark.parametrize("setting", sorted(SETTINGS))
def test_the_relative_gain_is_table_ii_lambda(setting):
    _, sys = linear(setting)
    K = control.dcgain(sys)
    lam = K[0, 0] * K[1, 1] / (K[0, 0] * K[1, 1] - K[0, 1] * K[1, 0])
    g1, g2 = SETTINGS[setting]["gamma1"], SETTINGS[setting]["gamma2"]
    assert lam == pytest.approx(g1 * g2 / (g1 + g2 - 1), rel=1e-9)
    assert lam == pytest.approx(TABLE_II_LAMBDA[setting], abs=0.005 if setting == "non_minimum_phase" else 0.05)


@pytest.mark.parametrize("setting", sorted(SETTINGS))
def test_the_zeros_solve_the_hand_equation_and_sit_where_section_iii_says(setting):
    op, sys = linear(setting)
    zeros = np.sort(control.zeros(sys).real)
    g1, g2 = SETTINGS[setting]["gamma1"], SETTINGS[setting]["gamma2"]
    t3, t4 = (AREA[i] / OUTLET[i] * math.sqrt(2 * op[f"h{i + 1}"] / G) for i in (2, 3))
    eta = (1 - g1) * (1 - g2) / (g1 * g2)
    # det G(s) = 0  <=>  (1 + s T3)(1 + s T4) = eta
    np.testing.assert_allclose(zeros, np.sort(np.roots([t3 * t4, t3 + t4, 1 - eta]).real), rtol=1e-8)
    rhp = int(np.sum(zeros > 0))
    assert rhp == (0 if setting == "minimum_phase" else 1)


@pytest.mark.parametrize("setting", sorted(SETTINGS))
def test_the_loops_pair_on_relative_gains_above_one_half(setting):
    bench = cases.get(BENCHES[setting])
    _, sys = linear(setting)
    K = control.dcgain(sys)
    rga = K * np.linalg.inv(K).T  # Bristol's relative gain array
    outputs, inputs = ["h1", "h2"], ["v1", "v2"]
    for y, u in bench.loops:
        assert rga[outputs.index(y), inputs.index(u)] > 0.5
