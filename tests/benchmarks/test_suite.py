"""The suite's runner and leaderboard on reduced sizes: rows, reasons, held-out seeds, resume."""

import dataclasses
import json

import numpy as np
import pytest

from mfpc_casadi.benchmarks import SIZES, Benchmark, SuiteError, cases, run_benchmark, run_benchmarks
from mfpc_casadi.benchmarks.families import FAMILIES, family, inapplicable
from mfpc_casadi.benchmarks.leaderboard import COLUMNS, Leaderboard, run_scores
from mfpc_casadi.benchmarks.suite import TUNING_SEED, load_table


@pytest.fixture
def registered(monkeypatch):
    """Register a variant of a case for one test (the builders look cases up by name)."""
    def add(bench: Benchmark) -> str:
        cases.names()  # discover first, so the variant is not overwritten
        monkeypatch.setitem(cases._REGISTRY, bench.name, bench)
        return bench.name
    return add


def test_every_family_builds_on_a_case_from_its_starting_point():
    for fam_name in FAMILIES:
        assert inapplicable("two_tanks", fam_name) is None
        fam = family("two_tanks", fam_name)
        controller = fam.make(**fam.hand)
        assert controller is not None
        for key, value in fam.hand.items():   # the starting point is inside its space
            dim = fam.space[key]
            assert value in dim if isinstance(dim, list) else dim[0] <= value <= dim[1]


def test_the_loops_take_the_signs_of_the_plant():
    pi = family("cstr", "PI")
    loops = pi.make(**pi.hand).loops
    assert all(lp.kp < 0 for lp in loops)          # both CSTR gains are negative


def test_heol_on_a_plant_that_is_not_flat_says_why():
    why = inapplicable("ph_neutralization", "HEOL")
    assert why.startswith("not flat in the controlled outputs") and cases.get("ph_neutralization").not_flat in why


def test_loops_the_coupling_check_refuses_say_why(registered):
    nmp = cases.get("quadruple_tank_nmp")
    diagonal = registered(dataclasses.replace(nmp, name="quadruple_tank_nmp_diagonal",
                                              loops=(("h1", "v1"), ("h2", "v2"))))
    for fam_name in ("PI", "iP", "MFPC"):
        why = inapplicable(diagonal, fam_name)
        assert "coupling check refuses" in why and "lambda(h1<-v1)" in why
    assert inapplicable(diagonal, "NMPC") is None
    assert inapplicable("quadruple_tank_nmp", "PI") is None   # the RGA's pairing is accepted


def test_a_quick_benchmark_gives_one_row_per_family_with_held_out_seeds():
    result = run_benchmark("two_tanks", SIZES["quick"], families=["PI", "iP"], progress=False)
    board = Leaderboard.from_results([result], SIZES["quick"], 1.0)
    t = board.table
    assert list(t.columns) == list(COLUMNS)
    assert t["controller"].tolist() == ["PI", "iP"] and t["applies"].all()
    assert sorted(t["rank"]) == [1, 2]
    bench = cases.get("two_tanks")
    assert (t["runs"] == 1).all()                                   # quick: the nominal plant only
    assert set(result.comparison.table["seed"]) == {0} and TUNING_SEED not in SIZES["quick"].seeds
    # the scores are the IAE over the set-point span, summed, medians per family
    scores = run_scores(result.comparison, bench)
    mine = result.comparison.table["controller"] == "PI"
    expected = result.comparison.table.loc[mine, "h2.iae"] / 3.0
    assert np.allclose(scores[mine], expected)
    assert t.loc[0, "iae_median"] == pytest.approx(float(np.median(expected)))


def test_a_row_that_cannot_apply_is_never_blank():
    result = run_benchmark("ph_neutralization", SIZES["quick"], families=["HEOL", "PI"], progress=False)
    board = Leaderboard.from_results([result], SIZES["quick"], 1.0)
    heol = board.table[board.table["controller"] == "HEOL"].iloc[0]
    assert not heol["applies"] and heol["reason"].startswith("not flat")
    md = board.markdown()
    assert cases.get("ph_neutralization").title in md and "not flat" in md


def test_a_full_run_tunes_with_the_budget_resumes_from_its_store_and_feeds_quick(tmp_path):
    short = dataclasses.replace(cases.get("two_tanks"), duration=60.0)
    kwargs = dict(size="full", families=["PI"], budget=2, seeds=[0], progress=False, store=tmp_path / "store")
    with pytest.MonkeyPatch.context() as mp:
        cases.names()
        mp.setitem(cases._REGISTRY, "two_tanks", short)
        first = run_benchmarks(["two_tanks"], out=tmp_path / "out", **kwargs)
        again = run_benchmarks(["two_tanks"], **kwargs)
    row = first.table.iloc[0]
    assert row["settings"] == "tuned here" and row["trials"] == 2
    assert again.results[0].comparison.reused_runs == len(again.results[0].comparison.table)
    assert again.table["iae_median"].tolist() == first.table["iae_median"].tolist()
    table = load_table(tmp_path / "out" / "tuned_settings.json")
    assert table["budget"] == 2 and table["tuning_seed"] == TUNING_SEED and table["date"]
    params = table["settings"]["two_tanks"]["PI"]["params"]
    assert params == first.results[0].settings["PI"].params
    quick = run_benchmark("two_tanks", SIZES["quick"], families=["PI"], table=table, progress=False)
    assert quick.settings["PI"].source == "table" and quick.settings["PI"].params == params
    for name in ("leaderboard.csv", "leaderboard.md", "two_tanks.png", "tuned_settings.json"):
        assert (tmp_path / "out" / name).is_file()
    json.loads((tmp_path / "out" / "tuned_settings.json").read_text())


@pytest.mark.parametrize("kwargs, match", [
    ({"size": "huge"}, "unknown size 'huge'"),
    ({"families": ["PID"]}, "unknown famil"),
    ({"budget": 0}, "budget must be"),
    ({"seeds": [TUNING_SEED]}, "without the tuning's seed"),
])
def test_bad_settings_are_refused_before_any_run(kwargs, match):
    with pytest.raises(SuiteError, match=match):
        run_benchmarks(["two_tanks"], progress=False, **kwargs)


def test_an_unknown_benchmark_names_the_known_ones():
    with pytest.raises(SuiteError, match="known: .*two_tanks"):
        run_benchmarks(["nope"])
