"""Identification studies: their place in ``mfpc-casadi reproduce`` and ``run`` (tiny stand-ins; the
real Cascaded Tanks study runs in ``reproduce``), the files they write and their warm-up protocol."""

import dataclasses
import json

import numpy as np
import pandas as pd
import pytest

import mfpc_casadi as mc
from mfpc_casadi.benchmarks import cases
from mfpc_casadi.cli import main
from mfpc_casadi.learning import data
from mfpc_casadi.reproduce import experiments
from mfpc_casadi.reproduce import identification as identification_studies
from mfpc_casadi.reproduce import studies
from mfpc_casadi.reproduce.identification import IdentificationReport, _score
from tests.learning.fit_cache import session_fit_cache


def _validation(n=80):
    t = np.arange(n)
    return mc.Dataset(u=np.ones(n), y=np.sin(t / 10.0), sample_time=4.0, input_names=["u"], output_names=["h2"])


def test_score_counts_the_warm_up_out_of_the_first_rmse_only():
    val = _validation()
    y = val.y[:, 0].copy()
    y[:10] += 1.0                    # wrong only inside the warm-up
    s = _score("m", "a model", 3, 0.5, y, val)
    assert s.rmse_after_warmup == 0.0
    assert s.rmse_all == pytest.approx(np.sqrt(10 / len(y)))


@pytest.fixture
def tiny_identification(monkeypatch):
    """reproduce with no experiments, no robustness studies and one stand-in identification study."""
    val = _validation()

    def run():
        y = val.y[:, 0] + 0.1
        return IdentificationReport(val, (_score("ARX", "stand-in", 2, 0.1, y, val),), identification_studies.WARMUP)

    real = identification_studies.get("cascaded_tanks-identification")
    stand_in = dataclasses.replace(real, run=run)
    monkeypatch.setattr(experiments, "names", lambda: [])
    monkeypatch.setattr(studies, "names", lambda: [])
    monkeypatch.setattr(cases, "names", lambda: [])  # the benchmark suite: tests/benchmarks
    monkeypatch.setattr(identification_studies, "get", lambda name: stand_in)
    return stand_in


def test_reproduce_runs_the_identification_studies_and_lists_their_files(tiny_identification, tmp_path, capsys):
    assert main(["reproduce", "--out", str(tmp_path)]) == 0
    m = json.loads((tmp_path / "manifest.json").read_text())
    entry, = m["identifications"]
    assert entry["name"] == "cascaded_tanks-identification" and entry["status"] == "ok"
    assert entry["files"] == ["cascaded_tanks-identification.json", "cascaded_tanks-identification.csv",
                              "cascaded_tanks-identification.png"]
    report = json.loads((tmp_path / entry["files"][0]).read_text())
    arx, = report["models"]
    assert arx["rmse_after_warmup"] == pytest.approx(0.1) and report["warmup"] == 50
    table = pd.read_csv(tmp_path / entry["files"][1])
    assert list(table.columns) == ["time", "measured", "ARX"] and len(table) == 80
    assert "validation RMSE 0.100" in capsys.readouterr().out


def test_run_name_runs_one_identification_study(tiny_identification, tmp_path, capsys):
    assert main(["run", "cascaded_tanks-identification", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "cascaded_tanks-identification.png").stat().st_size > 0


def test_a_failing_identification_study_is_recorded_and_reproduce_fails(tiny_identification, monkeypatch, tmp_path,
                                                                       capsys):
    def boom():
        raise RuntimeError("IPOPT exploded")

    monkeypatch.setattr(identification_studies, "get", lambda name: dataclasses.replace(tiny_identification, run=boom))
    assert main(["reproduce", "--out", str(tmp_path)]) == 1
    entry, = json.loads((tmp_path / "manifest.json").read_text())["identifications"]
    assert entry["status"] == "failed" and entry["error"] == "RuntimeError: IPOPT exploded"
    assert "identification cascaded_tanks-identification failed" in capsys.readouterr().err


def test_list_names_the_identification_studies(capsys):
    assert main(["list"]) == 0
    assert "cascaded_tanks-identification" in capsys.readouterr().out


# ------------------------------------------------------------------------- the real benchmark
@pytest.fixture(scope="module")
def fit_cache(tmp_path_factory):
    """The session's fit cache (empty at its start, shared by the xdist workers): the models are
    trained once in the session, by whichever worker needs them first, and loaded by the others."""
    yield from session_fit_cache(tmp_path_factory)


@pytest.fixture(scope="module")
def cascaded_tanks_report(fit_cache):
    return identification_studies.cascaded_tanks_identification()


def test_cascaded_tanks_models_beat_the_published_figures(cascaded_tanks_report):
    scores = {m.name: m for m in cascaded_tanks_report.models}
    assert list(scores) == ["ARX", "grey-box", "neural", "grey-box + neural"]
    best = min(m.rmse_after_warmup for m in scores.values())
    assert best < 0.25, {k: m.rmse_after_warmup for k, m in scores.items()}      # published best: NLSS2 0.343
    assert scores["neural"].rmse_after_warmup < 0.45                            # published RNN 0.543, GRU 0.396
    assert scores["grey-box"].rmse_after_warmup < 0.35
    assert scores["ARX"].rmse_after_warmup < 0.75                               # published ARX 0.685
    assert scores["grey-box + neural"].rmse_after_warmup < scores["grey-box"].rmse_after_warmup


def test_the_validation_record_after_the_warm_up_never_reaches_a_fit(cascaded_tanks_report, monkeypatch):
    """Scramble the validation outputs after the warm-up: every model simulates exactly the same."""
    estimation, validation = data.cascaded_tanks()
    rng = np.random.default_rng(0)
    y = validation.y.copy()
    y[identification_studies.WARMUP:] = rng.uniform(0.0, 10.0, size=y[identification_studies.WARMUP:].shape)
    tampered = dataclasses.replace(validation, y=y)
    monkeypatch.setattr(identification_studies.datasets, "cascaded_tanks", lambda: (estimation, tampered))
    again = identification_studies.cascaded_tanks_identification()   # the same estimation record: fits loaded
    for a, b in zip(cascaded_tanks_report.models, again.models):
        np.testing.assert_array_equal(a.y, b.y, err_msg=a.name)
        if a.name != "ARX":   # loaded from the cache, not trained again (a fit reads only the estimation record)
            assert b.training_s == a.training_s, a.name
