"""The two-tank benchmark against the paper's Appendix B (Join, Delaleau & Fliess 2025).

At a steady state the outflows equal the inflow: ``u = k1 sqrt(h1) = k2 sqrt(h2)``, so at
``h2 = 3 m``: ``u = 0.5 sqrt(3) = 0.866 m^3/s`` and ``h1 = (k2/k1)^2 h2 = 2.083 m``. Linearized,
``dh_i'/dt = -k_i / (2 s_i sqrt(h_i)) dh_i + ...``: two real poles ``-k1/(2 sqrt h1)`` and
``-k2/(2 sqrt h2)``, and a static gain ``dh2/du = 2 sqrt(h2) / k2``.
"""

import math

import numpy as np
import pytest

from mfpc_casadi.benchmarks import cases


@pytest.fixture(scope="module")
def bench():
    return cases.get("two_tanks")


def test_the_operating_point_is_the_published_steady_state(bench):
    op = bench.plant().steady_state(fix={"h2": 3.0}, guess={"h1": 2.0, "u": 1.0})
    assert op["u"] == pytest.approx(0.5 * math.sqrt(3.0), rel=1e-9)
    assert op["h1"] == pytest.approx((0.5 / 0.6) ** 2 * 3.0, rel=1e-9)
    for k, v in bench.operating_point.items():
        assert op[k] == pytest.approx(v, rel=1e-9)


def test_the_linearization_has_the_hand_poles_and_gain(bench):
    op = bench.operating_point
    sys = bench.plant().linearize(op, op)
    A, B, C = sys.A, sys.B, sys.C
    poles = sorted(np.linalg.eigvals(A).real)
    assert poles == pytest.approx(sorted([-0.6 / (2 * math.sqrt(op["h1"])), -0.5 / (2 * math.sqrt(op["h2"]))]),
                                  rel=1e-9)
    gain = float(-(C @ np.linalg.solve(A, B))[0, 0])
    assert gain == pytest.approx(2 * math.sqrt(3.0) / 0.5, rel=1e-9)
