"""Figures and tables a reader can use: one style per controller in every figure, metric names and
units in titles, no line across a categorical axis, one panel per noise level, honest run counts,
the overlay on the nominal scenario, and the compact table `mfpc-casadi compare` prints."""

import functools
import math

import matplotlib
import numpy as np
import pandas as pd
import pytest
from matplotlib.colors import to_rgba

import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.cli import main
from mfpc_casadi.comparison.runner import Comparison
from mfpc_casadi.comparison.figures import controller_styles, distribution_figure, metric_label
from mfpc_casadi.comparison.tables import compact_rows, compact_summary
from mfpc_casadi.reproduce import robustness, studies
from tests.cli_helpers import run_cli

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

CONTROLLERS = ["MFPC", "MFPC2", "iP", "HEOL", "NMPC", "LinearMPC", "PI"]


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def _value(controller: str, x: float, seed: int) -> float:
    """Distinct errors per controller, except iP, which runs MFPC's loop (the same numbers)."""
    base = {"iP": 1.0}.get(controller, 1.0 + CONTROLLERS.index(controller))
    return base * (10 + 5 * abs(x)) + seed


def _tanks(seeds=(0, 1, 2)) -> Comparison:
    rows = []
    for c in CONTROLLERS:
        for nabla in (-0.4, 0.0, 0.4):
            for noise, runs in ((0.0, seeds[:1]), (0.2, seeds)):
                for seed in runs:
                    bad = nabla == -0.4 and c == "NMPC"
                    rows.append(dict(controller=c, scenario=f"nabla={nabla:+.2f},noise={noise:.2f}", seed=seed,
                                     nabla=nabla, noise=noise, diverged=bad, failed=False,
                                     **{"h2.iae": math.inf if bad else _value(c, nabla, seed),
                                        "h2.final_abs_error": math.inf if bad else 0.01 * _value(c, nabla, seed)}))
    return Comparison(table=pd.DataFrame(rows), plant_name="two_tanks")


def _cstr() -> Comparison:
    rows = []
    for c in CONTROLLERS:
        for f0 in (-0.3, 0.0, 0.3):
            for k0 in (-0.2, 0.0):
                for dh in (0.0, 0.2):
                    vals = {col: _value(c, f0 + k0 + dh, 0) for col in
                            ("c.iae", "h.iae", "c.max_abs_error", "h.max_abs_error", "c.final_abs_error",
                             "h.final_abs_error")}
                    rows.append(dict(controller=c, scenario=f"F0_step={f0},k0={k0},dH={dh}", seed=0, F0_step=f0,
                                     k0_error=k0, dH_error=dh, diverged=False, failed=False, **vals))
    return Comparison(table=pd.DataFrame(rows), plant_name="cstr")


def _curves(ax) -> dict:
    """The controllers' lines (or the marker lines of their error bars) on an axes, by name."""
    lines = {line.get_label(): line for line in ax.get_lines() if not line.get_label().startswith("_")}
    lines.update({bars.get_label(): bars.lines[0] for bars in ax.containers if bars.lines[0] is not None})
    return {label.split(" ")[0]: line for label, line in lines.items()}


def test_every_controller_has_its_own_colour_marker_and_style():
    styles = controller_styles(CONTROLLERS + ["Mine", "Yours"])
    colours = [to_rgba(s["color"]) for s in styles.values()]
    assert len(set(colours)) == len(colours)  # MFPC2 is not MFPC's blue, iP is not MFPC's either
    assert len({(s["marker"], s["linestyle"]) for s in styles.values()}) == len(styles)
    assert controller_styles(["PI", "MFPC"])["MFPC"]["color"] == styles["MFPC"]["color"] == "tab:blue"  # fixed


@pytest.mark.parametrize("name,make", [("two_tanks-robustness", _tanks), ("cstr-robustness", _cstr)])
def test_robustness_figures_draw_each_controller_apart(name, make):
    fig = studies.get(name).figure(make())
    for ax in fig.axes:
        curves = _curves(ax)
        assert set(curves) == set(CONTROLLERS)
        colours = {c: to_rgba(line.get_color()) for c, line in curves.items()}
        assert len(set(colours.values())) == len(CONTROLLERS)
        assert colours == {c: to_rgba(s["color"]) for c, s in controller_styles(CONTROLLERS).items()}
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert any(t.startswith("iP (= MFPC)") for t in labels)  # drawn over MFPC: the legend says so
    assert not any(t.startswith("MFPC2 (=") for t in labels)


def test_the_tanks_figure_has_one_panel_per_noise_level_with_names_units_and_seed_counts():
    fig = robustness.tanks_figure(_tanks(seeds=(0, 1, 2)))
    titles = [ax.get_title() for ax in fig.axes]
    assert len(fig.axes) == 4  # IAE and final error, for noise 0 and 0.2: no panel mixing levels
    assert titles[0].startswith("h2 IAE (m·s), noise std 0 m") and "one run per point" in titles[0]
    assert titles[1].startswith("h2 IAE (m·s), noise std 0.2 m") and "over 3 seeds" in titles[1]
    assert titles[2].startswith("h2 final |error| (m)") and "over 3 seeds" in titles[3]
    assert not any("h2.iae" in t for t in titles + [ax.get_ylabel() for ax in fig.axes])
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "NMPC\n4 of 12 runs not completed" in labels  # 1 noise-free + 3 noisy runs at nabla -0.4


def test_no_line_joins_the_categories_of_the_cstr_mismatch_axis():
    fig = robustness.cstr_figure(_cstr())
    top, bottom = fig.axes[0], fig.axes[2]
    assert [t.get_text() for t in bottom.get_xticklabels()][0] == "k0 -20%\ndH +0%"
    for line in _curves(bottom).values():
        assert line.get_linestyle() == "None" and len(line.get_xdata()) == 4  # markers only, 4 cases
    xs = [tuple(np.round(line.get_xdata(), 6)) for line in _curves(bottom).values()]
    assert len(set(xs)) == len(CONTROLLERS)  # side by side within a category, not on top of each other
    assert all(line.get_linestyle() != "None" for line in _curves(top).values())  # the F0 step is a number
    assert bottom.get_title().startswith("c IAE ((kmol/m^3)·min) per mismatch")
    assert "over 2 runs (F0 steps -30%, +30%)" in bottom.get_title()


def test_metric_labels_use_the_shipped_plants_units_or_say_they_are_unknown():
    assert metric_label("h2.iae", plants.two_tanks().units) == "h2 IAE (m·s)"
    assert metric_label("c.iae", plants.cstr().units) == "c IAE ((kmol/m^3)·min)"
    assert metric_label("h.ise", plants.cstr().units) == "h ISE (m²·min)"
    assert metric_label("Tc.total_variation", plants.cstr().units) == "Tc total variation (K)"
    assert metric_label("y.iae", {}) == "y IAE (unit of y × time)"
    assert metric_label("step_median_s") == "median controller step (s)"


def _tiny_parts():
    grid = mc.scenario_grid(plants.two_tanks_scenario(duration=30.0, noise_std=0.0, schedule=[(0.0, 3.0), (5.0, 3.5)]),
                            mc.true_plant_axis("nabla", [0.2, 0.0], functools.partial(plants.two_tanks)))
    pi = functools.partial(mc.PI, [mc.PILoop("h2", "u", kp=0.5, ti=20.0)])
    ip = functools.partial(mc.IntelligentP, [mc.IPLoop("h2", "u", alpha=5.0, window=3.0, gain=0.2)])
    return plants.two_tanks(), {"PI": pi, "iP": ip}, grid


def test_nominal_scenario_is_the_one_with_the_axes_at_zero():
    names = ["F0_step=-30%,k0=-20%,dH=+0%", "F0_step=+0%,k0=+0%,dH=+0%", "F0_step=+0%,k0=+20%,dH=+0%"]
    assert mc.comparison.nominal_scenario(names) == "F0_step=+0%,k0=+0%,dH=+0%"
    assert mc.comparison.nominal_scenario(["nabla=-0.40,noise=0.00", "nabla=+0.00,noise=0.20"]) == "nabla=+0.00,noise=0.20"
    assert mc.comparison.nominal_scenario(["only"]) == "only"
    with pytest.raises(mc.ScenarioError, match="at least one"):
        mc.comparison.nominal_scenario([])


def test_the_overlay_shows_the_nominal_scenario_and_the_boxes_have_the_controllers_colours():
    plant, controllers, grid = _tiny_parts()
    assert list(grid)[0] == "nabla=+0.20"  # the first scenario is not the nominal one
    cmp = mc.compare(plant, controllers, grid, keep="results", progress=False)
    figs = cmp.plot()
    assert figs["overlay"]._suptitle.get_text() == "two_tanks: nominal scenario nabla=+0.00, seed 0"
    nominal = cmp.results[next(j for j in cmp.results if j.scenario == "nabla=+0.00" and j.controller == "PI")]
    pi_line = _curves(figs["overlay"].axes[0])["PI"]
    assert np.array_equal(pi_line.get_ydata(), nominal.series("h2"))
    dist = figs["distributions"]
    assert dist.axes[0].get_title() == "h2 IAE (m·s)\nover 2 scenario(s) × 1 seed(s)"
    faces = [to_rgba(p.get_facecolor())[:3] for p in dist.axes[0].patches]
    styles = controller_styles(list(controllers))
    assert faces == [to_rgba(styles[c]["color"])[:3] for c in controllers]
    assert isinstance(distribution_figure(cmp), matplotlib.figure.Figure)


# ------------------------------------------------------------------------- the compact table

def _runs_with_chattering() -> pd.DataFrame:
    rows = []
    for c, chatter in (("MFPC", [True, True, False]), ("PI", [False, False, False])):
        for seed, flag in enumerate(chatter):
            rows.append({"controller": c, "scenario": "s", "seed": seed, "diverged": seed == 2 and c == "PI",
                         "failed": False, "h2.iae": math.inf if seed == 2 and c == "PI" else 1.0 + seed,
                         "h2.ise": 5.0, "h2.final_abs_error": 0.1 * seed, "u.total_variation": 10.0 * (seed + 1),
                         "u.chattering": flag, "u.chattering_fraction": 0.5 * flag, "step_median_s": 1e-5,
                         "solver.failures": 0})
    return pd.DataFrame(rows)


def test_the_compact_summary_counts_chattering_and_takes_medians():
    t = _runs_with_chattering()
    rows = compact_summary(t).to_dict("records")
    assert list(rows[0]) == ["controller", "scenario", "runs", "diverged", "failed", "h2.iae.median",
                             "u.chattering", "u.total_variation.median", "step_median_s.median"]
    mfpc, pi = rows
    assert (mfpc["runs"], mfpc["u.chattering"], mfpc["h2.iae.median"], mfpc["u.total_variation.median"]) == (
        3, 2, 2.0, 20.0)
    assert (pi["diverged"], pi["u.chattering"], pi["h2.iae.median"]) == (1, 0, 2.0)  # median of 1, 2, inf
    more = compact_summary(t, extra=["h2.final_abs_error"]).to_dict("records")[0]
    assert more["h2.final_abs_error.median"] == pytest.approx(0.1)
    with pytest.raises(KeyError, match="h2.nope.*h2.iae, h2.ise"):
        compact_summary(t, extra=["h2.nope"])
    without = compact_summary(t.drop(columns=["u.chattering", "u.chattering_fraction"]))
    assert "u.chattering" not in without.columns  # counted only where the metrics flag it
    single = compact_rows([{"experiment": "e", "controller": "PI", "knowledge": "gains", **t.iloc[0].to_dict()}])
    assert list(single[0]) == ["experiment", "controller", "knowledge", "diverged", "failed", "h2.iae",
                               "u.chattering", "u.total_variation", "step_median_s"]


TINY = '''
import functools
import mfpc_casadi as mc
from mfpc_casadi import plants


def study():
    grid = mc.scenario_grid(plants.two_tanks_scenario(duration=10.0),
                            mc.true_plant_axis("nabla", [0.0, 0.2], functools.partial(plants.two_tanks)))
    return plants.two_tanks(), {"PI": functools.partial(mc.PI, [mc.PILoop("h2", "u", kp=0.5, ti=20.0)])}, grid
'''


def test_compare_prints_a_compact_table_and_columns_adds_to_it(tmp_path, capsys):
    path = tmp_path / "tiny_figures_study.py"
    path.write_text(TINY)
    out = str(tmp_path / "out")
    assert main(["compare", str(path), "--out", out]) == 0
    header = capsys.readouterr().out.splitlines()[0]
    assert header == ("| controller | scenario | knowledge | runs | diverged | failed | h2.iae.median "
                      "| u.chattering | u.total_variation.median | step_median_s.median |")
    assert main(["compare", str(path), "--out", out, "--columns", "h2.final_abs_error,u.saturation_fraction"]) == 0
    header = capsys.readouterr().out.splitlines()[0]
    assert header.endswith("| step_median_s.median | h2.final_abs_error.median | u.saturation_fraction.median |")
    assert main(["compare", str(path), "--out", out, "--columns", "all"]) == 0
    assert "| h2.iae.mean | h2.iae.std | h2.iae.median | h2.iae.worst |" in capsys.readouterr().out
    assert main(["compare", str(path), "--out", out, "--columns", "h2.nope"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no column 'h2.nope'" in err and "h2.final_abs_error" in err
    assert run_cli(["compare", str(path), "--out", out, "--columns", "h2.iae,,"]) == 2
    assert "'h2.iae,,' has an empty name: give comma-separated column names" in capsys.readouterr().err


# ----------------------------------------------------------- the README's tables, from reproduce

def test_the_median_tables_of_the_readme_come_from_the_runs_and_say_their_grid():
    cmp = _tanks(seeds=(0, 1, 2))
    md = studies.get("two_tanks-robustness").summary_markdown(cmp)
    assert md.startswith("## medians (the README's table)\n\nMedian over the runs at each nabla: nabla -0.4, 0, 0.4 "
                         "× noise std 0, 0.2; noise 3 seeds (0..2); 84 runs;")
    lines = md.splitlines()
    assert "| h2 IAE (m·s) | nabla -0.4 | nabla 0 | nabla +0.4 |" in lines
    t = cmp.table
    pi = t[(t["controller"] == "PI") & (t["nabla"] == 0.4)]["h2.iae"]
    assert f"| PI | {np.median(t[(t['controller'] == 'PI') & (t['nabla'] == -0.4)]['h2.iae']):.3g} | " \
           f"{np.median(t[(t['controller'] == 'PI') & (t['nabla'] == 0.0)]['h2.iae']):.3g} | {np.median(pi):.3g} |" in lines
    assert any(line.startswith("| NMPC | div | ") for line in lines)  # every run at -0.4 diverged
    assert md.count("| controller |") == 2  # then the summaries by nabla and by noise, as before
    partly = cmp.table.copy()
    rows = (partly["controller"] == "PI") & (partly["nabla"] == 0.0)
    partly.loc[rows & (partly["seed"] == 0), "h2.iae"] = math.inf  # 2 of 4 runs (1 noise-free, 1 noisy)
    cell = robustness.tanks_medians(Comparison(table=partly)).splitlines()[-1].split(" | ")[2]
    assert cell == "2 of 4 div"  # the median of 2 finite and 2 infinite errors is not a number
    partly.loc[rows, "h2.iae"] = [1.0, math.inf, 2.0, 4.0]  # noise-free, then noisy seeds 0, 1, 2: 1 of 4
    cell = robustness.tanks_medians(Comparison(table=partly)).splitlines()[-1].split(" | ")[2]
    assert cell == "3 (1 of 4 div)"  # the median of 1, 2, 4, inf


def test_the_cstr_median_table_has_one_row_per_mismatch_and_one_column_per_controller():
    md = robustness.cstr_medians(_cstr())
    lines = md.splitlines()
    assert lines[2] == "| c IAE ((kmol/m^3)·min) | " + " | ".join(CONTROLLERS) + " |"
    assert [line.split(" | ")[0] for line in lines[4:]] == ["| exact model", "| k0 -20%", "| dH +20%",
                                                              "| k0 -20%, dH +20%"]
    t = _cstr().table
    exact = t[(t["controller"] == "HEOL") & (t["k0_error"] == 0) & (t["dH_error"] == 0)]["c.iae"]
    assert lines[4].split(" | ")[4] == f"{np.median(exact):.3g}" and len(exact) == 3  # over the 3 F0 steps
    assert "F0 step (relative) -0.3, 0, 0.3 × k0 error -0.2, 0 × dH error 0, 0.2; noise seed 0; 84 runs" in md
