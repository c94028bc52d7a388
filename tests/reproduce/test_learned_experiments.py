"""NMPC on models learned from data of the true tanks (the paper's ANN comparison)."""

import numpy as np
import pytest

from mfpc_casadi import plants
from mfpc_casadi.learning.grey_box import validate_model
from mfpc_casadi.reproduce import experiments
from mfpc_casadi.reproduce.experiments import learned
from tests.learning.fit_cache import session_fit_cache


@pytest.fixture(scope="module", autouse=True)
def fit_cache(tmp_path_factory):
    """The session's fit cache (empty at its start, shared by the xdist workers): the models are
    trained once in the session, by whichever worker needs them first, and loaded by the others."""
    yield from session_fit_cache(tmp_path_factory)


@pytest.fixture(scope="module")
def nn_run():
    return experiments.run("two_tanks-nn-nmpc")


def test_the_training_data_come_from_the_true_tanks_within_the_excitation_range():
    data = learned.tanks_training_data()
    assert len(data) == learned.TANKS_DATA_SAMPLES and data.sample_time == learned.TANKS_DATA_SAMPLE_TIME
    assert data.u.min() >= learned.TANKS_EXCITATION["lower"] and data.u.max() <= learned.TANKS_EXCITATION["upper"]
    check = learned.tanks_check_data()
    assert not np.array_equal(check.u, data.u) and not np.array_equal(check.y, data.y)


def test_the_greybox_model_recovers_the_true_tanks_from_noisy_data():
    model = learned.learned_model("greybox")
    true = plants.two_tanks(nabla=0.2).params
    for k in ("k1", "k2"):
        assert model.plant.params[k] == pytest.approx(true[k], rel=0.01)
    assert model.check_rmse == pytest.approx(0.1, rel=0.1)   # the measurement noise, nothing more


def test_the_neural_model_knows_nothing_of_the_tanks_and_predicts_them():
    model = learned.learned_model("nn")
    assert model.plant.state_names[0] == "h2" and "k1" not in model.plant.params
    assert model.parameters == len(model.plant.params)
    assert model.check_rmse < 0.2             # noise std 0.1; the nominal-model error is larger
    nominal = validate_model(plants.two_tanks(), learned.tanks_check_data(), warmup=learned.CHECK_WARMUP)
    assert model.check_rmse < nominal.rmse["h2"]


def test_nn_nmpc_tracks_every_setpoint_step_offset_free_within_the_levels(nn_run):
    assert nn_run.outcome.completed and nn_run.status == "ok"  # no solver trouble, no chattering
    finals = nn_run.metrics().outputs["h2"].segment_final_abs_errors
    assert len(finals) == 4 and max(finals) <= 0.05, finals
    assert nn_run.x.min() >= 0.0 and nn_run.x.max() <= 10.0 and nn_run.u.min() >= 0.0
    assert "z1_hat" in nn_run.signals        # the EKF estimates the model's latent state


def test_the_comparison_table_says_what_the_learned_model_cost(nn_run):
    row, = experiments.comparison_rows([nn_run])
    assert row["data_samples"] == learned.TANKS_DATA_SAMPLES and row["parameters"] == 26
    assert row["training_s"] > 0 and row["check_rmse"] == learned.learned_model("nn").check_rmse


def test_unknown_learned_model_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown learned model 'rnn'; known: \\['greybox', 'nn'\\]"):
        learned.learned_model("rnn")
