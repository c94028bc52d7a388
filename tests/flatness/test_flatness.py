"""FlatSystem: relative degrees, decoupling matrix, homeostat alpha and flat maps, against
closed-form formulas, finite differences of the plant's right-hand side and simulated trajectories."""

import math

import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi import plants


@pytest.fixture(scope="module")
def cstr():
    return plants.cstr()


@pytest.fixture(scope="module")
def op():
    return plants.cstr_operating_point()


@pytest.fixture(scope="module")
def flat(cstr, op):
    return mc.FlatSystem(cstr, ["c", "h"], guess=op)


def paper_alphas(params, c, T):
    """The paper's printed homeostat coefficients (Sect. 4.1)."""
    p = params
    alpha_c = -2 * p["EoverR"] * p["U"] * p["k0"] * math.exp(-p["EoverR"] / T) * c / (p["Cp"] * p["r"] * p["rho"] * T**2)
    return alpha_c, -1.0 / (math.pi * p["r"] ** 2)


def random_cstr_points(n, seed=0):
    rng = np.random.default_rng(seed)
    x = np.column_stack([rng.uniform(0.2, 1.0, n), rng.uniform(300.0, 360.0, n), rng.uniform(0.3, 1.2, n)])
    u = np.column_stack([rng.uniform(280.0, 320.0, n), rng.uniform(0.05, 0.15, n)])
    return x, u


def test_cstr_relative_degrees_and_pairing(flat):
    assert flat.relative_degrees == {"c": 2, "h": 1}
    assert flat.inputs == ("Tc", "F")
    assert flat.explicit_states == ("c", "h") and flat.solved_states == ("T",)


def test_cstr_alpha_equals_the_papers_formula_at_the_operating_point(cstr, flat, op):
    alpha = flat.homeostat_alpha(op, op)
    alpha_c, alpha_h = paper_alphas(cstr.params, op["c"], op["T"])
    assert alpha["c"] == pytest.approx(alpha_c, rel=1e-10)
    assert alpha["h"] == pytest.approx(alpha_h, rel=1e-10)
    assert alpha["c"] == pytest.approx(-0.02146, rel=1e-3)  # DESIGN §3's value


def test_cstr_alpha_equals_the_papers_formula_at_random_states(cstr, flat):
    x, u = random_cstr_points(50)
    alpha = flat.homeostat_alpha(x, u)
    for k in range(len(x)):
        alpha_c, alpha_h = paper_alphas(cstr.params, x[k, 0], x[k, 1])
        assert alpha["c"][k] == pytest.approx(alpha_c, rel=1e-10)
        assert alpha["h"][k] == pytest.approx(alpha_h, rel=1e-10)


def c_dot(cstr, x, u):
    return cstr.rhs(x, u)[0]


def c_ddot_fd(cstr, x, u, eps=1e-4):
    """c'' = d/dt c'(x) along the flow, by a central difference of rhs evaluations along f(x, u)."""
    f = cstr.rhs(x, u)
    h = eps / np.max(np.abs(f) / (np.abs(x) + 1.0))  # a relative step eps in the fastest state
    return (c_dot(cstr, x + h * f, u) - c_dot(cstr, x - h * f, u)) / (2 * h)


def test_decoupling_matrix_agrees_with_finite_differences_of_the_plant(cstr, flat):
    x, u = random_cstr_points(5, seed=3)
    for xk, uk in zip(x, u):
        D = flat.decoupling_matrix(xk, uk)
        fd = np.zeros((2, 2))
        for j, du in enumerate((1e-2, 1e-5)):  # Tc in K, F in m^3/min
            up, um = uk.copy(), uk.copy()
            up[j] += du
            um[j] -= du
            fd[0, j] = (c_ddot_fd(cstr, xk, up) - c_ddot_fd(cstr, xk, um)) / (2 * du)
            fd[1, j] = (cstr.rhs(xk, up)[2] - cstr.rhs(xk, um)[2]) / (2 * du)
        np.testing.assert_allclose(D, fd, rtol=1e-5, atol=1e-9)
        assert D[1, 0] == 0.0  # dh/dt does not depend on Tc


def test_output_derivatives_agree_with_a_simulated_trajectory(cstr, flat, op):
    # Under a constant input, c(t) and h(t) from CVODES; five-point differences at t = 2 h.
    x0 = np.array([0.85, 326.0, 0.7])
    u = np.array([302.0, 0.095])
    h = 1e-2
    xs = [x0]
    for _ in range(4):
        xs.append(cstr.integrate(xs[-1], u, h, method="cvodes"))
    c = np.array(xs)[:, 0]
    d = flat.output_derivatives(xs[2], u)
    c_dot = (c[0] - 8 * c[1] + 8 * c[3] - c[4]) / (12 * h)
    c_ddot = (-c[0] + 16 * c[1] - 30 * c[2] + 16 * c[3] - c[4]) / (12 * h**2)
    assert d["c"][0] == c[2]
    assert abs(d["c"][2]) > 1e-3  # a trajectory with curvature
    assert d["c"][1] == pytest.approx(c_dot, rel=1e-6)
    assert d["c"][2] == pytest.approx(c_ddot, rel=1e-4)
    assert d["h"][1] == pytest.approx((xs[3][2] - xs[1][2]) / (2 * h), rel=1e-8)


def simulate_under(plant, x0, u_of_t, ts, n):
    """States at t_k and the input applied from t_k (ZOH), from CVODES."""
    xs, us = [plant.state_vector(x0)], []
    for k in range(n):
        uk = np.atleast_1d(u_of_t(k * ts))
        us.append(uk)
        if k < n - 1:
            xs.append(plant.integrate(xs[-1], uk, ts, method="cvodes"))
    return np.array(xs), np.array(us)


def test_cstr_flat_map_round_trip(cstr, flat, op):
    x0 = [op["c"], op["T"], op["h"]]
    xs, us = simulate_under(cstr, x0, lambda t: [300.0 + 3.0 * math.sin(0.4 * t), 0.1 + 0.002 * math.sin(0.25 * t)], 0.25, 60)
    assert np.ptp(xs[:, 1]) > 1.0  # the run actually moves the temperature
    derivs = flat.output_derivatives(xs, us)
    states, inputs = flat.states_inputs(derivs, guess=op)
    np.testing.assert_allclose(np.column_stack([states[s] for s in cstr.state_names]), xs, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(np.column_stack([inputs[s] for s in cstr.input_names]), us, rtol=1e-8, atol=1e-10)
    assert flat.last_residual < 1e-10


def test_two_tanks_flat_map_round_trip():
    tanks = plants.two_tanks()
    flat = mc.FlatSystem(tanks, ["h2"])
    assert flat.relative_degrees == {"h2": 2}
    xs, us = simulate_under(tanks, [2.0, 3.0], lambda t: [0.9 + 0.4 * math.sin(0.05 * t)], 1.0, 120)
    derivs = flat.output_derivatives(xs, us)
    states, inputs = flat.states_inputs(derivs, guess={"h1": 2.0})
    np.testing.assert_allclose(np.column_stack([states["h1"], states["h2"]]), xs, rtol=1e-8)
    np.testing.assert_allclose(inputs["u"], us[:, 0], rtol=1e-8)
    # ... and the paper's closed form h1 = ((s2 h2' + k2 sqrt(h2)) / k1)^2.
    p = tanks.params
    h2, dh2 = derivs["h2"][0], derivs["h2"][1]
    np.testing.assert_allclose(states["h1"], ((p["s2"] * dh2 + p["k2"] * np.sqrt(h2)) / p["k1"]) ** 2, rtol=1e-10)


def test_scalar_input_gives_floats(flat, op):
    x, u = flat.states_inputs({"c": [op["c"], 0.0, 0.0], "h": [op["h"], 0.0]})
    assert isinstance(x["T"], float) and isinstance(u["Tc"], float)
    assert x["T"] == pytest.approx(op["T"], rel=1e-12)
    assert u["Tc"] == pytest.approx(300.0, rel=1e-12) and u["F"] == pytest.approx(0.1, rel=1e-12)


def test_two_tanks_alpha_derived_and_user_override():
    tanks = plants.two_tanks()
    p = tanks.params
    derived = mc.FlatSystem(tanks, ["h2"])
    paper = mc.FlatSystem(tanks, ["h2"], alpha={"h2": 1 / tanks.p.s2})
    x, u = {"h1": 2.5, "h2": 3.0}, {"u": 0.8}
    assert derived.homeostat_alpha(x, u)["h2"] == pytest.approx(p["k1"] / (2 * p["s1"] * p["s2"] * math.sqrt(2.5)), rel=1e-12)
    assert paper.homeostat_alpha(x, u)["h2"] == 1.0
    assert paper.homeostat_alpha(x, u, derived=True)["h2"] == derived.homeostat_alpha(x, u)["h2"]
    assert paper.alpha_override == ("h2",)


def test_expression_flat_outputs(cstr, op):
    # The liquid volume instead of the level: same relative degrees, alpha_V = -1.
    volume = math.pi * cstr.p.r**2 * cstr.x.h
    flat = mc.FlatSystem(cstr, {"c": "c", "V": volume}, guess=op)
    assert flat.relative_degrees == {"c": 2, "V": 1}
    assert flat.homeostat_alpha(op, op)["V"] == pytest.approx(-1.0, rel=1e-14)
    V = math.pi * cstr.params["r"] ** 2 * op["h"]
    x, u = flat.states_inputs({"c": [op["c"], 0.0, 0.0], "V": [V, 0.0]})
    assert x["h"] == pytest.approx(op["h"], rel=1e-12) and u["Tc"] == pytest.approx(300.0, rel=1e-10)


def test_user_explicit_inverse_replaces_the_newton_solve(cstr, flat, op):
    def temperature(z, p):
        import casadi as ca
        c, dc = z["c"][0], z["c"][1]
        h = z["h"][0]
        return -p.EoverR / ca.log((p.F0 * (p.c0 - c) / (ca.pi * p.r**2 * h) - dc) / (p.k0 * c))

    explicit = mc.FlatSystem(cstr, ["c", "h"], explicit={"T": temperature})
    assert explicit.solved_states == () and "T" in explicit.explicit_states
    derivs = {"c": [0.85, 0.01, -0.002], "h": [0.7, 0.01]}
    a = explicit.states_inputs(derivs)
    b = flat.states_inputs(derivs, guess=op)
    for name in ("c", "T", "h"):
        assert a[0][name] == pytest.approx(b[0][name], rel=1e-12)
    for name in ("Tc", "F"):
        assert a[1][name] == pytest.approx(b[1][name], rel=1e-10)


def test_tangent_linear_system_is_the_plants_jacobian(cstr, flat, op):
    x, u = random_cstr_points(3, seed=7)
    A, B = flat.tangent_linear_system(x, u)
    for k in range(3):
        Ak, Bk = cstr.jacobians(x[k], u[k])
        np.testing.assert_array_equal(A[k], Ak)
        np.testing.assert_array_equal(B[k], Bk)


# ---------------------------------------------------------------------- bad input
def test_non_flat_output_names_the_unrecoverable_state():
    with pytest.raises(mc.flatness.FlatnessError, match=r"\['h1'\] are not flat outputs.*\['h2'\]"):
        mc.FlatSystem(plants.two_tanks(), ["h1"])


def test_cstr_non_flat_pair(cstr):
    with pytest.raises(mc.flatness.FlatnessError, match=r"\['T', 'h'\] are not flat outputs.*\['c'\]"):
        mc.FlatSystem(cstr, ["T", "h"])


@pytest.mark.parametrize("outputs", [["c"], ["c", "h", "T"]])
def test_number_of_flat_outputs_must_equal_number_of_inputs(cstr, outputs):
    with pytest.raises(mc.flatness.FlatnessError, match=rf"2 input\(s\).*{len(outputs)} flat output"):
        mc.FlatSystem(cstr, outputs)


def test_output_that_is_neither_a_state_nor_an_expression_of_the_states(cstr):
    tanks = plants.two_tanks()
    with pytest.raises(mc.flatness.FlatnessError, match="'u' is an input, not a state"):
        mc.FlatSystem(tanks, ["u"])
    with pytest.raises(mc.flatness.FlatnessError, match="'level' is an unknown name"):
        mc.FlatSystem(tanks, ["level"])
    with pytest.raises(mc.flatness.FlatnessError, match="not one of the state or parameter symbols"):
        mc.FlatSystem(tanks, [cstr.x.c])  # a symbol of another plant
    with pytest.raises(mc.flatness.FlatnessError, match="depends on the inputs"):
        mc.FlatSystem(cstr, ["c", cstr.x.h + cstr.u.F])
    with pytest.raises(mc.flatness.FlatnessError, match="neither a state name nor"):
        mc.FlatSystem(tanks, [np.array([1.0])])
    with pytest.raises(mc.flatness.FlatnessError, match="constant"):
        mc.FlatSystem(tanks, [2.0])


def test_singular_decoupling_matrix(cstr):
    with pytest.raises(mc.flatness.FlatnessError, match=r"decoupling matrix.*singular.*driven by \['F'\]"):
        mc.FlatSystem(cstr, ["h", cstr.x.h + cstr.x.c])


def test_output_no_input_reaches():
    drift = mc.Plant("drift", ["a", "b"], ["u"], {}, lambda x, u, p: {"a": -x.a, "b": u.u})
    with pytest.raises(mc.flatness.FlatnessError, match="'a': no input appears"):
        mc.FlatSystem(drift, ["a"])


def test_newton_failure_is_a_clear_error(cstr, op):
    no_guess = mc.FlatSystem(cstr, ["c", "h"])  # default guess T = 1 K: Newton cannot converge
    with pytest.raises(mc.flatness.FlatnessError, match=r"failed at point 0.*\['T'\] needs a better guess"):
        no_guess.states_inputs({"c": [op["c"], 0.0, 0.0], "h": [op["h"], 0.0]})


def test_missing_or_short_derivatives(flat, op):
    with pytest.raises(mc.flatness.FlatnessError, match="relative degree 2.*needs 3 values"):
        flat.states_inputs({"c": [op["c"], 0.0], "h": [op["h"], 0.0]})
    with pytest.raises(mc.flatness.FlatnessError, match="no derivatives given for flat output 'h'"):
        flat.states_inputs({"c": [op["c"], 0.0, 0.0]})


def test_pairing_is_found_when_outputs_are_listed_in_another_order(cstr, op):
    flat = mc.FlatSystem(cstr, ["h", "c"], guess=op)
    assert flat.inputs == ("F", "Tc")
    alpha = flat.homeostat_alpha(op, op)
    assert alpha["h"] == pytest.approx(-1 / (math.pi * cstr.params["r"] ** 2), rel=1e-12)
    with pytest.raises(mc.flatness.FlatnessError, match="paired with input 'Tc'"):
        mc.FlatSystem(cstr, ["h", "c"], inputs=["Tc", "F"])
