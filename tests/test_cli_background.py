"""``reproduce``'s trainings on worker processes of their own: an experiment's ``train`` and the
identification studies start first and overlap the rest; what they need is sent to the workers
(tiny module-level stand-ins here, so that they pickle); Ctrl-C does not wait for them; the run's
timings go to the manifest."""

import functools
import json
import os
import stat

import numpy as np
import pandas as pd
import pytest

from mfpc_casadi.benchmarks import cases
from mfpc_casadi.cli import main
from mfpc_casadi.learning.dataset import Dataset
from mfpc_casadi.reproduce import experiments, identification, studies
from mfpc_casadi.reproduce.identification import IdentificationReport, _score
from tests import test_cli_files


def _train(marker: str) -> None:
    """A stand-in training: it leaves the pid of the process that ran it (a worker's) in ``marker``."""
    with open(marker, "w") as f:
        f.write(str(os.getpid()))


def _wait_forever(fifo: str) -> None:
    """A training that never ends by itself: it waits for a writer on ``fifo`` (the test opens none)."""
    with open(fifo, "rb") as f:
        f.read()


class FakeExperiment(test_cli_files.FakeExperiment):
    """:class:`tests.test_cli_files.FakeExperiment` with a ``train``; each run is logged (with whether
    its training's marker was there then)."""

    def __init__(self, name, base, log, train=None, marker=None, error=None):
        super().__init__(name, base, error=error)
        self.train, self._log, self._marker = train, log, marker

    def run(self, seed=0):
        self._log.append((self.name, self._marker is not None and os.path.exists(self._marker)))
        return super().run(seed)


@pytest.fixture(scope="module")
def base_result():
    return experiments.get("cstr-pi").run()


@pytest.fixture
def registry(monkeypatch, base_result, tmp_path):
    """``registry(specs)``: fake experiments ``(name, train, marker, error)``, no studies; returns the run log."""
    monkeypatch.setenv("MFPC_CASADI_CACHE", str(tmp_path / "cache"))  # trainings only run with the fit cache on
    log, reg = [], {}

    def install(*specs):
        for name, train, marker, error in specs:
            reg[name] = FakeExperiment(name, base_result, log, train, marker, error)
        return log

    monkeypatch.setattr(experiments, "names", lambda: sorted(reg))
    monkeypatch.setattr(experiments, "get", lambda name: reg[name])
    monkeypatch.setattr(studies, "names", lambda: [])
    monkeypatch.setattr(cases, "names", lambda: [])  # the benchmark suite: tests/benchmarks
    monkeypatch.setattr(identification, "names", lambda: [])
    return install


def test_a_training_runs_first_on_a_worker_and_its_experiment_after_it(registry, tmp_path, capsys):
    marker = tmp_path / "trained"
    log = registry(("a-learned", functools.partial(_train, str(marker)), str(marker), None),
                   ("b", None, None, None), ("c", None, None, None))
    out = tmp_path / "out"
    assert main(["reproduce", "--out", str(out), "--workers", "2"]) == 0
    assert int(marker.read_text()) != os.getpid()  # trained on a worker process
    assert log == [("b", False), ("c", False), ("a-learned", True)]  # the others first; it, once trained
    m = json.loads((out / "manifest.json").read_text())
    assert [(e["name"], e["status"]) for e in m["experiments"]] == [("a-learned", "ok"), ("b", "ok"), ("c", "ok")]
    assert list(pd.read_csv(out / "summary.csv")["experiment"]) == ["a-learned", "b", "c"]  # the manifest's order
    seconds = m["seconds"]
    assert set(seconds) == {"total", "experiments", "studies", "identifications", "benchmarks", "on_workers"}
    assert list(seconds["on_workers"]) == ["a-learned (training)"]
    assert seconds["total"] >= seconds["experiments"] == pytest.approx(sum(e["seconds"] for e in m["experiments"]),
                                                                       abs=0.2)
    assert "time: " in capsys.readouterr().out


@pytest.mark.parametrize("how", ["one worker", "cache off"])
def test_without_two_workers_or_the_cache_nothing_trains_aside(how, registry, tmp_path, monkeypatch, capsys):
    if how == "cache off":
        monkeypatch.setenv("MFPC_CASADI_CACHE", "off")  # the training's only product would be lost
    marker = tmp_path / "trained"
    log = registry(("a-learned", functools.partial(_train, str(marker)), str(marker), None), ("b", None, None, None))
    workers = "1" if how == "one worker" else "2"
    assert main(["reproduce", "--out", str(tmp_path / "out"), "--workers", workers]) == 0
    assert not marker.exists() and log == [("a-learned", False), ("b", False)]  # in its turn, as without workers
    assert json.loads((tmp_path / "out" / "manifest.json").read_text())["seconds"]["on_workers"] == {}


def test_ctrl_c_ends_the_run_without_waiting_for_the_trainings(registry, tmp_path, capsys):
    fifo = tmp_path / "never-written"
    os.mkfifo(fifo)
    log = registry(("a-learned", functools.partial(_wait_forever, str(fifo)), None, None),
                   ("b", None, None, KeyboardInterrupt()))
    out = tmp_path / "out"
    assert main(["reproduce", "--out", str(out), "--workers", "2"]) == 130  # returns: the worker is ended
    assert log == [("b", False)]
    m = json.loads((out / "manifest.json").read_text())
    assert m["complete"] is False and [e["status"] for e in m["experiments"]] == ["pending", "interrupted"]
    assert capsys.readouterr().err.strip().splitlines()[-1] == "mfpc-casadi: interrupted"
    try:  # should the worker still be waiting, let it end (the assertions above are the test)
        os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
    except OSError:
        pass
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)


def _validation() -> Dataset:
    t = np.arange(80.0)
    return Dataset(u=np.sin(t / 7)[:, None], y=np.cos(t / 5)[:, None], sample_time=1.0,
                   input_names=["u"], output_names=["y"])


def _identification_on_a_worker() -> IdentificationReport:
    """A stand-in identification study that says which process ran it."""
    val = _validation()
    score = _score("ARX", "stand-in", 2, 0.1, val.y[:, 0] + 0.1, val)
    return IdentificationReport(val, (score,), identification.WARMUP, notes={"pid": os.getpid()})


def test_an_identification_study_runs_on_a_worker_and_its_report_is_written_here(registry, tmp_path,
                                                                                monkeypatch, capsys):
    import dataclasses

    registry(("b", None, None, None))
    stand_in = dataclasses.replace(identification.get("cascaded_tanks-identification"), run=_identification_on_a_worker)
    monkeypatch.setattr(identification, "names", lambda: [stand_in.name])
    monkeypatch.setattr(identification, "get", lambda name: stand_in)
    out = tmp_path / "out"
    assert main(["reproduce", "--out", str(out), "--workers", "2"]) == 0
    report = json.loads((out / f"{stand_in.name}.json").read_text())
    assert report["pid"] != os.getpid() and report["models"][0]["rmse_after_warmup"] == pytest.approx(0.1)
    m = json.loads((out / "manifest.json").read_text())
    entry, = m["identifications"]
    assert entry["status"] == "ok" and list(m["seconds"]["on_workers"]) == [stand_in.name]
    assert "validation RMSE 0.100" in capsys.readouterr().out
