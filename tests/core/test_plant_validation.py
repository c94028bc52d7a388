"""Plant inputs that fail loud: a clear error naming the bad value."""

import math
import warnings

import casadi as ca
import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.core.plant import NonUniqueSteadyStateWarning, NotSteadyStateWarning

NAN = float("nan")
CSTR_U = {"Tc": 300, "F": 0.1}


def tank(ode=None, params=None, bounds=None):
    """One tank ``dh/dt = u - k h`` (or another ``ode``) with its bound on h."""
    return mc.Plant(
        "tank", ["h"], ["u"], {"k": 0.5} if params is None else params,
        ode=ode or (lambda x, u, p: {"h": u.u - p.k * x.h}),
        bounds={"h": (0.0, 10.0)} if bounds is None else bounds,
    )


def pair(ode):
    return mc.Plant("pair", ["a", "b"], ["u"], {"k": 0.5}, ode=ode)


# ------------------------------------------------------------------ item 12: the ODE
@pytest.mark.parametrize("ode", [
    lambda x, u, p: {"h": u.u - math.sqrt(x.h)},          # NaN inside an expression
    lambda x, u, p: {"h": math.exp(-p.k / x.h)},          # a Python float NaN
    lambda x, u, p: {"h": u.u * math.exp(p.k) - x.h},     # math.* on a parameter symbol
])
def test_math_module_on_symbols_is_caught_and_names_the_state(ode):
    with pytest.raises(mc.PlantError, match=r"derivative of state 'h'.*casadi\.exp / numpy\.exp\) instead of math"):
        tank(ode)


def test_math_module_in_one_state_names_that_state():
    with pytest.raises(mc.PlantError, match="state 'b'"):
        pair(lambda x, u, p: {"a": -x.a, "b": x.a - math.sqrt(x.b)})


def test_constant_derivatives_are_still_allowed():
    for ode in (lambda x, u, p: {"a": 1.0, "b": 0}, lambda x, u, p: [ca.SX(0.0), np.float64(2.0)],
                lambda x, u, p: {"a": math.exp(1.0) * x.b, "b": u.u}):
        plant = pair(ode)
        assert np.all(np.isfinite(plant.rhs([1.0, 2.0], [0.5])))
    np.testing.assert_allclose(pair(lambda x, u, p: {"a": 1.0, "b": 0}).rhs([1, 2], [3]), [1.0, 0.0])


def test_constant_infinite_derivative_is_rejected():
    with pytest.raises(mc.PlantError, match="state 'h'.*inf"):
        tank(lambda x, u, p: {"h": float("inf")})


@pytest.mark.parametrize("ode", [
    lambda x, u, p: {"h": u.u - (p.k * x.h if x.h > 0 else 0.0)},
    lambda x, u, p: {"h": u.u - max(x.h, 0.0)},
])
def test_python_if_on_a_symbol_names_the_plant_and_the_fix(ode):
    with pytest.raises(mc.PlantError, match=r"plant 'tank'.*casadi\.if_else.*casadi\.fmax.*Python"):
        tank(ode)


def test_python_int_of_a_symbol_is_a_clear_error():
    with pytest.raises(mc.PlantError, match="plant 'tank'.*Python number"):
        tank(lambda x, u, p: {"h": int(x.h) - u.u})


def test_ode_that_is_not_callable():
    with pytest.raises(mc.PlantError, match="ode must be callable.*str"):
        mc.Plant("tank", ["h"], ["u"], {}, ode="u - h")


@pytest.mark.parametrize("returned,match", [
    (None, "returned None"),
    ("u - h", "returned a str"),
    (3.0, "returned a float"),
])
def test_ode_returning_something_unusable_names_it(returned, match):
    with pytest.raises(mc.PlantError, match=match):
        tank(lambda x, u, p: returned)


def test_ode_returning_a_bad_derivative_names_the_state():
    with pytest.raises(mc.PlantError, match="derivative of state 'b' is a str"):
        pair(lambda x, u, p: {"a": -x.a, "b": "u - b"})
    with pytest.raises(mc.PlantError, match="derivative of state 'a' is None"):
        pair(lambda x, u, p: [None, x.b])
    with pytest.raises(mc.PlantError, match="derivative of state 'b' is a 2x1"):
        pair(lambda x, u, p: {"a": -x.a, "b": ca.vertcat(x.a, x.b)})


def test_ode_returning_a_casadi_vector_of_the_right_length_is_accepted():
    for vec in (lambda x, u, p: ca.vertcat(-x.a, u.u - x.b), lambda x, u, p: ca.horzcat(-x.a, u.u - x.b)):
        np.testing.assert_allclose(pair(vec).rhs([1.0, 2.0], [3.0]), [-1.0, 1.0])


def test_ode_returning_other_sequences_is_still_accepted():
    for ode in (lambda x, u, p: (e for e in (-x.a, u.u - x.b)),             # any iterable, as before
                lambda x, u, p: np.array([-x.a, u.u - x.b], dtype=object),
                lambda x, u, p: {"a": -x.a, "b": u.u - x.b + np.array(0.0)}):
        np.testing.assert_allclose(pair(ode).rhs([1.0, 2.0], [3.0]), [-1.0, 1.0])
    np.testing.assert_allclose(pair(lambda x, u, p: {"a": np.array(2.0), "b": x.a}).rhs([1, 2], [3]), [2.0, 1.0])


def test_ode_using_foreign_symbols_names_the_state():
    other = ca.SX.sym("q")
    with pytest.raises(mc.PlantError, match="state 'b' uses CasADi symbols that are not this plant's"):
        pair(lambda x, u, p: {"a": -x.a, "b": other * x.b})


def test_ode_returning_a_wrong_length_vector_or_a_matrix_is_rejected():
    with pytest.raises(mc.PlantError, match="3 derivatives for 2 states"):
        pair(lambda x, u, p: ca.vertcat(-x.a, -x.b, u.u))
    with pytest.raises(mc.PlantError, match="returned a 2x2 matrix"):
        pair(lambda x, u, p: ca.SX.eye(2) * x.a)


@pytest.mark.parametrize("value", ["0.5", None, True, [0.5]])
def test_non_numeric_parameter_names_the_parameter(value):
    with pytest.raises(mc.PlantError, match=r"parameter 'k' must be a real number, got"):
        tank(params={"k": value})


def test_numeric_parameter_types_are_accepted():
    for value in (1, 0.5, np.float32(0.5), np.int64(2), np.float64(0.25)):
        assert tank(params={"k": value}).params["k"] == float(value)
    with pytest.raises(mc.PlantError, match="parameter 'r'"):
        plants.cstr().with_params(r="0.2149")


def test_nan_bound_names_the_variable_and_inf_is_unbounded():
    with pytest.raises(mc.PlantError, match="bound of 'h'.*nan"):
        tank(bounds={"h": (NAN, 10.0)})
    with pytest.raises(mc.PlantError, match="bound of 'u'"):
        tank(bounds={"u": (0.0, NAN)})
    with pytest.raises(mc.PlantError, match="bound of 'u'.*'1'"):
        tank(bounds={"u": (0.0, "1")})
    with pytest.raises(mc.PlantError, match="'h'.*exceeds"):
        tank(bounds={"h": (2.0, 1.0)})
    plant = tank(bounds={"h": (-math.inf, math.inf), "u": (0.0, float("inf"))})
    assert plant.bounds["u"].upper == math.inf and plant.bounds["h"].lower == -math.inf


@pytest.mark.parametrize("substeps", [2.5, "10", True, 0, -3])
def test_substeps_must_be_a_positive_integer(substeps):
    plant = tank()
    with pytest.raises(mc.PlantError, match=f"substeps must be .*{substeps!r}"):
        plant.stepper(0.1, "rk4", substeps)
    with pytest.raises(mc.PlantError, match="substeps"):
        plant.integrate([1.0], [0.5], 0.1, method="rk4", substeps=substeps)


def test_integer_substeps_still_work():
    plant = tank()
    for n in (1, np.int64(4), 10):
        x = plant.integrate([1.0], [0.5], 0.1, method="rk4", substeps=n)
        assert x[0] == pytest.approx(1.0 + (0.5 - 0.5) * 0.1)


# ------------------------------------------------------------------ item 13: steady_state
def test_existing_steady_states_are_unchanged_and_do_not_warn():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        op = plants.cstr().steady_state(u=CSTR_U, fix={"h": 0.659})
        tanks = plants.two_tanks().steady_state(fix={"h2": 4.0}, guess={"h1": 3.0, "u": 1.0})
        tanks3 = plants.two_tanks().steady_state(fix={"h2": 3.0}, guess={"h1": 2.0, "u": 1.0})
    assert op["c"] == pytest.approx(0.8778251902920889, abs=1e-9)
    assert op["T"] == pytest.approx(324.4966085559445, abs=1e-9)
    assert tanks["h1"] == pytest.approx(2.777777777777778, abs=1e-9) and tanks["u"] == pytest.approx(1.0, abs=1e-9)
    assert tanks3["h1"] == pytest.approx(2.083333333333333, abs=1e-9)
    assert tanks3["u"] == pytest.approx(0.8660254037844386, abs=1e-9)


def test_steady_state_outside_the_bounds_is_not_returned():
    # dh/dt = u - k h = 0 at u = -1 needs h = -2, below the bound h >= 0
    with pytest.raises(mc.PlantError, match=r"'h' = -2 .*lower bound 0"):
        tank().steady_state(u={"u": -1.0})


def test_bounded_search_finds_the_steady_state_inside_the_bounds():
    # two steady states, h = -20 and h = 2: from h = 8 the unbounded search lands on -20,
    # the search bounded by 0 <= h <= 10 on 2
    plant = tank(lambda x, u, p: {"h": ca.tanh(x.h - 2) * (x.h + 20)})
    ss = plant.steady_state(u={"u": 0.0}, guess={"h": 8.0})
    assert ss["h"] == pytest.approx(2.0, abs=1e-9)


def test_guess_and_fixed_values_outside_the_bounds_are_rejected():
    with pytest.raises(mc.PlantError, match=r"guess.*'h' = -1.*bounds \[0, 10\]"):
        tank().steady_state(u={"u": 1.0}, guess={"h": -1.0})
    with pytest.raises(mc.PlantError, match=r"fix.*'h2' = 12.*bounds \[0, 10\]"):
        plants.two_tanks().steady_state(fix={"h2": 12.0})
    with pytest.raises(mc.PlantError, match=r"u.*'F' = -0.1.*bounds \[0, inf\]"):
        plants.cstr().steady_state(u={"Tc": 300, "F": -0.1}, fix={"h": 0.659})


@pytest.mark.parametrize("kwargs,key", [
    ({"u": {"Tc": NAN, "F": 0.1}, "fix": {"h": 0.659}}, "Tc"),
    ({"u": CSTR_U, "fix": {"h": NAN}}, "h"),
    ({"u": CSTR_U, "fix": {"h": 0.659}, "guess": {"c": NAN}}, "c"),
    ({"u": CSTR_U, "fix": {"h": 0.659}, "guess": {"T": "324"}}, "T"),
])
def test_nan_in_fix_u_or_guess_names_the_key(kwargs, key):
    with pytest.raises(mc.PlantError, match=f"'{key}' = .* is not a finite number"):
        plants.cstr().steady_state(**kwargs)


def test_non_unique_steady_state_warns():
    # F = F0: dh/dt = 0 for every level, so every h > 0 has its own (c, T): a family of steady states
    with pytest.warns(NonUniqueSteadyStateWarning, match=r"not unique.*rank 2 < 3.*'h'"):
        ss = plants.cstr().steady_state(u=CSTR_U)
    assert np.max(np.abs(plants.cstr().rhs(ss, ss))) < 1e-9 and ss["h"] > 0
    assert issubclass(NonUniqueSteadyStateWarning, UserWarning)


def test_more_unknowns_than_equations_warns():
    with pytest.warns(NonUniqueSteadyStateWarning, match="rank 1 < 2"):
        tank().steady_state()


# ------------------------------------------------------------------ item 13: linearize
def test_linearize_off_steady_state_warns_unless_drift_is_allowed():
    cstr = plants.cstr()
    x = {"c": 0.9, "T": 330.0, "h": 0.7}
    with pytest.warns(NotSteadyStateWarning, match=r"not a steady state.*dc/dt = -0.103.*allow_drift=True"):
        lin = cstr.linearize(x, CSTR_U)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        same = cstr.linearize(x, CSTR_U, allow_drift=True)
        op = plants.cstr_operating_point()
        cstr.linearize(op, op)
    np.testing.assert_array_equal(lin.A, same.A)
    assert issubclass(NotSteadyStateWarning, UserWarning)


def test_linearize_drift_test_is_scale_aware():
    plant = tank(bounds={})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        plant.linearize({"h": 1e6}, {"u": 0.5e6 + 0.4})     # |f| = 0.4 <= 1e-6 * 1e6
        plant.linearize({"h": 1.0}, {"u": 0.5 + 5e-7})      # |f| = 5e-7 <= 1e-6 * 1
    with pytest.warns(NotSteadyStateWarning):
        plant.linearize({"h": 1.0}, {"u": 0.5 + 5e-6})
    with pytest.warns(NotSteadyStateWarning):
        plant.linearize({"h": 1e6}, {"u": 0.5e6 + 2.0})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        plant.linearize({"h": 1.0}, {"u": 0.5 + 5e-6}, drift_tol=1e-5)


def test_linearize_where_the_jacobian_is_not_finite():
    with pytest.raises(mc.PlantError, match=r"not finite.*d\(dh1/dt\)/dh1 = -inf"):
        plants.two_tanks().linearize({"h1": 0, "h2": 0}, {"u": 0})
    with pytest.raises(mc.PlantError, match="not finite"):
        plants.two_tanks().linearize({"h1": 0, "h2": 0}, {"u": 0}, allow_drift=True)
