"""mc.compare: one table per study, the same with any executor, resumable from its store."""

import functools
import json
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.experiments.mfpc import TANKS_MFPC_LOOPS

TIMING = ["step_median_s", "step_max_s"]


def pi_factory():
    return mc.PI([mc.PILoop("h2", "u", kp=0.5, ti=20.0)])


def study_parts():
    controllers = {"MFPC": functools.partial(mc.MFPC, TANKS_MFPC_LOOPS), "PI": pi_factory}
    grid = mc.scenario_grid(plants.two_tanks_scenario(duration=30.0),
                            mc.true_plant_axis("nabla", [-0.2, 0.2], functools.partial(_tanks)),
                            mc.noise_axis([0.0, 0.1]))
    return plants.two_tanks(), controllers, grid


def _tanks(nabla):
    return plants.two_tanks(nabla=nabla)


def same_table(a, b):
    cols = [c for c in a.table.columns if c not in TIMING]
    left = a.table[cols].sort_values(["controller", "scenario", "seed"]).reset_index(drop=True)
    right = b.table[cols].sort_values(["controller", "scenario", "seed"]).reset_index(drop=True)
    import pandas.testing

    pandas.testing.assert_frame_equal(left, right, check_exact=False, rtol=1e-12, atol=0)


def test_one_row_per_run_with_outcome_and_flat_metrics():
    plant, controllers, grid = study_parts()
    cmp = mc.compare(plant, controllers, grid, seeds=2, progress=False)
    t = cmp.table
    assert len(t) == 2 * 4 * 2 and list(t.columns[:8]) == ["controller", "scenario", "seed", "ok", "diverged",
                                                            "failed", "status", "knowledge"]
    for col in ("h2.iae", "h2.final_abs_error", "u.total_variation", "solver.failures", "step_median_s"):
        assert col in t.columns
    assert t["ok"].all()
    # a row is the run's own metrics, flattened
    res = mc.simulate(plant, pi_factory(), grid["nabla=+0.20,noise=0.10"], seed=1)
    row = t[(t.controller == "PI") & (t.scenario == "nabla=+0.20,noise=0.10") & (t.seed == 1)].iloc[0]
    assert row["h2.iae"] == pytest.approx(res.metrics().outputs["h2"].iae, rel=1e-12)
    s = cmp.summary()
    assert set(s["controller"]) == {"MFPC", "PI"} and (s["runs"] == 2).all() and "h2.iae.median" in s
    assert "| controller |" in cmp.to_markdown()


def test_the_same_table_sequentially_with_a_process_pool_and_on_dask():
    distributed = pytest.importorskip("distributed")
    plant, controllers, grid = study_parts()
    here = mc.compare(plant, controllers, grid, seeds=2, progress=False)
    with ProcessPoolExecutor(2) as pool:
        pooled = mc.compare(plant, controllers, grid, seeds=2, executor=pool, progress=False)
    same_table(here, pooled)
    with distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1, dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        on_dask = mc.compare(plant, controllers, grid, seeds=2, executor=client.get_executor(pure=False),
                             progress=False)
    same_table(here, on_dask)


def test_a_second_call_with_the_same_store_runs_nothing(tmp_path, monkeypatch):
    plant, controllers, grid = study_parts()
    first = mc.compare(plant, controllers, grid, seeds=2, store=tmp_path, progress=False)
    assert len(list((tmp_path / "runs").glob("*.json"))) == 16

    def no_runs(*args, **kwargs):
        raise AssertionError("a stored run was computed again")

    monkeypatch.setattr("mfpc_casadi.study.run_job", no_runs)
    monkeypatch.setattr("mfpc_casadi.study.run_batch", no_runs)
    again = mc.compare(plant, controllers, grid, seeds=2, store=tmp_path, progress=False)
    same_table(first, again)
    assert again.table[TIMING].equals(first.table[TIMING])  # stored rows come back as they were


def test_an_interrupted_study_resumes_to_the_complete_table(tmp_path, monkeypatch):
    plant, controllers, grid = study_parts()
    complete = mc.compare(plant, controllers, grid, progress=False)
    import mfpc_casadi.study as study

    real = study.run_batch
    calls = {"n": 0}

    def interrupted(*args, **kwargs):  # Ctrl-C during the second batch (PI's), after MFPC's
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(study, "run_batch", interrupted)
    with pytest.raises(KeyboardInterrupt):
        mc.compare(plant, controllers, grid, store=tmp_path, progress=False)
    assert len(list((tmp_path / "runs").glob("*.json"))) == 4  # MFPC's four finished runs are kept
    monkeypatch.setattr(study, "run_batch", real)
    resumed = mc.compare(plant, controllers, grid, store=tmp_path, progress=False)
    same_table(complete, resumed)


def test_a_store_of_another_study_is_refused(tmp_path):
    plant, controllers, grid = study_parts()
    mc.compare(plant, {"PI": pi_factory}, {"a": grid["nabla=-0.20,noise=0.00"]}, store=tmp_path, progress=False)
    with pytest.raises(mc.StudyError, match="different study"):
        mc.compare(plant, {"PI": pi_factory}, {"a": grid["nabla=+0.20,noise=0.10"]}, store=tmp_path, progress=False)
    with pytest.raises(mc.StudyError, match="different study"):
        mc.compare(plant.with_params(k1=0.7), {"PI": pi_factory}, {"a": grid["nabla=-0.20,noise=0.00"]},
                   store=tmp_path, progress=False)


class Explodes(mc.Controller):
    name = "explodes"

    def step(self, obs):
        raise RuntimeError("boom")


def test_model_free_runs_go_in_batches_and_equal_the_per_run_engine(monkeypatch):
    plant, controllers, grid = study_parts()
    import mfpc_casadi.study as study

    batched = mc.compare(plant, controllers, grid, seeds=2, progress=False)
    monkeypatch.setattr(study, "supports_batch", lambda controller: False)
    per_run = mc.compare(plant, controllers, grid, seeds=2, progress=False)
    cols = [c for c in batched.table.columns if c not in TIMING and batched.table[c].dtype.kind == "f"]
    np.testing.assert_allclose(batched.table[cols].to_numpy(float), per_run.table[cols].to_numpy(float),
                               rtol=1e-9, atol=1e-12)
    assert (batched.table["status"] == per_run.table["status"]).all()


def test_a_failing_run_is_recorded_and_the_study_goes_on():
    plant, _, grid = study_parts()
    cmp = mc.compare(plant, {"bad": Explodes, "PI": pi_factory}, grid, progress=False)
    bad = cmp.table[cmp.table.controller == "bad"]
    assert bad["failed"].all() and bad["status"].str.contains("boom").all()
    assert (bad["h2.iae"] == np.inf).all()
    assert cmp.table[cmp.table.controller == "PI"]["ok"].all()
    s = cmp.summary()
    assert int(s[s.controller == "bad"]["failed"].sum()) == 4


@pytest.mark.parametrize("kwargs,match", [
    (dict(controllers={"PI": pi_factory()}), "factory"),
    (dict(controllers={"PI": lambda: "not a controller"}), "not a Controller"),
    (dict(controllers=[("PI", pi_factory), ("PI", pi_factory)]), "unique"),
    (dict(controllers=pi_factory), "map a name"),
    (dict(scenarios={"cstr": plants.cstr_scenario(duration=1.0)}), "does not fit plant"),
    (dict(scenarios=[("a", plants.two_tanks_scenario(duration=1.0))] * 2), "unique"),
    (dict(seeds="3"), "seeds"),
    (dict(seeds=[0, -1]), "non-negative"),
    (dict(seeds=True), "seeds"),
    (dict(keep="everything"), "keep"),
])
def test_bad_input_is_a_clear_error(kwargs, match):
    args = dict(plant=plants.two_tanks(), controllers={"PI": pi_factory},
                scenarios=plants.two_tanks_scenario(duration=1.0), progress=False)
    args.update(kwargs)
    with pytest.raises(mc.StudyError, match=match):
        mc.compare(**args)


def test_keep_results_and_save(tmp_path):
    plant, controllers, grid = study_parts()
    cmp = mc.compare(plant, controllers, grid, seeds=2, keep="results", progress=False)
    assert len(cmp.results) == 16
    paths = {p.name for p in cmp.save(tmp_path)}
    assert {"runs.csv", "summary.md", "overlay.png", "distributions.png"} <= paths
    assert ("runs.parquet" in paths) == (pytest.importorskip("pyarrow") is not None)
    import pandas as pd

    back = pd.read_csv(tmp_path / "runs.csv")
    assert len(back) == 16 and json.dumps(cmp.summary().to_dict("records"), default=str)
