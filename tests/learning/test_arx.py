"""ARX identification: exact recovery, free-run simulation against scipy, the ZOH-exact continuous Plant,
order search on estimation data only, and the Cascaded Tanks benchmark."""

import math

import numpy as np
import pytest
import scipy.linalg
from scipy.signal import dlsim, lfilter, lfiltic

import mfpc_casadi as mc
from mfpc_casadi.learning import data as datasets
from mfpc_casadi.learning.arx import (ArxFit, ArxModel, LinearModelError, arx_order_search, arx_regressors, rmse,
                                      zoh_to_continuous)
from mfpc_casadi.learning.dataset import Dataset
from mfpc_casadi.learning.excitation import collect, random_steps

# A stable ARX(2, 3, 2) process: y_k - 1.5 y_{k-1} + 0.7 y_{k-2} = 0.4 u_{k-2} + 0.25 u_{k-3} - 0.1 u_{k-4}
A_TRUE, B_TRUE, NK = np.array([-1.5, 0.7]), np.array([0.4, 0.25, -0.1]), 2


def arx_data(u, a=A_TRUE, b=B_TRUE, nk=NK, u_op=0.0, y_op=0.0, noise=0.0, seed=0, ts=1.0):
    """Noise-free (or noisy) samples of the ARX process around (u_op, y_op), via scipy's lfilter."""
    num = np.concatenate([np.zeros(nk), b])
    y = y_op + lfilter(num, np.concatenate([[1.0], a]), u - u_op)
    y = y + noise * np.random.default_rng(seed).standard_normal(y.size)
    return Dataset(u=u, y=y, sample_time=ts, input_names=["u"], output_names=["y"])


def test_arx_recovers_the_coefficients_exactly_without_noise():
    u = np.random.default_rng(0).standard_normal(400)
    model = ArxModel(2, 3, NK, offset="none").fit(arx_data(u))
    np.testing.assert_allclose(model.a, A_TRUE, rtol=0, atol=1e-12)
    np.testing.assert_allclose(model.b, B_TRUE, rtol=0, atol=1e-12)
    assert model.one_step_rmse < 1e-12 and (model.u_offset, model.y_offset) == (0.0, 0.0)
    assert model.order == 4 and model.input_name == "u" and model.output_name == "y"


def test_intercept_recovers_the_coefficients_and_the_operating_point_exactly():
    u = 2.0 + np.random.default_rng(1).uniform(-1, 1, 400)
    data = arx_data(u, u_op=2.0, y_op=5.0)
    model = ArxModel(2, 3, NK, offset="intercept").fit(data)
    np.testing.assert_allclose(model.a, A_TRUE, atol=1e-10)
    np.testing.assert_allclose(model.b, B_TRUE, atol=1e-10)
    # (u_offset, y_offset) is an equilibrium of the true process: static gain sum(b) / (1 + sum(a))
    gain = B_TRUE.sum() / (1 + A_TRUE.sum())
    assert model.y_offset == pytest.approx(5.0 + gain * (model.u_offset - 2.0), abs=1e-9)
    np.testing.assert_allclose(model.free_run(u, data.y[:4]), data.y[:, 0], atol=1e-8)  # from 4 = order outputs


def test_mean_offset_is_close_and_its_simulation_reproduces_the_data():
    u = 2.0 + np.random.default_rng(2).uniform(-1, 1, 2000)
    data = arx_data(u, u_op=2.0, y_op=5.0)
    model = ArxModel(2, 3, NK).fit(data)  # offset="mean": the means do not balance exactly on a finite record
    assert (model.u_offset, model.y_offset) == (pytest.approx(u.mean()), pytest.approx(data.y.mean()))
    np.testing.assert_allclose(model.a, A_TRUE, atol=5e-3)
    np.testing.assert_allclose(model.b, B_TRUE, atol=5e-3)
    assert rmse(model.free_run(u, data.y[:4]), data.y) < 0.02 * data.y.std()


def test_free_run_simulation_equals_scipy_dlsim_of_the_same_transfer_function():
    model = ArxFit(a=A_TRUE, b=B_TRUE, nk=NK, sample_time=0.5, u_offset=1.5, y_offset=-2.0)
    u = 1.5 + np.random.default_rng(3).standard_normal(300)
    # H(z) = (0.4 z^2 + 0.25 z - 0.1) / (z^4 - 1.5 z^3 + 0.7 z^2), written out by hand
    _, y_ref = dlsim(([0.4, 0.25, -0.1], [1.0, -1.5, 0.7, 0.0, 0.0], 0.5), u - 1.5)
    np.testing.assert_allclose(model.free_run(u), -2.0 + y_ref[:, 0], rtol=0, atol=1e-10)
    np.testing.assert_allclose(model.num, [0, 0, 0.4, 0.25, -0.1])
    np.testing.assert_allclose(model.den, [1, -1.5, 0.7, 0, 0])


def test_free_run_from_measured_initial_outputs_uses_its_own_past_outputs():
    u = np.random.default_rng(4).standard_normal(200)
    data = arx_data(u, noise=0.3)  # noisy: a one-step predictor would track y, a free run does not
    model = ArxFit(a=A_TRUE, b=B_TRUE, nk=NK, sample_time=1.0)
    m = 10
    sim = model.free_run(u, data.y[:m, 0])
    np.testing.assert_array_equal(sim[:m], data.y[:m, 0])
    num, den = np.concatenate([np.zeros(NK), B_TRUE]), np.concatenate([[1.0], A_TRUE])
    zi = lfiltic(num, den, data.y[:m, 0][::-1], u[:m][::-1])  # scipy's filter state after sample m - 1
    np.testing.assert_allclose(sim[m:], lfilter(num, den, u[m:], zi=zi)[0], atol=1e-10)
    assert not np.allclose(sim[m:], data.y[m:, 0], atol=0.1)


def test_regressor_matrix_layout():
    u, y = np.arange(6.0), 100 + np.arange(6.0)
    Phi, Y = arx_regressors(u, y, na=2, nb=2, nk=2)
    np.testing.assert_array_equal(Phi[0], [-102.0, -101.0, 1.0, 0.0])  # row k = 3
    np.testing.assert_array_equal(Y, y[3:])


# ---------------------------------------------------------------------- continuous time
def test_zoh_to_continuous_inverts_zoh_sampling():
    rng = np.random.default_rng(5)
    Ac = rng.standard_normal((3, 3)) - 3 * np.eye(3)
    Bc = rng.standard_normal((3, 2))
    ts = 0.3
    E = scipy.linalg.expm(ts * np.block([[Ac, Bc], [np.zeros((2, 5))]]))
    Ac2, Bc2 = zoh_to_continuous(E[:3, :3], E[:3, 3:], ts)
    np.testing.assert_allclose(Ac2, Ac, atol=1e-10)
    np.testing.assert_allclose(Bc2, Bc, atol=1e-10)


@pytest.mark.parametrize("method, substeps", [("cvodes", 1), ("rk4", 20)])
def test_the_continuous_plant_reproduces_the_discrete_model(method, substeps):
    model = ArxFit(a=[-1.5, 0.7, -0.05], b=[0.4, 0.25], nk=1, sample_time=2.0, input_name="q",
                     output_name="h", u_offset=1.0, y_offset=3.0, units={"time": "s", "h": "m"})
    plant = model.realize()
    assert plant.state_names == ("h", "x2", "x3") and plant.output_names == ("h",) and plant.input_names == ("q",)
    assert plant.units == {"time": "s", "h": "m"}
    step = plant.stepper(2.0, method=method, substeps=substeps)
    u = 1.0 + np.random.default_rng(6).standard_normal(100)
    x = plant.state_vector(model.rest_state())
    y = []
    for uk in u:
        y.append(x[0])
        x = np.asarray(step(x, [uk], []), dtype=float).ravel()
    np.testing.assert_allclose(y, model.free_run(u), rtol=0, atol=1e-6)


def test_collect_on_the_arx_plant_gives_back_the_arx_model():
    """End to end: realize, collect noise-free data through the engine, refit: the same coefficients."""
    model = ArxFit(a=[-1.2, 0.35], b=[0.3, 0.1], nk=1, sample_time=4.0, input_name="u", output_name="h2",
                     u_offset=3.0, y_offset=5.0)
    plant = model.realize(name="arx_tanks")
    scenario = mc.Scenario(duration=4.0, sample_time=4.0, x0=model.rest_state(), u0={"u": 3.0},
                           integrator="cvodes")
    ex = random_steps(1200.0, 4.0, 2.0, 4.0, dwell=(8.0, 40.0), seed=0)
    data = collect(plant, ex, scenario, seed=0)
    np.testing.assert_allclose(data.y[:, 0], model.free_run(ex.u), atol=1e-6)
    refit = ArxModel(2, 2, 1, offset="intercept").fit(data)
    np.testing.assert_allclose(refit.a, model.a, atol=1e-6)
    np.testing.assert_allclose(refit.b, model.b, atol=1e-6)
    assert refit.y_offset == pytest.approx(5.0 + 0.4 / 0.15 * (refit.u_offset - 3.0), abs=1e-5)


def test_no_continuous_model_for_poles_at_zero_or_on_the_negative_real_axis():
    with pytest.raises(LinearModelError, match="at 0 or on the negative real axis.*nk \\+ nb - 1 > na"):
        ArxFit(a=[-0.5], b=[1.0], nk=2, sample_time=1.0).realize()  # delay 2 > na = 1: a pole at z = 0
    with pytest.raises(LinearModelError, match=r"pole\(s\) \[-0.5\]"):
        ArxFit(a=[0.5], b=[1.0], nk=1, sample_time=1.0).realize()
    with pytest.raises(LinearModelError, match="first the output 'y'"):
        ArxFit(a=[-0.5], b=[1.0], nk=1, sample_time=1.0).realize(state_names=["x"])
    plant = ArxFit(a=[-0.5], b=[1.0], nk=1, sample_time=1.0).realize(state_names=["level"], output_name="level")
    assert plant.state_names == ("level",)


# ---------------------------------------------------------------------- errors
def test_fit_errors_name_the_problem():
    u = np.random.default_rng(7).standard_normal(50)
    data = arx_data(u)
    mimo = Dataset(u=np.c_[u, u[::-1]], y=data.y, sample_time=1.0, input_names=["u", "v"], output_names=["y"])
    with pytest.raises(LinearModelError, match="one input and one output \\(SISO\\).*inputs \\['u', 'v'\\]"):
        ArxModel(1, 1).fit(mimo)
    with pytest.raises(LinearModelError, match="nb must be a whole number >= 1, got 0"):
        ArxModel(1, 0).fit(data)
    with pytest.raises(LinearModelError, match="nk must be a whole number >= 1, got 0"):
        ArxModel(1, 1, 0).fit(data)
    with pytest.raises(LinearModelError, match="na must be a whole number >= 0, got 1.5"):
        ArxModel(1.5, 1).fit(data)
    with pytest.raises(LinearModelError, match="offset must be one of"):
        ArxModel(1, 1, offset="median").fit(data)
    with pytest.raises(LinearModelError, match="40 parameters but 50 samples give only 10 equations"):
        ArxModel(20, 20, 21).fit(data)
    flat = Dataset(u=np.ones(50), y=data.y, sample_time=1.0, input_names=["u"], output_names=["y"])
    with pytest.raises(LinearModelError, match="rank 2 of 3: the data do not excite"):
        ArxModel(1, 2, offset="none").fit(flat)
    with pytest.raises(LinearModelError, match="y_init has 60 values for 50 inputs"):
        ArxFit(a=[0.1], b=[1.0], nk=1, sample_time=1.0).free_run(u, np.zeros(60))


# ---------------------------------------------------------------------- order search
def test_order_search_scores_the_held_out_tail_of_the_estimation_data_only():
    u = np.random.default_rng(8).standard_normal(600)
    data = arx_data(u, noise=0.02, seed=1)
    orders = [(1, 1), (2, 2, 2), (2, 3, 2), (3, 3, 2), (2, 3, 1)]
    search = arx_order_search(data, orders, holdout_fraction=0.25, offset="none")
    assert search.best == (2, 3, 2)
    # The score, recomputed: fit on the first 450 samples, free run from the first 4 outputs, RMSE on 450..599.
    first = data.window(0, 450)
    model = ArxModel(2, 3, 2, offset="none").fit(first)
    expected = rmse(model.free_run(data.u, data.y[:4, 0])[450:], data.y[450:, 0])
    assert search.scores[(2, 3, 2)] == pytest.approx(expected, rel=1e-12)
    # The tail's outputs play no part in the fit: changing them moves the scores only through the RMSE.
    changed = Dataset(u=data.u, y=np.r_[data.y[:450, 0], data.y[450:, 0] + 1.0], sample_time=1.0,
                      input_names=["u"], output_names=["y"])
    shifted = arx_order_search(changed, orders, 0.25, offset="none").scores[(2, 3, 2)]
    assert shifted == pytest.approx(rmse(model.free_run(data.u, data.y[:4, 0])[450:], changed.y[450:, 0]))
    np.testing.assert_allclose(search.best_fit.a, ArxModel(2, 3, 2, offset="none").fit(data).a)


def test_order_search_errors():
    data = arx_data(np.random.default_rng(9).standard_normal(40))
    with pytest.raises(LinearModelError, match="holdout_fraction must lie in \\(0, 1\\)"):
        arx_order_search(data, [(1, 1)], holdout_fraction=1.0)
    with pytest.raises(LinearModelError, match="an order is \\(na, nb\\) or \\(na, nb, nk\\)"):
        arx_order_search(data, [(1,)])
    with pytest.raises(LinearModelError, match="at least one"):
        arx_order_search(data, [])
    with pytest.raises(LinearModelError, match="leaves no fitting part"):
        arx_order_search(data, [(1, 1)], holdout_fraction=0.99)


# ---------------------------------------------------------------------- Cascaded Tanks
ORDERS = [(na, nb, nk) for na in range(1, 7) for nb in range(1, 7) for nk in (1, 2, 3)]


def cascaded_tanks_figures(realizable: bool):
    est, val = datasets.cascaded_tanks()
    search = arx_order_search(est, ORDERS, holdout_fraction=0.25, realizable=realizable)  # estimation data only
    model, y = search.best_fit, val.y[:, 0]
    all_samples = rmse(model.free_run(val.u, y[:model.order]), y)
    after_warm_up = rmse(model.free_run(val.u, y[:50])[50:], y[50:])
    return search, model, all_samples, after_warm_up


def test_cascaded_tanks_arx_validation_rmse(capsys):
    search, model, all_samples, after_warm_up = cascaded_tanks_figures(realizable=False)
    with capsys.disabled():
        print(f"\nCascaded Tanks ARX{search.best}: validation RMSE {all_samples:.4f} V (all samples), "
              f"{after_warm_up:.4f} V (after 50 warm-up samples); published ARX: 0.685 V")
    assert math.isfinite(all_samples) and all_samples < 0.8
    assert after_warm_up < 0.8


def test_cascaded_tanks_realizable_arx_as_a_continuous_plant(capsys):
    search, model, all_samples, after_warm_up = cascaded_tanks_figures(realizable=True)
    with capsys.disabled():
        print(f"\nCascaded Tanks ARX{search.best} with a continuous-time plant: validation RMSE "
              f"{all_samples:.4f} V (all samples), {after_warm_up:.4f} V (after 50 warm-up samples)")
    assert all_samples < 0.8
    est, val = datasets.cascaded_tanks()
    plant = model.realize(name="cascaded_tanks_arx")
    val.check_against(plant)
    step = plant.stepper(4.0, method="cvodes")
    x, y = plant.state_vector(model.rest_state()), []
    for uk in val.u[:, 0]:
        y.append(x[0])
        x = np.asarray(step(x, [uk], []), dtype=float).ravel()
    np.testing.assert_allclose(y, model.free_run(val.u), atol=1e-6)
