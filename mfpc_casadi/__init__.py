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
from .plant import Bounds, NonUniqueSteadyStateWarning, NotSteadyStateWarning, Plant, PlantError, Symbols
from .result import Outcome, Result, SolverHealth
from .scenario import (InputBias, ParameterStep, Scenario, ScenarioError, Schedule, UnusedDisturbanceWarning,
                       piecewise_constant)
from .simulate import BoundExit, IntegrationWarning, SimulationError, simulate, simulate_many
from .batch import BatchError, simulate_batch
from .grids import (Axis, disturbance_axis, nominal_scenario, noise_axis, param_axis, scenario_grid, setpoint_axis,
                    true_plant_axis)

# Model-free core: estimator, closed-form MFPC, iP/MFPC controllers, stability.
from .estimation import AlgebraicEstimator, EstimatorError, EstimatorWeights, estimate_F, estimator_weights
from .optimal import (EulerLagrange, OptimalControlError, UltraLocalTrajectory, euler_lagrange, mfpc_closed_form,
                      mfpc_gain, mfpc_pd_gains, pd_decay_shapes)
from .controllers import MFPC, IntelligentP, IPLoop, MFPCLoop, ModelFreeLoop, ModelFreeLoops
from .stability import (LoopStability, StabilityError, UnstableLoopWarning, check_loop, closed_loop_matrix,
                        settling_time, spectral_radius, stable_gain_range, stable_gain_region)

# Model-free control beyond the paper: constraints inside the optimization, tuning, diagnostics.
from .constrained import (ConstrainedDesign, ConstrainedPlan, ConstrainedProblemError, ConstrainedUltraLocalQP,
                          InputConstraints, graded_pieces)
from .tuning import LoopTuning, ModelFreeTuning, NoiseAssumptionWarning, TuningError, tune_model_free
from .interaction import CouplingWarning, Interaction, InteractionError, interaction
from .oscillation import Oscillation, OscillationError, OscillationSettings, OscillationWarning, detect_oscillation
from .chattering import Chattering, ChatteringError, ChatteringSettings, ChatteringWarning, detect_chattering

# Flatness and HEOL.
from .flatness import FlatnessError, FlatSystem
from .trajectories import (BezierTransition, ConstantReference, InputBoundsWarning, NominalTrajectory,
                           PiecewiseReference, Reference, TrajectoryError, bezier_coefficients, bezier_transition,
                           nominal_inputs, nominal_trajectory, setpoint_reference)
from .controllers import HEOL

# Optimal-control references: collocation, NMPC, linear MPC.
from .collocation import (CollocationNLP, CollocationOCP, CollocationScheme, DirectCollocation, OCPProblem, OCPSolution,
                          collocation_scheme, solve_ultra_local_ocp)
from .observers import ExtendedKalmanFilter, SteadyStateKalmanFilter, ekf_update_function
from .controllers.mpc_common import DisturbanceModel, InfeasibleTargetWarning, MPCError
from .controllers.mpc_settings import MPCSettings
from .controllers.linear_mpc import LinearMPC, LinearMPCError, LinearMPCSettings
from .controllers.nmpc import NMPC, NMPCError, NMPCSettings
from .controllers.multistage import MultiStageOCP, MultiStageSolution, ScenarioTree, scenario_tree
from .controllers.rti import CompilationWarning

# Data and learned models.
from .dataset import DataError, Dataset
from . import datasets
from .excitation import (Dithered, Excitation, ExcitationError, PlayedInput, collect, multisine, prbs,
                         random_steps)
from .identification import (FitError, FitResult, FitWarning, Validation, estimate_initial_state, fit_parameters,
                             simulate_model, validate_model)
from .neural import NeuralError, NeuralFit, NeuralStateSpace, Normalization
from .linear_models import ArxModel, ArxOrderSearch, LinearModelError, arx_order_search, fit_arx, zoh_to_continuous

# Comparisons at scale: many runs, one table.
from .study import Comparison, StudyError, compare
from .fingerprints import StoreWarning
from .controller_tuning import ControllerTuning, tune_controller

# Deployment: generated C for the model-free controllers, run in the loop (issue 13).
from .codegen import CodegenError, GeneratedC, generate_c, scenario_setup
from .compiled import CompiledController, CompilerError

__all__ = [
    # foundation
    "Bounds", "Plant", "PlantError", "Symbols", "NotSteadyStateWarning", "NonUniqueSteadyStateWarning",
    "Scenario", "ScenarioError", "Schedule", "piecewise_constant", "ParameterStep", "InputBias", "UnusedDisturbanceWarning",
    "simulate", "simulate_many", "SimulationError", "IntegrationWarning", "BoundExit", "Result", "Outcome", "SolverHealth",
    "simulate_batch", "BatchError",
    "Controller", "ControlSetup", "Observation", "ControllerError", "PI", "PILoop", "ConstantInput",
    # model-free core
    "AlgebraicEstimator", "EstimatorError", "EstimatorWeights", "estimate_F", "estimator_weights",
    "mfpc_closed_form", "mfpc_gain", "UltraLocalTrajectory", "OptimalControlError",
    "euler_lagrange", "EulerLagrange", "IntelligentP", "IPLoop", "MFPC", "MFPCLoop", "ModelFreeLoop", "ModelFreeLoops",
    "LoopStability", "StabilityError", "UnstableLoopWarning", "check_loop", "closed_loop_matrix", "spectral_radius",
    "stable_gain_range", "stable_gain_region", "settling_time", "mfpc_pd_gains", "pd_decay_shapes",
    # model-free control beyond the paper
    "InputConstraints", "ConstrainedDesign", "ConstrainedUltraLocalQP", "ConstrainedPlan", "ConstrainedProblemError",
    "graded_pieces",
    "tune_model_free", "ModelFreeTuning", "LoopTuning", "TuningError", "NoiseAssumptionWarning",
    "interaction", "Interaction", "InteractionError", "CouplingWarning",
    "detect_oscillation", "Oscillation", "OscillationSettings", "OscillationError", "OscillationWarning",
    "detect_chattering", "Chattering", "ChatteringSettings", "ChatteringError", "ChatteringWarning",
    # flatness and HEOL
    "FlatSystem", "FlatnessError", "HEOL", "bezier_transition", "bezier_coefficients", "BezierTransition",
    "Reference", "ConstantReference", "PiecewiseReference", "setpoint_reference", "nominal_trajectory", "nominal_inputs",
    "NominalTrajectory", "TrajectoryError", "InputBoundsWarning",
    # optimal-control references
    "MPCSettings", "MPCError", "DisturbanceModel", "InfeasibleTargetWarning",
    "LinearMPC", "LinearMPCSettings", "LinearMPCError",
    "OCPProblem", "DirectCollocation", "CollocationNLP", "CollocationOCP", "CollocationScheme", "OCPSolution",
    "collocation_scheme", "solve_ultra_local_ocp", "ExtendedKalmanFilter", "SteadyStateKalmanFilter",
    "ekf_update_function",
    "NMPC", "NMPCSettings", "NMPCError", "CompilationWarning", "MultiStageOCP", "MultiStageSolution",
    "ScenarioTree", "scenario_tree",
    # data and learned models
    "Dataset", "DataError", "datasets", "Excitation", "ExcitationError", "random_steps", "prbs", "multisine",
    "collect", "PlayedInput", "Dithered", "ArxModel", "ArxOrderSearch", "LinearModelError", "fit_arx",
    "arx_order_search", "zoh_to_continuous", "fit_parameters", "FitResult", "FitError", "FitWarning", "Validation",
    "estimate_initial_state", "simulate_model", "validate_model", "NeuralStateSpace", "NeuralFit", "Normalization",
    "NeuralError",
    # comparisons at scale
    "compare", "Comparison", "StudyError", "StoreWarning", "scenario_grid", "Axis", "true_plant_axis", "param_axis",
    "noise_axis", "disturbance_axis", "setpoint_axis", "nominal_scenario",
    "tune_controller", "ControllerTuning",
    # deployment
    "generate_c", "scenario_setup", "GeneratedC", "CodegenError", "CompiledController", "CompilerError",
]
__version__ = "0.2.0"
