"""The unstable-CSTR benchmark against Uppal, Ray & Poore (1974) / Bequette (2003).

With ``Da = 0.072``, ``gamma = 20``, ``B = 8``, ``beta = 0.3`` and ``u = 0`` the reactor has three
steady states, ``(x1, x2) = (0.1440, 0.8860)``, ``(0.4472, 2.7517)``, ``(0.7646, 4.7050)``
(Bequette's CSTR module; recalled, checked here by hand): combining the balances,
``x1 = (1 + beta) x2 / B``, so ``x2`` solves one scalar equation, bracketed and solved with
scipy's brentq independently of the plant. The middle one is a saddle, the others are stable.
"""

import math

import control
import numpy as np
import pytest
from scipy.optimize import brentq

from mfpc_casadi.benchmarks import cases
from mfpc_casadi.flatness import FlatnessError, FlatSystem

DA, GAMMA, B, BETA = 0.072, 20.0, 8.0, 0.3
#: Bequette (2003), the CSTR module: the three steady states at u = 0, to 4 digits.
PUBLISHED = [(0.1440, 0.8860), (0.4472, 2.7517), (0.7646, 4.7050)]


def _residual(x2):
    x1 = (1 + BETA) * x2 / B
    return -x1 + DA * (1 - x1) * math.exp(x2 / (1 + x2 / GAMMA))


@pytest.fixture(scope="module")
def bench():
    return cases.get("unstable_cstr")


def _roots():
    grid = np.linspace(0.0, B / (1 + BETA), 2001)   # x1 <= 1
    values = [_residual(x) for x in grid]
    return [brentq(_residual, a, b) for a, b, fa, fb in zip(grid, grid[1:], values, values[1:]) if fa * fb < 0]


def test_three_steady_states_by_hand_and_by_the_plant(bench):
    roots = _roots()
    assert len(roots) == 3
    plant = bench.plant()
    for (x1, x2), root in zip(PUBLISHED, roots):
        assert root == pytest.approx(x2, abs=5e-5)
        assert (1 + BETA) * root / B == pytest.approx(x1, abs=5e-5)
        ss = plant.steady_state(u={"u": 0.0}, guess={"x1": x1, "x2": x2})
        assert (ss["x1"], ss["x2"]) == pytest.approx(((1 + BETA) * root / B, root), abs=1e-8)
    op = bench.operating_point
    assert (op["x1"], op["x2"], op["u"]) == pytest.approx(((1 + BETA) * roots[1] / B, roots[1], 0.0), abs=1e-8)


def _hand_jacobian(x1, x2):
    """d(x1', x2')/d(x1, x2) of the module's equations, by hand."""
    e = math.exp(x2 / (1 + x2 / GAMMA))
    dr_dx1 = -DA * e
    dr_dx2 = DA * (1 - x1) * e / (1 + x2 / GAMMA) ** 2
    return np.array([[-1 + dr_dx1, dr_dx2], [B * dr_dx1, -1 + B * dr_dx2 - BETA]])


def test_the_middle_state_is_a_saddle_the_others_are_stable(bench):
    plant = bench.plant()
    for k, root in enumerate(_roots()):
        point = {"x1": (1 + BETA) * root / B, "x2": root, "u": 0.0}
        lin = plant.linearize(point, point)
        np.testing.assert_allclose(lin.A, _hand_jacobian(point["x1"], root), rtol=1e-9)
        poles = control.poles(control.ss(lin.A, lin.B, lin.C, 0.0))
        assert (np.sum(poles.real > 0) == 1) == (k == 1)
        assert np.all(poles.real < 0) == (k != 1)


def test_the_static_gain_at_the_middle_state_is_negative(bench):
    op = bench.operating_point
    lin = bench.plant().linearize(op, op)
    gain = control.dcgain(control.ss(lin.A, lin.B, lin.C, 0.0))
    # by hand: -C A^-1 B with B = (0, beta)
    A = _hand_jacobian(op["x1"], op["x2"])
    assert gain == pytest.approx(-BETA * A[0, 0] / np.linalg.det(A), rel=1e-9)
    assert gain < 0 < lin.B[1, 0]


def test_the_temperature_is_not_a_flat_output_the_conversion_is(bench):
    assert bench.flat_outputs is None and bench.not_flat
    with pytest.raises(FlatnessError, match="do not determine"):
        FlatSystem(bench.plant(), ["x2"])
    assert FlatSystem(bench.plant(), ["x1"]).relative_degrees == {"x1": 2}
