"""Data and learned models: datasets (and the bundled Cascaded Tanks measurements), excitation
signals and data collection, grey-box fitting, ARX and neural state-space models.

Every model follows one convention: ``Model(structure, settings).fit(data) -> FitReport``
(:class:`GreyBoxModel` -> :class:`GreyBoxFit`, :class:`ArxModel` -> :class:`ArxFit`,
:class:`NeuralStateSpace` -> :class:`NeuralFit`); ``fit(data, cache=True)`` keeps trained
models on disk (:mod:`mfpc_casadi.learning.cache`).
"""

from mfpc_casadi.learning import cache, data
from mfpc_casadi.learning.arx import (ArxFit, ArxModel, ArxOrderSearch, LinearModelError, arx_order_search,
                                      zoh_to_continuous)
from mfpc_casadi.learning.cache import cache_folder
from mfpc_casadi.learning.dataset import DataError, Dataset
from mfpc_casadi.learning.excitation import (Dithered, Excitation, ExcitationError, PlayedInput, collect, multisine,
                                             prbs, random_steps)
from mfpc_casadi.learning.grey_box import (FitError, FitWarning, GreyBoxFit, GreyBoxModel, estimate_initial_state,
                                           free_run, validate_model)
from mfpc_casadi.learning.neural import NeuralError, NeuralFit, NeuralStateSpace, Normalization
from mfpc_casadi.learning.report import FitReport, Validation

__all__ = ["FitReport", "Validation", "ArxModel", "ArxFit", "ArxOrderSearch", "LinearModelError", "arx_order_search",
           "zoh_to_continuous", "Dataset", "DataError", "Excitation", "ExcitationError", "random_steps", "prbs",
           "multisine", "collect", "PlayedInput", "Dithered", "GreyBoxModel", "GreyBoxFit", "FitError", "FitWarning",
           "estimate_initial_state", "free_run", "validate_model", "NeuralStateSpace", "NeuralFit", "Normalization",
           "NeuralError", "cache_folder", "cache", "data"]
