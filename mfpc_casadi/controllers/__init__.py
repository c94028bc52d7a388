"""Controllers behind one protocol (:class:`~mfpc_casadi.controllers.base.Controller`)."""

from .base import ControlSetup, Controller, ControllerError, Observation
from .pi import PI, ConstantInput, PILoop
from .ip import IntelligentP, IPLoop
from .mfpc import MFPC, MFPCLoop
from .model_free import ModelFreeLoop, ModelFreeLoops
from .heol import HEOL
from .mpc_common import DisturbanceModel, MPCError
from .mpc_settings import MPCSettings
from .linear_mpc import LinearMPC, LinearMPCError, LinearMPCSettings
from .nmpc import NMPC, NMPCError, NMPCSettings

__all__ = ["ControlSetup", "Controller", "ControllerError", "Observation", "PI", "ConstantInput", "PILoop",
           "IntelligentP", "IPLoop", "MFPC", "MFPCLoop", "ModelFreeLoop", "ModelFreeLoops", "HEOL",
           "MPCSettings", "MPCError", "DisturbanceModel", "LinearMPC", "LinearMPCSettings", "LinearMPCError",
           "NMPC", "NMPCSettings", "NMPCError"]
