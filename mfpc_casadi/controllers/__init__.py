"""Controllers behind one protocol (:class:`~mfpc_casadi.controllers.base.Controller`)."""

from .base import ControlSetup, Controller, ControllerError, Observation
from .pi import PI, ConstantInput, PILoop

__all__ = ["ControlSetup", "Controller", "ControllerError", "Observation", "PI", "ConstantInput", "PILoop"]
