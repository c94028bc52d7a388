"""Identification studies that ``mfpc-casadi reproduce`` runs: models fitted to data, scored free-run.

``cascaded_tanks-identification`` fits, on the **estimation** record of the real Cascaded Tanks
benchmark (:func:`mfpc_casadi.learning.data.cascaded_tanks`) only:

- ``ARX``: orders chosen by free-run error on the estimation record's last quarter
  (:func:`~mfpc_casadi.learning.arx.arx_order_search`), refitted on the whole record;
- ``grey-box``: the tank equations with overflow and the saturating sensor, climbed level by
  level (:func:`~mfpc_casadi.plants.cascaded_tanks.fit_cascaded_tanks_ladder`);
- ``neural``: a neural state-space model, no physics (:class:`~mfpc_casadi.learning.neural.NeuralStateSpace`);
- ``grey-box + neural``: the grey-box model plus a small tanh residual on the lower tank,
  warm-started from the grey-box fit.

Each is then simulated free-run on the validation input. The benchmark's protocol: the first
:data:`WARMUP` validation samples serve only to estimate the initial state (the ARX's past
outputs); the RMSE is reported over the samples after them and over all. The validation record
never enters a fit, an order or a stopping decision.

The grey-box and neural fits go through the fit cache (:mod:`mfpc_casadi.learning.cache`): a
second run with the same data, settings and code loads them instead of training again; the
training times reported are those of the fits that made the entries.

Files: ``NAME.json`` (per model: parameters, training time, validation RMSE), ``NAME.csv``
(time, measured validation output, each model's simulated output) and ``NAME.png``.

To add a study, write a function returning a :class:`IdentificationReport` and register an
:class:`IdentificationStudy` in ``_STUDIES``.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from mfpc_casadi.core.files import atomic_path, atomic_write_text
from mfpc_casadi.learning import data as datasets
from mfpc_casadi.learning.dataset import Dataset

#: Validation samples used only to estimate the initial state (the benchmark's protocol).
WARMUP = 50

#: Published validation RMSE (V) on the Cascaded Tanks benchmark, for comparison (not ours):
#: Relan et al. 2017; Champneys et al. 2024 baselines.
PUBLISHED_RMSE = {"best linear approximation": 0.757, "PNLSS": 0.450, "NLSS2": 0.343, "ARX": 0.685,
                  "polynomial NARX": 0.413, "RNN": 0.543, "LSTM": 0.49, "GRU": 0.396}


@dataclass(frozen=True)
class ModelScore:
    """One fitted model, scored free-run on the validation record.

    Attributes
    ----------
    name : str
        Label (``"ARX"``, ``"grey-box"``, ...).
    description : str
        What the model is (orders, levels, units).
    parameters : int
        Number of fitted parameters.
    training_s : float
        CPU seconds of the fit (order search or ladder included; ``FitReport.time_s``): the same
        whether the study ran alone or beside the rest of ``reproduce``.
    rmse_after_warmup, rmse_all : float
        Validation RMSE after the warm-up and over all samples.
    y : numpy.ndarray
        The simulated validation output, ``(n,)``.
    """

    name: str
    description: str
    parameters: int
    training_s: float
    rmse_after_warmup: float
    rmse_all: float
    y: np.ndarray = field(repr=False)

    def to_dict(self) -> dict:
        return {"name": self.name, "description": self.description, "parameters": self.parameters,
                "training_s": round(self.training_s, 2), "rmse_after_warmup": self.rmse_after_warmup,
                "rmse_all": self.rmse_all}


@dataclass(frozen=True)
class IdentificationReport:
    """The models of a study and the data they were scored on."""

    validation: Dataset
    models: tuple[ModelScore, ...]
    warmup: int
    notes: dict = field(default_factory=dict)


def _rmse(y: np.ndarray, measured: np.ndarray, start: int = 0) -> float:
    return float(np.sqrt(np.mean((y[start:] - measured[start:]) ** 2)))


def _score(name: str, description: str, parameters: int, training_s: float, y: np.ndarray,
           validation: Dataset) -> ModelScore:
    measured = validation.y[:, 0]
    return ModelScore(name, description, parameters, training_s, _rmse(y, measured, WARMUP), _rmse(y, measured), y)


def _arx(estimation: Dataset, validation: Dataset) -> ModelScore:
    from mfpc_casadi.learning.arx import arx_order_search

    started = time.process_time()  # CPU seconds, as the other fits' time_s
    orders = [(na, nb, nk) for na in range(1, 7) for nb in range(1, 7) for nk in range(1, 4)]
    search = arx_order_search(estimation, orders, holdout_fraction=0.25)
    model = search.best_fit
    training_s = time.process_time() - started
    y = model.free_run(validation.u[:, 0], y_init=validation.y[:WARMUP, 0])
    return _score("ARX", f"ARX(na={model.na}, nb={model.nb}, nk={model.nk}), orders from the estimation record",
                  model.na + model.nb, training_s, y, validation)


def _validated(plant, validation: Dataset, measurement) -> np.ndarray:
    """The free run on the validation input, its initial state estimated on the warm-up only."""
    from mfpc_casadi.learning.grey_box import validate_model

    return validate_model(plant, validation, warmup=WARMUP, measurement=measurement).y[:, 0]


def _greybox(estimation: Dataset, validation: Dataset, cache: bool):
    from mfpc_casadi.plants.cascaded_tanks import cascaded_tanks_measurement, fit_cascaded_tanks_ladder

    ladder = fit_cascaded_tanks_ladder(estimation, cache=cache)
    fit = ladder[list(ladder)[-1]]
    training_s = sum(level.time_s for level in ladder.values())
    y = _validated(fit.plant, validation, cascaded_tanks_measurement)
    score = _score("grey-box", "tank equations with overflow, pump dead zone and the saturating sensor "
                   f"({len(fit.values)} parameters, ladder of 4 levels)", len(fit.values), training_s, y, validation)
    return score, fit


def _neural(estimation: Dataset, validation: Dataset, cache: bool) -> ModelScore:
    from mfpc_casadi.learning.neural import NeuralStateSpace
    from mfpc_casadi.plants.cascaded_tanks import cascaded_tanks_measurement

    model = NeuralStateSpace(2, 5, linear=True, input_names=["u"], output_names=["h2"], name="cascaded_tanks_nn",
                             seed=0, regularization=3e-2, measurement=cascaded_tanks_measurement)
    fit = model.fit(estimation, cache=cache)
    y = _validated(fit.plant, validation, cascaded_tanks_measurement)
    return _score("neural", f"neural state-space model, 2 states, 5 tanh units and a linear bypass "
                  f"({fit.n_weights} weights), saturating sensor", fit.n_weights, fit.time_s, y, validation)


def _greybox_neural(estimation: Dataset, validation: Dataset, greybox, cache: bool) -> ModelScore:
    from mfpc_casadi.learning.neural import NeuralStateSpace
    from mfpc_casadi.plants.cascaded_tanks import (CASCADED_TANKS_BOUNDS, cascaded_tanks_measurement,
                                                   cascaded_tanks_model)

    model = NeuralStateSpace(None, 4, input_names=["u"], output_names=["h2"], residual_states=["h2"], seed=0,
                             physics=cascaded_tanks_model("full", **greybox.values), name="cascaded_tanks_greybox_nn",
                             regularization=1e-2, measurement=cascaded_tanks_measurement, bounds=CASCADED_TANKS_BOUNDS)
    fit = model.fit(estimation, warm_start=greybox, cache=cache)
    y = _validated(fit.plant, validation, cascaded_tanks_measurement)
    return _score("grey-box + neural", f"the grey-box model + a 4-unit tanh residual on the lower tank "
                  f"({fit.n_weights} weights and the {len(greybox.values)} physical parameters, refitted from "
                  "the grey-box fit; training time includes that fit)", len(fit.fitted_params),
                  fit.time_s + greybox.time_s, y, validation)


def cascaded_tanks_identification(cache: bool = True) -> IdentificationReport:
    """Fit the four models on the estimation record; score them on the validation record.

    Parameters
    ----------
    cache : bool
        Load the grey-box and neural fits from the fit cache when they are there (keyed by the
        estimation record, the settings and the code), and store them when they are not.
    """
    estimation, validation = datasets.cascaded_tanks()
    arx = _arx(estimation, validation)
    greybox, greybox_fit = _greybox(estimation, validation, cache)
    models = (arx, greybox, _neural(estimation, validation, cache),
              _greybox_neural(estimation, validation, greybox_fit, cache))
    return IdentificationReport(validation, models, WARMUP, notes={"published_rmse": PUBLISHED_RMSE,
                                                                     "citation": datasets.CASCADED_TANKS_CITATION})


def report_figure(report: IdentificationReport, title: str):
    """Measured validation output and each model's free run; the warm-up shaded."""
    import matplotlib.pyplot as plt

    t = report.validation.t
    fig, ax = plt.subplots(figsize=(10, 4.5))
    ax.plot(t, report.validation.y[:, 0], color="k", lw=1.4, label="measured (validation)")
    for m in report.models:
        ax.plot(t, m.y, lw=1.0, label=f"{m.name}: RMSE {m.rmse_after_warmup:.3f} V")
    ax.axvspan(t[0], t[report.warmup], color="0.9", label=f"warm-up ({report.warmup} samples)")
    ax.set(xlabel="time (s)", ylabel="lower-tank level (V)", title=title)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    return fig


@dataclass(frozen=True)
class IdentificationStudy:
    """A named identification study that ``mfpc-casadi reproduce`` runs.

    Attributes
    ----------
    name : str
        ``<data>-identification``.
    description : str
        One line for ``mfpc-casadi list``.
    run : callable
        ``run() -> IdentificationReport``.
    """

    name: str
    description: str
    run: Callable[[], IdentificationReport]

    @property
    def files(self) -> list[str]:
        """The files it writes in the output folder."""
        return [f"{self.name}.json", f"{self.name}.csv", f"{self.name}.png"]

    def save(self, report: IdentificationReport, out: Path) -> list[Path]:
        """``NAME.json``, ``NAME.csv`` and ``NAME.png`` in ``out``, atomically."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        import pandas as pd

        out = Path(out)
        json_path, csv_path, png_path = (out / f for f in self.files)
        payload = {"name": self.name, "warmup": report.warmup, "validation_samples": len(report.validation),
                   "models": [m.to_dict() for m in report.models], **report.notes}
        atomic_write_text(json_path, json.dumps(payload, indent=2))
        frame = pd.DataFrame({"time": report.validation.t, "measured": report.validation.y[:, 0],
                              **{m.name: m.y for m in report.models}})
        atomic_write_text(csv_path, frame.to_csv(index=False))
        fig = report_figure(report, f"{self.name}: free run on the validation input")
        try:
            with atomic_path(png_path) as tmp:
                fig.savefig(tmp, dpi=110)
        finally:
            plt.close(fig)
        return [json_path, csv_path, png_path]


_STUDIES = {s.name: s for s in (
    IdentificationStudy("cascaded_tanks-identification",
                        "real Cascaded Tanks data: ARX, grey-box, neural and grey-box + neural models, "
                        "validation RMSE free-run", cascaded_tanks_identification),
)}


def names() -> list[str]:
    """The registered identification study names."""
    return list(_STUDIES)


def get(name: str) -> IdentificationStudy:
    """The identification study called ``name``."""
    return _STUDIES[name]
