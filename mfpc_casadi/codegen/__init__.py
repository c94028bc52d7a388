"""Generated, dependency-free C for the model-free controllers and HEOL, and the compiled
controller that runs it in the closed loop.

:func:`generate_c` (:mod:`~mfpc_casadi.codegen.generate`) looks the controller's type up in the
registry of writers (:mod:`~mfpc_casadi.codegen.writer`); each kind registers its own when this
package is imported: :mod:`~mfpc_casadi.codegen.model_free` (iP, MFPC),
:mod:`~mfpc_casadi.codegen.constrained` (an MFPC with constrained loops) and
:mod:`~mfpc_casadi.codegen.heol` (HEOL). :mod:`~mfpc_casadi.codegen.compiled` compiles and runs the
result.
"""

# the writers register themselves for their controller types on import
from mfpc_casadi.codegen import constrained, heol, model_free  # noqa: F401
from mfpc_casadi.codegen.compiled import CompiledController
from mfpc_casadi.codegen.generate import generate_c, scenario_setup
from mfpc_casadi.codegen.writer import CodegenError, GeneratedC

__all__ = ["CompiledController", "generate_c", "scenario_setup", "GeneratedC", "CodegenError"]
