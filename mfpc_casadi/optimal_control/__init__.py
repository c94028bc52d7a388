"""Optimal-control transcriptions and observers used by the model-based controllers: direct
collocation with IPOPT, extended and steady-state Kalman filters.
"""

from mfpc_casadi.optimal_control.collocation import (CollocationNLP, CollocationOCP, CollocationScheme,
                                                     DirectCollocation, OCPSolution, TrackingOCP, collocation_scheme,
                                                     solve_ultra_local_ocp)
from mfpc_casadi.optimal_control.observers import ExtendedKalmanFilter, SteadyStateKalmanFilter, ekf_update_function

__all__ = ["TrackingOCP", "DirectCollocation", "CollocationNLP", "CollocationOCP", "CollocationScheme",
           "OCPSolution", "collocation_scheme", "solve_ultra_local_ocp", "ExtendedKalmanFilter",
           "SteadyStateKalmanFilter", "ekf_update_function"]
