"""Every registered benchmark: its definition fits its plant, its scenarios build and it pickles."""

import pickle

import pytest

from mfpc_casadi.benchmarks import NOMINAL, Benchmark, BenchmarkError, cases
from mfpc_casadi.benchmarks.cases import UnknownBenchmarkError


@pytest.mark.parametrize("name", cases.names())
def test_each_benchmark_fits_its_plant(name):
    bench = cases.get(name)
    bench.check()
    assert bench.reference and bench.title and bench.what_it_tests
    grid = bench.grid(quick=True)
    assert NOMINAL in grid and len(grid) == 1 + len(bench.mismatch)
    for label, scenario in grid.items():
        assert scenario.true_plant.params == bench.true_plant(label).params
    again = pickle.loads(pickle.dumps(bench))
    assert again.name == name and again.plant().params == bench.plant().params


def test_an_unknown_benchmark_names_the_known_ones():
    with pytest.raises(UnknownBenchmarkError, match="known: .*two_tanks"):
        cases.get("nope")


def test_a_benchmark_without_flatness_says_why():
    bench = cases.get("two_tanks")
    fields = {f: getattr(bench, f) for f in bench.__dataclass_fields__}
    with pytest.raises(BenchmarkError, match="not_flat"):
        Benchmark(**{**fields, "flat_outputs": None, "not_flat": ""})


def test_an_operating_point_off_the_steady_state_is_refused():
    bench = cases.get("two_tanks")
    fields = {f: getattr(bench, f) for f in bench.__dataclass_fields__}
    with pytest.raises(BenchmarkError, match="not a steady state"):
        Benchmark(**{**fields, "operating_point": {**bench.operating_point, "h2": 4.0}}).check()
