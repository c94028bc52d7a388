"""mc.compare: one table per study, the same with any executor, resumable from its store."""

import dataclasses
import functools
import json
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.reproduce.experiments.mfpc import TANKS_MFPC_LOOPS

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

    monkeypatch.setattr("mfpc_casadi.comparison.runner.run_job", no_runs)
    monkeypatch.setattr("mfpc_casadi.comparison.runner.run_batch", no_runs)
    again = mc.compare(plant, controllers, grid, seeds=2, store=tmp_path, progress=False)
    same_table(first, again)
    assert again.table[TIMING].equals(first.table[TIMING])  # stored rows come back as they were


def test_an_interrupted_study_resumes_to_the_complete_table(tmp_path, monkeypatch):
    plant, controllers, grid = study_parts()
    complete = mc.compare(plant, controllers, grid, progress=False)
    import mfpc_casadi.comparison.runner as study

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
    with pytest.raises(mc.comparison.StudyError, match="different study"):
        mc.compare(plant, {"PI": pi_factory}, {"a": grid["nabla=+0.20,noise=0.10"]}, store=tmp_path, progress=False)
    with pytest.raises(mc.comparison.StudyError, match="different study"):
        mc.compare(plant.with_params(k1=0.7), {"PI": pi_factory}, {"a": grid["nabla=-0.20,noise=0.00"]},
                   store=tmp_path, progress=False)


class Explodes(mc.Controller):
    name = "explodes"

    def step(self, obs):
        raise RuntimeError("boom")


def test_model_free_runs_go_in_batches_and_equal_the_per_run_engine(monkeypatch):
    plant, controllers, grid = study_parts()
    import mfpc_casadi.comparison.runner as study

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
    (dict(controllers={}), "no controllers given"),
    (dict(controllers=[]), "no controllers given"),
    (dict(scenarios={}), "no scenarios given"),
    (dict(scenarios=[]), "no scenarios given"),
])
def test_bad_input_is_a_clear_error(kwargs, match):
    args = dict(plant=plants.two_tanks(), controllers={"PI": pi_factory},
                scenarios=plants.two_tanks_scenario(duration=1.0), progress=False)
    args.update(kwargs)
    with pytest.raises(mc.comparison.StudyError, match=match):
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


# ------------------------------------------------------------------------ the store keys runs by the controller's settings

def pi_with(kp):
    return functools.partial(mc.PI, [mc.PILoop("h2", "u", kp=kp, ti=20.0)])


def small_parts():
    grid = mc.scenario_grid(plants.two_tanks_scenario(duration=20.0), mc.noise_axis([0.0, 0.1]))
    return plants.two_tanks(), grid


def runs_of(monkeypatch):
    """Record which controllers' runs are computed (both engines)."""
    import mfpc_casadi.comparison.runner as study

    computed = []
    real_job, real_batch = study.run_job, study.run_batch

    def job(plant, factory, scenario, j, keep="metrics"):
        computed.append(j.controller)
        return real_job(plant, factory, scenario, j, keep)

    def batch(plant, factory, scenarios, jobs, keep="metrics"):
        computed.extend(j.controller for j in jobs)
        return real_batch(plant, factory, scenarios, jobs, keep)

    monkeypatch.setattr(study, "run_job", job)
    monkeypatch.setattr(study, "run_batch", batch)
    return computed


def test_a_controller_changed_under_the_same_name_is_run_again_and_only_it(tmp_path, monkeypatch):
    plant, grid = small_parts()
    mfpc = functools.partial(mc.MFPC, TANKS_MFPC_LOOPS)
    first = mc.compare(plant, {"MFPC": mfpc, "PI": pi_with(0.5)}, grid, seeds=2, store=tmp_path, progress=False)
    assert first.reused_runs == 0
    computed = runs_of(monkeypatch)
    retuned = mc.compare(plant, {"MFPC": mfpc, "PI": pi_with(2.0)}, grid, seeds=2, store=tmp_path, progress=False)
    # PI's 4 runs are computed again with the new gain, MFPC's 4 come from the store
    assert sorted(computed) == ["PI"] * 4 and retuned.reused_runs == 4
    fresh = mc.compare(plant, {"PI": pi_with(2.0)}, grid, seeds=2, progress=False)
    pi_rows = retuned.table[retuned.table.controller == "PI"].reset_index(drop=True)
    np.testing.assert_allclose(pi_rows["h2.iae"], fresh.table["h2.iae"], rtol=1e-12)
    old = first.table[first.table.controller == "PI"]["h2.iae"].to_numpy()
    assert np.all(np.abs(pi_rows["h2.iae"].to_numpy() - old) > 1e-3 * old)  # the stale figures are gone
    same_table(type(first)(table=first.table[first.table.controller == "MFPC"]),
               type(first)(table=retuned.table[retuned.table.controller == "MFPC"]))
    # the store now holds the new PI: a third call reuses all 8, and the old gain is run again
    computed.clear()
    assert mc.compare(plant, {"MFPC": mfpc, "PI": pi_with(2.0)}, grid, seeds=2, store=tmp_path,
                      progress=False).reused_runs == 8 and computed == []
    assert mc.compare(plant, {"PI": pi_with(0.5)}, grid, seeds=2, store=tmp_path, progress=False).reused_runs == 0
    meta = json.loads((tmp_path / "study.json").read_text())
    assert set(meta["controllers"]) == {"MFPC", "PI"} and all(len(h) == 64 for h in meta["controllers"].values())


def test_a_changed_setting_deep_in_a_controller_changes_its_hash():
    from mfpc_casadi.comparison.fingerprints import controller_hash
    from mfpc_casadi.reproduce.experiments.nmpc import TANKS_NMPC

    base = controller_hash(mc.NMPC(TANKS_NMPC))
    assert base == controller_hash(mc.NMPC(TANKS_NMPC))
    for change in (dict(R=1.0 + 1e-12), dict(preview=True), dict(input_bounds={"u": (0.03, float("inf"))}),
                   dict(model=plants.two_tanks(nabla=0.1))):
        assert controller_hash(mc.NMPC(dataclasses.replace(TANKS_NMPC, **change))) != base, change
    loops = list(TANKS_MFPC_LOOPS)
    other = [dataclasses.replace(loops[0], alpha=loops[0].alpha * 1.01)] + loops[1:]
    assert controller_hash(mc.MFPC(loops)) != controller_hash(mc.MFPC(other))
    from mfpc_casadi.comparison.fingerprints import describe

    a = np.array([1.0, 2.0])
    assert describe(a) == describe(a.copy()) != describe(np.array([1.0, 2.0 + 2**-51]))
    assert describe(a) != describe(a.astype(np.float32)) and describe(a) != describe(a.reshape(2, 1))
    assert describe({"x", "y"}) == describe({"y", "x"}) and describe(0.1) != describe(0.1 + 2**-56)


def test_a_corrupted_run_file_is_named_with_the_fix(tmp_path):
    plant, grid = small_parts()
    mc.compare(plant, {"PI": pi_with(0.5)}, grid, store=tmp_path, progress=False)
    victim = sorted((tmp_path / "runs").glob("*.json"))[0]
    victim.write_text(victim.read_text()[:20])  # a half-written file, as a full disk leaves
    with pytest.raises(mc.comparison.StudyError, match="corrupted") as err:
        mc.compare(plant, {"PI": pi_with(0.5)}, grid, store=tmp_path, progress=False)
    assert str(victim) in str(err.value) and "delete that file" in str(err.value)
    victim.unlink()  # the fix the message gives: that run alone is computed again
    assert mc.compare(plant, {"PI": pi_with(0.5)}, grid, store=tmp_path, progress=False).reused_runs == 1


def test_a_run_file_without_a_controller_hash_is_run_again(tmp_path):
    plant, grid = small_parts()
    first = mc.compare(plant, {"PI": pi_with(0.5)}, grid, store=tmp_path, progress=False)
    for path in (tmp_path / "runs").glob("*.json"):  # the format of older stores: the bare row
        path.write_text(json.dumps(json.loads(path.read_text())["row"]))
    meta = json.loads((tmp_path / "study.json").read_text())
    (tmp_path / "study.json").write_text(json.dumps({**meta, "controllers": ["PI"]}))  # and a list of names
    again = mc.compare(plant, {"PI": pi_with(0.5)}, grid, store=tmp_path, progress=False)
    assert again.reused_runs == 0
    same_table(first, again)


class Opaque:
    __slots__ = ("value",)

    def __init__(self, value):
        self.value = value


class HoldsOpaque(mc.PI):
    def __init__(self):
        super().__init__([mc.PILoop("h2", "u", kp=0.5, ti=20.0)])
        self.handle = Opaque(1)


def test_an_undescribable_controller_is_never_reused_and_says_so(tmp_path):
    plant, grid = small_parts()
    with pytest.warns(mc.comparison.StoreWarning, match=r"'odd'.*controller\.handle is a .*Opaque.*run again every time"):
        mc.compare(plant, {"odd": HoldsOpaque}, grid, store=tmp_path, progress=False)
    with pytest.warns(mc.comparison.StoreWarning):
        assert mc.compare(plant, {"odd": HoldsOpaque}, grid, store=tmp_path, progress=False).reused_runs == 0


class Flaky:
    """A factory that works at its first ``ok`` calls, then raises."""

    def __init__(self, ok):
        self.calls, self.ok = 0, ok

    def __call__(self):
        self.calls += 1
        if self.calls > self.ok:
            raise ValueError(f"call {self.calls}: out of licences")
        return mc.PI([mc.PILoop("h2", "u", kp=0.5, ti=20.0)])


def test_a_factory_that_raises_is_named():
    plant, grid = small_parts()
    with pytest.raises(mc.comparison.StudyError, match=r"controller 'PI-fast': its factory raised ValueError: call 1: out of"):
        mc.compare(plant, {"PI-fast": Flaky(0), "PI": pi_factory}, grid, progress=False)
    # raising from its second call on (in the runs): those runs fail, named; the others go on
    cmp = mc.compare(plant, {"PI-fast": Flaky(1), "PI": pi_factory}, grid, seeds=2, progress=False)
    bad = cmp.table[cmp.table.controller == "PI-fast"]
    assert len(bad) == 4 and bad["failed"].all()
    assert bad["status"].str.contains("failed before the run: its factory raised ValueError").all()
    assert cmp.table[cmp.table.controller == "PI"]["ok"].all()


# ------------------------------------------------------------------------ equal information

def test_an_mpc_with_set_point_preview_says_so_in_the_table_and_the_summary():
    plant = plants.two_tanks()
    op = plant.steady_state(fix={"h2": 4.0}, guess={"h1": 4.0, "u": 1.0})
    lmpc = functools.partial(mc.LinearMPC, op, n_horizon=10, Q=1.0, R=1.0)
    controllers = {"LinearMPC+preview": lmpc, "LinearMPC": functools.partial(lmpc, preview=False), "PI": pi_factory}
    cmp = mc.compare(plant, controllers, plants.two_tanks_scenario(duration=10.0), progress=False)
    knows = dict(zip(cmp.table.controller, cmp.table.knowledge))
    assert knows == {"LinearMPC+preview": "linear model (at an operating point); previews set-points",
                     "LinearMPC": "linear model (at an operating point)", "PI": "nothing (tuned gains)"}
    s = cmp.summary()
    assert list(s.columns[:3]) == ["controller", "scenario", "knowledge"]
    assert dict(zip(s.controller, s.knowledge)) == knows
    assert "previews set-points" in cmp.to_markdown(by=("controller",))
    assert "knowledge" not in cmp.summary(by=("scenario",))  # a group of several controllers has none


def test_the_shipped_studies_and_experiments_give_every_controller_the_same_information():
    from mfpc_casadi.controllers.mpc_common import PREVIEW_KNOWLEDGE
    from mfpc_casadi.reproduce import experiments, robustness
    from mfpc_casadi.reproduce.experiments.nmpc import CSTR_NMPC, TANKS_NMPC

    assert not CSTR_NMPC.preview and not TANKS_NMPC.preview  # the learned-model NMPCs are TANKS_NMPC's
    built = [f() for study in (robustness.two_tanks_robustness, robustness.cstr_robustness) for f in study()[1].values()]
    # every experiment but the learned-model ones (which train a model first; see above)
    built += [experiments.get(name).build()[1] for name in experiments.names()
              if name not in ("two_tanks-nn-nmpc", "two_tanks-greybox-nmpc")]
    assert len(built) > 20 and not [c.knowledge for c in built if PREVIEW_KNOWLEDGE in c.knowledge]


def test_a_model_plant_differing_in_a_constant_of_its_ode_changes_the_hash():
    from mfpc_casadi.comparison.fingerprints import controller_hash

    def tank(leak):  # the constant is in the ODE, not a parameter; CasADi prints it rounded to 1
        return mc.Plant("tank", ["h"], ["u"], {}, lambda x, u, p: {"h": u.u - leak * x.h}, bounds={"u": (0, 5)})

    hashes = {controller_hash(mc.NMPC(model=tank(leak))) for leak in (1.0, 1.0 + 2**-52, 1.0)}
    assert len(hashes) == 2


def test_the_hash_is_the_same_in_another_process():
    import os
    import subprocess
    import sys

    from mfpc_casadi.comparison.fingerprints import controller_hash
    from mfpc_casadi.reproduce import experiments

    names = ("two_tanks-mfpc", "two_tanks-heol", "two_tanks-nmpc", "cstr-lmpc", "cstr-pi")
    code = ("import sys\nfrom mfpc_casadi.reproduce import experiments\nfrom mfpc_casadi.comparison.fingerprints import controller_hash\n"
            "for name in sys.argv[1:]:\n    print(controller_hash(experiments.get(name).build()[1]))\n")
    env = {**os.environ, "PYTHONHASHSEED": "12345"}  # another order of sets and dicts of strings
    there = subprocess.run([sys.executable, "-c", code, *names], env=env, capture_output=True, text=True, check=True)
    here = [controller_hash(experiments.get(name).build()[1]) for name in names]
    assert there.stdout.split() == here and len(set(here)) == len(names)
