"""FlatSystem decides relative degrees from whether d y^(k)/d u is identically zero, not from the
expression graph mentioning u, and rejects a decoupling matrix singular at every generic point
at construction."""

import casadi as ca
import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi import plants

CHEMOSTAT_PARAMS = {"mu_max": 0.5, "K_s": 0.2, "Y": 0.4, "S_in": 10.0}


def chemostat():
    """Biomass X grows on substrate S; the dilution rate D is the input (Monod growth, yield Y)."""

    def mu(S, p):
        return p.mu_max * S / (p.K_s + S)

    return mc.Plant(
        name="chemostat", states=["X", "S"], inputs=["D"], params=CHEMOSTAT_PARAMS,
        ode=lambda x, u, p: {"X": mu(x.S, p) * x.X - u.D * x.X,
                             "S": -mu(x.S, p) * x.X / p.Y + u.D * (p.S_in - x.S)},
        bounds={"X": (0.0, 20.0), "S": (0.0, 5.0), "D": (0.0, 1.0)},
    )


def random_points(n, seed=0):
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(0.5, 15.0, n), rng.uniform(0.1, 4.5, n)]), rng.uniform(0.05, 0.95, (n, 1))


def flat_output_candidates(plant):
    X, S, S_in, Y = plant.x.X, plant.x.S, plant.p.S_in, plant.p.Y
    # d/dt [X / (S_in - S)]: the D terms are -D X / (S_in - S) and + X D (S_in - S) / (S_in - S)^2,
    # which cancel for any yield Y (CasADi's Jacobian folds this one to a structural 0); with the
    # constant factor 1/Y the same cancellation stays in the expression graph as a - a.
    return {"ratio": X / (S_in - S), "ratio_over_Y": X / (Y * (S_in - S))}


@pytest.mark.parametrize("which", ["ratio", "ratio_over_Y"])
def test_the_input_cancels_in_the_first_derivative(which):
    plant = chemostat()
    z = flat_output_candidates(plant)[which]
    dz = ca.jtimes(z, plant.x_sym, plant.xdot_sym)
    assert ca.depends_on(dz, plant.u_sym)  # the graph mentions D ...
    J = ca.Function("J", [plant.x_sym, plant.u_sym, plant.p_sym], [ca.jacobian(dz, plant.u_sym)])
    x, u = random_points(20)
    p = plant.param_vector()
    for xk, uk in zip(x, u):
        # ... but d z'/d D is 0 (relative to the terms that cancel, |dz/dX| X + |dz/dS| (S_in - S))
        scale = 2 * xk[0] / (CHEMOSTAT_PARAMS["S_in"] - xk[1])
        assert abs(float(J(xk, uk, p))) <= 1e-14 * scale


@pytest.mark.parametrize("which", ["ratio", "ratio_over_Y"])
def test_chemostat_ratio_output_has_relative_degree_2(which):
    plant = chemostat()
    z = flat_output_candidates(plant)[which]
    flat = mc.FlatSystem(plant, {"z": z})
    assert flat.relative_degrees == {"z": 2}
    assert flat.inputs == ("D",)
    x, u = random_points(10, seed=1)
    # the first derivative is a function of the states alone; D enters the second
    first = ca.Function("d1", [plant.x_sym, plant.u_sym, plant.p_sym], [flat.symbolic_derivatives["z"][1]])
    p = plant.param_vector()
    for xk, uk in zip(x, u):
        assert float(first(xk, uk, p)) == pytest.approx(float(first(xk, uk + 0.3, p)), rel=1e-13)
    Y = CHEMOSTAT_PARAMS["Y"] if which == "ratio" else 1.0  # y' = mu(S) y (1 - y / Y) for y = X / (S_in - S)
    derivs = flat.output_derivatives(x, u)
    S_in, K_s, mu_max = (CHEMOSTAT_PARAMS[k] for k in ("S_in", "K_s", "mu_max"))
    y = x[:, 0] / (S_in - x[:, 1]) / (1.0 if which == "ratio" else CHEMOSTAT_PARAMS["Y"])
    mu = mu_max * x[:, 1] / (K_s + x[:, 1])
    np.testing.assert_allclose(derivs["z"][0], y, rtol=1e-14)
    np.testing.assert_allclose(derivs["z"][1], mu * y * (1 - y / Y), rtol=1e-12)
    # D reaches the second derivative: alpha = d z'' / d D is non-zero away from X = Y (S_in - S)
    alpha = flat.homeostat_alpha(x, u)["z"]
    assert np.all(np.abs(alpha) > 1e-6)


def test_chemostat_flat_map_round_trip():
    plant = chemostat()
    flat = mc.FlatSystem(plant, {"z": flat_output_candidates(plant)["ratio"]}, guess={"X": 2.0, "S": 1.0})
    x, u = random_points(5, seed=2)
    for xk, uk in zip(x, u):
        derivs = flat.output_derivatives(xk, uk)
        xs, us = flat.states_inputs(derivs, guess={"X": xk[0] * 1.05, "S": xk[1] * 0.95})
        assert [xs["X"], xs["S"]] == pytest.approx(list(xk), rel=1e-9)
        assert us["D"] == pytest.approx(uk[0], rel=1e-9)


def test_degrees_of_the_papers_plants_are_unchanged():
    cstr, op = plants.cstr(), plants.cstr_operating_point()
    assert mc.FlatSystem(cstr, ["c", "h"]).relative_degrees == {"c": 2, "h": 1}
    assert mc.FlatSystem(cstr, ["c", "h"], guess=op).relative_degrees == {"c": 2, "h": 1}
    assert mc.FlatSystem(plants.two_tanks(), ["h2"]).relative_degrees == {"h2": 2}


def summed_inputs_plant():
    """Two inputs that act only through their sum u1 + u2, on both states."""
    return mc.Plant("summed", ["x1", "x2"], ["u1", "u2"], {"a": 0.5},
                    lambda x, u, p: {"x1": -p.a * x.x1 + u.u1 + u.u2, "x2": x.x1 * (u.u1 + u.u2)})


def test_decoupling_matrix_singular_everywhere_is_an_error_at_construction():
    plant = summed_inputs_plant()
    with pytest.raises(mc.flatness.FlatnessError,
                       match=r"\['x1', 'x2'\].*inputs \['u1', 'u2'\].*singular at every one of the \d+ generic points"):
        mc.FlatSystem(plant, ["x1", "x2"])


def test_a_decoupling_matrix_singular_only_somewhere_is_accepted():
    # D = [[1, 1], [x1, 0]]: singular only on x1 = 0
    plant = mc.Plant("almost", ["x1", "x2"], ["u1", "u2"], {},
                     lambda x, u, p: {"x1": u.u1 + u.u2, "x2": x.x1 * u.u1})
    flat = mc.FlatSystem(plant, ["x1", "x2"])
    assert flat.relative_degrees == {"x1": 1, "x2": 1}


def test_an_input_that_cancels_is_not_in_the_decoupling_structure():
    # y = x1 / (a (c - x2)): y' = u1 / (a (c - x2)), the u2 terms cancel (but stay in the graph)
    plant = mc.Plant("cancel2", ["x1", "x2"], ["u1", "u2"], {"a": 2.0, "c": 10.0},
                     lambda x, u, p: {"x1": u.u1 - x.x1 * u.u2, "x2": u.u2 * (p.c - x.x2)},
                     bounds={"x2": (0.0, 5.0)})
    y = plant.x.x1 / (plant.p.a * (plant.p.c - plant.x.x2))
    assert ca.depends_on(ca.jacobian(ca.jtimes(y, plant.x_sym, plant.xdot_sym), plant.u_sym)[1], plant.x_sym)
    flat = mc.FlatSystem(plant, {"y": y, "x2": "x2"})
    assert flat.inputs == ("u1", "u2") and flat.relative_degrees == {"y": 1, "x2": 1}
    with pytest.raises(mc.flatness.FlatnessError, match=r"'y' is paired with input 'u2', which does not appear.*driven by \['u1'\]"):
        mc.FlatSystem(plant, {"y": y, "x2": "x2"}, inputs=["u2", "u1"])
