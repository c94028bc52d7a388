"""Neural state-space models (mfpc_casadi.learning.neural): the network as a Plant, training, errors."""

from __future__ import annotations

import re

import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.learning.neural import NeuralError, NeuralStateSpace, Normalization, weight_names


# ---------------------------------------------------------------------------------------------- helpers
def numpy_forward(params: dict, sizes, x, u, norm: Normalization, states, inputs, residual, act=np.tanh,
                  linear=False):
    """An independent forward pass: x' = r * MLP(normalized x, u) on the residual states."""
    xi = h = np.concatenate([[(x[i] - norm.state_offset[s]) / norm.state_scale[s] for i, s in enumerate(states)],
                        [(u[i] - norm.input_offset[v]) / norm.input_scale[v] for i, v in enumerate(inputs)]])
    L = len(sizes) - 1
    for l in range(1, L + 1):
        n_in, n_out = sizes[l - 1], sizes[l]
        W = np.array([[params[f"nn{l}_w{i}_{j}"] for j in range(n_in)] for i in range(n_out)])
        b = np.array([params[f"nn{l}_b{i}"] for i in range(n_out)])
        h = W @ h + b
        if l < L:
            h = act(h)
    if linear:
        h = h + np.array([[params[f"nn0_w{i}_{j}"] for j in range(sizes[0])] for i in range(sizes[-1])]) @ xi
    out = np.zeros(len(states))
    for k, s in enumerate(residual):
        out[states.index(s)] = norm.rate_scale[s] * h[k]
    return out


def random_weights(model: NeuralStateSpace, seed: int = 3) -> dict:
    rng = np.random.default_rng(seed)
    return {w: float(rng.normal(0.0, 0.7)) for w in model.weight_names}


NORM = Normalization(state_offset={"y": 1.5, "z1": -0.3, "z2": 0.2}, state_scale={"y": 2.0, "z1": 0.5, "z2": 3.0},
                     input_offset={"u": 0.7, "v": -1.0}, input_scale={"u": 0.4, "v": 2.5},
                     rate_scale={"y": 0.25, "z1": 1.5, "z2": 0.1})


# ---------------------------------------------------------------------------------------------- the network as a plant
@pytest.mark.parametrize("hidden, linear", [(5, False), ((4, 3), False), (2, True)])
def test_ode_equals_numpy_forward_pass(hidden, linear):
    model = NeuralStateSpace(3, hidden, input_names=["u", "v"], output_names=["y"], normalization=NORM, seed=2,
                             linear=linear)
    params = random_weights(model)
    plant = model.plant.with_params(**params)
    rng = np.random.default_rng(0)
    for _ in range(20):
        x, u = rng.normal(0, 2, 3), rng.normal(0, 2, 2)
        want = numpy_forward(params, model.sizes, x, u, NORM, list(model.state_names), ["u", "v"],
                             list(model.residual_states), linear=linear)
        np.testing.assert_allclose(plant.rhs(x, u), want, rtol=1e-12, atol=1e-12)


def test_jacobian_equals_finite_differences():
    model = NeuralStateSpace(3, (4, 3), input_names=["u", "v"], output_names=["y"], normalization=NORM)
    plant = model.plant.with_params(**random_weights(model, seed=5))
    x, u = np.array([0.4, -0.2, 1.1]), np.array([0.3, 0.9])
    A, B = plant.jacobians(x, u)
    eps = 1e-6
    fd_A = np.column_stack([(plant.rhs(x + eps * e, u) - plant.rhs(x - eps * e, u)) / (2 * eps) for e in np.eye(3)])
    fd_B = np.column_stack([(plant.rhs(x, u + eps * e) - plant.rhs(x, u - eps * e)) / (2 * eps) for e in np.eye(2)])
    np.testing.assert_allclose(A, fd_A, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(B, fd_B, rtol=1e-7, atol=1e-9)


def test_grey_box_residual_acts_on_chosen_states_only():
    tanks = plants.two_tanks()
    model = NeuralStateSpace(None, 4, input_names=["u"], output_names=["h2"], physics=tanks, residual_states=["h2"])
    assert model.n_weights == 21 and model.state_names == ("h1", "h2")
    x, u = [2.0, 3.0], [0.8]
    np.testing.assert_array_equal(model.plant.rhs(x, u), tanks.rhs(x, u))  # last layer zero: the physics
    plant = model.plant.with_params(**random_weights(model))
    diff = plant.rhs(x, u) - tanks.rhs(x, u)
    assert diff[0] == 0.0 and diff[1] != 0.0
    assert plant.bounds == tanks.bounds and plant.params["k1"] == tanks.params["k1"]


def test_initial_weights_follow_the_seed_and_last_layer_is_zero():
    a, b, c = (NeuralStateSpace(2, 3, input_names=["u"], output_names=["y"], seed=s) for s in (0, 0, 1))
    assert a.initial_weights == b.initial_weights != c.initial_weights
    assert all(v == 0.0 for k, v in a.initial_weights.items() if k.startswith("nn2_"))
    assert weight_names(a.sizes) == list(a.weight_names) == list(a.plant.param_names)


def test_plant_pickles():
    import pickle

    model = NeuralStateSpace(2, 3, input_names=["u"], output_names=["y"], normalization=Normalization.identity(
        ["y", "z1"], ["u"]))
    plant = model.plant.with_params(**random_weights(model))
    again = pickle.loads(pickle.dumps(plant))
    np.testing.assert_array_equal(again.rhs([0.1, 0.2], [0.3]), plant.rhs([0.1, 0.2], [0.3]))


# ---------------------------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("kwargs, message", [
    (dict(n_states=2, hidden=0), "got 0 in hidden=0"),
    (dict(n_states=2, hidden=(4, -1)), "got -1 in hidden=(4, -1)"),
    (dict(n_states=0, hidden=3), "n_states must be a positive integer, got 0"),
    (dict(n_states=1, hidden=3, output_names=["a", "b"]), "n_states=1 is too small"),
    (dict(n_states=2, hidden=3, state_names=["p", "q"]), "output(s) ['y'] are not states"),
    (dict(n_states=2, hidden=3, residual_states=["w"]), "residual_states ['w'] are not states"),
    (dict(n_states=2, hidden=3, activation="relu"), "unknown activation 'relu'"),
    (dict(n_states=2, hidden=3, weight_scale=0.0), "weight_scale must be a positive number, got 0.0"),
])
def test_bad_settings_name_the_value(kwargs, message):
    kwargs = {"input_names": ["u"], "output_names": ["y"], **kwargs}
    with pytest.raises(NeuralError, match=re.escape(message)):
        NeuralStateSpace(**kwargs)


def test_bad_physics_settings_name_the_value():
    tanks = plants.two_tanks()
    with pytest.raises(NeuralError, match=re.escape("residual_states ['h3'] are not states of the physics plant "
                                                    "'two_tanks'")):
        NeuralStateSpace(None, 3, input_names=["u"], output_names=["h2"], physics=tanks, residual_states=["h3"])
    with pytest.raises(NeuralError, match=re.escape("output(s) ['y'] are not states")):
        NeuralStateSpace(None, 3, input_names=["u"], output_names=["y"], physics=tanks)
    with pytest.raises(NeuralError, match=re.escape("input_names ['q'] differ from the inputs ['u']")):
        NeuralStateSpace(None, 3, input_names=["q"], output_names=["h2"], physics=tanks)
    with pytest.raises(NeuralError, match=re.escape("n_states=1 is too small")):
        NeuralStateSpace(1, 3, input_names=["u"], output_names=["h2"], physics=tanks)


# ---------------------------------------------------------------------------------------------- training
def _first_order_ode(x, u, p):
    return {"y": (u.u - x.y - p.a * x.y**2) / p.tau}


FIRST_ORDER = mc.Plant("first_order", ["y"], ["u"], {"a": 0.3, "tau": 5.0}, _first_order_ode)


def random_steps(n: int, seed: int, low: float = 0.0, high: float = 2.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    u: list[float] = []
    while len(u) < n:
        u += [rng.uniform(low, high)] * int(rng.integers(8, 25))
    return np.array(u[:n])[:, None]


def simulated(plant: mc.Plant, u: np.ndarray, x0: dict, sample_time: float, output: str) -> mc.Dataset:
    """Noise-free data of ``plant`` (RK4, 20 substeps a sample: close to the exact flow)."""
    from mfpc_casadi.learning.grey_box import free_run

    blank = mc.Dataset(u=u, y=np.zeros((len(u), 1)), sample_time=sample_time, input_names=["u"],
                       output_names=[output])
    y = free_run(plant, blank, x0, substeps=20)
    return mc.Dataset(u=u, y=y, sample_time=sample_time, input_names=["u"], output_names=[output])


@pytest.fixture(scope="module")
def first_order_fit():
    est = simulated(FIRST_ORDER, random_steps(200, 1), {"y": 0.5}, 1.0, "y")
    # noise-free data: a light regularization (the default 1e-2 is for noisy measurements)
    model = NeuralStateSpace(1, 4, input_names=["u"], output_names=["y"], seed=0, regularization=1e-4)
    return model, est, model.fit(est)


def test_noise_free_first_order_plant_is_learned(first_order_fit):
    model, est, fit = first_order_fit
    held = simulated(FIRST_ORDER, random_steps(300, 2), {"y": 1.0}, 1.0, "y")  # another input sequence
    check = fit.validate(held, warmup=10)
    # 17 weights, 160 samples fitted: free-run error on new data below 3 % of the output's spread
    assert fit.n_weights == 17
    assert check.rmse["y"] < 0.03 * held.y[10:].std(), check.rmse
    assert model.plant is fit.plant and model.last_fit is fit


def test_early_stopping_uses_the_held_out_tail_and_returns_its_best_iterate(first_order_fit):
    from mfpc_casadi.learning.grey_box import FitWarning, GreyBoxModel

    _, est, _ = first_order_fit
    model = NeuralStateSpace(1, 4, input_names=["u"], output_names=["y"], seed=0, regularization=1e-3,
                             patience=5)   # a short patience: it does stop early
    fit = model.fit(est)
    cut = len(est) - round(0.2 * len(est))
    assert fit.result.n_samples == cut == len(fit.estimation)
    np.testing.assert_array_equal(fit.estimation.y, est.y[:cut])
    np.testing.assert_array_equal(fit.held_out.y, est.y[cut:])   # the tail, nothing else
    best = fit.result.best_iteration
    assert fit.result.stopped_early and best is not None and best < fit.result.iterations
    # the same NLP without early stopping, stopped at the best iteration, ends at the returned weights
    start = NeuralStateSpace(1, 4, input_names=["u"], output_names=["y"], seed=0, normalization=fit.normalization)
    with pytest.warns(FitWarning, match="did not converge"):   # stopped at max_iter on purpose
        again = GreyBoxModel(start.plant, list(start.weight_names), regularization=1e-3,
                             prior={w: 0.0 for w in start.weight_names},
                             solver_options={"max_iter": best}).fit(fit.estimation, x0={"y": float(est.y[0, 0])})
    assert again.iterations == best
    np.testing.assert_allclose([again.values[w] for w in start.weight_names],
                               [fit.weights[w] for w in start.weight_names], rtol=1e-6, atol=1e-9)


def test_trained_plant_runs_in_simulate_and_linearizes(first_order_fit):
    _, _, fit = first_order_fit
    plant = fit.plant
    op = plant.steady_state(u={"u": 1.0}, guess={"y": 0.8})
    true_op = FIRST_ORDER.steady_state(u={"u": 1.0}, guess={"y": 0.8})
    assert op["y"] == pytest.approx(true_op["y"], abs=0.01)
    lin = plant.linearize(op, op)
    true_a = FIRST_ORDER.linearize(true_op, true_op).A[0, 0]
    assert lin.A[0, 0] == pytest.approx(true_a, rel=0.1)
    scenario = mc.Scenario(duration=60.0, sample_time=1.0, x0={"y": op["y"]}, u0={"u": 1.0},
                           setpoints={"y": [(0.0, op["y"]), (5.0, 1.0)]})
    result = mc.simulate(plant, mc.PI([mc.PILoop("y", "u", kp=1.0, ti=5.0)]), scenario)
    assert result.status == "ok"
    assert result.y_true[-1, 0] == pytest.approx(1.0, abs=1e-3)


# The Cascaded Tanks fits (pure neural, grey-box + neural residual) are checked where the
# benchmark runs them: tests/reproduce/test_identification.py.


def test_bad_fit_settings_name_the_value():
    def small(**settings):
        return NeuralStateSpace(1, 2, input_names=["u"], output_names=["y"], **settings)

    model = small()
    data = mc.Dataset(u=np.ones((20, 1)), y=np.ones((20, 1)), sample_time=1.0, input_names=["u"], output_names=["y"])
    with pytest.raises(NeuralError, match=re.escape("validation_fraction must lie in [0, 1), got 1.0")):
        small(validation_fraction=1.0)
    with pytest.raises(NeuralError, match=re.escape("leaves 19 to fit and 1 held out")):
        small(validation_fraction=0.05).fit(data)
    with pytest.raises(NeuralError, match=re.escape("regularization must be a number >= 0 (the weight of "
                                                    "sum(theta**2)), got -0.1")):
        small(regularization=-0.1)
    with pytest.raises(NeuralError, match="patience must be a positive integer, got 0"):
        small(patience=0)
    with pytest.raises(NeuralError, match=re.escape("warm_start gives value(s) for ['k9']")):
        model.fit(data, warm_start={"k9": 1.0})
    with pytest.raises(NeuralError, match=re.escape("x0 names ['h1']")):
        model.fit(data, x0={"h1": 1.0})
    with pytest.raises(mc.learning.DataError, match="plant outputs"):
        model.fit(mc.Dataset(u=data.u, y=data.y, sample_time=1.0, input_names=["u"], output_names=["h2"]))
    grey = NeuralStateSpace(None, 2, input_names=["u"], output_names=["h2"], physics=plants.two_tanks(),
                            fit_physics=["k3"])
    tanks_data = mc.Dataset(u=data.u, y=data.y, sample_time=1.0, input_names=["u"], output_names=["h2"])
    with pytest.raises(NeuralError, match=re.escape("fit_physics names ['k3']")):
        grey.fit(tanks_data)


def test_fewer_measurements_than_weights_is_refused():
    # the two-tank model of the experiments: 26 weights; 3 samples used to be fitted silently
    model = NeuralStateSpace(2, 4, input_names=["u"], output_names=["h2"], seed=0)
    unsplit = NeuralStateSpace(2, 4, input_names=["u"], output_names=["h2"], seed=0, validation_fraction=0.0)
    assert model.n_weights == 26
    data = mc.Dataset(u=np.ones((3, 1)), y=np.ones((3, 1)), sample_time=1.0, input_names=["u"], output_names=["h2"])
    with pytest.raises(NeuralError, match=re.escape("3 samples of 1 output(s) to fit (3 measurements) for 26 "
                                                    "weights: a fit needs at least as many measurements as "
                                                    "unknowns (26)")):
        unsplit.fit(data)
    # the held-out tail does not count: 30 samples, 20 % held out, leave 24 < 26
    longer = mc.Dataset(u=np.ones((30, 1)), y=np.ones((30, 1)), sample_time=1.0, input_names=["u"],
                        output_names=["h2"])
    with pytest.raises(NeuralError, match=re.escape("24 samples of 1 output(s) to fit (24 measurements)")):
        model.fit(longer)
    grey = NeuralStateSpace(None, 2, input_names=["u"], output_names=["h2"], physics=plants.two_tanks(),
                            validation_fraction=0.0, fit_physics=True)
    few = mc.Dataset(u=np.ones((14, 1)), y=np.ones((14, 1)), sample_time=1.0, input_names=["u"], output_names=["h2"])
    with pytest.raises(NeuralError, match=re.escape(f"for {grey.n_weights} weights and 4 physics parameters")):
        grey.fit(few)
