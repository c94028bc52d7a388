"""Flat outputs of a symbolic plant and the smooth references of flatness-based control (HEOL).
"""

from mfpc_casadi.flatness.flat_system import FlatnessError, FlatSystem
from mfpc_casadi.flatness.trajectories import (BezierTransition, ConstantReference, InputBoundsWarning,
                                               NominalTrajectory, PiecewiseReference, Reference, TrajectoryError,
                                               bezier_coefficients, bezier_transition, nominal_inputs,
                                               nominal_trajectory, setpoint_reference)

__all__ = ["FlatSystem", "FlatnessError", "bezier_transition", "bezier_coefficients", "BezierTransition",
           "Reference", "ConstantReference", "PiecewiseReference", "setpoint_reference", "nominal_trajectory",
           "nominal_inputs", "NominalTrajectory", "TrajectoryError", "InputBoundsWarning"]
