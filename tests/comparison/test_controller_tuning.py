"""tune_controller: equal-budget search of a controller's settings (optuna TPE, each trial one compare).

The plant is the tests' own: two first-order lags in series (time constants 1 and 2), the
output the second lag's state, no input bounds, so a PI with a large gain is unstable and its
runs diverge (the state leaves its plausible range) instead of saturating.
"""

import functools
import math
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

import mfpc_casadi as mc

SPACE = {"kp": (0.1, 100.0, "log"), "ti": (0.5, 20.0, "log")}  # kp = 100 diverges (checked below)


def lag_plant() -> mc.Plant:
    return mc.Plant("two_lags", states=["x1", "y"], inputs=["u"], params={"tau1": 1.0, "tau2": 2.0}, outputs=["y"],
                    ode=lambda x, u, p: {"x1": (u.u - x.x1) / p.tau1, "y": (x.x1 - x.y) / p.tau2})


def scenario(duration: float = 30.0) -> mc.Scenario:
    # y from 0 to 1, then to 0.5: the set-point span (the IAE's scale) is 1
    return mc.Scenario(duration=duration, sample_time=0.1, control_period=0.2, x0={"x1": 0.0, "y": 0.0},
                       u0={"u": 0.0}, setpoints={"y": [(0.0, 1.0), (15.0, 0.5)]}, noise_std=0.01)


def make_pi(kp: float, ti: float) -> mc.PI:
    return mc.PI([mc.PILoop("y", "u", kp=kp, ti=ti)])


def tune(**kwargs) -> mc.comparison.ControllerTuning:
    args = {"budget": 12, "seeds": 2, "progress": False, **kwargs}
    return mc.tune_controller(make_pi, SPACE, lag_plant(), scenario(), **args)


def same_trials(a, b) -> None:
    """Equal tables but for the wall-clock seconds."""
    assert a.trials.drop(columns="seconds").equals(b.trials.drop(columns="seconds"))


def test_the_same_sampler_seed_gives_the_same_trials_and_another_seed_others():
    first, again, other = tune(), tune(), tune(sampler_seed=1)
    same_trials(first, again)
    assert first.params == again.params and first.value == again.value
    assert not np.allclose(first.trials["kp"], other.trials["kp"])
    assert list(first.trials["trial"]) == list(range(12))


def test_tuned_pi_beats_a_poor_guess_by_far_on_the_same_runs():
    poor = mc.compare(lag_plant(), {"poor": functools.partial(make_pi, 0.2, 10.0)}, scenario(), seeds=2,
                      progress=False)
    poor_iae = poor.table["y.iae"].mean()
    tuning = tune(budget=20)
    tuned_iae = tuning.best_comparison.table["y.iae"].mean()
    assert tuned_iae <= 0.8 * poor_iae, (tuned_iae, poor_iae)
    # the value is that mean IAE over the set-point span (1 here), and the best of the table
    assert tuning.error_scales == {"y": 1.0}
    assert tuning.value == pytest.approx(tuned_iae, rel=1e-12)
    assert tuning.value == tuning.trials["value"].min()
    # the factory builds the winner: a rerun of it gives the same IAE
    rerun = mc.compare(lag_plant(), {"tuned": tuning.factory()}, scenario(), seeds=2, progress=False)
    assert rerun.table["y.iae"].mean() == pytest.approx(tuned_iae, rel=1e-12)


def test_diverged_runs_score_worst_and_the_best_is_stable():
    unstable = mc.compare(lag_plant(), {"pi": functools.partial(make_pi, 100.0, 3.0)}, scenario(), progress=False)
    assert unstable.table["diverged"].all()  # the space reaches unstable gains
    tuning = tune(budget=20)
    t = tuning.trials
    bad = (t["diverged"] + t["failed"]) > 0
    assert bad.any() and (~bad).any()
    assert np.isinf(t.loc[bad, "value"]).all() and np.isfinite(t.loc[~bad, "value"]).all()
    assert t.loc[bad, "reason"].str.contains("diverged at t = ").all()
    assert tuning.best_comparison.table["ok"].all()
    assert tuning.table().iloc[-1]["value"] == math.inf  # ranked last
    assert "with diverged or failed runs" in repr(tuning)


def test_a_make_that_refuses_settings_fails_those_trials_and_all_failing_raises():
    def picky(kp, ti):
        if kp > 1.0:
            raise ValueError(f"kp {kp} too large")
        return make_pi(kp, ti)

    tuning = mc.tune_controller(picky, SPACE, lag_plant(), scenario(10.0), budget=8, seeds=1, progress=False)
    refused = tuning.trials["reason"].str.startswith("make raised ValueError: kp")
    assert refused.any() and (tuning.trials.loc[refused, "kp"] > 1.0).all()
    assert tuning.params["kp"] <= 1.0
    with pytest.raises(mc.design.TuningError, match="every one of the 3 trials had diverged or failed runs"):
        mc.tune_controller(make_pi, {"kp": (200.0, 400.0, "log"), "ti": [1.0]}, lag_plant(), scenario(), budget=3,
                           seeds=1, progress=False)


@pytest.mark.parametrize("space, message", [
    ({}, "non-empty mapping"),
    ({"kp": (1.0, 0.1, "log")}, r"low 1.0 must be below high 0.1"),
    ({"kp": (0.0, 1.0, "log")}, r"'log' range needs low > 0, got 0.0"),
    ({"kp": (0.1, 1.0, "cubic")}, r"unknown scale 'cubic'; use one of \('linear', 'log'\)"),
    ({"kp": (0.1, 1.0)}, r"a range is \(low, high, scale\)"),
    ({"kp": (0.1, math.inf, "linear")}, "finite numbers"),
    ({"kp": []}, "empty list of choices"),
    ({"kp": [1.0, 1.0]}, "repeat a value"),
    ({"kp": [(1, 2)]}, "choice \\(1, 2\\) is a tuple"),
    ({"kp": 0.5}, "neither a range tuple nor a list of choices"),
    ({"value": (0.1, 1.0, "log")}, "columns of the trials table"),
])
def test_bad_spaces_raise_with_the_value_and_the_fix(space, message):
    with pytest.raises(mc.design.TuningError, match=message):
        mc.tune_controller(make_pi, space, lag_plant(), scenario(), budget=2, seeds=1)


def test_bad_budget_objective_and_scales_raise_before_any_run():
    with pytest.raises(mc.design.TuningError, match="budget must be a positive number of trials, got 0"):
        tune(budget=0)
    with pytest.raises(mc.design.TuningError, match="objective must be one of"):
        tune(objective="itae")
    with pytest.raises(mc.design.TuningError, match="error_scales names 'T', not an output"):
        tune(error_scales={"T": 1.0})
    regulation = mc.Scenario(duration=5.0, sample_time=0.1, x0={"x1": 0.0, "y": 0.0}, u0={"u": 0.0})
    with pytest.raises(mc.design.TuningError, match="objective 'iae': no output has a set-point in the scenarios"):
        mc.tune_controller(make_pi, SPACE, lag_plant(), regulation, budget=2, seeds=1)


def test_integer_ranges_choices_ise_and_a_callable_objective():
    def make(kp, ti_tenths, kind):
        return make_pi(kp if kind == "as is" else kp / 2, ti_tenths / 10)

    space = {"kp": (0.5, 5.0, "linear"), "ti_tenths": (5, 50, "log"), "kind": ["as is", "halved"]}
    tuning = mc.tune_controller(make, space, lag_plant(), scenario(10.0), budget=6, seeds=1, objective="ise",
                                progress=False)
    t = tuning.trials
    assert all(isinstance(v, (int, np.integer)) for v in t["ti_tenths"]) and set(t["kind"]) <= {"as is", "halved"}
    best = tuning.best_comparison.table
    assert tuning.value == pytest.approx(best["y.ise"].mean(), rel=1e-12)  # span 1: ISE / 1**2

    def worst_final_error(cmp):
        return float(cmp.table["y.final_abs_error"].max())

    by_final = mc.tune_controller(make, space, lag_plant(), scenario(10.0), budget=3, seeds=1,
                                  objective=worst_final_error, progress=False)
    assert by_final.objective == "worst_final_error"
    assert by_final.value == by_final.best_comparison.table["y.final_abs_error"].max()
    with pytest.raises(mc.design.TuningError, match="the objective gave 1e[+]200 .* beyond FAILED_VALUE = 1e[+]100"):
        mc.tune_controller(make, space, lag_plant(), scenario(10.0), budget=2, seeds=1, objective=lambda cmp: 1e200,
                           progress=False)


def test_a_store_makes_a_rerun_reuse_every_run(tmp_path):
    first = tune(budget=5, store=tmp_path / "runs")
    again = tune(budget=5, store=tmp_path / "runs")
    assert (first.trials["reused_runs"] == 0).all()
    assert (again.trials["reused_runs"] == again.trials["runs"]).all()
    ignored = ["seconds", "reused_runs"]
    assert first.trials.drop(columns=ignored).equals(again.trials.drop(columns=ignored))


def test_a_process_pool_gives_the_same_trials():
    here = tune(budget=3)
    with ProcessPoolExecutor(max_workers=2) as pool:
        there = tune(budget=3, executor=pool)
    same_trials(here, there)


def test_ctrl_c_stops_with_the_finished_trials_attached():
    calls = []

    def interrupted_third(cmp):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return float(cmp.table["y.iae"].mean())

    with pytest.raises(KeyboardInterrupt) as info:
        tune(budget=6, objective=interrupted_third)
    partial = info.value.result
    assert partial.interrupted and len(partial.trials) == 2 and partial.budget == 6
    assert partial.value == partial.trials["value"].min()


def test_the_convergence_figure_shows_every_trial_and_the_best_so_far():
    import matplotlib.pyplot as plt

    tuning = tune(budget=20)
    fig = tuning.plot()
    ax = fig.axes[0]
    lines = {line.get_label(): line for line in ax.get_lines()}
    good = np.isfinite(tuning.trials["value"])
    assert len(lines["trial"].get_xdata()) == good.sum()
    best = lines["best so far"].get_ydata()
    assert np.nanmin(best) == tuning.value and np.all(np.diff(best[np.isfinite(best)]) <= 0)
    assert np.isfinite(best[int(np.argmax(good)):]).all()  # a bad trial keeps the best so far
    assert f"diverged or failed runs ({(~good).sum()})" in lines
    plt.close(fig)


def test_one_progress_bar_over_the_trials_and_optuna_stays_quiet(capfd):
    import optuna

    optuna.logging.set_verbosity(optuna.logging.INFO)
    try:
        tune(budget=2, progress=True)
        assert optuna.logging.get_verbosity() == optuna.logging.INFO  # restored
    finally:
        optuna.logging.set_verbosity(optuna.logging.WARNING)
    err = capfd.readouterr().err
    assert "trials: 100%" in err and "2/2" in err and "best=" in err
    assert "runs:" not in err  # no bar per trial's compare
    assert "A new study created" not in err  # optuna logs it at INFO


def test_without_optuna_the_error_says_what_to_install(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "optuna", None)  # import optuna now raises ImportError
    with pytest.raises(ImportError, match=r"pip install 'optuna>=3.1'"):
        tune(budget=2)


def make_two_pi(kp1: float, kp2: float) -> mc.PI:
    return mc.PI([mc.PILoop("h1", "v1", kp=kp1, ti=60.0), mc.PILoop("h2", "v2", kp=kp2, ti=90.0)])


def test_a_bad_pairing_warns_once_for_the_whole_search():
    from mfpc_casadi.benchmarks.cases.quadruple_tank import operating_point, quadruple_tank

    plant, point = quadruple_tank("non_minimum_phase"), operating_point("non_minimum_phase")
    sc = mc.Scenario(duration=20.0, sample_time=1.0, x0={s: point[s] for s in plant.state_names},
                     u0={u: point[u] for u in plant.input_names}, setpoints={"h1": point["h1"] + 0.5, "h2": point["h2"]})
    with pytest.warns(mc.design.CouplingWarning, match=r"pairs h1<-v1, h2<-v2 with lambda\(h1<-v1\) = -0.636") as caught:
        mc.tune_controller(make_two_pi, {"kp1": (0.5, 2.0, "log"), "kp2": (0.5, 2.0, "log")}, plant, sc, budget=3,
                           seeds=1, progress=False)
    assert len([w for w in caught if w.category is mc.design.CouplingWarning]) == 1


def test_initial_settings_are_the_first_trial_and_the_best_is_never_worse():
    start = {"kp": 0.2, "ti": 10.0}
    tuning = tune(budget=6, initial=start)
    first = tuning.trials.iloc[0]
    assert (first["kp"], first["ti"]) == (0.2, 10.0)
    poor = mc.compare(lag_plant(), {"poor": functools.partial(make_pi, **start)}, scenario(), seeds=2, progress=False)
    assert first["value"] == pytest.approx(poor.table["y.iae"].mean(), rel=1e-12)
    assert tuning.value <= first["value"]
    assert len(tuning.trials) == 6  # one of the budget's trials


@pytest.mark.parametrize("initial, message", [
    ({"kp": 0.2}, "give one value for each keyword"),
    ({"kp": 500.0, "ti": 10.0}, r"initial\['kp'\] = 500.0 is outside the space"),
    ({"kp": "big", "ti": 10.0}, "outside the space"),
    ([0.2, 10.0], "initial must map"),
])
def test_bad_initial_settings_raise_before_any_run(initial, message):
    with pytest.raises(mc.design.TuningError, match=message):
        tune(initial=initial)
