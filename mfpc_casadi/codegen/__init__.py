"""Generated, dependency-free C for the model-free controllers and HEOL, and the compiled
controller that runs it in the closed loop.
"""

from mfpc_casadi.codegen.compiled import CompiledController
from mfpc_casadi.codegen.model_free import CodegenError, GeneratedC, generate_c, scenario_setup

__all__ = ["CompiledController", "generate_c", "scenario_setup", "GeneratedC", "CodegenError"]
