"""The robustness studies (mfpc_casadi.reproduce.robustness): their controllers, grids, runs, figures and their
place in `mfpc-casadi reproduce` (tiny stand-ins; the real sizes run in reproduce)."""

import dataclasses
import json
import math
import pickle
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pandas as pd
import pytest
from matplotlib.figure import Figure

import mfpc_casadi as mc
from mfpc_casadi import cli, plants
from mfpc_casadi.benchmarks import cases
from mfpc_casadi.cli import main
from mfpc_casadi.comparison.runner import Comparison
from mfpc_casadi.reproduce import experiments, identification
from mfpc_casadi.reproduce import robustness, studies
from mfpc_casadi.reproduce.experiments.mfpc import TANKS_MFPC_LOOPS
from mfpc_casadi.reproduce.experiments.nmpc import TANKS_CONTROL_PERIOD, TANKS_NMPC


def test_control_period_gives_the_nmpc_run_of_a_1_s_scenario_input_for_input():
    slow = plants.two_tanks_scenario(control_period=TANKS_CONTROL_PERIOD, duration=40.0)
    fast = plants.two_tanks_scenario(duration=40.0)
    alone = mc.simulate(plants.two_tanks(), mc.NMPC(TANKS_NMPC), slow, seed=3)
    wrapped = mc.simulate(plants.two_tanks(), robustness.ControlPeriod(mc.NMPC(TANKS_NMPC), 1.0), fast, seed=3)
    assert np.array_equal(alone.u, wrapped.u) and np.array_equal(alone.x, wrapped.x)
    assert wrapped.metrics().solver.solves == 40 and wrapped.controller_name == "NMPC"
    assert wrapped.knowledge == alone.knowledge


@pytest.mark.parametrize("period", [0.15, -1.0, float("nan")])
def test_control_period_must_be_a_whole_multiple(period):
    with pytest.raises(mc.ControllerError):
        controller = robustness.ControlPeriod(mc.PI([mc.PILoop("h2", "u", kp=0.3, ti=15.0)]), period)
        mc.simulate(plants.two_tanks(), controller, plants.two_tanks_scenario(duration=1.0))


def test_the_studies_use_the_experiments_controllers_and_pickle():
    tanks, cstr = robustness.tanks_controllers(), robustness.cstr_controllers()
    assert list(tanks) == list(cstr) == ["MFPC", "MFPC2", "iP", "HEOL", "NMPC", "NMPC-RTI", "NMPC-multistage",
                                         "LinearMPC", "PI"]
    assert tanks["MFPC"]().loops == mc.MFPC(TANKS_MFPC_LOOPS).loops
    nmpc = tanks["NMPC"]()
    assert isinstance(nmpc, robustness.ControlPeriod) and nmpc.control_period == 1.0
    assert dataclasses.replace(nmpc.inner.settings, solver_options={}) == TANKS_NMPC  # only quieter
    assert isinstance(cstr["NMPC"](), mc.NMPC) and isinstance(cstr["HEOL"](), mc.HEOL)
    # the RTI NMPC is the experiment's; the multi-stage one the experiment's NMPC with a tree on the
    # parameters the grid perturbs, each at 0.8, 1 and 1.2 times the model's value (it says so)
    assert cstr["NMPC-RTI"]().settings.method == "rti" and tanks["NMPC-RTI"]().inner.settings.method == "rti"
    tree = cstr["NMPC-multistage"]()
    assert tree.settings.uncertainty["dH"] == pytest.approx([-5e4 * f for f in (0.8, 1.0, 1.2)])
    assert set(tree.settings.uncertainty) == {"k0", "dH"} and tree.knowledge == "full model + ranges of k0, dH"
    assert tanks["NMPC-multistage"]().inner.settings.uncertainty["k2"] == pytest.approx([0.4, 0.5, 0.6])
    grid, _ = robustness.tanks_grid([0.2], [0.1])
    pickle.loads(pickle.dumps((tanks, cstr, grid)))  # for process pools


def test_the_full_grids_and_their_axes():
    grid, axes = robustness.tanks_grid()
    assert len(grid) == 9 * 3 and axes["nabla=-0.40,noise=0.20"] == {"nabla": -0.4, "noise": 0.2}
    sc = grid["nabla=+0.30,noise=0.10"]
    assert sc.true_plant.params["k1"] == pytest.approx(0.6 * 1.3) and sc.noise_std == 0.1
    grid, axes = robustness.cstr_grid()
    assert len(grid) == 7 * 3 * 3
    name = "F0_step=-30%,k0=+20%,dH=-20%"
    assert axes[name] == {"F0_step": -0.3, "k0_error": 0.2, "dH_error": -0.2}
    true = grid[name].true_plant.params
    assert true["k0"] == pytest.approx(7.2e10 * 1.2) and true["dH"] == pytest.approx(-5e4 * 0.8)
    assert [d.value for d in grid[name].disturbances] == [pytest.approx(0.07)]
    plant, controllers, scenarios = robustness.cstr_robustness()  # the form `mfpc-casadi compare` takes
    assert plant.name == "cstr" and len(scenarios) == 63 and len(controllers) == 9


def test_a_grid_runs_noise_free_scenarios_once_and_keeps_the_axes(monkeypatch):
    monkeypatch.setattr(robustness, "tanks_controllers",
                        lambda: {"PI": robustness._factory(experiments.pi.build_tanks_pi)})
    size = robustness.Size(nabla=(0.0, 0.2), noise=(0.0, 0.1), seeds=2, f0_step=(), mismatch=())
    base = plants.two_tanks_scenario
    monkeypatch.setattr(plants, "two_tanks_scenario", lambda **kw: base(duration=30.0, **kw))
    cmp = robustness.run_two_tanks(size, progress=False)
    t = cmp.table
    assert list(t.columns[:5]) == ["controller", "scenario", "seed", "nabla", "noise"]
    assert t[["scenario", "seed"]].values.tolist() == [
        ["nabla=+0.00,noise=0.00", 0], ["nabla=+0.00,noise=0.10", 0], ["nabla=+0.00,noise=0.10", 1],
        ["nabla=+0.20,noise=0.00", 0], ["nabla=+0.20,noise=0.10", 0], ["nabla=+0.20,noise=0.10", 1]]
    again = mc.simulate(plants.two_tanks(), experiments.pi.build_tanks_pi()[1],
                        dataclasses.replace(base(duration=30.0, nabla=0.2, noise_std=0.1)), seed=1)
    assert t.iloc[5]["h2.iae"] == pytest.approx(again.metrics().outputs["h2"].iae, rel=1e-12)


def _synthetic(kind: str) -> Comparison:
    rows = []
    for controller in ("MFPC", "NMPC"):
        if kind == "tanks":
            for nabla in (-0.4, 0.0, 0.4):
                for noise, seeds in ((0.0, [0]), (0.2, [0, 1])):
                    for seed in seeds:
                        bad = nabla == -0.4
                        rows.append(dict(controller=controller, scenario=f"{nabla},{noise}", seed=seed, nabla=nabla,
                                         noise=noise, diverged=bad, failed=False,
                                         **{"h2.iae": math.inf if bad else 100 + seed,
                                            "h2.final_abs_error": math.inf if bad else 0.01 + noise}))
        else:
            for f0 in (-0.3, 0.3):
                for k0 in (-0.2, 0.0):
                    for dh in (0.0, 0.2):
                        bad = k0 == 0.0 and dh == 0.2 and controller == "NMPC"
                        vals = {c: math.inf if bad else 0.1 + abs(k0) for c in
                                ("c.iae", "h.iae", "c.max_abs_error", "h.max_abs_error", "c.final_abs_error",
                                 "h.final_abs_error")}
                        rows.append(dict(controller=controller, scenario=f"{f0},{k0},{dh}", seed=0, F0_step=f0,
                                         k0_error=k0, dH_error=dh, diverged=bad, failed=False, **vals))
    return Comparison(table=pd.DataFrame(rows), plant_name=kind)


@pytest.mark.parametrize("name,kind", [("two_tanks-robustness", "tanks"), ("cstr-robustness", "cstr")])
def test_figures_and_summaries_with_runs_that_did_not_complete(name, kind):
    import matplotlib.pyplot as plt

    study, cmp = studies.get(name), _synthetic(kind)
    fig = study.figure(cmp)
    assert isinstance(fig, Figure)
    texts = [t.get_text() for ax in fig.axes for t in ax.texts]
    assert any("not\ncompleted" in t for t in texts)
    plt.close(fig)
    md = study.summary_markdown(cmp)
    assert md.count("| controller |") == len(study.by) and "| NMPC |" in md


# ------------------------------------------------------------------------------ in reproduce

class FakeExperiment:
    name, plant_key, in_comparison, description = "two_tanks-pi", "two_tanks", True, "fake"

    def __init__(self, result):
        self._result = result

    def run(self, seed=0):
        return self._result

    def figure(self, result):
        return Figure(figsize=(1, 1))


@pytest.fixture
def tiny_reproduce(monkeypatch):
    """reproduce with one (real, precomputed) experiment and tiny stand-ins for the two studies."""
    result = experiments.get("two_tanks-pi").run()
    fake = FakeExperiment(result)
    monkeypatch.setattr(experiments, "names", lambda: ["two_tanks-pi"])
    monkeypatch.setattr(experiments, "get", lambda name: fake)
    calls = []
    real = {name: studies.get(name) for name in studies.names()}

    def tiny_run(size, seeds=None, **kwargs):
        calls.append((size, list(seeds), kwargs))
        rows = [dict(controller="PI", scenario=f"nabla={n:+.2f},noise=0.00", seed=seeds[0], nabla=n, noise=0.0,
                     ok=True, diverged=False, failed=False, **{"h2.iae": 1.0 + n, "h2.final_abs_error": 0.01})
                for n in (-0.2, 0.2)]
        return Comparison.from_rows(rows, plant_name="two_tanks")

    stand_ins = {"two_tanks-robustness": dataclasses.replace(real["two_tanks-robustness"], run=tiny_run)}

    def boom(size, seeds=None, **kwargs):
        raise RuntimeError("solver exploded")

    stand_ins["cstr-robustness"] = dataclasses.replace(real["cstr-robustness"], run=boom)
    monkeypatch.setattr(studies, "get", lambda name: stand_ins[name])
    monkeypatch.setattr(studies, "names", lambda: list(stand_ins))
    monkeypatch.setattr(cases, "names", lambda: [])  # the benchmark suite: tests/benchmarks
    monkeypatch.setattr(identification, "names", lambda: [])
    return calls


def test_reproduce_runs_the_studies_writes_their_files_and_lists_them(tiny_reproduce, tmp_path, capsys):
    assert main(["reproduce", "--out", str(tmp_path), "--seed", "4", "--seeds", "3"]) == 1  # the cstr stand-in fails
    m = json.loads((tmp_path / "manifest.json").read_text())
    assert m["complete"] is False and m["study_size"] == "reduced" and m["study_seeds"] == [4, 5, 6]
    tanks, cstr = m["studies"]
    assert tanks["name"] == "two_tanks-robustness" and tanks["status"] == "ok" and tanks["runs"] == 2
    assert tanks["files"] == ["two_tanks-robustness.csv", "two_tanks-robustness.md", "two_tanks-robustness.png"]
    assert cstr["status"] == "failed" and cstr["error"] == "RuntimeError: solver exploded" and cstr["files"] == []
    (size, seeds, kwargs), = tiny_reproduce
    assert size is robustness.REDUCED and seeds == [4, 5, 6] and list(kwargs) == ["executor"]
    # without --workers the studies use the machine's cores, at most 2
    assert isinstance(kwargs["executor"], ProcessPoolExecutor) == (cli._default_workers() is not None)
    assert len(pd.read_csv(tmp_path / "two_tanks-robustness.csv")) == 2
    assert "## by controller, nabla" in (tmp_path / "two_tanks-robustness.md").read_text()
    assert (tmp_path / "two_tanks-robustness.png").read_bytes()[:4] == b"\x89PNG"
    err = capsys.readouterr().err
    assert "study cstr-robustness failed (RuntimeError: solver exploded)" in err
    assert "1 of 2 studies failed: cstr-robustness" in err
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_reproduce_full_and_a_second_reproduce_removes_the_study_files(tiny_reproduce, tmp_path, monkeypatch,
                                                                      capsys):
    assert main(["reproduce", "--full", "--out", str(tmp_path)]) == 1
    assert tiny_reproduce[0][0] is robustness.FULL and tiny_reproduce[0][1] == list(range(20))
    assert json.loads((tmp_path / "manifest.json").read_text())["study_size"] == "full"
    monkeypatch.setattr(studies, "names", lambda: [])  # the next reproduce has no studies: their files must go
    assert main(["reproduce", "--out", str(tmp_path)]) == 0
    assert not (tmp_path / "two_tanks-robustness.csv").exists()
    assert json.loads((tmp_path / "manifest.json").read_text())["complete"] is True


def test_reproduce_refuses_a_scheduler_without_dask(tiny_reproduce, tmp_path, monkeypatch, capsys):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "distributed" else real(name, *a))
    assert main(["reproduce", "--scheduler", "tcp://127.0.0.1:8786", "--out", str(tmp_path)]) == 2
    assert "pip install mfpc-casadi[distributed]" in capsys.readouterr().err
    assert tiny_reproduce == [] and not (tmp_path / "manifest.json").exists()


def test_run_of_a_study_name_says_where_it_runs(capsys):
    assert main(["run", "cstr-robustness"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "mfpc-casadi reproduce" in err and "mfpc_casadi.reproduce.robustness:cstr_robustness" in err
