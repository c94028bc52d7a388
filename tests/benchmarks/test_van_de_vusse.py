"""The Van de Vusse benchmark against Chen, Kremling & Allgöwer (ECC 1995).

Their operating point: ``cA = 2.14 mol/l``, ``cB = 1.09 mol/l``, ``theta = 114.2 °C``,
``thetaK = 112.9 °C`` at ``F/V = 14.19 1/h``, ``QK = -1113.5 kJ/h``. They print no linearization:
its static gains are checked against finite differences of the steady-state map, its poles
against python-control, and the input multiplicity (the yield of B has a maximum in ``F/V``, so
the gain of ``cB`` w.r.t. ``F/V`` changes sign) by steady states on either side of the maximum. On
the low-``F/V`` branch ``cB <- F/V`` is non-minimum phase (Engell & Klatt 1993, "Nonlinear control
of a non-minimum-phase CSTR"): its right-half-plane zero is checked to be one (the transfer
function vanishes there) and to be gone on the high-``F/V`` branch.
"""

import control
import numpy as np
import pytest

from mfpc_casadi.benchmarks import cases
from mfpc_casadi.benchmarks.cases.van_de_vusse import VAN_DE_VUSSE_INPUTS
from mfpc_casadi.flatness import FlatnessError, FlatSystem

GUESS = {"cA": 2.1, "cB": 1.1, "theta": 114.0, "thetaK": 113.0}


@pytest.fixture(scope="module")
def bench():
    return cases.get("van_de_vusse")


def _steady(plant, **u):
    return plant.steady_state(u={**VAN_DE_VUSSE_INPUTS, **u}, guess=GUESS)


def test_the_operating_point_is_the_published_steady_state(bench):
    op = _steady(bench.plant())
    # Chen et al. (1995), the operating point, printed to 3 and 4 digits
    assert op["cA"] == pytest.approx(2.14, abs=5e-3)
    assert op["cB"] == pytest.approx(1.09, abs=5e-3)
    assert op["theta"] == pytest.approx(114.2, abs=0.05)
    assert op["thetaK"] == pytest.approx(112.9, abs=0.05)
    for k, v in bench.operating_point.items():
        assert op[k] == pytest.approx(v, rel=1e-9)


def _ss(plant, point):
    lin = plant.linearize(point, point)
    return control.ss(lin.A, lin.B, lin.C, np.zeros((lin.C.shape[0], lin.B.shape[1])))


def test_the_linearization_is_stable_and_has_the_steady_state_maps_gains(bench):
    plant, op = bench.plant(), bench.operating_point
    sys = _ss(plant, op)
    poles = control.poles(sys)
    assert np.all(np.abs(poles.imag) < 1e-9) and np.all(poles.real < -1.0)   # four real stable modes (1/h)
    gain = control.dcgain(sys)
    for j, (u, du) in enumerate((("FV", 0.01), ("QK", 1.0))):
        hi, lo = _steady(plant, **{u: op[u] + du}), _steady(plant, **{u: op[u] - du})
        for i, y in enumerate(("cB", "theta")):
            assert gain[i, j] == pytest.approx((hi[y] - lo[y]) / (2 * du), rel=1e-3, abs=1e-9)
    rga = gain * np.linalg.inv(gain).T
    assert rga[0, 0] == pytest.approx(1.0, abs=2e-3)   # the pairing cB <- F/V, theta <- QK


def test_the_gain_of_the_yield_changes_sign_across_its_maximum(bench):
    plant = bench.plant()
    cb = {fv: _steady(plant, FV=fv)["cB"] for fv in (8.0, 10.0, 12.0, 20.0, 24.0, 28.0)}
    assert cb[8.0] < cb[10.0] < cb[12.0] and cb[20.0] > cb[24.0] > cb[28.0]
    gains = [control.dcgain(_ss(plant, _steady(plant, FV=fv)))[0, 0] for fv in (10.0, 20.0)]
    assert gains[0] > 0 > gains[1]
    # a yield below the maximum has two steady states, one on either side (the set-point cB = 1.0)
    both = [plant.steady_state(u={"QK": VAN_DE_VUSSE_INPUTS["QK"]}, fix={"cB": 1.0}, guess={"cA": 2.1, "theta": 114.0, "thetaK": 113.0, "FV": fv})
            for fv in (8.0, 28.0)]
    assert both[0]["FV"] < VAN_DE_VUSSE_INPUTS["FV"] < both[1]["FV"]


def test_cb_and_theta_are_not_flat_outputs(bench):
    assert bench.flat_outputs is None and "singular" in bench.not_flat
    with pytest.raises(FlatnessError, match="singular"):
        FlatSystem(bench.plant(), ["cB", "theta"])


def _siso_zeros(plant, point):
    lin = plant.linearize(point, point)
    return lin, control.zeros(control.ss(lin.A, lin.B[:, :1], lin.C[:1], 0.0))


def test_the_yield_loop_is_non_minimum_phase_on_the_low_dilution_branch(bench):
    plant = bench.plant()
    for fv, rhp in ((VAN_DE_VUSSE_INPUTS["FV"], True), (8.0, True), (20.0, False)):
        lin, zeros = _siso_zeros(plant, _steady(plant, FV=fv))
        assert np.any(zeros.real > 0) == rhp
        for z in zeros.real[zeros.real > 0]:   # G(z) = C (z I - A)^-1 B = 0 at a zero, by numpy
            g = lin.C[:1] @ np.linalg.solve(z * np.eye(4) - lin.A, lin.B[:, :1])
            assert abs(g[0, 0]) < 1e-9 * np.linalg.norm(lin.B[:, 0]) * np.linalg.norm(lin.C[0])
    # at the operating point the instantaneous gain (relative degree 1) is -cB, the static one positive
    op = bench.operating_point
    assert plant.input_gain("cB", "FV", op, op) == (1, pytest.approx(-op["cB"], rel=1e-9))
