"""NMPC on a model learned from data, on the paper's two-tank scenario (the paper's ANN question).

The paper asks whether "a full modeling and the corresponding machine learning" is needed when
a first-order ultra-local model does the job, and cites an NMPC on a recurrent network trained
on input–output data of the same tanks. Here both routes start from the same record:

1. **Data.** :data:`TANKS_DATA_SAMPLES` samples (1 s apart) of random input steps
   (:func:`~mfpc_casadi.learning.excitation.random_steps`, 0.4..1.1 m^3/s, dwell 10..60 s) played open
   loop on the *true* tanks of the scenario (nabla = 0.2) with its measurement noise (std 0.1),
   seeds fixed (:func:`tanks_training_data`). At the scenario's 0.1-s sampling the same 2,000
   samples would span 200 s, about ten steps: too few to learn the level-dependent dynamics
   (a network fitted on them had a check RMSE of 1.7 m). A second record with other seeds
   (:func:`tanks_check_data`) is used only to report the learned model's free-run RMSE.
2. **Models.** ``greybox``: the nominal tank equations with ``k1, k2`` fitted
   (:class:`~mfpc_casadi.learning.grey_box.GreyBoxModel`); ``nn``: a neural state-space model
   (:class:`~mfpc_casadi.learning.neural.NeuralStateSpace`, states ``h2`` and one latent state, 4 tanh
   units), trained on the simulation error, knowing nothing of the tanks.
3. **Control.** The two-tank NMPC of :mod:`~mfpc_casadi.reproduce.experiments.nmpc` (same weights,
   horizon, EKF and 1-s control period), with ``model=`` the learned plant: its EKF estimates
   the learned model's (latent) states with the automatic disturbance model, so tracking is
   offset-free despite the model's error.

Each model is trained the first time an experiment needs it and kept on disk (the fit cache,
:mod:`mfpc_casadi.learning.cache`, keyed by the data, the settings and the code), so other
processes and later runs load it instead of training again (and once per process in memory);
:func:`learned_model` returns it with what it cost (samples, training time of the fit that made
it, parameters, check RMSE), which ``compare two_tanks`` adds to its table. ``mfpc-casadi
reproduce`` trains both first, on worker processes (:func:`train_model`, the experiments'
``train``), while it runs the other experiments and the studies.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

from mfpc_casadi import plants
from mfpc_casadi.controllers.nmpc import NMPC
from mfpc_casadi.core.plant import Plant
from mfpc_casadi.learning.dataset import Dataset
from mfpc_casadi.learning.excitation import collect, random_steps
from mfpc_casadi.learning.grey_box import GreyBoxModel, validate_model
from mfpc_casadi.learning.neural import NeuralStateSpace
from mfpc_casadi.reproduce.experiments import Experiment, register
from mfpc_casadi.reproduce.experiments.nmpc import TANKS_CONTROL_PERIOD, TANKS_NMPC

#: Samples of excitation data the learned models are fitted on, and their period (s).
TANKS_DATA_SAMPLES = 2000
TANKS_DATA_SAMPLE_TIME = 1.0

#: Input range and dwell times of the excitation (m^3/s, s): the set-points 2..6 m need
#: u = 0.57..0.98 on the true tanks; the range covers them with margin and keeps h2 below 8 m.
TANKS_EXCITATION = dict(lower=0.4, upper=1.1, dwell=(10.0, 60.0))

#: Samples of the warm-up that estimates a learned model's initial state on the check record.
CHECK_WARMUP = 50


@dataclass(frozen=True)
class LearnedModel:
    """A model learned from data, and what it cost.

    Attributes
    ----------
    kind : str
        ``"greybox"`` or ``"nn"``.
    plant : Plant
        The learned model.
    data_samples : int
        Samples of data it was fitted on.
    training_s : float
        CPU seconds of the fit (``FitReport.time_s``): its cost, the same whether the training
        ran alone or beside the rest of ``reproduce``.
    parameters : int
        Number of fitted parameters (weights, physical constants).
    check_rmse : float
        Free-run RMSE of ``h2`` on a second record (other seeds), after a
        :data:`CHECK_WARMUP`-sample warm-up that estimates its initial state.
    """

    kind: str
    plant: Plant
    data_samples: int
    training_s: float
    parameters: int
    check_rmse: float

    def row(self) -> dict:
        """The columns ``compare`` adds for it."""
        return {"data_samples": self.data_samples, "training_s": round(self.training_s, 1),
                "parameters": self.parameters, "check_rmse": self.check_rmse}


def _record(excitation_seed: int, noise_seed: int) -> Dataset:
    ts = TANKS_DATA_SAMPLE_TIME
    scenario = dataclasses.replace(plants.two_tanks_scenario(), sample_time=ts, control_period=ts)
    excitation = random_steps(TANKS_DATA_SAMPLES * ts, ts, TANKS_EXCITATION["lower"], TANKS_EXCITATION["upper"],
                              dwell=TANKS_EXCITATION["dwell"], seed=excitation_seed)
    return collect(plants.two_tanks(), excitation, scenario, seed=noise_seed)


def tanks_training_data() -> Dataset:
    """The record every learned tank model is fitted on (true tanks, nabla = 0.2, noise 0.1)."""
    return _record(excitation_seed=11, noise_seed=101)


def tanks_check_data() -> Dataset:
    """A second record (other seeds), used only to report the learned models' free-run RMSE."""
    return _record(excitation_seed=12, noise_seed=102)


def _fit_greybox(data: Dataset) -> tuple[Plant, int, float]:
    fit = GreyBoxModel(plants.two_tanks(), ["k1", "k2"]).fit(data, cache=True)
    return fit.plant, len(fit.values), fit.time_s


def _fit_nn(data: Dataset) -> tuple[Plant, int, float]:
    model = NeuralStateSpace(2, 4, input_names=["u"], output_names=["h2"], name="two_tanks_nn", seed=0,
                             regularization=1e-2)
    fit = model.fit(data, cache=True)
    return fit.plant, fit.n_weights, fit.time_s


_FITTERS = {"greybox": _fit_greybox, "nn": _fit_nn}


@functools.lru_cache(maxsize=None)
def learned_model(kind: str) -> LearnedModel:
    """The tank model of ``kind`` (``"greybox"`` or ``"nn"``) learned from :func:`tanks_training_data`.

    Trained once (then loaded from the fit cache, and kept in memory per process). Examples: ``learned_model("nn").plant`` is a :class:`Plant`
    with states ``h2, z1``.
    """
    if kind not in _FITTERS:
        raise ValueError(f"unknown learned model {kind!r}; known: {sorted(_FITTERS)}")
    data = tanks_training_data()
    plant, n_params, training_s = _FITTERS[kind](data)
    check = validate_model(plant, tanks_check_data(), warmup=CHECK_WARMUP)
    return LearnedModel(kind, plant, len(data), training_s, n_params, float(check.rmse["h2"]))


def train_model(kind: str) -> None:
    """Fit the tank model of ``kind`` on :func:`tanks_training_data` into the fit cache, nothing more.

    What ``mfpc-casadi reproduce`` runs on a worker process while it does the rest (the
    experiments' ``train``): :func:`learned_model` then loads the fit instead of training it, or
    waits for the worker's fit to end (the cache's entry lock). Without the cache it would train
    for nothing, so ``reproduce`` does not call it then.

    Parameters
    ----------
    kind : str
        ``"greybox"`` or ``"nn"``.
    """
    if kind not in _FITTERS:
        raise ValueError(f"unknown learned model {kind!r}; known: {sorted(_FITTERS)}")
    _FITTERS[kind](tanks_training_data())


def learned_nmpc(kind: str) -> NMPC:
    """The two-tank NMPC with the learned model of ``kind`` as its model.

    The nominal NMPC's state bounds apply where the learned model has those states (the grey-box
    model's ``h1``; the neural model's latent state has none).
    """
    learned = learned_model(kind)
    bounds = {k: v for k, v in (TANKS_NMPC.state_bounds or {}).items() if k in learned.plant.state_names}
    controller = NMPC(dataclasses.replace(TANKS_NMPC, model=learned.plant, state_bounds=bounds))
    controller.knowledge = _KNOWLEDGE[kind].format(samples=f"{learned.data_samples:,}", n=learned.parameters)
    return controller


#: What each learned-model NMPC must know (the comparison table's ``knowledge`` column).
_KNOWLEDGE = {"greybox": "the tank equations + {samples} samples of data ({n} parameters fitted)",
              "nn": "{samples} samples of data (neural model, {n} weights)"}


def _build(kind: str):
    return (plants.two_tanks(), learned_nmpc(kind),
            plants.two_tanks_scenario(control_period=TANKS_CONTROL_PERIOD))


register(Experiment(
    name="two_tanks-nn-nmpc", plant=plants.two_tanks(), build=functools.partial(_build, "nn"),
    panels=plants.two_tanks_panels, model_info=lambda: learned_model("nn").row(),
    train=functools.partial(train_model, "nn"),
    description=f"two tanks, nabla = 0.2, noise 0.1, NMPC on a neural state-space model learned from "
                f"{TANKS_DATA_SAMPLES} samples of the true tanks",
    title="Two tanks: NMPC on a neural state-space model",
))
register(Experiment(
    name="two_tanks-greybox-nmpc", plant=plants.two_tanks(), build=functools.partial(_build, "greybox"),
    panels=plants.two_tanks_panels, model_info=lambda: learned_model("greybox").row(),
    train=functools.partial(train_model, "greybox"),
    description=f"two tanks, nabla = 0.2, noise 0.1, NMPC on the tank equations with k1, k2 fitted to "
                f"{TANKS_DATA_SAMPLES} samples of the true tanks",
    title="Two tanks: NMPC on a grey-box model (k1, k2 fitted)",
))

