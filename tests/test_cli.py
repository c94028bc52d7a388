"""The command line: list, run, compare, reproduce, and its errors."""

import json
import subprocess
import sys

import pytest

from mfpc_casadi.cli import main
from mfpc_casadi.reproduce import experiments


def test_list_shows_the_registered_experiments(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    assert "cstr-pi" in out and "two_tanks-pi" in out


def test_run_tanks_pi_json_prints_metrics(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "mfpc_casadi", "run", "two_tanks-pi", "--json", "--out", str(tmp_path)],
        capture_output=True, text=True, check=True,
    )
    metrics = json.loads(proc.stdout)
    assert metrics["experiment"] == "two_tanks-pi" and metrics["controller"] == "PI"
    assert metrics["outputs"]["h2"]["final_abs_error"] < 0.05
    assert (tmp_path / "two_tanks-pi.png").stat().st_size > 10_000
    assert json.loads((tmp_path / "two_tanks-pi.json").read_text()) == metrics


def test_run_cstr_pi_writes_figure(tmp_path, capsys):
    assert main(["run", "cstr-pi", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "cstr-pi.png").exists()


def test_compare_writes_tables(tmp_path, capsys):
    assert main(["compare", "cstr", "--out", str(tmp_path)]) == 0
    assert "| cstr-pi |" in capsys.readouterr().out
    assert (tmp_path / "compare-cstr.csv").exists() and (tmp_path / "compare-cstr.md").exists()


@pytest.mark.parametrize("argv", [["run", "no-such-experiment"], ["compare", "no-such-plant"],
                                  ["run", "cstr-pi", "--seed", "abc"], ["frobnicate"], ["run"]])
def test_bad_names_and_options_give_one_line_and_exit_2(argv, capsys):
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("mfpc-casadi: error:") and len(err.splitlines()) == 1


def test_every_experiment_has_a_plant_key_and_builds():
    for name in experiments.names():
        exp = experiments.get(name)
        model, controller, scenario = exp.build()
        scenario.validate(model)
        assert exp.plant_key in ("cstr", "two_tanks", "van_der_pol") and exp.plant.name == model.name == exp.plant_key
