"""mfpc_casadi: model-free predictive control, HEOL and model-based MPC on CasADi plants.

Examples
--------
>>> import mfpc_casadi as mc
>>> from mfpc_casadi import plants
>>> res = mc.simulate(plants.two_tanks(), mc.PI([mc.PILoop("h2", "u", kp=0.5, ti=20.0)]),
...                   plants.two_tanks_scenario(duration=20.0))
"""

# Foundation: plants, scenarios, the closed-loop engine, results.
from .controllers import PI, ConstantInput, ControlSetup, Controller, ControllerError, Observation, PILoop
from .plant import Bounds, Plant, PlantError, Symbols
from .result import Result
from .scenario import InputBias, ParameterStep, Scenario, ScenarioError, Schedule, piecewise_constant
from .simulate import SimulationError, simulate, simulate_many

# Model-free core: estimator, closed-form MFPC, iP/MFPC controllers, stability.
from .estimation import AlgebraicEstimator, EstimatorError, EstimatorWeights, estimate_F, estimator_weights
from .optimal import OptimalControlError, UltraLocalTrajectory, mfpc_closed_form, mfpc_gain

# Flatness and HEOL.

# Optimal-control references: collocation, NMPC, linear MPC.

__all__ = [
    # foundation
    "Bounds", "Plant", "PlantError", "Symbols",
    "Scenario", "ScenarioError", "Schedule", "piecewise_constant", "ParameterStep", "InputBias",
    "simulate", "simulate_many", "SimulationError", "Result",
    "Controller", "ControlSetup", "Observation", "ControllerError", "PI", "PILoop", "ConstantInput",
    # model-free core
    "AlgebraicEstimator", "EstimatorError", "EstimatorWeights", "estimate_F", "estimator_weights",
    "mfpc_closed_form", "mfpc_gain", "UltraLocalTrajectory", "OptimalControlError",
    # flatness and HEOL
    # optimal-control references
]
__version__ = "0.1.0"
