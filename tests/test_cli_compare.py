"""`mfpc-casadi compare STUDY`: a user's study file or module through mc.compare, its options and errors."""

import json
import sys
import textwrap
from pathlib import Path

import pandas as pd
import pytest

from mfpc_casadi.cli import main
from tests.cli_helpers import one_error_line as _one_error_line
from tests.cli_helpers import run_cli as _code

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"

#: A tiny two-tank study: 2 controllers (one factory defined in the file itself), 2 scenarios of 20 s.
TINY = '''
import functools

import mfpc_casadi as mc
from mfpc_casadi import plants


def pi():  # a module-level factory of this file: worker processes must import the file to run it
    return mc.PI([mc.PILoop("h2", "u", kp=0.5, ti=20.0)])


def true_tanks(nabla):
    return plants.two_tanks(nabla=nabla)


def study():
    grid = mc.scenario_grid(plants.two_tanks_scenario(duration=20.0),
                            mc.true_plant_axis("nabla", [0.0, 0.2], true_tanks))
    ip = functools.partial(mc.IntelligentP, [mc.IPLoop("h2", "u", alpha=5.0, window=3.0, gain=0.2)])
    return plants.two_tanks(), {"PI": pi, "iP": ip}, grid


def one():
    return plants.two_tanks(), {"PI": pi}, plants.two_tanks_scenario(duration=10.0)
'''


@pytest.fixture
def tiny(tmp_path):
    path = tmp_path / "tiny_study.py"
    path.write_text(TINY)
    return path


def _table(out: Path) -> pd.DataFrame:
    t = pd.read_csv(out / "runs.csv")
    return t.drop(columns=["step_median_s", "step_max_s"]).sort_values(["controller", "scenario", "seed"]) \
        .reset_index(drop=True)


def test_a_study_file_runs_saves_the_comparison_and_prints_its_summary(tiny, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["compare", str(tiny), "--seeds", "2", "--out", str(out)]) == 0
    stdout = capsys.readouterr().out
    assert stdout.startswith("| controller | scenario | knowledge | runs |") and "| PI | nabla=+0.20 |" in stdout
    assert "tiny_study: 8 runs (0 diverged, 0 failed)" in stdout
    assert {"runs.csv", "summary.md", "overlay.png", "distributions.png"} <= {p.name for p in out.iterdir()}
    t = pd.read_csv(out / "runs.csv")
    assert len(t) == 2 * 2 * 2 and sorted(t["seed"].unique()) == [0, 1] and t["ok"].all()
    assert (out / "summary.md").read_text().startswith("| controller |")
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # atomic writes left nothing behind


def test_seed_shifts_the_seeds_and_json_prints_the_summary(tiny, tmp_path, capsys):
    assert main(["compare", f"{tiny}:study", "--seed", "5", "--seeds", "2", "--json", "--out", str(tmp_path)]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["study"] == "tiny_study" and doc["runs"] == 8 and doc["seeds"] == [5, 6]
    assert {r["controller"] for r in doc["summary"]} == {"PI", "iP"} and "runs.csv" in doc["files"]


def test_a_module_function_and_the_default_out_folder(tiny, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # `tiny_study` is importable from here, as with `python -m`
    monkeypatch.delitem(sys.modules, "tiny_study", raising=False)
    assert main(["compare", "tiny_study:one"]) == 0
    assert len(pd.read_csv(tmp_path / "results" / "one" / "runs.csv")) == 1
    assert "one: 1 runs" in capsys.readouterr().out


def test_the_same_table_with_worker_processes(tiny, tmp_path, capsys):
    assert main(["compare", str(tiny), "--seeds", "2", "--out", str(tmp_path / "here")]) == 0
    assert main(["compare", str(tiny), "--seeds", "2", "--workers", "2", "--out", str(tmp_path / "pool")]) == 0
    pd.testing.assert_frame_equal(_table(tmp_path / "here"), _table(tmp_path / "pool"))


def test_a_store_resumes_and_runs_nothing_again(tiny, tmp_path, monkeypatch, capsys):
    import mfpc_casadi.comparison.runner as study

    store = tmp_path / "store"
    assert main(["compare", str(tiny), "--store", str(store), "--out", str(tmp_path / "a")]) == 0
    assert len(list((store / "runs").glob("*.json"))) == 4
    assert f"; 0 of 4 runs reused from store {store};" in capsys.readouterr().out
    real_job, real_batch, kept = study.run_job, study.run_batch, []

    def counted_job(plant, factory, scenario, job, keep="metrics"):
        kept.append(keep)
        return real_job(plant, factory, scenario, job, keep)

    def counted_batch(plant, factory, scenarios, jobs, keep="metrics"):
        kept.extend([keep] * len(jobs))
        return real_batch(plant, factory, scenarios, jobs, keep)

    monkeypatch.setattr(study, "run_job", counted_job)
    monkeypatch.setattr(study, "run_batch", counted_batch)
    assert main(["compare", str(tiny), "--store", str(store), "--out", str(tmp_path / "b")]) == 0
    assert kept == ["results", "results"]  # only the overlay figure's runs, one per controller
    assert f"; 4 of 4 runs reused from store {store};" in capsys.readouterr().out
    assert main(["compare", str(tiny), "--store", str(store), "--json", "--out", str(tmp_path / "c")]) == 0
    assert json.loads(capsys.readouterr().out)["reused_runs"] == 4
    pd.testing.assert_frame_equal(_table(tmp_path / "a"), _table(tmp_path / "b"))


def test_a_dask_scheduler_runs_a_study_file(tiny, tmp_path, capsys):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, processes=True, threads_per_worker=1,
                                  dashboard_address=None) as cluster:
        assert main(["compare", str(tiny), "--scheduler", cluster.scheduler_address,
                     "--out", str(tmp_path / "dask")]) == 0
    assert main(["compare", str(tiny), "--out", str(tmp_path / "here")]) == 0
    pd.testing.assert_frame_equal(_table(tmp_path / "here"), _table(tmp_path / "dask"))


def test_without_dask_scheduler_is_a_one_line_hint(tiny, tmp_path, monkeypatch, capsys):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "distributed" else real(name, *a))
    assert _code(["compare", str(tiny), "--scheduler", "tcp://127.0.0.1:8786", "--out", str(tmp_path)]) == 2
    assert "pip install mfpc-casadi[distributed]" in _one_error_line(capsys)


def test_an_unreachable_scheduler_is_a_one_line_error(tiny, tmp_path, monkeypatch, capsys):
    distributed = pytest.importorskip("distributed")

    def refuse(*args, **kwargs):
        raise OSError("Timed out trying to connect to tcp://127.0.0.1:1")

    monkeypatch.setattr(distributed, "Client", refuse)
    assert _code(["compare", str(tiny), "--scheduler", "tcp://127.0.0.1:1", "--out", str(tmp_path)]) == 2
    err = _one_error_line(capsys)
    assert "--scheduler tcp://127.0.0.1:1: cannot connect" in err and "dask scheduler" in err


BAD_STUDIES = {
    "raises": ("def study():\n    return 1 / 0\n", "study() raised ZeroDivisionError"),
    "syntax": ("def study(:\n", "cannot import study"),
    "import": ("import no_such_module_here\n", "ModuleNotFoundError"),
    "shape": ("def study():\n    return 1, 2\n", "returned a tuple of 2"),
    "missing": ("x = 1\n", "no function 'study'"),
    "refused": ("import mfpc_casadi as mc\nfrom mfpc_casadi import plants\n"
                "def study():\n    return plants.two_tanks(), {'PI': 3}, plants.two_tanks_scenario(duration=5.0)\n",
                "controller 'PI': give a factory"),
    "other_plant": ("import functools\nimport mfpc_casadi as mc\nfrom mfpc_casadi import plants\n"
                    "def study():\n    return plants.two_tanks(), {'C': mc.ConstantInput}, plants.cstr_scenario()\n",
                    "does not fit plant"),
    "factory": ("import mfpc_casadi as mc\nfrom mfpc_casadi import plants\n"
                "def pi_fast():\n    raise ValueError('kp must be positive, got -1')\n"
                "def study():\n    return plants.two_tanks(), {'PI-fast': pi_fast}, plants.two_tanks_scenario(duration=5.0)\n",
                "controller 'PI-fast': its factory raised ValueError: kp must be positive, got -1"),
    "empty": ("import mfpc_casadi as mc\nfrom mfpc_casadi import plants\n"
              "def study():\n    return plants.two_tanks(), {'C': mc.ConstantInput}, {}\n",
              "no scenarios given"),
}


@pytest.mark.parametrize("kind", sorted(BAD_STUDIES))
def test_a_bad_study_is_one_line_and_exit_2(kind, tmp_path, capsys):
    text, message = BAD_STUDIES[kind]
    path = tmp_path / f"bad_{kind}.py"
    path.write_text(text)
    assert _code(["compare", str(path), "--out", str(tmp_path / "out")]) == 2
    err = _one_error_line(capsys)
    assert err.startswith("mfpc-casadi: error:") and message in err, err
    if kind == "raises":
        assert f"{path}:2" in err  # where it went wrong


@pytest.mark.parametrize("argv,message", [
    (["compare", "no/such/study.py"], "not found"),
    (["compare", "no_such_plant"], "or give a study"),
    (["compare", "cstr", "--seeds", "2"], "--seeds apply to a study"),
    (["compare", "cstr", "--workers", "2", "--store", "s"], "--workers, --store apply to a study"),
    (["compare", "pkg.mod:1x"], "function name"),
    (["compare", "x.py", "--seeds", "0"], "positive whole number"),
    (["compare", "x.py", "--workers", "two"], "positive whole number"),
    (["compare", "x.py", "--workers", "2", "--scheduler", "tcp://h:1"], "not allowed with argument"),
])
def test_bad_options_are_one_line_and_exit_2(argv, message, tmp_path, capsys):
    assert _code(argv + ["--out", str(tmp_path)]) == 2
    err = _one_error_line(capsys)
    assert err.startswith("mfpc-casadi: error:") and message in err, err


def test_out_is_checked_before_the_study_is_loaded(tmp_path, capsys):
    marker = tmp_path / "imported"
    path = tmp_path / "s.py"
    path.write_text(f"open({str(marker)!r}, 'w').close()\ndef study():\n    raise AssertionError\n")
    a_file = tmp_path / "a-file"
    a_file.write_text("")
    assert _code(["compare", str(path), "--out", str(a_file)]) == 2
    assert "--out" in _one_error_line(capsys) and not marker.exists()


def test_a_lambda_factory_cannot_go_to_workers_and_says_why(tmp_path, capsys):
    path = tmp_path / "lam.py"
    path.write_text("import mfpc_casadi as mc\nfrom mfpc_casadi import plants\n"
                    "def study():\n    return plants.two_tanks(), {'PI': lambda: mc.ConstantInput()}, "
                    "plants.two_tanks_scenario(duration=5.0)\n")
    assert _code(["compare", str(path), "--workers", "2", "--out", str(tmp_path / "o")]) == 2
    err = _one_error_line(capsys)
    assert "controller 'PI' cannot be sent to the workers" in err and "module-level" in err


@pytest.mark.parametrize("store", [False, True])
def test_ctrl_c_is_one_line_and_exit_130(store, tmp_path, capsys):
    path = tmp_path / "ctrl_c.py"
    path.write_text("from mfpc_casadi import plants\n"
                    "def stop():\n    raise KeyboardInterrupt\n"
                    "def study():\n    return plants.two_tanks(), {'X': stop}, plants.two_tanks_scenario(duration=5.0)\n")
    extra = ["--store", str(tmp_path / "store")] if store else []
    assert main(["compare", str(path), "--out", str(tmp_path / "o")] + extra) == 130
    err = _one_error_line(capsys)
    if store:
        assert err.startswith("mfpc-casadi: interrupted (finished runs are kept in") and "resumes" in err
    else:
        assert err == "mfpc-casadi: interrupted"


def test_the_chemostat_example_runs_at_a_tiny_size(tmp_path, capsys):
    """examples/chemostat_study.py through the command, its grid cut to 2 scenarios of 3 h."""
    tiny = tmp_path / "tiny_chemostat.py"
    tiny.write_text(textwrap.dedent(f"""
        import dataclasses
        import sys
        sys.path.insert(0, {str(EXAMPLES)!r})
        import chemostat_study

        def study():
            plant, controllers, grid = chemostat_study.study()
            names = ["mu_max=0.4,noise=0.02", "mu_max=0.6,noise=0.00"]
            return plant, controllers, {{n: dataclasses.replace(grid[n], duration=3.0) for n in names}}
    """))
    out = tmp_path / "out"
    assert main(["compare", str(tiny), "--out", str(out)]) == 0
    t = pd.read_csv(out / "runs.csv")
    assert sorted(t["controller"].unique()) == ["MFPC", "NMPC", "PI", "iP"] and len(t) == 8
    assert t["ok"].all() or (t["status"].str.startswith("ok")).all()
    assert {"overlay.png", "distributions.png", "summary.md"} <= {p.name for p in out.iterdir()}


def test_the_chemostat_example_is_a_whole_study():
    sys.path.insert(0, str(EXAMPLES))
    try:
        import chemostat_study
    finally:
        sys.path.remove(str(EXAMPLES))
    import mfpc_casadi as mc

    plant, controllers, grid = chemostat_study.study()
    assert isinstance(plant, mc.Plant) and len(grid) == 6 and set(controllers) == {"MFPC", "iP", "PI", "NMPC"}
    assert all(isinstance(f(), mc.Controller) for f in controllers.values())
    for scenario in grid.values():
        scenario.validate(plant)
    code = (EXAMPLES / "chemostat_study.py").read_text()
    assert len([line for line in code.splitlines() if line.strip() and not line.lstrip().startswith("#")]) <= 40
