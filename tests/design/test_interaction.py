"""The interaction figures (relative gains, Niederlinski index, zeros, pairing) against hand
formulas on the quadruple tank and against python-control on random stable systems."""

import warnings

import control
import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi.benchmarks.cases.quadruple_tank import SETTINGS, operating_point, quadruple_tank, time_constants

DIAGONAL = [("h1", "v1"), ("h2", "v2")]


def hand_gain(setting, point, s=0.0):
    """Johansson's Eq. (3), G(s), with each cross term's own pump: g_12 = (1 - gamma2) T1 k2 / A1
    (the paper writes c1 = T1 k1 / A1 there; its k1 and k2 are close)."""
    p = SETTINGS[setting]
    t1, t2, t3, t4 = time_constants(point)
    k1, k2, g1, g2 = p["k1"], p["k2"], p["gamma1"], p["gamma2"]
    return np.array([[g1 * t1 * k1 / 28.0 / (1 + s * t1), (1 - g2) * t1 * k2 / 28.0 / ((1 + s * t3) * (1 + s * t1))],
                     [(1 - g1) * t2 * k1 / 32.0 / ((1 + s * t4) * (1 + s * t2)), g2 * t2 * k2 / 32.0 / (1 + s * t2)]])


@pytest.mark.parametrize("setting", sorted(SETTINGS))
def test_quadruple_tank_against_hand_formulas(setting):
    point = operating_point(setting)
    found = mc.interaction(quadruple_tank(setting), point, DIAGONAL)
    g1, g2 = SETTINGS[setting]["gamma1"], SETTINGS[setting]["gamma2"]
    np.testing.assert_allclose(found.gain, hand_gain(setting, point), rtol=1e-9)
    lam = g1 * g2 / (g1 + g2 - 1)  # Johansson's lambda_11
    np.testing.assert_allclose(found.rga, [[lam, 1 - lam], [1 - lam, lam]], rtol=1e-9)
    eta = (1 - g1) * (1 - g2) / (g1 * g2)
    assert found.niederlinski == pytest.approx(1 - eta, rel=1e-9)
    # zeros: det G(s) = 0  <=>  (1 + s T3)(1 + s T4) = eta
    t3, t4 = time_constants(point)[2:]
    hand = np.sort(np.roots([t3 * t4, t3 + t4, 1 - eta]).real)
    np.testing.assert_allclose(np.sort(found.zeros.real), hand, rtol=1e-9)
    assert np.all(found.zeros.imag == 0)
    for omega in (0.003, 0.02, 0.5):
        g = hand_gain(setting, point, 1j * omega)
        lam_w = 1 / (1 - g[0, 1] * g[1, 0] / (g[0, 0] * g[1, 1]))
        np.testing.assert_allclose(found.rga_at(omega), [[lam_w, 1 - lam_w], [1 - lam_w, lam_w]], rtol=1e-9)


def test_non_minimum_phase_setting_is_flagged_and_the_crossed_pairing_suggested():
    found = mc.interaction(quadruple_tank(), operating_point(), DIAGONAL)
    assert found.relative_gains == pytest.approx([-0.6357, -0.6357], abs=1e-4)
    assert found.niederlinski == pytest.approx(-1.573, abs=1e-3)
    assert found.rhp_zeros.size == 1 and found.rhp_zeros[0].real == pytest.approx(0.01276, abs=1e-5)
    assert found.pairing_suggestion == (("h1", "v2"), ("h2", "v1"))
    assert found.problems == ["lambda(h1<-v1) = -0.636 <= 0", "lambda(h2<-v2) = -0.636 <= 0",
                              "Niederlinski index -1.57 < 0"]
    table = found.table()
    assert "lambda = -0.6357" in table and "right half-plane zeros: 0.01276" in table
    assert "suggested pairing: h1<-v2, h2<-v1" in table
    crossed = mc.interaction(quadruple_tank(), operating_point(), found.pairing_suggestion)
    assert crossed.relative_gains == pytest.approx(1 - found.relative_gains, rel=1e-12)
    assert crossed.niederlinski == pytest.approx(1 / crossed.rga[0, 0], rel=1e-12) and not crossed.problems
    ok = mc.interaction(quadruple_tank("minimum_phase"), operating_point("minimum_phase"), DIAGONAL)
    assert ok.rhp_zeros.size == 0 and ok.pairing_suggestion == tuple(DIAGONAL) and not ok.problems


def linear_plant(a, b, outputs):
    n, m = b.shape
    states, inputs = [f"x{i}" for i in range(n)], [f"u{j}" for j in range(m)]
    return mc.Plant(name="linear", states=states, inputs=inputs, params={},
                    ode=lambda x, u, p: [sum(a[i, k] * x[states[k]] for k in range(n))
                                         + sum(b[i, j] * u[inputs[j]] for j in range(m)) for i in range(n)],
                    outputs=[states[i] for i in outputs])


@pytest.mark.parametrize("seed", range(6))
def test_random_stable_systems_against_python_control(seed):
    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(3, 7)), int(rng.integers(2, 4))
    sys = control.rss(n, 1, m, strictly_proper=True)  # a random stable A and B
    a, b = np.asarray(sys.A), rng.normal(size=(n, m))
    outputs = sorted(rng.choice(n, size=m, replace=False).tolist())
    plant = linear_plant(a, b, outputs)
    point = {**{s: 0.0 for s in plant.state_names}, **{u: 0.0 for u in plant.input_names}}
    loops = list(zip([plant.state_names[i] for i in outputs], plant.input_names))
    found = mc.interaction(plant, point, loops)
    ref = control.ss(a, b, np.eye(n)[outputs], np.zeros((m, m)))
    g = control.dcgain(ref)
    np.testing.assert_allclose(found.gain, g, rtol=1e-9, atol=1e-12 * np.abs(g).max())
    np.testing.assert_allclose(found.rga, g * np.linalg.inv(g).T, rtol=1e-9, atol=1e-9)
    assert found.niederlinski == pytest.approx(np.linalg.det(g) / np.prod(np.diag(g)), rel=1e-9)
    gw = ref(0.7j)  # python-control's own frequency response
    np.testing.assert_allclose(found.rga_at(0.7), gw * np.linalg.inv(gw).T, rtol=1e-9, atol=1e-9)
    # every zero makes the Rosenbrock matrix singular, and as many as python-control finds
    rosen = lambda z: np.block([[a - z * np.eye(n), b], [np.eye(n)[outputs], np.zeros((m, m))]])
    for z in found.zeros:
        sv = np.linalg.svd(rosen(z), compute_uv=False)
        assert sv[-1] <= 1e-9 * sv[0]
    assert len(found.zeros) == len(control.zeros(ref))
    assert np.sum(found.rga, axis=0) == pytest.approx(np.ones(m), abs=1e-9)


def test_integrating_plant_uses_the_limit_at_zero_frequency():
    # x0' = u0 + u1 (integrates), x1' = -x1 + u0 - 2 u1: G(s) = [[1/s, 1/s], [1/(s+1), -2/(s+1)]],
    # the RGA of [[1, 1], [1, -2]] (rows scaled by s and s + 1): lambda_11 = -2 / (-2 - 1) = 2/3
    plant = linear_plant(np.array([[0.0, 0.0], [0.0, -1.0]]), np.array([[1.0, 1.0], [1.0, -2.0]]), [0, 1])
    found = mc.interaction(plant, {"x0": 0, "x1": 0, "u0": 0, "u1": 0}, [("x0", "u0"), ("x1", "u1")])
    assert found.gain is None and 0 < found.frequency < 1e-5
    np.testing.assert_allclose(found.rga, [[2 / 3, 1 / 3], [1 / 3, 2 / 3]], rtol=1e-5)
    assert found.niederlinski == pytest.approx(1.5, rel=1e-5)
    assert "integrating plant" in found.table()


def test_errors_name_the_problem():
    plant = linear_plant(-np.eye(2), np.array([[1.0, 2.0], [2.0, 4.0]]), [0, 1])
    point = {"x0": 0, "x1": 0, "u0": 0, "u1": 0}
    with pytest.raises(mc.design.InteractionError, match="singular"):
        mc.interaction(plant, point, [("x0", "u0"), ("x1", "u1")])
    with pytest.raises(mc.design.InteractionError, match="more than one loop"):
        mc.interaction(plant, point, [("x0", "u0"), ("x1", "u0")])
    with pytest.raises(mc.design.InteractionError, match="omega"):
        mc.interaction(quadruple_tank(), operating_point(), DIAGONAL).rga_at(-1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        mc.interaction(quadruple_tank(), operating_point(), DIAGONAL)  # a steady point: no warning
