"""The mathematics of model-free control: the ultra-local model's algebraic estimator, the
closed-form optimal control (MFPC), the constrained QP, and sampled-data stability.
"""

from mfpc_casadi.model_free.constrained import (ConstrainedDesign, ConstrainedPlan, ConstrainedProblemError,
                                                ConstrainedUltraLocalQP, InputConstraints, graded_pieces)
from mfpc_casadi.model_free.estimation import (AlgebraicEstimator, EstimatorError, EstimatorWeights, estimate_F_offline,
                                               estimator_weights)
from mfpc_casadi.model_free.optimal import (EulerLagrange, OptimalControlError, UltraLocalTrajectory, euler_lagrange,
                                            mfpc_closed_form, mfpc_gain, mfpc_pd_gains, pd_decay_shapes)
from mfpc_casadi.model_free.stability import (LoopStability, StabilityError, UnstableLoopWarning, check_loop,
                                              closed_loop_matrix, settling_time, spectral_radius, stable_gain_range,
                                              stable_gain_region)

__all__ = ["InputConstraints", "ConstrainedDesign", "ConstrainedUltraLocalQP", "ConstrainedPlan",
           "ConstrainedProblemError", "graded_pieces", "AlgebraicEstimator", "EstimatorError", "EstimatorWeights",
           "estimate_F_offline", "estimator_weights", "mfpc_closed_form", "mfpc_gain", "UltraLocalTrajectory",
           "OptimalControlError", "euler_lagrange", "EulerLagrange", "mfpc_pd_gains", "pd_decay_shapes",
           "LoopStability", "StabilityError", "UnstableLoopWarning", "check_loop", "closed_loop_matrix",
           "spectral_radius", "stable_gain_range", "stable_gain_region", "settling_time"]
