"""The CSTR benchmark against Pannocchia & Rawlings (2003) / Rawlings, Mayne & Diehl, Example 1.11:
at ``Tc = 300 K``, ``F = 0.1 m^3/min``, ``h = 0.659 m`` the steady state is ``c = 0.878 kmol/m^3``,
``T = 324.5 K``; the level integrates (a pole at 0) and the reactor modes are stable there.
"""

import numpy as np
import pytest

from mfpc_casadi.benchmarks import cases


@pytest.fixture(scope="module")
def bench():
    return cases.get("cstr")


def test_the_operating_point_is_the_published_steady_state(bench):
    op = bench.operating_point
    assert op["c"] == pytest.approx(0.878, abs=5e-4)
    assert op["T"] == pytest.approx(324.5, abs=0.05)
    assert op["h"] == pytest.approx(0.659, abs=1e-9)
    assert (op["Tc"], op["F"]) == (300.0, 0.1)


def test_the_level_integrates_and_the_reactor_is_stable(bench):
    op = bench.operating_point
    plant = bench.plant()
    A = plant.linearize(op, op).A
    poles = np.linalg.eigvals(A)
    assert np.sum(np.abs(poles) < 1e-9) == 1
    assert np.all(poles.real[np.abs(poles) >= 1e-9] < 0)
