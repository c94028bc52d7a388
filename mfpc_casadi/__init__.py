"""mfpc_casadi: model-free predictive control, HEOL and model-based MPC on CasADi plants.

The front door holds what the Quickstart and the common workflows need; everything else is in
the subpackage that owns it, lowest layer first:

- :mod:`~mfpc_casadi.core`: the plant, scenarios, signals, checks, files, the C compiler;
- :mod:`~mfpc_casadi.model_free`: the ultra-local estimator, the closed-form MFPC, constraints, stability;
- :mod:`~mfpc_casadi.flatness`: flat outputs and references (HEOL);
- :mod:`~mfpc_casadi.optimal_control`: collocation and the Kalman filters;
- :mod:`~mfpc_casadi.controllers`: every controller behind ``reset``/``step``;
- :mod:`~mfpc_casadi.design`: loop interaction, coupling, automatic tuning of model-free loops;
- :mod:`~mfpc_casadi.engine`: one run, many runs, results and diagnostics;
- :mod:`~mfpc_casadi.learning`: data, excitation, grey-box, ARX and neural models;
- :mod:`~mfpc_casadi.plants`: the paper's plants and their scenarios;
- :mod:`~mfpc_casadi.comparison`: comparisons at scale, grids, tables, equal-budget tuning;
- :mod:`~mfpc_casadi.codegen`: generated C and the compiled controller;
- :mod:`~mfpc_casadi.benchmarks`: the benchmark suite, every family on the field's canonical plants;
- :mod:`~mfpc_casadi.reproduce`: the experiments and studies of ``mfpc-casadi reproduce``.

A module imports only from its own layer or lower ones (``tests/test_architecture.py``).

Examples
--------
>>> import mfpc_casadi as mc
>>> from mfpc_casadi import plants
>>> res = mc.simulate(plants.two_tanks(), mc.PI([mc.PILoop("h2", "u", kp=0.5, ti=20.0)]),
...                   plants.two_tanks_scenario(duration=20.0))
>>> mc.learning.arx_order_search is not None
True
"""

from mfpc_casadi import (benchmarks, codegen, comparison, controllers, core, design, engine, flatness, learning,
                         model_free, optimal_control, plants)
from mfpc_casadi.benchmarks import run_benchmarks
from mfpc_casadi.codegen import CompiledController, generate_c
from mfpc_casadi.comparison import (Comparison, compare, disturbance_axis, noise_axis, param_axis, scenario_grid,
                                    setpoint_axis, true_plant_axis, tune_controller)
from mfpc_casadi.controllers import (HEOL, MFPC, NMPC, PI, ConstantInput, ControlSetup, Controller, ControllerError,
                                     DisturbanceModel, IntelligentP, IPLoop, LinearMPC, LinearMPCSettings,
                                     MFPCLoop, MPCSettings, NMPCSettings, Observation, PILoop)
from mfpc_casadi.core import (InputBias, ParameterStep, Plant, PlantError, Scenario, ScenarioError,
                              piecewise_constant)
from mfpc_casadi.design import interaction, tune_model_free
from mfpc_casadi.engine import Outcome, Result, SimulationError, simulate, simulate_batch, simulate_many
from mfpc_casadi.flatness import FlatSystem
from mfpc_casadi.learning import (ArxModel, Dataset, Excitation, FitReport, GreyBoxModel, NeuralStateSpace, collect,
                                  prbs)
from mfpc_casadi.model_free import AlgebraicEstimator, InputConstraints, check_loop, mfpc_closed_form

__all__ = [
    # a plant, a scenario, a run
    "Plant", "PlantError", "Scenario", "ScenarioError", "ParameterStep", "InputBias", "piecewise_constant",
    "simulate", "simulate_many", "simulate_batch", "Result", "Outcome", "SimulationError",
    # controllers
    "Controller", "ControlSetup", "Observation", "ControllerError", "PI", "PILoop", "ConstantInput",
    "IntelligentP", "IPLoop", "MFPC", "MFPCLoop", "HEOL", "NMPC", "NMPCSettings", "LinearMPC",
    "LinearMPCSettings", "MPCSettings", "DisturbanceModel",
    # model-free control: the law, its estimator, its design
    "AlgebraicEstimator", "mfpc_closed_form", "InputConstraints", "check_loop", "tune_model_free", "interaction",
    "FlatSystem",
    # data and learned models
    "Dataset", "Excitation", "prbs", "collect", "GreyBoxModel", "ArxModel", "NeuralStateSpace", "FitReport",
    # comparisons at scale
    "compare", "Comparison", "scenario_grid", "true_plant_axis", "param_axis", "noise_axis", "disturbance_axis",
    "setpoint_axis", "tune_controller", "run_benchmarks",
    # deployment
    "generate_c", "CompiledController",
]
__version__ = "0.3.0"
