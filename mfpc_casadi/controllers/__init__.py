"""Every controller behind one protocol (:class:`~mfpc_casadi.controllers.base.Controller`:
``reset(ControlSetup)`` then ``step(Observation)``): PI, the model-free iP and MFPC, HEOL, NMPC
(IPOPT, real-time iteration, multi-stage), linear MPC, and the control-period wrapper.

One construction convention: a family with controller-level options takes its structure (the
loops, a flat system, an operating point), then ``settings=None, **fields``: a frozen settings
dataclass (:class:`IPSettings`, :class:`MFPCSettings`, :class:`HEOLSettings`, :class:`NMPCSettings`,
:class:`LinearMPCSettings`), its fields replaced by the keywords
(:func:`~mfpc_casadi.controllers.base.settings_from`); ``ctrl.settings`` is what it runs with. The
per-loop settings are the loops' frozen dataclasses (:class:`IPLoop`, :class:`MFPCLoop`,
:class:`PILoop`). :class:`PI`, :class:`ConstantInput` and :class:`ControlPeriod` have nothing
beyond their structure (the loops; the input values; the inner controller and its period), so
they take it directly and have no settings class.
"""

from mfpc_casadi.controllers.base import BatchError, Controller, ControllerError, ControlSetup, Observation
from mfpc_casadi.controllers.control_period import ControlPeriod
from mfpc_casadi.controllers.heol import HEOL, HEOLSettings
from mfpc_casadi.controllers.ip import IntelligentP, IPLoop, IPSettings
from mfpc_casadi.controllers.linear_mpc import LinearMPC, LinearMPCError, LinearMPCSettings
from mfpc_casadi.controllers.mfpc import MFPC, MFPCLoop, MFPCSettings
from mfpc_casadi.controllers.model_free import LoopEstimators, UltraLocalLoop
from mfpc_casadi.controllers.mpc_common import DisturbanceModel, InfeasibleTargetWarning, MPCError
from mfpc_casadi.controllers.mpc_settings import MPCSettings
from mfpc_casadi.controllers.multistage import MultiStageOCP, MultiStageSolution, ScenarioTree, scenario_tree
from mfpc_casadi.controllers.nmpc import NMPC, NMPCError, NMPCSettings
from mfpc_casadi.controllers.pi import PI, ConstantInput, PILoop
from mfpc_casadi.controllers.rti import CompilationWarning

__all__ = ["ControlSetup", "Controller", "ControllerError", "Observation", "PI", "ConstantInput", "PILoop",
           "IntelligentP", "IPLoop", "IPSettings", "MFPC", "MFPCLoop", "MFPCSettings", "UltraLocalLoop",
           "LoopEstimators", "HEOL", "HEOLSettings", "ControlPeriod",
           "MPCSettings", "MPCError", "DisturbanceModel", "LinearMPC", "LinearMPCSettings", "LinearMPCError",
           "NMPC", "NMPCSettings", "NMPCError", "MultiStageOCP", "MultiStageSolution", "ScenarioTree",
           "scenario_tree", "CompilationWarning", "InfeasibleTargetWarning", "BatchError"]
