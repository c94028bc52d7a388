"""Dataset (mfpc_casadi/learning/dataset.py) and the bundled datasets (mfpc_casadi/learning/data)."""

import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.learning import data as datasets
from mfpc_casadi.learning.dataset import DataError, Dataset


def small(n=6, **kwargs):
    return Dataset(u=np.arange(n, dtype=float), y=10.0 + np.arange(n), sample_time=2.0, input_names=["u"],
                   output_names=["h2"], **kwargs)


# ---------------------------------------------------------------------- construction
def test_construction_shapes_names_and_time_axis():
    data = Dataset(u=np.ones((4, 2)), y=[1.0, 2.0, 3.0, 4.0], sample_time=0.5, input_names=["Tc", "F"],
                   output_names="c", units={"c": "mol/L"}, name="run", source="test", t0=1.0)
    assert data.u.shape == (4, 2) and data.y.shape == (4, 1) and len(data) == 4
    assert data.input_names == ("Tc", "F") and data.output_names == ("c",)
    np.testing.assert_array_equal(data.t, [1.0, 1.5, 2.0, 2.5])
    assert data.units == {"c": "mol/L"} and "run: 4 samples every 0.5" in repr(data)
    with pytest.raises(ValueError):
        data.u[0, 0] = 5.0  # read-only arrays


def test_from_arrays_reads_the_sample_time_and_t0():
    data = Dataset.from_arrays([10.0, 10.5, 11.0], [1, 2, 3], [4, 5, 6], ["u"], ["y"])
    assert data.sample_time == 0.5 and data.t0 == 10.0


def test_from_csv_with_a_time_column_and_with_a_sample_time(tmp_path):
    path = tmp_path / "run.csv"
    path.write_text("time,pump,level,other\n0,1.0,5.0,9\n4,1.5,5.1,9\n8,2.0,5.3,9\n12,2.0,5.6,9\n")
    timed = Dataset.from_csv(path, inputs=["pump"], outputs=["level"], time="time",
                             input_names=["u"], output_names=["h2"])
    assert timed.sample_time == 4.0 and timed.name == "run" and timed.input_names == ("u",)
    np.testing.assert_array_equal(timed.y[:, 0], [5.0, 5.1, 5.3, 5.6])
    np.testing.assert_array_equal(timed.u[:, 0], [1.0, 1.5, 2.0, 2.0])
    untimed = Dataset.from_csv(path, inputs=["pump"], outputs=["level"], sample_time=4.0)
    assert untimed.output_names == ("level",) and untimed.sample_time == 4.0
    np.testing.assert_array_equal(untimed.y, timed.y)
    with pytest.raises(DataError, match="no column\\(s\\) \\['flow'\\]"):
        Dataset.from_csv(path, inputs=["flow"], outputs=["level"], sample_time=4.0)
    with pytest.raises(DataError, match="not both or neither"):
        Dataset.from_csv(path, inputs=["pump"], outputs=["level"])
    with pytest.raises(DataError, match="not both or neither"):
        Dataset.from_csv(path, inputs=["pump"], outputs=["level"], time="time", sample_time=4.0)


def test_from_csv_rejects_a_non_uniform_time_axis(tmp_path):
    path = tmp_path / "gap.csv"
    path.write_text("t,u,y\n0,1,1\n1,1,1\n2,1,1\n3.5,1,1\n4.5,1,1\n")
    with pytest.raises(DataError, match="not uniform: step 2 is 1.5, the median step is 1"):
        Dataset.from_csv(path, inputs=["u"], outputs=["y"], time="t")


def test_from_result_of_a_short_run():
    scenario = plants.two_tanks_scenario(duration=1.0)
    res = mc.simulate(plants.two_tanks(), mc.ConstantInput(), scenario, seed=2)
    data = Dataset.from_result(res)
    assert len(data) == 10 and data.sample_time == pytest.approx(0.1)
    assert data.input_names == ("u",) and data.output_names == ("h2",)
    np.testing.assert_array_equal(data.y, res.y_meas[:-1])
    np.testing.assert_array_equal(data.u, res.u[:-1])
    true = Dataset.from_result(res, measured=False)
    np.testing.assert_array_equal(true.y, res.y_true[:-1])
    assert "two_tanks" in data.source and "seed 2" in data.source
    data.check_against(plants.two_tanks())


# ---------------------------------------------------------------------- views
def test_split_and_window():
    data = small(10)
    first, rest = data.split(0.7)
    assert (len(first), len(rest)) == (7, 3) and rest.t0 == 0.0
    np.testing.assert_array_equal(rest.u[:, 0], [7.0, 8.0, 9.0])
    part = data.window(2, 5)
    assert len(part) == 3 and part.t0 == 4.0
    np.testing.assert_array_equal(part.y[:, 0], [12.0, 13.0, 14.0])
    assert len(data.window(-2)) == 2 and data.window(-2).t0 == 16.0
    with pytest.raises(DataError, match="is empty"):
        data.window(5, 5)
    for bad in (0.0, 1.0, 1.5):
        with pytest.raises(DataError, match="must lie in \\(0, 1\\)"):
            data.split(bad)
    with pytest.raises(DataError, match="leaves an empty part"):
        small(2).split(0.1)


def test_inputs_for_a_plant_and_to_frame():
    data = Dataset(u=np.c_[np.ones(3), 2 * np.ones(3)], y=np.zeros((3, 1)), sample_time=1.0,
                   input_names=["F", "Tc"], output_names=["c"])
    assert data.inputs_for(plants.cstr())[0].tolist() == [2.0, 1.0]  # the plant's order: Tc, F
    assert list(data.to_frame().columns) == ["time", "F", "Tc", "c"]


# ---------------------------------------------------------------------- errors
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_values_are_rejected_with_their_position(bad):
    y = np.arange(5.0)
    y[3] = bad
    with pytest.raises(DataError, match="1 NaN or infinite value\\(s\\), the first at sample 3, column 0"):
        Dataset(u=np.ones(5), y=y, sample_time=1.0, input_names=["u"], output_names=["y"])


def test_inputs_and_outputs_of_different_lengths():
    with pytest.raises(DataError, match="inputs have 5 samples and outputs 4"):
        Dataset(u=np.ones(5), y=np.ones(4), sample_time=1.0, input_names=["u"], output_names=["y"])
    with pytest.raises(DataError, match="the time axis has 3 instants and the inputs 4 samples"):
        Dataset.from_arrays([0, 1, 2], np.ones(4), np.ones(4), ["u"], ["y"])


@pytest.mark.parametrize("t, match", [
    ([0.0, 1.0, 2.0, 4.0], "not uniform: step 2 is 2"),
    ([0.0, 1.0, 1.0, 2.0], "not uniform"),
    ([3.0, 2.0, 1.0, 0.0], "must increase"),
    ([0.0, np.nan, 2.0, 3.0], "NaN or infinite"),
])
def test_bad_time_axes(t, match):
    with pytest.raises(DataError, match=match):
        Dataset.from_arrays(t, np.ones(4), np.ones(4), ["u"], ["y"])


@pytest.mark.parametrize("ts", [0.0, -1.0, np.nan, np.inf, "4", True])
def test_bad_sample_times(ts):
    with pytest.raises(DataError, match="sample_time must be a finite number > 0"):
        Dataset(u=np.ones(3), y=np.ones(3), sample_time=ts, input_names=["u"], output_names=["y"])


def test_bad_names_and_shapes():
    with pytest.raises(DataError, match="1 input name\\(s\\) \\['u'\\] for 2 input column\\(s\\)"):
        Dataset(u=np.ones((3, 2)), y=np.ones(3), sample_time=1.0, input_names=["u"], output_names=["y"])
    with pytest.raises(DataError, match="input names must be distinct"):
        Dataset(u=np.ones((3, 2)), y=np.ones(3), sample_time=1.0, input_names=["u", "u"], output_names=["y"])
    with pytest.raises(DataError, match="non-empty"):
        Dataset(u=np.ones((0, 1)), y=np.ones((0, 1)), sample_time=1.0, input_names=["u"], output_names=["y"])
    with pytest.raises(DataError, match="must be numbers"):
        Dataset(u=["a", "b"], y=np.ones(2), sample_time=1.0, input_names=["u"], output_names=["y"])


def test_names_not_matching_a_plant():
    tanks = plants.two_tanks()
    for inputs, outputs in ((["pump"], ["h2"]), (["u"], ["level"])):
        data = Dataset(u=np.ones(3), y=np.ones(3), sample_time=1.0, input_names=inputs, output_names=outputs,
                       name="lab")
        with pytest.raises(DataError, match="data lab do not match plant 'two_tanks'.*Rename the columns"):
            data.check_against(tanks)
    partial = Dataset(u=np.ones(3), y=np.ones(3), sample_time=1.0, input_names=["Tc"], output_names=["c"])
    with pytest.raises(DataError, match="plant inputs \\['Tc', 'F'\\]"):
        partial.check_against(plants.cstr())  # the plant's input F is missing from the data


# ---------------------------------------------------------------------- bundled data
def test_cascaded_tanks_records():
    est, val = datasets.cascaded_tanks()
    for data, label in ((est, "estimation"), (val, "validation")):
        assert data.u.shape == (1024, 1) and data.y.shape == (1024, 1)
        assert data.sample_time == 4.0 and data.t0 == 0.0 and data.t[-1] == 4092.0
        assert data.input_names == ("u",) and data.output_names == ("h2",)
        assert data.name == f"cascaded_tanks-{label}" and "Schoukens" in data.source
        assert data.units == {"u": "V", "h2": "V", "time": "s"}
        assert 0.0 <= data.u.min() and data.u.max() <= 10.5
        assert 0.0 <= data.y.min() and data.y.max() <= datasets.CASCADED_TANKS_SENSOR_MAX + 1e-12
        assert np.sum(data.y >= datasets.CASCADED_TANKS_SENSOR_MAX) > 10  # the sensor's saturation is in the data
    assert est.u[0, 0] == 3.2567 and val.y[0, 0] == 4.9728  # the file's first row
    assert not np.array_equal(est.u, val.u)
    est.check_against(plants.two_tanks())  # named after the two-tank plant's input and output
