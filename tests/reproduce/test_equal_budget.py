"""The equal-budget studies: every family tuned with the same budget, the winners on the mismatch grid."""

import functools

import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.reproduce import equal_budget, families, robustness, studies

TINY = robustness.Size(nabla=(0.0, 0.2), noise=(0.0, 0.1), seeds=2, f0_step=(0.1,), mismatch=(0.0, 0.2), budget=2)


@pytest.fixture(scope="module")
def cstr_tuned():
    return equal_budget.run_cstr_tuned(TINY, progress=False)


def test_every_family_gets_the_same_budget_from_its_hand_tuning(cstr_tuned):
    tunings = cstr_tuned.tunings
    assert list(tunings) == list(families.families("cstr"))
    for name, t in tunings.items():
        assert t.budget == 2 and len(t.trials) == 2 and t.sampler_seed == 0
        hand = families.families("cstr")[name].hand
        assert {k: t.trials.iloc[0][k] for k in hand} == pytest.approx(hand)  # the first trial is the hand tuning
        assert t.value <= t.trials.iloc[0]["value"]


def test_the_hand_trial_scores_the_hand_controller_on_the_tuning_scenarios(cstr_tuned):
    """Recomputed here: the PI's first trial is the mean over the exact-model scenarios of
    IAE_c / c_sp + IAE_h / h_sp (the CSTR's set-points are constant: their magnitudes scale)."""
    grid, axes = robustness.cstr_grid(TINY.f0_step, (0.0,))
    fam = families.families("cstr")["PI"]
    runs = mc.compare(plants.cstr(), {"PI": fam.factory()}, grid, seeds=[equal_budget.TUNING_SEED],
                      progress=False).table
    op = plants.cstr_operating_point()
    expected = np.mean(runs["c.iae"] / op["c"] + runs["h.iae"] / op["h"])
    assert cstr_tuned.tunings["PI"].trials.iloc[0]["value"] == pytest.approx(expected, rel=1e-9)


def test_the_winners_run_on_the_whole_grid_including_the_held_out_mismatch(cstr_tuned):
    t = cstr_tuned.table
    assert sorted(t["controller"].unique()) == sorted(families.families("cstr"))
    assert sorted(t["dH_error"].unique()) == [0.0, 0.2] and len(t) == 6 * 4
    # the evaluation of a winner is its factory's run: the PI on one held-out scenario, again
    name = next(s for s in t["scenario"].unique() if "dH=+20%" in s and "k0=+0%" in s)
    grid, _ = robustness.cstr_grid(TINY.f0_step, TINY.mismatch)
    again = mc.compare(plants.cstr(), {"PI": cstr_tuned.tunings["PI"].factory()}, {name: grid[name]},
                       progress=False).table
    row = t[(t["controller"] == "PI") & (t["scenario"] == name)]
    assert row["c.iae"].item() == pytest.approx(again["c.iae"].item(), rel=1e-12)


def test_the_study_writes_its_tunings_under_the_medians(cstr_tuned):
    md = studies.get("cstr-tuned").summary_markdown(cstr_tuned)
    assert "| family | hand-tuned score | tuned score |" in md
    assert md.count("of 2 |") == 6  # one row per family


def test_the_two_tank_tunings_use_other_seeds_than_the_evaluation(monkeypatch):
    calls = {}

    def fake_tune(plant, scenarios, *, budget, seeds, **kwargs):
        calls.update(plant=plant.name, scenarios=sorted(scenarios), budget=budget, seeds=seeds)
        raise RuntimeError("stop here")

    monkeypatch.setattr(equal_budget, "tune_families", fake_tune)
    with pytest.raises(RuntimeError, match="stop here"):
        equal_budget.run_two_tanks_tuned(TINY, seeds=[0, 1])
    assert calls["plant"] == "two_tanks" and calls["budget"] == 2
    assert calls["scenarios"] == ["nabla=+0.00,noise=0.00", "nabla=+0.00,noise=0.10"]  # the exact model only
    assert not set(calls["seeds"]) & {0, 1} and len(calls["seeds"]) == 2
