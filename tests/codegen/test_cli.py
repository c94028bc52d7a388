"""``mfpc-casadi codegen EXPERIMENT --out DIR``: the experiment's controller as C, the
files and the state struct's size printed; a one-line error and exit 2 for what cannot be generated."""

import dataclasses
import re
import shutil

import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi.codegen.compiled import CompiledController
from mfpc_casadi.codegen.generate import generate_c, scenario_setup
from mfpc_casadi.reproduce import experiments, studies
from tests.cli_helpers import one_error_line, run_cli

needs_cc = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler 'cc' on PATH; install gcc")


@needs_cc
def test_codegen_writes_the_files_and_prints_them_and_the_state_size(tmp_path, capsys):
    out = tmp_path / "c"
    assert run_cli(["codegen", "two_tanks-mfpc", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    names = ["two_tanks_mfpc.h", "two_tanks_mfpc.c", "two_tanks_mfpc.json"]  # the default prefix: - as _
    assert sorted(p.name for p in out.iterdir()) == sorted(names)  # and no scratch folder left behind
    for name in names:
        assert str(out / name) in printed
    size = int(re.search(r"two_tanks_mfpc_state: (\d+) bytes", printed).group(1))
    assert size == CompiledController(str(out)).state_size
    # the files are generate_c's for the setup the experiment runs with
    model, ctrl, sc = experiments.get("two_tanks-mfpc").build()
    expected = generate_c(ctrl, scenario_setup(model, sc), str(tmp_path / "api"), "two_tanks_mfpc")
    assert (out / "two_tanks_mfpc.c").read_text() == open(expected.source).read()


@needs_cc
def test_codegen_output_runs_in_the_loop_like_the_python_controller(tmp_path, capsys):
    assert run_cli(["codegen", "cstr-mfpc", "--out", str(tmp_path), "--name", "cstr_ctrl"]) == 0
    assert "cstr_ctrl_state:" in capsys.readouterr().out
    model, ctrl, sc = experiments.get("cstr-mfpc").build()
    short = dataclasses.replace(sc, duration=10.0)
    ref = mc.simulate(model, ctrl, short)
    res = mc.simulate(model, CompiledController(str(tmp_path)), short)
    assert np.allclose(res.u, ref.u, rtol=1e-12, atol=0.0)


@needs_cc
def test_codegen_heol_tabulates_the_experiments_schedule_and_runs_like_python(tmp_path, capsys):
    assert run_cli(["codegen", "two_tanks-heol", "--out", str(tmp_path), "--name", "tanks_heol"]) == 0
    assert "HEOL (update 'play')" in capsys.readouterr().out
    assert "tabulated for samples 0..4000" in (tmp_path / "tanks_heol.h").read_text()
    model, ctrl, sc = experiments.get("two_tanks-heol").build()
    short = dataclasses.replace(sc, duration=120.0)  # a shorter run of the same schedule: accepted
    ref = mc.simulate(model, ctrl, short)
    res = mc.simulate(model, CompiledController(str(tmp_path)), short)
    assert np.allclose(res.u, ref.u, rtol=1e-12, atol=0.0)


def test_codegen_float_precision_is_recorded(tmp_path, capsys):
    assert run_cli(["codegen", "two_tanks-ip", "--out", str(tmp_path), "--precision", "float"]) == 0
    assert "typedef float two_tanks_ip_real;" in (tmp_path / "two_tanks_ip.h").read_text()
    assert ", float" in capsys.readouterr().out


def test_codegen_without_a_compiler_still_writes_and_says_the_size_is_not_measured(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(shutil, "which", lambda name: None)
    assert run_cli(["codegen", "two_tanks-ip", "--out", str(tmp_path), "--name", "ip"]) == 0
    assert "ip_state: not measured (no C compiler" in capsys.readouterr().out
    assert (tmp_path / "ip.c").exists() and (tmp_path / "ip.h").exists()


@pytest.mark.parametrize("argv,says", [
    (["codegen", "two_tanks-nmpc"], "cannot generate C for 'NMPC'"),
    (["codegen", "cstr-lmpc"], "cannot generate C for 'LinearMPC'"),
    (["codegen", "two_tanks-pi"], "cannot generate C for 'PI'"),
    (["codegen", "two_tanks-mfpc2-constrained", "--precision", "float"], "double precision only"),
    (["codegen", "two_tanks-mfpc", "--name", "2tanks"], "is not a C identifier"),
    (["codegen", "two_tanks-mfpc", "--name", "int"], "is a C keyword"),
    (["codegen", "two_tanks-mfpc", "--precision", "half"], "invalid choice: 'half'"),
    (["codegen", "no-such-experiment"], "unknown experiment 'no-such-experiment'"),
    (["codegen", studies.names()[0]], "is a study, not an experiment"),
])
def test_codegen_refusals_are_one_line_exit_2_and_write_nothing(tmp_path, capsys, argv, says):
    out = tmp_path / "c"
    assert run_cli([*argv, "--out", str(out)]) == 2
    err = one_error_line(capsys)
    assert err.startswith("mfpc-casadi: error:") and says in err, err
    assert not out.exists()  # refused before --out is even created


@pytest.mark.parametrize("argv,says", [
    (["codegen", "two_tanks-mfpc"], "the following arguments are required: --out"),
    (["codegen", "two_tanks-mfpc", "--out", "FILE"], "it is a file, not a folder"),
])
def test_codegen_out_is_required_and_checked(tmp_path, capsys, argv, says):
    afile = tmp_path / "afile"
    afile.write_text("x")
    argv = [str(afile) if a == "FILE" else a for a in argv]
    assert run_cli(argv) == 2
    assert says in one_error_line(capsys)
