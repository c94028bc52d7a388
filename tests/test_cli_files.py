"""What the command line writes: a checked --out, atomic files, the reproduce manifest, Ctrl-C,
closed pipes and bad seeds."""

import copy
import errno
import json
import os
import pathlib
import stat
import subprocess
import sys
from datetime import datetime, timezone

import pytest
from matplotlib.figure import Figure

import mfpc_casadi
from mfpc_casadi.benchmarks import cases
from mfpc_casadi.cli import main
from mfpc_casadi.core.files import atomic_path, atomic_write_bytes, atomic_write_text
from mfpc_casadi.reproduce import experiments, identification, studies
from tests.cli_helpers import one_error_line as _one_error_line
from tests.cli_helpers import run_cli as _code

# ---------------------------------------------------------------------------- atomic helpers

def test_atomic_write_text_and_bytes_replace_the_file(tmp_path):
    target = tmp_path / "a.md"
    target.write_text("old")
    assert atomic_write_text(target, "new µ\n") == target
    assert target.read_text(encoding="utf-8") == "new µ\n"
    assert atomic_write_bytes(tmp_path / "b.bin", b"\x00\xff").read_bytes() == b"\x00\xff"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.md", "b.bin"]


@pytest.mark.parametrize("exc", [ValueError("boom"), KeyboardInterrupt()])
def test_atomic_path_leaves_the_target_and_no_temporary_file_on_failure(tmp_path, exc):
    target = tmp_path / "fig.png"
    target.write_bytes(b"old")
    with pytest.raises(type(exc)):
        with atomic_path(target) as tmp:
            assert tmp.parent == tmp_path and tmp.suffix == ".png" and tmp.exists()
            tmp.write_bytes(b"partial")
            raise exc
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["fig.png"]


def test_atomic_path_works_with_savefig_and_ordinary_permissions(tmp_path):
    target = tmp_path / "f.png"
    with atomic_path(target) as tmp:
        Figure(figsize=(1, 1)).savefig(tmp)  # the format comes from the kept suffix
    assert target.read_bytes()[:4] == b"\x89PNG"
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(target.stat().st_mode) == 0o666 & ~umask  # not mkstemp's 0o600


# ------------------------------------------------------------------- a small fake registry

class FakeExperiment:
    """Duck-typed Experiment: returns a precomputed result, draws a tiny figure."""

    def __init__(self, name, base, plant="cstr", error=None, in_comparison=True):
        self.name, self.plant_key, self.in_comparison = name, plant, in_comparison
        self.description, self._base, self._error = f"fake {name}", base, error
        self.runs = 0

    def run(self, seed=0):
        self.runs += 1
        if self._error is not None:
            raise self._error
        result = copy.copy(self._base)
        result.experiment_name = self.name
        return result

    def figure(self, result):
        return Figure(figsize=(1, 1))


@pytest.fixture(scope="module")
def base_results():
    return {"cstr": experiments.get("cstr-pi").run(), "tanks": experiments.get("two_tanks-pi").run()}


@pytest.fixture
def registry(monkeypatch, base_results):
    """``registry(*specs)`` installs fake experiments; a spec is (name, plant[, error])."""
    reg = {}

    def install(*specs):
        reg.clear()
        for name, plant, *error in specs:
            reg[name] = FakeExperiment(name, base_results[plant], plant, *error)
        return reg

    def get(name):
        if name not in reg:
            raise experiments.UnknownExperimentError(f"unknown experiment {name!r}")
        return reg[name]

    def for_plant(plant):
        found = sorted((e for e in reg.values() if e.plant_key == plant), key=lambda e: e.name)
        if not found:
            raise experiments.UnknownExperimentError(f"no experiments for plant {plant!r}")
        return found

    monkeypatch.setattr(studies, "names", lambda: [])  # the robustness studies: tests/reproduce/test_robustness.py
    monkeypatch.setattr(cases, "names", lambda: [])  # the benchmark suite: tests/benchmarks
    monkeypatch.setattr(identification, "names", lambda: [])  # tests/reproduce/test_identification.py
    monkeypatch.setattr(experiments, "names", lambda: sorted(reg))
    monkeypatch.setattr(experiments, "get", get)
    monkeypatch.setattr(experiments, "for_plant", for_plant)
    return install


def _manifest(out):
    return json.loads((out / "manifest.json").read_text())


def _no_temporary_files(out):
    hidden = [p.name for p in out.iterdir() if p.name.startswith(".") or "tmp" in p.name]
    assert hidden == []


# ------------------------------------------------------------------------------ --out check

def _bad_outs(tmp_path):
    a_file = tmp_path / "a-file"
    a_file.write_text("not a folder")
    return {"proc": "/proc/mfpc-casadi-test/results", "file": str(a_file),
            "under-file": str(a_file / "results")}


@pytest.mark.parametrize("kind", ["proc", "file", "under-file"])
@pytest.mark.parametrize("command", [["run", "a"], ["compare", "cstr"], ["reproduce"]])
def test_unwritable_out_is_refused_before_computing(kind, command, tmp_path, registry, capsys):
    reg = registry(("a", "cstr"))
    out = _bad_outs(tmp_path)[kind]
    assert _code(command + ["--out", out]) == 2
    err = _one_error_line(capsys)
    assert err.startswith("mfpc-casadi: error: --out") and out in err and "--out DIR" in err
    assert reg["a"].runs == 0
    assert (tmp_path / "a-file").read_text() == "not a folder"


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root may write anywhere")
def test_out_under_a_read_only_folder_is_refused(tmp_path, registry, capsys):
    registry(("a", "cstr"))
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o555)
    try:
        assert _code(["run", "a", "--out", str(locked / "results")]) == 2
    finally:
        locked.chmod(0o755)
    assert "Permission denied" in _one_error_line(capsys)


def test_out_where_no_file_can_be_written_is_refused(tmp_path, registry, monkeypatch, capsys):
    """What a read-only folder does to a non-root user (the probe write fails), also as root."""
    import tempfile

    def read_only(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    reg = registry(("a", "cstr"))
    monkeypatch.setattr(tempfile, "TemporaryFile", read_only)
    assert _code(["run", "a", "--out", str(tmp_path)]) == 2
    assert "(Permission denied)" in _one_error_line(capsys) and reg["a"].runs == 0


def test_out_is_created_with_its_parents_and_left_clean(tmp_path, registry, capsys):
    registry(("a", "cstr"))
    out = tmp_path / "x" / "y"
    assert main(["run", "a", "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["a.json", "a.png"]  # no probe left


# ------------------------------------------------------------------------------------ seeds

@pytest.mark.parametrize("command", [["run", "cstr-pi"], ["compare", "cstr"], ["reproduce"]])
@pytest.mark.parametrize("seed", ["-1", "1.5"])
def test_a_seed_numpy_rejects_is_a_clean_usage_error(command, seed, capsys):
    assert _code(command + ["--seed", seed]) == 2
    err = _one_error_line(capsys)
    assert err.startswith("mfpc-casadi: error:") and f"'{seed}'" in err and "non-negative" in err


# ------------------------------------------------------------------------------------ Ctrl-C

@pytest.mark.parametrize("command", [["run", "a"], ["compare", "cstr"], ["reproduce"]])
def test_ctrl_c_prints_one_line_and_exits_130(command, tmp_path, registry, capsys):
    registry(("a", "cstr", KeyboardInterrupt()))
    assert main(command + ["--out", str(tmp_path)]) == 130
    assert _one_error_line(capsys) == "mfpc-casadi: interrupted"
    _no_temporary_files(tmp_path)


def test_ctrl_c_while_saving_keeps_the_previous_figure(tmp_path, registry, monkeypatch, capsys):
    registry(("a", "cstr"))
    (tmp_path / "a.png").write_bytes(b"previous")

    def interrupted_savefig(self, fname, **kwargs):
        with open(fname, "wb") as fh:
            fh.write(b"half a png")
        raise KeyboardInterrupt

    monkeypatch.setattr(Figure, "savefig", interrupted_savefig)
    assert main(["run", "a", "--out", str(tmp_path)]) == 130
    assert (tmp_path / "a.png").read_bytes() == b"previous"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png"]


def test_ctrl_c_while_parsing_the_arguments_is_one_line(monkeypatch, capsys):
    import mfpc_casadi.cli as cli

    class SlowParser:
        def parse_args(self, argv):
            raise KeyboardInterrupt

    monkeypatch.setattr(cli, "_parser", SlowParser)
    assert main(["list"]) == 130
    assert _one_error_line(capsys) == "mfpc-casadi: interrupted"


def test_ctrl_c_while_the_command_imports_the_toolkit_is_one_line(monkeypatch, capsys):
    """The console script's launcher imports mfpc_casadi.cli inside its guard."""
    import importlib.abc

    import mfpc_casadi_cli

    class InterruptedImport(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name == "mfpc_casadi.cli":
                raise KeyboardInterrupt
            return None

    monkeypatch.delitem(sys.modules, "mfpc_casadi.cli")
    monkeypatch.setattr(sys, "meta_path", [InterruptedImport(), *sys.meta_path])
    assert mfpc_casadi_cli.main(["list"]) == 130
    assert _one_error_line(capsys) == "mfpc-casadi: interrupted"


# ------------------------------------------------------------------------------- full disk

def _no_space(*args, **kwargs):
    raise OSError(errno.ENOSPC, "No space left on device")


def test_a_full_disk_is_one_line_naming_the_file(tmp_path, registry, monkeypatch, capsys):
    registry(("a", "cstr"))
    monkeypatch.setattr(pathlib.Path, "write_text", _no_space)  # the metrics file, after the figure
    assert main(["run", "a", "--out", str(tmp_path)]) == 2
    assert _one_error_line(capsys) == f"mfpc-casadi: cannot write {tmp_path / 'a.json'}: No space left on device"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png"]   # no temporary file left


def test_a_full_disk_while_saving_a_figure_names_the_figure(tmp_path, registry, monkeypatch, capsys):
    registry(("a", "cstr"))

    def full_savefig(self, fname, **kwargs):  # matplotlib names the file it was writing: the temporary
        raise OSError(errno.ENOSPC, "No space left on device", str(fname))

    monkeypatch.setattr(Figure, "savefig", full_savefig)
    assert main(["reproduce", "--out", str(tmp_path)]) == 2
    # not "experiment a failed" (every later write would fail too), and not the hidden temporary file
    assert _one_error_line(capsys) == f"mfpc-casadi: cannot write {tmp_path / 'a.png'}: No space left on device"


def test_other_write_errors_still_show_their_traceback(tmp_path, registry, monkeypatch):
    registry(("a", "cstr"))

    def broken(*args, **kwargs):
        raise OSError(errno.EIO, "Input/output error")

    monkeypatch.setattr(pathlib.Path, "write_text", broken)
    with pytest.raises(OSError, match="Input/output error"):
        main(["run", "a", "--out", str(tmp_path)])


# ------------------------------------------------------------------------- killed runs' leftovers

def test_reproduce_removes_the_temporary_files_a_killed_run_left(tmp_path, registry, capsys):
    registry(("cstr-a", "cstr"))
    left = [".summary.0a1b2c3d.tmp.md", ".cstr-a.deadbeef.tmp.png", ".manifest.12345678.tmp.json"]
    for name in left:  # what a SIGKILL in the middle of atomic writes leaves
        (tmp_path / name).write_text("half a fi")
    mine = [".notes.tmp", "draft.tmp", ".x.0a1b2c3d.tmp.md.bak"]   # not the writer's pattern: kept
    for name in mine:
        (tmp_path / name).write_text("mine")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / left[0]).write_text("not searched")
    assert main(["reproduce", "--out", str(tmp_path)]) == 0
    names = {p.name for p in tmp_path.iterdir()}
    assert not names & set(left) and set(mine) <= names and (tmp_path / "sub" / left[0]).exists()


def test_remove_stale_temporaries_matches_the_names_atomic_path_gives(tmp_path, monkeypatch):
    from mfpc_casadi.core.files import remove_stale_temporaries

    kept = []
    for target in ("fig.png", "manifest.json", "Makefile", "archive.tar.gz"):
        with pytest.raises(KeyboardInterrupt):
            with atomic_path(tmp_path / target) as tmp:
                kept.append(tmp.name)
                monkeypatch.setattr(pathlib.Path, "unlink", lambda self, missing_ok=False: None)  # a killed writer
                raise KeyboardInterrupt
        monkeypatch.undo()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(kept)
    assert sorted(p.name for p in remove_stale_temporaries(tmp_path)) == sorted(kept)
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------------------ closed pipes

def test_run_json_into_a_closed_pipe_exits_quietly(tmp_path):
    """The reader is gone before anything is printed: no BrokenPipeError, no traceback."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "mfpc_casadi", "run", "two_tanks-pi", "--json", "--out", str(tmp_path)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()  # like `| head -n 0`, deterministic
    err = proc.stderr.read().decode()
    proc.wait(timeout=120)
    assert "Traceback" not in err and "BrokenPipeError" not in err and "Exception ignored" not in err
    assert proc.returncode == 1  # the Python docs' convention for EPIPE
    assert (tmp_path / "two_tanks-pi.json").exists()


def test_run_json_piped_into_head(tmp_path):
    command = (f"'{sys.executable}' -m mfpc_casadi run two_tanks-pi --json --out '{tmp_path}' "
               "| head -n 1")
    proc = subprocess.run(["sh", "-c", command], capture_output=True, text=True, timeout=120)
    assert proc.stdout == "{\n"
    assert "Traceback" not in proc.stderr and "BrokenPipeError" not in proc.stderr


# --------------------------------------------------------------------------------- manifest

def test_reproduce_writes_a_complete_manifest(tmp_path, registry, capsys):
    registry(("cstr-a", "cstr"), ("tanks-a", "tanks"))
    assert main(["reproduce", "--out", str(tmp_path), "--seed", "3"]) == 0
    m = _manifest(tmp_path)
    assert m["complete"] is True and m["seed"] == 3
    assert m["versions"]["mfpc_casadi"] == mfpc_casadi.__version__
    assert set(m["versions"]) == {"mfpc_casadi", "python", "numpy", "casadi"}
    started, ended = (datetime.fromisoformat(m[k]) for k in ("started", "ended"))
    assert started.utcoffset() == ended.utcoffset() == timezone.utc.utcoffset(None)
    assert started <= ended
    assert [(e["name"], e["status"], e["files"]) for e in m["experiments"]] == [
        ("cstr-a", "ok", ["cstr-a.png", "cstr-a.json"]), ("tanks-a", "ok", ["tanks-a.png", "tanks-a.json"])]
    listed = {f for e in m["experiments"] for f in e["files"]} | set(m["summary_files"])
    assert set(m["summary_files"]) == {"summary.csv", "summary.md", "compare-cstr.csv", "compare-cstr.md",
                               "compare-tanks.csv", "compare-tanks.md"}
    assert {p.name for p in tmp_path.iterdir()} == listed | {"manifest.json"}


def test_a_second_reproduce_removes_the_first_runs_files_only(tmp_path, registry, capsys):
    registry(("cstr-a", "cstr"), ("tanks-a", "tanks"))
    assert main(["reproduce", "--out", str(tmp_path)]) == 0
    (tmp_path / "notes.txt").write_text("mine")
    registry(("cstr-a", "cstr"), ("cstr-b", "cstr"))  # tanks-a no longer exists
    assert main(["reproduce", "--out", str(tmp_path)]) == 0
    assert {p.name for p in tmp_path.iterdir()} == {
        "cstr-a.png", "cstr-a.json", "cstr-b.png", "cstr-b.json", "summary.csv", "summary.md",
        "compare-cstr.csv", "compare-cstr.md", "manifest.json", "notes.txt"}
    assert "tanks-a" not in (tmp_path / "summary.csv").read_text()


def test_an_interrupted_reproduce_leaves_complete_false(tmp_path, registry, capsys):
    registry(("a", "cstr"), ("b", "cstr", KeyboardInterrupt()), ("c", "cstr"))
    assert main(["reproduce", "--out", str(tmp_path)]) == 130
    m = _manifest(tmp_path)
    assert m["complete"] is False
    assert [(e["name"], e["status"]) for e in m["experiments"]] == [
        ("a", "ok"), ("b", "interrupted"), ("c", "pending")]
    assert {p.name for p in tmp_path.iterdir()} == {"a.png", "a.json", "manifest.json"}
    assert capsys.readouterr().err.strip().splitlines()[-1] == "mfpc-casadi: interrupted"


def test_a_failing_experiment_is_recorded_and_the_others_still_run(tmp_path, registry, capsys):
    registry(("a", "cstr"), ("b", "cstr", RuntimeError("solver exploded")), ("c", "cstr"))
    assert main(["reproduce", "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err.strip().splitlines()  # one line per failure, then the count
    assert len(err) == 2 and "experiment b failed" in err[0] and "RuntimeError: solver exploded" in err[0]
    assert err[1] == "mfpc-casadi: error: 1 of 3 experiments failed: b"
    m = _manifest(tmp_path)
    assert m["complete"] is False and m["ended"] is not None
    assert [(e["name"], e["status"]) for e in m["experiments"]] == [("a", "ok"), ("b", "failed"), ("c", "ok")]
    assert m["experiments"][1]["error"] == "RuntimeError: solver exploded"
    assert m["experiments"][1]["files"] == []
    assert "| c |" in (tmp_path / "summary.md").read_text()
    _no_temporary_files(tmp_path)


def test_a_reproduce_after_an_interrupted_one_cleans_it_up(tmp_path, registry, capsys):
    registry(("a", "cstr"), ("b", "cstr", KeyboardInterrupt()))
    assert main(["reproduce", "--out", str(tmp_path)]) == 130
    registry(("c", "cstr"))
    assert main(["reproduce", "--out", str(tmp_path)]) == 0
    assert not (tmp_path / "a.png").exists() and (tmp_path / "c.png").exists()
    assert _manifest(tmp_path)["complete"] is True


def test_reproduce_never_deletes_outside_out_even_if_the_manifest_says_so(tmp_path, registry, capsys):
    out, victim = tmp_path / "out", tmp_path / "victim.txt"
    out.mkdir()
    victim.write_text("keep me")
    (out / "sub").mkdir()
    listed = ["../victim.txt", str(victim), "sub", "missing.png"]
    (out / "manifest.json").write_text(json.dumps({"experiments": [{"name": "x", "files": listed}],
                                                   "summary_files": []}))
    registry(("a", "cstr"))
    assert main(["reproduce", "--out", str(out)]) == 0
    assert victim.read_text() == "keep me" and (out / "sub").is_dir()


def test_an_unreadable_previous_manifest_is_a_clean_error(tmp_path, registry, capsys):
    (tmp_path / "manifest.json").write_text("{not json")
    (tmp_path / "old.png").write_text("old")
    reg = registry(("a", "cstr"))
    assert main(["reproduce", "--out", str(tmp_path)]) == 2
    err = _one_error_line(capsys)
    assert "manifest.json" in err and "--out" in err
    assert reg["a"].runs == 0 and (tmp_path / "old.png").exists()


@pytest.mark.parametrize("content", ['{"experiments": [{"name": "x", "files": "abc"}]}', "[1, 2]",
                                     '{"experiments": [{"name": "x", "files": [3]}]}'])
def test_a_previous_manifest_of_the_wrong_shape_deletes_nothing(content, tmp_path, registry, capsys):
    (tmp_path / "manifest.json").write_text(content)
    (tmp_path / "a").write_text("not ours")
    registry(("a", "cstr"))
    assert main(["reproduce", "--out", str(tmp_path)]) == 2
    assert "cannot read the previous manifest" in _one_error_line(capsys)
    assert (tmp_path / "a").read_text() == "not ours"


def test_a_multi_line_error_is_reported_on_one_line(tmp_path, registry, capsys):
    registry(("a", "cstr", RuntimeError("line one\nline two\n" + "x" * 1000)))
    assert main(["reproduce", "--out", str(tmp_path)]) == 1
    first = capsys.readouterr().err.splitlines()[0]
    assert "line one line two" in first and len(first) < 400
    assert _manifest(tmp_path)["experiments"][0]["error"].startswith("RuntimeError: line one line two xxx")


# ----------------------------------------------------------------------------- write_summary

def test_write_summary_interrupted_keeps_the_previous_table(tmp_path, monkeypatch):
    import csv

    from mfpc_casadi.comparison.tables import write_summary

    write_summary([{"experiment": "old", "iae": 1.0}], tmp_path)
    before = (tmp_path / "summary.csv").read_text()

    def interrupted_writerows(self, rows):
        self.writer.writerow(["half"])
        raise KeyboardInterrupt

    monkeypatch.setattr(csv.DictWriter, "writerows", interrupted_writerows)
    with pytest.raises(KeyboardInterrupt):
        write_summary([{"experiment": "new", "iae": 2.0}], tmp_path)
    assert (tmp_path / "summary.csv").read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.csv", "summary.md"]
