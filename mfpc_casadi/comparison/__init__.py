"""Comparisons at scale: many runs of many controllers in one table (:func:`compare`), scenario
grids, tables, figures, the store's fingerprints and equal-budget tuning (:func:`tune_controller`).
"""

from mfpc_casadi.comparison.runner import Comparison, StudyError, compare
from mfpc_casadi.comparison.controller_tuning import ControllerTuning, tune_controller
from mfpc_casadi.comparison.families import Family, family_around
from mfpc_casadi.comparison.fingerprints import StoreWarning
from mfpc_casadi.comparison.grids import (Axis, disturbance_axis, noise_axis, nominal_scenario, param_axis,
                                          scenario_grid, setpoint_axis, true_plant_axis)

__all__ = ["compare", "Comparison", "StudyError", "tune_controller", "ControllerTuning", "StoreWarning",
           "scenario_grid", "Axis", "true_plant_axis", "param_axis", "noise_axis", "disturbance_axis",
           "setpoint_axis", "nominal_scenario", "Family", "family_around"]
