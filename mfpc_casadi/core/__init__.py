"""The foundation every other part stands on: the symbolic plant, scenarios, signal names,
plausibility limits, setting checks, the glossary, atomic files, Ctrl-C, CasADi plugin options,
figure panels and the C compiler. It imports nothing else of the package.
"""

from mfpc_casadi.core.compiler import CompilerError
from mfpc_casadi.core.plant import (Bounds, IntegrationWarning, NonUniqueSteadyStateWarning, NotSteadyStateWarning,
                                    Plant, PlantError, Symbols)
from mfpc_casadi.core.scenario import (InputBias, ParameterStep, Scenario, ScenarioError, Schedule,
                                       SetpointPreview, UnusedDisturbanceWarning, piecewise_constant)

__all__ = ["CompilerError", "Bounds", "Plant", "PlantError", "Symbols", "NotSteadyStateWarning",
           "NonUniqueSteadyStateWarning", "IntegrationWarning", "Scenario", "ScenarioError", "Schedule",
           "piecewise_constant", "ParameterStep", "InputBias", "UnusedDisturbanceWarning", "SetpointPreview"]
