"""Data and learned models: datasets (and the bundled Cascaded Tanks measurements), excitation
signals and data collection, grey-box fitting, ARX and neural state-space models.
"""

from mfpc_casadi.learning import data
from mfpc_casadi.learning.arx import (ArxModel, ArxOrderSearch, LinearModelError, arx_order_search, fit_arx,
                                      zoh_to_continuous)
from mfpc_casadi.learning.dataset import DataError, Dataset
from mfpc_casadi.learning.excitation import (Dithered, Excitation, ExcitationError, PlayedInput, collect, multisine,
                                             prbs, random_steps)
from mfpc_casadi.learning.grey_box import (FitError, FitResult, FitWarning, Validation, estimate_initial_state,
                                           fit_parameters, free_run, validate_model)
from mfpc_casadi.learning.neural import NeuralError, NeuralFit, NeuralStateSpace, Normalization

__all__ = ["ArxModel", "ArxOrderSearch", "LinearModelError", "fit_arx", "arx_order_search", "zoh_to_continuous",
           "Dataset", "DataError", "Excitation", "ExcitationError", "random_steps", "prbs", "multisine", "collect",
           "PlayedInput", "Dithered", "fit_parameters", "FitResult", "FitError", "FitWarning", "Validation",
           "estimate_initial_state", "free_run", "validate_model", "NeuralStateSpace", "NeuralFit", "Normalization",
           "NeuralError", "data"]
