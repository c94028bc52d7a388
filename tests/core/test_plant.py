"""Plant: symbolic definition, steady states, linearization, integration, input checks."""

import dataclasses

import control
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import mfpc_casadi as mc
from mfpc_casadi import plants

# ZOH (1 min) model of the CSTR at the exact steady state, computed independently (DESIGN §3).
A_PUBLISHED = np.array([[0.26818, -0.0033816, -0.0072890], [9.6985, 0.32768, -25.436], [0, 0, 1]])
B_PUBLISHED = np.array([[-0.0053654, 0.16545], [1.2964, 97.900], [0, -6.6369]])


def motor():
    return mc.Plant(
        name="dc_motor", states=["i", "w"], inputs=["v"],
        params={"R": 1.0, "L": 0.5, "K": 0.01, "J": 0.01, "b": 0.1},
        ode=lambda x, u, p: {"i": (u.v - p.R * x.i - p.K * x.w) / p.L, "w": (p.K * x.i - p.b * x.w) / p.J},
        outputs=["w"],
    )


def test_cstr_steady_state_matches_published_operating_point():
    ss = plants.cstr().steady_state(u={"Tc": 300, "F": 0.1}, fix={"h": 0.659})
    assert ss["c"] == pytest.approx(0.87783, abs=1e-4)
    assert ss["T"] == pytest.approx(324.4966, abs=1e-4)
    assert ss["h"] == 0.659
    assert np.max(np.abs(plants.cstr().rhs(ss, ss))) < 1e-9


def test_paper_printed_parameters_give_another_steady_state():
    printed = plants.cstr(paper_printed_values=True)
    assert printed.params["r"] == 0.2149 and printed.params["Cp"] == 0.2149
    # The paper's operating point is not an equilibrium of the printed values...
    assert np.max(np.abs(printed.rhs({"c": 0.878, "T": 324.5, "h": 0.659}, {"Tc": 300, "F": 0.1}))) > 0.1
    ss = printed.steady_state(u={"Tc": 300, "F": 0.1}, fix={"h": 0.659}, guess={"c": 0.88, "T": 324.5})
    # ... and its own steady state is elsewhere.
    assert abs(ss["c"] - 0.87783) > 0.01 and abs(ss["T"] - 324.4966) > 1.0


def test_linearize_c2d_reproduces_published_discrete_model():
    cstr = plants.cstr()
    op = plants.cstr_operating_point()
    lin = cstr.linearize(op, op)
    assert isinstance(lin, control.StateSpace)
    assert lin.input_labels == ["Tc", "F"] and lin.state_labels == ["c", "T", "h"]
    sysd = control.c2d(lin, 1.0, method="zoh")
    np.testing.assert_allclose(sysd.A, A_PUBLISHED, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(sysd.B, B_PUBLISHED, rtol=1e-4, atol=1e-6)
    eig = np.sort_complex(np.linalg.eigvals(lin.A))
    np.testing.assert_allclose(eig, np.sort_complex([-1.057 - 0.540j, -1.057 + 0.540j, 0]), atol=1e-3)


@pytest.mark.parametrize("plant,x,u", [
    (plants.cstr(), [0.9, 330.0, 0.7], [305.0, 0.09]),
    (plants.two_tanks(), [2.0, 3.0], [0.8]),
    (motor(), [0.3, 2.0], [1.5]),
])
def test_jacobians_agree_with_central_finite_differences(plant, x, u):
    A, B = plant.jacobians(x, u)
    x, u = np.array(x), np.array(u)
    for j in range(x.size):
        h = 1e-6 * max(1.0, abs(x[j]))
        dx = np.zeros_like(x); dx[j] = h
        fd = (plant.rhs(x + dx, u) - plant.rhs(x - dx, u)) / (2 * h)
        np.testing.assert_allclose(A[:, j], fd, rtol=1e-6, atol=1e-8)
    for j in range(u.size):
        h = 1e-6 * max(1.0, abs(u[j]))
        du = np.zeros_like(u); du[j] = h
        fd = (plant.rhs(x, u + du) - plant.rhs(x, u - du)) / (2 * h)
        np.testing.assert_allclose(B[:, j], fd, rtol=1e-6, atol=1e-8)


def _open_loop_reference(plant, x0, inputs, dt):
    x = np.array(x0, dtype=float)
    traj = [x]
    for u in inputs:
        sol = solve_ivp(lambda t, s: plant.rhs(s, u), (0, dt), x, rtol=1e-8, atol=1e-10, method="DOP853")
        x = sol.y[:, -1]
        traj.append(x)
    return np.array(traj)


@pytest.mark.parametrize("method", ["rk4", "cvodes"])
def test_open_loop_cstr_agrees_with_solve_ivp(method):
    cstr = plants.cstr()
    op = plants.cstr_operating_point()
    rng = np.random.default_rng(1)
    inputs = [np.array([300 + 5 * rng.standard_normal(), 0.1 + 0.005 * rng.standard_normal()]) for _ in range(60)]
    ref = _open_loop_reference(cstr, cstr.state_vector(op), inputs, 0.1)
    x = cstr.state_vector(op)
    for k, u in enumerate(inputs):
        x = cstr.integrate(x, u, 0.1, method=method)
        np.testing.assert_allclose(x, ref[k + 1], atol=1e-6, rtol=0)


@pytest.mark.parametrize("method", ["rk4", "cvodes"])
def test_open_loop_tanks_agrees_with_solve_ivp(method):
    tanks = plants.two_tanks(nabla=0.2)
    inputs = [np.array([0.5 + 0.4 * np.sin(0.05 * k)]) for k in range(300)]
    ref = _open_loop_reference(tanks, [2.0, 3.0], inputs, 0.1)
    x = np.array([2.0, 3.0])
    for k, u in enumerate(inputs):
        x = tanks.integrate(x, u, 0.1, method=method)
    np.testing.assert_allclose(x, ref[-1], atol=1e-6, rtol=0)


def test_named_and_array_values_are_equivalent():
    cstr = plants.cstr()
    x = {"c": 0.9, "T": 330.0, "h": 0.7}
    u = {"Tc": 305.0, "F": 0.09}
    np.testing.assert_array_equal(cstr.rhs(x, u), cstr.rhs([0.9, 330.0, 0.7], [305.0, 0.09]))


def test_with_params_makes_a_variant_and_keeps_the_original():
    cstr = plants.cstr()
    variant = cstr.with_params(r=0.2149, Cp=0.2149)
    assert variant.params["r"] == 0.2149 and cstr.params["r"] == 0.219
    assert not np.allclose(variant.rhs([0.9, 330, 0.7], [300, 0.1]), cstr.rhs([0.9, 330, 0.7], [300, 0.1]))


def test_two_tanks_nabla_perturbs_k1_and_k2():
    p = plants.two_tanks(nabla=0.2).params
    assert p["k1"] == pytest.approx(0.72) and p["k2"] == pytest.approx(0.4)
    tanks = plants.two_tanks()
    assert tanks.bounds["h1"].upper == 10 and tanks.bounds["u"].lower == 0


# ------------------------------------------------------------------ bad input
def test_ode_missing_a_state_is_a_clear_error():
    with pytest.raises(mc.PlantError, match="no derivative for state.*'w'"):
        mc.Plant("m", ["i", "w"], ["v"], {"R": 1.0}, ode=lambda x, u, p: {"i": u.v - p.R * x.i})


def test_ode_using_an_unknown_symbol_is_a_clear_error():
    with pytest.raises(mc.PlantError, match="unknown name"):
        mc.Plant("m", ["i"], ["v"], {"R": 1.0}, ode=lambda x, u, p: {"i": u.v - p.Rx * x.i})


def test_unknown_parameter_in_with_params():
    with pytest.raises(mc.PlantError, match="unknown parameter.*'radius'"):
        plants.cstr().with_params(radius=0.2)


def test_nan_state_and_wrong_sizes_are_rejected():
    cstr = plants.cstr()
    with pytest.raises(mc.PlantError, match="not finite"):
        cstr.rhs({"c": float("nan"), "T": 300, "h": 0.6}, {"Tc": 300, "F": 0.1})
    with pytest.raises(mc.PlantError, match="expected 3 state values"):
        cstr.rhs([1.0, 2.0], [300, 0.1])
    with pytest.raises(mc.PlantError, match="missing input"):
        cstr.rhs([0.9, 330, 0.7], {"Tc": 300})


def test_steady_state_that_does_not_exist_is_reported():
    # dh/dt = (F0 - F)/A cannot vanish with F = 0.2 != F0 whatever c and T are.
    with pytest.raises(mc.PlantError, match="no steady state"):
        plants.cstr().steady_state(u={"Tc": 300, "F": 0.2}, fix={"h": 0.659})


def test_output_must_be_a_state_and_names_must_be_unique():
    with pytest.raises(mc.PlantError, match="not a state"):
        mc.Plant("m", ["i"], ["v"], {}, ode=lambda x, u, p: [u.v], outputs=["w"])
    with pytest.raises(mc.PlantError, match="duplicate"):
        mc.Plant("m", ["i", "i"], ["v"], {}, ode=lambda x, u, p: [u.v, u.v])


def test_bad_step_length():
    with pytest.raises(mc.PlantError, match="positive"):
        plants.two_tanks().integrate([1, 1], [0.5], dt=0.0)


# ---------------------------------------------------------------- integration through trouble
def decay(rate: float) -> mc.Plant:
    return mc.Plant("decay", ["x"], ["u"], {}, ode=lambda x, u, p: {"x": -rate * x.x + u.u})


def test_rk4_integrate_chooses_its_substeps_as_the_engine_does():
    # |lambda| h = 2.5 with the old fixed 10 substeps: the RK4 amplification polynomial, by hand
    z = -2.5
    fixed10 = (1 + z + z ** 2 / 2 + z ** 3 / 6 + z ** 4 / 24) ** 10
    exact = np.exp(-25.0)
    with pytest.warns(mc.core.IntegrationWarning, match="use substeps >= 125"):
        coarse = decay(25.0).integrate([1.0], [0.0], 1.0, method="rk4", substeps=10)[0]
    assert coarse == pytest.approx(fixed10, rel=1e-12) and abs(coarse - exact) > 1e-2
    chosen = decay(25.0).integrate([1.0], [0.0], 1.0, method="rk4")[0]  # 125 substeps: rho h = 0.2
    assert chosen == pytest.approx(exact, rel=1e-3)
    from mfpc_casadi.core.plant import rk4_substeps
    from mfpc_casadi.engine.simulate import choose_integration

    sc = mc.Scenario(duration=2.0, sample_time=1.0, x0={"x": 1.0}, u0={"u": 0.0})
    assert choose_integration(decay(25.0), sc, [1.0], [0.0], None) == ("rk4", 125)
    assert rk4_substeps(decay(0.1), 1.0, [1.0], [0.0], None, None, "") == 10  # at least 10


def escape() -> mc.Plant:
    return mc.Plant("escape", ["x"], ["u"], {}, ode=lambda x, u, p: {"x": x.x ** 2 + u.u})  # x = 1 / (1 - t)


def emptying() -> mc.Plant:
    import casadi as ca  # y's outflow through sqrt(x), unsafe once x (= 1 - t / 2) is negative, at t = 2

    return mc.Plant("emptying", ["x", "y"], ["u"], {}, ode=lambda x, u, p: {"x": -0.5 + 0.0 * x.x, "y": -ca.sqrt(x.x)})


@pytest.mark.parametrize("method", ["rk4", "cvodes"])
def test_integrating_through_a_finite_escape_is_an_error_naming_the_time(method):
    with pytest.raises(mc.PlantError, match=r"'escape': .*x became inf between t = 1\.00\d+ and 1\.00\d+, from x = "):
        escape().integrate([1.0], [0.0], 2.0, method=method)
    if method == "cvodes":
        with pytest.raises(mc.PlantError, match="CVODES failed over dt = 2: CV_TOO_MUCH_WORK: too many internal steps"):
            escape().integrate([1.0], [0.0], 2.0, method=method)


@pytest.mark.parametrize("method,reason", [("rk4", "the state is not finite after dt = 4"),
                                           ("cvodes", "CVODES failed over dt = 4: CV_REPTD_RHSFUNC_ERR: the ODE returned NaN")])
def test_integrating_into_a_singularity_is_an_error_naming_the_state_and_time(method, reason):
    with pytest.raises(mc.PlantError) as err:
        emptying().integrate([1.0, 1.0], [0.0], 4.0, method=method)
    assert reason in str(err.value)
    assert "y became nan between t = 1.996 and 2, from x = 0.002" in str(err.value)
    assert "ca.sqrt(ca.fmax(h, 0))" in str(err.value)


def test_a_run_whose_cvodes_gives_up_names_the_code_and_where():
    sc = mc.Scenario(duration=2.0, sample_time=0.1, x0={"x": 1.0}, u0={"u": 0.0}, integrator="cvodes")
    res = mc.simulate(escape(), mc.ConstantInput(), sc)
    assert res.status.startswith("diverged at t = 0.9: the integrator (cvodes) failed on [0.9, 1]: "
                                 "CV_TOO_MUCH_WORK: too many internal steps (a finite escape")
    assert "stays finite, from x = 10 to x = " in res.status  # x(0.9) = 1 / 0.1, by hand
    rk4 = mc.simulate(escape(), mc.ConstantInput(), dataclasses.replace(sc, integrator="rk4"))
    assert rk4.outcome.diverged and "state x = inf; last finite at t = 1.00" in rk4.status  # never a silent inf
