"""What every fit returns: a :class:`FitReport` (the fitted :class:`Plant`, its figures, validation hooks).

The models of :mod:`mfpc_casadi.learning` share one convention: a model is built with its
structure and fitting settings, and ``model.fit(data)`` returns a report —

- :class:`~mfpc_casadi.learning.grey_box.GreyBoxModel` -> :class:`~mfpc_casadi.learning.grey_box.GreyBoxFit`;
- :class:`~mfpc_casadi.learning.arx.ArxModel` -> :class:`~mfpc_casadi.learning.arx.ArxFit`;
- :class:`~mfpc_casadi.learning.neural.NeuralStateSpace` -> :class:`~mfpc_casadi.learning.neural.NeuralFit`.

Each report is a :class:`FitReport`: the same fields (``plant``, ``values``, ``rmse``,
``n_samples``, ``time_s``) and the same hooks (``simulate(data)``, ``validate(data, warmup)``),
plus what its kind of model adds (standard errors, ARX coefficients, network weights).

Examples
--------
>>> import numpy as np
>>> from scipy.signal import lfilter
>>> from mfpc_casadi.learning.arx import ArxModel
>>> from mfpc_casadi.learning.dataset import Dataset
>>> u = np.random.default_rng(0).standard_normal(200)
>>> data = Dataset(u=u, y=lfilter([0.0, 0.5], [1.0, -0.8], u), sample_time=1.0, input_names=["u"],
...                output_names=["y"])
>>> report = ArxModel(1, 1, offset="none").fit(data)
>>> isinstance(report, FitReport), {k: round(v, 9) for k, v in report.values.items()}
(True, {'a1': -0.8, 'b1': 0.5})
>>> round(report.validate(data, warmup=10).rmse["y"], 9)
0.0
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field

import numpy as np

from mfpc_casadi.core.plant import Plant
from mfpc_casadi.learning.dataset import Dataset

__all__ = ["FitReport", "Validation"]


@dataclass(frozen=True)
class Validation:
    """A free-run check of a model on held-out data (:meth:`FitReport.validate`).

    Attributes
    ----------
    rmse : dict
        Output -> RMSE of the free run over the samples after the warm-up.
    rmse_all : dict
        Output -> RMSE over all samples (the warm-up included).
    x0 : dict
        The initial state estimated on the warm-up samples (empty for an ARX model, whose
        recursion starts from the warm-up's measured outputs).
    warmup : int
        Number of samples used only to estimate the initial state.
    y : numpy.ndarray
        The simulated outputs, ``(n, n_outputs)``.
    """

    rmse: dict
    rmse_all: dict
    x0: dict
    warmup: int
    y: np.ndarray = field(repr=False)


@dataclass(frozen=True, kw_only=True, eq=False)
class FitReport(abc.ABC):
    """The outcome of a model's ``fit(data)``: the fitted plant, the fit's figures and validation hooks.

    Attributes
    ----------
    plant : Plant or None
        The fitted model as a :class:`Plant` (NMPC, ``simulate``, ``linearize`` take it). None
        only for an ARX model without a continuous-time realization (:class:`~mfpc_casadi.learning.arx.ArxFit`).
    values : dict
        Fitted parameter -> value.
    rmse : dict
        Output -> RMSE of the model's free run over the fitting data.
    n_samples : int
        Samples fitted.
    time_s : float
        CPU seconds of the fitting process (for a report loaded from the fit cache: of the fit
        that made it): the fit's cost, not inflated by other work sharing the machine.
    """

    plant: Plant | None
    values: dict
    rmse: dict
    n_samples: int
    time_s: float

    @abc.abstractmethod
    def simulate(self, data: Dataset) -> np.ndarray:
        """The fitted model's free run with the inputs of ``data``: outputs ``(n, n_outputs)``."""

    @abc.abstractmethod
    def validate(self, data: Dataset, warmup: int = 50) -> Validation:
        """Free-run RMSE on held-out ``data``, its first ``warmup`` samples only setting the initial state."""


def output_rmse(y: np.ndarray, measured: np.ndarray, names) -> dict[str, float]:
    """Output name -> RMSE of ``y - measured`` (``(n, n_outputs)`` arrays).

    Examples
    --------
    >>> output_rmse(np.array([[1.0], [2.0]]), np.array([[1.0], [4.0]]), ["h"])
    {'h': 1.4142135623730951}
    """
    err = np.asarray(y, dtype=float).reshape(len(measured), -1) - np.asarray(measured, dtype=float).reshape(
        len(measured), -1)
    with np.errstate(over="ignore", invalid="ignore"):  # a diverging free run scores inf, without a warning
        return {name: float(np.sqrt(np.mean(err[:, j] ** 2))) for j, name in enumerate(names)}
