"""The fit convention (every model's ``fit(data)`` returns a FitReport) and the disk cache of trained
models: a second fit with the same key loads (identical predictions, nothing solved), a changed
setting or datum retrains, a corrupt or stale entry is rebuilt, the folder follows the environment."""

import threading

import numpy as np
import pytest
from scipy.signal import lfilter

from mfpc_casadi import plants
from mfpc_casadi.learning import cache, grey_box
from mfpc_casadi.learning.arx import ArxFit, ArxModel
from mfpc_casadi.learning.dataset import Dataset
from mfpc_casadi.learning.grey_box import GreyBoxFit, GreyBoxModel, free_run
from mfpc_casadi.learning.neural import NeuralFit, NeuralStateSpace
from mfpc_casadi.learning.report import FitReport


def tank_data(n=80, shift=0.0):
    u = np.repeat([1.0, 0.3, 0.7, 0.5], n // 4)[:, None]
    blank = Dataset(u=u, y=np.zeros((n, 1)), sample_time=2.0, input_names=["u"], output_names=["h2"])
    y = free_run(plants.two_tanks(), blank, {"h1": 2.0, "h2": 2.5}, substeps=2)
    y[-1, 0] += shift
    return Dataset(u=u, y=y, sample_time=2.0, input_names=["u"], output_names=["h2"])


@pytest.fixture
def folder(tmp_path, monkeypatch):
    monkeypatch.setenv(cache.CACHE_ENV, str(tmp_path / "fits"))
    return tmp_path / "fits"


@pytest.fixture
def solves(monkeypatch):
    """Counts the grey-box NLP solves (every fit, neural ones included, goes through one)."""
    calls = []
    real = grey_box._solve

    def counted(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(grey_box, "_solve", counted)
    return calls


def tanks_model(**settings):
    return GreyBoxModel(plants.two_tanks().with_params(k2=0.4), ["k2"], substeps=2, bounds={"k2": (0.1, 2.0)},
                        **settings)


# ---------------------------------------------------------------------------------------------- the convention
@pytest.mark.filterwarnings("ignore:the fit of:mfpc_casadi.learning.grey_box.FitWarning")   # 3 iterations
def test_every_model_fit_returns_a_fit_report_with_the_same_fields():
    data = tank_data()
    grey = tanks_model().fit(data)
    u = np.random.default_rng(0).standard_normal(200)
    siso = Dataset(u=u, y=lfilter([0.0, 0.5], [1.0, -0.8], u), sample_time=1.0, input_names=["u"],
                   output_names=["y"])
    arx = ArxModel(1, 1, offset="none").fit(siso)
    nn = NeuralStateSpace(1, 2, input_names=["u"], output_names=["h2"], solver_options={"max_iter": 3}).fit(data)
    for report, kind in ((grey, GreyBoxFit), (arx, ArxFit), (nn, NeuralFit)):
        assert isinstance(report, FitReport) and isinstance(report, kind)
        assert report.plant is not None and report.n_samples > 0 and report.time_s > 0
        assert set(report.rmse) == set(report.plant.output_names)
    assert grey.values["k2"] == pytest.approx(0.5, rel=1e-6) and nn.values == {**nn.result.values}
    assert arx.values == {"a1": pytest.approx(-0.8), "b1": pytest.approx(0.5)}
    # ARX's rmse is the free run over the fitting data from its first `order` outputs (here exact data: ~0)
    free = arx.free_run(siso.u, siso.y[:1, 0])
    assert arx.rmse["y"] == pytest.approx(float(np.sqrt(np.mean((free - siso.y[:, 0]) ** 2))), abs=1e-15)
    assert arx.rmse["y"] < 1e-9 and arx.n_samples == 200


def test_arx_without_a_continuous_realization_reports_no_plant_and_still_validates():
    u = np.random.default_rng(1).standard_normal(300)
    siso = Dataset(u=u, y=lfilter([0.0, 0.0, 0.4], [1.0, -0.5], u), sample_time=1.0, input_names=["u"],
                   output_names=["y"])
    fit = ArxModel(1, 1, 2, offset="none").fit(siso)     # delay 2 > na = 1: a pole at z = 0
    assert fit.plant is None
    check = fit.validate(siso, warmup=5)
    expected = fit.free_run(siso.u, siso.y[:5, 0])
    np.testing.assert_array_equal(check.y[:, 0], expected)
    assert check.rmse["y"] == pytest.approx(float(np.sqrt(np.mean((expected[5:] - siso.y[5:, 0]) ** 2))))


# ---------------------------------------------------------------------------------------------- the cache
def test_a_second_grey_box_fit_with_the_same_key_loads_identically(folder, solves):
    data = tank_data()
    first = tanks_model().fit(data, cache=True)
    assert len(solves) == 1 and len(list(folder.glob("*.npz"))) == 1
    again = tanks_model().fit(data, cache=True)
    assert len(solves) == 1                                           # loaded: nothing solved
    assert again.values == first.values and again.x0 == first.x0 and again.time_s == first.time_s
    assert (again.status, again.iterations, again.rmse) == (first.status, first.iterations, first.rmse)
    assert again.std_errors == first.std_errors and again.initial_states == first.initial_states
    np.testing.assert_array_equal(again.simulate(data), first.simulate(data))   # identical predictions
    assert again.plant.params == first.plant.params


@pytest.mark.parametrize("change", ["setting", "data", "start", "plant", "cache off"])
def test_a_changed_setting_or_datum_retrains(folder, solves, change):
    data = tank_data()
    tanks_model().fit(data, cache=True)
    if change == "setting":
        tanks_model(regularization=1e-6).fit(data, cache=True)
    elif change == "data":
        tanks_model().fit(tank_data(shift=1e-9), cache=True)
    elif change == "start":
        tanks_model().fit(data, x0={"h1": 2.1}, cache=True)
    elif change == "plant":
        GreyBoxModel(plants.two_tanks().with_params(k2=0.4, k1=0.6000001), ["k2"], substeps=2,
                     bounds={"k2": (0.1, 2.0)}).fit(data, cache=True)
    else:
        tanks_model().fit(data)
    assert len(solves) == 2
    assert len(list(folder.glob("*.npz"))) == (1 if change == "cache off" else 2)


def test_a_corrupt_or_stale_entry_is_rebuilt_not_trusted(folder, solves):
    data = tank_data()
    first = tanks_model().fit(data, cache=True)
    entry, = folder.glob("*.npz")
    entry.write_bytes(b"not an npz")                                   # corrupt
    rebuilt = tanks_model().fit(data, cache=True)
    assert len(solves) == 2 and rebuilt.values == first.values
    other = tanks_model(regularization=1e-6).fit(data, cache=True)     # a second entry...
    stale, = [p for p in folder.glob("*.npz") if p != entry]
    entry.write_bytes(stale.read_bytes())                              # ...copied under the first one's key
    again = tanks_model().fit(data, cache=True)
    assert len(solves) == 4 and again.values == first.values and other.values != {}
    tanks_model().fit(data, cache=True)
    assert len(solves) == 4                                            # the rebuilt entry is good


def test_concurrent_fits_of_one_key_train_once(folder, solves):
    """The second fitter waits on the entry's lock, then loads (processes alike: flock)."""
    data, reports = tank_data(), []
    workers = [threading.Thread(target=lambda: reports.append(tanks_model().fit(data, cache=True))) for _ in range(2)]
    for w in workers:
        w.start()
    for w in workers:
        w.join()
    assert len(solves) == 1 and reports[0].values == reports[1].values
    assert reports[0].time_s == reports[1].time_s                       # the second is the first, loaded


def test_the_cache_folder_follows_the_environment(tmp_path, monkeypatch):
    monkeypatch.delenv(cache.CACHE_ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache.cache_folder() == tmp_path / "xdg" / "mfpc_casadi" / "fits"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cache.cache_folder() == tmp_path / "home" / ".cache" / "mfpc_casadi" / "fits"
    for off in ("0", "off", "OFF", ""):
        monkeypatch.setenv(cache.CACHE_ENV, off)
        assert cache.cache_folder() is None
    monkeypatch.setenv(cache.CACHE_ENV, "0")
    tanks_model().fit(tank_data(), cache=True)
    assert not (tmp_path / "home" / ".cache").exists()


def test_a_measurement_enters_the_key_by_its_expression(folder, solves):
    renamed = Dataset(u=tank_data().u, y=2 * tank_data().y, sample_time=2.0, input_names=["u"],
                      output_names=["level"])
    tanks_model(measurement=lambda x, p: {"level": 2 * x.h2}).fit(renamed, cache=True)
    tanks_model(measurement=lambda x, p: {"level": x.h2 * 2}).fit(renamed, cache=True)   # the same expression
    assert len(solves) == 1
    tanks_model(measurement=lambda x, p: {"level": 2.0001 * x.h2}).fit(renamed, cache=True)
    assert len(solves) == 2


def test_a_part_the_key_cannot_hold_is_refused_by_name():
    class Opaque:
        pass

    with pytest.raises(cache.CacheKeyError, match="Opaque"):
        cache.fit_key("grey-box", {"x": [1.0, Opaque()]})
    key = cache.fit_key("grey-box", {"x": [1.0, 2.0]})
    assert key == cache.fit_key("grey-box", {"x": (1.0, 2.0)}) != cache.fit_key("grey-box", {"x": [1.0, 2.0000001]})


@pytest.mark.filterwarnings("ignore:the fit of:mfpc_casadi.learning.grey_box.FitWarning")   # 5 iterations
def test_a_neural_model_is_trained_once_then_loaded_with_the_same_weights(folder, solves):
    data = tank_data()

    def model(seed=0):
        return NeuralStateSpace(1, 2, input_names=["u"], output_names=["h2"], seed=seed,
                                solver_options={"max_iter": 5})

    first_model = model()
    first = first_model.fit(data, cache=True)
    loaded_model = model()
    loaded = loaded_model.fit(data, cache=True)
    assert len(solves) == 1
    assert loaded.weights == first.weights and loaded_model.plant is loaded.plant
    assert loaded.normalization == first.normalization and loaded.result.status == first.result.status
    np.testing.assert_array_equal(loaded.simulate(data), first.simulate(data))
    model(seed=1).fit(data, cache=True)                               # other initial weights: retrained
    assert len(solves) == 2
