"""Designing model-free loops on a plant's linearization: loop interaction (RGA, Niederlinski),
the coupled check of all loops together, and automatic tuning with a gain margin. It builds
controllers' loops, so it sits above :mod:`mfpc_casadi.controllers`.
"""

from mfpc_casadi.design.loop_interaction import CouplingWarning, Interaction, InteractionError, interaction
from mfpc_casadi.design.tuning import LoopTuning, ModelFreeTuning, NoiseAssumptionWarning, TuningError, tune_model_free

__all__ = ["interaction", "Interaction", "InteractionError", "CouplingWarning", "tune_model_free",
           "ModelFreeTuning", "LoopTuning", "TuningError", "NoiseAssumptionWarning"]
