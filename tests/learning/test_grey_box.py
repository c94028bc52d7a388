"""Grey-box identification: parameter recovery, standard errors, the free run, the Cascaded Tanks
benchmark (real data) and the errors of bad input (mfpc_casadi.learning.grey_box)."""

import warnings

import casadi as ca
import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.learning import data as datasets
from mfpc_casadi.learning.dataset import DataError, Dataset
from mfpc_casadi.learning.grey_box import (FitError, FitWarning, GreyBoxFit, GreyBoxModel, estimate_initial_state,
                                           free_run, validate_model)
from mfpc_casadi.learning.report import FitReport
from mfpc_casadi.plants import cascaded_tanks as ct
from tests.learning.fit_cache import session_fit_cache

TANKS = {"k1": 0.6, "k2": 0.5}


def random_steps(rng, n, low, high, hold):
    """Piecewise-constant input: a new uniform value every ``hold`` samples."""
    levels = rng.uniform(low, high, size=-(-n // hold))
    return np.repeat(levels, hold)[:n]


def cvodes_outputs(plant, u, x0, sample_time):
    """The plant's measured outputs under ZOH inputs, integrated by CVODES (independent of the fit)."""
    step = plant.stepper(sample_time, "cvodes")
    x, ys = plant.state_vector(x0), []
    for uk in u:
        ys.append(x[plant.output_indices])
        x = np.asarray(step(x, uk, plant.param_vector()), dtype=float).ravel()
    return np.array(ys)


def tank_data(n=300, seed=0, noise=0.0, x0=None):
    rng = np.random.default_rng(seed)
    u = random_steps(np.random.default_rng(100), n, 0.3, 1.2, 25)[:, None]
    y = cvodes_outputs(plants.two_tanks(), u, x0 or {"h1": 1.5, "h2": 2.0}, 1.0)
    return Dataset(u=u, y=y + noise * rng.standard_normal(y.shape), sample_time=1.0,
                   input_names=["u"], output_names=["h2"])


def off_start():
    return plants.two_tanks().with_params(k1=0.6 * 1.3, k2=0.5 * 0.7)


# ---------------------------------------------------------------------------------------------- recovery
def test_two_tanks_recovers_k1_k2_from_30_percent_off():
    fit = GreyBoxModel(off_start(), ["k1", "k2"], substeps=4).fit(tank_data())
    assert isinstance(fit, GreyBoxFit) and isinstance(fit, FitReport)
    assert fit.converged and fit.status == "Solve_Succeeded"
    for name, true in TANKS.items():
        assert fit.values[name] == pytest.approx(true, rel=5e-3)
    assert fit.x0["h1"] == pytest.approx(1.5, rel=5e-3) and fit.x0["h2"] == pytest.approx(2.0, rel=5e-3)
    assert fit.plant.params["k1"] == fit.values["k1"] and fit.rmse["h2"] < 1e-3 and fit.n_samples == 300


def test_cstr_recovers_k0_and_heat_of_reaction_from_30_percent_off():
    cstr = plants.cstr()
    op = plants.cstr_operating_point()
    n, rng = 200, np.random.default_rng(3)
    u = np.column_stack([random_steps(rng, n, 295.0, 305.0, 20), np.full(n, 0.1)])
    x0 = {k: op[k] for k in ("c", "T", "h")}
    y = cvodes_outputs(cstr, u, x0, 0.25)
    data = Dataset(u=u, y=y, sample_time=0.25, input_names=["Tc", "F"], output_names=["c", "T", "h"])
    start = cstr.with_params(k0=7.2e10 * 1.3, dH=-5.0e4 * 0.7)
    fit = GreyBoxModel(start, ["k0", "dH"], substeps=4).fit(data)
    assert fit.converged
    assert fit.values["k0"] == pytest.approx(7.2e10, rel=5e-3)
    assert fit.values["dH"] == pytest.approx(-5.0e4, rel=5e-3)


def test_several_datasets_share_the_parameters_and_keep_their_own_initial_states():
    first, second = tank_data(150, x0={"h1": 1.5, "h2": 2.0}), tank_data(150, x0={"h1": 4.0, "h2": 1.0})
    fit = GreyBoxModel(off_start(), ["k1", "k2"], substeps=4).fit([first, second])
    assert fit.values["k1"] == pytest.approx(0.6, rel=5e-3) and fit.values["k2"] == pytest.approx(0.5, rel=5e-3)
    assert fit.initial_states[1]["h1"] == pytest.approx(4.0, rel=5e-3) and fit.x0 == fit.initial_states[0]
    assert fit.n_samples == 300


def test_a_held_initial_state_and_a_partly_fitted_one():
    data = tank_data()
    held = GreyBoxModel(off_start(), ["k1", "k2"], fit_x0=False, substeps=4).fit(data, x0={"h1": 1.5, "h2": 2.0})
    assert held.x0 == {"h1": 1.5, "h2": 2.0} and held.values["k2"] == pytest.approx(0.5, rel=5e-3)
    part = GreyBoxModel(off_start(), ["k1", "k2"], fit_x0=["h2"], substeps=4).fit(data, x0={"h1": 1.5})
    assert part.x0["h1"] == 1.5 and part.x0["h2"] == pytest.approx(2.0, rel=5e-3)


def test_regularization_pulls_towards_the_prior():
    data = tank_data(noise=0.02)
    stiff = GreyBoxModel(off_start(), ["k1", "k2"], substeps=4, regularization={"k1": 1e6}).fit(data)
    assert stiff.values["k1"] == pytest.approx(0.78, rel=1e-4)            # held at its start
    pulled = GreyBoxModel(off_start(), ["k1", "k2"], substeps=4, regularization=1e6,
                          prior={"k1": 0.7, "k2": 0.45}).fit(data)
    assert pulled.values["k1"] == pytest.approx(0.7, rel=1e-4) and pulled.values["k2"] == pytest.approx(0.45, rel=1e-4)


# ---------------------------------------------------------------------------------------------- statistics
def test_true_values_lie_within_three_standard_errors_and_match_the_spread_over_seeds():
    fits = [GreyBoxModel(off_start(), ["k1", "k2"], substeps=4).fit(tank_data(seed=s, noise=0.05)) for s in range(8)]
    for fit in fits:
        for name, true in TANKS.items():
            assert abs(fit.values[name] - true) < 3 * fit.std_errors[name]
    for name in TANKS:  # the Gauss-Newton errors against the scatter of the estimates (8 seeds: loose)
        spread = np.std([f.values[name] for f in fits], ddof=1)
        se = np.mean([f.std_errors[name] for f in fits])
        assert 0.4 < spread / se < 2.0


def test_standard_errors_match_a_finite_difference_jacobian():
    data = tank_data(seed=1, noise=0.05)
    fit = GreyBoxModel(off_start(), ["k1", "k2"], substeps=4).fit(data)
    z0 = np.array([fit.values["k1"], fit.values["k2"], fit.x0["h1"], fit.x0["h2"]])

    def residuals(z):
        plant = plants.two_tanks().with_params(k1=z[0], k2=z[1])
        return (free_run(plant, data, {"h1": z[2], "h2": z[3]}, substeps=4) - data.y).ravel()

    r = residuals(z0)
    J = np.column_stack([(residuals(z0 + dz) - residuals(z0 - dz)) / (2 * dz[j])
                         for j, dz in enumerate(np.diag(1e-6 * np.abs(z0)))])
    cov = np.linalg.inv(J.T @ J) * (r @ r) / (len(r) - 4)
    assert fit.std_errors["k1"] == pytest.approx(np.sqrt(cov[0, 0]), rel=1e-3)
    assert fit.std_errors["k2"] == pytest.approx(np.sqrt(cov[1, 1]), rel=1e-3)


def test_a_singular_jacobian_gives_nan_standard_errors_with_a_warning():
    # a and b appear only as their product: J^T J is singular
    plant = mc.Plant("product", ["x"], ["u"], {"a": 1.0, "b": 0.5}, lambda x, u, p: {"x": -p.a * p.b * x.x + u.u})
    u = random_steps(np.random.default_rng(0), 100, 0.0, 1.0, 10)[:, None]
    blank = Dataset(u=u, y=np.zeros((100, 1)), sample_time=0.5, input_names=["u"], output_names=["x"])
    data = Dataset(u=u, y=free_run(plant, blank, {"x": 0.0}), sample_time=0.5, input_names=["u"],
                   output_names=["x"])
    with pytest.warns(FitWarning, match=r"do not identify a, b: the Fisher information J\^T J is singular.*"
                                        r"along a direction of a and b"):
        fit = GreyBoxModel(plant.with_params(a=1.2), ["a", "b"]).fit(data)
    assert np.isnan(fit.std_errors["a"]) and np.isnan(fit.std_errors["b"])
    assert fit.values["a"] * fit.values["b"] == pytest.approx(0.5, rel=1e-6)
    assert fit.converged and fit.status == "Solve_Succeeded; not identifiable: a, b"
    assert fit.unidentified == ("a", "b") and fit.at_bounds == ()


def dead_parameter_data():
    """x' = -k x + u + c z with z' = -z and z(0) = 0: z stays 0, so c has no effect on the data."""
    plant = mc.Plant("dead", ["x", "z"], ["u"], {"k": 1.0, "c": 0.5},
                     lambda x, u, p: {"x": -p.k * x.x + u.u + p.c * x.z, "z": -x.z}, outputs=["x"])
    u = random_steps(np.random.default_rng(0), 100, 0.0, 1.0, 10)[:, None]
    blank = Dataset(u=u, y=np.zeros((100, 1)), sample_time=0.5, input_names=["u"], output_names=["x"])
    y = free_run(plant, blank, {"x": 0.0, "z": 0.0})
    noisy = y + 0.01 * np.random.default_rng(1).standard_normal(y.shape)
    return plant, Dataset(u=u, y=noisy, sample_time=0.5, input_names=["u"], output_names=["x"])


def test_a_parameter_without_effect_is_named_unidentifiable():
    plant, data = dead_parameter_data()
    start = plant.with_params(k=1.2, c=0.7)
    # z held at 0: the column of c in the Jacobian is exactly zero
    with pytest.warns(FitWarning, match=r"do not identify c:.*along a direction of c alone"):
        fit = GreyBoxModel(start, ["k", "c"], fit_x0=["x"]).fit(data, x0={"x": 0.0, "z": 0.0})
    assert fit.converged and fit.unidentified == ("c",) and fit.status == "Solve_Succeeded; not identifiable: c"
    assert fit.values["k"] == pytest.approx(1.0, abs=0.02)   # k itself is determined by the data
    # z(0) fitted too: only the product c z(0) reaches the output, the direction mixes both
    with pytest.warns(FitWarning, match=r"do not identify c, x0\[z\]:.*along a direction of c and x0\[z\]"):
        both = GreyBoxModel(start, ["k", "c"]).fit(data, x0={"x": 0.0, "z": 0.0})
    assert set(both.unidentified) == {"c", "x0[z]"}
    # the same fit with a ridge on c is determined (by the prior): a plain status; only the data's
    # standard errors (which leave the ridge out) are still undefined
    with pytest.warns(FitWarning, match="standard errors of") as caught:
        ridge = GreyBoxModel(start, ["k", "c"], fit_x0=["x"], regularization={"c": 1e-3}).fit(
            data, x0={"x": 0.0, "z": 0.0})
    assert not any("identify" in str(w.message) for w in caught)
    assert ridge.status == "Solve_Succeeded" and ridge.unidentified == ()
    assert ridge.values["c"] == pytest.approx(0.7, rel=1e-6)   # the prior, where the data are silent


def test_a_parameter_stopped_at_its_bound_is_said():
    plant, data = dead_parameter_data()
    # the data want k = 1.0; a lower bound of 1.1 holds it there
    with pytest.warns(FitWarning, match=r"k \(lower 1.1\) stopped at its bound: the data pull it further"):
        fit = GreyBoxModel(plant.with_params(k=1.2), ["k"], bounds={"k": (1.1, 2.0)}, fit_x0=["x"]).fit(
            data, x0={"x": 0.0, "z": 0.0})
    assert fit.values["k"] == pytest.approx(1.1, abs=1e-9) and fit.at_bounds == ("k",)
    assert fit.status == "Solve_Succeeded; at a bound: k (lower 1.1)"
    with warnings.catch_warnings():   # a bound the estimate stays clear of says nothing
        warnings.simplefilter("error", FitWarning)
        free = GreyBoxModel(plant.with_params(k=1.2), ["k"], bounds={"k": (0.5, 2.0)}, fit_x0=["x"]).fit(
            data, x0={"x": 0.0, "z": 0.0})
    assert free.at_bounds == () and free.status == "Solve_Succeeded"


# ---------------------------------------------------------------------------------------------- free run
def test_simulate_model_is_the_plants_rk4_stepper_under_zero_order_hold():
    plant, data = plants.two_tanks(), tank_data(60)
    step = plant.stepper(1.0, "rk4", 3)
    x, ref = np.array([1.0, 2.5]), []
    for uk in data.u:
        ref.append(x[1])
        x = np.asarray(step(x, uk, plant.param_vector()), dtype=float).ravel()
    got = free_run(plant, data, {"h1": 1.0, "h2": 2.5}, substeps=3)
    assert got.shape == (60, 1)
    np.testing.assert_allclose(got[:, 0], ref, rtol=1e-12, atol=0)
    capped = free_run(plant, data, [1.0, 2.5], substeps=3,
                            measurement=lambda x, p: {"h2": ca.fmin(x.h2, 2.6)})
    np.testing.assert_allclose(capped[:, 0], np.minimum(ref, 2.6), rtol=1e-12)


def test_estimate_initial_state_uses_only_its_window():
    data = tank_data(100, x0={"h1": 3.0, "h2": 1.0})
    x0 = estimate_initial_state(plants.two_tanks(), data.window(0, 50), substeps=4)
    assert x0["h1"] == pytest.approx(3.0, rel=1e-3) and x0["h2"] == pytest.approx(1.0, rel=1e-3)


def test_held_out_data_stop_the_fit_at_its_best_iterate():
    data = tank_data(400)
    est, held = data.window(0, 300), data.window(300)        # held directly follows est (t0 = 300)
    fit = GreyBoxModel(off_start(), ["k1", "k2"], substeps=4).fit(est, validation=held)
    assert fit.best_iteration is not None and fit.best_iteration <= fit.iterations
    assert fit.values["k1"] == pytest.approx(0.6, rel=5e-3)
    # held-out data of another plant: the start is their best, so the fit stops there
    other = Dataset(u=held.u, y=cvodes_outputs(off_start(), held.u, {"h1": 1.5, "h2": 2.0}, 1.0), sample_time=1.0,
                    input_names=["u"], output_names=["h2"])
    with warnings.catch_warnings():
        warnings.simplefilter("error")        # an early stop is asked for: no warning
        stopped = GreyBoxModel(off_start(), ["k1", "k2"], substeps=4, patience=3, fit_x0=False).fit(
            est, validation=other, x0={"h1": 1.5, "h2": 2.0})
    assert stopped.stopped_early and stopped.best_iteration == 0 and not stopped.converged
    assert stopped.values["k1"] == pytest.approx(0.78) and stopped.iterations == 3


def test_a_fit_that_does_not_converge_warns_and_says_so():
    with pytest.warns(FitWarning, match="did not converge.*Maximum_Iterations_Exceeded"):
        fit = GreyBoxModel(off_start(), ["k1", "k2"], solver_options={"max_iter": 2}).fit(tank_data())
    assert not fit.converged and fit.status == "Maximum_Iterations_Exceeded" and fit.iterations == 2


def test_a_measurement_map_may_name_outputs_that_are_not_states():
    data = tank_data(150)
    renamed = Dataset(u=data.u, y=2.0 * data.y, sample_time=1.0, input_names=["u"], output_names=["level"])
    fit = GreyBoxModel(off_start(), ["k1", "k2"], substeps=4, measurement=lambda x, p: {"level": 2 * x.h2}).fit(renamed)
    assert fit.values["k2"] == pytest.approx(0.5, rel=5e-3)
    np.testing.assert_allclose(fit.simulate(renamed), renamed.y, atol=2e-3)


def test_solver_options_take_ipopt_names_with_or_without_their_prefix(small):
    with pytest.warns(FitWarning, match="Maximum_Iterations_Exceeded"):
        GreyBoxModel(off_start(), ["k1"], solver_options={"ipopt.max_iter": 1}).fit(small)
    with pytest.warns(FitWarning, match="Maximum_Iterations_Exceeded"):
        GreyBoxModel(off_start(), ["k1"], solver_options={"ipopt": {"max_iter": 1}}).fit(small)
    with pytest.raises(FitError, match="no_such_option"):
        GreyBoxModel(off_start(), ["k1"], solver_options={"no_such_option": 1}).fit(small)


# ---------------------------------------------------------------------------------------------- bad input
@pytest.fixture(scope="module")
def small():
    return tank_data(40)


@pytest.mark.parametrize("kwargs, match", [
    (dict(params=["k9"]), r"no parameter\(s\) \['k9'\].*'s1', 's2', 'k1', 'k2'"),
    (dict(params=[]), "params is empty"),
    (dict(params=["k1", "k1"]), "twice"),
    (dict(params=["k1"], bounds={"k2": (0, 1)}), r"bounds given for \['k2'\], which are not fitted"),
    (dict(params=["k1"], bounds={"k1": (0.0, 0.5)}), r"starting value k1 = 0.6 lies outside its bounds \[0, 0.5\]"),
    (dict(params=["k1"], bounds={"k1": (1.0, 0.0)}), "lower <= upper"),
    (dict(params=["k1"], measurement=lambda x, p: {"level": x.h2}), r"\['level'\] are not in the data"),
    (dict(params=["k1"], fit_x0=["h3"]), r"fit_x0 names \['h3'\]"),
    (dict(params=["k1"], x0={"h3": 1.0}), r"x0 names \['h3'\]"),
    (dict(params=["k1"], regularization=-1.0), "regularization weights must be finite and >= 0"),
    (dict(params=["k1"], prior={"k2": 0.0}), r"prior given for \['k2'\]"),
    (dict(params=["k1"], substeps=0), "substeps must be an integer >= 1"),
    (dict(params=["k1"], patience=0), "patience must be an integer >= 1"),
])
def test_bad_settings_are_clear_errors(small, kwargs, match):
    settings = dict(kwargs)
    starts = {k: settings.pop(k) for k in ("x0",) if k in settings}   # the data's initial-state guess goes to fit
    with pytest.raises(FitError, match=match):
        GreyBoxModel(plants.two_tanks(), **settings).fit(small, **starts)


def test_bad_data_are_clear_errors(small):
    with pytest.raises(DataError, match="NaN"):
        Dataset(u=[1.0, np.nan], y=[0.0, 1.0], sample_time=1.0, input_names=["u"], output_names=["h2"])
    renamed = Dataset(u=small.u, y=small.y, sample_time=1.0, input_names=["u"], output_names=["level"])
    with pytest.raises(DataError, match="do not match plant 'two_tanks'"):
        GreyBoxModel(plants.two_tanks(), ["k1"]).fit(renamed)
    with pytest.raises(FitError, match="Dataset"):
        GreyBoxModel(plants.two_tanks(), ["k1"]).fit(small.u)


# ---------------------------------------------------------------------------------------------- cascaded tanks
@pytest.fixture(scope="module")
def fit_cache(tmp_path_factory):
    """The session's fit cache: the identification study's ladder is the same fits (trained once)."""
    yield from session_fit_cache(tmp_path_factory)


@pytest.fixture(scope="module")
def cascaded(fit_cache):
    """The ladder fitted on the estimation record, with every way to the validation record blocked."""
    est, val = datasets.cascaded_tanks()

    def blocked(*args, **kwargs):
        raise AssertionError("the fit tried to load the benchmark's records")

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(datasets, "cascaded_tanks", blocked)
        mp.setattr("pandas.read_csv", blocked)
        fits = ct.fit_cascaded_tanks_ladder(est, cache=True)
    return est, val, fits


def test_cascaded_tanks_grey_box_beats_the_published_nlss2_on_validation(cascaded):
    est, val, fits = cascaded
    assert list(fits) == list(ct.CASCADED_TANKS_LEVELS)
    assert all(f.converged and f.time_s < 60 for f in fits.values())
    full = fits["full"]
    check = full.validate(val, warmup=50)
    assert check.rmse["h2"] < 0.35 and check.rmse_all["h2"] < 0.35       # NLSS2 (published): 0.343 V
    est_rmse = [f.rmse["h2"] for f in fits.values()]                     # richer, warm-started: never worse
    assert all(b <= a + 1e-6 for a, b in zip(est_rmse, est_rmse[1:]))
    assert set(full.values) == set(ct.cascaded_tanks_params("full")) and len(full.values) == 9


def test_the_validation_warm_up_only_sets_the_initial_state(cascaded):
    _, val, fits = cascaded
    model = fits["full"]
    scrambled = Dataset(u=val.u, y=np.concatenate([val.y[:50], val.y[50:][::-1]]), sample_time=val.sample_time,
                        input_names=val.input_names, output_names=val.output_names)
    a, b = model.validate(val), model.validate(scrambled)
    assert a.x0 == b.x0                                                  # estimated on samples 0..49 only
    np.testing.assert_array_equal(a.y, b.y)
    same = validate_model(model.plant, val, warmup=50, measurement=ct.cascaded_tanks_measurement)
    assert same.rmse == a.rmse and same.warmup == 50


def test_fit_cascaded_tanks_is_the_last_rung_and_deterministic(cascaded):
    est, _, fits = cascaded
    first = ct.fit_cascaded_tanks(est, levels=["saturation"])
    assert first.values == fits["saturation"].values
    with pytest.raises(ValueError, match="unknown cascaded-tanks model level 'tiny'"):
        ct.cascaded_tanks_model("tiny")
