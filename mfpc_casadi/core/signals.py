"""Names of the signals controllers log, defined once for controllers, results and plots.

A controller's ``signals`` dict is recorded by the engine at every sample. One style: a signal
about a named variable is ``<variable>_<what>`` (as the result's own series ``<y>_sp``,
``<y>_meas``, ``<u>_requested``); a signal about the controller as a whole is a plain name
(``solver_success``). The functions below build the names; :class:`~mfpc_casadi.engine.result.Result`
reads solver health and dropouts back through them, and the plots the references and nominal
inputs.

Examples
--------
>>> missing("h2"), reference("h2"), nominal("u"), F_estimate("h2"), disturbance("F")
('h2_missing', 'h2_ref', 'u_nominal', 'h2_F_est', 'F_disturbance')
"""

from __future__ import annotations

#: 1.0 when the optimization solved at a control instant, 0.0 when it failed, NaN in between.
SOLVER_SUCCESS = "solver_success"
#: 1.0 when the input applied at a control instant came from the fallback, not from a solve.
FALLBACK = "fallback"
#: 1.0 when a feasible steady-state target was found for the set-points, 0.0 when not.
TARGET_SUCCESS = "target_success"
#: The solver's numeric status code (IPOPT's; 0 = solved) and its iteration count.
SOLVER_STATUS = "solver_status"
SOLVER_ITERATIONS = "solver_iterations"
#: 1.0 when the state estimator's update was usable, 0.0 when it kept its last estimate.
ESTIMATOR_OK = "estimator_ok"
#: Largest slack of the soft state bounds in the last plan (LinearMPC).
STATE_SLACK = "state_slack"

#: The solver-health signals every optimization-based controller records.
SOLVER_HEALTH = (SOLVER_SUCCESS, FALLBACK, TARGET_SUCCESS)

#: The suffixes of per-variable signals, for code that maps a signal back to its variable.
SUFFIXES = ("sp", "meas", "requested", "ref", "nominal", "plan", "hat", "target", "F_est", "ydot_est", "alpha",
            "missing", "disturbance")


def missing(output: str) -> str:
    """Count of measurements of ``output`` skipped so far (NaN samples and rejected outliers)."""
    return f"{output}_missing"


def reference(output: str) -> str:
    """The reference trajectory a controller tracks for ``output`` (``y*``)."""
    return f"{output}_ref"


def nominal(input_name: str) -> str:
    """The nominal (feedforward) value of an input (``u*``)."""
    return f"{input_name}_nominal"


def plan(output: str) -> str:
    """The output trajectory a predictive controller planned (``y*`` of the last plan)."""
    return f"{output}_plan"


def F_estimate(output: str) -> str:
    """The algebraic estimate of ``F`` in the ultra-local model of ``output``."""
    return f"{output}_F_est"


def estimate_rate(output: str) -> str:
    """The algebraic estimate of ``dy/dt`` in an order-2 ultra-local model of ``output``."""
    return f"{output}_ydot_est"


def alpha(output: str) -> str:
    """The ``alpha`` a loop on ``output`` uses at this sample (HEOL: along the reference)."""
    return f"{output}_alpha"


def state_estimate(state: str) -> str:
    """An observer's estimate of ``state`` (``x_hat``)."""
    return f"{state}_hat"


def input_target(input_name: str) -> str:
    """The steady-state target of an input (MPC)."""
    return f"{input_name}_target"


def disturbance(name: str) -> str:
    """The estimate of the integrating disturbance on input or output ``name`` (offset-free MPC)."""
    return f"{name}_disturbance"
